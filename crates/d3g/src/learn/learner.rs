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
use crate::backward::{BackwardKind, BackwardReport, BackwardSettings, BackwardWorkspace};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, Status};
use crate::game::{Game, Layout};
use crate::kkt::{Kkt, Order};
use crate::parallel;
use crate::runtime::Execution;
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
    /// Per demonstration, its game, warm start and workspaces.
    work: Vec<DemoWork>,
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
        let theta = initial.extend(&tied, &demos);
        Ok(Learner {
            game: game.clone(),
            layout: game.layout(),
            theta,
            initial,
            estimates: Vec::new(),
            demos,
            work: games
                .into_iter()
                .enumerate()
                .map(|(d, g)| DemoWork::new(d, g))
                .collect(),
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
        if let Some(w) = self.work.get_mut(d).filter(|_| fits) {
            w.warm = Some(z);
            w.sensitivity = None;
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
        let local =
            with_gradient && self.settings.mode == GradientMode::Local && !self.local_by_adjoints();
        let all_weights = self
            .settings
            .observe
            .weights(&self.game, &self.settings.weights)
            .entries(&self.layout);
        let (workers, forward) = self.demo_threads();
        let shared = Shared {
            layout: &self.layout,
            settings: &self.settings,
            forward: &forward,
            initial: &self.initial,
            theta,
            all_weights: &all_weights,
            local,
            by_adjoints: self.local_by_adjoints(),
            with_gradient,
        };
        let demos = &self.demos;
        // Two phases, each over the demonstrations at once (they are independent): the
        // forward solves, then the backward solves. Each phase's time is its wall time.
        let t0 = Instant::now();
        let mut parts: Vec<(&mut DemoWork, Option<Result<DemoPart, GameError>>)> =
            self.work.iter_mut().map(|w| (w, None)).collect();
        parallel::map_mut(&mut parts, workers, |d, (w, part)| {
            *part = Some(w.forward(&shared, &demos[d]));
        });
        let forward_seconds = t0.elapsed().as_secs_f64();
        // The losses one demonstration after another, summed in the order of the robots'
        // own learners (bit for bit the same sums).
        let mut eval = Evaluation::zero(theta);
        if local {
            eval.normal = normal_zeros(theta);
        }
        for (d, (_, part)) in parts.iter_mut().enumerate() {
            if let Some(Ok(p)) = part {
                add_loss(&self.layout, &demos[d], p, &mut eval.losses);
            }
        }
        let t1 = Instant::now();
        let backward_workers = if with_gradient { workers } else { 1 };
        parallel::map_mut(&mut parts, backward_workers, |_, (w, part)| {
            if let Some(Ok(p)) = part {
                if let Err(e) = w.finish(&shared, p) {
                    *part = Some(Err(e));
                }
            }
        });
        let backward_seconds = if with_gradient {
            t1.elapsed().as_secs_f64()
        } else {
            0.0
        };
        // Merged in demonstration order, so the sums do not depend on the threads.
        let mut failures = Vec::new();
        for (d, (_, part)) in parts.into_iter().enumerate() {
            let part = part.expect("every demonstration's forward phase ran")?;
            eval.absorb(&part.eval);
            if let Some(reason) = part.failure {
                failures.push((d, reason));
            }
        }
        eval.forward_seconds = forward_seconds;
        eval.backward_seconds = backward_seconds;
        for (d, reason) in failures {
            self.note_failure(d, reason);
        }
        self.evaluations += 1;
        Ok(eval)
    }

    /// How many demonstrations are solved at once, and the forward settings of each solve.
    /// The threads go to the demonstrations first (each solve then gets the rest, at least
    /// one) when the solves are centralised (newton and `direct`): a distributed solver's
    /// robots already run on the threads.
    fn demo_threads(&self) -> (usize, forward::ForwardSettings) {
        let threads = self.settings.forward.execution().threads();
        let centralised = self.settings.forward.solver == forward::SolverKind::Newton
            && self.settings.backward.solver == BackwardKind::Direct;
        let workers = if centralised {
            threads.min(self.work.len()).max(1)
        } else {
            1
        };
        let mut forward = self.settings.forward.clone();
        if workers > 1 {
            forward = forward.with_execution(Execution::with_threads(threads / workers));
        }
        (workers, forward)
    }
}

/// Zero Gauss–Newton matrices, one `r_i × r_i` per robot.
fn normal_zeros(theta: &Theta) -> Vec<Vec<f64>> {
    (0..theta.robots())
        .map(|i| vec![0.0; theta.len(i) * theta.len(i)])
        .collect()
}

/// Adds the loss of a demonstration's forward solution to `losses` (the evaluation's sums
/// so far) and keeps its gradient `∂L/∂z` for the backward; notes a failure: a solve that
/// broke (its loss is then NaN) or a loss that became non-finite here.
fn add_loss(layout: &Layout, demo: &Demo, part: &mut DemoPart, losses: &mut [f64]) {
    let Some(solved) = part.solved.as_mut() else {
        return;
    };
    let sol = &solved.sol;
    let before: Vec<bool> = losses.iter().map(|l| l.is_finite()).collect();
    solved.dl = loss_gradient(layout, demo, &sol.z, &solved.weights, losses);
    if matches!(sol.status, Status::Diverged | Status::Singular) {
        // Not silently dropped: a failed solve's point is no equilibrium, so this
        // demonstration's loss is unknown (NaN), and the evaluation fails.
        losses.iter_mut().for_each(|l| *l = f64::NAN);
        part.failure = Some(format!(
            "the forward solve ended {} (||K||∞ = {:.3e}) from its initial state",
            sol.status, sol.residual
        ));
    } else if let Some(i) = (0..before.len()).find(|&i| before[i] && !losses[i].is_finite()) {
        part.failure = Some(format!(
            "its loss is {} for robot {i} (a value in the demonstration too large?)",
            losses[i]
        ));
    }
}

/// What every demonstration's solves read in an evaluation.
struct Shared<'a> {
    layout: &'a Layout,
    settings: &'a LearnSettings,
    /// The forward settings of these solves (their threads: see `demo_threads`).
    forward: &'a forward::ForwardSettings,
    initial: &'a InitialStates,
    theta: &'a Theta,
    /// The loss weights of every ξ entry, before a demonstration's mask.
    all_weights: &'a [Vec<f64>],
    /// Whether the gradient is `local` through `Y = dz/dθ` (Gauss–Newton matrices).
    local: bool,
    /// Whether the `local` gradient is by adjoints ([`Learner::local_by_adjoints`]).
    by_adjoints: bool,
    /// Whether a gradient follows the forward solves.
    with_gradient: bool,
}

