//! The one learning loop, shared by D3G's [`Learner`](super::Learner) and the GT-IRL
//! baseline: evaluate at Θ, record, let the observer watch, check the stop rules, take one
//! optimizer step.
//!
//! **Step rule** ([`StepRule`], `docs/maths.md` §2 "Safe steps"). Under the default
//! [`StepRule::Safe`] a step is taken only if the evaluation at the new parameters is
//! sound: its forward solve converged, its backward solve converged (each where it did at
//! the current parameters), and its total loss is at most `(1 + LOSS_SLACK)` times the
//! current one ([`LOSS_SLACK`]). Under
//! [`StepRule::Plain`] (the paper's, unsafe) a step is taken back only if its total loss is
//! not finite or its forward solve diverged or was singular. A step that is not taken is
//! halved towards the last good parameters, at most [`MAX_HALVINGS`] times per
//! iteration ([`PLAIN_HALVINGS`] under the plain rule); if even the shortest step is refused, the loop stops at the last good
//! parameters with the stop reason of the rule that refused it ([`judge`],
//! [`Rejection::stop`]). Under the safe rule the halving is remembered: the next iteration's step is scaled
//! by the factor the last one was accepted at, doubled (at most 1), so an optimizer whose
//! steps keep overshooting (Adam's momentum in a narrow valley) takes shorter ones
//! instead of being refused every time.
//!
//! Stop rules, in this order after every evaluation: a failed evaluation of the initial
//! parameters ([`StopReason::SolverFailure`]); the total loss at or
//! below `loss_tol`; the observer returned `false` or a stop was requested through
//! [`crate::interrupt`] ([`StopReason::Interrupted`]; the iteration is recorded first); the
//! total loss did not fall by more than `loss_stall` (relative) over the last
//! [`STALL_WINDOW`] steps ([`StopReason::LossStagnation`]); the iteration limit. After an
//! accepted step whose parameters are within `param_tol` of where the steps are going
//! ([`relative_change`], [`settled`]), the loop stops with that step's evaluation as the
//! last record, at the returned parameters ([`StopReason::ParameterChange`]).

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

/// The loop's settings: step size, limits, tolerances and the step rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    /// Learning rate η.
    pub lr: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Stop when the total loss is at most this.
    pub loss_tol: f64,
    /// Stop when the parameters are within this of where their steps are going (relative,
    /// [`settled`]; 0: only when a step moves nothing).
    pub param_tol: f64,
    /// Stop when the total loss fell by at most this fraction of itself over the last
    /// [`STALL_WINDOW`] steps (0: never).
    pub loss_stall: f64,
    /// Which steps are taken.
    pub step_rule: StepRule,
}

/// Which steps the loop takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StepRule {
    /// A step is taken only if the evaluation there is sound: forward and backward solves
    /// converged (where they did at the current parameters) and the total loss at most
    /// `(1 + LOSS_SLACK)` times the current one.
    #[default]
    Safe,
    /// The paper's rule (unsafe): every step is taken unless its total loss is not finite
    /// or its forward solve diverged or was singular; a step that raises the loss, or
    /// whose forward or backward solve did not converge, is taken.
    Plain,
}

impl std::str::FromStr for StepRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "safe" => Ok(StepRule::Safe),
            "plain" => Ok(StepRule::Plain),
            _ => Err(format!("unknown step rule `{s}`; expected safe or plain")),
        }
    }
}

impl std::fmt::Display for StepRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StepRule::Safe => "safe",
            StepRule::Plain => "plain",
        })
    }
}

/// The relative slack of the safe rule's loss test: a step is refused if its total loss
/// exceeds the current one by more than this fraction of it (`L_new > (1 + 1e-3) L`; see
/// [`loss_ceiling`]). The slack lets a loss that is flat to rounding through; over `n`
/// accepted steps the loss can rise by at most a factor `(1 + 1e-3)^n`.
pub const LOSS_SLACK: f64 = 1e-3;

/// Below this fraction of the initial total loss a loss counts as rounding: the slack of
/// [`loss_ceiling`] is at least `LOSS_SLACK · LOSS_FLOOR · L_0`, so that a noise-free fit
/// whose loss reached its rounding level (e.g. 1e-25 from 1e2) is not stopped by a
/// rounding-sized rise.
pub const LOSS_FLOOR: f64 = 1e-12;

/// The largest total loss the safe rule accepts after a step from the total loss
/// `current`, in a run whose initial total loss was `initial`:
/// `current + LOSS_SLACK · max(|current|, LOSS_FLOOR · |initial|)`.
pub fn loss_ceiling(current: f64, initial: f64) -> f64 {
    current + LOSS_SLACK * current.abs().max(LOSS_FLOOR * initial.abs())
}

