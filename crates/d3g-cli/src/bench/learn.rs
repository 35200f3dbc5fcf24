//! `d3g bench learn`: one learning iteration's time (warm-started newton forward +
//! backward, split) against the number of robots, for each backward solver and gradient
//! mode.

use super::{
    at_least_one, command_line, human_time, load_average, model_arg, parse_with, peak_rss_mib,
    positive, robots_arg, skipped, write_rows, written, Machine, Skipped,
};
use crate::io::{ensure_dir, write_json};
use crate::plot::{plot_loglog, LogLogChart};
use anyhow::{bail, Result};
use clap::Args;
use d3g::backward::BackwardKind;
use d3g::forward::{SolverKind, Status};
use d3g::learn::GradientMode;
use d3g_bench::sweep::{rows, sizes, Sweep, SweepJob};
use d3g_bench::{learning_iteration_within, LearnCsvRow, LearnRow};
use serde::Serialize;
use std::convert::Infallible;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `d3g bench learn`.
#[derive(Debug, Args)]
pub struct LearnArgs {
    /// Robot counts, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = robots_arg, default_value = "3,6,12,24")]
    pub robots: Vec<usize>,
    /// Horizon T (steps of 0.1 s).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub horizon: usize,
    /// Robot model (a built-in model name).
    #[arg(long, value_parser = model_arg, default_value = "unicycle")]
    pub model: String,
    /// Timed learning iterations per configuration (after one untimed cold iteration; the
    /// median is reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 5)]
    pub repeats: usize,
    /// Backward solvers, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_with::<BackwardKind>,
          default_value = "direct,block-jacobi,network-flow,network-flow-plain")]
    pub backward: Vec<BackwardKind>,
    /// Gradient modes, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_with::<GradientMode>,
          default_value = "local,full")]
    pub modes: Vec<GradientMode>,
    /// Round cap of block-jacobi.
    #[arg(long, value_parser = at_least_one, default_value_t = 20_000)]
    pub rounds: usize,
    /// Round cap of network-flow (both variants). It needs 1e4–1e6 rounds on these
    /// systems and each round costs a product with the robot's whole column block, so the
    /// benchmark measures its cost per round at a cap and reports the residual it reached.
    #[arg(long, value_parser = at_least_one, default_value_t = 2000)]
    pub network_flow_rounds: usize,
    /// Largest robot count at which network-flow (both variants) is run: each robot's
    /// Z_i is as large as the whole system, so its cost grows with the square of the size.
    #[arg(long, default_value_t = 6)]
    pub network_flow_max_robots: usize,
    /// Time budget (s): a configuration whose iteration takes longer than this at one size
    /// is not run at larger sizes, and repeats stop once their total exceeds it.
    #[arg(long, value_parser = positive, default_value_t = 30.0)]
    pub budget: f64,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// `learn.json`.
#[derive(Serialize)]
struct LearnReport<'a> {
    command: String,
    machine: &'a Machine,
    model: &'a str,
    horizon: usize,
    repeats: usize,
    budget_s: f64,
    max_rounds: usize,
    network_flow_max_rounds: usize,
    network_flow_max_robots: usize,
    backward_tol: f64,
    demonstrations: usize,
    forward_solver: &'static str,
    rows: &'a [LearnRow],
    skipped: &'a [Skipped],
    target: Target,
    total_seconds: f64,
    load_average_at_end: Option<[f64; 3]>,
    peak_rss_mib: Option<f64>,
}

/// The performance target (6 robots, T = 50, a whole iteration under 10 ms) and where the
/// fastest configuration stands.
#[derive(Debug, Clone, Serialize)]
struct Target {
    robots: usize,
    horizon: usize,
    limit_s: f64,
    /// The fastest configuration at that size whose forward and backward solves converged.
    best: Option<Best>,
    met: Option<bool>,
}

#[derive(Debug, Clone, Serialize)]
struct Best {
    backward: String,
    mode: String,
    total_median_s: f64,
}

/// Robots, horizon and seconds of the target.
const TARGET: (usize, usize, f64) = (6, 50, 0.010);

fn is_network_flow(b: BackwardKind) -> bool {
    matches!(
        b,
        BackwardKind::NetworkFlow | BackwardKind::NetworkFlowPlain
    )
}

fn rounds_of(b: BackwardKind, args: &LearnArgs) -> usize {
    if is_network_flow(b) {
        args.network_flow_rounds
    } else {
        args.rounds
    }
}

