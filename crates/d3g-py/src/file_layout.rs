//! `Demonstrations.load(path)` without a scenario: the robots, horizon and dimensions a
//! demonstration file describes by itself, as a game for the library's reader
//! ([`d3g_formats::read`]) to check and read the file against. Only that description is
//! taken from the file here (with a message where it is missing or unusable); every check
//! of the data itself, and its message, is the reader's.
//!
//! - `.json` names the scenario, the horizon and each robot's model: a game of those
//!   built-in models (so the demonstrations can be saved again without a scenario).
//! - `.npy` `(D, m, T+1, n+mu)`: the controls at t = T are NaN, which tells n from mu.
//! - `.npz` `states (D, m, T+1, n)`, `controls (D, m, T, mu)`, padded with NaN for robots
//!   with fewer states or controls: robot i's dimensions are its unpadded widths.
//!   NumPy files do not name the models: the game has placeholder models of those
//!   dimensions (states `x0…`, controls `u0…`), which only reading uses.
//! - `.csv` does not say which model each robot has (its columns are the union of the
//!   models' names): reading it needs the scenario, and the error says so.

use crate::errors::{format_error, value_error};
use d3g::model::{Footprint, Kinematics, Model};
use d3g::scalar::Scalar;
use d3g::{Game, Graph, GraphKind, Robot};
use d3g_formats::{Format, FormatError};
use pyo3::PyResult;
use serde_json::Value;
use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

/// The game a file describes, and the scenario name it gives (JSON only: a game of real
/// models that can write the file formats again).
pub fn layout_game(path: &Path) -> PyResult<(Game, Option<String>)> {
    let file = path.display().to_string();
    let format = Format::of(path).map_err(format_error)?;
    let bytes = || {
        std::fs::read(path).map_err(|source| {
            format_error(FormatError::Read {
                file: file.clone(),
                source,
            })
        })
    };
    let invalid = |msg: String| {
        format_error(FormatError::Invalid {
            file: file.clone(),
            msg,
        })
    };
    let needs = |what: &str| {
        value_error(format!(
            "`{file}` {what}, so it cannot be read without its scenario: \
             Demonstrations.load(path, scenario=d3g.Scenario.load(...))"
        ))
    };
    match format {
        Format::Csv => Err(needs(
            "is a .csv file, which does not say which model each robot has (its columns are \
             the union of the models' state and control names)",
        )),
        Format::Json => {
            let root: Value = serde_json::from_slice(&bytes()?)
                .map_err(|e| invalid(format!("malformed JSON: {e}")))?;
            let (horizon, dt, models, scenario) =
                json_header(&root).map_err(|what| needs(&what))?;
            Ok((game(horizon, dt, models)?, Some(scenario)))
        }
        Format::Npy => npy_game(&bytes()?, &needs, &invalid).map(|g| (g, None)),
        Format::Npz => npz_game(&bytes()?, &invalid).map(|g| (g, None)),
    }
}

/// A JSON file's horizon, step, robot models and scenario name.
type JsonHeader = (usize, f64, Vec<Arc<dyn d3g::model::DynModel>>, String);

/// The JSON header, or what it lacks.
fn json_header(root: &Value) -> Result<JsonHeader, String> {
    let horizon = root
        .get("horizon")
        .and_then(Value::as_u64)
        .ok_or("does not give the horizon (key `horizon`)")? as usize;
    let dt = root.get("dt").and_then(Value::as_f64).unwrap_or(1.0);
    let robots = root.get("robots").and_then(Value::as_array).ok_or(
        "does not describe its robots (key `robots`, one entry per robot with its `model`)",
    )?;
    let mut models = Vec::with_capacity(robots.len());
    for (i, r) in robots.iter().enumerate() {
        let name = r.get("model").and_then(Value::as_str).ok_or(format!(
            "does not name robot {i}'s model (key `robots[{i}].model`)"
        ))?;
        let model = d3g::model::builtin(name).ok_or(format!(
            "names robot {i}'s model `{name}`, which is not a built-in model ({})",
            d3g::model::BUILTIN_MODELS.join(", ")
        ))?;
        models.push(model);
    }
    let scenario = root
        .get("scenario")
        .and_then(Value::as_str)
        .unwrap_or("demonstrations")
        .to_string();
    Ok((horizon, dt, models, scenario))
}

