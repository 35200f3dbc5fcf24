//! Forward Nash solvers: given a game and its parameters, the open-loop Nash equilibrium.
//!
//! Each solver implements [`ForwardSolver`] on its own settings struct; [`ForwardSettings`]
//! selects one. All return a [`Solution`] whose [`Status`] says whether they converged;
//! numerical failure is a status, never a silent NaN.

mod best_response;
mod cold;
mod gradient_play;
mod ilqr;
mod newton;

pub use best_response::distributed_colouring;
pub(crate) use best_response::inf_norm;
pub use best_response::BestResponseSettings;
pub use cold::{cold_start, model_cold_start, robot_cold_start, robot_model_start};
pub use gradient_play::{estimate_kappa, GradientPlaySettings};
pub(crate) use newton::step;
pub use newton::NewtonSettings;

use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{state, Kkt, Order};
use crate::linalg::SparseLu;
use crate::runtime::{run_in_process, Endpoint, Execution, Kind, NetError, Traffic};
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

/// Which forward solver (the names are the CLI's).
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

/// Settings of a forward solve: which solver runs (`solver`, the one selecting setting)
/// and every solver's own settings, of which only the selected one's are read.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardSettings {
    /// Which solver runs.
    pub solver: SolverKind,
    /// `newton`'s settings.
    pub newton: NewtonSettings,
    /// `best-response`'s settings.
    pub best_response: BestResponseSettings,
    /// `gradient-play`'s settings.
    pub gradient_play: GradientPlaySettings,
}

/// A forward solver: its settings struct runs it. [`solve`] and [`solve_with`] check the
/// game, the warm start and Assumption 1, then call the selected solver's [`run`].
///
/// [`run`]: ForwardSolver::run
pub trait ForwardSolver {
    /// Which solver these settings run.
    fn kind(&self) -> SolverKind;
    /// Refuses settings the solver cannot run with.
    fn validate(&self) -> Result<(), GameError>;
    /// Its stopping tolerance.
    fn tol(&self) -> f64;
    /// Its iteration (newton) or round (distributed solvers) limit.
    fn max_iters(&self) -> usize;
    /// Solves from the unknowns `z` (shape already checked), reusing `ws`.
    fn run(
        &self,
        game: &Game,
        layout: &Layout,
        z: Vec<Vec<f64>>,
        ws: &mut ForwardWorkspace,
    ) -> Solution;
    /// Robot `ep.robot()`'s part of a distributed solve from its own unknowns `zi`, talking
    /// only through its endpoint (the same code runs in-process and one process per
    /// robot); `None` for a centralized solver.
    fn agent(
        &self,
        _game: &Game,
        _layout: &Layout,
        _zi: Vec<f64>,
        _ep: &mut Endpoint,
    ) -> Option<Result<RobotSolution, NetError>> {
        None
    }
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
    /// Newton with a limit of 100 iterations (the learner's warm-started solves), the
    /// other solvers at their defaults.
    fn default() -> Self {
        ForwardSettings {
            newton: NewtonSettings {
                max_iters: 100,
                ..Default::default()
            },
            ..ForwardSettings::for_solver(SolverKind::Newton)
        }
    }
}

impl ForwardSettings {
    /// Defaults for one solver (iteration limits sized for it).
    pub fn for_solver(solver: SolverKind) -> Self {
        ForwardSettings {
            solver,
            newton: NewtonSettings::default(),
            best_response: BestResponseSettings::default(),
            gradient_play: GradientPlaySettings::default(),
        }
    }

    /// The selected solver's settings.
    pub fn active(&self) -> &dyn ForwardSolver {
        match self.solver {
            SolverKind::Newton => &self.newton,
            SolverKind::BestResponse => &self.best_response,
            SolverKind::GradientPlay => &self.gradient_play,
        }
    }

    /// Refuses settings the selected solver cannot run with.
    pub fn validate(&self) -> Result<(), GameError> {
        self.active().validate()
    }

    /// The selected solver's tolerance.
    pub fn tol(&self) -> f64 {
        self.active().tol()
    }

