//! `d3g.learn` (paper Algorithm 1 over the library's learning stage), `d3g.LearnResult`,
//! and `d3g.run` (the whole `d3g run` experiment).

use crate::convert::{motion_to_py, record};
use crate::demos::PyDemonstrations;
use crate::errors::{format_error, solver_error, value_error};
use crate::scenario::{load, param_list, solver_kind, PyScenario};
use crate::worker;
use d3g::learn::IterationRecord;
use d3g::pipeline::report::stop_name;
use d3g::pipeline::{self, DemoOptions, LearnOptions, Learned};
use d3g::scenario::{self, Scenario};
use d3g_formats::outdir::{Input, OutDirError, OutDirErrorKind, OutFolder, Rules};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList};
use std::path::{Path, PathBuf};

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

/// The user's callback as the worker's record handler: called on the calling thread with
/// each iteration's dict; returning ``False`` stops learning.
fn callback_handler(
    callback: &Py<PyAny>,
) -> impl FnMut(Python<'_>, &IterationRecord) -> PyResult<bool> + '_ {
    move |py, rec| {
        let v = callback.call1(py, (iteration_dict(py, rec)?,))?;
        Ok(!v.bind(py).cast::<PyBool>().is_ok_and(|b| !b.is_true()))
    }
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
    loss_stall: f64,
    step_rule: Option<&str>,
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
        loss_stall,
        step_rule: step_rule.map(str::parse).transpose().map_err(parse_err)?,
        ..Default::default()
    })
}

/// A Python value as a TOML value (what an ``observe`` dict holds: strings, booleans,
/// numbers, lists and dicts).
fn toml_value(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    use pyo3::types::{PyFloat, PyInt, PyString};
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(toml::Value::Boolean(b.is_true()));
    }
    if v.cast::<PyInt>().is_ok() {
        return Ok(toml::Value::Integer(v.extract()?));
    }
    if v.cast::<PyFloat>().is_ok() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(toml::Value::String(s.to_string()));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| value_error(format!("observe: {key}: keys must be strings")))?;
            let sub = format!("{key}.{k}");
            t.insert(k, toml_value(&x, &sub)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if let Ok(l) = v.cast::<PyList>() {
        return l
            .iter()
            .enumerate()
            .map(|(i, x)| toml_value(&x, &format!("{key}[{i}]")))
            .collect::<PyResult<Vec<_>>>()
            .map(toml::Value::Array);
    }
    Err(value_error(format!(
        "observe: {key}: expected a string, boolean, number, list or dict"
    )))
}

/// The scenario with the ``observe`` (a dict, or an inline TOML table as text) and
/// ``unknown_x0`` keywords written into its ``[learning]`` settings.
fn with_imperfect(
    mut sc: Scenario,
    observe: Option<&Bound<'_, PyAny>>,
    unknown_x0: Option<Vec<String>>,
) -> PyResult<Scenario> {
    if let Some(o) = observe {
        let text = match o.extract::<String>() {
            Ok(s) => s,
            Err(_) => toml_value(o, "observe")?.to_string(),
        };
        sc.learning.observe = scenario::parse_observation(&text, "observe=", &sc.game)
            .map_err(crate::errors::scenario_error)?;
    }
    if let Some(names) = unknown_x0 {
        sc.learning.unknown_x0 =
            scenario::parse_unknown_x0(&names.join(","), "unknown_x0=", &sc.game)
                .map_err(crate::errors::scenario_error)?;
    }
    Ok(sc)
}

