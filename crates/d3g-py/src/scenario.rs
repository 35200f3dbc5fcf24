//! `d3g.Scenario` (a built-in or a TOML scenario, its parameters, its forward solve) and
//! `d3g.Solution` (the equilibrium as numpy arrays).

use crate::convert::{self, motion_to_py, record};
use crate::demos::PyDemonstrations;
use crate::errors::{scenario_error, solver_error, value_error};
use crate::worker;
use d3g::demo::DemoSpec;
use d3g::forward::{self, ForwardSettings, Solution, SolverKind};
use d3g::kkt::{Kkt, Order};
use d3g::pipeline::experiment::generated_source;
use d3g::scenario::{self, Scenario};
use d3g::Game;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::Path;

/// Whether `spec` names a file rather than a built-in (as on the command line): it contains
/// a path separator, ends in `.toml`, or is an existing file.
fn is_path(spec: &str) -> bool {
    spec.contains('/')
        || spec.contains(std::path::MAIN_SEPARATOR)
        || spec.ends_with(".toml")
        || Path::new(spec).is_file()
}

/// A built-in scenario by name or a scenario file by path, and where it came from.
pub fn load(spec: &str) -> PyResult<(Scenario, String)> {
    if is_path(spec) {
        let text = std::fs::read_to_string(spec).map_err(|e| {
            crate::errors::ScenarioError::new_err(format!(
                "cannot read scenario file `{spec}`: {e}"
            ))
        })?;
        let sc = scenario::parse(&text, spec).map_err(scenario_error)?;
        return Ok((sc, spec.to_string()));
    }
    match scenario::builtin(spec) {
        Some(parsed) => Ok((parsed.map_err(scenario_error)?, format!("builtin:{spec}"))),
        None => {
            let names: Vec<&str> = scenario::builtins().iter().map(|(n, _)| *n).collect();
            Err(crate::errors::ScenarioError::new_err(format!(
                "unknown scenario `{spec}`: not a built-in (built-ins: {}) and no such file",
                names.join(", ")
            )))
        }
    }
}

/// The names of the built-in scenarios.
#[pyfunction]
pub fn builtins() -> Vec<&'static str> {
    scenario::builtins().iter().map(|(n, _)| *n).collect()
}

/// A solver name as the library spells it (`newton`, `best-response`, `gradient-play`).
pub fn solver_kind(name: &str) -> PyResult<SolverKind> {
    name.parse().map_err(|e: String| value_error(e))
}

/// A multi-robot dynamic game with its learning settings, from a built-in name, a TOML
/// file or TOML text. ``Scenario.load("lq-formation")``.
#[pyclass(name = "Scenario", module = "d3g", frozen)]
#[derive(Clone)]
pub struct PyScenario {
    /// The parsed scenario.
    pub inner: Scenario,
    /// `builtin:NAME`, the file path, or `<text>`.
    pub origin: String,
}

impl PyScenario {
    fn game(&self) -> &Game {
        &self.inner.game
    }
}

#[pymethods]
impl PyScenario {
    /// Loads a built-in scenario by name (see ``d3g.builtins()``) or a TOML file by path.
    /// Raises ``d3g.ScenarioError`` with the origin, the key and the reason.
    #[staticmethod]
    fn load(name_or_path: &str) -> PyResult<Self> {
        let (inner, origin) = load(name_or_path)?;
        Ok(PyScenario { inner, origin })
    }

    /// Parses scenario TOML text; ``origin`` names it in error messages.
    #[staticmethod]
    #[pyo3(signature = (text, origin = "<text>"))]
    fn from_toml(text: &str, origin: &str) -> PyResult<Self> {
        let inner = scenario::parse(text, origin).map_err(scenario_error)?;
        Ok(PyScenario {
            inner,
            origin: origin.to_string(),
        })
    }

    /// The scenario's TOML text (for a learned scenario: with the learned values).
    fn to_toml(&self) -> String {
        self.inner.text().to_string()
    }

