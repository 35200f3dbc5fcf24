//! `d3g bench iteration`: the time of one learning iteration on scenario files, as
//! `d3g run` learns them (its demonstrations, the scenario's learning settings, backward
//! `direct` by default, the first solves warm-started from the demonstrations).

use super::{at_least_one, command_line, human_time, load_average, write_rows, Machine};
use crate::io::{ensure_dir, write_json};
use anyhow::{bail, Result};
use clap::Args;
use d3g::backward::BackwardKind;
use d3g::learn::{IterationRecord, Learner};
use d3g::pipeline::{DemoOptions, LearnOptions};
use d3g::scenario::Scenario;
use d3g_bench::csv::num;
use d3g_bench::timing::Timing;
use serde::Serialize;
use std::path::PathBuf;

/// Options of `d3g bench iteration`.
#[derive(Debug, Args)]
pub struct IterationArgs {
    /// Built-in scenario names or paths to scenario TOML files (e.g.
    /// `bench/quad6.toml`).
    #[arg(default_values_t = ["swap".to_string()])]
    pub scenarios: Vec<String>,
    /// Backward solver.
    #[arg(long, value_parser = super::parse_with::<BackwardKind>, default_value = "direct")]
    pub backward: BackwardKind,
    /// Learning iterations per run [default: the scenario's learning.iters].
    #[arg(long)]
    pub iters: Option<usize>,
    /// Whole learning runs per scenario (the median of their per-iteration medians is
    /// reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 3)]
    pub repeats: usize,
    /// Threads for the robots' work (newton's KKT evaluations, the distributed solvers'
    /// agents) and the demonstrations solved at once (newton with `direct`) [default: the
    /// machine's cores; 1: sequential].
    #[arg(long, value_parser = at_least_one)]
    pub threads: Option<usize>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// One scenario's row of `iteration.csv`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct IterationRow {
    /// Scenario name.
    pub scenario: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Demonstrations.
    pub demonstrations: usize,
    /// Forward solver, gradient mode, optimizer, backward solver.
    pub settings: String,
    /// Median over the runs of each run's median iteration (forward + backward, s).
    #[serde(serialize_with = "num")]
    pub median_s: f64,
    /// Fastest run median (s).
    #[serde(serialize_with = "num")]
    pub min_s: f64,
    /// Slowest run median (s).
    #[serde(serialize_with = "num")]
    pub max_s: f64,
    /// Median forward part (s).
    #[serde(serialize_with = "num")]
    pub forward_median_s: f64,
    /// Median backward part, incl. the KKT assembly (s).
    #[serde(serialize_with = "num")]
    pub backward_median_s: f64,
    /// First iteration (from the demonstrations; not in the medians), median over runs (s).
    #[serde(serialize_with = "num")]
    pub first_s: f64,
    /// Forward (newton) iterations per timed learning iteration, mean.
    #[serde(serialize_with = "num")]
    pub forward_iterations: f64,
    /// Timed learning iterations per run.
    pub iterations: usize,
    /// Runs.
    pub runs: usize,
}

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    protocol: &'static str,
    rows: &'a [IterationRow],
    load_average_at_end: Option<[f64; 3]>,
}

const PROTOCOL: &str = "as `d3g run`: demonstrations from the scenario's [learning] table and \
    cold solver, the scenario's learning settings, the first forward solves warm-started from \
    the demonstrations; iteration time = forward + backward seconds of the learner's record; \
    iteration 0 (from the demonstrations) is reported apart; per run the median of iterations \
    1.., over runs the median (min, max) of those";

