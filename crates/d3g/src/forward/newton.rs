//! `newton`: Newton's method on the joint KKT system, sparse LU with the symbolic
//! factorisation reused, backtracking line search on ||K||₂.

use super::{finish, ForwardSettings, Solution, SolverKind, Status};
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, Order};
use crate::linalg::SparseLu;
use crate::runtime::Traffic;

/// Backtracking line search on `½||K||²`: accepts the first `α = 2^{-k}` with
/// `||K(z + αΔz)||² ≤ (1 − 1e-4·α)·||K(z)||²`.
pub(crate) const MAX_BACKTRACKS: usize = 40;

pub(super) fn solve(game: &Game, layout: &Layout, s: &ForwardSettings, mut z: Vec<Vec<f64>>) -> Solution {
    let mut kkt = Kkt::default();
    let mut trial_kkt = Kkt::default();
    kkt.evaluate(game, layout, &z, Order::Full);
    let (rows, cols) = kkt.pattern(game, layout);
    let mut lu = match SparseLu::new(layout.total, &rows, &cols) {
        Ok(lu) => lu,
        Err(_) => return finish(game, layout, SolverKind::Newton, Status::Singular, 0, Traffic::default(), z),
    };
    let mut vals = Vec::new();
    let mut status = Status::MaxIterations;
    let mut iters = 0;
    while iters < s.max_iters {
        let r = kkt.residual_inf();
        if !r.is_finite() || r > s.divergence {
            status = Status::Diverged;
            break;
        }
        if r <= s.tol {
            status = Status::Converged;
            break;
        }
        kkt.values(&mut vals);
        let mut dz: Vec<f64> = kkt.residual().iter().map(|k| -k).collect();
        if lu.factor(&vals).is_err() || lu.solve_in_place(&mut dz).is_err() {
            status = Status::Singular;
            break;
        }
        iters += 1;
        let merit0 = kkt.residual_norm().powi(2);
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..MAX_BACKTRACKS {
            let trial = step(layout, &z, &dz, alpha);
            trial_kkt.evaluate(game, layout, &trial, Order::Residual);
            let merit = trial_kkt.residual_norm().powi(2);
            if merit.is_finite() && merit <= (1.0 - 1e-4 * alpha) * merit0 {
                accepted = Some(trial);
                break;
            }
            alpha *= 0.5;
        }
        match accepted {
            Some(t) => z = t,
            None => {
                status = Status::Stalled;
                break;
            }
        }
        kkt.evaluate(game, layout, &z, Order::Full);
    }
    if status == Status::MaxIterations && kkt.residual_inf() <= s.tol {
        status = Status::Converged;
    }
    finish(game, layout, SolverKind::Newton, status, iters, Traffic::default(), z)
}

/// `z + α Δz` with `Δz` stacked.
pub(crate) fn step(layout: &Layout, z: &[Vec<f64>], dz: &[f64], alpha: f64) -> Vec<Vec<f64>> {
    z.iter()
        .enumerate()
        .map(|(i, zi)| {
            let o = layout.offset[i];
            zi.iter().zip(&dz[o..o + zi.len()]).map(|(a, d)| a + alpha * d).collect()
        })
        .collect()
}
