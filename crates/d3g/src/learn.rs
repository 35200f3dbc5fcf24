//! Learning from demonstrations (paper Algorithm 1): per robot
//! `θ_i ← Π(θ_i − η ∂L_i/∂θ_i)`, with the gradient from the diff-KKT system at the current
//! equilibrium.
//!
//! - `local` (paper eq. 4–5): `dL_i/dθ_i = (∂L_i/∂ξ_i)(∂ξ_i/∂θ_i)`, from `A Y = −C`;
//! - `full` (adjoint): `dL/dθ_i = −w_iᵀ C_i` with `Aᵀ w = ∂L/∂z`, the exact gradient of
//!   `L = Σ_i L_i` with one right-hand side.

use crate::backward::{self, BackwardReport, BackwardSettings, BackwardWorkspace, Side};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, Status};
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, Order};
use crate::runtime::Traffic;
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

/// Which gradient each robot descends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradientMode {
    /// The paper's: robot i's own loss through the network's response to θ_i.
    Local,
    /// The exact gradient of the total loss (adjoint).
    Full,
}

impl FromStr for GradientMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "local" => Ok(GradientMode::Local),
            "full" => Ok(GradientMode::Full),
            _ => Err(format!(
                "unknown gradient mode `{s}`; expected local or full"
            )),
        }
    }
}

impl fmt::Display for GradientMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GradientMode::Local => "local",
            GradientMode::Full => "full",
        })
    }
}

/// The parameter update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OptimizerKind {
    /// Projected gradient descent (the paper's).
    Gd,
    /// Projected Adam (β1 = 0.9, β2 = 0.999, ε = 1e-8).
    Adam,
    /// Per-robot Levenberg–Marquardt on robot i's own loss L_i, with the Jacobian
    /// `∂ξ_i/∂θ_i` from the same local sensitivities `A Y = −C` as the paper's local
    /// gradient (so it needs `GradientMode::Local`). `lr` caps the relative change of a
    /// parameter per iteration. Each robot uses only its own rows of Y: still distributed.
    GaussNewton,
}

impl FromStr for OptimizerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "gd" => Ok(OptimizerKind::Gd),
            "adam" => Ok(OptimizerKind::Adam),
            "gauss-newton" => Ok(OptimizerKind::GaussNewton),
            _ => Err(format!(
                "unknown optimizer `{s}`; expected gd, adam or gauss-newton"
            )),
        }
    }
}

impl fmt::Display for OptimizerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            OptimizerKind::Gd => "gd",
            OptimizerKind::Adam => "adam",
            OptimizerKind::GaussNewton => "gauss-newton",
        })
    }
}

/// Weights of the loss `L_i = Σ_d Σ_t ||x_i^t − x_i^{t,d}||²_{W_x} + ||u_i^t − u_i^{t,d}||²_{W_u}`.
#[derive(Debug, Clone, PartialEq)]
pub struct LossWeights {
    /// Weight of every state component.
    pub state: f64,
    /// Weight of every control component.
    pub control: f64,
    /// Optional per-component state weights (multiplying `state`), by component index.
    pub state_components: Vec<f64>,
    /// Optional per-component control weights (multiplying `control`).
    pub control_components: Vec<f64>,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            state: 1.0,
            control: 1.0,
            state_components: Vec::new(),
            control_components: Vec::new(),
        }
    }
}

/// Learning settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnSettings {
    /// Forward solver settings.
    pub forward: ForwardSettings,
    /// Backward solver settings.
    pub backward: BackwardSettings,
    /// Gradient mode.
    pub mode: GradientMode,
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

impl Default for LearnSettings {
    fn default() -> Self {
        LearnSettings {
            forward: ForwardSettings::default(),
            backward: BackwardSettings::default(),
            mode: GradientMode::Full,
            optimizer: OptimizerKind::Adam,
            lr: 0.05,
            max_iters: 200,
            loss_tol: 0.0,
            param_tol: 0.0,
            weights: LossWeights::default(),
        }
    }
}