    /// Scenario name.
    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }

    /// One-paragraph description.
    #[getter]
    fn description(&self) -> String {
        self.inner.description.clone()
    }

    /// Where the scenario came from: ``builtin:NAME``, a path or ``<text>``.
    #[getter]
    fn origin(&self) -> String {
        self.origin.clone()
    }

    /// Number of robots m.
    #[getter]
    fn robots(&self) -> usize {
        self.game().robots.len()
    }

    /// Horizon T (steps); trajectories have T+1 states and T controls.
    #[getter]
    fn horizon(&self) -> usize {
        self.game().horizon
    }

    /// Step length (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.game().dt
    }

    /// Per robot, its model's state names (``len`` = n_i).
    #[getter]
    fn state_names(&self) -> Vec<Vec<&'static str>> {
        self.game()
            .robots
            .iter()
            .map(|r| r.model.state_names().to_vec())
            .collect()
    }

    /// Per robot, its model's control names (``len`` = n_u_i).
    #[getter]
    fn control_names(&self) -> Vec<Vec<&'static str>> {
        self.game()
            .robots
            .iter()
            .map(|r| r.model.control_names().to_vec())
            .collect()
    }

    /// Every robot's initial state, ``(m, n)`` (a list of arrays if dimensions differ).
    #[getter]
    fn initial_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.game();
        if convert::homogeneous(g) && !g.robots.is_empty() {
            let data = g.robots.iter().flat_map(|r| r.x0.iter().copied()).collect();
            return convert::to_numpy(py, &[g.robots.len(), g.robots[0].n()], data);
        }
        let list = PyList::empty(py);
        for r in &g.robots {
            list.append(convert::to_numpy(py, &[r.n()], r.x0.clone())?)?;
        }
        Ok(list.into_any())
    }

    /// Every numeric parameter: dicts with ``robot``, ``name``, ``value``, ``learnable``,
    /// ``bounds`` (lower, upper) and ``init`` (learning's initial guess).
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        param_list(py, self.game(), &self.inner.init, None)
    }

    /// The open-loop Nash equilibrium from a cold start. ``solver``: ``newton``,
    /// ``best-response`` or ``gradient-play``; ``tol`` and ``max_iters`` override the
    /// solver's defaults. A non-convergence is a status, not an exception. Solves on a
    /// worker thread with the GIL released; Ctrl-C stops a ``newton`` solve within one
    /// iteration and raises ``KeyboardInterrupt`` (the distributed solvers are stopped
    /// when they return).
    #[pyo3(signature = (solver = "newton", tol = None, max_iters = None))]
    fn solve(
        &self,
        py: Python<'_>,
        solver: &str,
        tol: Option<f64>,
        max_iters: Option<usize>,
    ) -> PyResult<PySolution> {
        let mut settings =
            ForwardSettings::for_solver(solver_kind(solver)?).with_sweep(self.inner.learning.sweep);
        if let Some(t) = tol {
            settings = settings.with_tol(t);
        }
        if let Some(k) = max_iters {
            settings = settings.with_max_iters(k);
        }
        settings
            .validate()
            .map_err(|e| value_error(e.to_string()))?;
        let game = self.game();
        let sol = worker::run(py, None, |_| forward::solve(game, &settings, None))?
            .map_err(solver_error)?;
        Ok(PySolution::new(self.game().clone(), sol))
    }

    /// Demonstrations: equilibria at the scenario's (true) parameters from initial states
    /// perturbed by ``perturbation`` (default: the scenario's ``learning.perturbation``),
    /// plus Gaussian noise σ = ``noise`` on states (t ≥ 1) and controls.
    #[pyo3(signature = (count = 3, noise = 0.0, seed = 0, perturbation = None))]
    fn demonstrations(
        &self,
        py: Python<'_>,
        count: usize,
        noise: f64,
        seed: u64,
        perturbation: Option<f64>,
    ) -> PyResult<PyDemonstrations> {
        if count == 0 {
            return Err(value_error("count must be at least 1"));
        }
        if !(noise.is_finite() && noise >= 0.0) {
            return Err(value_error("noise must be a finite number ≥ 0"));
        }
        let spec = DemoSpec {
            count,
            noise,
            seed,
            perturbation: perturbation.unwrap_or(self.inner.learning.perturbation),
        };
        let sc = &self.inner;
        let demos = worker::run(py, None, |_| d3g::pipeline::generate_demos(sc, &spec))?
            .map_err(solver_error)?;
        Ok(PyDemonstrations::from_demos(
            demos,
            Some((&self.inner.name, self.game())),
            generated_source(&spec, None),
        ))
    }

    /// The KKT system of the forward problem at the stacked unknowns ``z`` (default: the
    /// cold start): ``(rows, cols, values, residual, z)`` with the Jacobian A in triplets
    /// (duplicates add up) and the residual K(z). For independent checks: for an LQ game K
    /// is affine, so the equilibrium is ``z - A⁻¹ K(z)``.
    #[pyo3(signature = (z = None))]
    fn kkt<'py>(
        &self,
        py: Python<'py>,
        z: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let game = self.game();
        let layout = game.layout();
        let zs: Vec<Vec<f64>> = match z {
            None => forward::cold_start(game),
            Some(z) => {
                let (shape, flat) = convert::array(z, "z")?;
                if shape != [layout.total] {
                    return Err(value_error(format!(
                        "`z` has shape {shape:?}, expected ({},) (the stacked unknowns)",
                        layout.total
                    )));
                }
                (0..game.robots.len())
                    .map(|i| {
                        let end = layout.offset.get(i + 1).copied().unwrap_or(layout.total);
                        flat[layout.offset[i]..end].to_vec()
                    })
                    .collect()
            }
        };
        let mut kkt = Kkt::default();
        kkt.evaluate(game, &layout, &zs, Order::Jacobian);
        let (rows, cols) = kkt.pattern(game, &layout);
        let mut vals = Vec::new();
        kkt.values(&mut vals);
        let to_f = |v: Vec<usize>| v.into_iter().map(|x| x as f64).collect::<Vec<f64>>();
        let n = rows.len();
        let flat: Vec<f64> = zs.concat();
        let out = (
            convert::to_numpy(py, &[n], to_f(rows))?.call_method1("astype", ("int64",))?,
            convert::to_numpy(py, &[n], to_f(cols))?.call_method1("astype", ("int64",))?,
            convert::to_numpy(py, &[n], vals)?,
            convert::to_numpy(py, &[layout.total], kkt.residual())?,
            convert::to_numpy(py, &[layout.total], flat)?,
        );
        Ok(out.into_pyobject(py)?.into_any())
    }

    fn __repr__(&self) -> String {
        format!(
            "Scenario({:?}, robots={}, horizon={}, dt={}, origin={:?})",
            self.inner.name,
            self.game().robots.len(),
            self.game().horizon,
            self.game().dt,
            self.origin
        )
    }
}