/// A game of `models` over `horizon` steps: what the readers check a file against (robots
/// on a path graph: a game's graph must be connected, and reading does not look at it).
fn game(horizon: usize, dt: f64, models: Vec<Arc<dyn d3g::model::DynModel>>) -> PyResult<Game> {
    let m = models.len();
    let graph = Graph::build(&GraphKind::Path, m, &[]).map_err(|e| value_error(e.to_string()))?;
    Ok(Game {
        horizon,
        dt,
        robots: models
            .into_iter()
            .map(|model| {
                let n = model.state_names().len();
                Robot::new(model, vec![0.0; n], [0.0, 0.0])
            })
            .collect(),
        graph,
        obstacles: Vec::new(),
    })
}

/// One array `name` of a NumPy file: shape and values in C order, or what is wrong with it.
fn array<R: std::io::Read>(
    npy: npyz::NpyFile<R>,
    name: &str,
) -> Result<(Vec<usize>, Vec<f64>), String> {
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = npy.dtype().descr();
    let data: Vec<f64> = npy
        .into_vec()
        .map_err(|e| format!("array `{name}` ({dtype}) cannot be read as float64: {e}"))?;
    if !fortran {
        return Ok((shape, data));
    }
    // Column-major: reorder into C order.
    let mut out = vec![0.0; data.len()];
    let mut idx = vec![0usize; shape.len()];
    for v in out.iter_mut() {
        let (mut off, mut stride) = (0, 1);
        for (k, &d) in shape.iter().enumerate() {
            off += idx[k] * stride;
            stride *= d;
        }
        *v = data[off];
        for k in (0..shape.len()).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    Ok((shape, out))
}

/// Checks that array `name` has 4 axes with at least one demonstration, one robot and
/// `min_steps` steps.
fn four_axes(name: &str, shape: &[usize], layout: &str, min_steps: usize) -> Result<(), String> {
    let text = format!(
        "({})",
        shape
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    );
    if shape.len() != 4 {
        return Err(format!(
            "array `{name}` has {} axes, shape {text}; expected 4 axes {layout}",
            shape.len()
        ));
    }
    if shape[0] == 0 || shape[1] == 0 || shape[2] < min_steps || shape[3] == 0 {
        return Err(format!(
            "array `{name}` has shape {text}; expected {layout} with D ≥ 1, m ≥ 1 and at least \
             {min_steps} time steps"
        ));
    }
    Ok(())
}

/// The number of leading non-NaN entries of row `[a, b, c, :]` of a 4-axis C-order array.
fn width(shape: &[usize], data: &[f64], a: usize, b: usize, c: usize) -> usize {
    let start = ((a * shape[1] + b) * shape[2] + c) * shape[3];
    data[start..start + shape[3]]
        .iter()
        .take_while(|v| !v.is_nan())
        .count()
}

/// A placeholder game for a file that is not a NumPy file at all, or lacks an array: the
/// reader, checking the file against it, fails on that first and says so in its words.
fn fallback() -> PyResult<Game> {
    game(1, 1.0, vec![Arc::new(Placeholder::new(1, 1))])
}

/// `.npy` `(D, m, T+1, n+mu)`: n is the number of non-NaN entries at t = T.
fn npy_game(
    bytes: &[u8],
    needs: &dyn Fn(&str) -> pyo3::PyErr,
    invalid: &dyn Fn(String) -> pyo3::PyErr,
) -> PyResult<Game> {
    let Ok(npy) = npyz::NpyFile::new(bytes) else {
        return fallback();
    };
    let (shape, data) = array(npy, "demos").map_err(invalid)?;
    four_axes("demos", &shape, "(D, m, T+1, n+mu)", 2).map_err(invalid)?;
    let (m, t1, w) = (shape[1], shape[2], shape[3]);
    let n = width(&shape, &data, 0, 0, t1 - 1);
    if n == w {
        return Err(needs(
            "has no NaN controls at the last step t = T, which is what tells its states from \
             its controls in a .npy file",
        ));
    }
    let models = (0..m)
        .map(|_| Arc::new(Placeholder::new(n.max(1), w - n)) as Arc<dyn d3g::model::DynModel>)
        .collect();
    game(t1 - 1, 1.0, models)
}

/// `.npz` `states (D, m, T+1, n)`, `controls (D, m, T, mu)`: each robot's unpadded widths.
fn npz_game(bytes: &[u8], invalid: &dyn Fn(String) -> pyo3::PyErr) -> PyResult<Game> {
    let Ok(mut npz) = npyz::npz::NpzArchive::new(Cursor::new(bytes)) else {
        return fallback();
    };
    let mut get = |name: &str| match npz.by_name(name) {
        Ok(Some(npy)) => Some(array(npy, name)),
        _ => None,
    };
    let (Some(states), Some(controls)) = (get("states"), get("controls")) else {
        return fallback();
    };
    let (ss, sd) = states.map_err(invalid)?;
    let (cs, cd) = controls.map_err(invalid)?;
    four_axes("states", &ss, "(D, m, T+1, n)", 2).map_err(invalid)?;
    four_axes("controls", &cs, "(D, m, T, mu)", 1).map_err(invalid)?;
    if cs[1] != ss[1] {
        return Err(invalid(format!(
            "array `controls` has {} robots (axis 1), `states` has {}",
            cs[1], ss[1]
        )));
    }
    let models = (0..ss[1])
        .map(|i| {
            let (n, mu) = (width(&ss, &sd, 0, i, 0), width(&cs, &cd, 0, i, 0));
            Arc::new(Placeholder::new(n.max(1), mu.max(1))) as Arc<dyn d3g::model::DynModel>
        })
        .collect();
    game(ss[2] - 1, 1.0, models)
}

/// Names `x0, x1, …` / `u0, u1, …` for a placeholder model.
fn names(prefix: char, len: usize) -> Vec<&'static str> {
    const X: [&str; 16] = [
        "x0", "x1", "x2", "x3", "x4", "x5", "x6", "x7", "x8", "x9", "x10", "x11", "x12", "x13",
        "x14", "x15",
    ];
    const U: [&str; 16] = [
        "u0", "u1", "u2", "u3", "u4", "u5", "u6", "u7", "u8", "u9", "u10", "u11", "u12", "u13",
        "u14", "u15",
    ];
    let table = if prefix == 'x' { &X } else { &U };
    (0..len)
        .map(|k| match table.get(k) {
            Some(s) => *s,
            // Wider than any built-in model: a name that lives as long as the process.
            None => &*Box::leak(format!("{prefix}{k}").into_boxed_str()),
        })
        .collect()
}

/// A model of given state and control dimensions that only reading uses (the layout game
/// of a NumPy file is never solved): identity dynamics, the first two states as position.
struct Placeholder {
    states: Vec<&'static str>,
    controls: Vec<&'static str>,
}

impl Placeholder {
    fn new(n: usize, mu: usize) -> Self {
        Placeholder {
            states: names('x', n),
            controls: names('u', mu),
        }
    }
}

impl Model for Placeholder {
    fn name(&self) -> &str {
        "unnamed (NumPy file)"
    }
    fn state_names(&self) -> &[&'static str] {
        &self.states
    }
    fn control_names(&self) -> &[&'static str] {
        &self.controls
    }
    fn step<D: Scalar>(&self, x: &[D], _u: &[D], _p: &[D], _dt: f64, out: &mut [D]) {
        out.copy_from_slice(x);
    }
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D> {
        let zero = D::from(0.0);
        Kinematics {
            pos: [x[0], x[x.len().min(2) - 1]],
            vel: [zero, zero],
            speed: zero,
        }
    }
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 0.0,
            width: 0.0,
        }
    }
}
