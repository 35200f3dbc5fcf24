//! `block-jacobi`: `X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j)` with neighbours' `X_j` from the last
//! round. Converges iff the spectral radius of `D⁻¹(B − D)` is below 1; the contraction is
//! estimated from successive update norms and a run that is not contracting stops and says so.

use super::blocks::{DiagonalFactors, RowSystem, Side};
use super::{BackwardSettings, BackwardWorkspace, LinearOutcome, LinearProblem, LinearSolver};
use crate::forward::Status;
use crate::game::Game;
use crate::graph::Graph;
use crate::runtime::legacy::{max_consensus, InProcess, Message, Transport, TransportError};
use crate::runtime::{for_each_agent, Traffic};

/// Robot i's agent: copies of its neighbours' blocks `X_j` (received), its own `X_i`.
struct Agent {
    x: Vec<Vec<f64>>,
}

/// Every robot sends its `X_i` to each neighbour.
fn share(
    transport: &mut dyn Transport,
    graph: &Graph,
    agents: &mut [Agent],
) -> Result<(), TransportError> {
    let outboxes: Vec<Vec<Message>> = (0..agents.len())
        .map(|i| {
            graph
                .neighbours(i)
                .iter()
                .map(|&j| Message {
                    from: i,
                    to: j,
                    tag: "block".into(),
                    data: agents[i].x[i].clone(),
                })
                .collect()
        })
        .collect();
    for (i, inbox) in transport.exchange(outboxes)?.into_iter().enumerate() {
        for msg in inbox {
            agents[i].x[msg.from] = msg.data;
        }
    }
    Ok(())
}

/// The `block-jacobi` solver: factors every `A_ii` (kept in the workspace), then iterates.
pub(super) struct BlockJacobi;

impl LinearSolver for BlockJacobi {
    fn solve(
        &self,
        p: &LinearProblem,
        ws: &mut BackwardWorkspace,
        traffic: &mut Traffic,
    ) -> LinearOutcome {
        if ws.diag.factor(p.kkt, p.layout).is_err() {
            return LinearOutcome::stopped(p.system, Status::Singular);
        }
        let (x, run) = iterate(p.game, p.system, &ws.diag, p.side, p.settings, traffic);
        LinearOutcome {
            x,
            status: run.status,
            rounds: run.rounds,
            contraction: Some(contraction(&run.ratios)),
            delta: None,
        }
    }
}

/// What every round reads: the graph, the system, the factors and the settings.
#[derive(Clone, Copy)]
struct Ctx<'a> {
    graph: &'a Graph,
    sys: &'a RowSystem,
    factors: &'a DiagonalFactors,
    transpose: bool,
    s: &'a BackwardSettings,
}

/// The iteration's progress: status, rounds, the ratios of successive update norms and
/// the residual at the last check.
struct Run {
    status: Status,
    rounds: usize,
    prev_update: f64,
    ratios: Vec<f64>,
    last_residual: f64,
}

/// Jacobi rounds until converged, not contracting or out of rounds.
fn iterate(
    game: &Game,
    sys: &RowSystem,
    factors: &DiagonalFactors,
    side: Side,
    s: &BackwardSettings,
    traffic: &mut Traffic,
) -> (Vec<Vec<f64>>, Run) {
    let m = sys.sizes.len();
    let graph = &game.graph;
    let ctx = Ctx {
        graph,
        sys,
        factors,
        transpose: side == Side::Transposed,
        s,
    };
    let mut transport = InProcess::new(graph);
    let mut agents: Vec<Agent> = (0..m)
        .map(|i| {
            let mut x = vec![Vec::new(); m];
            x[i] = vec![0.0; sys.rhs[i].len()];
            for &j in graph.neighbours(i) {
                x[j] = vec![0.0; sys.rhs[j].len()];
            }
            Agent { x }
        })
        .collect();
    let mut run = Run {
        status: Status::MaxIterations,
        rounds: 0,
        prev_update: f64::NAN,
        ratios: Vec::new(),
        last_residual: f64::INFINITY,
    };
    while run.rounds < s.max_rounds {
        run.rounds += 1;
        if let Err(status) = round(&ctx, &mut run, &mut agents, &mut transport) {
            run.status = status;
            break;
        }
        if run.status == Status::Converged {
            break;
        }
    }
    traffic.add(transport.traffic());
    let x = agents
        .into_iter()
        .enumerate()
        .map(|(i, mut a)| std::mem::take(&mut a.x[i]))
        .collect();
    (x, run)
}