/// Runs `d3g bench iteration`.
pub fn iteration(args: &IterationArgs) -> Result<()> {
    if args.scenarios.is_empty() {
        bail!("give at least one scenario");
    }
    let machine = Machine::describe();
    let mut rows = Vec::new();
    for spec in &args.scenarios {
        let sc = crate::load::load(spec)?.scenario;
        let row = one(&sc, args)?;
        eprintln!(
            "bench iteration: {}: {} per iteration ({} runs)",
            row.scenario,
            human_time(row.median_s),
            row.runs
        );
        rows.push(row);
    }
    ensure_dir(&args.out)?;
    write_rows(&args.out.join("iteration.csv"), &rows)?;
    let report = Report {
        command: command_line(),
        machine: &machine,
        protocol: PROTOCOL,
        rows: &rows,
        load_average_at_end: load_average(),
    };
    write_json(&args.out.join("iteration.json"), &report)?;
    println!("One learning iteration per scenario ({PROTOCOL})");
    println!("machine: {}", machine.summary());
    println!(
        "{:<22} {:>6} {:>10} {:>10} {:>10} {:>10} {:>8}  settings",
        "scenario", "robots", "median", "forward", "backward", "first", "newton"
    );
    for r in &rows {
        println!(
            "{:<22} {:>6} {:>10} {:>10} {:>10} {:>10} {:>8.1}  {}",
            r.scenario,
            r.robots,
            human_time(r.median_s),
            human_time(r.forward_median_s),
            human_time(r.backward_median_s),
            human_time(r.first_s),
            r.forward_iterations,
            r.settings
        );
    }
    println!(
        "wrote {}, {}",
        args.out.join("iteration.csv").display(),
        args.out.join("iteration.json").display()
    );
    Ok(())
}

/// The runs of one scenario and their row.
fn one(sc: &Scenario, args: &IterationArgs) -> Result<IterationRow> {
    let demos = d3g::pipeline::generate_demos(sc, &DemoOptions::default().spec(sc))?;
    let settings = LearnOptions {
        backward: args.backward,
        iters: args.iters,
        threads: args.threads,
        // Every requested iteration is timed: no stop for a converged run.
        param_tol: 0.0,
        loss_stall: 0.0,
        ..Default::default()
    }
    .settings(sc);
    let layout = sc.game.layout();
    let (mut medians, mut fw, mut bw, mut first, mut newton) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut timed = 0;
    for _ in 0..args.repeats {
        let mut learner = Learner::new(&sc.game, demos.clone(), settings.clone())?;
        for (d, demo) in demos.iter().enumerate() {
            learner.warm_start(d, demo.warm_start(&layout));
        }
        let res = learner.run(&sc.init, &mut |_| true)?;
        let Some((head, rest)) = res.history.split_first() else {
            bail!("{}: no learning iteration", sc.name);
        };
        if rest.is_empty() {
            bail!("{}: give at least 1 learning iteration", sc.name);
        }
        let total = |r: &IterationRecord| r.forward_seconds + r.backward_seconds;
        first.push(total(head));
        medians.push(Timing::from_samples(rest.iter().map(total).collect()).median);
        fw.extend(rest.iter().map(|r| r.forward_seconds));
        bw.extend(rest.iter().map(|r| r.backward_seconds));
        newton.extend(rest.iter().map(|r| r.forward_iterations as f64));
        timed = rest.len();
    }
    let t = Timing::from_samples(medians);
    Ok(IterationRow {
        scenario: sc.name.clone(),
        robots: sc.game.robots.len(),
        horizon: sc.game.horizon,
        demonstrations: demos.len(),
        settings: format!(
            "{} {} {} {}, {} thread(s)",
            settings.forward.solver,
            settings.mode,
            settings.optimizer,
            settings.backward.solver,
            settings.forward.execution().threads()
        ),
        median_s: t.median,
        min_s: t.min,
        max_s: t.max,
        forward_median_s: Timing::from_samples(fw).median,
        backward_median_s: Timing::from_samples(bw).median,
        first_s: Timing::from_samples(first).median,
        forward_iterations: newton.iter().sum::<f64>() / newton.len().max(1) as f64,
        iterations: timed,
        runs: args.repeats,
    })
}
