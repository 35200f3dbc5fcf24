//! The one learning loop, shared by D3G's [`Learner`](super::Learner) and the GT-IRL
//! baseline: evaluate at Θ, record, let the observer watch, check the stop rules, take one
//! optimizer step.
//!
//! A step whose evaluation fails (a non-finite total loss or a diverged/singular forward
//! solve) is rejected: the step is halved towards the last good parameters (a few times),
//! and if that does not help the loop stops at the last good parameters
//! ([`StopReason::SolverFailure`]); see [`run_counted`].
//!
//! Stop rules, in this order after every evaluation: a failed evaluation of the initial
//! parameters ([`StopReason::SolverFailure`]); the total loss at or
//! below `loss_tol`; the observer returned `false` or a stop was requested through
//! [`crate::interrupt`] ([`StopReason::Interrupted`]; the iteration is recorded first); the
//! iteration limit. After a step
//! whose largest relative change is at most `param_tol`, Θ is evaluated once more so that
//! the last record is at the returned parameters ([`StopReason::ParameterChange`]).

use super::optimizer::Optimizer;
use super::record::{Evaluation, IterationRecord, LearnResult, StopReason};
use super::theta::Theta;
use crate::error::GameError;
use crate::forward::Status;

/// Loss and gradient at a parameter point: what the driver evaluates.
pub trait Objective {
    /// Evaluates the losses and gradients at `theta` (gradients zero on fixed parameters).
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError>;
}

/// The loop's settings: step size, limits and tolerances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    /// Learning rate η.
    pub lr: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Stop when the total loss is at most this.
    pub loss_tol: f64,
    /// Stop when no parameter changes by more than this (relative to max(1, |θ|)).
    pub param_tol: f64,
}

/// Runs the loop from `theta`. The observer sees every record (except the extra one after
/// a parameter-change stop) and may return `false` to stop. See [`run_counted`].
pub fn run(
    objective: &mut dyn Objective,
    theta: Theta,
    optimizer: &mut dyn Optimizer,
    s: &LoopSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<LearnResult, GameError> {
    run_counted(objective, theta, optimizer, s, observer).map(|(r, _)| r)
}

/// [`run_counted`] with the optimizer and the loop settings of `settings`.
pub fn run_with_settings(
    objective: &mut dyn Objective,
    theta: Theta,
    settings: &super::LearnSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<(LearnResult, usize), GameError> {
    let mut optimizer = settings.optimizer.build(&theta);
    let s = settings.loop_settings();
    run_counted(objective, theta, optimizer.as_mut(), &s, observer)
}

/// How many times a failed step is halved towards the last good parameters before the loop
/// gives up (stopping with those parameters, [`StopReason::SolverFailure`]).
pub const MAX_HALVINGS: usize = 4;

/// [`run`], also returning the number of rejected evaluations: a step whose evaluation
/// failed (a diverged or singular forward solve, or a non-finite loss) is not taken; the
/// loop goes back to the last good parameters and halves the step (at most
/// [`MAX_HALVINGS`] times), and if even the shortest step fails it stops there. So the
/// history holds only good evaluations (after the first) and the returned parameters are
/// the last good ones.
pub fn run_counted(
    objective: &mut dyn Objective,
    mut theta: Theta,
    optimizer: &mut dyn Optimizer,
    s: &LoopSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<(LearnResult, usize), GameError> {
    let mut history = Vec::new();
    let mut stop = StopReason::MaxIterations;
    let mut rejected = 0;
    let mut e = objective.evaluate_at(&theta)?;
    for iter in 0..=s.max_iters {
        let record = IterationRecord::new(iter, &e, &theta);
        let keep_going = observer(&record) && !crate::interrupt::requested();
        history.push(record);
        if let Some(reason) = stop_after(&e, keep_going, s) {
            stop = reason;
            break;
        }
        if iter == s.max_iters {
            break;
        }
        let mut trial = theta.clone();
        let change = optimizer.step(&mut trial, &e, s.lr);
        let mut te = objective.evaluate_at(&trial)?;
        let mut halvings = 0;
        while failed(&te) && halvings < MAX_HALVINGS {
            rejected += 1;
            halvings += 1;
            halve_towards(&mut trial, &theta);
            te = objective.evaluate_at(&trial)?;
        }
        if failed(&te) {
            rejected += 1;
            stop = StopReason::SolverFailure;
            break;
        }
        (theta, e) = (trial, te);
        if change <= s.param_tol {
            history.push(IterationRecord::new(iter + 1, &e, &theta));
            stop = StopReason::ParameterChange;
            break;
        }
    }
    let params = match history.last() {
        Some(r) => r.params.clone(),
        None => theta.values().to_vec(),
    };
    let result = LearnResult {
        params,
        history,
        stop,
    };
    Ok((result, rejected))
}

/// Whether an evaluation failed: a non-finite total loss or a diverged/singular solve.
pub(crate) fn failed(e: &Evaluation) -> bool {
    !e.total().is_finite() || matches!(e.forward_status, Status::Diverged | Status::Singular)
}

/// Moves every learnable parameter of `trial` halfway back to `good` (inside the bounds,
/// since both points are).
pub(crate) fn halve_towards(trial: &mut Theta, good: &Theta) {
    for c in 0..good.columns().len() {
        let (i, k) = good.columns()[c];
        let (g, t) = (good.values()[i][k], trial.values()[i][k]);
        trial.update(i, k, g + 0.5 * (t - g));
    }
}

/// The stop rule an evaluation triggers, if any.
pub(crate) fn stop_after(e: &Evaluation, keep_going: bool, s: &LoopSettings) -> Option<StopReason> {
    if failed(e) {
        Some(StopReason::SolverFailure)
    } else if e.total() <= s.loss_tol {
        Some(StopReason::LossTolerance)
    } else if !keep_going {
        Some(StopReason::Interrupted)
    } else {
        None
    }
}