/// The number of steps over which [`LoopSettings::loss_stall`] measures the fall of the
/// total loss.
pub const STALL_WINDOW: usize = 20;

/// Why a step was not taken (one per rejected evaluation), in the order [`judge`] checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// The total loss is not finite or the forward solve diverged or was singular (both
    /// rules).
    SolverFailure,
    /// The forward solve did not converge (iteration limit, stalled line search): safe
    /// rule only.
    ForwardNotConverged,
    /// The backward solve did not converge: safe rule only.
    BackwardNotConverged,
    /// The total loss rose by more than [`LOSS_SLACK`] (relative): safe rule only.
    LossIncrease,
}

impl Rejection {
    /// The stop reason when even the shortest step is refused by this rule.
    pub fn stop(self) -> StopReason {
        match self {
            Rejection::SolverFailure => StopReason::SolverFailure,
            Rejection::ForwardNotConverged => StopReason::ForwardNotConverged,
            Rejection::BackwardNotConverged => StopReason::BackwardNotConverged,
            Rejection::LossIncrease => StopReason::LossIncrease,
        }
    }

    /// The snake-case name, as in learn.json.
    pub fn name(self) -> &'static str {
        match self {
            Rejection::SolverFailure => "solver_failure",
            Rejection::ForwardNotConverged => "forward_not_converged",
            Rejection::BackwardNotConverged => "backward_not_converged",
            Rejection::LossIncrease => "loss_increase",
        }
    }
}

/// Whether a step from the evaluation `current` to the evaluation `trial` is refused
/// under `rule`, and by which test; `ceiling` is the largest total loss accepted
/// ([`loss_ceiling`] of the current and the initial total loss). A solve that did not
/// converge refuses the step only if it converged at the current parameters: a step is
/// refused for making the evaluation less sound, not for what was already so (a backward
/// solve capped below the rounds it needs, say, which no step can mend; the warnings and
/// `backward_not_converged_iterations` report it). A forward solve that was interrupted
/// is not refused (the stop request ends the loop at the next record).
pub fn judge(
    rule: StepRule,
    ceiling: f64,
    current: &Evaluation,
    trial: &Evaluation,
) -> Option<Rejection> {
    if failed(trial) {
        return Some(Rejection::SolverFailure);
    }
    if rule == StepRule::Plain || trial.forward_status == Status::Interrupted {
        return None;
    }
    let worse = |now: Status, then: Status| !now.is_converged() && then.is_converged();
    if worse(trial.forward_status, current.forward_status) {
        Some(Rejection::ForwardNotConverged)
    } else if worse(trial.backward_status, current.backward_status) {
        Some(Rejection::BackwardNotConverged)
    } else if trial.total() > ceiling {
        Some(Rejection::LossIncrease)
    } else {
        None
    }
}