/// Loss and gradient at one parameter point.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Per-robot losses L_i (summed over demonstrations).
    pub losses: Vec<f64>,
    /// Per-robot gradients (length r_i; zero for parameters that are not learnable).
    pub grads: Vec<Vec<f64>>,
    /// Worst forward status over the demonstrations.
    pub forward_status: Status,
    /// Worst backward status.
    pub backward_status: Status,
    /// Largest backward relative residual.
    pub backward_residual: f64,
    /// Backward rounds (summed over demonstrations).
    pub backward_rounds: usize,
    /// Time in forward solves (s).
    pub forward_seconds: f64,
    /// Time in KKT evaluation and backward solves (s).
    pub backward_seconds: f64,
    /// Messages and bytes (forward and backward).
    pub traffic: Traffic,
    /// Per robot, the Gauss–Newton matrix `Σ_d J_iᵀ W J_i` of its own loss over its own
    /// parameters (`r_i × r_i`, row-major; `J_i = ∂ξ_i/∂θ_i`), summed over demonstrations.
    /// Filled in local mode only (else empty).
    pub normal: Vec<Vec<f64>>,
}

impl Evaluation {
    /// Σ_i L_i.
    pub fn total(&self) -> f64 {
        self.losses.iter().sum()
    }
}

/// One learning iteration's record.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IterationRecord {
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
    /// Messages exchanged in this iteration.
    pub messages: u64,
    /// Bytes exchanged in this iteration.
    pub bytes: u64,
    /// Forward status.
    pub forward_status: Status,
    /// Backward status.
    pub backward_status: Status,
}

/// Why learning stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Iteration limit.
    MaxIterations,
    /// Total loss at or below `loss_tol`.
    LossTolerance,
    /// Parameters stopped moving (`param_tol`).
    ParameterChange,
    /// The observer asked to stop.
    Interrupted,
    /// A forward or backward solve failed (status in the last record).
    SolverFailure,
}

/// Result of learning.
pub struct LearnResult {
    /// Per-robot learned parameters θ_i (all parameters; fixed ones unchanged).
    pub params: Vec<Vec<f64>>,
    /// Per-iteration history; the last record is at the returned parameters.
    pub history: Vec<IterationRecord>,
    /// Why it stopped.
    pub stop: StopReason,
}

/// Holds the demonstrations, warm starts and workspaces across iterations.
pub struct Learner {
    game: Game,
    demos: Vec<Demo>,
    games: Vec<Game>,
    warm: Vec<Option<Vec<Vec<f64>>>>,
    workspaces: Vec<BackwardWorkspace>,
    forward_ws: Vec<forward::ForwardWorkspace>,
    kkt: Kkt,
    /// Settings.
    pub settings: LearnSettings,
}

impl Learner {
    /// Checks the demonstrations against the game and prepares one game per demonstration.
    pub fn new(game: &Game, demos: Vec<Demo>, settings: LearnSettings) -> Result<Self, GameError> {
        game.validate()?;
        if demos.is_empty() {
            return Err(GameError::Invalid(
                "learning needs at least one demonstration".into(),
            ));
        }
        for (d, demo) in demos.iter().enumerate() {
            demo.check(game)
                .map_err(|e| GameError::Invalid(format!("demonstration {d}: {e}")))?;
        }
        if !(settings.lr > 0.0 && settings.lr.is_finite()) {
            return Err(GameError::Invalid("learning rate must be positive".into()));
        }
        if settings.optimizer == OptimizerKind::GaussNewton && settings.mode != GradientMode::Local
        {
            return Err(GameError::Invalid(
                "the gauss-newton optimizer needs the local gradient mode (it uses each robot's \
                 own sensitivities ∂ξ_i/∂θ_i)"
                    .into(),
            ));
        }
        let games: Vec<Game> = demos.iter().map(|d| d.game_for(game)).collect();
        let n = demos.len();
        Ok(Learner {
            game: game.clone(),
            demos,
            games,
            warm: vec![None; n],
            workspaces: (0..n).map(|_| BackwardWorkspace::default()).collect(),
            forward_ws: (0..n)
                .map(|_| forward::ForwardWorkspace::default())
                .collect(),
            kkt: Kkt::default(),
            settings,
        })
    }

