//! `d3g bench processes`: one distributed forward solve of the grid game with every robot
//! on a thread of this process, against one `d3g agent` OS process per robot talking
//! zenoh over loopback TCP — with no added delay, and with a per-link delay injected
//! inside the transport (every arriving message is held that long before the robot sees
//! it: `D3G_TEST_DELAY_MS`, see crate `d3g-zenoh`). Per configuration: wall clock, rounds,
//! messages and bytes per robot, and the share of a robot's time spent waiting for its
//! neighbours' messages (`Endpoint::times`).

use super::{
    at_least_one, command_line, human_time, load_average, model_arg, parse_with, positive,
    robots_arg, write_rows, Machine,
};
use crate::agent::AgentRecord;
use crate::io::{ensure_dir, write_atomic, write_json};
use crate::processes::{run_team, Launch};
use anyhow::{bail, Result};
use clap::Args;
use d3g::forward::{cold_start, ForwardSettings, RobotSolution, SolverKind};
use d3g::runtime::{run_in_process, Execution, NetError, Traffic};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What `d3g bench processes` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProcessesMode {
    /// Learning iterations (forward + backward + update): DIR/processes-learn.*.
    Learn,
    /// One forward solve: DIR/processes.*.
    Solve,
}

/// Options of `d3g bench processes`.
#[derive(Debug, Args)]
pub struct ProcessesArgs {
    /// Learning iterations or one forward solve.
    #[arg(long, value_enum, default_value_t = ProcessesMode::Learn)]
    pub mode: ProcessesMode,
    /// Learning iterations (learn mode): the loss is evaluated this many times + 1.
    #[arg(long, default_value_t = 1)]
    pub iters: usize,
    /// Robot counts, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = robots_arg, default_value = "2,4,8,16")]
    pub robots: Vec<usize>,
    /// Horizon T (steps of 0.1 s).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub horizon: usize,
    /// Robot model (a built-in model name).
    #[arg(long, value_parser = model_arg, default_value = "unicycle")]
    pub model: String,
    /// The distributed forward solver.
    #[arg(long, value_parser = parse_with::<SolverKind>, default_value = "best-response")]
    pub solver: SolverKind,
    /// Per-link delays (ms) injected inside the transport, comma-separated (0: none).
    #[arg(long, value_delimiter = ',', default_value = "0,1,10")]
    pub delays_ms: Vec<f64>,
    /// Each robot process's `--timeout` (s).
    #[arg(long, value_parser = positive, default_value_t = 30.0)]
    pub timeout: f64,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// One row of `processes.csv`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ProcessesRow {
    /// Robots.
    pub robots: usize,
    /// `in-process` (threads) or `processes` (one zenoh process per robot).
    pub transport: String,
    /// Injected per-link delay (ms).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub delay_ms: f64,
    /// The team's outcome.
    pub status: String,
    /// Solver iterations.
    pub iterations: usize,
    /// Communication rounds (every robot runs the same).
    pub rounds: u64,
    /// Wall clock of the solve (s): in-process from start to the last agent's end; with
    /// processes, the slowest robot's time from its handshake to its end.
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub solve_s: f64,
    /// With processes: from the first spawn to the last exit (start-up, handshake, solve,
    /// files) (s).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub wall_s: f64,
    /// Solve wall clock per round (ms).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub per_round_ms: f64,
    /// Messages sent per robot (mean).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub messages_per_robot: f64,
    /// Payload bytes sent per robot (mean).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub bytes_per_robot: f64,
    /// Share of a robot's solve time spent waiting for messages (mean over robots).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub wait_share: f64,
    /// The slowest robot's time computing between rounds (s).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub compute_max_s: f64,
    /// Its step per round (ms): `compute_max_s / rounds`.
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub step_max_ms: f64,
    /// Whether every robot's unknowns are bit for bit those of the in-process run.
    pub identical: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    model: &'a str,
    horizon: usize,
    solver: &'static str,
    delay: &'static str,
    in_process_threads: usize,
    rows: &'a [ProcessesRow],
    total_seconds: f64,
    load_average_at_end: Option<[f64; 3]>,
}

/// Per-robot outcome: unknowns, traffic, (compute, waiting) seconds.
struct RobotRun {
    z: Vec<f64>,
    status: String,
    iterations: usize,
    traffic: Traffic,
    compute: f64,
    waiting: f64,
}