/// One round: every robot updates its block, the blocks are shared, and every
/// `check_every` rounds (or when nothing moved) the residual is checked. `Err` stops the
/// iteration with that status; convergence sets `run.status`.
fn round(
    ctx: &Ctx,
    run: &mut Run,
    agents: &mut [Agent],
    transport: &mut InProcess,
) -> Result<(), Status> {
    let Ctx {
        graph,
        sys,
        factors,
        transpose,
        s,
    } = *ctx;
    let c = sys.c;
    // Each robot: X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j) with the X_j it last received.
    let updates = for_each_agent(agents, s.execution, |i, a| {
        let mut r = sys.rhs[i].clone();
        let mut coupling = vec![0.0; r.len()];
        for (j, b) in &sys.off[i] {
            b.mul_add(&a.x[*j], c, &mut coupling, false);
        }
        r.iter_mut().zip(&coupling).for_each(|(a, b)| *a -= b);
        factors.solve(i, &mut r, transpose).ok()?;
        let change = r
            .iter()
            .zip(&a.x[i])
            .fold(0.0f64, |u, (p, q)| u.max((p - q).abs()));
        a.x[i] = r;
        Some(change)
    });
    if updates.iter().any(Option::is_none) {
        return Err(Status::Singular);
    }
    share(transport, graph, agents).map_err(|_| Status::Diverged)?;
    let update = updates.iter().flatten().fold(0.0f64, |u, &v| {
        if v.is_finite() && u.is_finite() {
            u.max(v)
        } else {
            f64::NAN
        }
    });
    if !update.is_finite() {
        return Err(Status::Diverged);
    }
    if run.prev_update > 0.0 && update > 0.0 {
        run.ratios.push(update / run.prev_update);
    }
    run.prev_update = update;
    if run.rounds.is_multiple_of(s.check_every) || update == 0.0 {
        check(ctx, run, agents, transport)?;
    }
    Ok(())
}

/// The residual check: each robot's own rows with its neighbours' latest blocks, then
/// max-consensus. Sets `Converged` at the tolerance; `Err(Diverged)` when not contracting.
fn check(
    ctx: &Ctx,
    run: &mut Run,
    agents: &[Agent],
    transport: &mut InProcess,
) -> Result<(), Status> {
    let Ctx { graph, sys, s, .. } = *ctx;
    let local: Vec<f64> = (0..agents.len())
        .map(|i| {
            let scale = sys.rhs[i].iter().fold(1.0f64, |a, v| a.max(v.abs()));
            sys.row_residual(i, &agents[i].x)
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()))
                / scale
        })
        .collect();
    let residual = max_consensus(transport, graph, &local).map_err(|_| Status::Diverged)?;
    if residual <= s.tol {
        run.status = Status::Converged;
        return Ok(());
    }
    // Not contracting: the residual grew since the last check and the geometric mean of
    // the last 10 update ratios is ≥ 1 (rounding noise near the solution shrinks the
    // residual, so it is not mistaken for divergence).
    if run.ratios.len() >= 20 && contraction(&run.ratios) >= 1.0 && residual > run.last_residual {
        return Err(Status::Diverged);
    }
    run.last_residual = residual;
    Ok(())
}

fn contraction(ratios: &[f64]) -> f64 {
    let tail = &ratios[ratios.len().saturating_sub(10)..];
    if tail.is_empty() {
        return 0.0;
    }
    (tail.iter().map(|r| r.ln()).sum::<f64>() / tail.len() as f64).exp()
}