/// One demonstration's contribution to an evaluation, between and after its two phases.
struct DemoPart {
    /// Its gradient, Gauss–Newton matrices, statuses and traffic. Its losses stay zero:
    /// [`add_loss`] adds them to the evaluation's own sums; the times are the
    /// evaluation's.
    eval: Evaluation,
    /// Why it failed, if it did (noted in [`Learner::demo_failures`]).
    failure: Option<String>,
    /// The forward solution and what the backward needs there.
    solved: Option<Solved>,
}

/// A demonstration's forward solution with the loss gradient `∂L/∂z` there and the loss
/// weights of its observed entries.
struct Solved {
    sol: forward::Solution,
    dl: Vec<Vec<f64>>,
    weights: Vec<Vec<f64>>,
}

/// One demonstration's game (its initial state), warm start and workspaces: everything
/// its solves change, so that demonstrations can be solved at once.
struct DemoWork {
    /// Which demonstration (its index in the learner's).
    index: usize,
    game: Game,
    warm: Option<Vec<Vec<f64>>>,
    /// The sensitivities `dz/dθ` at the warm start (the `local` gradient's solve), for a
    /// first-order prediction of the next equilibrium.
    sensitivity: Option<Sensitivity>,
    backward_ws: BackwardWorkspace,
    forward_ws: forward::ForwardWorkspace,
    /// The KKT system at the equilibrium (the backward's).
    kkt: Kkt,
}

impl DemoWork {
    fn new(index: usize, game: Game) -> Self {
        DemoWork {
            index,
            game,
            warm: None,
            sensitivity: None,
            backward_ws: BackwardWorkspace::default(),
            forward_ws: forward::ForwardWorkspace::default(),
            kkt: Kkt::default(),
        }
    }