/// Learns every robot's parameters from ``demos``, starting from the scenario's ``init``
/// values (paper Algorithm 1: forward Nash solve, differentiated KKT backward, projected
/// update).
///
/// Defaults: ``grad="local"`` (each robot's own loss, the paper's), ``optimizer=
/// "gauss-newton"`` (per-robot Levenberg–Marquardt; needs ``grad="local"``),
/// ``backward="direct"`` (one sparse LU), ``solver="newton"``; ``iters`` and ``lr`` default
/// to the scenario's ``[learning]`` values. Passing ``None`` for ``grad``, ``optimizer`` or
/// ``solver`` takes the scenario's ``[learning]`` value, which is what the command line's
/// ``d3g learn`` does when a flag is left out (the library's defaults there are ``full``
/// and ``adam``). Names: ``grad`` ``local``/``full``; ``optimizer`` ``gd``/``adam``/
/// ``gauss-newton``; ``backward`` ``direct``, ``network-flow``, ``network-flow-plain``,
/// ``block-jacobi``; ``solver`` ``newton``, ``best-response``, ``gradient-play``.
///
/// ``callback(record)`` is called (on the calling thread) after every iteration and may
/// return ``False`` to stop. Learning runs on a worker thread with the GIL released;
/// Ctrl-C stops it within one iteration (a ``newton`` forward solve within one Newton
/// step) and raises ``KeyboardInterrupt``.
///
/// ``observe`` (a dict or an inline TOML table, the keys of ``[learning] observe``)
/// replaces the scenario's observation model: the demonstrations are masked with it and
/// its noise gives the loss weights. ``unknown_x0`` (state names, e.g. ``["v",
/// "heading"]``) are learned per demonstration; ``LearnResult.initial_states`` has them.
#[pyfunction]
#[pyo3(signature = (scenario, demos, grad = Some("local"), optimizer = Some("gauss-newton"),
    iters = None, lr = None, backward = "direct", solver = Some("newton"), callback = None,
    loss_tol = 0.0, param_tol = d3g::learn::DEFAULT_PARAM_TOL,
    loss_stall = d3g::learn::DEFAULT_LOSS_STALL, step_rule = None, observe = None,
    unknown_x0 = None))]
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
    loss_stall: f64,
    step_rule: Option<&str>,
    observe: Option<Bound<'_, PyAny>>,
    unknown_x0: Option<Vec<String>>,
) -> PyResult<PyLearnResult> {
    let opts = options(
        grad, optimizer, iters, lr, backward, solver, loss_tol, param_tol, loss_stall, step_rule,
    )?;
    let sc = with_imperfect(scenario.inner.clone(), observe.as_ref(), unknown_x0)?;
    let mut settings = opts.settings(&sc);
    if !demos.has_controls {
        settings.weights.control = 0.0;
    }
    let data = demos.for_game(&sc.game)?;
    let origin = &scenario.origin;
    let source = demos.source.clone();
    let mut handler = callback.as_ref().map(callback_handler);
    let on_record = handler.as_mut().map(|h| h as worker::OnRecord<'_>);
    let learned = worker::run(py, on_record, |observer| {
        pipeline::learn(&sc, origin, data, source, &settings, observer)
    })?
    .map_err(solver_error)?;
    PyLearnResult::new(&scenario.inner, &scenario.origin, learned)
}

/// The learned scenario: learned.toml as the command line writes it (the library's
/// [`Learned::learned_toml`]), parsed back.
fn learned_scenario(sc: &Scenario, origin: &str, learned: &Learned) -> PyResult<PyScenario> {
    let text = learned.learned_toml(sc);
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
            learned: learned_scenario(sc, origin, &result)?,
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

    /// The scenario with the learned values: ``learned.to_toml()`` is the learned.toml the
    /// command line writes for the same run, byte for byte.
    #[getter]
    fn learned(&self) -> PyScenario {
        self.learned.clone()
    }

    /// Why learning stopped: ``max_iterations``, ``loss_tolerance``, ``parameter_change``,
    /// ``loss_stagnation``, ``interrupted`` (the callback returned False),
    /// ``solver_failure``, or (the safe step rule refused even the shortest step)
    /// ``forward_not_converged``, ``backward_not_converged``, ``loss_increase``.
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

    /// The learned initial-state components (``unknown_x0``): one dict per demonstration
    /// and robot, ``demo``, ``robot``, ``names``, ``guess``, ``learned`` (empty if none).
    #[getter]
    fn initial_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        record(py, &self.result.record.initial_states)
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
/// report.json record as a dict. With ``out`` (a directory) writes the data files of
/// ``d3g run`` there, with the same encoders: demos.csv, learned.toml, history.csv,
/// learn.json and report.json (the figures, PNG/SVG/GIF, are drawn by the command-line
/// tool only). Keywords as in ``d3g.learn`` and ``Scenario.demonstrations``, except that
/// every one left at ``None`` takes the scenario's ``[learning]`` value, as ``d3g run``
/// does. Runs on a worker thread with the GIL released; Ctrl-C raises
/// ``KeyboardInterrupt`` within one iteration (and writes nothing). ``observe`` and
/// ``unknown_x0`` as in ``d3g.learn`` (the generated demonstrations get the observation's
/// mask and noise). ``out`` follows the rules of the command line's ``-o``: ValueError,
/// before any work, when it holds the scenario file, is the working directory or a parent
/// of it, or holds files d3g did not write (``force=True`` writes beside them; d3g never
/// removes or replaces them); d3g's own earlier files there are replaced.
#[pyfunction]
#[pyo3(signature = (name_or_path, out = None, count = None, noise = None, seed = None,
    perturbation = None, grad = None, optimizer = None, iters = None, lr = None,
    backward = "direct", solver = None, observe = None, unknown_x0 = None, force = false,
    step_rule = None))]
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
    observe: Option<Bound<'py, PyAny>>,
    unknown_x0: Option<Vec<String>>,
    force: bool,
    step_rule: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let (sc, origin) = load(name_or_path)?;
    let sc = with_imperfect(sc, observe.as_ref(), unknown_x0)?;
    let spec = DemoOptions {
        count,
        noise,
        seed,
        perturbation,
    }
    .spec(&sc);
    let settings = options(
        grad,
        optimizer,
        iters,
        lr,
        backward,
        solver,
        0.0,
        d3g::learn::DEFAULT_PARAM_TOL,
        d3g::learn::DEFAULT_LOSS_STALL,
        step_rule,
    )?
    .settings(&sc);
    // The folder is checked (and locked) before any work, by the command line's rules.
    let folder = match &out {
        Some(dir) => Some(begin_out(dir, name_or_path, force)?),
        None => None,
    };
    let exp = worker::run(py, None, |observer| {
        pipeline::experiment(&sc, &origin, &spec, &settings, observer)
    })?
    .map_err(solver_error)?;
    let Some(folder) = folder else {
        return record(py, &exp.report(&origin, Vec::new()));
    };
    let mut exp = exp;
    let files = write_run(&sc, &origin, &mut exp, &folder)?;
    folder.commit().map_err(out_dir_error)?;
    record(py, &exp.report(&origin, files))
}