    /// The game (with the parameters last evaluated).
    pub fn game(&self) -> &Game {
        &self.game
    }

    /// Starts demonstration d's next forward solve at `z` (one vector of unknowns per
    /// robot, e.g. built from the demonstration itself) instead of the last solution or a
    /// cold start. Ignored if `d` is out of range or the shapes do not fit the game.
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

    /// Losses only (forward solves, no gradient), at parameters `thetas`.
    pub fn loss(&mut self, thetas: &[Vec<f64>]) -> Result<(Vec<f64>, Status), GameError> {
        let e = self.evaluate_impl(thetas, false)?;
        Ok((e.losses, e.forward_status))
    }

    /// Losses and gradients at parameters `thetas`.
    pub fn evaluate(&mut self, thetas: &[Vec<f64>]) -> Result<Evaluation, GameError> {
        self.evaluate_impl(thetas, true)
    }

    fn evaluate_impl(
        &mut self,
        thetas: &[Vec<f64>],
        with_gradient: bool,
    ) -> Result<Evaluation, GameError> {
        self.game.set_thetas(thetas);
        let layout = self.game.layout();
        let m = self.game.robots.len();
        let mut eval = Evaluation {
            losses: vec![0.0; m],
            grads: self
                .game
                .robots
                .iter()
                .map(|r| vec![0.0; r.params.len()])
                .collect(),
            forward_status: Status::Converged,
            backward_status: Status::Converged,
            backward_residual: 0.0,
            backward_rounds: 0,
            forward_seconds: 0.0,
            backward_seconds: 0.0,
            traffic: Traffic::default(),
            normal: Vec::new(),
        };
        if with_gradient && self.settings.mode == GradientMode::Local {
            eval.normal = self
                .game
                .robots
                .iter()
                .map(|r| vec![0.0; r.params.len() * r.params.len()])
                .collect();
        }
        for d in 0..self.demos.len() {
            self.games[d].set_thetas(thetas);
            let game = &self.games[d];
            let t0 = Instant::now();
            let sol = forward::solve_with(
                game,
                &self.settings.forward,
                self.warm[d].as_deref(),
                &mut self.forward_ws[d],
            )?;
            eval.forward_seconds += t0.elapsed().as_secs_f64();
            eval.traffic.add(&sol.traffic);
            if sol.status != Status::Converged {
                eval.forward_status = sol.status;
            }
            // Loss and ∂L_i/∂z_i.
            let dl = loss_gradient(
                &layout,
                &self.demos[d],
                &sol.z,
                &self.settings.weights,
                &mut eval.losses,
            );
            if with_gradient {
                let t1 = Instant::now();
                self.kkt.evaluate(game, &layout, &sol.z, Order::Full);
                let report = self.gradient(d, &dl, &mut eval.grads, &mut eval.normal)?;
                eval.backward_seconds += t1.elapsed().as_secs_f64();
                eval.traffic.add(&report.traffic);
                eval.backward_rounds += report.rounds;
                eval.backward_residual = if report.residual.is_nan() {
                    f64::NAN
                } else {
                    eval.backward_residual.max(report.residual)
                };
                if report.status != Status::Converged {
                    eval.backward_status = report.status;
                }
            }
            self.warm[d] = if sol.residual.is_finite() {
                Some(sol.z)
            } else {
                None
            };
        }
        // Only learnable parameters receive a gradient.
        for (r, g) in self.game.robots.iter().zip(eval.grads.iter_mut()) {
            for (p, gk) in r.params.iter().zip(g.iter_mut()) {
                if !p.learnable {
                    *gk = 0.0;
                }
            }
        }
        Ok(eval)
    }

