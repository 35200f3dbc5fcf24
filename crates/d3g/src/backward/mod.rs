//! Backward pass: the diff-KKT linear systems at an equilibrium.
//!
//! Sensitivities `A Y = −C` (paper eq. 6–9) and the adjoint `Aᵀ w = ∂L/∂z`, solved by one of
//! three solvers behind [`solve`]: `network-flow` (paper Algorithm 2, plain or locally
//! preconditioned), `block-jacobi` and `direct`.
//!
//! The distributed solvers (`block-jacobi`, `network-flow`, `network-flow-plain`) are
//! written as one robot's [`agent`]: robot i holds its own KKT rows (`A_ii`, `A_ij` for its
//! neighbours, `C_i`), its right-hand side `R_i`, its own factorisation of `A_ii` (kept in
//! its [`RobotWorkspace`]) and what its neighbours send through its
//! [`Endpoint`](crate::runtime::Endpoint); it knows the layout (every robot's block size
//! and offset), the graph and the settings from the scenario. Every block it needs from a
//! neighbour is a `Setup` message, every global quantity (update maxima, residual checks,
//! steps, failure flags, the final residual) a max-consensus over the graph (`diameter`
//! rounds, one message per directed edge each); the solvers' modules list what each round
//! sends. [`solve`] runs the agents in this process and assembles the team's solution;
//! `direct` (one sparse LU of the whole `A`) is centralized.

mod block_jacobi;
pub mod blocks;
mod network_flow;

pub use blocks::{Block, DiagonalFactor, RowSystem, Rows, Side};

use crate::error::GameError;
use crate::forward::Status;
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, RobotKkt, Triplets};
use crate::linalg::SparseLu;
use crate::runtime::{run_in_process, Endpoint, Execution, Kind, NetError, Traffic};
use std::fmt;
use std::str::FromStr;
use std::sync::Mutex;
use std::time::Instant;

/// Which linear solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BackwardKind {
    /// Paper Algorithm 2 with local block preconditioning (rows scaled by `A_ii⁻¹`).
    NetworkFlow,
    /// Paper Algorithm 2 exactly as printed (with its sign repaired: `Ĉ_i = −R_i`, see `network_flow.rs`).
    NetworkFlowPlain,
    /// Block Jacobi: each robot solves with its own `A_ii`, neighbours from the last round.
    BlockJacobi,
    /// One sparse LU of the whole `A` (centralized).
    Direct,
}

impl BackwardKind {
    /// All kinds.
    pub const ALL: [BackwardKind; 4] = [
        BackwardKind::NetworkFlow,
        BackwardKind::NetworkFlowPlain,
        BackwardKind::BlockJacobi,
        BackwardKind::Direct,
    ];
    /// Whether the solver runs as per-robot agents ([`agent`]); `direct` does not.
    pub fn is_distributed(self) -> bool {
        self != BackwardKind::Direct
    }

    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            BackwardKind::NetworkFlow => "network-flow",
            BackwardKind::NetworkFlowPlain => "network-flow-plain",
            BackwardKind::BlockJacobi => "block-jacobi",
            BackwardKind::Direct => "direct",
        }
    }
}

impl fmt::Display for BackwardKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BackwardKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        BackwardKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            format!("unknown backward solver `{s}`; expected network-flow, network-flow-plain, block-jacobi or direct")
        })
    }
}

/// Settings of the backward solvers.
#[derive(Debug, Clone, PartialEq)]
pub struct BackwardSettings {
    /// Which solver.
    pub solver: BackwardKind,
    /// Iterative solvers stop when the relative residual `||B X − R||∞ / max(1, ||R||∞)` of
    /// the (possibly preconditioned) system is at most `tol`, checked every `check_every`
    /// rounds by a max-consensus.
    pub tol: f64,
    /// Round limit of the iterative solvers.
    pub max_rounds: usize,
    /// Rounds between residual checks.
    pub check_every: usize,
    /// `network-flow` step δ; `None` picks `1 / (max_i ||Ψ_i||₁||Ψ_i||∞ + 2 d_max)`, which bounds
    /// the spectral radius of the iteration (see `network_flow.rs`).
    pub delta: Option<f64>,
    /// `network-flow`: the paper's stopping rule `max_i |Y_i^{τ+1} − Y_i^τ| < eps_y` as well.
    pub eps_y: Option<f64>,
    /// How [`solve`] runs the distributed solvers' agents in this process.
    pub execution: Execution,
}

impl Default for BackwardSettings {
    fn default() -> Self {
        BackwardSettings {
            solver: BackwardKind::Direct,
            tol: 1e-12,
            max_rounds: 20_000,
            check_every: 10,
            delta: None,
            eps_y: None,
            execution: Execution::Sequential,
        }
    }
}

impl BackwardSettings {
    /// Defaults for one solver.
    pub fn for_solver(solver: BackwardKind) -> Self {
        BackwardSettings {
            solver,
            ..Default::default()
        }
    }

