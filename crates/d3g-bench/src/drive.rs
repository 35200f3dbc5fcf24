//! The closed-loop driving benchmark (`d3g bench drive`): what a user of the receding-horizon
//! controller waits for at every control step — each robot's re-plan compute — and whether
//! the team keeps up with scenario time. Three workloads (the 6-robot `swap` at 10 Hz, the
//! diametral 16-robot swap, a 64-robot grid), each driven by each replanner with a fixed
//! re-plan horizon in a noisy, mismatched plant.

use crate::timing::Timing;
use d3g::drive::{self, DriveOptions, DriveRun, HorizonRule, PlantOptions, Replanner};
use d3g::Game;
use serde::Serialize;
use std::time::Instant;

/// The re-plan horizon of every workload (steps).
pub const HORIZON: usize = 30;
/// Process noise of the plant (m per step): the robots must re-plan for real.
pub const NOISE: f64 = 0.01;
/// Model mismatch of the plant (fraction).
pub const MISMATCH: f64 = 0.1;

/// One workload of the driving benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Workload {
    /// The built-in 6-robot `swap` at 10 Hz (`dt = 0.1`, `T` scaled to keep its duration).
    Swap,
    /// The diametral 16-robot swap (`bench/swap16.toml`, complete graph).
    Swap16,
    /// 64 unicycles of [`grid_game`](crate::grid_game) (k-NN graph, k = 4, `T = 30`).
    Grid64,
}

impl Workload {
    /// Every workload, in table order.
    pub const ALL: [Workload; 3] = [Workload::Swap, Workload::Swap16, Workload::Grid64];

    /// Name on the command line and in the files.
    pub fn name(self) -> &'static str {
        match self {
            Workload::Swap => "swap",
            Workload::Swap16 => "swap16",
            Workload::Grid64 => "grid64",
        }
    }

    /// The p99 per-robot re-plan time we aim for (ms): reported beside the measurement,
    /// never asserted.
    pub fn target_p99_ms(self) -> f64 {
        match self {
            Workload::Swap => 30.0,
            Workload::Swap16 | Workload::Grid64 => 60.0,
        }
    }

    /// The workload's game; `swap16` is the text of `bench/swap16.toml` (read by the
    /// caller: this crate does no file I/O) and its origin for errors.
    pub fn game(self, swap16: Option<(&str, &str)>) -> Result<Game, String> {
        match self {
            Workload::Swap => swap_10hz(),
            Workload::Swap16 => {
                let (text, origin) = swap16.ok_or("swap16: no scenario text given")?;
                d3g::scenario::parse(text, origin)
                    .map(|s| s.game)
                    .map_err(|e| e.to_string())
            }
            Workload::Grid64 => Ok(crate::grid_game("unicycle", 64, HORIZON)),
        }
    }
}

impl std::str::FromStr for Workload {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Workload::ALL
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| format!("unknown workload `{s}`; expected swap, swap16 or grid64"))
    }
}

/// The built-in `swap` at a 10 Hz control rate: `dt = 0.1` and the horizon scaled so that
/// the game lasts as long as the scenario's (70 · 0.25 s / 0.1 s = 175 steps).
pub fn swap_10hz() -> Result<Game, String> {
    let sc = d3g::scenario::builtin("swap")
        .ok_or("no built-in scenario `swap`")?
        .map_err(|e| e.to_string())?;
    let mut game = sc.game;
    let dt = 0.1;
    game.horizon = (game.horizon as f64 * game.dt / dt).round() as usize;
    game.dt = dt;
    Ok(game)
}

/// The drive options of the benchmark: `replanner`, horizon [`HORIZON`], the plant with
/// [`NOISE`] and [`MISMATCH`], at most `steps` control steps (`None`: until every goal
/// is reached, at most `2 T`).
pub fn options(replanner: Replanner, steps: Option<usize>) -> DriveOptions {
    DriveOptions {
        replanner,
        horizon: HorizonRule::Fixed(HORIZON),
        steps,
        plant: PlantOptions {
            noise: NOISE,
            mismatch: MISMATCH,
            ..PlantOptions::default()
        },
        ..DriveOptions::default()
    }
}

/// One drive's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveSample {
    /// The drive's own metrics.
    pub metrics: drive::DriveMetrics,
    /// The largest per-robot p99 re-plan time (ms): the robot that waits longest.
    pub worst_robot_p99_ms: f64,
    /// Wall seconds of the step-0 plan (cold, before the robots move; not in the loop).
    pub initial_plan_s: f64,
    /// Wall seconds of the closed loop in this process (the whole drive less the step-0
    /// plan): every robot's re-plan one after the other, the plant, the records.
    pub loop_s: f64,
    /// Sum over the re-plan steps of the slowest robot's compute (s): the loop's time if
    /// the robots computed in parallel and messages were free, as a deployed team would.
    pub parallel_s: f64,
}

/// Drives `game` once with `options` and times it.
pub fn drive_once(game: &Game, options: &DriveOptions) -> Result<DriveSample, String> {
    let start = Instant::now();
    let run = drive::drive(game, options).map_err(|e| e.to_string())?;
    let wall = start.elapsed().as_secs_f64();
    let initial_plan_s = step_max_ms(&run, 0) / 1e3;
    let parallel_s = (1..run.metrics.steps)
        .map(|k| step_max_ms(&run, k))
        .sum::<f64>()
        / 1e3;
    let worst_robot_p99_ms = run
        .metrics
        .executed
        .robots
        .iter()
        .map(|r| r.solve_ms.p99)
        .fold(0.0, f64::max);
    Ok(DriveSample {
        metrics: run.metrics,
        worst_robot_p99_ms,
        initial_plan_s,
        loop_s: (wall - initial_plan_s).max(0.0),
        parallel_s,
    })
}

