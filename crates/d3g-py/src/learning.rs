//! `d3g.learn` (paper Algorithm 1 over the library's learning stage), `d3g.LearnResult`,
//! and `d3g.run` (the whole `d3g run` experiment).

use crate::convert::{motion_to_py, record};
use crate::demos::PyDemonstrations;
use crate::errors::{solver_error, value_error};
use crate::scenario::{load, param_list, solver_kind, PyScenario};
use d3g::learn::IterationRecord;
use d3g::pipeline::report::stop_name;
use d3g::pipeline::{self, DemoOptions, DemoSource, LearnOptions, Learned};
use d3g::scenario::{self, Scenario};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList};
use std::path::PathBuf;

/// One iteration's record as a dict: ``iter``, ``total``, ``losses`` (per robot),
/// ``params`` (per robot, full θ_i), ``forward_seconds``, ``backward_seconds``,
/// ``messages``, ``bytes``, ``forward_status``, ``backward_status``.
fn iteration_dict<'py>(py: Python<'py>, r: &IterationRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iter", r.iter)?;
    d.set_item("total", r.total)?;
    d.set_item("losses", r.losses.clone())?;
    d.set_item("params", r.params.clone())?;
    d.set_item("forward_seconds", r.forward_seconds)?;
    d.set_item("backward_seconds", r.backward_seconds)?;
    d.set_item("messages", r.messages)?;
    d.set_item("bytes", r.bytes)?;
    d.set_item("forward_status", r.forward_status.name().to_string())?;
    d.set_item("backward_status", r.backward_status.name().to_string())?;
    Ok(d)
}

/// The learning observer: checks for Ctrl-C (within one iteration) and calls the user's
/// callback, which may return ``False`` to stop. The first Python error is kept in `err`
/// and stops learning; the caller raises it.
fn observe(callback: Option<&Py<PyAny>>, err: &mut Option<PyErr>, rec: &IterationRecord) -> bool {
    Python::attach(|py| {
        let res = py.check_signals().and_then(|()| match callback {
            None => Ok(true),
            Some(cb) => {
                let v = cb.call1(py, (iteration_dict(py, rec)?,))?;
                let stop = v.bind(py).cast::<PyBool>().is_ok_and(|b| !b.is_true());
                Ok(!stop)
            }
        });
        res.unwrap_or_else(|e| {
            *err = Some(e);
            false
        })
    })
}

/// Learning options from the keywords (`None`: the scenario's `[learning]` value).
#[allow(clippy::too_many_arguments)]
fn options(
    grad: Option<&str>,
    optimizer: Option<&str>,
    iters: Option<usize>,
    lr: Option<f64>,
    backward: &str,
    solver: Option<&str>,
    loss_tol: f64,
    param_tol: f64,
) -> PyResult<LearnOptions> {
    let parse_err = |e: String| value_error(e);
    if lr.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
        return Err(value_error("lr must be a finite number > 0"));
    }
    Ok(LearnOptions {
        grad: grad.map(str::parse).transpose().map_err(parse_err)?,
        optimizer: optimizer.map(str::parse).transpose().map_err(parse_err)?,
        lr,
        iters,
        backward: backward.parse().map_err(parse_err)?,
        solver: solver.map(solver_kind).transpose()?,
        loss_tol,
        param_tol,
        ..Default::default()
    })
}

/// Learns every robot's parameters from ``demos``, starting from the scenario's ``init``
/// values (paper Algorithm 1: forward Nash solve, differentiated KKT backward, projected
/// update). Keywords left at ``None`` take the scenario's ``[learning]`` values, as on the
/// command line: ``grad`` (``local``/``full``), ``optimizer`` (``gd``/``adam``/
/// ``gauss-newton``), ``iters``, ``lr``, ``solver``; ``backward``: ``direct``,
/// ``network-flow``, ``network-flow-plain``, ``block-jacobi``. ``callback(record)`` is
/// called after every iteration and may return ``False`` to stop. Releases the GIL; Ctrl-C
/// stops within one iteration (``KeyboardInterrupt``).
#[pyfunction]
#[pyo3(signature = (scenario, demos, grad = None, optimizer = None, iters = None, lr = None,
    backward = "direct", solver = None, callback = None, loss_tol = 0.0, param_tol = 0.0))]
