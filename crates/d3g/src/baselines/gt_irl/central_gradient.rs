//! GT-IRL's forward pass: centralized simultaneous gradient descent on the stacked game.
//! One global loop; in each iteration every robot's states are rolled out from its
//! controls, its co-states set by the backward recursion, all robots' reduced gradients
//! `dH̄_i/du_i` formed at once and one global step `u ← u − κ g` taken.

use crate::error::GameError;
use crate::forward::{self, Status};
use crate::game::{Game, Layout};
use crate::kkt::{state, Kkt, Order};
use crate::scalar::{jacobian, Dual64};
use std::time::Instant;

/// Settings of the centralized gradient forward solve.
#[derive(Debug, Clone, PartialEq)]
pub struct CentralGradientSettings {
    /// Step κ; `None` picks `1/(1.2ρ)` with ρ the power-iteration estimate of the largest
    /// curvature of the stacked reduced game at the starting point.
    pub step: Option<f64>,
    /// Stop when `max_i ||dH̄_i/du_i||∞ ≤ tol`; states and co-states are exact functions of
    /// the controls, so this is `||K||∞` of the joint KKT system.
    pub tol: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Declare divergence when the reduced gradient exceeds this.
    pub divergence: f64,
}

impl Default for CentralGradientSettings {
    fn default() -> Self {
        CentralGradientSettings {
            step: None,
            tol: 1e-9,
            max_iters: 200_000,
            divergence: 1e12,
        }
    }
}

/// Result of a centralized forward solve.
#[derive(Debug, Clone)]
pub struct CentralSolution {
    /// Outcome.
    pub status: Status,
    /// Iterations.
    pub iterations: usize,
    /// Final `||K||∞` of the joint KKT system.
    pub residual: f64,
    /// The step κ used (gradient descent only).
    pub step: Option<f64>,
    /// Wall time (s).
    pub seconds: f64,
    /// Unknowns `z_i` per robot.
    pub z: Vec<Vec<f64>>,
}

/// Buffers of the stacked reduced-gradient evaluation.
#[derive(Default)]
struct GradientWork {
    kkt: Kkt,
    at: Vec<f64>,
    b1: Vec<Dual64>,
    b2: Vec<Dual64>,
}

/// Rolls every robot's states out from its controls in `z`, sets every co-state by its
/// backward recursion, and returns all robots' reduced gradients `dH̄_i/du_i` (stacked over
/// t) — one centralized evaluation of the whole game.
fn reduced_gradients(
    game: &Game,
    layout: &Layout,
    z: &mut [Vec<f64>],
    w: &mut GradientWork,
) -> Vec<Vec<f64>> {
    for i in 0..z.len() {
        forward::rollout(game, layout, i, &mut z[i]);
        let l0 = layout.lambda(i, 1);
        z[i][l0..].iter_mut().for_each(|v| *v = 0.0);
    }
    // With λ = 0 the x rows of K are ∂c/∂x (∂h/∂x at T) and the u rows ∂c/∂u.
    w.kkt.evaluate(game, layout, z, Order::Residual);
    let tt = game.horizon;
    (0..z.len())
        .map(|i| {
            let (n, m) = (layout.n[i], layout.m[i]);
            let robot = &game.robots[i];
            let p: Vec<Dual64> = robot
                .model_params
                .iter()
                .map(|&k| Dual64::from(robot.params[k].value))
                .collect();
            let res = &w.kkt.robots[i].residual;
            let mut lam_next: Vec<f64> = res[layout.x(i, tt)..layout.x(i, tt) + n].to_vec();
            let mut grad = vec![0.0; tt * m];
            for t in (0..tt).rev() {
                let lo = layout.lambda(i, t + 1);
                z[i][lo..lo + n].copy_from_slice(&lam_next);
                w.at.clear();
                w.at.extend_from_slice(state(game, layout, i, &z[i], t));
                w.at.extend_from_slice(&z[i][layout.u(i, t)..layout.u(i, t) + m]);
                let (_, jac) = jacobian(&w.at, n, &mut w.b1, &mut w.b2, |v, o| {
                    robot.model.step_dual(&v[..n], &v[n..n + m], &p, game.dt, o)
                });
                let ft_lam = |b: usize| (0..n).map(|k| jac[b * n + k] * lam_next[k]).sum::<f64>();
                for k in 0..m {
                    grad[t * m + k] = res[layout.u(i, t) + k] + ft_lam(n + k);
                }
                if t >= 1 {
                    let gx = &res[layout.x(i, t)..layout.x(i, t) + n];
                    lam_next = (0..n).map(|k| gx[k] + ft_lam(k)).collect();
                }
            }
            grad
        })
        .collect()
}

/// Solves the game forward by centralized simultaneous gradient descent on the stacked
/// reduced costs: `u ← u − κ (dH̄_1/du_1, …, dH̄_m/du_m)`, all robots in one global step.
/// `warm` (unknowns of a previous solution of the same game shape) starts it there;
/// otherwise a cold start (zero controls).
pub fn central_gradient_solve(
    game: &Game,
    settings: &CentralGradientSettings,
    warm: Option<&[Vec<f64>]>,
) -> Result<CentralSolution, GameError> {
    game.validate()?;
    let layout = game.layout();
    let mut z = match warm {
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
        None => forward::cold_start(game),
    };
    forward::check_control_convexity(game, &z)?;
    let start = Instant::now();
    let kappa = settings
        .step
        .unwrap_or_else(|| forward::estimate_kappa(game, &z));
    let mut w = GradientWork::default();
    let mut status = Status::MaxIterations;
    let mut iterations = 0;
    loop {
        let g = reduced_gradients(game, &layout, &mut z, &mut w);
        let gmax = g.iter().flatten().fold(0.0_f64, |a, &v| {
            if v.is_finite() {
                a.max(v.abs())
            } else {
                f64::NAN
            }
        });
        if !gmax.is_finite() || gmax > settings.divergence {
            status = Status::Diverged;
            break;
        }
        if gmax <= settings.tol {
            status = Status::Converged;
            break;
        }
        if iterations >= settings.max_iters {
            break;
        }
        for (i, gi) in g.iter().enumerate() {
            let u0 = layout.u(i, 0);
            z[i][u0..u0 + gi.len()]
                .iter_mut()
                .zip(gi)
                .for_each(|(u, gk)| *u -= kappa * gk);
        }
        iterations += 1;
    }
    let mut kkt = Kkt::default();
    kkt.evaluate(game, &layout, &z, Order::Residual);
    let residual = kkt.residual_inf();
    if !residual.is_finite() {
        status = Status::Diverged;
    }
    Ok(CentralSolution {
        status,
        iterations,
        residual,
        step: Some(kappa),
        seconds: start.elapsed().as_secs_f64(),
        z,
    })
}
