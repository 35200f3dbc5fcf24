//! `d3g bench forward` and `d3g bench learn`: timing tables against the number of robots.
//!
//! Both run on the library's benchmark game ([`d3g::bench::grid_game`]: robots on a grid
//! driving 3 m forward in formation, k-nearest-neighbour graph) and write a CSV, a JSON with
//! the machine description alongside the rows, and a log-log plot into the output
//! directory, then print a table. Slow configurations are capped (iterations, rounds) and
//! bounded by a time budget; what was capped or skipped is said in the table and the files,
//! never hidden.

use crate::io::{cell, ensure_dir, write_csv, write_json};
use crate::plot::{plot_loglog, LogLogChart};
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use d3g::backward::BackwardKind;
use d3g::bench::{forward_solve_within, learning_iteration_within, ForwardRow, LearnRow};
use d3g::forward::{ForwardSettings, SolverKind, Status};
use d3g::learn::GradientMode;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

mod alloc;
mod loss;
mod scale;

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
    Forward(ForwardArgs),
    /// One learning iteration's time (warm-started newton forward + backward, split)
    /// against the number of robots, for each backward solver and gradient mode. Writes
    /// DIR/learn.csv, learn.json (rows and machine), learn.png and .svg.
    Learn(LearnArgs),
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

fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(v) => Ok(v),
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

/// Runs `d3g bench …`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchCommand::Forward(a) => forward(a),
        BenchCommand::Learn(a) => learn(a),
        BenchCommand::Scale(a) => scale::scale(a),
        BenchCommand::Large(a) => scale::large(a),
        BenchCommand::Loss(a) => loss::loss(a),
    }
}

/// The machine a benchmark ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// Logical CPUs available to the process.
    pub nproc: usize,
    /// CPU model (`model name` in /proc/cpuinfo), if readable.
    pub cpu: Option<String>,
    /// Physical memory (MiB, /proc/meminfo), if readable.
    pub memory_mib: Option<u64>,
    /// Operating system and architecture.
    pub os: String,
    /// When the benchmark started (UTC, ISO 8601).
    pub date_utc: String,
    /// d3g version.
    pub d3g_version: String,
    /// `release` or `debug` (debug timings are meaningless).
    pub build: String,
    /// 1-, 5- and 15-minute load averages when the benchmark started (/proc/loadavg), if
    /// readable: other work on the machine inflates the timings.
    pub load_average: Option<[f64; 3]>,
}

impl Machine {
    fn describe() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string());
        let memory_mib = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|s| kib_field(&s, "MemTotal:"))
            .map(|k| k / 1024);
        Machine {
            nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu,
            memory_mib,
            os: format!("{} {}", std::env::consts::OS, std::env::consts::ARCH),
            date_utc: utc_now(),
            d3g_version: env!("CARGO_PKG_VERSION").to_string(),
            build: if cfg!(debug_assertions) {
                "debug"
            } else {
                "release"
            }
            .to_string(),
            load_average: load_average(),
        }
    }

    fn summary(&self) -> String {
        let load = self.load_average.map_or(String::new(), |l| {
            format!(", load average {:.2} at start", l[0])
        });
        format!(
            "{} CPUs ({}), {}, {} build, {}{load}",
            self.nproc,
            self.cpu.as_deref().unwrap_or("unknown CPU"),
            self.os,
            self.build,
            self.date_utc
        )
    }
}

/// A `Key:   123 kB` field of a /proc file, in KiB.
fn kib_field(text: &str, key: &str) -> Option<u64> {
    text.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l[key.len()..].split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// The 1-, 5- and 15-minute load averages, if readable.
fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = s.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// Peak resident memory of this process so far (MiB), if readable (`VmHWM`).
fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    kib_field(&s, "VmHWM:").map(|k| k as f64 / 1024.0)
}