#[allow(clippy::too_many_arguments)]
pub fn learn(
    py: Python<'_>,
    scenario: &PyScenario,
    demos: &PyDemonstrations,
    grad: Option<&str>,
    optimizer: Option<&str>,
    iters: Option<usize>,
    lr: Option<f64>,
    backward: &str,
    solver: Option<&str>,
    callback: Option<Py<PyAny>>,
    loss_tol: f64,
    param_tol: f64,
) -> PyResult<PyLearnResult> {
    let opts = options(
        grad, optimizer, iters, lr, backward, solver, loss_tol, param_tol,
    )?;
    let sc = scenario.inner.clone();
    let mut settings = opts.settings(&sc);
    if !demos.has_controls {
        settings.weights.control = 0.0;
    }
    let data = demos.for_game(&sc.game)?;
    let origin = scenario.origin.clone();
    let mut err = None;
    let learned = py.detach(|| {
        let mut observer = |rec: &IterationRecord| observe(callback.as_ref(), &mut err, rec);
        pipeline::learn(
            &sc,
            &origin,
            data,
            DemoSource::default(),
            &settings,
            &mut observer,
        )
    });
    if let Some(e) = err {
        return Err(e);
    }
    let learned = learned.map_err(solver_error)?;
    PyLearnResult::new(&scenario.inner, &scenario.origin, learned)
}

/// The learned scenario: the scenario's text with the learned values, parsed back.
fn learned_scenario(sc: &Scenario, origin: &str, params: &[Vec<f64>]) -> PyResult<PyScenario> {
    let header = format!("# Learned by d3g (Python) from {origin}.\n");
    let text = scenario::rewrite(sc, params, &header);
    let origin = format!("{origin} (learned)");
    let inner = scenario::parse(&text, &origin).map_err(crate::errors::scenario_error)?;
    Ok(PyScenario { inner, origin })
}

/// What ``d3g.learn`` returns.
#[pyclass(name = "LearnResult", module = "d3g", frozen)]
pub struct PyLearnResult {
    scenario: PyScenario,
    learned: PyScenario,
    result: Learned,
}

impl PyLearnResult {
    fn new(sc: &Scenario, origin: &str, result: Learned) -> PyResult<Self> {
        Ok(PyLearnResult {
            scenario: PyScenario {
                inner: sc.clone(),
                origin: origin.to_string(),
            },
            learned: learned_scenario(sc, origin, &result.result.params)?,
            result,
        })
    }
}

#[pymethods]
impl PyLearnResult {
    /// One dict per evaluation (iteration 0 is the initial guess): see ``d3g.learn``'s
    /// callback.
    #[getter]
    fn history<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let out = PyList::empty(py);
        for r in &self.result.result.history {
            out.append(iteration_dict(py, r)?)?;
        }
        Ok(out)
    }

    /// Every parameter as in ``Scenario.parameters()``, ``value`` the learned one (and
    /// ``true``: the scenario's).
    #[getter]
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let sc = &self.scenario.inner;
        param_list(py, &sc.game, &sc.init, Some(&self.result.result.params))
    }

    /// The scenario with the learned values (``learned.to_toml()`` is the learned.toml the
    /// command line writes, up to its header).
    #[getter]
    fn learned(&self) -> PyScenario {
        self.learned.clone()
    }

    /// Why learning stopped: ``max_iterations``, ``loss_tolerance``, ``parameter_change``,
    /// ``interrupted`` (the callback returned False) or ``solver_failure``.
    #[getter]
    fn status(&self) -> String {
        stop_name(self.result.result.stop)
    }

    /// Every solve converged at the end (forward, backward and the fit solves).
    #[getter]
    fn converged(&self) -> bool {
        self.result.converged()
    }

    /// The learn.json record of the command line (settings, loss, parameters, timing,
    /// statuses) as a dict.
    #[getter]
    fn record<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        record(py, &self.result.record)
    }

    /// The learned game's equilibrium from the first demonstration's start:
    /// ``(states, controls)`` shaped as ``Solution.states``/``controls``.
    fn fit<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let fit = self
            .result
            .fits
            .first()
            .ok_or_else(|| solver_error("no fit equilibrium"))?;
        motion_to_py(py, &self.scenario.inner.game, &fit.motion)
    }

    fn __repr__(&self) -> String {
        let rec = &self.result.record;
        format!(
            "LearnResult(status={:?}, iterations={}, loss {:.3e} -> {:.3e}, max relative error {:.2e})",
            rec.stop, rec.iterations, rec.loss.initial, rec.loss.last, rec.max_relative_error
        )
    }
}

