//! The records a pipeline run produces (the CLI writes them as learn.json and report.json;
//! the Python package returns them as dicts). Field names are the JSON keys.

use crate::forward::Status;
use crate::learn::{IterationRecord, Rejection, StopReason};
use crate::metrics::{
    closest_pair, formation_error, obstacle_clearance, order_swaps, payload_low, ClosestPair,
    FormationError, ObstacleClearance, PayloadLow,
};
use crate::trajectory::Trajectory;
use crate::Game;
use serde::Serialize;

/// Snake-case name of a stop reason, as in the JSON files.
pub fn stop_name(s: StopReason) -> String {
    match s {
        StopReason::MaxIterations => "max_iterations",
        StopReason::LossTolerance => "loss_tolerance",
        StopReason::ParameterChange => "parameter_change",
        StopReason::Interrupted => "interrupted",
        StopReason::SolverFailure => "solver_failure",
        StopReason::ForwardNotConverged => "forward_not_converged",
        StopReason::BackwardNotConverged => "backward_not_converged",
        StopReason::LossIncrease => "loss_increase",
        StopReason::LossStagnation => "loss_stagnation",
    }
    .to_string()
}

/// A parameter value for tables: six decimals in a readable range, else scientific.
pub fn fmt_value(v: f64) -> String {
    if v == 0.0 || (1e-3..1e6).contains(&v.abs()) {
        format!("{v:.6}")
    } else {
        format!("{v:.5e}")
    }
}

/// Where the demonstrations came from.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DemoSource {
    /// The file they were read from (or written to, when generated).
    pub file: Option<String>,
    /// How they were generated, if they were.
    pub generated: Option<GeneratedRecord>,
}

/// How demonstrations were generated.
#[derive(Debug, Clone, Serialize)]
pub struct GeneratedRecord {
    /// Number of demonstrations.
    pub count: usize,
    /// Noise σ.
    pub noise: f64,
    /// Random seed.
    pub seed: u64,
    /// Initial-position perturbation σ.
    pub perturbation: f64,
}

/// One learnable parameter: where it is and its values.
#[derive(Debug, Clone, Serialize)]
pub struct ParamRecord {
    /// Robot index.
    pub robot: usize,
    /// Display name, e.g. `goal.weight`.
    pub name: String,
    /// The scenario's value (the truth for generated demonstrations).
    #[serde(rename = "true")]
    pub truth: f64,
    /// Initial guess.
    pub init: f64,
    /// Learned value.
    pub learned: f64,
    /// `|learned − true| / |true|` (absolute if the truth is 0).
    pub relative_error: f64,
    /// Lower bound.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
    /// Its gradient was exactly 0 at every evaluation of learning: the loss does not
    /// depend on it (it cancels out of its robot's equilibrium conditions, e.g. a
    /// formation scale whose neighbours' slots are symmetric about the robot's own), so the
    /// demonstrations cannot determine it and it keeps its initial value.
    pub zero_gradient: bool,
}

/// Relative error of a learned value against the truth (absolute where the truth is 0).
pub fn relative_error(learned: f64, truth: f64) -> f64 {
    let e = (learned - truth).abs();
    if truth != 0.0 {
        e / truth.abs()
    } else {
        e
    }
}

/// Every learnable parameter of `game` (whose values are the truth) with its initial and
/// learned value, and whether its gradient was exactly 0 in every record of `history`.
pub fn param_records(
    game: &Game,
    init: &[Vec<f64>],
    learned: &[Vec<f64>],
    history: &[IterationRecord],
) -> Vec<ParamRecord> {
    let informative = some_gradient_nonzero(history);
    let mut out = Vec::new();
    for (i, r) in game.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            if p.learnable {
                let zero_gradient = informative && gradient_always_zero(history, i, k);
                out.push(ParamRecord {
                    robot: i,
                    name: p.name.clone(),
                    truth: p.value,
                    init: init[i][k],
                    learned: learned[i][k],
                    relative_error: relative_error(learned[i][k], p.value),
                    lower: p.lower,
                    upper: p.upper,
                    zero_gradient,
                });
            }
        }
    }
    out
}

/// Whether some gradient of the team was not 0 in some record: only then does a zero
/// gradient say something about one parameter (a loss flat in every direction, e.g.
/// exactly 0 throughout, does not).
fn some_gradient_nonzero(history: &[IterationRecord]) -> bool {
    history
        .iter()
        .any(|h| h.grads.iter().flatten().any(|&g| g != 0.0))
}

