//! What a drive measured (`drive.json`; other tools read these keys, keep them): per robot
//! goal and solve-time figures, collisions and clearances, losses, messages, and the same
//! figures for the step-0 plan played open loop.

use super::{DriveOptions, StepRecord};
use crate::game::Game;
use crate::metrics;
use crate::trajectory::Trajectory;
use serde::Serialize;

/// A robot lost during the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Lost {
    /// The robot.
    pub robot: usize,
    /// The control step from which the team went on without it.
    pub step: usize,
}

/// Percentiles of one robot's re-plan compute times (ms), over the steps it re-planned.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SolveTimes {
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl SolveTimes {
    /// Nearest-rank percentiles of `ms` (all zero when empty).
    pub fn of(ms: &[f64]) -> SolveTimes {
        let mut v: Vec<f64> = ms.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return SolveTimes::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        SolveTimes {
            p50: at(0.5),
            p95: at(0.95),
            p99: at(0.99),
            max: v[v.len() - 1],
        }
    }
}

/// One robot's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotMetrics {
    /// The robot.
    pub robot: usize,
    /// Its final position is within the goal tolerance.
    pub goal_reached: bool,
    /// Distance from its final position to its goal (m).
    pub final_goal_error: f64,
    /// Seconds until it first came within the goal tolerance (`None`: never).
    pub time_to_goal: Option<f64>,
    /// Re-plans that failed or missed the budget.
    pub misses: usize,
    /// Why, one entry per reason with its count.
    pub miss_reasons: Vec<(String, usize)>,
    /// Re-plan compute times (ms), steps 1.. (step 0 is the initial plan).
    pub solve_ms: SolveTimes,
}

/// Figures of a motion (executed or open loop).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionMetrics {
    /// Per robot.
    pub robots: Vec<RobotMetrics>,
    /// Robot pairs and steps at which two footprints overlap (rectangles turned by the
    /// headings; circles for models without heading).
    pub collisions: usize,
    /// Closest approach of two robots' footprints (m; negative: the depth of an overlap).
    pub min_clearance: Option<f64>,
    /// Closest approach of a robot's footprint to an obstacle's rim (m).
    pub obstacle_clearance: Option<f64>,
    /// Largest formation error over the motion, where the scenario has a formation.
    pub formation_error: Option<f64>,
    /// Every robot that is not lost reached its goal.
    pub all_goals_reached: bool,
}

/// `drive.json`: the executed motion's figures, the run's, and the open-loop play's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveMetrics {
    /// Control steps run.
    pub steps: usize,
    /// Seconds of scenario time (`steps · dt`).
    pub duration: f64,
    /// The re-plan solver.
    pub replanner: String,
    /// The horizon rule (`shrinking` or the number of steps).
    pub horizon: String,
    /// The executed motion's figures (their keys at the top level of drive.json).
    #[serde(flatten)]
    pub executed: MotionMetrics,
    /// Robots lost, and when.
    pub lost: Vec<super::Lost>,
    /// Mean messages between neighbours per re-plan step (the whole team).
    pub messages_per_step: f64,
    /// Mean rounds per re-plan step.
    pub rounds_per_step: f64,
    /// Every robot's re-plan times together (ms).
    pub solve_ms: SolveTimes,
    /// Re-plans that failed or missed the budget, over the team.
    pub misses: usize,
    /// The step-0 plan played open loop against the same plant.
    pub open_loop: MotionMetrics,
}

impl DriveMetrics {
    /// The largest final goal error of the robots that were not lost: of the executed
    /// motion, and of the open-loop play.
    pub fn worst_final_errors(&self) -> (f64, f64) {
        let worst = |m: &MotionMetrics| {
            m.robots
                .iter()
                .filter(|r| !self.lost.iter().any(|l| l.robot == r.robot))
                .map(|r| r.final_goal_error)
                .fold(0.0, f64::max)
        };
        (worst(&self.executed), worst(&self.open_loop))
    }
}