    /// This demonstration's equilibrium at `theta` predicted to first order from its warm
    /// start, `z + (dz/dθ) Δθ`: the solve then starts with a residual of order `|Δθ|²`
    /// instead of `|Δθ|`. `None` without sensitivities at the warm start, when Θ did not
    /// move, or when the prediction is not finite; and with a distributed forward solver,
    /// whose robots each know only their own Δθ (the robots' agents start from the last
    /// equilibrium, and this learner must do what they do).
    fn predicted_start(
        &self,
        layout: &Layout,
        settings: &LearnSettings,
        theta: &Theta,
    ) -> Option<Vec<Vec<f64>>> {
        if settings.forward.solver != forward::SolverKind::Newton {
            return None;
        }
        let (s, z) = (self.sensitivity.as_ref()?, self.warm.as_ref()?);
        let delta: Vec<f64> =
            s.at.iter()
                .map(|&(i, k, v)| theta.values().get(i)?.get(k).map(|now| now - v))
                .collect::<Option<_>>()?;
        if delta.iter().all(|&dv| dv == 0.0) {
            return None;
        }
        // dz (or, unsolved, −∂K/∂θ Δθ) stacked in the layout's order.
        let mut dz = vec![0.0; layout.total];
        for (l, (zl, yl)) in z.iter().zip(&s.y).enumerate() {
            let (offset, size) = (layout.offset[l], layout.size(l));
            if zl.len() != size || yl.len() != size * delta.len() {
                return None;
            }
            let dl = &mut dz[offset..offset + size];
            for (col, &dv) in delta.iter().enumerate().filter(|(_, dv)| **dv != 0.0) {
                let yc = &yl[col * size..(col + 1) * size];
                dl.iter_mut().zip(yc).for_each(|(a, b)| *a += dv * b);
            }
        }
        if !s.solved {
            // Newton's factors at hand (of a nearby A; its first chord step would use them
            // too): the prediction is as good as that step, without the residual there.
            let (n, _, lu) = self.forward_ws.lu.as_ref()?;
            if *n != layout.total || !lu.is_factored() {
                return None;
            }
            lu.solve_in_place(&mut dz).ok()?;
        }
        let out = forward::step(layout, z, &dz, 1.0);
        out.iter().flatten().all(|v| v.is_finite()).then_some(out)
    }

    /// The forward solve at `s.theta` (the loss follows in [`add_loss`]).
    fn forward(&mut self, s: &Shared<'_>, demo: &Demo) -> Result<DemoPart, GameError> {
        let d = self.index;
        let mut part = DemoPart {
            eval: Evaluation::zero(s.theta),
            failure: None,
            solved: None,
        };
        if s.local {
            part.eval.normal = normal_zeros(s.theta);
        }
        // Entries the demonstration did not observe weigh nothing (loss and Gauss–Newton
        // matrix alike).
        let weights = observed_weights(s.layout, demo, s.all_weights);
        s.theta.apply(&mut self.game);
        s.initial.apply(s.theta, d, &mut self.game);
        let predicted = self.predicted_start(s.layout, s.settings, s.theta);
        self.forward_ws.full_at_end = s.with_gradient;
        let mut sol = forward::solve_with(
            &self.game,
            s.forward,
            predicted.as_deref().or(self.warm.as_deref()),
            &mut self.forward_ws,
        )?;
        let broke = |st: Status| matches!(st, Status::Diverged | Status::Singular);
        // The start may be what failed. A prediction that overshot is retried from the
        // plain warm start (the last equilibrium, or the demonstration itself: the nearest
        // known point), a plain warm start from a cold start; each once.
        let mut retries: Vec<Option<&[Vec<f64>]>> = Vec::new();
        if predicted.is_some() {
            retries.push(self.warm.as_deref());
        }
        if self.warm.is_some() {
            retries.push(None);
        }
        for start in retries {
            if !broke(sol.status) {
                break;
            }
            let retry = forward::solve_with(&self.game, s.forward, start, &mut self.forward_ws)?;
            if !broke(retry.status) {
                sol = retry;
            }
        }
        let eval = &mut part.eval;
        eval.traffic.add(&sol.traffic);
        eval.add_forward(sol.status, sol.iterations, sol.residual);
        // The sensitivities belong to the point they were computed at.
        self.sensitivity = None;
        part.solved = Some(Solved {
            sol,
            dl: Vec::new(),
            weights,
        });
        Ok(part)
    }

