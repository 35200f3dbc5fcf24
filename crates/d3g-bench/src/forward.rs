//! Timed cold-start forward solves of the [`grid_game`](crate::grid_game) (`d3g bench
//! forward`).

use crate::csv::num;
use crate::game::grid_game;
use crate::timing::{repeat_within, Timing};
use d3g::forward::{solve, ForwardSettings, SolverKind, Status};
use serde::Serialize;
use std::convert::Infallible;
use std::time::Instant;

/// One forward-solve measurement (a row of `forward.json`).
#[derive(Debug, Clone, Serialize)]
pub struct ForwardRow {
    /// Solver name.
    pub solver: &'static str,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Cold-start solve time.
    pub time: Timing,
    /// Iterations or rounds.
    pub iterations: usize,
    /// Final status.
    pub status: Status,
    /// Final ||K||∞.
    pub residual: f64,
    /// Messages per robot (distributed solvers).
    pub messages_per_robot: f64,
    /// Payload bytes sent per robot (distributed solvers).
    pub bytes_per_robot: f64,
    /// Timed runs (fewer than asked for when over the time budget).
    pub runs: usize,
    /// Unknowns of the joint KKT system (states, controls, co-states of all robots).
    pub unknowns: usize,
}

/// Times cold-start forward solves of [`grid_game`] (`repeats` runs, median reported).
pub fn forward_solve(
    model: &str,
    m: usize,
    horizon: usize,
    solver: SolverKind,
    max_iters: usize,
    repeats: usize,
) -> ForwardRow {
    forward_solve_within(model, m, horizon, solver, max_iters, repeats, f64::INFINITY)
}

/// Like [`forward_solve`], but stops repeating once the runs so far took more than
/// `budget` seconds in total (at least one run is always made; [`ForwardRow::runs`] says
/// how many were).
pub fn forward_solve_within(
    model: &str,
    m: usize,
    horizon: usize,
    solver: SolverKind,
    max_iters: usize,
    repeats: usize,
    budget: f64,
) -> ForwardRow {
    let game = grid_game(model, m, horizon);
    let settings = ForwardSettings::for_solver(solver).with_max_iters(max_iters);
    let runs = repeat_within(repeats, budget, |_| {
        let t = Instant::now();
        let sol = solve(&game, &settings, None).expect("valid benchmark game");
        let seconds = t.elapsed().as_secs_f64();
        Ok::<_, Infallible>(((sol, seconds), seconds))
    })
    .unwrap_or_else(|e| match e {});
    let samples: Vec<f64> = runs.iter().map(|(_, s)| *s).collect();
    let (sol, _) = runs.into_iter().last().expect("at least one run");
    ForwardRow {
        solver: solver.name(),
        robots: m,
        horizon,
        runs: samples.len(),
        time: Timing::from_samples(samples),
        iterations: sol.iterations,
        status: sol.status,
        residual: sol.residual,
        messages_per_robot: sol.traffic.messages as f64 / m as f64,
        bytes_per_robot: sol.traffic.bytes as f64 / m as f64,
        unknowns: game.layout().total,
    }
}

/// A line of `forward.csv` (its columns, in order).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ForwardCsvRow {
    /// Solver name.
    pub solver: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Median solve time (s).
    #[serde(serialize_with = "num")]
    pub median_s: f64,
    /// Fastest (s).
    #[serde(serialize_with = "num")]
    pub min_s: f64,
    /// Slowest (s).
    #[serde(serialize_with = "num")]
    pub max_s: f64,
    /// Iterations or rounds.
    pub iterations: usize,
    /// Final status (`converged`, `max_iterations`, …).
    pub status: Option<Status>,
    /// Final ||K||∞.
    #[serde(serialize_with = "num")]
    pub residual: f64,
    /// Messages per robot.
    #[serde(serialize_with = "num")]
    pub messages_per_robot: f64,
    /// Timed runs.
    pub runs: usize,
}

impl From<&ForwardRow> for ForwardCsvRow {
    fn from(r: &ForwardRow) -> Self {
        ForwardCsvRow {
            solver: r.solver.to_string(),
            robots: r.robots,
            horizon: r.horizon,
            median_s: r.time.median,
            min_s: r.time.min,
            max_s: r.time.max,
            iterations: r.iterations,
            status: Some(r.status),
            residual: r.residual,
            messages_per_robot: r.messages_per_robot,
            runs: r.runs,
        }
    }
}
