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
//! Then one projected GD or Adam step on every learnable parameter, in the same loop as D3G
//! ([`crate::learn::driver`]: the same records, stop rules and observer), forward solves
//! warm-started from the previous iteration's equilibrium. Every record splits the
//! iteration time into forward and backward.

mod central_gradient;
mod central_lu;

pub use central_gradient::{central_gradient_solve, CentralGradientSettings, CentralSolution};

use super::{check_inputs, check_thetas};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, Status};
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, Order};
use crate::learn::{
    driver, loss_gradient, Evaluation, IterationRecord, LearnResult, LoopSettings, LossWeights,
    Objective, OptimizerKind, Theta,
};
use crate::linalg::SparseLu;
use std::time::Instant;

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
    /// Update rule: gd or adam (gauss-newton needs D3G's local sensitivities and is
    /// refused).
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
        if self.optimizer == OptimizerKind::GaussNewton {
            return bad(
                "gt-irl computes the full gradient only; the gauss-newton optimizer needs D3G's \
                 local sensitivities (use gd or adam)",
            );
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

    /// The loop's step size, limits and tolerances.
    pub fn loop_settings(&self) -> LoopSettings {
        LoopSettings {
            lr: self.lr,
            max_iters: self.max_iters,
            loss_tol: self.loss_tol,
            param_tol: self.param_tol,
            // The baseline as published: every step taken unless it broke the solve, and
            // no loss-stagnation stop (its results are those it had before the safe rule).
            loss_stall: 0.0,
            step_rule: crate::learn::StepRule::Plain,
        }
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

/// The GT-IRL learner: demonstrations, warm starts and the sparse symbolic factorisations
/// across iterations.
pub struct GtIrl {
    layout: Layout,
    /// The parameters' learnable mask and bounds (values: the game's, as given).
    theta: Theta,
    demos: Vec<Demo>,
    /// One game per demonstration: only their initial states differ.
    games: Vec<Game>,
    warm: Vec<Option<Vec<Vec<f64>>>>,
    lus: Vec<Option<SparseLu>>,
    kkt: Kkt,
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
        Ok(GtIrl {
            layout: game.layout(),
            theta: Theta::from_game(game),
            demos: demos.to_vec(),
            games: demos.iter().map(|d| d.game_for(game)).collect(),
            warm: vec![None; demos.len()],
            lus: (0..demos.len()).map(|_| None).collect(),
            kkt: Kkt::default(),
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
        let layout = &self.layout;
        let fits = z.len() == layout.n.len()
            && z.iter()
                .enumerate()
                .all(|(i, zi)| zi.len() == layout.size(i));
        if fits && d < self.warm.len() {
            self.warm[d] = Some(z);
        }
    }

    /// Loss and full gradient at `thetas` (one vector per robot, all parameters).
    pub fn evaluate(&mut self, thetas: &[Vec<f64>]) -> Result<Evaluation, GameError> {
        let theta = self.at(thetas)?;
        self.evaluate_at(&theta)
    }

    /// Runs GT-IRL from `init` in the [driver](crate::learn::driver)'s loop. The observer
    /// sees every record and may return `false` to stop.
    pub fn run(
        &mut self,
        init: &[Vec<f64>],
        observer: &mut dyn FnMut(&IterationRecord) -> bool,
    ) -> Result<LearnResult, GameError> {
        let theta = self.at(init)?;
        let mut optimizer = self.settings.optimizer.build(&theta);
        let s = self.settings.loop_settings();
        driver::run(self, theta, optimizer.as_mut(), &s, observer)
    }

    /// Θ with the game's mask and bounds and the checked values `thetas`.
    fn at(&self, thetas: &[Vec<f64>]) -> Result<Theta, GameError> {
        check_thetas(&self.games[0], thetas)?;
        let mut theta = self.theta.clone();
        theta.set_values(thetas);
        Ok(theta)
    }

    /// Demonstration d's centralized forward solve: unknowns, status, iterations, `||K||∞`.
    #[allow(clippy::type_complexity)]
    fn forward(&self, d: usize) -> Result<(Vec<Vec<f64>>, Status, usize, f64), GameError> {
        let game = &self.games[d];
        Ok(match &self.settings.forward {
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
        })
    }

    /// Adds demonstration d's full gradient `(∂L/∂z) Y` at its equilibrium (KKT blocks
    /// evaluated here) to `e`; a singular LU marks the backward status.
    fn backward(
        &mut self,
        d: usize,
        theta: &Theta,
        z: &[Vec<f64>],
        dl: Vec<Vec<f64>>,
        e: &mut Evaluation,
    ) {
        let layout = &self.layout;
        self.kkt.evaluate(&self.games[d], layout, z, Order::Full);
        let cols = theta.columns();
        let solved = central_lu::sensitivities(
            &self.kkt,
            &self.games[d],
            layout,
            cols,
            self.settings.dense,
            &mut self.lus[d],
        );
        match solved {
            Some((y, rel)) => {
                let n = layout.total;
                let dl_stacked: Vec<f64> = dl.into_iter().flatten().collect();
                for (col, &(i, k)) in cols.iter().enumerate() {
                    let yc = &y[col * n..(col + 1) * n];
                    e.grads[i][k] += dl_stacked.iter().zip(yc).map(|(a, b)| a * b).sum::<f64>();
                }
                e.add_backward(Status::Converged, 0, rel);
            }
            None => e.backward_status = Status::Singular,
        }
    }
}

impl Objective for GtIrl {
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        // A step may leave Θ non-finite (a non-finite gradient): refused, as at the start.
        check_thetas(&self.games[0], theta.values())?;
        let mut e = Evaluation::zero(theta);
        let weights = self.settings.weights.entries(&self.layout);
        for d in 0..self.demos.len() {
            theta.apply(&mut self.games[d]);
            let t0 = Instant::now();
            let (z, status, iters, residual) = self.forward(d)?;
            e.forward_seconds += t0.elapsed().as_secs_f64();
            e.add_forward(status, iters, residual);
            let t1 = Instant::now();
            let dl = loss_gradient(&self.layout, &self.demos[d], &z, &weights, &mut e.losses);
            self.backward(d, theta, &z, dl, &mut e);
            e.backward_seconds += t1.elapsed().as_secs_f64();
            self.warm[d] = if residual.is_finite() { Some(z) } else { None };
        }
        Ok(e)
    }
}

/// Runs GT-IRL (see the [module docs](self)) from `init` (one vector per robot, all
/// parameters) on `demos`. The observer sees every record and may return `false` to stop.
pub fn gt_irl(
    game: &Game,
    init: &[Vec<f64>],
    demos: &[Demo],
    settings: &GtIrlSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<LearnResult, GameError> {
    GtIrl::new(game, demos, settings)?.run(init, observer)
}