    /// After the forward solve: the gradient (`with_gradient`), then the solution becomes
    /// the next warm start.
    fn finish(&mut self, s: &Shared<'_>, part: &mut DemoPart) -> Result<(), GameError> {
        let Some(Solved { sol, dl, weights }) = part.solved.take() else {
            return Ok(());
        };
        if s.with_gradient {
            self.backward(s, &sol.z, &dl, &weights, &mut part.eval)?;
        }
        // A failed solve's point is no start for the next one (the step is taken back).
        let broke = matches!(sol.status, Status::Diverged | Status::Singular);
        self.warm = (sol.residual.is_finite() && !broke).then_some(sol.z);
        Ok(())
    }

    /// Adds this demonstration's gradient at its equilibrium `z` (loss gradient `dl`) and
    /// the backward outcome to `eval`.
    fn backward(
        &mut self,
        s: &Shared<'_>,
        z: &[Vec<f64>],
        dl: &[Vec<f64>],
        weights: &[Vec<f64>],
        eval: &mut Evaluation,
    ) -> Result<(), GameError> {
        let game = &self.game;
        let layout = s.layout;
        // The one assembly at the equilibrium, shared by the backward system and the
        // gradient (the forward status came from the solver's own last evaluation): newton's
        // last evaluation when it was the full one (`ForwardWorkspace::full_at_end`).
        if std::mem::take(&mut self.forward_ws.final_full) {
            std::mem::swap(&mut self.kkt, &mut self.forward_ws.kkt[0]);
        } else {
            self.kkt.set_threads(s.forward.execution().threads());
            self.kkt.evaluate(game, layout, z, Order::Full);
        }
        let lent = lend_lu(&mut self.forward_ws, &mut self.backward_ws, s.settings);
        // `direct` gets this demonstration's threads (those of its forward solve), as the
        // KKT evaluation above; the distributed solvers' agents keep the learner's.
        let direct;
        let settings = if s.settings.backward.solver == BackwardKind::Direct {
            direct = BackwardSettings {
                execution: s.forward.execution(),
                ..s.settings.backward.clone()
            };
            &direct
        } else {
            &s.settings.backward
        };
        let sys = System {
            game,
            layout,
            kkt: &self.kkt,
            settings,
            ws: &mut self.backward_ws,
        };
        let cols = s.initial.columns(s.theta, self.index);
        let theta = s.theta;
        let at: Vec<(usize, usize, f64)> = cols
            .iter()
            .map(|&(i, k, _)| (i, k, theta.values()[i][k]))
            .collect();
        // The adjoints give no dz/dθ; −∂K/∂θ predicts the next start with one solve.
        let newton = s.settings.forward.solver == forward::SolverKind::Newton;
        let minus_c =
            |sys: &System<'_>| newton.then(|| gradient::minus_c(sys.kkt, game, sys.layout, &cols));
        let sensitivity = &mut self.sensitivity;
        let mut unsolved = |report: &BackwardReport, minus_c: Option<Vec<Vec<f64>>>| {
            if let Some(y) = minus_c.filter(|_| report.status == Status::Converged) {
                *sensitivity = Some(Sensitivity {
                    at: at.clone(),
                    y,
                    solved: false,
                });
            }
        };
        let report = match s.settings.mode {
            GradientMode::Full => {
                let c = minus_c(&sys);
                gradient::full(sys, &cols, dl, &mut eval.grads).inspect(|r| unsolved(r, c))
            }
            GradientMode::Local if s.by_adjoints => {
                let c = minus_c(&sys);
                gradient::local_by_adjoints(sys, &cols, dl, &mut eval.grads)
                    .inspect(|r| unsolved(r, c))
            }
            GradientMode::Local => gradient::local(
                sys,
                theta,
                &cols,
                dl,
                weights,
                &mut eval.grads,
                &mut eval.normal,
            )
            .map(|(report, y)| {
                let finite =
                    report.status == Status::Converged && y.iter().flatten().all(|v| v.is_finite());
                if finite {
                    self.sensitivity = Some(Sensitivity {
                        at,
                        y,
                        solved: true,
                    });
                }
                report
            }),
        };
        if let Some((n, e)) = lent {
            self.forward_ws.lu = self.backward_ws.global.take().map(|lu| (n, e, lu));
        }
        let report = report?;
        eval.traffic.add(&report.traffic);
        eval.add_backward(report.status, report.rounds, report.residual);
        Ok(())
    }
}