fn row_of(
    robots: usize,
    transport: &str,
    delay_ms: f64,
    runs: &[RobotRun],
    solve_s: f64,
    wall_s: f64,
    reference: Option<&[Vec<f64>]>,
) -> ProcessesRow {
    let m = runs.len().max(1) as f64;
    let rounds = runs.iter().map(|r| r.traffic.rounds).max().unwrap_or(0);
    let compute_max = runs.iter().map(|r| r.compute).fold(0.0, f64::max);
    let identical = match reference {
        Some(zs) => runs.iter().zip(zs).all(|(r, z)| {
            r.z.len() == z.len() && r.z.iter().zip(z).all(|(a, b)| a.to_bits() == b.to_bits())
        }),
        None => true,
    };
    ProcessesRow {
        robots,
        transport: transport.to_string(),
        delay_ms,
        status: runs.first().map_or(String::new(), |r| r.status.clone()),
        iterations: runs.first().map_or(0, |r| r.iterations),
        rounds,
        solve_s,
        wall_s,
        per_round_ms: 1e3 * solve_s / rounds.max(1) as f64,
        messages_per_robot: runs.iter().map(|r| r.traffic.messages as f64).sum::<f64>() / m,
        bytes_per_robot: runs.iter().map(|r| r.traffic.bytes as f64).sum::<f64>() / m,
        wait_share: runs
            .iter()
            .map(|r| r.waiting / (r.compute + r.waiting).max(1e-12))
            .sum::<f64>()
            / m,
        compute_max_s: compute_max,
        step_max_ms: 1e3 * compute_max / rounds.max(1) as f64,
        identical,
    }
}

