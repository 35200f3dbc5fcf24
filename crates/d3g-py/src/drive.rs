//! `d3g.drive` (the team driven closed loop by its game in the built-in plant, as
//! `d3g drive` without the files) and `d3g.DriveResult`.

use crate::convert::{record, to_numpy, trajectories_to_py};
use crate::errors::{solver_error, value_error};
use crate::scenario::{load, PyScenario};
use crate::worker;
use d3g::drive::{
    drive as drive_team, drive_game, DriveOptions, DriveRun, HorizonRule, Kill, PlantOptions,
    Scene, StepRecord,
};
use d3g::scenario::{self, Scenario};
use d3g::Game;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyString};
use std::path::PathBuf;

/// `value` as a whole number ≥ `min`, else a ValueError naming `name`.
fn int_arg(value: &Bound<'_, PyAny>, name: &str, min: u64) -> PyResult<u64> {
    let n = if value.is_instance_of::<PyBool>() {
        None
    } else {
        value.extract::<u64>().ok().filter(|&n| n >= min)
    };
    n.ok_or_else(|| {
        value_error(format!(
            "{name} must be a whole number ≥ {min}, got {}",
            repr(value)
        ))
    })
}

/// `int_arg` as a count of steps.
fn usize_arg(value: &Bound<'_, PyAny>, name: &str, min: u64) -> PyResult<usize> {
    let n = int_arg(value, name, min)?;
    usize::try_from(n).map_err(|_| value_error(format!("{name} is too large, got {n}")))
}

/// `value` as a finite number accepted by `ok`, else a ValueError: `name must be what`.
fn float_arg(
    value: &Bound<'_, PyAny>,
    name: &str,
    what: &str,
    ok: impl Fn(f64) -> bool,
) -> PyResult<f64> {
    let x = if value.is_instance_of::<PyBool>() {
        None
    } else {
        value
            .extract::<f64>()
            .ok()
            .filter(|&x| x.is_finite() && ok(x))
    };
    x.ok_or_else(|| value_error(format!("{name} must be {what}, got {}", repr(value))))
}

/// Python's `repr` of `value` (for messages).
fn repr(value: &Bound<'_, PyAny>) -> String {
    value
        .repr()
        .map_or_else(|_| "?".into(), |r| r.to_string_lossy().into_owned())
}

/// `horizon=`: ``"shrinking"`` or a number of steps ≥ 1 (an int or its digits).
fn horizon_arg(value: &Bound<'_, PyAny>) -> PyResult<HorizonRule> {
    let bad = || {
        value_error(format!(
            "horizon must be \"shrinking\" or a number of steps ≥ 1, got {}",
            repr(value)
        ))
    };
    if let Ok(s) = value.cast::<PyString>() {
        let text: String = s.extract()?;
        return text.trim().parse().map_err(|_| bad());
    }
    usize_arg(value, "horizon", 1)
        .map(HorizonRule::Fixed)
        .map_err(|_| bad())
}

/// One `kill=` entry: ``(robot, step)`` or ``"ROBOT@STEP"``.
fn kill_item(item: &Bound<'_, PyAny>) -> Option<Kill> {
    if let Ok(s) = item.cast::<PyString>() {
        return s.extract::<String>().ok()?.parse().ok();
    }
    match item.extract::<Vec<Bound<'_, PyAny>>>().ok()?.as_slice() {
        [robot, step] => Some(Kill {
            robot: usize_arg(robot, "kill", 0).ok()?,
            step: usize_arg(step, "kill", 0).ok()?,
        }),
        _ => None,
    }
}