/// How the equilibrium moves with the parameters `at` (robot, index in Θ, value there):
/// per robot, `size_i × c` column-major columns `y`, which are `dz/dθ` when `solved` (the
/// `local` gradient's solve), else `−∂K/∂θ` (the `full` gradient's: `dz = A⁻¹ (−∂K/∂θ) Δθ`
/// is then one solve with newton's factors).
struct Sensitivity {
    at: Vec<(usize, usize, f64)>,
    y: Vec<Vec<f64>>,
    solved: bool,
}

impl Learner {
    /// Whether the `local` gradient is computed by one adjoint per robot
    /// ([`gradient::local_by_adjoints`]) rather than by `Y = dz/dθ`: when nothing needs `Y`
    /// itself (no Gauss–Newton matrices) and the backward is the centralised `direct` (the
    /// distributed solvers keep the paper's per-parameter columns, which their robots solve).
    fn local_by_adjoints(&self) -> bool {
        self.settings.mode == GradientMode::Local
            && self.settings.optimizer != OptimizerKind::GaussNewton
            && self.settings.backward.solver == BackwardKind::Direct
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::{Control, Formation, Goal};
    use crate::demo::{generate, DemoSpec};
    use crate::forward::ForwardSettings;
    use crate::game::Robot;
    use crate::graph::{Graph, GraphKind};
    use crate::model::builtin;
    use std::sync::Arc;

    /// Three double integrators in a path, goal and formation weights learnable.
    fn game() -> Game {
        let robots: Vec<Robot> = (0..3)
            .map(|i| {
                let x0 = vec![i as f64, 0.1 * i as f64, 0.0, 0.0];
                let mut r = Robot::new(
                    builtin("double_integrator").unwrap(),
                    x0,
                    [0.8 * i as f64, 3.0],
                );
                r.slot = [0.8 * i as f64, 0.0];
                r.add_term(Arc::new(Goal), 1.0 + 0.1 * i as f64, Some(5.0));
                r.add_term(Arc::new(Control::default()), 0.1, None);
                r.add_term(Arc::new(Formation), 0.5, None);
                for name in ["goal.weight", "formation.weight"] {
                    let k = r.param_index(name).unwrap();
                    r.params[k].learnable = true;
                }
                r
            })
            .collect();
        let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
        Game {
            horizon: 12,
            dt: 0.1,
            graph: Graph::build(&GraphKind::Path, 3, &pos).unwrap(),
            robots,
            obstacles: vec![],
        }
    }

    fn max_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
    }

