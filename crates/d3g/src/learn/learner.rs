//! D3G's learner: per demonstration a distributed forward solve at Θ, the loss against the
//! demonstration and the gradient through the distributed backward solver; the loop is
//! the [driver](super::driver)'s.

use super::driver::{self, Objective};
use super::gradient::{self, System};
use super::initial::InitialStates;
use super::loss::{loss_gradient, observed_weights};
use super::record::{Evaluation, IterationRecord, LearnResult};
use super::theta::Theta;
use super::{GradientMode, LearnSettings, OptimizerKind};
use crate::backward::{BackwardKind, BackwardWorkspace};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, Status};
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, Order};
use std::time::Instant;

/// A demonstration whose forward solve failed (diverged, singular) or whose loss was not
/// finite in some evaluation of a learning run.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoFailure {
    /// Demonstration index (order of the file or of generation).
    pub demo: usize,
    /// Evaluations in which it failed.
    pub evaluations: usize,
    /// The first such evaluation (0 = the initial parameters; rejected steps count).
    pub first_evaluation: usize,
    /// Why, in words (the status and residual, or the non-finite loss).
    pub reason: String,
}

/// Holds the demonstrations, warm starts and workspaces across iterations.
pub struct Learner {
    game: Game,
    layout: Layout,
    /// The parameters' learnable mask and bounds (values: the game's, as given), then the
    /// learned initial-state components of every demonstration (values: the guesses).
    theta: Theta,
    /// Which initial-state components are learned.
    initial: InitialStates,
    /// The learned initial states of the last [`Learner::run`], per demonstration and robot.
    estimates: Vec<Vec<Vec<f64>>>,
    demos: Vec<Demo>,
    /// One game per demonstration: only their initial states differ.
    games: Vec<Game>,
    warm: Vec<Option<Vec<Vec<f64>>>>,
    workspaces: Vec<BackwardWorkspace>,
    forward_ws: Vec<forward::ForwardWorkspace>,
    kkt: Kkt,
    /// Rejected evaluations of the last [`Learner::run`] (failed steps taken back).
    rejected: usize,
    /// Evaluations so far, and the demonstrations that failed in them.
    evaluations: usize,
    failures: Vec<DemoFailure>,
    /// Settings.
    pub settings: LearnSettings,
}

impl Learner {
    /// Checks the demonstrations against the game and prepares one game per demonstration.
    ///
    /// The demonstrations are masked with `settings.observe` first (what it does not
    /// observe becomes NaN), and its noise gives the loss weights.
    /// The components `settings.unknown_x0` names are learned per demonstration: the
    /// demonstrations' values for them are not read, the first guess comes from their
    /// observed positions ([`InitialStates::guess`]).
    pub fn new(
        game: &Game,
        mut demos: Vec<Demo>,
        settings: LearnSettings,
    ) -> Result<Self, GameError> {
        game.validate()?;
        if demos.is_empty() {
            return Err(GameError::Invalid(
                "learning needs at least one demonstration".into(),
            ));
        }
        let initial = InitialStates::resolve(game, &settings.unknown_x0, demos.len())
            .map_err(|e| GameError::Invalid(format!("learning.unknown_x0: {e}")))?;
        settings
            .observe
            .check(game)
            .map_err(|e| GameError::Invalid(format!("learning.{e}")))?;
        settings.observe.mask(game, &mut demos);
        initial.guess(game, &mut demos);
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
        let tied = Theta::from_game(game)
            .tied(&settings.ties)
            .map_err(GameError::Invalid)?;
        let games: Vec<Game> = demos.iter().map(|d| d.game_for(game)).collect();
        let n = demos.len();
        let theta = initial.extend(&tied, &demos);
        Ok(Learner {
            game: game.clone(),
            layout: game.layout(),
            theta,
            initial,
            estimates: Vec::new(),
            demos,
            games,
            warm: vec![None; n],
            workspaces: (0..n).map(|_| BackwardWorkspace::default()).collect(),
            forward_ws: (0..n)
                .map(|_| forward::ForwardWorkspace::default())
                .collect(),
            kkt: Kkt::default(),
            rejected: 0,
            evaluations: 0,
            failures: Vec::new(),
            settings,
        })
    }

    /// The game the learner was built from (its initial states and parameters; the
    /// parameters of every evaluation are in its records).
    pub fn game(&self) -> &Game {
        &self.game
    }

    /// The parameters of the game as given, with their learnable mask and bounds, then
    /// the learned initial-state entries (see [`Learner::initial`]).
    pub fn theta(&self) -> &Theta {
        &self.theta
    }

    /// Which initial-state components are learned and where they sit in Θ.
    pub fn initial(&self) -> &InitialStates {
        &self.initial
    }