/// The current UTC time as `YYYY-MM-DDThh:mm:ssZ`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// The command line as typed.
fn command_line() -> String {
    let mut args = std::env::args();
    let _ = args.next();
    std::iter::once("d3g".to_string())
        .chain(args)
        .collect::<Vec<_>>()
        .join(" ")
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

/// Distinct sizes in increasing order (the budget rule skips sizes above an over-budget one).
fn sizes(robots: &[usize]) -> Vec<usize> {
    let mut r = robots.to_vec();
    r.sort_unstable();
    r.dedup();
    r
}

/// A configuration that was not run, and why.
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

/// Header of `forward.csv`.
pub const FORWARD_HEADER: [&str; 11] = [
    "solver",
    "robots",
    "horizon",
    "median_s",
    "min_s",
    "max_s",
    "iterations",
    "status",
    "residual",
    "messages_per_robot",
    "runs",
];

fn forward_max_iters(solver: SolverKind, args: &ForwardArgs) -> usize {
    match solver {
        SolverKind::GradientPlay => args.gradient_play_iters,
        s => ForwardSettings::for_solver(s).max_iters(),
    }
}

fn forward(args: &ForwardArgs) -> Result<()> {
    if args.solvers.is_empty() || args.robots.is_empty() {
        bail!("nothing to benchmark: give at least one solver and one robot count");
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let mut rows: Vec<ForwardRow> = Vec::new();
    let mut skipped: Vec<Skipped> = Vec::new();
    let mut over: Vec<Option<usize>> = vec![None; args.solvers.len()];
    for &m in &sizes(&args.robots) {
        for (k, &solver) in args.solvers.iter().enumerate() {
            if let Some(at) = over[k] {
                eprintln!("bench forward: {solver:>13}, {m:>3} robots: skipped (over budget)");
                skipped.push(Skipped {
                    solver: solver.name().into(),
                    mode: None,
                    robots: m,
                    reason: format!(
                        "over budget: one solve at {at} robots took more than {} s",
                        args.budget
                    ),
                });
                continue;
            }
            let max_iters = forward_max_iters(solver, args);
            let row = forward_solve_within(
                &args.model,
                m,
                args.horizon,
                solver,
                max_iters,
                args.repeats,
                args.budget,
            );
            eprintln!(
                "bench forward: {solver:>13}, {m:>3} robots: {} ({}, {} iterations)",
                human_time(row.time.median),
                row.status,
                row.iterations
            );
            if row.time.max > args.budget {
                over[k] = Some(m);
            }
            rows.push(row);
        }
    }
    let total_seconds = start.elapsed().as_secs_f64();

    let csv_rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            vec![
                r.solver.to_string(),
                r.robots.to_string(),
                r.horizon.to_string(),
                cell(r.time.median),
                cell(r.time.min),
                cell(r.time.max),
                r.iterations.to_string(),
                r.status.name().to_string(),
                cell(r.residual),
                cell(r.messages_per_robot),
                r.runs.to_string(),
            ]
        })
        .collect();
    write_csv(&args.out.join("forward.csv"), &FORWARD_HEADER, &csv_rows)?;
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
    println!(
        "wrote {} (total {:.0} s)",
        written(&args.out, "forward"),
        total_seconds
    );
    Ok(())
}

