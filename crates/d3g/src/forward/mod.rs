//! Forward Nash solvers: given a game and its parameters, the open-loop Nash equilibrium.
//!
//! All solvers share [`ForwardSettings`] and return a [`Solution`] whose [`Status`] says
//! whether they converged; numerical failure is a status, never a silent NaN.

mod best_response;
mod gradient_play;
mod ilqr;
mod newton;

pub use gradient_play::estimate_kappa;

use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{state, Kkt, Order};
use crate::linalg::SparseLu;
use crate::runtime::{Execution, Message, Traffic, Transport};
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

/// Which forward solver (names as in DESIGN.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SolverKind {
    /// Paper Algorithm 3: distributed projected-free gradient play on the reduced costs.
    GradientPlay,
    /// Distributed: per-robot Newton on its own KKT block, neighbours fixed, Jacobi rounds.
    BestResponse,
    /// Centralized Newton on the joint KKT system with a sparse LU and a line search.
    Newton,
}

impl SolverKind {
    /// All solvers.
    pub const ALL: [SolverKind; 3] = [
        SolverKind::GradientPlay,
        SolverKind::BestResponse,
        SolverKind::Newton,
    ];
    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::GradientPlay => "gradient-play",
            SolverKind::BestResponse => "best-response",
            SolverKind::Newton => "newton",
        }
    }
    /// Whether the solver runs as per-robot agents exchanging messages.
    pub fn is_distributed(self) -> bool {
        !matches!(self, SolverKind::Newton)
    }
}

impl fmt::Display for SolverKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SolverKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        SolverKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown solver `{s}`; expected one of gradient-play, best-response, newton"
                )
            })
    }
}

/// Settings shared by the forward solvers.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardSettings {
    /// Which solver.
    pub solver: SolverKind,
    /// Stop when `||K||∞ ≤ tol` (newton, best-response).
    pub tol: f64,
    /// Iteration (newton) or round (distributed) limit.
    pub max_iters: usize,
    /// `best-response`: Newton steps per robot per round.
    pub inner_iters: usize,
    /// `gradient-play`: step κ; `None` picks `1 / (1.2 ρ)` with ρ the power-iteration
    /// estimate of the largest curvature of the reduced game at the start.
    pub kappa: Option<f64>,
    /// `gradient-play`: the paper's stopping rule `max |u^{τ+1} − u^τ| < eps_u`; `None`
    /// uses `κ·tol`, i.e. stops when the reduced gradient is below `tol`.
    pub eps_u: Option<f64>,
    /// Declare divergence when `||K||∞` exceeds this.
    pub divergence: f64,
    /// How the distributed solvers run their agents within a round.
    pub execution: Execution,
    /// `best-response`: who responds when within a round.
    pub sweep: Sweep,
}

/// Order of the responses within a `best-response` round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sweep {
    /// Every robot responds to the last round's states at once (Jacobi).
    #[default]
    Jacobi,
    /// Robots respond colour class by colour class of a greedy graph colouring, each class
    /// to the states the earlier classes just sent (Gauss–Seidel; on a complete graph one
    /// robot after the other). Converges where Jacobi responses oscillate, e.g. when many
    /// robots meet at once; costs one message exchange per class.
    Colored,
}

impl FromStr for Sweep {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "jacobi" => Ok(Sweep::Jacobi),
            "colored" => Ok(Sweep::Colored),
            _ => Err(format!("unknown sweep `{s}`; expected jacobi or colored")),
        }
    }
}

impl Default for ForwardSettings {
    fn default() -> Self {
        ForwardSettings {
            solver: SolverKind::Newton,
            tol: 1e-9,
            max_iters: 100,
            inner_iters: 1,
            kappa: None,
            eps_u: None,
            divergence: 1e12,
            execution: Execution::Sequential,
            sweep: Sweep::Jacobi,
        }
    }
}

impl ForwardSettings {
    /// Defaults for one solver (iteration limits sized for it).
    pub fn for_solver(solver: SolverKind) -> Self {
        let max_iters = match solver {
            SolverKind::Newton => 300,
            SolverKind::BestResponse => 2000,
            SolverKind::GradientPlay => 200_000,
        };
        ForwardSettings {
            solver,
            max_iters,
            ..Default::default()
        }
    }

    /// Refuses settings no solver can use.
    pub fn validate(&self) -> Result<(), GameError> {
        let bad = |m: &str| Err(GameError::Invalid(m.to_string()));
        if self.tol.is_nan() || self.tol <= 0.0 {
            return bad("forward tol must be positive");
        }
        if self.max_iters == 0 || self.inner_iters == 0 {
            return bad("forward max_iters and inner_iters must be at least 1");
        }
        if let Some(k) = self.kappa {
            if !(k.is_finite() && k > 0.0) {
                return bad("gradient-play kappa must be positive and finite");
            }
        }
        Ok(())
    }
}

