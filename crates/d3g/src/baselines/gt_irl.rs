//! `gt-irl`: the centralized bi-level baseline (GT-IRL style, as the paper describes it:
//! "its forward pass employs a similar but centralized gradient-based method to solve a
//! dynamic game, and the inverse pass uses a centralized linear equation solver").
//!
//! One learning iteration, per demonstration:
//!
//! 1. **Forward** — [`CentralForward::Gradient`]: centralized simultaneous gradient descent on
//!    the stacked game ([`central_gradient_solve`]): one global loop; in each iteration every
//!    robot's states are rolled out from its controls, its co-states set by the backward
//!    recursion, all robots' reduced gradients `dH̄_i/du_i` formed at once and one global
//!    step `u ← u − κ g` taken (κ fixed, by default `1/(1.2ρ)` from the power-iteration
//!    estimate [`estimate_kappa`](crate::forward::estimate_kappa)). No messages, no agents:
//!    the whole z lives in one place. Alternatively [`CentralForward::Newton`] (the
//!    `newton` forward solver: sparse Newton on the joint KKT system), which is much faster
//!    and reaches the same equilibrium; use it where gradient descent is too slow.
//! 2. **Backward** — one centralized linear solve of the whole diff-KKT system `A Y = −C`
//!    for *all* learnable parameter columns at once: either [`GtIrlSettings::dense`] (A
//!    assembled as a dense faer matrix from [`Kkt::pattern`]/[`Kkt::values`], partial-pivot
//!    LU, as the original's dense solver does) or sparse (faer sparse LU via
//!    [`SparseLu`], symbolic analysis reused across iterations).
//! 3. **Gradient** — the full gradient `dL/dΘ = (∂L/∂z) Y` of the total loss
//!    `L = Σ_i L_i` (paper eq. 3).
//!
//! Then one projected GD or Adam step on every learnable parameter (the same update rule as
//! [`crate::learn`]), forward solves warm-started from the previous iteration's equilibrium.
//! Every record splits the iteration time into forward and backward.

use super::{check_inputs, check_thetas};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, Status};
use crate::game::{Game, Layout};
use crate::kkt::{state, Kkt, Order};
use crate::learn::{loss_gradient, LossWeights, Optimizer, OptimizerKind, StopReason};
use crate::linalg::SparseLu;
use crate::scalar::{jacobian, Dual64};
use faer::linalg::solvers::Solve;
use faer::Mat;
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

/// The forward solver of [`gt_irl`].
#[derive(Debug, Clone, PartialEq)]
pub enum CentralForward {
    /// Centralized simultaneous gradient descent ([`central_gradient_solve`]); the faithful
    /// GT-IRL forward pass.
    Gradient(CentralGradientSettings),
    /// Centralized Newton on the joint KKT system (the `newton` forward solver with these
    /// tolerance and iteration limit; it falls back to its own globalisation when a step
    /// stalls, see [`crate::forward`]).
    Newton {
        /// Stop when `||K||∞ ≤ tol`.
        tol: f64,
        /// Iteration limit.
        max_iters: usize,
    },
}

impl Default for CentralForward {
    fn default() -> Self {
        CentralForward::Gradient(CentralGradientSettings::default())
    }
}

/// Settings of [`gt_irl`].
#[derive(Debug, Clone, PartialEq)]
pub struct GtIrlSettings {
    /// Forward solver.
    pub forward: CentralForward,
    /// Backward by a dense LU (`true`, as the original) or the sparse LU (`false`).
    pub dense: bool,
    /// Refuse the dense backward when the game has more unknowns than this (the dense `A` has
    /// `total²` entries: 10 000 unknowns are 0.8 GB).
    pub dense_limit: usize,
    /// Update rule.
    pub optimizer: OptimizerKind,
    /// Learning rate η.
    pub lr: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Stop when the total loss is at most this.
    pub loss_tol: f64,
    /// Stop when no parameter changes by more than this (relative to max(1, |θ|)).
    pub param_tol: f64,
    /// Loss weights.
    pub weights: LossWeights,
}

impl Default for GtIrlSettings {
    fn default() -> Self {
        GtIrlSettings {
            forward: CentralForward::default(),
            dense: true,
            dense_limit: 10_000,
            optimizer: OptimizerKind::Adam,
            lr: 0.05,
            max_iters: 200,
            loss_tol: 0.0,
            param_tol: 0.0,
            weights: LossWeights::default(),
        }
    }
}