/// Runs `d3g bench processes`.
pub fn processes(args: &ProcessesArgs) -> Result<()> {
    if !args.solver.is_distributed() {
        bail!(
            "--solver {}: only distributed solvers run as processes",
            args.solver
        );
    }
    if args.delays_ms.iter().any(|d| !(d.is_finite() && *d >= 0.0)) {
        bail!("--delays-ms: delays must be finite and at least 0");
    }
    if args.mode == ProcessesMode::Learn {
        return super::processes_learn::learn_processes(args);
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let settings = ForwardSettings::for_solver(args.solver);
    let solver_args = vec!["--solver".to_string(), args.solver.name().to_string()];
    let mut rows = Vec::new();
    for &m in &args.robots {
        let game = d3g_bench::game::grid_game(&args.model, m, args.horizon);
        let layout = game.layout();
        let z0 = cold_start(&game);
        // In-process: every robot an agent on a thread (at most `threads` compute at once).
        let t = Instant::now();
        let run = run_in_process(&game.graph, Execution::Threads(threads), |i, ep| {
            let r: RobotSolution = settings
                .active()
                .agent(&game, &layout, z0[i].clone(), ep)
                .expect("distributed")?;
            let (compute, waiting) = ep.times();
            Ok::<_, NetError>((r, compute, waiting))
        });
        let solve_s = t.elapsed().as_secs_f64();
        let mut runs = Vec::with_capacity(m);
        for (r, traffic) in run.results.into_iter().zip(run.traffic) {
            let (sol, compute, waiting) = r.map_err(|e| anyhow::anyhow!("{m} robots: {e}"))?;
            runs.push(RobotRun {
                z: sol.z,
                status: sol.status.name().to_string(),
                iterations: sol.iterations,
                traffic,
                compute,
                waiting,
            });
        }
        let reference: Vec<Vec<f64>> = runs.iter().map(|r| r.z.clone()).collect();
        let row = row_of(m, "in-process", 0.0, &runs, solve_s, solve_s, None);
        progress(&row);
        rows.push(row);
        let spec = format!("bench-grid:{}:{m}:{}", args.model, args.horizon);
        for &delay in &args.delays_ms {
            let env = if delay > 0.0 {
                vec![("D3G_TEST_DELAY_MS".to_string(), format!("{delay}"))]
            } else {
                Vec::new()
            };
            let team = run_team::<AgentRecord>(&Launch {
                spec: &spec,
                graph: &game.graph,
                args: solver_args.clone(),
                lead_args: Vec::new(),
                timeout: Duration::from_secs_f64(args.timeout),
                env,
                echo: false,
            })?;
            let mut runs = Vec::with_capacity(m);
            for r in &team.records {
                runs.push(RobotRun {
                    z: r.unknowns()?,
                    status: r.status.clone(),
                    iterations: r.iterations,
                    traffic: Traffic {
                        messages: r.net.traffic.messages,
                        bytes: r.net.traffic.bytes,
                        consensus_messages: r.net.traffic.consensus_messages,
                        rounds: r.net.traffic.rounds,
                    },
                    compute: r.net.compute_seconds,
                    waiting: r.net.waiting_seconds,
                });
            }
            let solve_s = team
                .records
                .iter()
                .map(|r| r.net.seconds)
                .fold(0.0, f64::max);
            let row = row_of(
                m,
                "processes",
                delay,
                &runs,
                solve_s,
                team.wall_seconds,
                Some(&reference),
            );
            progress(&row);
            rows.push(row);
        }
    }
    let total_seconds = start.elapsed().as_secs_f64();
    let report = Report {
        command: command_line(),
        machine: &machine,
        model: &args.model,
        horizon: args.horizon,
        solver: args.solver.name(),
        delay: DELAY,
        in_process_threads: threads,
        rows: &rows,
        total_seconds,
        load_average_at_end: load_average(),
    };
    let text = table(args, &machine, &rows, threads);
    write_outputs(&args.out, "processes", &rows, &report, &text, total_seconds)
}

/// How the benchmark delays messages.
pub(super) const DELAY: &str = "inside the transport: each arriving message is held the \
    delay before the robot sees it (D3G_TEST_DELAY_MS), i.e. a one-way latency per link";

/// Writes DIR/STEM.csv (the rows), .json (the report) and .txt (the table), and prints the
/// table.
pub(super) fn write_outputs<R: Serialize + Default, J: Serialize>(
    dir: &std::path::Path,
    stem: &str,
    rows: &[R],
    report: &J,
    text: &str,
    total_seconds: f64,
) -> Result<()> {
    write_rows(&dir.join(format!("{stem}.csv")), rows)?;
    write_json(&dir.join(format!("{stem}.json")), report)?;
    write_atomic(&dir.join(format!("{stem}.txt")), text.as_bytes())?;
    print!("{text}");
    println!(
        "wrote {stem}.csv, {stem}.json, {stem}.txt in {} (total {total_seconds:.0} s)",
        dir.display()
    );
    Ok(())
}

fn progress(r: &ProcessesRow) {
    eprintln!(
        "  {} robots, {}{}: {} rounds, {}",
        r.robots,
        r.transport,
        if r.transport == "processes" {
            format!(" (+{} ms per link)", r.delay_ms)
        } else {
            String::new()
        },
        r.rounds,
        human_time(r.solve_s)
    );
}

fn table(args: &ProcessesArgs, machine: &Machine, rows: &[ProcessesRow], threads: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "One {} solve of the {} grid game, T = {}: every robot a thread of one process ({} \
         compute at once) vs one `d3g agent` process per robot (zenoh, loopback TCP); delay = \
         per-link latency injected inside the transport.",
        args.solver, args.model, args.horizon, threads
    );
    let _ = writeln!(s, "machine: {}", machine.summary());
    let _ = writeln!(
        s,
        "{:>6}  {:<10} {:>6}  {:>7} {:>6}  {:>10} {:>10} {:>9}  {:>9} {:>9}  {:>6}  {:>9}  {:>5}",
        "robots",
        "transport",
        "delay",
        "status",
        "rounds",
        "solve",
        "wall",
        "per round",
        "msgs/rob",
        "KB/rob",
        "wait",
        "step max",
        "same"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:>6}  {:<10} {:>6}  {:>7} {:>6}  {:>10} {:>10} {:>9}  {:>9.0} {:>9.1}  {:>5.0}%  {:>9}  {:>5}",
            r.robots,
            r.transport,
            if r.transport == "processes" {
                format!("{} ms", r.delay_ms)
            } else {
                "-".into()
            },
            if r.status == "converged" { "conv." } else { &r.status },
            r.rounds,
            human_time(r.solve_s),
            human_time(r.wall_s),
            human_time(r.per_round_ms / 1e3),
            r.messages_per_robot,
            r.bytes_per_robot / 1e3,
            100.0 * r.wait_share,
            human_time(r.step_max_ms / 1e3),
            if r.identical { "yes" } else { "NO" }
        );
    }
    s
}