fn written(dir: &Path, stem: &str) -> String {
    ["csv", "json", "png", "svg"]
        .iter()
        .map(|e| dir.join(format!("{stem}.{e}")).display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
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

/// The DESIGN.md §6 target and where the fastest configuration stands.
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

/// Header of `learn.csv`.
pub const LEARN_HEADER: [&str; 18] = [
    "backward",
    "mode",
    "robots",
    "horizon",
    "total_median_s",
    "total_min_s",
    "total_max_s",
    "forward_median_s",
    "backward_median_s",
    "forward_status",
    "backward_status",
    "backward_rounds",
    "backward_residual",
    "backward_per_round_s",
    "messages_per_robot",
    "unknowns",
    "rhs_columns",
    "runs",
];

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

/// Backward time per round (s) of an iterative solver, `None` for `direct`.
fn per_round(r: &LearnRow) -> Option<f64> {
    (r.backward_rounds > 0).then(|| r.backward_median / r.backward_rounds as f64)
}

fn learn(args: &LearnArgs) -> Result<()> {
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
    let mut rows: Vec<LearnRow> = Vec::new();
    let mut skipped: Vec<Skipped> = Vec::new();
    let mut over: Vec<Option<usize>> = vec![None; configs.len()];
    for &m in &sizes(&args.robots) {
        for (k, &(b, g)) in configs.iter().enumerate() {
            let reason = if is_network_flow(b) && m > args.network_flow_max_robots {
                Some(format!(
                    "network-flow runs only up to {} robots (each Z_i is the size of the whole \
                     system, so a round costs O(m² T²) and an iteration minutes at its cap)",
                    args.network_flow_max_robots
                ))
            } else {
                over[k].map(|at| {
                    format!(
                        "over budget: one iteration at {at} robots took more than {} s",
                        args.budget
                    )
                })
            };
            if let Some(reason) = reason {
                eprintln!("bench learn: {b:>18} {g:>5}, {m:>3} robots: skipped");
                skipped.push(Skipped {
                    solver: b.name().into(),
                    mode: Some(g.to_string()),
                    robots: m,
                    reason,
                });
                continue;
            }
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
            if row.total.max > args.budget {
                over[k] = Some(m);
            }
            rows.push(row);
        }
    }
    let total_seconds = start.elapsed().as_secs_f64();

    let csv_rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            vec![
                r.backward.to_string(),
                r.mode.clone(),
                r.robots.to_string(),
                r.horizon.to_string(),
                cell(r.total.median),
                cell(r.total.min),
                cell(r.total.max),
                cell(r.forward_median),
                cell(r.backward_median),
                r.forward_status.name().to_string(),
                r.backward_status.name().to_string(),
                r.backward_rounds.to_string(),
                cell(r.backward_residual),
                per_round(r).map(cell).unwrap_or_default(),
                cell(r.messages_per_robot),
                r.unknowns.to_string(),
                r.rhs_columns.to_string(),
                r.runs.to_string(),
            ]
        })
        .collect();
    write_csv(&args.out.join("learn.csv"), &LEARN_HEADER, &csv_rows)?;

    // DESIGN.md §6: 6 robots, T = 50, a whole iteration under 10 ms.
    let target_robots = 6;
    let limit = 0.010;
    let best = rows
        .iter()
        .filter(|r| r.robots == target_robots && r.horizon == 50)
        .filter(|r| r.backward_status.is_converged() && r.forward_status.is_converged())
        .min_by(|a, b| a.total.median.total_cmp(&b.total.median));
    let target = Target {
        robots: target_robots,
        horizon: 50,
        limit_s: limit,
        best: best.map(|r| Best {
            backward: r.backward.to_string(),
            mode: r.mode.clone(),
            total_median_s: r.total.median,
        }),
        met: best.map(|r| r.total.median < limit),
    };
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
        target: target.clone(),
        total_seconds,
        load_average_at_end: load_average(),
        peak_rss_mib: peak_rss_mib(),
    };
    write_json(&args.out.join("learn.json"), &report)?;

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
                reference: Some((limit, "target: 10 ms at 6 robots, T = 50")),
            },
        )?;
    }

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
    for &(b, g) in &configs {
        for &m in &sizes(&args.robots) {
            let found = rows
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
                    per_round(r).map_or("-".into(), human_time)
                );
            } else if let Some(s) = skipped.iter().find(|s| {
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
    }
    for (name, cap) in [
        ("block-jacobi", args.rounds),
        ("network-flow", args.network_flow_rounds),
    ] {
        if rows
            .iter()
            .any(|r| r.backward.starts_with(name) && r.backward_status == Status::MaxIterations)
        {
            println!(
                "{name}: max iterations = stopped at its cap of {cap} rounds before reaching \
                 the relative residual 1e-10 (residual column: where it stood)."
            );
        }
    }
    match (&target.best, target.met) {
        (Some(best), Some(met)) => println!(
            "target (DESIGN.md §6): 6 robots, T = 50, whole iteration < 10 ms: fastest converged \
             configuration {}/{} takes {}: {}",
            best.backward,
            best.mode,
            human_time(best.total_median_s),
            if met { "met" } else { "not met" }
        ),
        _ => println!(
            "target (DESIGN.md §6): 6 robots, T = 50, whole iteration < 10 ms: not measured here"
        ),
    }
    println!(
        "wrote {} (total {:.0} s)",
        written(&args.out, "learn"),
        total_seconds
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(19_723), (2024, 1, 1));
    }

    #[test]
    fn human_times() {
        assert_eq!(human_time(2.5e-6), "2.5 µs");
        assert_eq!(human_time(0.01234), "12.34 ms");
        assert_eq!(human_time(61.0), "61.00 s");
    }

    #[test]
    fn sizes_sorted_unique() {
        assert_eq!(sizes(&[12, 3, 6, 3]), vec![3, 6, 12]);
    }
}