    /// Refuses settings the iterative solvers cannot run with (checked by [`solve`]):
    /// a zero `check_every` would never check (and divides by zero), a non-positive
    /// tolerance or step never converges, a zero round limit never starts.
    pub fn validate(&self) -> Result<(), GameError> {
        let bad = |m: &str| Err(GameError::Invalid(m.to_string()));
        let positive = |v: f64| v > 0.0 && !v.is_nan();
        if !positive(self.tol) {
            return bad("backward tol must be positive");
        }
        if self.max_rounds == 0 {
            return bad("backward max_rounds must be at least 1");
        }
        if self.check_every == 0 {
            return bad("backward check_every must be at least 1");
        }
        if self.delta.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
            return bad("network-flow delta must be positive and finite");
        }
        if self.eps_y.is_some_and(|e| !positive(e)) {
            return bad("network-flow eps_y must be positive");
        }
        Ok(())
    }
}

/// How a backward solve went.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BackwardReport {
    /// Solver name.
    pub solver: &'static str,
    /// Outcome: converged, max iterations (round limit), diverged (not contracting) or
    /// singular.
    pub status: Status,
    /// Rounds (0 for direct).
    pub rounds: usize,
    /// Final relative residual of the original system, `||A X − R||∞ / max(1, ||R||∞)`.
    pub residual: f64,
    /// For block-jacobi: the estimated contraction factor (spectral radius).
    pub contraction: Option<f64>,
    /// For network-flow: the step δ used.
    pub delta: Option<f64>,
    /// Messages and bytes the robots sent (nothing for direct).
    pub traffic: Traffic,
    /// Wall time (s).
    pub seconds: f64,
}

/// One robot's reusable state across backward solves of the same game: the symbolic
/// analysis and numeric factorisation of its own `A_ii`.
#[derive(Default)]
pub struct RobotWorkspace {
    /// `A_ii`'s factorisation (block-jacobi; network-flow's preconditioning).
    pub diag: DiagonalFactor,
}

/// Reusable state across backward solves of the same game (symbolic factorisations).
#[derive(Default)]
pub struct BackwardWorkspace {
    /// Robot i's workspace (the distributed solvers; grown on first use).
    pub robots: Vec<RobotWorkspace>,
    /// The global LU (direct).
    pub global: Option<SparseLu>,
    /// `direct`'s buffers (values of `A`, stacked right-hand sides), kept across solves.
    direct_buf: (Vec<f64>, Vec<f64>),
    /// `direct`'s refinement: `A`'s values compressed to the LU's pattern, the stacked
    /// right-hand sides and the residuals.
    refine_buf: (Vec<f64>, Vec<f64>, Vec<f64>),
    /// `direct`'s last refined solution (its side and column count): the start of the
    /// next refinement of the same system at nearby parameters (a learner's next iteration),
    /// whose residual is then of the order of the parameters' change.
    last: Option<(Side, usize, Vec<f64>)>,
    /// `direct`'s refinement: the rounding scale `|A||x| + |b|` of its residuals (few
    /// columns), or the columns not yet refined to the tolerance, packed (many).
    refine_columns: (Vec<f64>, Vec<f64>),
    /// [`SparseLu::residual_columns`]'s row-major copies of the solution, one per group
    /// of columns ([`solve_and_check`]).
    residual_bufs: GroupBuffers,
}

/// What one robot ends a distributed backward solve with: its block of the solution and
/// the outcome, which every robot of the team reaches alike (it is agreed by messages).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotBackward {
    /// Robot i's block `X_i`, `size_i × c` column-major.
    pub x: Vec<f64>,
    /// The team's outcome.
    pub status: Status,
    /// Rounds of the iteration (0 when it stopped before iterating, e.g. a singular `A_jj`).
    pub rounds: usize,
    /// The team's relative residual `||B X − R||∞ / max(1, ||R||∞)` of the original system.
    pub residual: f64,
    /// block-jacobi: the estimated contraction factor.
    pub contraction: Option<f64>,
    /// network-flow: the step δ used.
    pub delta: Option<f64>,
}

/// Solves `A X = R` (`Side::Forward`) or `Aᵀ X = R` (`Side::Transposed`) with the KKT blocks
/// in `kkt` (evaluated with `Order::Full`). `rhs[i]` is `size_i × c`, column-major. The
/// distributed solvers run as one [`agent`] per robot in this process
/// (`settings.execution`); their report's traffic is what the agents sent.
pub fn solve(
    game: &Game,
    kkt: &Kkt,
    side: Side,
    rhs: Vec<Vec<f64>>,
    c: usize,
    settings: &BackwardSettings,
    ws: &mut BackwardWorkspace,
) -> Result<(Vec<Vec<f64>>, BackwardReport), GameError> {
    settings.validate()?;
    let layout = game.layout();
    for (i, r) in rhs.iter().enumerate() {
        if r.len() != layout.size(i) * c {
            return Err(GameError::Invalid(format!(
                "backward rhs of robot {i} has the wrong size"
            )));
        }
    }
    if rhs.len() != game.robots.len() || kkt.robots.len() != game.robots.len() {
        return Err(GameError::Invalid(
            "backward rhs and KKT blocks must have one entry per robot".into(),
        ));
    }
    let start = Instant::now();
    let (x, mut report) = if settings.solver.is_distributed() {
        in_process(game, kkt, side, rhs, c, settings, ws, &layout)
    } else {
        let threads = settings.execution.threads();
        let (x, status, residual) =
            direct(game, kkt, &layout, side, &rhs, c, threads, settings.tol, ws);
        let report = BackwardReport {
            solver: settings.solver.name(),
            status: final_status(status, residual),
            rounds: 0,
            residual,
            contraction: None,
            delta: None,
            traffic: Traffic::default(),
            seconds: 0.0,
        };
        (x, report)
    };
    report.seconds = start.elapsed().as_secs_f64();
    Ok((x, report))
}

