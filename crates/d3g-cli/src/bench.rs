//! `d3g bench …`: timing tables against the number of robots.
//!
//! The workloads and measurements are the `d3g-bench` crate's (the grid game, timed runs,
//! the budget rule, the scalability cases and methods); this module parses the options,
//! describes the machine, writes each benchmark's CSV, JSON (rows plus the machine
//! description) and log-log plot into the output directory, and prints its table. Slow
//! configurations are capped (iterations, rounds) and bounded by a time budget; what was
//! capped or skipped is said in the table and the files, never hidden.

use crate::io::write_atomic;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use d3g_bench::sweep::{Entry, Outcome};
use serde::Serialize;
use std::path::Path;
use std::str::FromStr;

mod alloc;
mod cold;
mod drive;
mod forward;
mod iteration;
mod learn;
mod loss;
mod machine;
mod processes;
mod processes_learn;
mod scale;

pub(crate) use crate::solve::at_least_one;
use machine::{command_line, load_average, peak_rss_mib, Machine};

/// Options of `d3g bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchCommand,
}

/// What to benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Cold-start forward solve time against the number of robots, for each forward solver.
    /// Writes DIR/forward.csv, forward.json (rows and machine), forward.png and .svg.
    Forward(forward::ForwardArgs),
    /// One learning iteration's time (warm-started newton forward + backward, split)
    /// against the number of robots, for each backward solver and gradient mode. Writes
    /// DIR/learn.csv, learn.json (rows and machine), learn.png and .svg.
    Learn(learn::LearnArgs),
    /// The scalability study: one learning iteration of D3G (paper solvers and fast
    /// solvers), GT-IRL (dense and sparse) and IKKT (time to solution) against the number
    /// of robots, with the forward/backward split, peak memory, messages and per-robot
    /// compute. Writes DIR/scale.csv, scale.json, scale.png (+svg), scale-robot.png (per-robot
    /// compute), scale-complete.png (complete graph).
    Scale(scale::ScaleArgs),
    /// One learning iteration of D3G's fast solvers at 1000+ robots (k-NN graph). Writes
    /// DIR/large.csv and large.json.
    Large(scale::LargeArgs),
    /// Learning-loss curves of D3G against IKKT per scenario (paper Fig. 8): D3G's loss per
    /// iteration, IKKT's learned parameters evaluated by forward solves, parameter errors.
    /// Writes DIR/loss-<scenario>.png (+svg, csv) and loss.json.
    Loss(loss::LossArgs),
    /// Learning iterations (`--mode learn`, the default) or one forward solve (`--mode
    /// solve`) of the grid game in-process (threads) against one `d3g agent` process per
    /// robot over zenoh, with and without a per-link delay injected in the transport: wall
    /// clock, rounds, messages and bytes per robot, share of time waiting on the network.
    /// Writes DIR/processes-learn.{csv,json,txt} (learn) or DIR/processes.* (solve).
    Processes(processes::ProcessesArgs),
    /// One learning iteration's time on scenario files, as `d3g run` learns them (its
    /// demonstrations and learning settings, backward direct), median of whole runs.
    /// Writes DIR/iteration.csv and iteration.json.
    Iteration(iteration::IterationArgs),
    /// Cold solves that used to stall (the 6-quadrotor game without inertia, the diametral
    /// 16-robot swap, payload), from zero controls and from the models' own start; median
    /// of repeated solves. Writes DIR/cold.csv, cold.json and cold.txt.
    Cold(cold::ColdArgs),
    /// The receding-horizon controller: each robot's re-plan time per control step
    /// (p50/p95/p99/max), messages, misses and the closed-loop real-time factor, for the
    /// 6-robot swap at 10 Hz, the diametral 16-robot swap and a 64-robot grid, per
    /// replanner. Writes DIR/drive.csv, drive.json and drive.txt.
    Drive(drive::DriveBenchArgs),
}

/// Runs `d3g bench …`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchCommand::Forward(a) => forward::forward(a),
        BenchCommand::Learn(a) => learn::learn(a),
        BenchCommand::Scale(a) => scale::scale(a),
        BenchCommand::Large(a) => scale::large(a),
        BenchCommand::Loss(a) => loss::loss(a),
        BenchCommand::Processes(a) => processes::processes(a),
        BenchCommand::Iteration(a) => iteration::iteration(a),
        BenchCommand::Cold(a) => cold::cold(a),
        BenchCommand::Drive(a) => drive::drive(a),
    }
}

fn parse_with<T: FromStr<Err = String>>(s: &str) -> Result<T, String> {
    s.parse()
}

fn robots_arg(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(v) if v >= 2 => Ok(v),
        Ok(_) => Err("a game needs at least 2 robots".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 => Ok(v),
        Ok(_) => Err("must be positive".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn model_arg(s: &str) -> Result<String, String> {
    if d3g::model::BUILTIN_MODELS.contains(&s) {
        Ok(s.to_string())
    } else {
        Err(format!(
            "unknown model `{s}`; expected one of {}",
            d3g::model::BUILTIN_MODELS.join(", ")
        ))
    }
}

/// Seconds for a table: µs, ms or s with three significant figures.
fn human_time(s: f64) -> String {
    if !s.is_finite() {
        "-".into()
    } else if s < 1e-3 {
        format!("{:.1} µs", s * 1e6)
    } else if s < 1.0 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.2} s")
    }
}

/// Writes `rows` as CSV (header: the row struct's fields) to `path` atomically.
fn write_rows<T: Serialize + Default>(path: &Path, rows: &[T]) -> Result<()> {
    let bytes = d3g_bench::csv::to_csv(rows)
        .with_context(|| format!("cannot encode `{}`", path.display()))?;
    write_atomic(path, &bytes)
}

/// `DIR/stem.csv, …json, …png, …svg`, for the closing line.
fn written(dir: &Path, stem: &str) -> String {
    ["csv", "json", "png", "svg"]
        .iter()
        .map(|e| dir.join(format!("{stem}.{e}")).display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A configuration that was not run, and why (`skipped` in forward.json and learn.json).
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// Solver (forward) or backward solver.
    pub solver: String,
    /// Gradient mode (learning benchmark only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// Robots.
    pub robots: usize,
    /// Why.
    pub reason: String,
}

/// The skips of a sweep, named by `name` (solver, mode).
fn skipped<K, R>(
    entries: &[Entry<K, R>],
    name: impl Fn(&K) -> (String, Option<String>),
) -> Vec<Skipped> {
    entries
        .iter()
        .filter_map(|e| match &e.outcome {
            Outcome::Skipped(reason) => {
                let (solver, mode) = name(&e.key);
                Some(Skipped {
                    solver,
                    mode,
                    robots: e.robots,
                    reason: reason.clone(),
                })
            }
            Outcome::Ran(_) => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_times() {
        assert_eq!(human_time(2.5e-6), "2.5 µs");
        assert_eq!(human_time(0.01234), "12.34 ms");
        assert_eq!(human_time(61.0), "61.00 s");
    }
}