    /// Adds demonstration d's gradient contribution to `grads` (KKT blocks in `self.kkt`).
    fn gradient(
        &mut self,
        d: usize,
        dl: &[Vec<f64>],
        grads: &mut [Vec<f64>],
        normal: &mut [Vec<f64>],
    ) -> Result<BackwardReport, GameError> {
        let game = &self.games[d];
        let layout = game.layout();
        let ws = &mut self.workspaces[d];
        match self.settings.mode {
            GradientMode::Full => {
                let (w, report) = backward::solve(
                    game,
                    &self.kkt,
                    Side::Transposed,
                    dl.to_vec(),
                    1,
                    &self.settings.backward,
                    ws,
                )?;
                for (i, rk) in self.kkt.robots.iter().enumerate() {
                    let size = layout.size(i);
                    for (k, g) in grads[i].iter_mut().enumerate() {
                        let col = &rk.c[k * size..(k + 1) * size];
                        *g -= col.iter().zip(&w[i]).map(|(a, b)| a * b).sum::<f64>();
                    }
                }
                Ok(report)
            }
            GradientMode::Local => {
                // Columns: every robot's learnable parameters.
                let cols: Vec<(usize, usize)> = game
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
                let c = cols.len();
                if c == 0 {
                    return Ok(BackwardReport {
                        solver: self.settings.backward.solver.name(),
                        status: Status::Converged,
                        rounds: 0,
                        residual: 0.0,
                        contraction: None,
                        delta: None,
                        traffic: Traffic::default(),
                        seconds: 0.0,
                    });
                }
                let rhs: Vec<Vec<f64>> = (0..game.robots.len())
                    .map(|i| {
                        let size = layout.size(i);
                        let mut r = vec![0.0; size * c];
                        for (col, &(ri, k)) in cols.iter().enumerate() {
                            if ri == i {
                                let ck = &self.kkt.robots[i].c[k * size..(k + 1) * size];
                                r[col * size..(col + 1) * size]
                                    .iter_mut()
                                    .zip(ck)
                                    .for_each(|(a, b)| *a = -b);
                            }
                        }
                        r
                    })
                    .collect();
                let (y, report) = backward::solve(
                    game,
                    &self.kkt,
                    Side::Forward,
                    rhs,
                    c,
                    &self.settings.backward,
                    ws,
                )?;
                for (col, &(i, k)) in cols.iter().enumerate() {
                    let size = layout.size(i);
                    let yc = &y[i][col * size..(col + 1) * size];
                    grads[i][k] += dl[i].iter().zip(yc).map(|(a, b)| a * b).sum::<f64>();
                }
                // J_iᵀ W J_i over robot i's own columns and own ξ rows.
                let weights: Vec<Vec<f64>> = (0..game.robots.len())
                    .map(|i| {
                        (0..layout.xi_size(i))
                            .map(|e| entry_weight(&layout, i, e, &self.settings.weights))
                            .collect()
                    })
                    .collect();
                for (ca, &(i, ka)) in cols.iter().enumerate() {
                    let size = layout.size(i);
                    let r = game.robots[i].params.len();
                    let ya = &y[i][ca * size..(ca + 1) * size];
                    for (cb, &(ib, kb)) in cols.iter().enumerate() {
                        if ib != i {
                            continue;
                        }
                        let yb = &y[i][cb * size..(cb + 1) * size];
                        let v: f64 = weights[i]
                            .iter()
                            .zip(ya.iter().zip(yb))
                            .map(|(w, (a, b))| w * a * b)
                            .sum();
                        normal[i][ka * r + kb] += v;
                    }
                }
                Ok(report)
            }
        }
    }