/// The distributed solvers' agents in this process, one thread per robot; assembles the
/// team's blocks and report. A run that failed (an agent was interrupted) is `Diverged`
/// at zero.
#[allow(clippy::too_many_arguments)]
fn in_process(
    game: &Game,
    kkt: &Kkt,
    side: Side,
    rhs: Vec<Vec<f64>>,
    c: usize,
    settings: &BackwardSettings,
    ws: &mut BackwardWorkspace,
    layout: &Layout,
) -> (Vec<Vec<f64>>, BackwardReport) {
    let m = rhs.len();
    let zero: Vec<Vec<f64>> = rhs.iter().map(|r| vec![0.0; r.len()]).collect();
    let at_zero = {
        let scale = rhs.iter().flatten().fold(1.0f64, |a, v| a.max(v.abs()));
        blocks::inf_norm_or_nan(&rhs.concat()) / scale
    };
    if ws.robots.len() < m {
        ws.robots.resize_with(m, RobotWorkspace::default);
    }
    let slots: Vec<Mutex<(Vec<f64>, &mut RobotWorkspace)>> = rhs
        .into_iter()
        .zip(ws.robots.iter_mut())
        .map(Mutex::new)
        .collect();
    let run = run_in_process(&game.graph, settings.execution, |i, ep| {
        let mut slot = slots[i].lock().unwrap_or_else(|e| e.into_inner());
        let (rhs_i, ws_i) = &mut *slot;
        let rhs_i = std::mem::take(rhs_i);
        agent(settings, side, &kkt.robots[i], rhs_i, c, layout, ws_i, ep)
    });
    let traffic = run.total_traffic();
    let mut report = BackwardReport {
        solver: settings.solver.name(),
        status: Status::Diverged,
        rounds: 0,
        residual: at_zero,
        contraction: None,
        delta: None,
        traffic,
        seconds: 0.0,
    };
    let Ok(results) = run.results.into_iter().collect::<Result<Vec<_>, _>>() else {
        return (zero, report);
    };
    let Some(first) = results.first() else {
        // No robots: nothing to solve.
        report.status = Status::Converged;
        return (Vec::new(), report);
    };
    debug_assert!(results
        .iter()
        .all(|r| (r.status, r.rounds, r.residual.to_bits())
            == (first.status, first.rounds, first.residual.to_bits())));
    report.status = first.status;
    report.rounds = first.rounds;
    report.residual = first.residual;
    report.contraction = first.contraction;
    report.delta = first.delta;
    (results.into_iter().map(|r| r.x).collect(), report)
}

/// Robot `ep.robot()`'s part of a distributed backward solve (`block-jacobi`,
/// `network-flow`, `network-flow-plain`): what one robot's process calls.
///
/// - `own`: the robot's own KKT rows `kkt.robots[i]` (`Order::Full`): `a_own`, `a_nbr` in
///   the order of `ep.neighbours()`. Nothing of any other robot is passed.
/// - `rhs_i`: its block `R_i` of the right-hand side, `size_i × c` column-major.
/// - `layout`: every robot's block size and offset (from the scenario).
/// - `ws`: its workspace (its `A_ii` factorisation, reused across calls).
///
/// Every robot of the team must call it with the same `settings`, `side` and `c`. Returns
/// its block `X_i` and the team's outcome (the same at every robot); `Err` only when the
/// rounds could not be completed (a lost neighbour, Ctrl-C), or, before any message, with
/// [`NetError::Transport`] when the settings are not those of a distributed solver
/// (`direct`, or refused by [`BackwardSettings::validate`]) or `rhs_i` has the wrong size
/// (then the neighbours are told to stop).
#[allow(clippy::too_many_arguments)]
pub fn agent(
    settings: &BackwardSettings,
    side: Side,
    own: &RobotKkt,
    rhs_i: Vec<f64>,
    c: usize,
    layout: &Layout,
    ws: &mut RobotWorkspace,
    ep: &mut Endpoint,
) -> Result<RobotBackward, NetError> {
    let i = ep.robot();
    let refuse = |ep: &mut Endpoint, why: String| {
        let e = NetError::Transport(format!("robot {i}: {why}"));
        ep.abort(&e);
        Err(e)
    };
    if let Err(e) = settings.validate() {
        return refuse(ep, e.to_string());
    }
    if rhs_i.len() != layout.size(i) * c {
        return refuse(ep, "backward rhs has the wrong size".into());
    }
    if own.a_nbr.len() != ep.neighbours().len() {
        return refuse(ep, "KKT rows do not match the neighbours".into());
    }
    let problem = Problem {
        settings,
        side,
        own,
        layout,
        c,
    };
    match settings.solver {
        BackwardKind::BlockJacobi => block_jacobi::agent(&problem, rhs_i, &mut ws.diag, ep),
        BackwardKind::NetworkFlow => network_flow::agent(&problem, rhs_i, true, &mut ws.diag, ep),
        BackwardKind::NetworkFlowPlain => {
            network_flow::agent(&problem, rhs_i, false, &mut ws.diag, ep)
        }
        BackwardKind::Direct => refuse(
            ep,
            "backward solver `direct` is centralized: it has no per-robot agent".into(),
        ),
    }
}