/// Outcome of a numerical solve. Serialised by [`Status::name`]; shown by `Display` in words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// The stopping rule was met.
    Converged,
    /// The iteration limit was hit first.
    MaxIterations,
    /// The residual blew up or became non-finite.
    Diverged,
    /// A linear system was singular.
    Singular,
    /// No step along the Newton direction reduced the residual (line search failed).
    Stalled,
}

impl Status {
    /// Whether the solve converged.
    pub fn is_converged(self) -> bool {
        self == Status::Converged
    }

    /// The one machine spelling (snake_case), as written to CSV and JSON files.
    pub fn name(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxIterations => "max_iterations",
            Status::Diverged => "diverged",
            Status::Singular => "singular",
            Status::Stalled => "stalled",
        }
    }
}

impl serde::Serialize for Status {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Human spelling: the machine name with spaces.
        f.write_str(match self {
            Status::MaxIterations => "max iterations",
            other => other.name(),
        })
    }
}

/// A forward solve's result: the equilibrium unknowns and how they were obtained.
#[derive(Debug, Clone)]
pub struct Solution {
    /// Which solver.
    pub solver: SolverKind,
    /// Outcome.
    pub status: Status,
    /// Iterations (newton) or rounds (distributed solvers).
    pub iterations: usize,
    /// Final `||K||∞` of the joint KKT system.
    pub residual: f64,
    /// Per-robot costs `J_i`.
    pub costs: Vec<f64>,
    /// Wall time (s).
    pub seconds: f64,
    /// Messages and bytes between neighbours (distributed solvers).
    pub traffic: Traffic,
    /// Unknowns `z_i` per robot (layout in [`Layout`]).
    pub z: Vec<Vec<f64>>,
}

impl Solution {
    /// Robot i's states `x^0..x^T`.
    pub fn states(&self, game: &Game, i: usize) -> Vec<Vec<f64>> {
        let layout = game.layout();
        (0..=game.horizon)
            .map(|t| state(game, &layout, i, &self.z[i], t).to_vec())
            .collect()
    }
    /// Robot i's controls `u^0..u^{T-1}`.
    pub fn controls(&self, game: &Game, i: usize) -> Vec<Vec<f64>> {
        let layout = game.layout();
        (0..game.horizon)
            .map(|t| self.z[i][layout.u(i, t)..layout.u(i, t) + layout.m[i]].to_vec())
            .collect()
    }
}

/// Unknowns of a cold start: zero controls, states rolled out from x^0, zero co-states.
pub fn cold_start(game: &Game) -> Vec<Vec<f64>> {
    let layout = game.layout();
    (0..game.robots.len())
        .map(|i| {
            let mut z = vec![0.0; layout.size(i)];
            rollout(game, &layout, i, &mut z);
            z
        })
        .collect()
}

/// Overwrites robot i's states in `z` by rolling the dynamics out from x^0 with its controls.
pub(crate) fn rollout(game: &Game, layout: &Layout, i: usize, z: &mut [f64]) {
    let r = &game.robots[i];
    let (n, m) = (layout.n[i], layout.m[i]);
    let p: Vec<f64> = r.model_params.iter().map(|&k| r.params[k].value).collect();
    let mut x = r.x0.clone();
    let mut next = vec![0.0; n];
    for t in 0..game.horizon {
        let u = &z[layout.u(i, t)..layout.u(i, t) + m];
        r.model.step_f64(&x, u, &p, game.dt, &mut next);
        z[layout.x(i, t + 1)..layout.x(i, t + 1) + n].copy_from_slice(&next);
        std::mem::swap(&mut x, &mut next);
    }
}

/// Checks Assumption 1 where it can fail silently: every robot's running cost must be
/// strictly convex in its controls (positive-definite control Hessian of the cost terms)
/// at every step, evaluated at `z`.
pub fn check_control_convexity(game: &Game, z: &[Vec<f64>]) -> Result<(), GameError> {
    let layout = game.layout();
    let mut kkt = Kkt::default();
    // A_ii's u-u block minus the dynamics curvature equals the cost's control Hessian; use
    // a game copy without λ (zero co-states) so that only costs contribute.
    let z0: Vec<Vec<f64>> = z
        .iter()
        .enumerate()
        .map(|(i, zi)| {
            let mut v = zi.clone();
            let l0 = layout.lambda(i, 1);
            v[l0..].iter_mut().for_each(|x| *x = 0.0);
            v
        })
        .collect();
    kkt.evaluate(game, &layout, &z0, Order::Jacobian);
    for (i, rk) in kkt.robots.iter().enumerate() {
        let m = layout.m[i];
        let mut block = vec![0.0; game.horizon * m * m];
        let u0 = layout.u(i, 0);
        for k in 0..rk.a_own.len() {
            let (r, c) = (rk.a_own.rows[k] as usize, rk.a_own.cols[k] as usize);
            if r >= u0 && r < u0 + game.horizon * m && c >= u0 && c < u0 + game.horizon * m {
                let (tr, tc) = ((r - u0) / m, (c - u0) / m);
                if tr == tc {
                    block[tr * m * m + ((r - u0) % m) * m + (c - u0) % m] += rk.a_own.vals[k];
                }
            }
        }
        for t in 0..game.horizon {
            let h = &block[t * m * m..(t + 1) * m * m];
            let curvature = min_eigen_sym(h, m);
            if curvature.is_nan() || curvature <= 1e-12 {
                return Err(GameError::NotStrictlyConvex {
                    robot: i,
                    t,
                    curvature,
                });
            }
        }
    }
    Ok(())
}