/// `kill=`: a list of ``(robot, step)`` pairs or ``"ROBOT@STEP"`` strings; one pair or
/// one string alone is one kill.
fn kills_arg(value: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<Kill>> {
    let Some(value) = value else {
        return Ok(Vec::new());
    };
    let bad = || {
        value_error(format!(
            "kill must be a list of (robot, step) pairs or \"ROBOT@STEP\" strings \
             (e.g. [(2, 20)] or [\"2@20\"]), got {}",
            repr(value)
        ))
    };
    if value.is_instance_of::<PyString>() {
        return kill_item(value).map(|k| vec![k]).ok_or_else(bad);
    }
    let items: Vec<Bound<'_, PyAny>> = value.extract().map_err(|_| bad())?;
    let ints = items.len() == 2 && items.iter().all(|i| usize_arg(i, "kill", 0).is_ok());
    if ints {
        return kill_item(value).map(|k| vec![k]).ok_or_else(bad);
    }
    items.iter().map(|i| kill_item(i).ok_or_else(bad)).collect()
}

/// The keywords of `d3g.drive` as given (before checking).
struct DriveKeywords<'a, 'py> {
    replanner: &'a str,
    horizon: &'a Bound<'py, PyAny>,
    steps: Option<&'a Bound<'py, PyAny>>,
    replan_every: &'a Bound<'py, PyAny>,
    budget_ms: Option<&'a Bound<'py, PyAny>>,
    noise: &'a Bound<'py, PyAny>,
    measurement_noise: &'a Bound<'py, PyAny>,
    mismatch: &'a Bound<'py, PyAny>,
    delay: &'a Bound<'py, PyAny>,
    substeps: &'a Bound<'py, PyAny>,
    seed: &'a Bound<'py, PyAny>,
    kill: Option<&'a Bound<'py, PyAny>>,
    goal_tolerance: &'a Bound<'py, PyAny>,
    sweep: &'a str,
    max_rounds: &'a Bound<'py, PyAny>,
    park: bool,
}

impl DriveKeywords<'_, '_> {
    /// The library's options, every value checked with its keyword named (as the CLI's
    /// flags are).
    fn options(&self) -> PyResult<DriveOptions> {
        let positive = |v: &Bound<'_, PyAny>, name: &str| {
            float_arg(v, name, "a finite number > 0", |x| x > 0.0)
        };
        let non_negative = |v: &Bound<'_, PyAny>, name: &str| {
            float_arg(v, name, "a finite number ≥ 0", |x| x >= 0.0)
        };
        Ok(DriveOptions {
            replanner: self.replanner.parse().map_err(|_| {
                value_error(format!(
                    "replanner must be \"best-response\", \"local\" or \"newton\", got {:?}",
                    self.replanner
                ))
            })?,
            horizon: horizon_arg(self.horizon)?,
            steps: self.steps.map(|s| usize_arg(s, "steps", 1)).transpose()?,
            replan_every: usize_arg(self.replan_every, "replan_every", 1)?,
            budget_ms: self
                .budget_ms
                .map(|b| positive(b, "budget_ms"))
                .transpose()?,
            max_rounds: usize_arg(self.max_rounds, "max_rounds", 1)?,
            sweep: self.sweep.parse().map_err(|_| {
                value_error(format!(
                    "sweep must be \"colored\" or \"jacobi\", got {:?}",
                    self.sweep
                ))
            })?,
            goal_tolerance: positive(self.goal_tolerance, "goal_tolerance")?,
            plant: PlantOptions {
                substeps: usize_arg(self.substeps, "substeps", 1)?,
                noise: non_negative(self.noise, "noise")?,
                measurement_noise: non_negative(self.measurement_noise, "measurement_noise")?,
                mismatch: float_arg(self.mismatch, "mismatch", "a fraction in (-1, 10)", |x| {
                    x > -1.0 && x < 10.0
                })?,
                delay: usize_arg(self.delay, "delay", 0)?,
                seed: int_arg(self.seed, "seed", 0)?,
                limits: true,
            },
            kills: kills_arg(self.kill)?,
            park: self.park,
            ..DriveOptions::default()
        })
    }
}