/// The sweep's work: one timed configuration per size, with a progress line;
/// network-flow only up to its size limit.
struct Job<'a>(&'a LearnArgs);

impl SweepJob for Job<'_> {
    type Key = (BackwardKind, GradientMode);
    type Setup = ();
    type Row = LearnRow;
    type Error = Infallible;

    fn setup(&mut self, _: usize) -> Result<(), Infallible> {
        Ok(())
    }

    fn run(&mut self, _: &(), &(b, g): &Self::Key, m: usize) -> Result<LearnRow, Infallible> {
        let args = self.0;
        let row = learning_iteration_within(
            &args.model,
            m,
            args.horizon,
            b,
            g,
            rounds_of(b, args),
            args.repeats,
            args.budget,
        );
        eprintln!(
            "bench learn: {b:>18} {g:>5}, {m:>3} robots: {} (backward {}, {} rounds)",
            human_time(row.total.median),
            row.backward_status,
            row.backward_rounds
        );
        Ok(row)
    }

    fn seconds(row: &LearnRow) -> f64 {
        row.total.max
    }

    fn skip(&self, _: &(), &(b, _): &Self::Key, m: usize, over: Option<String>) -> Option<String> {
        let max = self.0.network_flow_max_robots;
        if is_network_flow(b) && m > max {
            Some(format!(
                "network-flow runs only up to {max} robots (each Z_i is the size of the whole \
                 system, so a round costs O(m² T²) and an iteration minutes at its cap)"
            ))
        } else {
            over
        }
    }

    fn skipped(&mut self, &(b, g): &Self::Key, m: usize, _: &str) {
        eprintln!("bench learn: {b:>18} {g:>5}, {m:>3} robots: skipped");
    }
}

/// Runs `d3g bench learn`.
pub fn learn(args: &LearnArgs) -> Result<()> {
    if args.backward.is_empty() || args.modes.is_empty() || args.robots.is_empty() {
        bail!("nothing to benchmark: give at least one backward solver, mode and robot count");
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let configs: Vec<(BackwardKind, GradientMode)> = args
        .backward
        .iter()
        .flat_map(|&b| args.modes.iter().map(move |&g| (b, g)))
        .collect();
    let sweep = Sweep {
        budget: args.budget,
        what: "iteration",
    };
    let entries = sweep
        .run(&mut Job(args), &args.robots, &configs)
        .unwrap_or_else(|e| match e {});
    let skipped = skipped(&entries, |(b, g)| (b.name().into(), Some(g.to_string())));
    let rows = rows(entries);
    let total_seconds = start.elapsed().as_secs_f64();

    let csv: Vec<LearnCsvRow> = rows.iter().map(LearnCsvRow::from).collect();
    write_rows(&args.out.join("learn.csv"), &csv)?;
    let report = LearnReport {
        command: command_line(),
        machine: &machine,
        model: &args.model,
        horizon: args.horizon,
        repeats: args.repeats,
        budget_s: args.budget,
        max_rounds: args.rounds,
        network_flow_max_rounds: args.network_flow_rounds,
        network_flow_max_robots: args.network_flow_max_robots,
        backward_tol: 1e-10,
        demonstrations: 1,
        forward_solver: SolverKind::Newton.name(),
        rows: &rows,
        skipped: &skipped,
        target: target(&rows),
        total_seconds,
        load_average_at_end: load_average(),
        peak_rss_mib: peak_rss_mib(),
    };
    write_json(&args.out.join("learn.json"), &report)?;
    plot(args, &configs, &rows)?;
    print_table(args, &machine, &configs, &report);
    println!(
        "wrote {} (total {:.0} s)",
        written(&args.out, "learn"),
        total_seconds
    );
    Ok(())
}

/// Where the fastest converged configuration at the target size stands.
fn target(rows: &[LearnRow]) -> Target {
    let (robots, horizon, limit) = TARGET;
    let best = rows
        .iter()
        .filter(|r| r.robots == robots && r.horizon == horizon)
        .filter(|r| r.backward_status.is_converged() && r.forward_status.is_converged())
        .min_by(|a, b| a.total.median.total_cmp(&b.total.median));
    Target {
        robots,
        horizon,
        limit_s: limit,
        best: best.map(|r| Best {
            backward: r.backward.to_string(),
            mode: r.mode.clone(),
            total_median_s: r.total.median,
        }),
        met: best.map(|r| r.total.median < limit),
    }
}

/// `learn.png` and `.svg`: median time per iteration against robots, one line per
/// configuration, the target dashed.
fn plot(
    args: &LearnArgs,
    configs: &[(BackwardKind, GradientMode)],
    rows: &[LearnRow],
) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> = configs
        .iter()
        .map(|&(b, g)| {
            let mine: Vec<&LearnRow> = rows
                .iter()
                .filter(|r| r.backward == b.name() && r.mode == g.to_string())
                .collect();
            let mut label = format!("{b}, {g}");
            if mine.iter().any(|r| !r.backward_status.is_converged()) {
                label.push_str(" (not converged)");
            }
            let pts = mine
                .iter()
                .map(|r| (r.robots as f64, r.total.median))
                .collect();
            (label, pts)
        })
        .collect();
    let title = format!(
        "One learning iteration (newton forward + backward), {} grid game, T = {}",
        args.model, args.horizon
    );
    for ext in ["png", "svg"] {
        plot_loglog(
            &args.out.join(format!("learn.{ext}")),
            &LogLogChart {
                title: &title,
                x_desc: "robots",
                y_desc: "median time per iteration (s)",
                series: &series,
                reference: Some((TARGET.2, "target: 10 ms at 6 robots, T = 50")),
            },
        )?;
    }
    Ok(())
}

