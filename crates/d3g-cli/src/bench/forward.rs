//! `d3g bench forward`: cold-start forward-solve time of each forward solver against the
//! number of robots.

use super::{
    at_least_one, command_line, human_time, load_average, model_arg, parse_with, peak_rss_mib,
    positive, robots_arg, skipped, write_rows, written, Machine, Skipped,
};
use crate::io::{ensure_dir, write_json};
use crate::plot::{plot_loglog, LogLogChart};
use anyhow::{bail, Result};
use clap::Args;
use d3g::forward::{ForwardSettings, SolverKind, Status};
use d3g_bench::sweep::{rows, sizes, Sweep, SweepJob};
use d3g_bench::{forward_solve_within, ForwardCsvRow, ForwardRow};
use serde::Serialize;
use std::convert::Infallible;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `d3g bench forward`.
#[derive(Debug, Args)]
pub struct ForwardArgs {
    /// Robot counts, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = robots_arg, default_value = "3,6,12,24,48")]
    pub robots: Vec<usize>,
    /// Horizon T (steps of 0.1 s).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub horizon: usize,
    /// Robot model (a built-in model name).
    #[arg(long, value_parser = model_arg, default_value = "unicycle")]
    pub model: String,
    /// Timed cold-start solves per size (the median is reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 3)]
    pub repeats: usize,
    /// Forward solvers, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_with::<SolverKind>,
          default_value = "newton,best-response,gradient-play")]
    pub solvers: Vec<SolverKind>,
    /// Iteration cap of gradient-play (the others use their defaults: newton 300 iterations,
    /// best-response 2000 rounds).
    #[arg(long, value_parser = at_least_one, default_value_t = 3000)]
    pub gradient_play_iters: usize,
    /// Time budget (s): a solver whose solve takes longer than this at one size is not run
    /// at larger sizes, and repeats stop once their total exceeds it.
    #[arg(long, value_parser = positive, default_value_t = 60.0)]
    pub budget: f64,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// `forward.json`.
#[derive(Serialize)]
struct ForwardReport<'a> {
    command: String,
    machine: &'a Machine,
    model: &'a str,
    horizon: usize,
    repeats: usize,
    budget_s: f64,
    max_iters: Vec<(&'static str, usize)>,
    tol: f64,
    rows: &'a [ForwardRow],
    skipped: &'a [Skipped],
    total_seconds: f64,
    load_average_at_end: Option<[f64; 3]>,
    peak_rss_mib: Option<f64>,
}

fn forward_max_iters(solver: SolverKind, args: &ForwardArgs) -> usize {
    match solver {
        SolverKind::GradientPlay => args.gradient_play_iters,
        s => ForwardSettings::for_solver(s).max_iters(),
    }
}

/// The sweep's work: one timed solve per solver and size, with a progress line.
struct Job<'a>(&'a ForwardArgs);

impl SweepJob for Job<'_> {
    type Key = SolverKind;
    type Setup = ();
    type Row = ForwardRow;
    type Error = Infallible;

    fn setup(&mut self, _: usize) -> Result<(), Infallible> {
        Ok(())
    }

    fn run(&mut self, _: &(), &solver: &SolverKind, m: usize) -> Result<ForwardRow, Infallible> {
        let args = self.0;
        let row = forward_solve_within(
            &args.model,
            m,
            args.horizon,
            solver,
            forward_max_iters(solver, args),
            args.repeats,
            args.budget,
        );
        eprintln!(
            "bench forward: {solver:>13}, {m:>3} robots: {} ({}, {} iterations)",
            human_time(row.time.median),
            row.status,
            row.iterations
        );
        Ok(row)
    }

    fn seconds(row: &ForwardRow) -> f64 {
        row.time.max
    }

    fn skipped(&mut self, solver: &SolverKind, m: usize, _: &str) {
        eprintln!("bench forward: {solver:>13}, {m:>3} robots: skipped (over budget)");
    }
}