    /// The selected solver's iteration or round limit.
    pub fn max_iters(&self) -> usize {
        self.active().max_iters()
    }

    /// Sets the selected solver's tolerance.
    pub fn with_tol(mut self, tol: f64) -> Self {
        match self.solver {
            SolverKind::Newton => self.newton.tol = tol,
            SolverKind::BestResponse => self.best_response.tol = tol,
            SolverKind::GradientPlay => self.gradient_play.tol = tol,
        }
        self
    }

    /// Sets the selected solver's iteration or round limit.
    pub fn with_max_iters(mut self, max_iters: usize) -> Self {
        match self.solver {
            SolverKind::Newton => self.newton.max_iters = max_iters,
            SolverKind::BestResponse => self.best_response.max_iters = max_iters,
            SolverKind::GradientPlay => self.gradient_play.max_iters = max_iters,
        }
        self
    }

    /// Sets the sweep of every best-response run: the solver's and newton's warm-up.
    pub fn with_sweep(mut self, sweep: Sweep) -> Self {
        self.best_response.sweep = sweep;
        self.newton.warm_up.sweep = sweep;
        self
    }

    /// How the selected solver runs its agents (newton: its best-response warm-up's).
    pub fn execution(&self) -> Execution {
        match self.solver {
            SolverKind::Newton => self.newton.warm_up.execution,
            SolverKind::BestResponse => self.best_response.execution,
            SolverKind::GradientPlay => self.gradient_play.execution,
        }
    }

    /// Sets how every distributed run executes its agents (best-response, newton's
    /// best-response warm-up, gradient-play).
    pub fn with_execution(mut self, execution: Execution) -> Self {
        self.best_response.execution = execution;
        self.newton.warm_up.execution = execution;
        self.gradient_play.execution = execution;
        self
    }
}

/// `Err(Invalid(what))` unless `v` is positive (NaN is not).
pub(crate) fn require_positive(v: f64, what: &str) -> Result<(), GameError> {
    if v > 0.0 && !v.is_nan() {
        Ok(())
    } else {
        Err(GameError::Invalid(format!("{what} must be positive")))
    }
}

/// `Err(Invalid(what))` if `n` is zero.
pub(crate) fn require_at_least_one(n: usize, what: &str) -> Result<(), GameError> {
    if n == 0 {
        Err(GameError::Invalid(format!("{what} must be at least 1")))
    } else {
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
    /// Stopped early because a stop was requested ([`crate::interrupt::request`]); the
    /// unknowns are the last iterate.
    Interrupted,
}

impl Status {
    /// Whether the solve converged.
    pub fn is_converged(self) -> bool {
        self == Status::Converged
    }

    /// The status whose [`name`](Status::name) is `name`.
    pub fn named(name: &str) -> Option<Status> {
        [
            Status::Converged,
            Status::MaxIterations,
            Status::Diverged,
            Status::Singular,
            Status::Stalled,
            Status::Interrupted,
        ]
        .into_iter()
        .find(|s| s.name() == name)
    }

    /// The one machine spelling (snake_case), as written to CSV and JSON files.
    pub fn name(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxIterations => "max_iterations",
            Status::Diverged => "diverged",
            Status::Singular => "singular",
            Status::Stalled => "stalled",
            Status::Interrupted => "interrupted",
        }
    }
}