/// Opens `out=` as the command line opens `-o`: refused (ValueError) when it holds the
/// scenario file, is the working directory or a parent of it, or holds files d3g did not
/// write without `force=True`; d3g's earlier files there are replaced, no others.
fn begin_out(dir: &Path, scenario: &str, force: bool) -> PyResult<OutFolder> {
    let path = Path::new(scenario);
    let inputs: Vec<Input> = path
        .is_file()
        .then_some(Input {
            path,
            what: "scenario file",
        })
        .into_iter()
        .collect();
    let rules = Rules {
        kind: "",
        force,
        force_hint: "force=True",
    };
    OutFolder::begin(dir, &inputs, rules).map_err(out_dir_error)
}

/// An output-folder error: a refusal is a `ValueError`, anything else an `OSError`.
fn out_dir_error(e: OutDirError) -> PyErr {
    match e.kind {
        OutDirErrorKind::Refused => value_error(e.message),
        _ => pyo3::exceptions::PyOSError::new_err(e.message),
    }
}

/// The data files of ``d3g run``, in the order its records list them (the figures between
/// learn.json and report.json are the command line's only).
const RUN_FILES: [&str; 5] = [
    "demos.csv",
    "learned.toml",
    "history.csv",
    "learn.json",
    "report.json",
];

/// Writes a run's data files into `dir` (each atomically, with the encoders the command
/// line uses); returns their names for report.json.
fn write_run(
    sc: &Scenario,
    origin: &str,
    exp: &mut pipeline::Experiment,
    folder: &OutFolder,
) -> PyResult<Vec<String>> {
    let fail = |what: &str, e: String| solver_error(format!("cannot write `{what}`: {e}"));
    let dir = folder.path();
    let write = |name: &str, bytes: &[u8]| {
        d3g_formats::write_atomic(&dir.join(name), bytes).map_err(format_error)
    };
    let learned = &mut exp.learned;
    d3g_formats::write(&dir.join(RUN_FILES[0]), &sc.name, &sc.game, &learned.demos)
        .map_err(format_error)?;
    // As `d3g run`: the record says where the generated demonstrations were written.
    let demo_file = folder.target().join(RUN_FILES[0]);
    learned.record.demos.file = Some(demo_file.display().to_string());
    write(RUN_FILES[1], learned.learned_toml(sc).as_bytes())?;
    let csv = d3g_formats::records::history_csv(&sc.game, &learned.result.history)
        .map_err(|e| fail(RUN_FILES[2], e))?;
    write(RUN_FILES[2], &csv)?;
    learned.record.files = RUN_FILES[..4].iter().map(|s| s.to_string()).collect();
    let json =
        d3g_formats::records::json_bytes(&learned.record).map_err(|e| fail(RUN_FILES[3], e))?;
    write(RUN_FILES[3], &json)?;
    let files: Vec<String> = RUN_FILES.map(String::from).to_vec();
    let json = d3g_formats::records::json_bytes(&exp.report(origin, files.clone()))
        .map_err(|e| fail(RUN_FILES[4], e))?;
    write(RUN_FILES[4], &json)?;
    Ok(files)
}