/// Runs `d3g bench forward`.
pub fn forward(args: &ForwardArgs) -> Result<()> {
    if args.solvers.is_empty() || args.robots.is_empty() {
        bail!("nothing to benchmark: give at least one solver and one robot count");
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let sweep = Sweep {
        budget: args.budget,
        what: "solve",
    };
    let entries = sweep
        .run(&mut Job(args), &args.robots, &args.solvers)
        .unwrap_or_else(|e| match e {});
    let skipped = skipped(&entries, |s| (s.name().into(), None));
    let rows = rows(entries);
    let total_seconds = start.elapsed().as_secs_f64();

    let csv: Vec<ForwardCsvRow> = rows.iter().map(ForwardCsvRow::from).collect();
    write_rows(&args.out.join("forward.csv"), &csv)?;
    let report = ForwardReport {
        command: command_line(),
        machine: &machine,
        model: &args.model,
        horizon: args.horizon,
        repeats: args.repeats,
        budget_s: args.budget,
        max_iters: args
            .solvers
            .iter()
            .map(|&s| (s.name(), forward_max_iters(s, args)))
            .collect(),
        tol: ForwardSettings::default().tol(),
        rows: &rows,
        skipped: &skipped,
        total_seconds,
        load_average_at_end: load_average(),
        peak_rss_mib: peak_rss_mib(),
    };
    write_json(&args.out.join("forward.json"), &report)?;
    plot(args, &rows)?;
    print_table(args, &machine, &report);
    println!(
        "wrote {} (total {:.0} s)",
        written(&args.out, "forward"),
        total_seconds
    );
    Ok(())
}

/// `forward.png` and `.svg`: median time against robots, one line per solver.
fn plot(args: &ForwardArgs, rows: &[ForwardRow]) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> = args
        .solvers
        .iter()
        .map(|&s| {
            let mine: Vec<&ForwardRow> = rows.iter().filter(|r| r.solver == s.name()).collect();
            let mut label = s.name().to_string();
            if mine.iter().any(|r| !r.status.is_converged()) {
                label.push_str(&format!(
                    " (not converged: {} iterations cap)",
                    forward_max_iters(s, args)
                ));
            }
            let pts = mine
                .iter()
                .map(|r| (r.robots as f64, r.time.median))
                .collect();
            (label, pts)
        })
        .collect();
    let title = format!(
        "Forward solve (cold start), {} grid game, T = {}",
        args.model, args.horizon
    );
    for ext in ["png", "svg"] {
        plot_loglog(
            &args.out.join(format!("forward.{ext}")),
            &LogLogChart {
                title: &title,
                x_desc: "robots",
                y_desc: "median time (s)",
                series: &series,
                reference: None,
            },
        )?;
    }
    Ok(())
}

/// The printed table: one line per solver and size, then what stopped at a cap or was
/// skipped.
fn print_table(args: &ForwardArgs, machine: &Machine, report: &ForwardReport) {
    let (rows, skipped) = (report.rows, report.skipped);
    println!(
        "Forward solve, cold start: {} grid game, T = {}, median of up to {} runs",
        args.model, args.horizon, args.repeats
    );
    println!("machine: {}", machine.summary());
    println!(
        "{:<14} {:>6} {:>10} {:>10} {:>10} {:>6} {:<15} {:>9} {:>12}",
        "solver", "robots", "median", "min", "max", "iters", "status", "||K||inf", "msgs/robot"
    );
    for &s in &args.solvers {
        for &m in &sizes(&args.robots) {
            if let Some(r) = rows.iter().find(|r| r.solver == s.name() && r.robots == m) {
                println!(
                    "{:<14} {:>6} {:>10} {:>10} {:>10} {:>6} {:<15} {:>9.1e} {:>12.0}",
                    r.solver,
                    r.robots,
                    human_time(r.time.median),
                    human_time(r.time.min),
                    human_time(r.time.max),
                    r.iterations,
                    r.status.to_string(),
                    r.residual,
                    r.messages_per_robot
                );
            } else if skipped
                .iter()
                .any(|k| k.solver == s.name() && k.robots == m)
            {
                println!("{:<14} {:>6} skipped: over budget", s.name(), m);
            }
        }
    }
    for (s, it) in &report.max_iters {
        if rows
            .iter()
            .any(|r| r.solver == *s && r.status == Status::MaxIterations)
        {
            println!("{s}: stopped at its iteration cap of {it} (status max iterations).");
        }
    }
    if !skipped.is_empty() {
        println!(
            "skipped: a solver is not run at larger sizes once one solve took more than {} s.",
            args.budget
        );
    }
}