/// The figures of a drive.
#[allow(clippy::too_many_arguments)]
pub(super) fn metrics(
    game: &Game,
    options: &DriveOptions,
    executed: &[Trajectory],
    open_loop: &[Trajectory],
    records: &[StepRecord],
    lost: &[Lost],
    messages: &[u64],
    rounds: &[usize],
) -> DriveMetrics {
    let exec = motion(game, options, executed, records, lost);
    let open = motion(game, options, open_loop, &[], lost);
    let all: Vec<f64> = records
        .iter()
        .filter(|r| r.step > 0 && r.solve_ms > 0.0)
        .map(|r| r.solve_ms)
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let steps = executed.first().map_or(0, |t| t.controls.len());
    DriveMetrics {
        steps,
        duration: steps as f64 * game.dt,
        replanner: options.replanner.name().to_string(),
        horizon: match options.horizon {
            super::HorizonRule::Shrinking => "shrinking".into(),
            super::HorizonRule::Fixed(h) => h.to_string(),
        },
        misses: exec.robots.iter().map(|r| r.misses).sum(),
        executed: exec,
        lost: lost.to_vec(),
        messages_per_step: mean(&messages.iter().map(|&m| m as f64).collect::<Vec<_>>()),
        rounds_per_step: mean(&rounds.iter().map(|&r| r as f64).collect::<Vec<_>>()),
        solve_ms: SolveTimes::of(&all),
        open_loop: open,
    }
}

fn motion(
    game: &Game,
    options: &DriveOptions,
    motion: &[Trajectory],
    records: &[StepRecord],
    lost: &[Lost],
) -> MotionMetrics {
    let tol = options.goal_tolerance;
    let robots: Vec<RobotMetrics> = game
        .robots
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let error = |x: &[f64]| {
                let p = r.model.kin_f64(x).pos;
                (p[0] - r.goal[0]).hypot(p[1] - r.goal[1])
            };
            let states = &motion[i].states;
            let final_goal_error = states.last().map_or(f64::NAN, |x| error(x));
            let time_to_goal = states
                .iter()
                .position(|x| error(x) <= tol)
                .map(|k| k as f64 * game.dt);
            let mine: Vec<&StepRecord> = records.iter().filter(|s| s.robot == i).collect();
            let mut reasons: Vec<(String, usize)> = Vec::new();
            for s in &mine {
                if let Some(reason) = s.status.strip_prefix("miss: ") {
                    let key = reason.split(" (").next().unwrap_or(reason).to_string();
                    match reasons.iter_mut().find(|(k, _)| *k == key) {
                        Some(e) => e.1 += 1,
                        None => reasons.push((key, 1)),
                    }
                }
            }
            let ms: Vec<f64> = mine
                .iter()
                .filter(|s| {
                    s.step > 0 && !matches!(s.status.as_str(), "played" | "lost" | "parked")
                })
                .map(|s| s.solve_ms)
                .collect();
            RobotMetrics {
                robot: i,
                goal_reached: final_goal_error <= tol,
                final_goal_error,
                time_to_goal,
                misses: reasons.iter().map(|r| r.1).sum(),
                miss_reasons: reasons,
                solve_ms: SolveTimes::of(&ms),
            }
        })
        .collect();
    let mut g = game.clone();
    g.horizon = motion.first().map_or(0, |t| t.controls.len());
    let mut collisions = 0;
    let mut min_clearance: Option<f64> = None;
    for a in 0..motion.len() {
        for b in a + 1..motion.len() {
            let (ra, rb) = (&game.robots[a], &game.robots[b]);
            for (xa, xb) in motion[a].states.iter().zip(&motion[b].states) {
                let gap = super::footprint::gap(ra, xa, rb, xb);
                if gap < 0.0 {
                    collisions += 1;
                }
                min_clearance = Some(min_clearance.map_or(gap, |c| c.min(gap)));
            }
        }
    }
    let all_goals_reached = robots
        .iter()
        .all(|r| r.goal_reached || lost.iter().any(|l| l.robot == r.robot));
    MotionMetrics {
        collisions,
        min_clearance,
        obstacle_clearance: metrics::obstacle_clearance(&g, motion).map(|c| c.clearance),
        formation_error: metrics::formation_error(&g, motion).map(|f| f.max),
        all_goals_reached,
        robots,
    }
}