/// What every agent of one solve is given besides its right-hand side and workspace.
pub(crate) struct Problem<'a> {
    settings: &'a BackwardSettings,
    side: Side,
    own: &'a RobotKkt,
    layout: &'a Layout,
    c: usize,
}

/// Robot i's rows of the system being solved. For `Aᵀ` its rows need `A_ji` from every
/// neighbour j: one `Setup` round in which robot i sends `A_ij` to neighbour j (sparse
/// entries, 16 bytes each).
pub(crate) fn own_rows(p: &Problem, rhs: Vec<f64>, ep: &mut Endpoint) -> Result<Rows, NetError> {
    let i = ep.robot();
    let nbrs = ep.neighbours().to_vec();
    match p.side {
        Side::Forward => Ok(Rows::forward(i, p.own, &nbrs, p.layout, rhs, p.c)),
        Side::Transposed => {
            let size = p.layout.size(i);
            // A_ij's columns are robot j's unknowns.
            let out = nbrs
                .iter()
                .zip(&p.own.a_nbr)
                .map(|(&j, t)| blocks::encode_triplets(t, p.layout.size(j)))
                .collect();
            let got = ep.exchange_each(Kind::Setup, out)?;
            let mut a_ji: Vec<Triplets> = Vec::with_capacity(nbrs.len());
            for (&j, data) in nbrs.iter().zip(&got) {
                match blocks::decode_triplets(data, p.layout.size(j), size) {
                    Some(t) => a_ji.push(t),
                    None => return Err(malformed(ep, j)),
                }
            }
            Ok(Rows::transposed(i, p.own, &nbrs, a_ji, p.layout, rhs, p.c))
        }
    }
}

/// A neighbour sent numbers that are not the block it should have sent: stop everyone.
pub(crate) fn malformed(ep: &mut Endpoint, from: usize) -> NetError {
    let e = NetError::Transport(format!(
        "robot {} received a malformed block from robot {from}",
        ep.robot()
    ));
    ep.abort(&e);
    e
}

/// Robot i's copy of the blocks: its own (zero) and its neighbours' (zero until they
/// send theirs); everyone else's entries stay empty. `len(j)` is robot j's block length.
pub(crate) fn zero_copy(ep: &Endpoint, len: impl Fn(usize) -> usize) -> Vec<Vec<f64>> {
    let mut x = vec![Vec::new(); ep.robots()];
    x[ep.robot()] = vec![0.0; len(ep.robot())];
    for &j in ep.neighbours() {
        x[j] = vec![0.0; len(j)];
    }
    x
}

/// One `Iterate` round: robot i sends its block `x[i]` to every neighbour and stores
/// theirs in its copy.
pub(crate) fn share(ep: &mut Endpoint, x: &mut [Vec<f64>]) -> Result<(), NetError> {
    let i = ep.robot();
    let got = ep.exchange(Kind::Iterate, &x[i])?;
    for (&j, data) in ep.neighbours().iter().zip(got) {
        x[j] = data;
    }
    Ok(())
}

/// [`share`] with `extra` numbers riding on the `Iterate` message (e.g. the running maxima
/// of a stopping rule); `len(j)` is robot j's block length. Returns each neighbour's extra
/// numbers, in neighbour order, and whether any neighbour's block differs from the copy it
/// replaced (bit for bit; a robot whose inputs did not change need not recompute).
pub(crate) fn share_with(
    ep: &mut Endpoint,
    x: &mut [Vec<f64>],
    extra: &[f64],
    len: impl Fn(usize) -> usize,
) -> Result<(Vec<Vec<f64>>, bool), NetError> {
    let i = ep.robot();
    let mut payload = Vec::with_capacity(x[i].len() + extra.len());
    payload.extend_from_slice(&x[i]);
    payload.extend_from_slice(extra);
    let got = ep.exchange(Kind::Iterate, &payload)?;
    let mut extras = Vec::with_capacity(got.len());
    let mut changed = false;
    for (&j, mut data) in ep.neighbours().iter().zip(got) {
        let n = len(j).min(data.len());
        extras.push(data.split_off(n));
        changed |= !crate::linalg::same_bits(&x[j], &data);
        x[j] = data;
    }
    Ok((extras, changed))
}

