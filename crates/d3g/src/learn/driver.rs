//! The one learning loop, shared by D3G's [`Learner`](super::Learner) and the GT-IRL
//! baseline: evaluate at Θ, record, let the observer watch, check the stop rules, take one
//! optimizer step.
//!
//! Stop rules, in this order after every evaluation: a non-finite total loss or a
//! diverged/singular forward solve ([`StopReason::SolverFailure`]); the total loss at or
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
/// a parameter-change stop) and may return `false` to stop.
pub fn run(
    objective: &mut dyn Objective,
    mut theta: Theta,
    optimizer: &mut dyn Optimizer,
    s: &LoopSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<LearnResult, GameError> {
    let mut history = Vec::new();
    let mut stop = StopReason::MaxIterations;
    for iter in 0..=s.max_iters {
        let e = objective.evaluate_at(&theta)?;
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
        if optimizer.step(&mut theta, &e, s.lr) <= s.param_tol {
            let e = objective.evaluate_at(&theta)?;
            history.push(IterationRecord::new(iter + 1, &e, &theta));
            stop = StopReason::ParameterChange;
            break;
        }
    }
    let params = match history.last() {
        Some(r) => r.params.clone(),
        None => theta.values().to_vec(),
    };
    Ok(LearnResult {
        params,
        history,
        stop,
    })
}

/// The stop rule an evaluation triggers, if any.
fn stop_after(e: &Evaluation, keep_going: bool, s: &LoopSettings) -> Option<StopReason> {
    let total = e.total();
    if !total.is_finite() || matches!(e.forward_status, Status::Diverged | Status::Singular) {
        Some(StopReason::SolverFailure)
    } else if total <= s.loss_tol {
        Some(StopReason::LossTolerance)
    } else if !keep_going {
        Some(StopReason::Interrupted)
    } else {
        None
    }
}