    /// Runs Algorithm 1 from `init`. The observer sees every record and may return `false`
    /// to stop.
    pub fn run(
        &mut self,
        init: &[Vec<f64>],
        observer: &mut dyn FnMut(&IterationRecord) -> bool,
    ) -> Result<LearnResult, GameError> {
        let s = self.settings.clone();
        let mut theta: Vec<Vec<f64>> = init.to_vec();
        let mut opt = Optimizer::new(s.optimizer, &theta);
        let mut lm = LevenbergMarquardt::new(self.game.robots.len());
        let mut history = Vec::new();
        let mut stop = StopReason::MaxIterations;
        for iter in 0..=s.max_iters {
            let e = self.evaluate(&theta)?;
            let record = IterationRecord {
                iter,
                total: e.total(),
                losses: e.losses.clone(),
                params: theta.clone(),
                forward_seconds: e.forward_seconds,
                backward_seconds: e.backward_seconds,
                messages: e.traffic.messages,
                bytes: e.traffic.bytes,
                forward_status: e.forward_status,
                backward_status: e.backward_status,
            };
            let keep_going = observer(&record);
            history.push(record);
            if !e.total().is_finite()
                || e.forward_status == Status::Diverged
                || e.forward_status == Status::Singular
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
            let change = if s.optimizer == OptimizerKind::GaussNewton {
                lm.step(&self.game, &mut theta, &e, s.lr)
            } else {
                opt.step(&self.game, &mut theta, &e.grads, s.lr)
            };
            if change <= s.param_tol {
                // Evaluate once more so the last record is at the returned parameters.
                let e = self.evaluate(&theta)?;
                history.push(IterationRecord {
                    iter: iter + 1,
                    total: e.total(),
                    losses: e.losses.clone(),
                    params: theta.clone(),
                    forward_seconds: e.forward_seconds,
                    backward_seconds: e.backward_seconds,
                    messages: e.traffic.messages,
                    bytes: e.traffic.bytes,
                    forward_status: e.forward_status,
                    backward_status: e.backward_status,
                });
                stop = StopReason::ParameterChange;
                break;
            }
        }
        let last = history.last().map(|r| r.params.clone()).unwrap_or(theta);
        Ok(LearnResult {
            params: last,
            history,
            stop,
        })
    }
}

/// Per-robot projected GD or Adam state (shared with the GT-IRL baseline).
pub(crate) struct Optimizer {
    kind: OptimizerKind,
    m1: Vec<Vec<f64>>,
    m2: Vec<Vec<f64>>,
    t: i32,
}

impl Optimizer {
    pub(crate) fn new(kind: OptimizerKind, theta: &[Vec<f64>]) -> Self {
        let zeros: Vec<Vec<f64>> = theta.iter().map(|t| vec![0.0; t.len()]).collect();
        Optimizer {
            kind,
            m1: zeros.clone(),
            m2: zeros,
            t: 0,
        }
    }

    /// Updates θ in place (learnable parameters only, projected onto their bounds);
    /// returns the largest relative change.
    pub(crate) fn step(
        &mut self,
        game: &Game,
        theta: &mut [Vec<f64>],
        grads: &[Vec<f64>],
        lr: f64,
    ) -> f64 {
        self.t += 1;
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        let mut change: f64 = 0.0;
        for (i, r) in game.robots.iter().enumerate() {
            for (k, p) in r.params.iter().enumerate() {
                if !p.learnable {
                    continue;
                }
                let g = grads[i][k];
                let dir = match self.kind {
                    // Gauss–Newton steps are taken by `LevenbergMarquardt`, which needs the
                    // normal matrix; given only a gradient it is plain descent.
                    OptimizerKind::Gd | OptimizerKind::GaussNewton => g,
                    OptimizerKind::Adam => {
                        self.m1[i][k] = b1 * self.m1[i][k] + (1.0 - b1) * g;
                        self.m2[i][k] = b2 * self.m2[i][k] + (1.0 - b2) * g * g;
                        let mh = self.m1[i][k] / (1.0 - b1.powi(self.t));
                        let vh = self.m2[i][k] / (1.0 - b2.powi(self.t));
                        mh / (vh.sqrt() + eps)
                    }
                };
                let old = theta[i][k];
                let new = (old - lr * dir).clamp(p.lower, p.upper);
                change = change.max((new - old).abs() / old.abs().max(1.0));
                theta[i][k] = new;
            }
        }
        change
    }
}