/// Element-wise max-consensus on a few numbers at once (`diameter` rounds of `Max`
/// messages, one per directed edge, each carrying the running maxima); NaN wins.
pub(crate) fn team_max(ep: &mut Endpoint, values: &[f64]) -> Result<Vec<f64>, NetError> {
    let mut current = values.to_vec();
    for _ in 0..ep.diameter() {
        for v in ep.exchange(Kind::Max, &current)? {
            for (k, c) in current.iter_mut().enumerate() {
                let v = v.get(k).copied().unwrap_or(f64::NAN);
                *c = if v.is_nan() || c.is_nan() {
                    f64::NAN
                } else {
                    c.max(v)
                };
            }
        }
    }
    Ok(current)
}

/// The team's relative residual of the original rows, `||B X − R||∞ / max(1, ||R||∞)`,
/// from robot i's own rows with its current copies of the neighbours' blocks: one
/// max-consensus of `(own rows' ||·||∞, ||R_i||∞, extra…)`. Returns the residual and the
/// agreed `extra` values.
pub(crate) fn team_residual(
    ep: &mut Endpoint,
    rows: &Rows,
    x: &[Vec<f64>],
    extra: &[f64],
) -> Result<(f64, Vec<f64>), NetError> {
    let mut v = vec![blocks::inf_norm_or_nan(&rows.residual(x)), rows.scale()];
    v.extend_from_slice(extra);
    let team = team_max(ep, &v)?;
    Ok((team[0] / team[1], team[2..].to_vec()))
}

/// A converged run whose final residual is not finite is reported diverged.
pub(crate) fn final_status(status: Status, residual: f64) -> Status {
    if status == Status::Converged && !residual.is_finite() {
        Status::Diverged
    } else {
        status
    }
}

/// `direct`: one sparse LU of the whole `A` (centralized). Returns every robot's block of
/// the solution (zero when the factorisation fails), the status and the relative residual
/// `‖A X − R‖∞ / max(1, ‖R‖∞)` (as [`RowSystem::relative_residual`], with `A` compressed).
/// `threads`: for the groups of columns of [`solve_and_check`]; `tol`: where refinement of
/// many columns may stop ([`refine`]).
#[allow(clippy::too_many_arguments)]
fn direct(
    game: &Game,
    kkt: &Kkt,
    layout: &Layout,
    side: Side,
    rhs: &[Vec<f64>],
    c: usize,
    threads: usize,
    tol: f64,
    ws: &mut BackwardWorkspace,
) -> (Vec<Vec<f64>>, Status, f64) {
    let n = layout.total;
    let (vals, stacked) = &mut ws.direct_buf;
    let (compressed, b, r) = &mut ws.refine_buf;
    // Stack the right-hand sides: total × c, column-major.
    b.clear();
    b.resize(n * c, 0.0);
    for (i, ri) in rhs.iter().enumerate() {
        let (o, s) = (layout.offset[i], layout.size(i));
        for col in 0..c {
            b[col * n + o..col * n + o + s].copy_from_slice(&ri[col * s..(col + 1) * s]);
        }
    }
    let unstack = |x: &[f64]| -> Vec<Vec<f64>> {
        (0..rhs.len())
            .map(|i| {
                let (o, s) = (layout.offset[i], layout.size(i));
                let mut xi = Vec::with_capacity(s * c);
                for col in 0..c {
                    xi.extend_from_slice(&x[col * n + o..col * n + o + s]);
                }
                xi
            })
            .collect()
    };
    let rhs_scale = blocks::inf_norm_or_nan(b).max(1.0);
    let zero = |b: &[f64]| -> (Vec<Vec<f64>>, Status, f64) {
        let x = vec![0.0; b.len()];
        (
            unstack(&x),
            Status::Singular,
            blocks::inf_norm_or_nan(b) / rhs_scale,
        )
    };
    kkt.values(vals);
    // An LU of another pattern (another size, or entries: one lent from elsewhere) is
    // replaced; its values could not be compared, refined or factored with these.
    if ws
        .global
        .as_ref()
        .is_none_or(|lu| lu.dim() != n || lu.entries() != vals.len())
    {
        let (rows, cols) = kkt.pattern(game, layout);
        match SparseLu::joint(n, &rows, &cols, &layout.stage_order()) {
            Ok(lu) => ws.global = Some(lu),
            Err(_) => return zero(b),
        }
    }
    let lu = ws.global.as_mut().expect("set above");
    // Factors of a nearby matrix (newton's last step, lent by the learner) solve this one
    // by iterative refinement to the rounding level when they are close enough; else
    // (or when refinement does not converge) `A` is factored anew.
    let mut last = ws.last.take();
    let refined = lu.is_factored()
        && {
            lu.compress(vals, compressed);
            c <= MAX_REFINE_COLUMNS || moved(compressed, lu.factored_values()) <= MANY_COLUMNS_MOVE
        }
        && {
            let warm = match &mut last {
                Some((s, cc, x)) if *s == side && *cc == c && x.len() == b.len() => {
                    std::mem::swap(stacked, x);
                    true
                }
                _ => {
                    stacked.clone_from(b);
                    false
                }
            };
            let bufs = &mut ws.residual_bufs;
            let near = Near {
                lu,
                a: compressed,
                side,
            };
            if c > MAX_REFINE_COLUMNS {
                let many = Many {
                    accept: tol * rhs_scale,
                    columns: &mut ws.refine_columns,
                };
                refine_many(near, b, stacked, r, warm, threads, many, bufs)
            } else {
                let scale = &mut ws.refine_columns.0;
                refine(near, b, stacked, r, warm, threads, scale, bufs)
            }
        };
    // Else solved with fresh factors, and the residual of every column computed with the
    // values the factorisation compressed (refinement's last check left it in `r`).
    if !refined {
        stacked.clone_from(b);
        r.clone_from(b);
        if lu.factor(vals).is_err()
            || !solve_and_check(
                lu,
                lu.factored_values(),
                side,
                stacked,
                r,
                threads,
                &mut ws.residual_bufs,
            )
        {
            return zero(b);
        }
    }
    // The next solve of as many columns starts from this solution (in the last one's
    // buffer): after a fresh factorisation only with many columns (few are solved again
    // from `B`, one solve).
    if refined || c > MAX_REFINE_COLUMNS {
        let mut keep = last.map(|(_, _, x)| x).unwrap_or_default();
        keep.clone_from(stacked);
        ws.last = Some((side, c, keep));
    }
    let residual = blocks::inf_norm_or_nan(r) / rhs_scale;
    (unstack(stacked), Status::Converged, residual)
}

