//! `d3g bench cold`: cold solves that used to stall (issue 11's rows), from the zero-control
//! start and from the models' own start (hover, straight lines), each the median of
//! `--repeats` solves: newton's iterations on the authors' 6-quadrotor game without its
//! `inertia` line, best-response on it, the diametral 16-robot swap with default options
//! and payload with best-response.

use super::{at_least_one, command_line, human_time, load_average, write_rows, Machine};
use crate::io::{ensure_dir, write_atomic, write_json};
use anyhow::{Context, Result};
use clap::Args;
use d3g::forward::{self, ForwardSettings, SolverKind};
use d3g::scenario::{self, Scenario};
use d3g_bench::csv::num;
use d3g_bench::timing::Timing;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Options of `d3g bench cold`.
#[derive(Debug, Args)]
pub struct ColdArgs {
    /// The authors' 6-quadrotor game (its `inertia` line is removed: default 0.1).
    #[arg(long, value_name = "FILE", default_value = "bench/quad6.toml")]
    pub quad6: PathBuf,
    /// The diametral 16-robot swap.
    #[arg(long, value_name = "FILE", default_value = "bench/swap16.toml")]
    pub swap16: PathBuf,
    /// Workloads to run, comma-separated: quad6-newton, quad6-best-response, swap16,
    /// payload-best-response [default: all].
    #[arg(long, value_delimiter = ',', value_parser = workload_arg)]
    pub workloads: Vec<String>,
    /// Solves per row (the median is reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 3)]
    pub repeats: usize,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

fn workload_arg(s: &str) -> Result<String, String> {
    if Workload::ALL.iter().any(|w| w.name() == s) {
        Ok(s.to_string())
    } else {
        Err(format!(
            "unknown workload `{s}`; expected one of {}",
            Workload::ALL.map(|w| w.name()).join(", ")
        ))
    }
}

/// One workload of the table.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Workload {
    Quad6Newton,
    Quad6BestResponse,
    Swap16,
    PayloadBestResponse,
}

impl Workload {
    const ALL: [Workload; 4] = [
        Workload::Quad6Newton,
        Workload::Quad6BestResponse,
        Workload::Swap16,
        Workload::PayloadBestResponse,
    ];
    fn name(self) -> &'static str {
        match self {
            Workload::Quad6Newton => "quad6-newton",
            Workload::Quad6BestResponse => "quad6-best-response",
            Workload::Swap16 => "swap16",
            Workload::PayloadBestResponse => "payload-best-response",
        }
    }
    fn solver(self) -> SolverKind {
        match self {
            Workload::Quad6Newton | Workload::Swap16 => SolverKind::Newton,
            _ => SolverKind::BestResponse,
        }
    }
    /// What issue 11 measured before, and its target.
    fn before_and_target(self) -> (&'static str, &'static str) {
        match self {
            Workload::Quad6Newton => (
                "258 iterations, 4.9 s (issue 11); 88 iterations at main 8a23fd9",
                "<= 20 iterations",
            ),
            Workload::Quad6BestResponse => ("not converged in 2000 rounds", "converged"),
            Workload::Swap16 => (
                "needs --sweep colored, ~270 s; default options: max_iterations at 300 \
                 newton iterations, 116 s (main 8a23fd9)",
                "<= 30 s, converged",
            ),
            Workload::PayloadBestResponse => ("diverged (5 rounds)", "converged"),
        }
    }
}

/// One row of `cold.csv`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ColdRow {
    /// Workload name.
    pub workload: String,
    /// Scenario (file or built-in).
    pub scenario: String,
    /// Robots.
    pub robots: usize,
    /// Forward solver, default options.
    pub solver: String,
    /// `zero` (zero controls, today's cold start) or `model` (the models' own start).
    pub start: String,
    /// Statuses of the runs (one if all agree).
    pub status: String,
    /// Median newton iterations or rounds.
    #[serde(serialize_with = "num")]
    pub iterations: f64,
    /// Median wall time of a solve (s).
    #[serde(serialize_with = "num")]
    pub median_s: f64,
    /// Fastest (s).
    #[serde(serialize_with = "num")]
    pub min_s: f64,
    /// Slowest (s).
    #[serde(serialize_with = "num")]
    pub max_s: f64,
    /// Solves.
    pub runs: usize,
    /// Before (issue 11 and main before this work).
    pub before: String,
    /// Target (issue 11).
    pub target: String,
}

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    protocol: &'static str,
    rows: &'a [ColdRow],
    load_average_at_end: Option<[f64; 3]>,
}

const PROTOCOL: &str = "cold forward solves with the solver's default options (newton: 300 \
    iterations with its best-response warm-up, arclength and proximal continuations; best-response: \
    2000 Jacobi rounds), tolerance ||K||inf <= 1e-9; start `zero` = zero controls rolled out \
    from x0 (forward::cold_start), `model` = every robot's model cold_control (hover thrust, \
    a straight line towards the goal; forward::model_cold_start); median (min, max) of the \
    runs; the wall time includes nothing but the solve";