/// Per-robot Levenberg–Marquardt state: damping μ_i and the last loss L_i, adapted without
/// rejecting steps (a robot whose loss rose damps harder next time), so that every robot
/// moves once per iteration like the gradient methods.
struct LevenbergMarquardt {
    mu: Vec<f64>,
    last: Vec<f64>,
}

impl LevenbergMarquardt {
    fn new(m: usize) -> Self {
        LevenbergMarquardt {
            mu: vec![1e-3; m],
            last: vec![f64::INFINITY; m],
        }
    }

    /// `Δθ_i = −(2N_i + μ_i diag(2N_i))⁻¹ g_i` over robot i's learnable parameters, scaled
    /// so that no parameter changes by more than `lr·max(|θ|, 1e-3)`, then projected onto
    /// the bounds. Returns the largest relative change.
    fn step(&mut self, game: &Game, theta: &mut [Vec<f64>], e: &Evaluation, lr: f64) -> f64 {
        let mut change: f64 = 0.0;
        for (i, r) in game.robots.iter().enumerate() {
            let idx: Vec<usize> = (0..r.params.len())
                .filter(|&k| r.params[k].learnable)
                .collect();
            if idx.is_empty() {
                continue;
            }
            let li = e.losses[i];
            if li > self.last[i] {
                self.mu[i] = (self.mu[i] * 10.0).min(1e6);
            } else {
                self.mu[i] = (self.mu[i] / 3.0).max(1e-9);
            }
            self.last[i] = li;
            let rn = r.params.len();
            let q = idx.len();
            let h = nalgebra::DMatrix::from_fn(q, q, |a, b| {
                let v = 2.0 * e.normal[i][idx[a] * rn + idx[b]];
                if a == b {
                    v * (1.0 + self.mu[i]) + 1e-12
                } else {
                    v
                }
            });
            let g = nalgebra::DVector::from_fn(q, |a, _| -e.grads[i][idx[a]]);
            let step = match h.lu().solve(&g) {
                Some(s) if s.iter().all(|v| v.is_finite()) => s,
                _ => continue,
            };
            let scale = idx
                .iter()
                .zip(step.iter())
                .map(|(&k, d)| {
                    let cap = lr * theta[i][k].abs().max(1e-3);
                    if d.abs() > cap {
                        cap / d.abs()
                    } else {
                        1.0
                    }
                })
                .fold(1.0, f64::min);
            for (&k, d) in idx.iter().zip(step.iter()) {
                let p = &r.params[k];
                let old = theta[i][k];
                let new = (old + scale * d).clamp(p.lower, p.upper);
                change = change.max((new - old).abs() / old.abs().max(1.0));
                theta[i][k] = new;
            }
        }
        change
    }
}

/// Adds demonstration `demo`'s losses to `losses` and returns `∂L/∂z_i` per robot (zero on
/// the co-state rows).
pub(crate) fn loss_gradient(
    layout: &Layout,
    demo: &Demo,
    z: &[Vec<f64>],
    w: &LossWeights,
    losses: &mut [f64],
) -> Vec<Vec<f64>> {
    (0..z.len())
        .map(|i| {
            let target = demo.xi(layout, i);
            let mut g = vec![0.0; layout.size(i)];
            for (k, &tv) in target.iter().enumerate() {
                let wk = entry_weight(layout, i, k, w);
                let e = z[i][k] - tv;
                losses[i] += wk * e * e;
                g[k] = 2.0 * wk * e;
            }
            g
        })
        .collect()
}

/// Loss weight of entry `k` of robot i's `ξ_i = (x^{1..T}, u^{0..T-1})`.
fn entry_weight(layout: &Layout, i: usize, k: usize, w: &LossWeights) -> f64 {
    let (n, mu) = (layout.n[i], layout.m[i]);
    let nx = layout.horizon * n;
    if k < nx {
        w.state * w.state_components.get(k % n).copied().unwrap_or(1.0)
    } else {
        w.control
            * w.control_components
                .get((k - nx) % mu)
                .copied()
                .unwrap_or(1.0)
    }
}
