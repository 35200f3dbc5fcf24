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
    /// Paper Algorithm 2 exactly as printed (with the sign repair of DESIGN.md §5).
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
    let layout = game.layout();
    for (i, r) in rhs.iter().enumerate() {
        if r.len() != layout.size(i) * c {
            return Err(GameError::Invalid(format!(
                "backward rhs of robot {i} has the wrong size"
            )));
        }
    }
    let start = Instant::now();
    let mut traffic = Traffic::default();
    let original = RowSystem::new(
        kkt,
        &game.graph,
        &layout,
        side,
        rhs,
        c,
        &mut Traffic::default(),
    );
    let (x, status, rounds, contraction, delta) = match settings.solver {
        BackwardKind::Direct => {
            let (x, st) = direct(game, kkt, &layout, side, &original, ws);
            (x, st, 0, None, None)
        }
        BackwardKind::BlockJacobi => {
            let sys = RowSystem::new(
                kkt,
                &game.graph,
                &layout,
                side,
                original.rhs.clone(),
                c,
                &mut traffic,
            );
            match ws.diag.factor(kkt, &layout) {
                Ok(()) => {
                    let r = block_jacobi::solve(game, &sys, &ws.diag, side, settings, &mut traffic);
                    (r.0, r.1, r.2, Some(r.3), None)
                }
                Err(_) => (zeros(&original), Status::Singular, 0, None, None),
            }
        }
        BackwardKind::NetworkFlow | BackwardKind::NetworkFlowPlain => {
            let mut sys = RowSystem::new(
                kkt,
                &game.graph,
                &layout,
                side,
                original.rhs.clone(),
                c,
                &mut traffic,
            );
            let ok = if settings.solver == BackwardKind::NetworkFlow {
                ws.diag.factor(kkt, &layout).is_ok() && sys.precondition(&ws.diag, side).is_ok()
            } else {
                true
            };
            if ok {
                let r = network_flow::solve(game, &sys, settings, &mut traffic);
                (r.0, r.1, r.2, None, Some(r.3))
            } else {
                (zeros(&original), Status::Singular, 0, None, None)
            }
        }
    };
    let residual = original.relative_residual(&x);
    let status = if status == Status::Converged && !residual.is_finite() {
        Status::Diverged
    } else {
        status
    };
    let report = BackwardReport {
        solver: settings.solver.name(),
        status,
        rounds,
        residual,
        contraction,
        delta,
        traffic,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((x, report))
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
) -> (Vec<Vec<f64>>, Status) {
    let c = sys.c;
    if ws.global.as_ref().is_none_or(|lu| lu.dim() != layout.total) {
        let (rows, cols) = kkt.pattern(game, layout);
        match SparseLu::new(layout.total, &rows, &cols) {
            Ok(lu) => ws.global = Some(lu),
            Err(_) => return (zeros(sys), Status::Singular),
        }
    }
    let lu = ws.global.as_mut().expect("set above");
    let mut vals = Vec::new();
    kkt.values(&mut vals);
    if lu.factor(&vals).is_err() {
        return (zeros(sys), Status::Singular);
    }
    // Stack the right-hand sides: total × c, column-major.
    let n = layout.total;
    let mut stacked = vec![0.0; n * c];
    for (i, r) in sys.rhs.iter().enumerate() {
        let (o, s) = (layout.offset[i], layout.size(i));
        for col in 0..c {
            stacked[col * n + o..col * n + o + s].copy_from_slice(&r[col * s..(col + 1) * s]);
        }
    }
    let ok = match side {
        Side::Forward => lu.solve_in_place(&mut stacked),
        Side::Transposed => lu.solve_transpose_in_place(&mut stacked),
    };
    if ok.is_err() {
        return (zeros(sys), Status::Singular);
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
    (x, Status::Converged)
}