/// [`SparseLu::residual_columns`]'s work buffers, one per group of columns.
type GroupBuffers = Vec<Vec<f64>>;

/// From this many columns on, [`solve_and_check`] solves them in two groups.
const SPLIT_COLUMNS: usize = 8;

/// Solves `A X = B` (or `Aᵀ X = B`) with the factors `lu` in place of `x` (`B` on entry)
/// and leaves `B − A X` in `r` (`B` on entry), `a` the compressed values of `A`. From
/// [`SPLIT_COLUMNS`] columns on, in two fixed groups of columns, on two threads when
/// `threads` allows: one solve of many columns costs less per column than several of few
/// (quad6's 18 columns: 0.73 ms at once, 0.90 ms as 9 + 9 one after the other, 1.2 ms as
/// groups of 4), so the groups are fixed rather than one per thread, and each column's
/// numbers do not depend on the thread count. `false` if a solve failed (not finite).
fn solve_and_check(
    lu: &SparseLu,
    a: &[f64],
    side: Side,
    x: &mut [f64],
    r: &mut [f64],
    threads: usize,
    bufs: &mut GroupBuffers,
) -> bool {
    let n = lu.dim();
    if n == 0 || x.is_empty() {
        return true;
    }
    let c = x.len() / n;
    let per = group_width(c);
    bufs.resize_with(c.div_ceil(per), Default::default);
    let mut groups: Vec<_> = x
        .chunks_mut(per * n)
        .zip(r.chunks_mut(per * n))
        .zip(bufs.iter_mut())
        .collect();
    let transpose = side == Side::Transposed;
    let solved = crate::parallel::map_mut(&mut groups, threads, |_, ((x, r), buf)| {
        let ok = solve_side(lu, side, x);
        if ok {
            lu.residual_columns(a, x, r, x.len() / n, transpose, buf);
        }
        ok
    });
    solved.into_iter().all(|ok| ok)
}

/// `A x = b` (or `Aᵀ x = b`) in place with the factors `lu`; `false` if not finite.
fn solve_side(lu: &SparseLu, side: Side, v: &mut [f64]) -> bool {
    match side {
        Side::Forward => lu.solve_in_place(v),
        Side::Transposed => lu.solve_transpose_in_place(v),
    }
    .is_ok()
}

/// Columns per group of [`solve_and_check`] and [`refine`]: all `c`, or half from
/// [`SPLIT_COLUMNS`] on.
fn group_width(c: usize) -> usize {
    if c >= SPLIT_COLUMNS {
        c.div_ceil(2)
    } else {
        c.max(1)
    }
}

/// Most right-hand sides always tried by refinement. Each refinement step costs a solve
/// of every column, so more columns (the `local` gradient's one per parameter) are
/// refined only when the matrix moved at most [`MANY_COLUMNS_MOVE`] from the factored one
/// (a learner's iterations near convergence), and only to the backward's `tol`: then one
/// or two steps get there, cheaper than a fresh factorisation (quad6: 3–4.5 ms for the
/// factorisation, 0.8 ms per solve of its 18 columns in two groups, 0.25 ms per residual).
const MAX_REFINE_COLUMNS: usize = 2;

/// The largest change `max |A − A₀| / max |A₀|` of the matrix `A` from the factored `A₀`
/// at which more than [`MAX_REFINE_COLUMNS`] columns are refined. quad6's 201 learning
/// iterations: 130 refined at `1e-4`, in 240 steps solving 2 939 columns (113 in 168
/// steps and 2 066 columns at `1e-5`, 146 in 387 and 4 623 at `1e-3`, where the fresh
/// factorisations saved no longer pay for the steps).
const MANY_COLUMNS_MOVE: f64 = 1e-4;

