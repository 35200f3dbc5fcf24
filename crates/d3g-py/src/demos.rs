//! `d3g.Demonstrations`: every robot's trajectory in each of D demonstrations, from a
//! scenario, from numpy arrays or from a demonstration file (the CLI's formats).

use crate::convert::{array, to_numpy};
use crate::errors::{format_error, value_error};
use crate::scenario::PyScenario;
use crate::{file_layout, worker};
use d3g::demo::Demo;
use d3g::pipeline::DemoSource;
use d3g::{Game, Trajectory};
use pyo3::prelude::*;
use pyo3::types::PyList;
use std::path::PathBuf;

/// Per-robot arrays of one input: `(D, m, S, n)` stacked, or a list of `(D, S, n_i)`.
/// Returns, per robot, the `(D, S, n_i)` shape and values.
fn per_robot(
    obj: &Bound<'_, PyAny>,
    name: &str,
    axes: usize,
) -> PyResult<Vec<(Vec<usize>, Vec<f64>)>> {
    let stacked_axes = axes + 1;
    if let Ok(list) = obj.cast::<PyList>() {
        let mut out = Vec::new();
        for (i, item) in list.iter().enumerate() {
            let (shape, data) = array(&item, &format!("{name}[{i}]"))?;
            if shape.len() != axes {
                return Err(value_error(format!(
                    "`{name}[{i}]` (robot {i}) has {} axes {shape:?}, expected {axes}: {}",
                    shape.len(),
                    layout_text(name, false)
                )));
            }
            out.push((shape, data));
        }
        return Ok(out);
    }
    let (shape, data) = array(obj, name)?;
    if shape.len() != stacked_axes {
        return Err(value_error(format!(
            "`{name}` has {} axes {shape:?}, expected {stacked_axes}: {} (or a list with one \
             array per robot for robots of different dimensions)",
            shape.len(),
            layout_text(name, true)
        )));
    }
    let (d, m) = (shape[0], shape[1]);
    let inner: usize = shape[2..].iter().product();
    Ok((0..m)
        .map(|i| {
            let mut v = Vec::with_capacity(d * inner);
            for k in 0..d {
                let start = (k * m + i) * inner;
                v.extend_from_slice(&data[start..start + inner]);
            }
            let mut s = vec![d];
            s.extend_from_slice(&shape[2..]);
            (s, v)
        })
        .collect())
}

/// The expected layout of an input array, for messages.
fn layout_text(name: &str, stacked: bool) -> &'static str {
    match (name, stacked) {
        ("states", true) => "(D demonstrations, m robots, T+1 steps, n states)",
        ("states", false) => "(D demonstrations, T+1 steps, n_i states)",
        ("controls", true) => "(D demonstrations, m robots, T steps, n_u controls)",
        ("controls", false) => "(D demonstrations, T steps, n_u_i controls)",
        ("initial_states", true) => "(D demonstrations, m robots, n states)",
        _ => "(D demonstrations, n_i states)",
    }
}

/// Rows `[d][t]` of one robot's `(D, S, w)` array.
fn rows(shape: &[usize], data: &[f64]) -> Vec<Vec<Vec<f64>>> {
    let (d, s, w) = (shape[0], shape[1], shape[2]);
    (0..d)
        .map(|k| {
            (0..s)
                .map(|t| data[(k * s + t) * w..(k * s + t + 1) * w].to_vec())
                .collect()
        })
        .collect()
}

/// Checks that robot `i`'s `what` agrees with its states on axis `axis` (`got` vs `want`).
fn agree(
    what: &str,
    i: usize,
    axis: usize,
    meaning: &str,
    got: usize,
    want: usize,
) -> PyResult<()> {
    if got == want {
        return Ok(());
    }
    Err(value_error(format!(
        "`{what}` for robot {i}: axis {axis} ({meaning}) is {got}, expected {want} (from `states`)"
    )))
}

/// Demonstrations: D recordings of every robot's states and controls.
///
/// ``Demonstrations(states, controls=None, initial_states=None)``: ``states`` is
/// ``(D, m, T+1, n)`` (x^0..x^T) or, with ``initial_states`` ``(D, m, n)``, ``(D, m, T, n)``
/// (x^1..x^T); ``controls`` is ``(D, m, T, n_u)``. Robots of different dimensions: lists
/// with one array per robot, ``(D, T+1, n_i)`` etc. Without ``controls`` learning fits the
/// states only (the control part of the loss has weight 0).
#[pyclass(name = "Demonstrations", module = "d3g", frozen)]
#[derive(Clone)]
pub struct PyDemonstrations {
    /// The demonstrations (controls empty when `has_controls` is false).
    pub demos: Vec<Demo>,
    /// Whether controls were given.
    pub has_controls: bool,
    /// The game they came from (generated or read), for `save` without a scenario.
    pub game: Option<(String, Game)>,
    /// Where they came from (the file read, or how they were generated), for the learning
    /// record and learned.toml's header, as the command line writes them.
    pub source: DemoSource,
}