impl GtIrlSettings {
    fn validate(&self) -> Result<(), GameError> {
        let bad = |m: &str| Err(GameError::Invalid(m.to_string()));
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("gt-irl learning rate must be positive");
        }
        match &self.forward {
            CentralForward::Gradient(g) => {
                if !(g.tol > 0.0 && g.tol.is_finite()) || g.max_iters == 0 {
                    return bad("gt-irl forward tol must be positive and max_iters at least 1");
                }
                if let Some(k) = g.step {
                    if !(k > 0.0 && k.is_finite()) {
                        return bad("gt-irl forward step must be positive and finite");
                    }
                }
            }
            CentralForward::Newton { .. } => self.newton_settings().validate()?,
        }
        Ok(())
    }

    fn newton_settings(&self) -> ForwardSettings {
        match self.forward {
            CentralForward::Newton { tol, max_iters } => ForwardSettings::default()
                .with_tol(tol)
                .with_max_iters(max_iters),
            CentralForward::Gradient(_) => ForwardSettings::default(),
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

/// Loss and gradient of [`GtIrl`] at one parameter point.
#[derive(Debug, Clone)]
pub struct GtIrlEvaluation {
    /// Per-robot losses L_i (summed over demonstrations).
    pub losses: Vec<f64>,
    /// Per-robot gradients `dL/dθ_i` of the total loss (zero for non-learnable parameters).
    pub grads: Vec<Vec<f64>>,
    /// Worst forward status over the demonstrations.
    pub forward_status: Status,
    /// Forward iterations (summed over demonstrations).
    pub forward_iterations: usize,
    /// Largest final forward `||K||∞`.
    pub forward_residual: f64,
    /// `Converged`, or `Singular` if the LU failed.
    pub backward_status: Status,
    /// Largest relative residual `||A Y + C||∞ / max(1, ||C||∞)` of the backward solves.
    pub backward_residual: f64,
    /// Time in forward solves (s).
    pub forward_seconds: f64,
    /// Time in KKT evaluation, assembly, factorisation, solve and gradient (s).
    pub backward_seconds: f64,
}

impl GtIrlEvaluation {
    /// Σ_i L_i.
    pub fn total(&self) -> f64 {
        self.losses.iter().sum()
    }
}

/// One GT-IRL iteration's record.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GtIrlRecord {
    /// Iteration (0 = the initial parameters).
    pub iter: usize,
    /// Total loss.
    pub total: f64,
    /// Per-robot losses.
    pub losses: Vec<f64>,
    /// Per-robot parameter values at which the loss was evaluated.
    pub params: Vec<Vec<f64>>,
    /// Forward time (s).
    pub forward_seconds: f64,
    /// Backward time (s).
    pub backward_seconds: f64,
    /// Forward iterations (summed over demonstrations).
    pub forward_iterations: usize,
    /// Forward status.
    pub forward_status: Status,
    /// Backward status.
    pub backward_status: Status,
}

/// Result of [`gt_irl`].
#[derive(Debug, Clone)]
pub struct GtIrlResult {
    /// Per-robot learned parameters θ_i (all parameters; fixed ones unchanged).
    pub params: Vec<Vec<f64>>,
    /// Per-iteration history; the last record is at the returned parameters.
    pub history: Vec<GtIrlRecord>,
    /// Why it stopped.
    pub stop: StopReason,
}

/// The GT-IRL learner: demonstrations, warm starts and the sparse symbolic factorisations
/// across iterations.
pub struct GtIrl {
    game: Game,
    demos: Vec<Demo>,
    games: Vec<Game>,
    warm: Vec<Option<Vec<Vec<f64>>>>,
    lus: Vec<Option<SparseLu>>,
    kkt: Kkt,
    /// Global columns of `C`: (robot, parameter index) of every learnable parameter.
    cols: Vec<(usize, usize)>,
    settings: GtIrlSettings,
}

impl GtIrl {
    /// Checks the game, the demonstrations' shapes and the settings.
    pub fn new(game: &Game, demos: &[Demo], settings: &GtIrlSettings) -> Result<Self, GameError> {
        check_inputs(game, demos)?;
        settings.validate()?;
        let total = game.layout().total;
        if settings.dense && total > settings.dense_limit {
            return Err(GameError::Invalid(format!(
                "dense gt-irl backward needs a {total}×{total} matrix ({:.1} GB), over the \
                 limit of {} unknowns; use the sparse backward or raise dense_limit",
                (total * total * 8) as f64 / 1e9,
                settings.dense_limit
            )));
        }
        let cols = game
            .robots
            .iter()
            .enumerate()
            .flat_map(|(i, r)| {
                r.params
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| p.learnable)
                    .map(move |(k, _)| (i, k))
            })
            .collect();
        Ok(GtIrl {
            game: game.clone(),
            demos: demos.to_vec(),
            games: demos.iter().map(|d| d.game_for(game)).collect(),
            warm: vec![None; demos.len()],
            lus: (0..demos.len()).map(|_| None).collect(),
            kkt: Kkt::default(),
            cols,
            settings: settings.clone(),
        })
    }

    /// The settings.
    pub fn settings(&self) -> &GtIrlSettings {
        &self.settings
    }

    /// Replaces the forward solver for the next evaluations (e.g. a fast solver for a first,
    /// untimed solve, then the faithful one). Refused if invalid.
    pub fn set_forward(&mut self, forward: CentralForward) -> Result<(), GameError> {
        let mut s = self.settings.clone();
        s.forward = forward;
        s.validate()?;
        self.settings = s;
        Ok(())
    }

    /// Starts demonstration d's next forward solve at `z` (one vector of unknowns per
    /// robot). Ignored if `d` is out of range or the shapes do not fit the game.
    pub fn warm_start(&mut self, d: usize, z: Vec<Vec<f64>>) {
        let layout = self.game.layout();
        let fits = z.len() == self.game.robots.len()
            && z.iter()
                .enumerate()
                .all(|(i, zi)| zi.len() == layout.size(i));
        if fits && d < self.warm.len() {
            self.warm[d] = Some(z);
        }
    }

    /// Loss and full gradient at `thetas` (one vector per robot, all parameters).
    pub fn evaluate(&mut self, thetas: &[Vec<f64>]) -> Result<GtIrlEvaluation, GameError> {
        check_thetas(&self.game, thetas)?;
        self.game.set_thetas(thetas);
        let layout = self.game.layout();
        let m = self.game.robots.len();
        let mut e = GtIrlEvaluation {
            losses: vec![0.0; m],
            grads: self
                .game
                .robots
                .iter()
                .map(|r| vec![0.0; r.params.len()])
                .collect(),
            forward_status: Status::Converged,
            forward_iterations: 0,
            forward_residual: 0.0,
            backward_status: Status::Converged,
            backward_residual: 0.0,
            forward_seconds: 0.0,
            backward_seconds: 0.0,
        };
        for d in 0..self.demos.len() {
            self.games[d].set_thetas(thetas);
            let game = &self.games[d];
            let t0 = Instant::now();
            let (z, status, iters, residual) = match &self.settings.forward {
                CentralForward::Gradient(g) => {
                    let s = central_gradient_solve(game, g, self.warm[d].as_deref())?;
                    (s.z, s.status, s.iterations, s.residual)
                }
                CentralForward::Newton { .. } => {
                    let s = forward::solve(
                        game,
                        &self.settings.newton_settings(),
                        self.warm[d].as_deref(),
                    )?;
                    (s.z, s.status, s.iterations, s.residual)
                }
            };
            e.forward_seconds += t0.elapsed().as_secs_f64();
            e.forward_iterations += iters;
            e.forward_residual = if residual.is_nan() {
                f64::NAN
            } else {
                e.forward_residual.max(residual)
            };
            if status != Status::Converged {
                e.forward_status = status;
            }
            let t1 = Instant::now();
            let dl = loss_gradient(
                &layout,
                &self.demos[d],
                &z,
                &self.settings.weights,
                &mut e.losses,
            );
            self.kkt.evaluate(game, &layout, &z, Order::Full);
            match self.sensitivities(d, &layout) {
                Some((y, rel)) => {
                    let n = layout.total;
                    let dl_stacked: Vec<f64> = dl.into_iter().flatten().collect();
                    for (col, &(i, k)) in self.cols.iter().enumerate() {
                        let yc = &y[col * n..(col + 1) * n];
                        e.grads[i][k] += dl_stacked.iter().zip(yc).map(|(a, b)| a * b).sum::<f64>();
                    }
                    e.backward_residual = if rel.is_nan() {
                        f64::NAN
                    } else {
                        e.backward_residual.max(rel)
                    };
                }
                None => e.backward_status = Status::Singular,
            }
            e.backward_seconds += t1.elapsed().as_secs_f64();
            self.warm[d] = if residual.is_finite() { Some(z) } else { None };
        }
        Ok(e)
    }

    /// `Y = −A⁻¹ C` (total × columns, column-major) for demonstration d's KKT blocks in
    /// `self.kkt`, and the relative residual of the solve; `None` if singular.
    fn sensitivities(&mut self, d: usize, layout: &Layout) -> Option<(Vec<f64>, f64)> {
        let n = layout.total;
        let c = self.cols.len();
        // −C stacked: column `col` is the learnable parameter's column of C_i at z_i's rows.
        let mut rhs = vec![0.0; n * c];
        for (col, &(i, k)) in self.cols.iter().enumerate() {
            let (o, s) = (layout.offset[i], layout.size(i));
            let ck = &self.kkt.robots[i].c[k * s..(k + 1) * s];
            rhs[col * n + o..col * n + o + s]
                .iter_mut()
                .zip(ck)
                .for_each(|(r, v)| *r = -v);
        }
        if c == 0 {
            return Some((rhs, 0.0));
        }
        let (rows, cols) = self.kkt.pattern(&self.game, layout);
        let mut vals = Vec::new();
        self.kkt.values(&mut vals);
        let y = if self.settings.dense {
            let mut a = Mat::<f64>::zeros(n, n);
            for ((&r, &cc), &v) in rows.iter().zip(&cols).zip(&vals) {
                a[(r, cc)] += v;
            }
            let b = Mat::<f64>::from_fn(n, c, |r, j| rhs[j * n + r]);
            let x = a.partial_piv_lu().solve(&b);
            let mut y = vec![0.0; n * c];
            for j in 0..c {
                for r in 0..n {
                    y[j * n + r] = x[(r, j)];
                }
            }
            y
        } else {
            if self.lus[d].as_ref().is_none_or(|lu| lu.dim() != n) {
                self.lus[d] = Some(SparseLu::new(n, &rows, &cols).ok()?);
            }
            let lu = self.lus[d].as_mut()?;
            lu.factor(&vals).ok()?;
            let mut y = rhs.clone();
            lu.solve_in_place(&mut y).ok()?;
            y
        };
        if y.iter().any(|v| !v.is_finite()) {
            return None;
        }
        // Relative residual ||A Y − (−C)||∞ / max(1, ||C||∞).
        let mut worst: f64 = 0.0;
        let scale = rhs.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
        let mut ay = vec![0.0; n];
        for j in 0..c {
            ay.iter_mut().for_each(|v| *v = 0.0);
            let yj = &y[j * n..(j + 1) * n];
            for ((&r, &cc), &v) in rows.iter().zip(&cols).zip(&vals) {
                ay[r] += v * yj[cc];
            }
            for r in 0..n {
                worst = worst.max((ay[r] - rhs[j * n + r]).abs());
            }
        }
        Some((y, worst / scale))
    }

    /// Runs GT-IRL from `init`. The observer sees `(iteration, total loss)` and may return
    /// `false` to stop.
    pub fn run(
        &mut self,
        init: &[Vec<f64>],
        observer: &mut dyn FnMut(usize, f64) -> bool,
    ) -> Result<GtIrlResult, GameError> {
        check_thetas(&self.game, init)?;
        let s = self.settings.clone();
        let mut theta: Vec<Vec<f64>> = init.to_vec();
        let mut opt = Optimizer::new(s.optimizer, &theta);
        let mut history: Vec<GtIrlRecord> = Vec::new();
        let mut stop = StopReason::MaxIterations;
        for iter in 0..=s.max_iters {
            let e = self.evaluate(&theta)?;
            history.push(record(iter, &e, &theta));
            let keep_going = observer(iter, e.total());
            if !e.total().is_finite()
                || matches!(e.forward_status, Status::Diverged | Status::Singular)
                || e.backward_status != Status::Converged
            {
                stop = StopReason::SolverFailure;
                break;
            }
            if e.total() <= s.loss_tol {
                stop = StopReason::LossTolerance;
                break;
            }
            if !keep_going {
                stop = StopReason::Interrupted;
                break;
            }
            if iter == s.max_iters {
                break;
            }
            let change = opt.step(&self.game, &mut theta, &e.grads, s.lr);
            if change <= s.param_tol {
                let e = self.evaluate(&theta)?;
                history.push(record(iter + 1, &e, &theta));
                stop = StopReason::ParameterChange;
                break;
            }
        }
        let params = history.last().map(|r| r.params.clone()).unwrap_or(theta);
        Ok(GtIrlResult {
            params,
            history,
            stop,
        })
    }
}

fn record(iter: usize, e: &GtIrlEvaluation, theta: &[Vec<f64>]) -> GtIrlRecord {
    GtIrlRecord {
        iter,
        total: e.total(),
        losses: e.losses.clone(),
        params: theta.to_vec(),
        forward_seconds: e.forward_seconds,
        backward_seconds: e.backward_seconds,
        forward_iterations: e.forward_iterations,
        forward_status: e.forward_status,
        backward_status: e.backward_status,
    }
}

/// Runs GT-IRL (see the [module docs](self)) from `init` (one vector per robot, all
/// parameters) on `demos`. The observer sees `(iteration, total loss)` and may return
/// `false` to stop.
pub fn gt_irl(
    game: &Game,
    init: &[Vec<f64>],
    demos: &[Demo],
    settings: &GtIrlSettings,
    observer: &mut dyn FnMut(usize, f64) -> bool,
) -> Result<GtIrlResult, GameError> {
    GtIrl::new(game, demos, settings)?.run(init, observer)
}