/// Runs `d3g bench cold`.
pub fn cold(args: &ColdArgs) -> Result<()> {
    let machine = Machine::describe();
    let mut rows = Vec::new();
    for w in Workload::ALL {
        if !(args.workloads.is_empty() || args.workloads.iter().any(|n| n == w.name())) {
            continue;
        }
        let sc = workload_scenario(w, args)?;
        for start in ["zero", "model"] {
            let row = one(w, &sc, start, args.repeats)?;
            eprintln!(
                "bench cold: {} from {start}: {} ({} iterations), {}",
                w.name(),
                row.status,
                row.iterations,
                human_time(row.median_s)
            );
            rows.push(row);
        }
    }
    ensure_dir(&args.out)?;
    write_rows(&args.out.join("cold.csv"), &rows)?;
    write_json(
        &args.out.join("cold.json"),
        &Report {
            command: command_line(),
            machine: &machine,
            protocol: PROTOCOL,
            rows: &rows,
            load_average_at_end: load_average(),
        },
    )?;
    let text = table(&rows, &machine);
    write_atomic(&args.out.join("cold.txt"), text.as_bytes())?;
    print!("{text}");
    println!(
        "wrote {}, {}, {}",
        args.out.join("cold.csv").display(),
        args.out.join("cold.json").display(),
        args.out.join("cold.txt").display()
    );
    Ok(())
}

/// The scenario of a workload (quad6 with its `inertia` line removed).
fn workload_scenario(w: Workload, args: &ColdArgs) -> Result<Scenario> {
    let read = |p: &Path| {
        std::fs::read_to_string(p).with_context(|| format!("cannot read `{}`", p.display()))
    };
    let origin = |p: &Path| p.display().to_string();
    let parsed = match w {
        Workload::Quad6Newton | Workload::Quad6BestResponse => {
            let text: String = read(&args.quad6)?
                .lines()
                .filter(|l| !l.trim_start().starts_with("inertia"))
                .map(|l| format!("{l}\n"))
                .collect();
            scenario::parse(&text, &origin(&args.quad6))
        }
        Workload::Swap16 => scenario::parse(&read(&args.swap16)?, &origin(&args.swap16)),
        Workload::PayloadBestResponse => return Ok(crate::load::load("payload")?.scenario),
    };
    parsed.map_err(|e| anyhow::anyhow!("{e}"))
}

/// `repeats` cold solves of one workload from one start.
fn one(w: Workload, sc: &Scenario, start: &str, repeats: usize) -> Result<ColdRow> {
    let settings = ForwardSettings::for_solver(w.solver());
    let (mut secs, mut iters, mut statuses) = (vec![], vec![], Vec::<String>::new());
    for _ in 0..repeats {
        let sol = if start == "zero" {
            forward::solve(&sc.game, &settings, None)
        } else {
            let z = forward::model_cold_start(&sc.game);
            forward::solve(&sc.game, &settings, Some(&z))
        }
        .map_err(|e| anyhow::anyhow!("{}: {e}", sc.name))?;
        secs.push(sol.seconds);
        iters.push(sol.iterations as f64);
        let s = sol.status.name().to_string();
        if !statuses.contains(&s) {
            statuses.push(s);
        }
    }
    let t = Timing::from_samples(secs);
    let (before, target) = w.before_and_target();
    Ok(ColdRow {
        workload: w.name().into(),
        scenario: sc.name.clone(),
        robots: sc.game.robots.len(),
        solver: w.solver().name().into(),
        start: start.into(),
        status: statuses.join("/"),
        iterations: Timing::from_samples(iters).median,
        median_s: t.median,
        min_s: t.min,
        max_s: t.max,
        runs: repeats,
        before: before.into(),
        target: target.into(),
    })
}

/// The printed (and `cold.txt`) table.
fn table(rows: &[ColdRow], machine: &Machine) -> String {
    let mut s = format!("Cold solves ({PROTOCOL})\nmachine: {}\n", machine.summary());
    s += &format!(
        "{:<22} {:<13} {:<6} {:<16} {:>7} {:>10} {:>10} {:>10}  before | target\n",
        "workload", "solver", "start", "status", "iter.", "median", "min", "max"
    );
    for r in rows {
        s += &format!(
            "{:<22} {:<13} {:<6} {:<16} {:>7} {:>10} {:>10} {:>10}  {} | {}\n",
            r.workload,
            r.solver,
            r.start,
            r.status,
            r.iterations,
            human_time(r.median_s),
            human_time(r.min_s),
            human_time(r.max_s),
            r.before,
            r.target
        );
    }
    s
}