/// Smallest eigenvalue of a small symmetric matrix (row-major), by nalgebra.
fn min_eigen_sym(h: &[f64], m: usize) -> f64 {
    let mat = nalgebra::DMatrix::from_row_slice(m, m, h);
    let mat = (&mat + mat.transpose()) * 0.5;
    mat.symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Solves the game forward. `warm` (unknowns of a previous solution of the same game
/// shape) starts the solver there; otherwise a cold start.
pub fn solve(
    game: &Game,
    settings: &ForwardSettings,
    warm: Option<&[Vec<f64>]>,
) -> Result<Solution, GameError> {
    solve_with(game, settings, warm, &mut ForwardWorkspace::default())
}

/// What repeated solves of one game (as in learning) keep: the sparse LU's symbolic
/// analysis and whether Assumption 1 was checked.
#[derive(Default)]
pub struct ForwardWorkspace {
    pub(crate) lu: Option<(usize, usize, SparseLu)>,
    convexity_checked: bool,
}

/// [`solve`] reusing a workspace across solves of the same game (parameters may change;
/// the structure must not). The control-convexity check runs on the first solve only:
/// later parameter changes within their bounds keep weights positive.
pub fn solve_with(
    game: &Game,
    settings: &ForwardSettings,
    warm: Option<&[Vec<f64>]>,
    ws: &mut ForwardWorkspace,
) -> Result<Solution, GameError> {
    game.validate()?;
    settings.validate()?;
    let layout = game.layout();
    let z = match warm {
        Some(w) => {
            if w.len() != game.robots.len()
                || w.iter()
                    .enumerate()
                    .any(|(i, zi)| zi.len() != layout.size(i))
            {
                return Err(GameError::Invalid(
                    "warm start does not match the game's shape".into(),
                ));
            }
            w.to_vec()
        }
        None => cold_start(game),
    };
    if !ws.convexity_checked {
        check_control_convexity(game, &z)?;
        ws.convexity_checked = true;
    }
    let start = Instant::now();
    let mut sol = match settings.solver {
        SolverKind::Newton => newton::solve(game, &layout, settings, z, &mut ws.lu),
        SolverKind::BestResponse => best_response::solve(game, &layout, settings, z),
        SolverKind::GradientPlay => gradient_play::solve(game, &layout, settings, z),
    };
    sol.seconds = start.elapsed().as_secs_f64();
    Ok(sol)
}

/// Evaluates the joint residual and costs at `z` and fills the final fields of a solution.
pub(crate) fn finish(
    game: &Game,
    layout: &Layout,
    solver: SolverKind,
    mut status: Status,
    iterations: usize,
    traffic: Traffic,
    z: Vec<Vec<f64>>,
) -> Solution {
    let mut kkt = Kkt::default();
    kkt.evaluate(game, layout, &z, Order::Residual);
    let residual = kkt.residual_inf();
    if !residual.is_finite() {
        status = Status::Diverged;
    }
    Solution {
        solver,
        status,
        iterations,
        residual,
        costs: kkt.costs(),
        seconds: 0.0,
        traffic,
        z,
    }
}

/// One round in which every robot sends its states `x_i^{1..T}` to each neighbour, who
/// stores them in its copy of the neighbour's unknowns (`z_of(agent)[j]`; only the state
/// rows are filled, which is all a robot's KKT rows read of a neighbour).
pub(crate) fn share_states<A>(
    transport: &mut dyn Transport,
    layout: &Layout,
    graph: &crate::graph::Graph,
    agents: &mut [A],
    z_of: impl Fn(&mut A) -> &mut Vec<Vec<f64>>,
) -> Result<(), Status> {
    let outboxes: Vec<Vec<Message>> = (0..agents.len())
        .map(|i| {
            let states = z_of(&mut agents[i])[i][..layout.horizon * layout.n[i]].to_vec();
            graph
                .neighbours(i)
                .iter()
                .map(|&j| Message {
                    from: i,
                    to: j,
                    tag: "states".into(),
                    data: states.clone(),
                })
                .collect()
        })
        .collect();
    let inboxes = transport.exchange(outboxes).map_err(|_| Status::Diverged)?;
    for (i, inbox) in inboxes.into_iter().enumerate() {
        let z = z_of(&mut agents[i]);
        for msg in inbox {
            let copy = &mut z[msg.from];
            copy.resize(layout.size(msg.from), 0.0);
            copy[..msg.data.len()].copy_from_slice(&msg.data);
        }
    }
    Ok(())
}