    /// The demonstrations as learned from (learned initial-state components: their first
    /// guesses).
    pub fn demos(&self) -> &[Demo] {
        &self.demos
    }

    /// The initial states learned by the last [`Learner::run`] (`[d][i]`, whole states);
    /// empty if none is learned.
    pub fn initial_states(&self) -> &[Vec<Vec<f64>>] {
        &self.estimates
    }

    /// Starts demonstration d's next forward solve at `z` (one vector of unknowns per
    /// robot, e.g. built from the demonstration itself) instead of the last solution or a
    /// cold start. Ignored if `d` is out of range or the shapes do not fit the game.
    pub fn warm_start(&mut self, d: usize, z: Vec<Vec<f64>>) {
        let layout = &self.layout;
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
        let theta = self.at(thetas);
        let e = self.evaluate_theta(&theta, false)?;
        Ok((e.losses, e.forward_status))
    }

    /// Losses and gradients at parameters `thetas` (a tied parameter's gradient, the sum
    /// over its copies, at every copy).
    pub fn evaluate(&mut self, thetas: &[Vec<f64>]) -> Result<Evaluation, GameError> {
        let theta = self.at(thetas);
        self.evaluate_theta(&theta, true)
    }

    /// Losses and gradients at `theta` (this learner's parameters with any values), each
    /// copy of a tied parameter with its own gradient (not summed over the tie): what a
    /// joint learner adds up across games before it sums its ties.
    pub(crate) fn evaluate_copies(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        self.evaluate_untied(theta, true)
    }

    /// Runs Algorithm 1 from `init` (the [driver](super::driver)'s loop with the settings'
    /// optimizer). The observer sees every record and may return `false` to stop.
    pub fn run(
        &mut self,
        init: &[Vec<f64>],
        observer: &mut dyn FnMut(&IterationRecord) -> bool,
    ) -> Result<LearnResult, GameError> {
        let theta = self.at(init);
        theta.check_tied_values().map_err(GameError::Invalid)?;
        let settings = self.settings.clone();
        let initial = self.initial.clone();
        // Records and results show θ; the learned initial states are kept apart.
        let mut shown = |r: &IterationRecord| observer(&initial.without_states(r));
        let (mut result, rejected) = driver::run_with_settings(self, theta, &settings, &mut shown)?;
        self.rejected = rejected;
        if !initial.is_empty() {
            self.estimates = initial.estimates(&result.params, &self.demos);
            initial.strip(&mut result.params);
            for r in &mut result.history {
                *r = initial.without_states(r);
            }
        }
        Ok(result)
    }

    /// The demonstrations whose forward solve failed or whose loss was not finite, in any
    /// evaluation so far (one entry per demonstration).
    pub fn demo_failures(&self) -> &[DemoFailure] {
        &self.failures
    }

    fn note_failure(&mut self, demo: usize, reason: String) {
        let evaluation = self.evaluations;
        match self.failures.iter_mut().find(|f| f.demo == demo) {
            Some(f) => f.evaluations += 1,
            None => self.failures.push(DemoFailure {
                demo,
                evaluations: 1,
                first_evaluation: evaluation,
                reason,
            }),
        }
    }

    /// How many evaluations the last [`Learner::run`] rejected: steps whose forward solve
    /// failed (diverged, singular) or whose loss was not finite, taken back and halved.
    pub fn rejected(&self) -> usize {
        self.rejected
    }

    /// Θ with the mask and bounds of the game and the values `thetas`.
    fn at(&self, thetas: &[Vec<f64>]) -> Theta {
        let mut theta = self.theta.clone();
        theta.set_values(thetas);
        theta
    }

    /// The evaluation with every tie's gradient summed over its copies.
    fn evaluate_theta(
        &mut self,
        theta: &Theta,
        with_gradient: bool,
    ) -> Result<Evaluation, GameError> {
        let mut eval = self.evaluate_untied(theta, with_gradient)?;
        theta.sum_ties(&mut eval.grads);
        Ok(eval)
    }