impl PyDemonstrations {
    /// Wraps demonstrations of `game` (with controls) from `source`.
    pub fn from_demos(demos: Vec<Demo>, game: Option<(&str, &Game)>, source: DemoSource) -> Self {
        PyDemonstrations {
            demos,
            has_controls: true,
            game: game.map(|(n, g)| (n.to_string(), g.clone())),
            source,
        }
    }

    /// The demonstrations as `game` needs them (zero controls where none were given),
    /// checked against it; a `ValueError` names the demonstration, robot and step.
    pub fn for_game(&self, game: &Game) -> PyResult<Vec<Demo>> {
        let mut demos = self.demos.clone();
        if !self.has_controls {
            for demo in &mut demos {
                for (tr, r) in demo.robots.iter_mut().zip(&game.robots) {
                    tr.controls = vec![vec![0.0; r.m()]; game.horizon];
                }
            }
        }
        for (d, demo) in demos.iter().enumerate() {
            demo.check(game)
                .map_err(|e| value_error(format!("demonstration {d}: {e}")))?;
        }
        Ok(demos)
    }

    fn stacked<'py>(&self, py: Python<'py>, states: bool) -> PyResult<Bound<'py, PyAny>> {
        let pick = |tr: &Trajectory| {
            if states {
                tr.states.clone()
            } else {
                tr.controls.clone()
            }
        };
        let m = self.demos.first().map_or(0, |d| d.robots.len());
        let dims: Vec<(usize, usize)> = (0..m)
            .map(|i| {
                let rows = pick(&self.demos[0].robots[i]);
                (rows.len(), rows.first().map_or(0, Vec::len))
            })
            .collect();
        let same = dims.windows(2).all(|w| w[0] == w[1]);
        let dn = self.demos.len();
        if same && m > 0 {
            let (s, w) = dims[0];
            let mut data = Vec::with_capacity(dn * m * s * w);
            for demo in &self.demos {
                for tr in &demo.robots {
                    data.extend(pick(tr).concat());
                }
            }
            return to_numpy(py, &[dn, m, s, w], data);
        }
        let list = PyList::empty(py);
        for (i, &(s, w)) in dims.iter().enumerate() {
            let data: Vec<f64> = self
                .demos
                .iter()
                .flat_map(|d| pick(&d.robots[i]).concat())
                .collect();
            list.append(to_numpy(py, &[dn, s, w], data)?)?;
        }
        Ok(list.into_any())
    }
}

#[pymethods]
impl PyDemonstrations {
    #[new]
    #[pyo3(signature = (states, controls = None, initial_states = None))]
    fn new(
        states: &Bound<'_, PyAny>,
        controls: Option<&Bound<'_, PyAny>>,
        initial_states: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let xs = per_robot(states, "states", 3)?;
        let x0 = initial_states
            .map(|a| per_robot(a, "initial_states", 2))
            .transpose()?;
        let us = controls.map(|a| per_robot(a, "controls", 3)).transpose()?;
        let m = xs.len();
        let dn = xs.first().map_or(0, |(s, _)| s[0]);
        if m == 0 || dn == 0 {
            return Err(value_error(
                "`states` holds no demonstrations (D = 0 or m = 0)",
            ));
        }
        let mut demos: Vec<Demo> = (0..dn).map(|_| Demo::default()).collect();
        for (i, (shape, data)) in xs.iter().enumerate() {
            agree("states", i, 0, "demonstrations", shape[0], dn)?;
            let mut robot_rows = rows(shape, data);
            if let Some(x0) = &x0 {
                let (s0, d0) = x0.get(i).ok_or_else(|| {
                    value_error(format!(
                        "`initial_states` has {} robots, `states` has {m}",
                        x0.len()
                    ))
                })?;
                agree("initial_states", i, 0, "demonstrations", s0[0], dn)?;
                agree("initial_states", i, 1, "states", s0[1], shape[2])?;
                for (k, r) in robot_rows.iter_mut().enumerate() {
                    r.insert(0, d0[k * s0[1]..(k + 1) * s0[1]].to_vec());
                }
            }
            let steps = robot_rows[0].len();
            let controls = match &us {
                Some(us) => {
                    let (su, du) = us.get(i).ok_or_else(|| {
                        value_error(format!(
                            "`controls` has {} robots, `states` has {m}",
                            us.len()
                        ))
                    })?;
                    agree("controls", i, 0, "demonstrations", su[0], dn)?;
                    agree("controls", i, 1, "T steps", su[1], steps - 1)?;
                    rows(su, du)
                }
                None => vec![Vec::new(); dn],
            };
            for ((demo, x), u) in demos.iter_mut().zip(robot_rows).zip(controls) {
                demo.robots.push(Trajectory {
                    states: x,
                    controls: u,
                });
            }
        }
        Ok(PyDemonstrations {
            demos,
            has_controls: us.is_some(),
            game: None,
            source: DemoSource::default(),
        })
    }