/// The printed table: one line per configuration and size, then the caps reached and the
/// target.
fn print_table(
    args: &LearnArgs,
    machine: &Machine,
    configs: &[(BackwardKind, GradientMode)],
    report: &LearnReport,
) {
    println!(
        "One learning iteration: {} grid game, T = {}, 1 demonstration, warm-started newton \
         forward + backward (incl. KKT evaluation), median of up to {} iterations",
        args.model, args.horizon, args.repeats
    );
    println!("machine: {}", machine.summary());
    println!(
        "{:<19} {:<5} {:>6} {:>10} {:>10} {:>10} {:<15} {:>7} {:>9} {:>10}",
        "backward",
        "mode",
        "robots",
        "total",
        "forward",
        "backward",
        "status",
        "rounds",
        "residual",
        "per round"
    );
    for &(b, g) in configs {
        for &m in &sizes(&args.robots) {
            print_line(args, report, b, g, m);
        }
    }
    for (name, cap) in [
        ("block-jacobi", args.rounds),
        ("network-flow", args.network_flow_rounds),
    ] {
        if report
            .rows
            .iter()
            .any(|r| r.backward.starts_with(name) && r.backward_status == Status::MaxIterations)
        {
            println!(
                "{name}: max iterations = stopped at its cap of {cap} rounds before reaching \
                 the relative residual 1e-10 (residual column: where it stood)."
            );
        }
    }
    match (&report.target.best, report.target.met) {
        (Some(best), Some(met)) => println!(
            "target (docs/maths.md §6): 6 robots, T = 50, whole iteration < 10 ms: fastest converged \
             configuration {}/{} takes {}: {}",
            best.backward,
            best.mode,
            human_time(best.total_median_s),
            if met { "met" } else { "not met" }
        ),
        _ => println!(
            "target (docs/maths.md §6): 6 robots, T = 50, whole iteration < 10 ms: not measured here"
        ),
    }
}

/// One configuration at one size: its row, or why it was skipped.
fn print_line(args: &LearnArgs, report: &LearnReport, b: BackwardKind, g: GradientMode, m: usize) {
    let found = report
        .rows
        .iter()
        .find(|r| r.backward == b.name() && r.mode == g.to_string() && r.robots == m);
    if let Some(r) = found {
        println!(
            "{:<19} {:<5} {:>6} {:>10} {:>10} {:>10} {:<15} {:>7} {:>9.1e} {:>10}",
            r.backward,
            r.mode,
            r.robots,
            human_time(r.total.median),
            human_time(r.forward_median),
            human_time(r.backward_median),
            r.backward_status.to_string(),
            r.backward_rounds,
            r.backward_residual,
            r.per_round().map_or("-".into(), human_time)
        );
    } else if let Some(s) = report.skipped.iter().find(|s| {
        s.solver == b.name() && s.mode.as_deref() == Some(&g.to_string()) && s.robots == m
    }) {
        let short = if s.reason.starts_with("over budget") {
            "skipped: over budget".to_string()
        } else {
            format!(
                "skipped: network-flow only up to {} robots (Z_i is whole-system sized)",
                args.network_flow_max_robots
            )
        };
        println!("{:<19} {:<5} {:>6} {short}", b.name(), g.to_string(), m);
    }
}