    fn evaluate_untied(
        &mut self,
        theta: &Theta,
        with_gradient: bool,
    ) -> Result<Evaluation, GameError> {
        let mut eval = Evaluation::zero(theta);
        let local = with_gradient && self.settings.mode == GradientMode::Local;
        if local {
            eval.normal = (0..theta.robots())
                .map(|i| vec![0.0; theta.len(i) * theta.len(i)])
                .collect();
        }
        let all_weights = self
            .settings
            .observe
            .weights(&self.game, &self.settings.weights)
            .entries(&self.layout);
        for d in 0..self.demos.len() {
            // Entries the demonstration did not observe weigh nothing (loss and
            // Gauss–Newton matrix alike).
            let weights = observed_weights(&self.layout, &self.demos[d], &all_weights);
            theta.apply(&mut self.games[d]);
            self.initial.apply(theta, d, &mut self.games[d]);
            let t0 = Instant::now();
            let mut sol = forward::solve_with(
                &self.games[d],
                &self.settings.forward,
                self.warm[d].as_deref(),
                &mut self.forward_ws[d],
            )?;
            let broke = |s: Status| matches!(s, Status::Diverged | Status::Singular);
            if broke(sol.status) && self.warm[d].is_some() {
                // The warm start (the last equilibrium, or the demonstration itself) may be
                // what failed: try once from a cold start.
                let cold = forward::solve_with(
                    &self.games[d],
                    &self.settings.forward,
                    None,
                    &mut self.forward_ws[d],
                )?;
                if !broke(cold.status) {
                    sol = cold;
                }
            }
            eval.forward_seconds += t0.elapsed().as_secs_f64();
            eval.traffic.add(&sol.traffic);
            eval.add_forward(sol.status, sol.iterations, sol.residual);
            let before: Vec<bool> = eval.losses.iter().map(|l| l.is_finite()).collect();
            let dl = loss_gradient(
                &self.layout,
                &self.demos[d],
                &sol.z,
                &weights,
                &mut eval.losses,
            );
            if broke(sol.status) {
                // Not silently dropped: a failed solve's point is no equilibrium, so this
                // demonstration's loss is unknown (NaN), and the evaluation fails.
                eval.losses.iter_mut().for_each(|l| *l = f64::NAN);
                self.note_failure(
                    d,
                    format!(
                        "the forward solve ended {} (||K||∞ = {:.3e}) from its initial state",
                        sol.status, sol.residual
                    ),
                );
            } else if let Some(i) =
                (0..before.len()).find(|&i| before[i] && !eval.losses[i].is_finite())
            {
                self.note_failure(
                    d,
                    format!(
                        "its loss is {} for robot {i} (a value in the demonstration too large?)",
                        eval.losses[i]
                    ),
                );
            }
            if with_gradient {
                self.backward(d, theta, &sol.z, &dl, &weights, &mut eval)?;
            }
            // A failed solve's point is no start for the next one (the step is taken back).
            self.warm[d] = if sol.residual.is_finite() && !broke(sol.status) {
                Some(sol.z)
            } else {
                None
            };
        }
        self.evaluations += 1;
        Ok(eval)
    }

    /// Adds demonstration d's gradient at its equilibrium `z` (loss gradient `dl`) to
    /// `eval`, with the time and the backward outcome.
    fn backward(
        &mut self,
        d: usize,
        theta: &Theta,
        z: &[Vec<f64>],
        dl: &[Vec<f64>],
        weights: &[Vec<f64>],
        eval: &mut Evaluation,
    ) -> Result<(), GameError> {
        let t1 = Instant::now();
        let game = &self.games[d];
        // The one assembly at the equilibrium, shared by the backward system and the
        // gradient (the forward status came from the solver's own last evaluation).
        self.kkt.evaluate(game, &self.layout, z, Order::Full);
        let lent = lend_lu(
            &mut self.forward_ws[d],
            &mut self.workspaces[d],
            &self.settings,
        );
        let sys = System {
            game,
            layout: &self.layout,
            kkt: &self.kkt,
            settings: &self.settings.backward,
            ws: &mut self.workspaces[d],
        };
        let cols = self.initial.columns(theta, d);
        let report = match self.settings.mode {
            GradientMode::Full => gradient::full(sys, &cols, dl, &mut eval.grads),
            GradientMode::Local => gradient::local(
                sys,
                theta,
                &cols,
                dl,
                weights,
                &mut eval.grads,
                &mut eval.normal,
            ),
        };
        if let Some((n, e)) = lent {
            self.forward_ws[d].lu = self.workspaces[d].global.take().map(|lu| (n, e, lu));
        }
        let report = report?;
        eval.backward_seconds += t1.elapsed().as_secs_f64();
        eval.traffic.add(&report.traffic);
        eval.add_backward(report.status, report.rounds, report.residual);
        Ok(())
    }
}

/// Lends newton's sparse LU to a `direct` backward solve of the same demonstration: `A`
/// has the same pattern in both, so one symbolic analysis serves both (the numeric factors
/// are overwritten; newton refactors before its next step). Returns the cache key to give
/// it back with, if lent.
fn lend_lu(
    forward: &mut forward::ForwardWorkspace,
    backward: &mut BackwardWorkspace,
    settings: &LearnSettings,
) -> Option<(usize, usize)> {
    if settings.backward.solver != BackwardKind::Direct
        || settings.forward.solver != forward::SolverKind::Newton
        || backward.global.is_some()
    {
        return None;
    }
    let (n, e, lu) = forward.lu.take()?;
    backward.global = Some(lu);
    Some((n, e))
}

impl Objective for Learner {
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        self.evaluate_theta(theta, true)
    }
}