/// Whether robot `i`'s parameter `k` had a gradient of exactly 0 in every record (false
/// for no records, and for a NaN or a missing entry).
fn gradient_always_zero(history: &[IterationRecord], i: usize, k: usize) -> bool {
    !history.is_empty()
        && history
            .iter()
            .all(|h| h.grads.get(i).and_then(|g| g.get(k)) == Some(&0.0))
}

/// The learning settings used.
#[derive(Debug, Clone, Serialize)]
pub struct SettingsRecord {
    /// Gradient mode.
    pub grad: String,
    /// Optimizer.
    pub optimizer: String,
    /// Learning rate.
    pub lr: f64,
    /// Iteration limit.
    pub iters: usize,
    /// Backward solver.
    pub backward: String,
    /// Forward solver.
    pub solver: String,
    /// Loss tolerance.
    pub loss_tol: f64,
    /// Parameter-change tolerance.
    pub param_tol: f64,
    /// Loss-stagnation tolerance (relative fall over the stall window).
    pub loss_stall: f64,
    /// Step rule: `safe` or `plain`.
    pub step_rule: String,
    /// Iteration or round limit of each forward solve (`--max-iters`).
    pub forward_max_iters: usize,
    /// Round limit of each iterative backward solve (`--max-rounds`).
    pub backward_max_rounds: usize,
}

/// Loss at the start and the end.
#[derive(Debug, Clone, Serialize)]
pub struct LossRecord {
    /// Total loss at the initial guess.
    pub initial: f64,
    /// Total loss at the learned parameters.
    #[serde(rename = "final")]
    pub last: f64,
    /// initial / final.
    pub drop: f64,
    /// Per-robot losses at the initial guess.
    pub initial_per_robot: Vec<f64>,
    /// Per-robot losses at the learned parameters.
    pub final_per_robot: Vec<f64>,
}

/// Where the learning time went (s).
#[derive(Debug, Clone, Serialize)]
pub struct TimingRecord {
    /// The learning loop.
    pub seconds: f64,
    /// Forward solves in it.
    pub forward_seconds: f64,
    /// KKT evaluation and backward solves in it.
    pub backward_seconds: f64,
    /// `seconds` over the number of evaluations (iteration 0 included).
    pub per_iteration_ms: f64,
    /// The fit solves after learning.
    pub fit_seconds: f64,
}

/// Solver statuses of a learning run.
#[derive(Debug, Clone, Serialize)]
pub struct StatusRecord {
    /// Forward status at the last iteration.
    pub forward: String,
    /// Backward status at the last iteration.
    pub backward: String,
    /// Iterations whose forward solve did not converge.
    pub forward_not_converged_iterations: usize,
    /// Iterations whose backward solve did not converge.
    pub backward_not_converged_iterations: usize,
    /// Rejected evaluations: steps the step rule refused (under `plain`: whose forward
    /// solve failed or whose loss was not finite; under `safe` also whose forward or
    /// backward solve did not converge or whose loss rose above the slack), taken back and
    /// halved towards the last good parameters (not in the history).
    pub rejected_iterations: usize,
    /// The rejected evaluations by the rule that refused them.
    pub rejected_by: RejectedBy,
    /// Demonstrations whose forward solve failed or whose loss was not finite in some
    /// evaluation (empty when none did).
    pub failed_demos: Vec<DemoFailureRecord>,
    /// Statuses of the fit solves.
    pub fit: Vec<String>,
}

/// Rejected evaluations counted by the rule that refused them (see
/// [`crate::learn::Rejection`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RejectedBy {
    /// Non-finite loss, or a diverged or singular forward solve.
    pub solver_failure: usize,
    /// Forward solve not converged (safe rule).
    pub forward_not_converged: usize,
    /// Backward solve not converged (safe rule).
    pub backward_not_converged: usize,
    /// Total loss above the slack (safe rule).
    pub loss_increase: usize,
}

impl RejectedBy {
    /// The counts of `rejections`.
    pub fn count(rejections: &[Rejection]) -> Self {
        let mut c = RejectedBy::default();
        for r in rejections {
            *match r {
                Rejection::SolverFailure => &mut c.solver_failure,
                Rejection::ForwardNotConverged => &mut c.forward_not_converged,
                Rejection::BackwardNotConverged => &mut c.backward_not_converged,
                Rejection::LossIncrease => &mut c.loss_increase,
            } += 1;
        }
        c
    }
}