/// `max |a − a₀| / max |a₀|` (infinite when `a₀` is zero or a number is not finite).
fn moved(a: &[f64], a0: &[f64]) -> f64 {
    let d = blocks::inf_norm_of_difference_or_nan(a, a0);
    let m = blocks::inf_norm_or_nan(a0);
    if d.is_finite() && m > 0.0 {
        d / m
    } else {
        f64::INFINITY
    }
}

/// Most refinement steps with factors of another matrix.
const MAX_REFINE: usize = 8;

/// `v`'s `c` columns (of `n`) solved in place with `lu` in the groups of
/// [`solve_and_check`] (`threads`); `false` if a solve failed.
fn solve_groups(lu: &SparseLu, side: Side, v: &mut [f64], threads: usize) -> bool {
    let n = lu.dim();
    let per = group_width(v.len() / n.max(1)) * n;
    let mut groups: Vec<&mut [f64]> = v.chunks_mut(per.max(1)).collect();
    crate::parallel::map_mut(&mut groups, threads, |_, g| solve_side(lu, side, g))
        .into_iter()
        .all(|ok| ok)
}

/// What refinement solves with: the factors `lu` of a matrix near `A`, `A`'s values
/// compressed to their pattern (`a`), and the side.
struct Near<'a> {
    lu: &'a SparseLu,
    a: &'a [f64],
    side: Side,
}

/// Solves `A x = b` (or `Aᵀ x = b`; at most [`MAX_REFINE_COLUMNS`] columns of `n`,
/// column-major) into `x` with the factors `lu` of a matrix near `A`:
/// `x ← x + LU⁻¹(b − A x)` until every column's residual is at the rounding level,
/// `‖b − A x‖∞ ≤ 4ε ‖|A||x| + |b|‖∞`, or stops halving once it is below
/// `64ε ‖|A||x| + |b|‖∞` (what a fresh factorisation's solve leaves). `false` if it does
/// not get there (factors too far from `A`), `x` then undefined. `x` holds `b` on entry,
/// or with `warm` a start (the solution of a nearby system). `scale`, `bufs`: work space.
#[allow(clippy::too_many_arguments)]
fn refine(
    Near { lu, a, side }: Near<'_>,
    b: &[f64],
    x: &mut [f64],
    r: &mut Vec<f64>,
    warm: bool,
    threads: usize,
    scale: &mut Vec<f64>,
    bufs: &mut GroupBuffers,
) -> bool {
    let n = lu.dim();
    if n == 0 {
        return true;
    }
    let c = b.len() / n;
    let per = group_width(c) * n;
    bufs.resize_with(c.div_ceil(group_width(c)), Default::default);
    if !warm && !solve_groups(lu, side, x, threads) {
        return false;
    }
    let transpose = side == Side::Transposed;
    scale.clear();
    scale.resize(n * c, 0.0);
    let mut prev = f64::INFINITY;
    for step in 0..MAX_REFINE {
        r.clear();
        r.extend_from_slice(b);
        scale.iter_mut().zip(b).for_each(|(s, v)| *s = v.abs());
        let mut groups: Vec<_> = x
            .chunks(per)
            .zip(r.chunks_mut(per).zip(scale.chunks_mut(per)))
            .zip(bufs.iter_mut())
            .collect();
        crate::parallel::map_mut(&mut groups, threads, |_, ((x, (r, scale)), buf)| {
            let cols = x.len() / n;
            lu.residual_columns_scaled(a, x, r, scale, cols, transpose, buf);
        });
        // The worst column's residual relative to its rounding scale.
        let mut worst = 0.0f64;
        for col in 0..c {
            let rn = blocks::inf_norm_or_nan(&r[col * n..(col + 1) * n]);
            let sn = blocks::inf_norm_or_nan(&scale[col * n..(col + 1) * n]);
            let rel = if sn > 0.0 { rn / sn } else { rn };
            worst = if rel.is_finite() && !worst.is_nan() {
                worst.max(rel)
            } else {
                f64::NAN
            };
        }
        match next_step(worst, 4.0 * f64::EPSILON, 64.0 * f64::EPSILON, prev, step) {
            Step::Done => return true,
            Step::GiveUp => return false,
            Step::Again => prev = worst,
        }
        if !solve_groups(lu, side, r, threads) {
            return false;
        }
        x.iter_mut().zip(r.iter()).for_each(|(a, d)| *a += d);
    }
    false
}

/// What refinement does after a residual: stop (done), stop and factor anew, or step.
enum Step {
    Done,
    GiveUp,
    Again,
}

/// Refinement's decision at step `step` with the residual `err` (the last step's `prev`):
/// done at `goal`, or at the rounding level `floor` once it stops halving; it gives up
/// when it stops halving above `floor`, or when this step's rate cannot reach
/// `max(goal, floor)` in the steps left (old factors converge slowly: factoring anew now
/// is cheaper than spending them).
fn next_step(err: f64, goal: f64, floor: f64, prev: f64, step: usize) -> Step {
    if !err.is_finite() {
        return Step::GiveUp;
    }
    if err <= goal || (err <= floor && err > 0.5 * prev) {
        return Step::Done;
    }
    if err > 0.5 * prev {
        return Step::GiveUp;
    }
    let left = (MAX_REFINE - step - 1) as i32;
    if prev.is_finite() && err * (err / prev).powi(left) > goal.max(floor) {
        return Step::GiveUp;
    }
    Step::Again
}