/// A library message about options with the CLI's `--flag-name`s as the keywords'
/// `flag_name`s.
fn keyword_message(msg: &str) -> String {
    let mut out = String::with_capacity(msg.len());
    let mut rest = msg;
    while let Some(at) = rest.find("--") {
        out.push_str(&rest[..at]);
        let after = &rest[at + 2..];
        let end = after
            .find(|c: char| !(c.is_ascii_lowercase() || c == '-'))
            .unwrap_or(after.len());
        out.push_str(&after[..end].replace('-', "_"));
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// The scenario to drive: a `Scenario`, or a built-in name or TOML path.
fn scenario_arg(value: &Bound<'_, PyAny>) -> PyResult<(Scenario, String)> {
    if let Ok(sc) = value.cast::<PyScenario>() {
        let sc = sc.get();
        return Ok((sc.inner.clone(), sc.origin.clone()));
    }
    let spec: PathBuf = value.extract().map_err(|_| {
        value_error(format!(
            "scenario must be a d3g.Scenario, a built-in name or a TOML path, got {}",
            repr(value)
        ))
    })?;
    load(&spec.to_string_lossy())
}

/// `learned=`: a learned.toml path or a `Scenario` (e.g. `LearnResult.learned`).
fn learned_arg(value: &Bound<'_, PyAny>) -> PyResult<(Scenario, String)> {
    if let Ok(sc) = value.cast::<PyScenario>() {
        let sc = sc.get();
        return Ok((sc.inner.clone(), sc.origin.clone()));
    }
    let path: PathBuf = value.extract().map_err(|_| {
        value_error(format!(
            "learned must be a path to a learned.toml or a d3g.Scenario, got {}",
            repr(value)
        ))
    })?;
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(&path)
        .map_err(|e| value_error(format!("learned: cannot read `{origin}`: {e}")))?;
    let sc = scenario::parse(&text, &origin).map_err(crate::errors::scenario_error)?;
    Ok((sc, origin))
}

/// The game the robots drive: the scenario's scene or its generalisation scene, with the
/// learned parameters if given.
fn game_arg(sc: &Scenario, learned: Option<&Bound<'_, PyAny>>, generalize: bool) -> PyResult<Game> {
    let learned = learned.map(learned_arg).transpose()?;
    let scene = if generalize {
        Scene::Generalize
    } else {
        Scene::Scenario
    };
    drive_game(sc, learned.as_ref().map(|(l, o)| (l, o.as_str())), scene).map_err(|e| {
        let key = if learned.is_some() {
            "learned"
        } else {
            "generalize"
        };
        value_error(format!("{key}: {e}"))
    })
}

/// Drives the team closed loop with its game in the built-in plant, as ``d3g drive``
/// (without its files): every step each live robot measures, re-plans with its
/// neighbours over the horizon and applies its plan's next control; the step-0 plan is
/// also played open loop against the same noise. Keywords and defaults are the command
/// line's flags (``replanner`` ``best-response``/``local``/``newton``; ``horizon``
/// ``"shrinking"`` or a number of steps; ``kill`` a list of ``(robot, step)`` or
/// ``"ROBOT@STEP"``; ``park=False`` is ``--no-park``; ``learned`` a learned.toml path or
/// a ``Scenario``; ``generalize`` drives the ``[generalize]`` scene). A bad value raises
/// ValueError naming the keyword; an initial plan that cannot be solved raises
/// SolverError. Runs with the GIL released; Ctrl-C raises ``KeyboardInterrupt``.
#[pyfunction]
#[pyo3(signature = (scenario, replanner = "best-response", horizon = None, steps = None,
    replan_every = None, budget_ms = None, noise = None, measurement_noise = None,
    mismatch = None, delay = None, substeps = None, seed = None, kill = None,
    goal_tolerance = None, sweep = "colored", max_rounds = None, park = true,
    learned = None, generalize = false),
    text_signature = "(scenario, replanner='best-response', horizon='shrinking', steps=None, \
    replan_every=1, budget_ms=None, noise=0.0, measurement_noise=0.0, mismatch=0.0, delay=0, \
    substeps=10, seed=0, kill=None, goal_tolerance=0.05, sweep='colored', max_rounds=200, \
    park=True, learned=None, generalize=False)")]