/// A demonstration that failed in some evaluation of learning (see
/// [`crate::learn::DemoFailure`]).
#[derive(Debug, Clone, Serialize)]
pub struct DemoFailureRecord {
    /// Demonstration index.
    pub demo: usize,
    /// Evaluations in which it failed.
    pub evaluations: usize,
    /// The first of them (0 = the initial parameters).
    pub first_evaluation: usize,
    /// Why.
    pub reason: String,
}

/// learn.json.
#[derive(Debug, Clone, Serialize)]
pub struct LearnRecord {
    /// Scenario name.
    pub scenario: String,
    /// Where the scenario came from (`builtin:NAME` or a path).
    pub origin: String,
    /// Where the demonstrations came from.
    pub demos: DemoSource,
    /// Number of demonstrations.
    pub demo_count: usize,
    /// Settings.
    pub settings: SettingsRecord,
    /// Why learning stopped.
    pub stop: String,
    /// Iterations taken.
    pub iterations: usize,
    /// Loss.
    pub loss: LossRecord,
    /// Largest relative parameter error.
    pub max_relative_error: f64,
    /// Every learnable parameter.
    pub parameters: Vec<ParamRecord>,
    /// Timing.
    pub timing: TimingRecord,
    /// Messages exchanged.
    pub messages: u64,
    /// Bytes exchanged.
    pub bytes: u64,
    /// Statuses.
    pub status: StatusRecord,
    /// Files written (filled by the caller that writes them).
    pub files: Vec<String>,
    /// The learned initial-state components (`learning.unknown_x0`), per demonstration
    /// and robot; absent if none is learned.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub initial_states: Vec<InitialStateRecord>,
}

/// One robot's learned initial-state components in one demonstration.
#[derive(Debug, Clone, Serialize)]
pub struct InitialStateRecord {
    /// Demonstration index.
    pub demo: usize,
    /// Robot index.
    pub robot: usize,
    /// The learned components' names.
    pub names: Vec<String>,
    /// Their first guesses (from the observed positions, else the scenario's x0).
    pub guess: Vec<f64>,
    /// Their learned values.
    pub learned: Vec<f64>,
}

/// Measures of one motion (the reproduced demonstration or the generalisation run).
#[derive(Debug, Clone, Serialize)]
pub struct MotionReport {
    /// Forward solver status.
    pub status: String,
    /// Closest approach of two robots, against their footprints.
    pub closest_pair: Option<ClosestPair>,
    /// Every pairwise distance stayed above the sum of the two footprint radii.
    pub collision_free: bool,
    /// Smallest clearance from a footprint to an obstacle's rim.
    pub obstacle_clearance: Option<ObstacleClearance>,
    /// Every robot stayed outside every obstacle.
    pub outside_obstacles: bool,
    /// Lowest payload height (scenarios with a payload).
    pub payload: Option<PayloadLow>,
    /// The payload stayed above its clearance.
    pub payload_clear: Option<bool>,
    /// Formation error at the last step (scenarios with a formation term).
    pub formation_error: Option<FormationError>,
    /// Robot pairs whose order across the direction of travel changed.
    pub order_swaps: Vec<[usize; 2]>,
}

impl MotionReport {
    /// The measures of `motion` in `game`, solved with `status`.
    pub fn new(game: &Game, motion: &[Trajectory], status: Status) -> Self {
        let pair = closest_pair(game, motion);
        let clearance = obstacle_clearance(game, motion);
        let payload = payload_low(game, motion);
        MotionReport {
            status: status.name().to_string(),
            collision_free: pair.is_none_or(|p| p.margin > 0.0),
            closest_pair: pair,
            outside_obstacles: clearance.is_none_or(|c| c.clearance > 0.0),
            obstacle_clearance: clearance,
            payload_clear: payload.map(|p| p.height > p.clearance),
            payload,
            formation_error: formation_error(game, motion),
            order_swaps: order_swaps(game, motion),
        }
    }

