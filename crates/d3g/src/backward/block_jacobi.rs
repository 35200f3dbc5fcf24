//! `block-jacobi`: `X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j)` with neighbours' `X_j` from the last
//! round. Converges iff the spectral radius of `D⁻¹(B − D)` is below 1; the contraction is
//! estimated from successive update norms and a run that is not contracting stops and says so.

use super::blocks::{DiagonalFactors, RowSystem, Side};
use super::BackwardSettings;
use crate::forward::Status;
use crate::game::Game;
use crate::graph::Graph;
use crate::runtime::{
    for_each_agent, max_consensus, InProcess, Message, Traffic, Transport, TransportError,
};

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

/// Returns `(X, status, rounds, contraction estimate)`.
pub(super) fn solve(
    game: &Game,
    sys: &RowSystem,
    factors: &DiagonalFactors,
    side: Side,
    s: &BackwardSettings,
    traffic: &mut Traffic,
) -> (Vec<Vec<f64>>, Status, usize, f64) {
    let m = sys.sizes.len();
    let c = sys.c;
    let transpose = side == Side::Transposed;
    let graph = &game.graph;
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
    let mut prev_update = f64::NAN;
    let mut ratios: Vec<f64> = Vec::new();
    let mut status = Status::MaxIterations;
    let mut last_residual = f64::INFINITY;
    let mut rounds = 0;
    while rounds < s.max_rounds {
        rounds += 1;
        // Each robot: X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j) with the X_j it last received.
        let updates = for_each_agent(&mut agents, s.execution, |i, a| {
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
            status = Status::Singular;
            break;
        }
        if share(&mut transport, graph, &mut agents).is_err() {
            status = Status::Diverged;
            break;
        }
        let update = updates.iter().flatten().fold(0.0f64, |u, &v| {
            if v.is_finite() && u.is_finite() {
                u.max(v)
            } else {
                f64::NAN
            }
        });
        if !update.is_finite() {
            status = Status::Diverged;
            break;
        }
        if prev_update > 0.0 && update > 0.0 {
            ratios.push(update / prev_update);
        }
        prev_update = update;
        if rounds % s.check_every == 0 || update == 0.0 {
            // Each robot's own rows, with its neighbours' latest blocks; then max-consensus.
            let local: Vec<f64> = (0..m)
                .map(|i| {
                    let scale = sys.rhs[i].iter().fold(1.0f64, |a, v| a.max(v.abs()));
                    sys.row_residual(i, &agents[i].x)
                        .iter()
                        .fold(0.0f64, |a, v| a.max(v.abs()))
                        / scale
                })
                .collect();
            let residual = match max_consensus(&mut transport, graph, &local) {
                Ok(r) => r,
                Err(_) => {
                    status = Status::Diverged;
                    break;
                }
            };
            if residual <= s.tol {
                status = Status::Converged;
                break;
            }
            // Not contracting: the residual grew since the last check and the geometric
            // mean of the last 10 update ratios is ≥ 1 (rounding noise near the solution
            // shrinks the residual, so it is not mistaken for divergence).
            if ratios.len() >= 20 && contraction(&ratios) >= 1.0 && residual > last_residual {
                status = Status::Diverged;
                break;
            }
            last_residual = residual;
        }
    }
    traffic.add(transport.traffic());
    let x = agents
        .into_iter()
        .enumerate()
        .map(|(i, mut a)| std::mem::take(&mut a.x[i]))
        .collect();
    (x, status, rounds, contraction(&ratios))
}

fn contraction(ratios: &[f64]) -> f64 {
    let tail = &ratios[ratios.len().saturating_sub(10)..];
    if tail.is_empty() {
        return 0.0;
    }
    (tail.iter().map(|r| r.ln()).sum::<f64>() / tail.len() as f64).exp()
}
