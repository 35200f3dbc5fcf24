//! `block-jacobi`: `X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j)` with neighbours' `X_j` from the last
//! round. Converges iff the spectral radius of `D⁻¹(B − D)` is below 1; the contraction is
//! estimated from successive update norms and a run that is not contracting stops and says so.

use super::blocks::{DiagonalFactors, RowSystem, Side};
use super::BackwardSettings;
use crate::forward::Status;
use crate::game::Game;
use crate::runtime::Traffic;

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
    let diameter = game.graph.diameter();
    let mut x: Vec<Vec<f64>> = sys.rhs.iter().map(|r| vec![0.0; r.len()]).collect();
    let mut prev_update = f64::NAN;
    let mut ratios: Vec<f64> = Vec::new();
    let mut status = Status::MaxIterations;
    let mut last_residual = f64::INFINITY;
    let mut rounds = 0;
    while rounds < s.max_rounds {
        rounds += 1;
        let mut next = Vec::with_capacity(m);
        let mut update: f64 = 0.0;
        for i in 0..m {
            let mut r = sys.rhs[i].clone();
            let mut coupling = vec![0.0; r.len()];
            for (j, b) in &sys.off[i] {
                b.mul_add(&x[*j], c, &mut coupling, false);
            }
            r.iter_mut().zip(&coupling).for_each(|(a, b)| *a -= b);
            if factors.solve(i, &mut r, transpose).is_err() {
                return (x, Status::Singular, rounds, f64::NAN);
            }
            update = r
                .iter()
                .zip(&x[i])
                .fold(update, |u, (a, b)| u.max((a - b).abs()));
            next.push(r);
        }
        x = next;
        traffic.exchange(&game.graph, |i| sys.sizes[i] * c);
        if !update.is_finite() {
            status = Status::Diverged;
            break;
        }
        if prev_update > 0.0 && update > 0.0 {
            ratios.push(update / prev_update);
        }
        prev_update = update;
        if rounds % s.check_every == 0 || update == 0.0 {
            traffic.max_consensus(&game.graph, diameter);
            let residual = sys.relative_residual(&x);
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
    (x, status, rounds, contraction(&ratios))
}

fn contraction(ratios: &[f64]) -> f64 {
    let tail = &ratios[ratios.len().saturating_sub(10)..];
    if tail.is_empty() {
        return 0.0;
    }
    (tail.iter().map(|r| r.ln()).sum::<f64>() / tail.len() as f64).exp()
}