/// Whether the total loss stayed flat over the last [`STALL_WINDOW`] steps: the last
/// `STALL_WINDOW + 1` records of `history` lie within a band `max − min ≤ loss_stall · min`
/// (false with fewer records or `loss_stall` 0). A loss that oscillates (Adam's, say)
/// spans a wider band and is not stopped.
pub fn stagnated(history: &[IterationRecord], loss_stall: f64) -> bool {
    let n = history.len();
    if loss_stall <= 0.0 || n <= STALL_WINDOW {
        return false;
    }
    let window = &history[n - 1 - STALL_WINDOW..];
    let (lo, hi) = window
        .iter()
        .map(|r| r.total)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    // NaN never stagnates (it fails the comparison).
    hi - lo <= loss_stall * lo.abs()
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

/// How many times the safe rule halves a refused step towards the last good parameters
/// (down to 1/1024 of it) before the loop gives up (stopping with those parameters; the
/// stop reason is the last refusal's, [`Rejection::stop`]).
pub const MAX_HALVINGS: usize = 10;

/// How many times the plain rule halves a step that broke the solve (as before the safe
/// rule).
pub const PLAIN_HALVINGS: usize = 4;

/// The halving budget of one iteration under `rule`.
pub fn halvings(rule: StepRule) -> usize {
    match rule {
        StepRule::Safe => MAX_HALVINGS,
        StepRule::Plain => PLAIN_HALVINGS,
    }
}

/// [`run`], also returning the number of rejected evaluations: a step that the step rule
/// refuses ([`judge`]) is not taken; the loop goes back to the last good parameters and
/// halves the step (at most [`MAX_HALVINGS`] times), and if even the shortest step is
/// refused it stops there. So the history holds only accepted evaluations (after the
/// first) and the returned parameters are the last good ones. Every refusal's rule is in
/// [`LearnResult::rejections`].
pub fn run_counted(
    objective: &mut dyn Objective,
    mut theta: Theta,
    optimizer: &mut dyn Optimizer,
    s: &LoopSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<(LearnResult, usize), GameError> {
    let mut history = Vec::new();
    let mut stop = StopReason::MaxIterations;
    let mut rejections = Vec::new();
    let mut previous = None;
    let mut scale = 1.0;
    let mut e = objective.evaluate_at(&theta)?;
    for iter in 0..=s.max_iters {
        let record = IterationRecord::new(iter, &e, &theta);
        let keep_going = observer(&record) && !crate::interrupt::requested();
        history.push(record);
        if let Some(reason) = stop_after(&e, keep_going, s) {
            stop = reason;
            break;
        }
        if stagnated(&history, s.loss_stall) {
            stop = StopReason::LossStagnation;
            break;
        }
        if iter == s.max_iters {
            break;
        }
        let mut trial = theta.clone();
        optimizer.step(&mut trial, &e, s.lr);
        let change = relative_change(&theta, &trial);
        scale_towards(&mut trial, &theta, scale);
        let mut te = objective.evaluate_at(&trial)?;
        let ceiling = loss_ceiling(e.total(), history[0].total);
        let mut refused = judge(s.step_rule, ceiling, &e, &te);
        let mut halvings = 0;
        while let Some(why) = refused.filter(|_| halvings < self::halvings(s.step_rule)) {
            rejections.push(why);
            halvings += 1;
            if s.step_rule == StepRule::Safe {
                scale *= 0.5;
            }
            halve_towards(&mut trial, &theta);
            te = objective.evaluate_at(&trial)?;
            refused = judge(s.step_rule, ceiling, &e, &te);
        }
        if let Some(why) = refused {
            rejections.push(why);
            stop = why.stop();
            break;
        }
        if halvings == 0 {
            scale = (2.0 * scale).min(1.0);
        }
        (theta, e) = (trial, te);
        if settled(change, previous, s.param_tol) {
            history.push(IterationRecord::new(iter + 1, &e, &theta));
            stop = StopReason::ParameterChange;
            break;
        }
        previous = Some(change);
    }
    let params = match history.last() {
        Some(r) => r.params.clone(),
        None => theta.values().to_vec(),
    };
    let rejected = rejections.len();
    let result = LearnResult {
        params,
        history,
        stop,
        rejections,
    };
    Ok((result, rejected))
}

/// The largest relative change of a learnable parameter proposed by a step from `old` to
/// `new`: `|Δθ| / s` with `s` = [`Theta::step_scale`] at `old` (`|θ|`, at least 1e-3; at
/// least 1 for learned initial-state entries), the scale the Gauss–Newton step cap uses.
pub fn relative_change(old: &Theta, new: &Theta) -> f64 {
    old.columns()
        .iter()
        .map(|&(i, k)| (new.values()[i][k] - old.values()[i][k]).abs() / old.step_scale(i, k))
        .fold(0.0, f64::max)
}

/// The parameter-change stop: whether the parameters, having moved by `change`
/// ([`relative_change`]) in this step and by `previous` in the one before, are within
/// `tol` of where they are going. With a contraction `ρ = change / previous < 1` the rest
/// of a linearly converging path from the last point is at most `change / (1 − ρ)` (this
/// step and all those after it); with `ρ ≥ 1` the run is not converging; on the first step
/// (no `previous`) the step itself. So a slowly contracting run (ρ near 1, where every
/// step is small but many remain) is not stopped early. A NaN change never stops.
pub fn settled(change: f64, previous: Option<f64>, tol: f64) -> bool {
    let remaining = match previous {
        Some(p) if p > 0.0 => {
            let rho = change / p;
            if rho < 1.0 {
                change / (1.0 - rho)
            } else {
                f64::INFINITY
            }
        }
        _ => change,
    };
    remaining <= tol
}

/// Whether an evaluation failed: a non-finite total loss or a diverged/singular solve.
pub(crate) fn failed(e: &Evaluation) -> bool {
    !e.total().is_finite() || matches!(e.forward_status, Status::Diverged | Status::Singular)
}

/// Moves every learnable parameter of `trial` to `good + s (trial − good)` (nothing for
/// `s = 1`; inside the bounds, since both points are).
pub(crate) fn scale_towards(trial: &mut Theta, good: &Theta, s: f64) {
    if s == 1.0 {
        return;
    }
    for c in 0..good.columns().len() {
        let (i, k) = good.columns()[c];
        let (g, t) = (good.values()[i][k], trial.values()[i][k]);
        trial.update(i, k, g + s * (t - g));
    }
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