/// Every parameter of `game` as dicts; `learned` (per robot, full θ_i) adds ``learned``
/// and sets ``value`` to it.
pub fn param_list<'py>(
    py: Python<'py>,
    game: &Game,
    init: &[Vec<f64>],
    learned: Option<&[Vec<f64>]>,
) -> PyResult<Bound<'py, PyList>> {
    let out = PyList::empty(py);
    for (i, r) in game.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            let d = PyDict::new(py);
            d.set_item("robot", i)?;
            d.set_item("name", &p.name)?;
            d.set_item("value", learned.map_or(p.value, |l| l[i][k]))?;
            d.set_item("learnable", p.learnable)?;
            d.set_item("bounds", (p.lower, p.upper))?;
            d.set_item("init", init[i][k])?;
            if learned.is_some() {
                d.set_item("true", p.value)?;
            }
            out.append(d)?;
        }
    }
    Ok(out)
}

/// A forward solve's result: every robot's motion as numpy arrays and the solver's report.
#[pyclass(name = "Solution", module = "d3g", frozen)]
pub struct PySolution {
    game: Game,
    sol: Solution,
}

impl PySolution {
    /// The solution of `game`.
    pub fn new(game: Game, sol: Solution) -> Self {
        PySolution { game, sol }
    }
}

#[pymethods]
impl PySolution {
    /// States ``(m, T+1, n)`` (x^0..x^T; a list of ``(T+1, n_i)`` arrays if the robots'
    /// dimensions differ).
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let motion = d3g::trajectory::from_unknowns(&self.game, &self.sol.z);
        Ok(motion_to_py(py, &self.game, &motion)?.0)
    }

    /// Controls ``(m, T, n_u)`` (u^0..u^{T-1}; a list of arrays if dimensions differ).
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let motion = d3g::trajectory::from_unknowns(&self.game, &self.sol.z);
        Ok(motion_to_py(py, &self.game, &motion)?.1)
    }

    /// ``converged``, ``max_iterations``, ``diverged``, ``singular``, ``stalled`` or
    /// ``interrupted`` (only seen by a solve stopped from elsewhere: Ctrl-C raises).
    #[getter]
    fn status(&self) -> String {
        self.sol.status.name().to_string()
    }

    /// Whether the solver converged.
    #[getter]
    fn converged(&self) -> bool {
        self.sol.status.is_converged()
    }

    /// The solver used.
    #[getter]
    fn solver(&self) -> &'static str {
        self.sol.solver.name()
    }

    /// Solver iterations (newton) or rounds (distributed solvers).
    #[getter]
    fn iterations(&self) -> usize {
        self.sol.iterations
    }

    /// Final ``max_i ||K_i||∞`` (the KKT residual).
    #[getter]
    fn residual(&self) -> f64 {
        self.sol.residual
    }

    /// Per-robot costs J_i at the solution.
    #[getter]
    fn costs(&self) -> Vec<f64> {
        self.sol.costs.clone()
    }

    /// Wall-clock solve time (s).
    #[getter]
    fn seconds(&self) -> f64 {
        self.sol.seconds
    }

    /// Messages of the distributed solvers: ``messages``, ``bytes``,
    /// ``consensus_messages``, ``rounds``.
    #[getter]
    fn traffic<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        record(py, &self.sol.traffic)
    }

    /// The stacked unknowns z = (z_1, …, z_m), z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T}).
    #[getter]
    fn z<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat = self.sol.z.concat();
        let n = flat.len();
        convert::to_numpy(py, &[n], flat)
    }

    fn __repr__(&self) -> String {
        format!(
            "Solution(status={:?}, solver={:?}, iterations={}, residual={:.3e})",
            self.sol.status.name().to_string(),
            self.sol.solver.name(),
            self.sol.iterations,
            self.sol.residual
        )
    }
}