    /// Reads a demonstration file (``.csv``, ``.json``, ``.npy`` or ``.npz``, by extension;
    /// the command-line tool's layouts) and checks it: against ``scenario``'s game if given,
    /// else against what the file says of itself. ``.json`` names each robot's model,
    /// ``.npy``/``.npz`` give the dimensions (NaN controls at t = T, NaN padding); ``.csv``
    /// needs ``scenario`` (``ValueError`` without it, naming what is missing). Raises
    /// ``d3g.FormatError`` naming the file and the place in it.
    #[staticmethod]
    #[pyo3(signature = (path, scenario = None))]
    fn load(py: Python<'_>, path: PathBuf, scenario: Option<&PyScenario>) -> PyResult<Self> {
        let source = DemoSource {
            file: Some(path.display().to_string()),
            generated: None,
        };
        let (game, name) = match scenario {
            Some(sc) => (sc.inner.game.clone(), Some(sc.inner.name.clone())),
            None => file_layout::layout_game(&path)?,
        };
        let demos =
            worker::run(py, None, |_| d3g_formats::read(&path, &game))?.map_err(format_error)?;
        Ok(Self::from_demos(
            demos,
            name.as_deref().map(|n| (n, &game)),
            source,
        ))
    }

    /// Writes the demonstrations to ``path`` in the format of its extension (``.csv``,
    /// ``.json``, ``.npy``, ``.npz``; the layouts of the command-line tool). ``scenario``
    /// (default: the one they were generated from or read with) names the columns.
    #[pyo3(signature = (path, scenario = None))]
    fn save(&self, path: PathBuf, scenario: Option<&PyScenario>) -> PyResult<()> {
        let (name, game) = match (scenario, &self.game) {
            (Some(sc), _) => (sc.inner.name.clone(), sc.inner.game.clone()),
            (None, Some((n, g))) => (n.clone(), g.clone()),
            (None, None) => {
                return Err(value_error(
                    "save needs the scenario these demonstrations belong to (they come from \
                     arrays or a NumPy file, which do not name the robots' models): \
                     save(path, scenario)",
                ))
            }
        };
        if !self.has_controls {
            return Err(value_error(
                "these demonstrations have no controls; the file formats store controls",
            ));
        }
        let demos = self.for_game(&game)?;
        d3g_formats::write(&path, &name, &game, &demos).map_err(format_error)
    }

    /// States: ``(D, m, T+1, n)``, or a list of ``(D, T+1, n_i)`` arrays.
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.stacked(py, true)
    }

    /// Controls: ``(D, m, T, n_u)``, a list of ``(D, T, n_u_i)`` arrays, or ``None``.
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        if !self.has_controls {
            return Ok(None);
        }
        self.stacked(py, false).map(Some)
    }

    /// Initial states ``(D, m, n)`` (``states[:, :, 0]``), or a list of ``(D, n_i)``.
    #[getter]
    fn initial_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let states = self.stacked(py, true)?;
        if let Ok(list) = states.cast::<PyList>() {
            let out = PyList::empty(py);
            for a in list.iter() {
                out.append(a.get_item((pyo3::types::PySlice::full(py), 0))?)?;
            }
            return Ok(out.into_any());
        }
        let full = pyo3::types::PySlice::full(py);
        states.get_item((full.clone(), full, 0))
    }

    fn __len__(&self) -> usize {
        self.demos.len()
    }

    fn __repr__(&self) -> String {
        let m = self.demos.first().map_or(0, |d| d.robots.len());
        let t = self
            .demos
            .first()
            .and_then(|d| d.robots.first())
            .map_or(0, |r| r.states.len());
        format!(
            "Demonstrations(count={}, robots={m}, steps={t}, controls={})",
            self.demos.len(),
            self.has_controls
        )
    }
}