impl serde::Serialize for Status {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Status {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Status::named(&name)
            .ok_or_else(|| serde::de::Error::custom(format!("unknown status `{name}`")))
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
    /// Messages and bytes between neighbours (distributed solvers, and newton when it ran
    /// its best-response warm-up).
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
    let blocks = control_hessians(&controls_only(game), &layout, z);
    for (i, block) in blocks.iter().enumerate() {
        let m = layout.m[i];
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

/// `game` with only the cost terms that read the controls: the others add nothing to a
/// control Hessian, and they are often the costly pairwise ones (on the 64-robot grid game
/// evaluating all of them cost as much as the learning iteration's assembly at the
/// equilibrium).
fn controls_only(game: &Game) -> Game {
    let mut g = game.clone();
    for r in &mut g.robots {
        r.terms.retain(|t| t.term.uses_control());
    }
    g
}

/// Each robot's cost Hessians in its controls at `z`, step by step (`horizon` row-major
/// `m × m` blocks): `A_ii`'s u-u blocks at zero co-states, so that only costs contribute.
fn control_hessians(game: &Game, layout: &Layout, z: &[Vec<f64>]) -> Vec<Vec<f64>> {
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
    let mut kkt = Kkt::default();
    kkt.evaluate(game, layout, &z0, Order::Jacobian);
    kkt.robots
        .iter()
        .enumerate()
        .map(|(i, rk)| {
            let m = layout.m[i];
            let mut block = vec![0.0; game.horizon * m * m];
            let (u0, u1) = (layout.u(i, 0), layout.u(i, 0) + game.horizon * m);
            for k in 0..rk.a_own.len() {
                let (r, c) = (rk.a_own.rows[k] as usize, rk.a_own.cols[k] as usize);
                if (u0..u1).contains(&r) && (u0..u1).contains(&c) {
                    let (tr, tc) = ((r - u0) / m, (c - u0) / m);
                    if tr == tc {
                        block[tr * m * m + ((r - u0) % m) * m + (c - u0) % m] += rk.a_own.vals[k];
                    }
                }
            }
            block
        })
        .collect()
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
/// analysis, newton's KKT buffers and whether Assumption 1 was checked.
#[derive(Default)]
pub struct ForwardWorkspace {
    pub(crate) lu: Option<(usize, usize, SparseLu)>,
    /// newton's KKT buffers (current point, line-search trial), kept across solves.
    pub(crate) kkt: [Kkt; 2],
    convexity_checked: bool,
    /// Asked by a learner whose gradient follows the solve: newton evaluates a trial point
    /// it expects to be the last with `Order::Full` (the backward's system), not just its
    /// residual, so the equilibrium is assembled once.
    pub(crate) full_at_end: bool,
    /// Set by the last newton solve: `kkt[0]` holds the `Order::Full` evaluation at the
    /// returned point (taken by the learner; cleared when it is).
    pub(crate) final_full: bool,
    /// Set by the last newton solve: it converged at its (warm) start, without a step.
    /// With `full_at_end`, the next one then evaluates its start in full: a learner whose
    /// predicted starts meet the tolerance keeps doing so for many iterations (quad6: the
    /// last 100 of 201), and each such start so needs one evaluation instead of two.
    pub(crate) converged_at_start: bool,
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
    crate::size::check(game)?;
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
    crate::feasibility::check_start(game, &z, warm.is_none())?;
    if !ws.convexity_checked {
        check_control_convexity(game, &z)?;
        ws.convexity_checked = true;
    }
    let start = Instant::now();
    let mut sol = settings.active().run(game, &layout, z, ws);
    sol.seconds = start.elapsed().as_secs_f64();
    Ok(sol)
}

/// Evaluates the joint residual and costs at `z` and fills the final fields of a solution.
pub(crate) fn finish(
    game: &Game,
    layout: &Layout,
    solver: SolverKind,
    status: Status,
    iterations: usize,
    traffic: Traffic,
    z: Vec<Vec<f64>>,
) -> Solution {
    let mut kkt = Kkt::default();
    kkt.evaluate(game, layout, &z, Order::Residual);
    finish_evaluated(&kkt, solver, status, iterations, traffic, z)
}

/// [`finish`] with the KKT system already evaluated at `z` (its residual and costs; any
/// order), e.g. by the solver's last line-search trial: no evaluation.
pub(crate) fn finish_evaluated(
    kkt: &Kkt,
    solver: SolverKind,
    status: Status,
    iterations: usize,
    traffic: Traffic,
    z: Vec<Vec<f64>>,
) -> Solution {
    let (residual, costs) = (kkt.residual_inf(), kkt.costs());
    solution(residual, costs, solver, status, iterations, traffic, z)
}

/// A solve's outcome with its residual `‖K‖∞` and costs at `z`: `Diverged` where the
/// residual is not finite.
fn solution(
    residual: f64,
    costs: Vec<f64>,
    solver: SolverKind,
    mut status: Status,
    iterations: usize,
    traffic: Traffic,
    z: Vec<Vec<f64>>,
) -> Solution {
    if !residual.is_finite() {
        status = Status::Diverged;
    }
    Solution {
        solver,
        status,
        iterations,
        residual,
        costs,
        seconds: 0.0,
        traffic,
        z,
    }
}

/// Sends robot i's states to its neighbours (one round) and stores theirs in its copy
/// `z` of the unknowns (neighbours' entries grow to their size on first receipt).
pub(crate) fn share_states(
    ep: &mut Endpoint,
    layout: &Layout,
    z: &mut [Vec<f64>],
) -> Result<(), NetError> {
    share_states_with(ep, layout, z, &[]).map(drop)
}

/// [`share_states`] with `extra` numbers riding on the states message (e.g. running maxima
/// of a stopping rule); returns each neighbour's extra numbers, in neighbour order.
pub(crate) fn share_states_with(
    ep: &mut Endpoint,
    layout: &Layout,
    z: &mut [Vec<f64>],
    extra: &[f64],
) -> Result<Vec<Vec<f64>>, NetError> {
    let i = ep.robot();
    let own = layout.horizon * layout.n[i];
    let mut payload = Vec::with_capacity(own + extra.len());
    payload.extend_from_slice(&z[i][..own]);
    payload.extend_from_slice(extra);
    let got = ep.exchange(Kind::States, &payload)?;
    let mut extras = Vec::with_capacity(got.len());
    for (&j, data) in ep.neighbours().iter().zip(got) {
        let copy = &mut z[j];
        copy.resize(layout.size(j), 0.0);
        let n = (layout.horizon * layout.n[j]).min(data.len());
        copy[..n].copy_from_slice(&data[..n]);
        extras.push(data[n..].to_vec());
    }
    Ok(extras)
}

/// What one robot ends a distributed forward solve with: its own unknowns and the
/// outcome the team agreed on.
#[derive(Debug, Clone)]
pub struct RobotSolution {
    /// Robot i's unknowns `z_i`.
    pub z: Vec<f64>,
    /// The team's outcome (every robot reaches the same one).
    pub status: Status,
    /// Rounds of the solver's main loop.
    pub iterations: usize,
    /// `(‖K_i‖∞, J_i)`: robot i's own rows at the team's returned point, where the agent
    /// evaluated them there (its decided round's evaluation). When every robot has them
    /// the team's solution is assembled from them, without evaluating every robot's rows
    /// once more (15 % of a 64-robot learning iteration); `None`: evaluated afterwards.
    pub own_rows: Option<(f64, f64)>,
}

/// Robot i's copy of the unknowns at the start of a distributed solve: its own `z_i`,
/// empty entries for everyone else (filled by its neighbours' messages).
pub(crate) fn own_copy(m: usize, i: usize, zi: Vec<f64>) -> Vec<Vec<f64>> {
    let mut z = vec![Vec::new(); m];
    z[i] = zi;
    z
}

/// Runs a distributed solver's agents in this process, one per robot, and assembles the
/// team's solution. A run stopped by a stop request ([`crate::interrupt`]) is
/// `Interrupted`, any other failed run `Diverged`, at the starting point.
pub(crate) fn solve_in_process(
    game: &Game,
    layout: &Layout,
    kind: SolverKind,
    execution: Execution,
    z: Vec<Vec<f64>>,
    agent: impl Fn(usize, Vec<f64>, &mut Endpoint) -> Result<RobotSolution, NetError> + Sync,
) -> Solution {
    let start = z.clone();
    let slots: Vec<std::sync::Mutex<Vec<f64>>> = z.into_iter().map(std::sync::Mutex::new).collect();
    let run = run_in_process(&game.graph, execution, |i, ep| {
        let zi = std::mem::take(&mut *slots[i].lock().unwrap_or_else(|e| e.into_inner()));
        agent(i, zi, ep)
    });
    let traffic = run.total_traffic();
    let mut results = Vec::with_capacity(run.results.len());
    for r in run.results {
        match r {
            Ok(r) => results.push(r),
            Err(e) => {
                let status = if e == NetError::Interrupted {
                    Status::Interrupted
                } else {
                    Status::Diverged
                };
                return finish(game, layout, kind, status, 0, traffic, start);
            }
        }
    }
    let (status, iterations) = (results[0].status, results[0].iterations);
    let rows: Option<Vec<(f64, f64)>> = results.iter().map(|r| r.own_rows).collect();
    let z = results.into_iter().map(|r| r.z).collect();
    match rows {
        Some(rows) => from_own_rows(&rows, kind, status, iterations, traffic, z),
        None => finish(game, layout, kind, status, iterations, traffic, z),
    }
}

/// [`finish_evaluated`] from each robot's `(‖K_i‖∞, J_i)` at `z`: the same residual (the
/// largest, NaN if any is not finite) and costs.
fn from_own_rows(
    rows: &[(f64, f64)],
    solver: SolverKind,
    status: Status,
    iterations: usize,
    traffic: Traffic,
    z: Vec<Vec<f64>>,
) -> Solution {
    let residual = rows
        .iter()
        .try_fold(0.0f64, |m, &(r, _)| r.is_finite().then(|| m.max(r)))
        .unwrap_or(f64::NAN);
    let costs = rows.iter().map(|&(_, c)| c).collect();
    solution(residual, costs, solver, status, iterations, traffic, z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(s: &dyn ForwardSolver) -> bool {
        matches!(s.validate(), Err(GameError::Invalid(_)))
    }

    #[test]
    fn the_convexity_check_sees_the_control_hessians_of_every_term() {
        // Leaving out the terms that do not read the controls changes no control Hessian
        // (built-in scenarios, at the cold start and at a point with non-zero co-states and
        // moved controls, where pairwise terms are active).
        for (name, text) in crate::scenario::builtins() {
            let game = crate::scenario::parse(text, name).unwrap().game;
            let layout = game.layout();
            let mut moved = cold_start(&game);
            for (i, zi) in moved.iter_mut().enumerate() {
                for (k, v) in zi.iter_mut().enumerate() {
                    *v += 0.05 * ((k * 7 + i * 3) % 11) as f64 - 0.25;
                }
            }
            for z in [cold_start(&game), moved] {
                let all = control_hessians(&game, &layout, &z);
                let some = control_hessians(&controls_only(&game), &layout, &z);
                for (i, (a, b)) in all.iter().zip(&some).enumerate() {
                    for (x, y) in a.iter().zip(b) {
                        assert!(
                            (x - y).abs() <= 1e-12 * x.abs().max(1.0),
                            "{name}: robot {i}: {x} vs {y}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_start_evaluated_in_full_is_the_backwards_system_at_the_solution() {
        let text = crate::scenario::builtins()
            .into_iter()
            .find(|(name, _)| *name == "lq-formation")
            .expect("a built-in")
            .1;
        let game = crate::scenario::parse(text, "lq-formation").unwrap().game;
        let layout = game.layout();
        let settings = ForwardSettings::for_solver(SolverKind::Newton);
        // The backward's own assembly at `z`, bit for bit.
        let assert_full_at = |ws: &ForwardWorkspace, z: &[Vec<f64>], label: &str| {
            let mut fresh = Kkt::default();
            fresh.evaluate(&game, &layout, z, Order::Full);
            let (mut want, mut got) = (Vec::new(), Vec::new());
            fresh.values(&mut want);
            ws.kkt[0].values(&mut got);
            assert!(crate::linalg::same_bits(&want, &got), "{label}: A");
            let (want, got) = (fresh.residual(), ws.kkt[0].residual());
            assert!(crate::linalg::same_bits(&want, &got), "{label}: K");
        };
        let mut ws = ForwardWorkspace {
            full_at_end: true,
            ..Default::default()
        };
        let first = solve_with(&game, &settings, None, &mut ws).unwrap();
        assert!(!ws.converged_at_start, "the cold solve steps");
        // From its own solution it converges at the start, evaluated for its residual.
        let again = solve_with(&game, &settings, Some(&first.z), &mut ws).unwrap();
        assert!(ws.converged_at_start);
        assert!(!ws.final_full);
        // So the next start is evaluated in full: the backward's system at the solution.
        let third = solve_with(&game, &settings, Some(&again.z), &mut ws).unwrap();
        assert_eq!((third.status, third.iterations), (Status::Converged, 0));
        assert!(ws.converged_at_start && ws.final_full);
        assert_full_at(&ws, &third.z, "at the start");
        // A start off the solution steps: a full evaluation it reports is at its end.
        let mut moved = third.z.clone();
        moved.iter_mut().flatten().for_each(|v| *v += 1e-3);
        let fourth = solve_with(&game, &settings, Some(&moved), &mut ws).unwrap();
        assert_eq!(fourth.status, Status::Converged);
        assert!(fourth.iterations > 0 && !ws.converged_at_start);
        if ws.final_full {
            assert_full_at(&ws, &fourth.z, "after steps");
        }
    }

    #[test]
    fn defaults_are_valid() {
        for kind in SolverKind::ALL {
            let s = ForwardSettings::for_solver(kind);
            assert!(s.validate().is_ok(), "{kind}");
            assert_eq!(s.active().kind(), kind);
        }
        assert!(ForwardSettings::default().validate().is_ok());
    }

    #[test]
    fn newton_refuses_its_bad_values() {
        let d = NewtonSettings::default();
        for s in [
            NewtonSettings {
                tol: 0.0,
                ..d.clone()
            },
            NewtonSettings {
                tol: f64::NAN,
                ..d.clone()
            },
            NewtonSettings {
                max_iters: 0,
                ..d.clone()
            },
            NewtonSettings {
                divergence: -1.0,
                ..d.clone()
            },
            NewtonSettings {
                warm_up: BestResponseSettings {
                    max_iters: 0,
                    ..d.warm_up.clone()
                },
                ..d.clone()
            },
        ] {
            assert!(refused(&s), "accepted {s:?}");
        }
    }

    #[test]
    fn best_response_refuses_its_bad_values() {
        let d = BestResponseSettings::default();
        for s in [
            BestResponseSettings {
                tol: -1e-9,
                ..d.clone()
            },
            BestResponseSettings {
                max_iters: 0,
                ..d.clone()
            },
            BestResponseSettings {
                inner_iters: 0,
                ..d.clone()
            },
            BestResponseSettings {
                divergence: f64::NAN,
                ..d.clone()
            },
        ] {
            assert!(refused(&s), "accepted {s:?}");
        }
    }

    #[test]
    fn gradient_play_refuses_its_bad_values() {
        let d = GradientPlaySettings::default();
        for s in [
            GradientPlaySettings {
                tol: 0.0,
                ..d.clone()
            },
            GradientPlaySettings {
                max_iters: 0,
                ..d.clone()
            },
            GradientPlaySettings {
                kappa: Some(0.0),
                ..d.clone()
            },
            GradientPlaySettings {
                kappa: Some(f64::INFINITY),
                ..d.clone()
            },
            GradientPlaySettings {
                eps_u: Some(-1.0),
                ..d.clone()
            },
            GradientPlaySettings {
                divergence: 0.0,
                ..d.clone()
            },
        ] {
            assert!(refused(&s), "accepted {s:?}");
        }
    }

    #[test]
    fn only_the_selected_solver_is_validated_and_set() {
        let mut s = ForwardSettings::for_solver(SolverKind::Newton);
        s.gradient_play.max_iters = 0;
        assert!(s.validate().is_ok());
        let s = s.with_tol(1e-6).with_max_iters(7);
        assert_eq!((s.tol(), s.max_iters()), (1e-6, 7));
        assert_eq!(s.best_response.tol, BestResponseSettings::default().tol);
        let s = s.with_sweep(Sweep::Colored);
        assert_eq!(s.newton.warm_up.sweep, Sweep::Colored);
        assert_eq!(s.best_response.sweep, Sweep::Colored);
    }
}