/// What [`refine_many`] takes besides the system: the residual it accepts and its packed
/// columns' buffers.
struct Many<'a> {
    accept: f64,
    columns: &'a mut (Vec<f64>, Vec<f64>),
}

/// [`refine`] for more than [`MAX_REFINE_COLUMNS`] columns, where each step costs a solve
/// of every column it takes: it stops at `‖b − A x‖∞ ≤ accept` over all columns
/// (`direct` passes the backward's `tol` times `max(1, ‖b‖∞)`, the residual the iterative
/// solvers stop at), or once it stops halving below the normwise rounding level
/// `64ε (‖A‖∞‖x‖∞ + ‖b‖∞)`. A column whose residual is at `accept` takes no more steps:
/// the others are packed and solved without it (quad6's 18 columns: 4 are there from the
/// learner's last solution, a third to all after one step).
#[allow(clippy::too_many_arguments)]
fn refine_many(
    Near { lu, a, side }: Near<'_>,
    b: &[f64],
    x: &mut [f64],
    r: &mut Vec<f64>,
    warm: bool,
    threads: usize,
    Many { accept, columns }: Many<'_>,
    bufs: &mut GroupBuffers,
) -> bool {
    let n = lu.dim();
    if n == 0 {
        return true;
    }
    let c = b.len() / n;
    if !warm && !solve_groups(lu, side, x, threads) {
        return false;
    }
    let transpose = side == Side::Transposed;
    let (a_norm, b_norm) = (lu.inf_norm(a, transpose), blocks::inf_norm_or_nan(b));
    let (xs, rs) = columns;
    r.clear();
    r.extend_from_slice(b);
    let mut active: Vec<usize> = (0..c).collect();
    let mut prev = f64::INFINITY;
    for step in 0..MAX_REFINE {
        // The residuals of the columns still refined, packed.
        pack(x, &active, n, xs);
        pack(b, &active, n, rs);
        let k = active.len();
        let per = group_width(k) * n;
        bufs.resize_with(k.div_ceil(group_width(k)), Default::default);
        let mut groups: Vec<_> = xs
            .chunks(per)
            .zip(rs.chunks_mut(per))
            .zip(bufs.iter_mut())
            .collect();
        crate::parallel::map_mut(&mut groups, threads, |_, ((x, r), buf)| {
            lu.residual_columns(a, x, r, x.len() / n, transpose, buf);
        });
        let mut norms = Vec::with_capacity(active.len());
        for (q, &col) in active.iter().enumerate() {
            let rq = &rs[q * n..(q + 1) * n];
            r[col * n..(col + 1) * n].copy_from_slice(rq);
            norms.push(blocks::inf_norm_or_nan(rq));
        }
        // NaN-aware: a column that is not finite makes refinement give up.
        let err = norms.iter().fold(0.0f64, |e, &v| {
            if e.is_nan() || v.is_nan() {
                f64::NAN
            } else {
                e.max(v)
            }
        });
        let floor = 64.0 * f64::EPSILON * (a_norm * blocks::inf_norm_or_nan(x) + b_norm);
        match next_step(err, accept, floor, prev, step) {
            Step::Done => return true,
            Step::GiveUp => return false,
            Step::Again => prev = err,
        }
        // The columns at the tolerance are done; the others take a step.
        let mut still = norms.iter().map(|&v| v > accept);
        active.retain(|_| still.next().unwrap_or(true));
        pack(r, &active, n, rs);
        if !solve_groups(lu, side, rs, threads) {
            return false;
        }
        for (q, &col) in active.iter().enumerate() {
            let d = &rs[q * n..(q + 1) * n];
            x[col * n..(col + 1) * n]
                .iter_mut()
                .zip(d)
                .for_each(|(v, d)| *v += d);
        }
    }
    false
}

/// The columns `cols` (of `n` numbers) of `from`, one after the other, into `to`.
fn pack(from: &[f64], cols: &[usize], n: usize, to: &mut Vec<f64>) {
    to.clear();
    for &col in cols {
        to.extend_from_slice(&from[col * n..(col + 1) * n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_refuses_what_the_iterative_solvers_cannot_run() {
        assert!(BackwardSettings::default().validate().is_ok());
        let bad = [
            BackwardSettings {
                check_every: 0,
                ..Default::default()
            },
            BackwardSettings {
                max_rounds: 0,
                ..Default::default()
            },
            BackwardSettings {
                tol: 0.0,
                ..Default::default()
            },
            BackwardSettings {
                tol: f64::NAN,
                ..Default::default()
            },
            BackwardSettings {
                delta: Some(-1.0),
                ..Default::default()
            },
            BackwardSettings {
                delta: Some(f64::INFINITY),
                ..Default::default()
            },
            BackwardSettings {
                eps_y: Some(0.0),
                ..Default::default()
            },
        ];
        for s in bad {
            assert!(
                matches!(s.validate(), Err(GameError::Invalid(_))),
                "accepted {s:?}"
            );
        }
    }
}