    /// One line for a printed summary.
    pub fn line(&self) -> String {
        let mut parts = Vec::new();
        if let Some(p) = self.closest_pair {
            parts.push(format!(
                "closest pair {:.3} m vs footprints {:.3} m (robots {}-{}, t = {})",
                p.distance, p.footprints, p.robots[0], p.robots[1], p.t
            ));
        }
        if let Some(c) = self.obstacle_clearance {
            parts.push(format!("obstacle clearance {:.3} m", c.clearance));
        }
        if let Some(p) = self.payload {
            parts.push(format!(
                "payload height ≥ {:.3} m (clearance {:.3} m)",
                p.height, p.clearance
            ));
        }
        if let Some(f) = self.formation_error {
            parts.push(format!("formation error at goal {:.3} m (max)", f.max));
        }
        parts.push(format!("order swaps {}", self.order_swaps.len()));
        parts.join("; ")
    }
}

/// The generalisation run.
#[derive(Debug, Clone, Serialize)]
pub struct GeneralizeReport {
    /// What the new scene tests.
    pub description: String,
    /// Robots in the new scene.
    pub robots: usize,
    /// Horizon of the new scene.
    pub horizon: usize,
    /// How learned values were carried over.
    pub mapping: String,
    /// Per robot, the parameter values it used.
    pub params: Vec<Vec<(String, f64)>>,
    /// Forward solver.
    pub solver: String,
    /// Solver iterations or rounds.
    pub iterations: usize,
    /// Final ||K||∞.
    pub residual: f64,
    /// Solve time (s).
    pub seconds: f64,
    /// Measures of the motion.
    pub motion: MotionReport,
}

/// Wall-clock times of the pipeline's stages (s).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Times {
    /// Generating the demonstrations.
    pub demos: f64,
    /// Learning, fit solves and the learning files.
    pub learning: f64,
    /// The generalisation solve.
    pub generalize: f64,
    /// generalize.png and motion.gif (0 when nothing is drawn).
    pub plots: f64,
    /// Everything.
    pub total: f64,
}

/// report.json.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Where it came from.
    pub origin: String,
    /// Total loss at the initial guess.
    pub loss_initial: f64,
    /// Total loss at the learned parameters.
    pub loss_final: f64,
    /// `loss_initial / loss_final`.
    pub loss_drop: f64,
    /// Largest relative parameter error.
    pub max_relative_error: f64,
    /// The learning record (parameters, settings, statuses, timing), as in learn.json.
    pub learning: LearnRecord,
    /// The reproduced motion from the first demonstration's start.
    pub reproduced: MotionReport,
    /// The generalisation run, if the scenario has one.
    pub generalize: Option<GeneralizeReport>,
    /// Stage times.
    pub times: Times,
    /// Every solve converged.
    pub converged: bool,
    /// Files written.
    pub files: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(grads: Vec<Vec<f64>>) -> IterationRecord {
        IterationRecord {
            iter: 0,
            total: 1.0,
            losses: vec![1.0; grads.len()],
            params: grads.iter().map(|g| vec![1.0; g.len()]).collect(),
            grads,
            forward_seconds: 0.0,
            backward_seconds: 0.0,
            forward_iterations: 1,
            messages: 0,
            bytes: 0,
            forward_status: Status::Converged,
            backward_status: Status::Converged,
        }
    }

    /// The decision [`param_records`] makes for robot `i`'s parameter `k`.
    fn flagged(history: &[IterationRecord], i: usize, k: usize) -> bool {
        some_gradient_nonzero(history) && gradient_always_zero(history, i, k)
    }

    #[test]
    fn only_a_gradient_that_is_zero_in_every_record_of_an_informative_history_is_flagged() {
        let h = vec![
            record(vec![vec![0.5, 0.0], vec![0.0]]),
            record(vec![vec![0.0, -0.0], vec![1e-300]]),
        ];
        assert!(!flagged(&h, 0, 0), "non-zero in the first record");
        assert!(flagged(&h, 0, 1), "0 and -0 throughout");
        assert!(!flagged(&h, 1, 0), "non-zero in the second record");
        // A NaN or a missing entry is not a zero.
        let nan = vec![record(vec![vec![1.0, f64::NAN], vec![]])];
        assert!(!flagged(&nan, 0, 1));
        assert!(!flagged(&nan, 1, 0));
        // A loss flat in every direction (all gradients 0) flags nothing; nor does no history.
        let flat = vec![record(vec![vec![0.0, 0.0], vec![0.0]])];
        assert!(!flagged(&flat, 0, 0));
        assert!(!flagged(&[], 0, 0));
    }
}