/// The whole ``d3g run`` experiment: demonstrations from the true parameters, learning
/// from ``init``, the reproduced motion and the ``[generalize]`` scene; returns the
/// report.json record as a dict. With ``out`` (a directory) writes demos.csv, learned.toml,
/// learn.json and report.json there (figures are drawn by the command-line tool). Keywords
/// as in ``d3g.learn`` and ``Scenario.demonstrations``; ``None`` takes the scenario's
/// ``[learning]`` value.
#[pyfunction]
#[pyo3(signature = (name_or_path, out = None, count = None, noise = None, seed = None,
    perturbation = None, grad = None, optimizer = None, iters = None, lr = None,
    backward = "direct", solver = None))]
#[allow(clippy::too_many_arguments)]
pub fn run<'py>(
    py: Python<'py>,
    name_or_path: &str,
    out: Option<PathBuf>,
    count: Option<usize>,
    noise: Option<f64>,
    seed: Option<u64>,
    perturbation: Option<f64>,
    grad: Option<&str>,
    optimizer: Option<&str>,
    iters: Option<usize>,
    lr: Option<f64>,
    backward: &str,
    solver: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let (sc, origin) = load(name_or_path)?;
    let spec = DemoOptions {
        count,
        noise,
        seed,
        perturbation,
    }
    .spec(&sc);
    let settings = options(grad, optimizer, iters, lr, backward, solver, 0.0, 0.0)?.settings(&sc);
    let mut err = None;
    let exp = py.detach(|| {
        let mut observer = |rec: &IterationRecord| observe(None, &mut err, rec);
        pipeline::experiment(&sc, &origin, &spec, &settings, &mut observer)
    });
    if let Some(e) = err {
        return Err(e);
    }
    let exp = exp.map_err(solver_error)?;
    let Some(dir) = out else {
        return record(py, &exp.report(&origin, Vec::new()));
    };
    let files = write_run(&sc, &origin, &exp, &dir)?;
    record(py, &exp.report(&origin, files))
}

/// Writes a run's data files into `dir`; returns their names.
fn write_run(
    sc: &Scenario,
    origin: &str,
    exp: &pipeline::Experiment,
    dir: &std::path::Path,
) -> PyResult<Vec<String>> {
    let io =
        |e: std::io::Error| solver_error(format!("cannot write into `{}`: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    let learned = &exp.learned;
    d3g_formats::write(&dir.join("demos.csv"), &sc.name, &sc.game, &learned.demos)
        .map_err(crate::errors::format_error)?;
    let toml = learned_scenario(sc, origin, &learned.result.params)?
        .inner
        .text()
        .to_string();
    std::fs::write(dir.join("learned.toml"), toml).map_err(io)?;
    let files: Vec<String> = ["demos.csv", "learned.toml", "learn.json", "report.json"]
        .map(String::from)
        .to_vec();
    let mut rec = learned.record.clone();
    rec.files = files[..3].to_vec();
    std::fs::write(dir.join("learn.json"), json_text(&rec)?).map_err(io)?;
    let report = json_text(&exp.report(origin, files.clone()))?;
    std::fs::write(dir.join("report.json"), report).map_err(io)?;
    Ok(files)
}

/// Pretty JSON text of a record, with a final newline (as the command line writes it).
fn json_text<T: serde::Serialize>(value: &T) -> PyResult<String> {
    let mut s = serde_json::to_string_pretty(value).map_err(solver_error)?;
    s.push('\n');
    Ok(s)
}