    /// A learner on one demonstration of `g` (its equilibrium plus `noise`, seed `seed`),
    /// every solve to `tol`.
    fn learner_on(
        g: &Game,
        (noise, seed): (f64, u64),
        tol: f64,
        mode: GradientMode,
        optimizer: OptimizerKind,
    ) -> Learner {
        let forward = ForwardSettings::default().with_tol(tol);
        let spec = DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise,
            seed,
        };
        let demos = generate(g, &spec, &forward).unwrap();
        let settings = LearnSettings {
            forward,
            mode,
            optimizer,
            ..Default::default()
        };
        Learner::new(g, demos, settings).unwrap()
    }

    fn unicycle_crossing() -> Game {
        crate::scenario::builtin("unicycle-crossing")
            .unwrap()
            .unwrap()
            .game
    }

    /// `z + (dz/dθ)Δθ` after a `local` gradient evaluation is second-order accurate: its
    /// error against the equilibrium at θ + Δθ (solved to 1e-13) is far below the old
    /// equilibrium's and falls about 4× when Δθ halves.
    /// (Gauss–Newton: the `local` gradient through `Y`, whose prediction is `Y Δθ`.)
    #[test]
    fn the_predicted_start_is_second_order_accurate() {
        predicted_start_is_second_order_accurate(GradientMode::Local, OptimizerKind::GaussNewton);
    }

    /// The same after a `local` gradient by adjoints (Adam), whose prediction solves as the
    /// `full` gradient's does.
    #[test]
    fn the_local_adjoints_predicted_start_is_second_order_accurate() {
        predicted_start_is_second_order_accurate(GradientMode::Local, OptimizerKind::Adam);
    }

    /// The `local` gradient by one adjoint per robot (Adam, `direct`) equals the one by the
    /// sensitivities `Y = dz/dθ` (Gauss–Newton) to 1e-10 relative, on a nonlinear game
    /// (unicycles with collision avoidance) and the double integrators, at parameters away
    /// from the truth.
    #[test]
    fn the_local_gradient_by_adjoints_equals_the_one_by_sensitivities() {
        for g in [game(), unicycle_crossing()] {
            let grads = |optimizer| {
                let mut learner = learner_on(&g, (0.01, 3), 1e-12, GradientMode::Local, optimizer);
                assert_eq!(
                    learner.local_by_adjoints(),
                    optimizer == OptimizerKind::Adam
                );
                let theta: Vec<Vec<f64>> = learner
                    .theta()
                    .values()
                    .iter()
                    .map(|r| r.iter().map(|v| v * 1.2).collect())
                    .collect();
                learner.evaluate(&theta).unwrap().grads
            };
            let (by_adjoints, by_y) = (
                grads(OptimizerKind::Adam),
                grads(OptimizerKind::GaussNewton),
            );
            let scale = by_y.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(scale > 0.0);
            let diff = max_diff(&by_adjoints, &by_y);
            assert!(diff <= 1e-10 * scale, "{diff:.3e} (largest {scale:.3e})");
        }
    }

    /// Demonstrations solved at once on threads give the same evaluations, bit for bit, as
    /// one after another: losses, gradients, Gauss–Newton matrices, statuses and
    /// iterations, over three evaluations whose warm starts and predictions carry over
    /// (unicycles with collision avoidance, three demonstrations; `local` Gauss–Newton and
    /// `full` Adam).
    #[test]
    fn demonstrations_on_threads_evaluate_as_one_after_another_bit_for_bit() {
        let g = unicycle_crossing();
        let spec = DemoSpec {
            count: 3,
            perturbation: 0.05,
            noise: 0.01,
            seed: 5,
        };
        let tol = ForwardSettings::default().with_tol(1e-10);
        let demos = generate(&g, &spec, &tol).unwrap();
        let modes = [
            (GradientMode::Local, OptimizerKind::GaussNewton),
            (GradientMode::Full, OptimizerKind::Adam),
        ];
        for (mode, optimizer) in modes {
            let run = |threads: usize| {
                let forward = tol.clone().with_execution(Execution::with_threads(threads));
                let settings = LearnSettings {
                    forward,
                    mode,
                    optimizer,
                    ..Default::default()
                };
                let mut learner = Learner::new(&g, demos.clone(), settings).unwrap();
                assert_eq!(learner.demo_threads().0, threads.min(3));
                let theta0 = learner.theta().values().to_vec();
                [1.05, 1.1, 1.12]
                    .iter()
                    .map(|&f| {
                        let theta: Vec<Vec<f64>> = (0..theta0.len())
                            .map(|i| {
                                let t = learner.theta();
                                (0..theta0[i].len())
                                    .map(|k| {
                                        theta0[i][k] * if t.is_learnable(i, k) { f } else { 1.0 }
                                    })
                                    .collect()
                            })
                            .collect();
                        let e = learner.evaluate(&theta).unwrap();
                        assert_eq!(e.forward_status, Status::Converged);
                        (
                            e.losses,
                            e.grads,
                            e.normal,
                            e.forward_iterations,
                            e.forward_residual,
                            e.backward_residual,
                        )
                    })
                    .collect::<Vec<_>>()
            };
            let sequential = run(1);
            for threads in [2, 3, 6] {
                assert_eq!(run(threads), sequential, "{mode:?}, {threads} threads");
            }
        }
    }

    /// A predicted start that breaks the solve (here: sensitivities scaled by 1e300, so the
    /// start's residual overflows and newton stops `singular` or `diverged`) is retried
    /// from the plain warm start, the last equilibrium, not from a cold start: on unicycles
    /// with collision avoidance the retry converges in fewer newton iterations than a cold
    /// solve of the same game needs, to the equilibrium next to the old one.
    #[test]
    fn a_broken_predicted_start_is_retried_from_the_warm_start() {
        let g = unicycle_crossing();
        let forward = ForwardSettings::default().with_tol(1e-10);
        let (local, gn) = (GradientMode::Local, OptimizerKind::GaussNewton);
        let mut learner = learner_on(&g, (0.0, 2), 1e-10, local, gn);
        let theta0 = learner.theta().values().to_vec();
        learner.evaluate(&theta0).unwrap();
        let sens = learner.work[0]
            .sensitivity
            .as_mut()
            .expect("sensitivities after a local gradient");
        sens.y.iter_mut().flatten().for_each(|v| *v *= 1e300);
        let learnable = |i: usize, k: usize| learner.theta().is_learnable(i, k);
        let theta1: Vec<Vec<f64>> = (0..theta0.len())
            .map(|i| {
                let r = &theta0[i];
                (0..r.len())
                    .map(|k| if learnable(i, k) { r[k] * 1.01 } else { r[k] })
                    .collect()
            })
            .collect();
        let theta = learner.at(&theta1);
        let predicted = learner.work[0]
            .predicted_start(&learner.layout, &learner.settings, &theta)
            .expect("a finite prediction");
        let mut g1 = g.clone();
        theta.apply(&mut g1);
        let from_it = forward::solve_with(&g1, &forward, Some(&predicted), &mut Default::default());
        let broken = from_it.unwrap().status;
        assert!(
            matches!(broken, Status::Diverged | Status::Singular),
            "{broken:?}"
        );
        let eval = learner.evaluate(&theta1).unwrap();
        assert_eq!(eval.forward_status, Status::Converged);
        // The same game at θ1 from a cold start.
        let cold = forward::solve_with(&g1, &forward, None, &mut Default::default()).unwrap();
        assert_eq!(cold.status, Status::Converged);
        assert!(
            eval.forward_iterations < cold.iterations,
            "retry {} iterations, cold {}",
            eval.forward_iterations,
            cold.iterations
        );
    }

    /// The same after a `full` gradient evaluation, whose prediction solves
    /// `A dz = −(∂K/∂θ)Δθ` with newton's factors (those of this linear-quadratic game's `A`
    /// at the old parameters: exact to first order).
    #[test]
    fn the_full_gradients_predicted_start_is_second_order_accurate() {
        predicted_start_is_second_order_accurate(GradientMode::Full, OptimizerKind::Adam);
    }

    fn predicted_start_is_second_order_accurate(mode: GradientMode, optimizer: OptimizerKind) {
        let g = game();
        let tight = ForwardSettings::default().with_tol(1e-13);
        let mut learner = learner_on(&g, (0.0, 1), 1e-13, mode, optimizer);
        let theta0: Vec<Vec<f64>> = learner.theta().values().to_vec();
        let start: Vec<Vec<f64>> = theta0
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let scale = |k| {
                    if learner.theta().is_learnable(i, k) {
                        1.5
                    } else {
                        1.0
                    }
                };
                r.iter().enumerate().map(|(k, v)| v * scale(k)).collect()
            })
            .collect();
        learner.evaluate(&start).unwrap();
        let z0 = learner.work[0].warm.clone().unwrap();
        let mut errors = Vec::new();
        for h in [2e-2, 1e-2] {
            // Only the learnable parameters move (the others have no sensitivities).
            let all = learner.theta();
            let moved: Vec<Vec<f64>> = start
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let scale = |k| if all.is_learnable(i, k) { 1.0 + h } else { 1.0 };
                    r.iter().enumerate().map(|(k, v)| v * scale(k)).collect()
                })
                .collect();
            let theta = learner.at(&moved);
            let predicted = learner.work[0]
                .predicted_start(&learner.layout, &learner.settings, &theta)
                .expect("a prediction");
            let mut g1 = learner.work[0].game.clone();
            theta.apply(&mut g1);
            let exact = forward::solve(&g1, &tight, Some(&z0)).unwrap();
            assert_eq!(exact.status, Status::Converged);
            let (old, new) = (max_diff(&z0, &exact.z), max_diff(&predicted, &exact.z));
            assert!(
                new < 0.05 * old,
                "h = {h}: predicted {new:.3e}, old {old:.3e}"
            );
            errors.push(new);
        }
        let ratio = errors[1] / errors[0];
        assert!(
            ratio > 0.15 && ratio < 0.35,
            "error ratio {ratio:.3} when Δθ halves"
        );
    }
}