/// The slowest robot's re-plan at control step `k` (ms).
fn step_max_ms(run: &DriveRun, k: usize) -> f64 {
    run.records
        .iter()
        .filter(|r| r.step == k)
        .map(|r| r.solve_ms)
        .fold(0.0, f64::max)
}

/// One row of `drive.csv`: a workload driven by one replanner, medians over the runs (plain
/// `f64`s, so that drive.json has numbers; a non-finite figure is `null` there).
#[derive(Debug, Clone, Default, Serialize)]
pub struct DriveRow {
    /// Workload name.
    pub workload: String,
    /// Robots.
    pub robots: usize,
    /// Communication graph edges.
    pub edges: usize,
    /// Control period (s).
    pub dt: f64,
    /// Re-plan horizon (steps).
    pub horizon: usize,
    /// Replanner.
    pub replanner: String,
    /// Control steps driven (median).
    pub steps: usize,
    /// The `--steps` cap, if any (empty: until the goals or `2 T`).
    pub steps_cap: Option<usize>,
    /// Scenario seconds driven (median).
    pub duration_s: f64,
    /// Per-robot re-plan time over every robot and step (ms): median of the runs' p50.
    pub p50_ms: f64,
    /// Median of the runs' p95 (ms).
    pub p95_ms: f64,
    /// Median of the runs' p99 (ms).
    pub p99_ms: f64,
    /// Median of the runs' largest re-plan (ms).
    pub max_ms: f64,
    /// Median of the runs' largest per-robot p99 (ms).
    pub worst_robot_p99_ms: f64,
    /// The p99 we aim for (ms).
    pub target_p99_ms: f64,
    /// Messages between neighbours per re-plan step, the whole team (median).
    pub messages_per_step: f64,
    /// Rounds per re-plan step (median).
    pub rounds_per_step: f64,
    /// Re-plans that failed (median of the runs' team totals).
    pub misses: f64,
    /// Cold step-0 plan (s, median; not in the loop).
    pub initial_plan_s: f64,
    /// Wall seconds of the closed loop in process, robots one after the other (median).
    pub loop_s: f64,
    /// Scenario seconds per wall second of that loop (median; ≥ 1: keeps up).
    pub real_time_factor: f64,
    /// The same with the robots computing in parallel: duration / Σ steps of the slowest
    /// robot's re-plan (median; messages not counted).
    pub parallel_real_time_factor: f64,
    /// Every live robot reached its goal, in every run.
    pub all_goals_reached: bool,
    /// Footprint overlaps (largest over the runs).
    pub collisions: usize,
    /// Runs.
    pub runs: usize,
}

/// `repeats` drives of `w` with `replanner`, at most `steps` control steps each, and
/// their row.
pub fn drive_row(
    w: Workload,
    game: &Game,
    replanner: Replanner,
    steps: Option<usize>,
    repeats: usize,
) -> Result<DriveRow, String> {
    let opts = options(replanner, steps);
    let runs: Vec<DriveSample> = (0..repeats.max(1))
        .map(|_| drive_once(game, &opts))
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{} with {replanner}: {e}", w.name()))?;
    let med =
        |f: &dyn Fn(&DriveSample) -> f64| Timing::from_samples(runs.iter().map(f).collect()).median;
    let duration = |s: &DriveSample| s.metrics.duration;
    Ok(DriveRow {
        workload: w.name().into(),
        robots: game.robots.len(),
        edges: game.graph.edges().len(),
        dt: game.dt,
        horizon: HORIZON,
        replanner: replanner.name().into(),
        steps: med(&|s| s.metrics.steps as f64).round() as usize,
        steps_cap: steps,
        duration_s: med(&duration),
        p50_ms: med(&|s| s.metrics.solve_ms.p50),
        p95_ms: med(&|s| s.metrics.solve_ms.p95),
        p99_ms: med(&|s| s.metrics.solve_ms.p99),
        max_ms: med(&|s| s.metrics.solve_ms.max),
        worst_robot_p99_ms: med(&|s| s.worst_robot_p99_ms),
        target_p99_ms: w.target_p99_ms(),
        messages_per_step: med(&|s| s.metrics.messages_per_step),
        rounds_per_step: med(&|s| s.metrics.rounds_per_step),
        misses: med(&|s| s.metrics.misses as f64),
        initial_plan_s: med(&|s| s.initial_plan_s),
        loop_s: med(&|s| s.loop_s),
        real_time_factor: med(&|s| duration(s) / s.loop_s),
        parallel_real_time_factor: med(&|s| duration(s) / s.parallel_s),
        all_goals_reached: runs.iter().all(|s| s.metrics.executed.all_goals_reached),
        collisions: runs
            .iter()
            .map(|s| s.metrics.executed.collisions)
            .max()
            .unwrap_or(0),
        runs: runs.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swap_at_10hz_keeps_its_duration() {
        let g = swap_10hz().unwrap();
        assert_eq!((g.horizon, g.dt), (175, 0.1));
        assert_eq!(g.robots.len(), 6);
    }

    #[test]
    fn workload_names_round_trip() {
        for w in Workload::ALL {
            assert_eq!(w.name().parse::<Workload>(), Ok(w));
        }
        assert!("nope".parse::<Workload>().is_err());
    }
}
