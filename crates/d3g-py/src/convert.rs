//! Conversions: numpy arrays ↔ trajectories (float64, C order), and library records →
//! Python objects (through their JSON form, so the keys are the JSON files' keys).

use crate::errors::value_error;
use d3g::{Game, Trajectory};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyList;
use serde::Serialize;

/// A float64 C-ordered copy of any array-like `obj`: its shape and its values. `name` goes
/// into the error if it is not numeric.
pub fn array(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("ascontiguousarray", (obj, "float64"))
        .map_err(|e| value_error(format!("`{name}` is not a numeric array: {e}")))?;
    let arr = arr.cast_into::<PyArrayDyn<f64>>()?;
    let ro = arr.readonly();
    Ok((ro.shape().to_vec(), ro.as_slice()?.to_vec()))
}

/// A numpy array of `shape` over `data` (C order).
pub fn to_numpy<'py>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let flat = numpy::PyArray1::from_vec(py, data);
    Ok(flat.reshape(shape.to_vec())?.into_any())
}

/// Whether every robot of `game` has the same state and control dimensions (then arrays
/// stack over robots; otherwise they come as one array per robot).
pub fn homogeneous(game: &Game) -> bool {
    let first = game.robots.first().map(|r| (r.n(), r.m()));
    game.robots.iter().all(|r| Some((r.n(), r.m())) == first)
}

/// Stacks `rows` (each of `width` numbers) into `out`.
fn push_rows(rows: &[Vec<f64>], out: &mut Vec<f64>) {
    for r in rows {
        out.extend_from_slice(r);
    }
}

/// Every robot's states and controls: arrays `(m, T+1, n)` and `(m, T, n_u)` for a
/// homogeneous game, else lists of `(T+1, n_i)` and `(T, n_u_i)` arrays.
pub fn motion_to_py<'py>(
    py: Python<'py>,
    game: &Game,
    motion: &[Trajectory],
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    trajectories_to_py(py, game, motion)
}

/// As [`motion_to_py`], with each trajectory's own length (a drive's `steps`, a plan's
/// horizon) instead of the game's `T`; stacked only when every robot has the same
/// dimensions and length.
pub fn trajectories_to_py<'py>(
    py: Python<'py>,
    game: &Game,
    motion: &[Trajectory],
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let steps = |tr: &Trajectory| tr.controls.len();
    let same_length = motion.windows(2).all(|w| steps(&w[0]) == steps(&w[1]));
    if homogeneous(game) && !game.robots.is_empty() && same_length {
        let (n, mu) = (game.robots[0].n(), game.robots[0].m());
        let t = motion.first().map_or(0, steps);
        let (mut xs, mut us) = (Vec::new(), Vec::new());
        for tr in motion {
            push_rows(&tr.states, &mut xs);
            push_rows(&tr.controls, &mut us);
        }
        let m = motion.len();
        return Ok((
            to_numpy(py, &[m, t + 1, n], xs)?,
            to_numpy(py, &[m, t, mu], us)?,
        ));
    }
    let (xs, us) = (PyList::empty(py), PyList::empty(py));
    for (r, tr) in game.robots.iter().zip(motion) {
        let (mut x, mut u) = (Vec::new(), Vec::new());
        push_rows(&tr.states, &mut x);
        push_rows(&tr.controls, &mut u);
        xs.append(to_numpy(py, &[tr.states.len(), r.n()], x)?)?;
        us.append(to_numpy(py, &[steps(tr), r.m()], u)?)?;
    }
    Ok((xs.into_any(), us.into_any()))
}

/// A record as a Python object (dicts, lists, numbers, strings), keyed as in the JSON files.
pub fn record<'py>(py: Python<'py>, value: &impl Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value).map_err(crate::errors::solver_error)?;
    py.import("json")?.call_method1("loads", (text,))
}
