//! Backward pass: the diff-KKT linear systems at an equilibrium.
//!
//! Sensitivities `A Y = −C` (paper eq. 6–9) and the adjoint `Aᵀ w = ∂L/∂z`, solved by one of
//! three solvers behind one interface: `network-flow` (paper Algorithm 2, plain or locally
//! preconditioned), `block-jacobi` and `direct`.

mod block_jacobi;
pub mod blocks;
mod network_flow;

pub use blocks::{Block, DiagonalFactors, RowSystem, Side};

use crate::error::GameError;
use crate::forward::Status;
use crate::game::{Game, Layout};
use crate::kkt::Kkt;
use crate::linalg::SparseLu;
use crate::runtime::{Execution, Traffic};
use std::fmt;
use std::str::FromStr;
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
    /// How the distributed solvers run their agents within a round.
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
    /// Messages and bytes.
    pub traffic: Traffic,
    /// Wall time (s).
    pub seconds: f64,
}

/// Reusable state across backward solves of the same game (symbolic factorisations).
#[derive(Default)]
pub struct BackwardWorkspace {
    /// Per-robot `A_ii` factors (block-jacobi, preconditioning).
    pub diag: DiagonalFactors,
    /// The global LU (direct).
    pub global: Option<SparseLu>,
    /// `direct`'s buffers (values of `A`, stacked right-hand sides), kept across solves.
    direct_buf: (Vec<f64>, Vec<f64>),
}

/// Solves `A X = R` (`Side::Forward`) or `Aᵀ X = R` (`Side::Transposed`) with the KKT blocks
/// in `kkt` (evaluated with `Order::Full`). `rhs[i]` is `size_i × c`, column-major.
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
    let start = Instant::now();
    // Building the row system reads each neighbour's block once; the distributed solvers
    // count that traffic, the centralized direct solve does not.
    let mut setup = Traffic::default();
    let system = RowSystem::new(kkt, &game.graph, &layout, side, rhs, c, &mut setup);
    let mut traffic = Traffic::default();
    if settings.solver != BackwardKind::Direct {
        traffic.add(&setup);
    }
    let problem = LinearProblem {
        game,
        kkt,
        layout: &layout,
        side,
        system: &system,
        settings,
    };
    let out = settings
        .solver
        .linear_solver()
        .solve(&problem, ws, &mut traffic);
    let residual = system.relative_residual(&out.x);
    let status = if out.status == Status::Converged && !residual.is_finite() {
        Status::Diverged
    } else {
        out.status
    };
    let report = BackwardReport {
        solver: settings.solver.name(),
        status,
        rounds: out.rounds,
        residual,
        contraction: out.contraction,
        delta: out.delta,
        traffic,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((out.x, report))
}

/// What a linear solver is handed: the KKT blocks, the (unpreconditioned) row system of
/// the side being solved and the settings.
pub(crate) struct LinearProblem<'a> {
    game: &'a Game,
    kkt: &'a Kkt,
    layout: &'a Layout,
    side: Side,
    system: &'a RowSystem,
    settings: &'a BackwardSettings,
}

/// How one linear solver's run ended (before the common check of the true residual).
pub(crate) struct LinearOutcome {
    /// The solution blocks `X_i`.
    pub(crate) x: Vec<Vec<f64>>,
    /// Outcome of the iteration (or factorisation).
    pub(crate) status: Status,
    /// Rounds (0 for direct).
    pub(crate) rounds: usize,
    /// block-jacobi: estimated contraction factor.
    pub(crate) contraction: Option<f64>,
    /// network-flow: the step δ used.
    pub(crate) delta: Option<f64>,
}

impl LinearOutcome {
    /// A solve that stopped before iterating (e.g. a singular block): zero blocks.
    fn stopped(sys: &RowSystem, status: Status) -> Self {
        LinearOutcome {
            x: zeros(sys),
            status,
            rounds: 0,
            contraction: None,
            delta: None,
        }
    }
}

/// One backward linear solver; [`BackwardKind::linear_solver`] picks it.
pub(crate) trait LinearSolver {
    /// Solves the problem's row system, reusing the workspace's factorisations and adding
    /// its messages to `traffic`.
    fn solve(
        &self,
        p: &LinearProblem,
        ws: &mut BackwardWorkspace,
        traffic: &mut Traffic,
    ) -> LinearOutcome;
}

impl BackwardKind {
    /// The solver this kind names.
    pub(crate) fn linear_solver(self) -> &'static dyn LinearSolver {
        match self {
            BackwardKind::Direct => &Direct,
            BackwardKind::BlockJacobi => &block_jacobi::BlockJacobi,
            BackwardKind::NetworkFlow => &network_flow::NetworkFlow {
                preconditioned: true,
            },
            BackwardKind::NetworkFlowPlain => &network_flow::NetworkFlow {
                preconditioned: false,
            },
        }
    }
}

/// `direct`: one sparse LU of the whole `A`.
struct Direct;

impl LinearSolver for Direct {
    fn solve(
        &self,
        p: &LinearProblem,
        ws: &mut BackwardWorkspace,
        _traffic: &mut Traffic,
    ) -> LinearOutcome {
        match direct(p.game, p.kkt, p.layout, p.side, p.system, ws) {
            Ok(x) => LinearOutcome {
                x,
                status: Status::Converged,
                rounds: 0,
                contraction: None,
                delta: None,
            },
            Err(status) => LinearOutcome::stopped(p.system, status),
        }
    }
}

fn zeros(sys: &RowSystem) -> Vec<Vec<f64>> {
    sys.rhs.iter().map(|r| vec![0.0; r.len()]).collect()
}

fn direct(
    game: &Game,
    kkt: &Kkt,
    layout: &Layout,
    side: Side,
    sys: &RowSystem,
    ws: &mut BackwardWorkspace,
) -> Result<Vec<Vec<f64>>, Status> {
    let c = sys.c;
    if ws.global.as_ref().is_none_or(|lu| lu.dim() != layout.total) {
        let (rows, cols) = kkt.pattern(game, layout);
        match SparseLu::new(layout.total, &rows, &cols) {
            Ok(lu) => ws.global = Some(lu),
            Err(_) => return Err(Status::Singular),
        }
    }
    let lu = ws.global.as_mut().expect("set above");
    let (vals, stacked) = &mut ws.direct_buf;
    kkt.values(vals);
    if lu.factor(vals).is_err() {
        return Err(Status::Singular);
    }
    // Stack the right-hand sides: total × c, column-major.
    let n = layout.total;
    stacked.clear();
    stacked.resize(n * c, 0.0);
    for (i, r) in sys.rhs.iter().enumerate() {
        let (o, s) = (layout.offset[i], layout.size(i));
        for col in 0..c {
            stacked[col * n + o..col * n + o + s].copy_from_slice(&r[col * s..(col + 1) * s]);
        }
    }
    let ok = match side {
        Side::Forward => lu.solve_in_place(stacked),
        Side::Transposed => lu.solve_transpose_in_place(stacked),
    };
    if ok.is_err() {
        return Err(Status::Singular);
    }
    let x = (0..sys.sizes.len())
        .map(|i| {
            let (o, s) = (layout.offset[i], layout.size(i));
            let mut xi = vec![0.0; s * c];
            for col in 0..c {
                xi[col * s..(col + 1) * s].copy_from_slice(&stacked[col * n + o..col * n + o + s]);
            }
            xi
        })
        .collect();
    Ok(x)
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