#[allow(clippy::too_many_arguments)]
pub fn drive<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    replanner: &str,
    horizon: Option<Bound<'py, PyAny>>,
    steps: Option<Bound<'py, PyAny>>,
    replan_every: Option<Bound<'py, PyAny>>,
    budget_ms: Option<Bound<'py, PyAny>>,
    noise: Option<Bound<'py, PyAny>>,
    measurement_noise: Option<Bound<'py, PyAny>>,
    mismatch: Option<Bound<'py, PyAny>>,
    delay: Option<Bound<'py, PyAny>>,
    substeps: Option<Bound<'py, PyAny>>,
    seed: Option<Bound<'py, PyAny>>,
    kill: Option<Bound<'py, PyAny>>,
    goal_tolerance: Option<Bound<'py, PyAny>>,
    sweep: &str,
    max_rounds: Option<Bound<'py, PyAny>>,
    park: bool,
    learned: Option<Bound<'py, PyAny>>,
    generalize: bool,
) -> PyResult<PyDriveResult> {
    let or =
        |v: &Option<Bound<'py, PyAny>>, default: Bound<'py, PyAny>| v.clone().unwrap_or(default);
    let int = |n: u64| -> PyResult<Bound<'py, PyAny>> { Ok(n.into_pyobject(py)?.into_any()) };
    let float = |x: f64| -> PyResult<Bound<'py, PyAny>> { Ok(x.into_pyobject(py)?.into_any()) };
    let shrinking = PyString::new(py, "shrinking").into_any();
    let keywords = DriveKeywords {
        replanner,
        horizon: &or(&horizon, shrinking),
        steps: steps.as_ref(),
        replan_every: &or(&replan_every, int(1)?),
        budget_ms: budget_ms.as_ref(),
        noise: &or(&noise, float(0.0)?),
        measurement_noise: &or(&measurement_noise, float(0.0)?),
        mismatch: &or(&mismatch, float(0.0)?),
        delay: &or(&delay, int(0)?),
        substeps: &or(&substeps, int(10)?),
        seed: &or(&seed, int(0)?),
        kill: kill.as_ref(),
        goal_tolerance: &or(&goal_tolerance, float(0.05)?),
        sweep,
        max_rounds: &or(&max_rounds, int(200)?),
        park,
    };
    let options = keywords.options()?;
    let (sc, _origin) = scenario_arg(scenario)?;
    let game = game_arg(&sc, learned.as_ref(), generalize)?;
    options
        .validate(&game)
        .map_err(|e| value_error(keyword_message(&e)))?;
    let run = worker::run(py, None, |_| drive_team(&game, &options))?.map_err(solver_error)?;
    Ok(PyDriveResult { game, run })
}

/// What ``d3g.drive`` returns.
#[pyclass(name = "DriveResult", module = "d3g", frozen)]
pub struct PyDriveResult {
    game: Game,
    run: DriveRun,
}

#[pymethods]
impl PyDriveResult {
    /// The executed motion ``(states, controls)``: ``(m, steps+1, n)`` true states and
    /// ``(m, steps, n_u)`` applied controls (lists per robot if dimensions differ).
    #[getter]
    fn executed<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        trajectories_to_py(py, &self.game, &self.run.executed)
    }

    /// The step-0 plan ``(states, controls)`` over its horizon (``(m, H+1, n)``,
    /// ``(m, H, n_u)``).
    #[getter]
    fn plan<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        trajectories_to_py(py, &self.game, &self.run.plan)
    }

    /// The step-0 plan's controls played open loop in the same plant, shaped as
    /// ``executed``.
    #[getter]
    fn open_loop<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        trajectories_to_py(py, &self.game, &self.run.open_loop)
    }

    /// One row per robot and step, as columns: ``robot``, ``step``, ``rounds`` (int64
    /// arrays), ``solve_ms`` (float64) and ``status`` (list of str: ``planned``,
    /// ``played``, ``miss: REASON``, ``lost``, ``parked``).
    #[getter]
    fn records<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let recs = &self.run.records;
        let n = recs.len();
        let ints = |f: &dyn Fn(&StepRecord) -> usize| -> PyResult<Bound<'py, PyAny>> {
            let v: Vec<f64> = recs.iter().map(|r| f(r) as f64).collect();
            to_numpy(py, &[n], v)?.call_method1("astype", ("int64",))
        };
        let d = PyDict::new(py);
        d.set_item("robot", ints(&|r| r.robot)?)?;
        d.set_item("step", ints(&|r| r.step)?)?;
        d.set_item(
            "solve_ms",
            to_numpy(py, &[n], recs.iter().map(|r| r.solve_ms).collect())?,
        )?;
        d.set_item("rounds", ints(&|r| r.rounds)?)?;
        let status: Vec<&str> = recs.iter().map(|r| r.status.as_str()).collect();
        d.set_item("status", PyList::new(py, status)?)?;
        Ok(d)
    }

    /// drive.json of the command line as a dict (the same keys).
    #[getter]
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        record(py, &self.run.metrics)
    }

    /// Warnings about the drive (none yet).
    #[getter]
    fn warnings<'py>(&self, py: Python<'py>) -> Bound<'py, PyList> {
        PyList::empty(py)
    }

    fn __repr__(&self) -> String {
        let m = &self.run.metrics;
        format!(
            "DriveResult(steps={}, replanner={:?}, horizon={:?}, all_goals_reached={}, collisions={}, lost={})",
            m.steps,
            m.replanner,
            m.horizon,
            if m.executed.all_goals_reached { "True" } else { "False" },
            m.executed.collisions,
            m.lost.len()
        )
    }
}
