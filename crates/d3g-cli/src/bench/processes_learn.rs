//! `d3g bench processes` (learning, the default mode): learning iterations of the grid
//! game with every robot's learner agent on a thread of this process, against one
//! `d3g agent --demos` OS process per robot talking zenoh over loopback TCP, with and
//! without a per-link delay injected inside the transport (`D3G_TEST_DELAY_MS`). The same
//! agents, settings and demonstration both ways; the learned parameters are compared bit
//! for bit.

use super::processes::{write_outputs, ProcessesArgs, DELAY};
use super::{command_line, human_time, load_average, Machine};
use crate::agent::LearnAgentRecord;
use crate::io::ensure_dir;
use crate::processes::{learn_args, run_team, Launch, Scratch};
use anyhow::{anyhow, Result};
use d3g::backward::BackwardKind;
use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, OptimizerKind};
use d3g::pipeline::LearnOptions;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::{Duration, Instant};

/// One row of `processes-learn.csv`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnProcessesRow {
    /// Robots.
    pub robots: usize,
    /// `in-process` (threads) or `processes` (one zenoh process per robot).
    pub transport: String,
    /// Injected per-link delay (ms).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub delay_ms: f64,
    /// Why learning stopped.
    pub stop: String,
    /// Loss evaluations (iteration 0, then one per learning iteration).
    pub evaluations: usize,
    /// Communication rounds of the whole loop (forward, backward, gathers).
    pub rounds: u64,
    /// The learning loop's wall clock (s): in-process from start to end; with processes the
    /// slowest robot's, from its handshake to its end.
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub loop_s: f64,
    /// Wall clock per evaluation (s): `loop_s / evaluations`.
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub per_iteration_s: f64,
    /// With processes: from the first spawn to the last exit (s).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub wall_s: f64,
    /// Loop wall clock per round (ms).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub per_round_ms: f64,
    /// Messages sent per robot per evaluation (mean over robots).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub messages_per_robot: f64,
    /// Payload bytes sent per robot per evaluation (mean).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub bytes_per_robot: f64,
    /// With processes: share of a robot's loop time spent waiting for messages (mean).
    #[serde(serialize_with = "d3g_bench::csv::num")]
    pub wait_share: f64,
    /// Whether every robot's learned parameters are bit for bit the in-process ones.
    pub identical: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    model: &'a str,
    horizon: usize,
    solver: &'static str,
    backward: &'static str,
    learning: &'static str,
    delay: &'static str,
    in_process_threads: usize,
    rows: &'a [LearnProcessesRow],
    total_seconds: f64,
    load_average_at_end: Option<[f64; 3]>,
}

const LEARNING: &str = "one demonstration (the equilibrium at the true parameters, noise \
    sigma = 0.01, seed 1); the learnable goal and formation weights start at 1.5 x their \
    true values; local gradient, gauss-newton, lr 0.5; the first forward solve is \
    warm-started from the demonstration";

/// The settings both drivers learn with.
fn settings(args: &ProcessesArgs, sc: &d3g::scenario::Scenario, threads: usize) -> LearnSettings {
    LearnOptions {
        grad: Some(GradientMode::Local),
        optimizer: Some(OptimizerKind::GaussNewton),
        iters: Some(args.iters),
        backward: BackwardKind::BlockJacobi,
        solver: Some(args.solver),
        threads: Some(threads),
        // Every requested iteration is timed: no stop for a converged run.
        param_tol: 0.0,
        loss_stall: 0.0,
        ..Default::default()
    }
    .settings(sc)
}

/// Runs the learning mode of `d3g bench processes`.
pub fn learn_processes(args: &ProcessesArgs) -> Result<()> {
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rows = Vec::new();
    for &m in &args.robots {
        let sc = d3g_bench::game::grid_scenario(&args.model, m, args.horizon);
        let game = &sc.game;
        let spec = DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise: 0.01,
            seed: 1,
        };
        let demos = generate(game, &spec, &ForwardSettings::default())
            .map_err(|e| anyhow!("{m} robots: demonstration: {e}"))?;
        let layout = game.layout();
        let warm: Vec<_> = demos.iter().map(|d| Some(d.warm_start(&layout))).collect();
        let s = settings(args, &sc, threads);
        let t = Instant::now();
        let lead =
            d3g::learn::agent::learn_in_process(game, &demos, &sc.init, &warm, &s, &mut |_| true)
                .map_err(|e| anyhow!("{m} robots: {e}"))?;
        let loop_s = t.elapsed().as_secs_f64();
        let h = &lead.result.history;
        let evaluations = h.len() + lead.rejected;
        let messages: u64 = h.iter().map(|r| r.messages).sum();
        let bytes: u64 = h.iter().map(|r| r.bytes).sum();
        let per_robot = |x: u64| x as f64 / (m * evaluations.max(1)) as f64;
        let reference = lead.result.params.clone();
        let row = LearnProcessesRow {
            robots: m,
            transport: "in-process".into(),
            delay_ms: 0.0,
            stop: format!("{:?}", lead.result.stop),
            evaluations,
            rounds: 0,
            loop_s,
            per_iteration_s: loop_s / evaluations.max(1) as f64,
            wall_s: loop_s,
            per_round_ms: f64::NAN,
            messages_per_robot: per_robot(messages),
            bytes_per_robot: per_robot(bytes),
            wait_share: f64::NAN,
            identical: true,
        };
        progress(&row);
        rows.push(row);
        let files = Scratch::new()?;
        let demo_file = files.path().join("demos.npz");
        crate::demo_io::write(&demo_file, &sc.name, game, &demos)?;
        let spec = format!("bench-grid:{}:{m}:{}", args.model, args.horizon);
        for &delay in &args.delays_ms {
            let env = if delay > 0.0 {
                vec![("D3G_TEST_DELAY_MS".to_string(), format!("{delay}"))]
            } else {
                Vec::new()
            };
            let team = run_team::<LearnAgentRecord>(&Launch {
                spec: &spec,
                graph: &game.graph,
                args: learn_args(&demo_file, &settings(args, &sc, 1)),
                lead_args: Vec::new(),
                timeout: Duration::from_secs_f64(args.timeout),
                env,
                echo: false,
            })?;
            let row = team_row(m, delay, &team.records, team.wall_seconds, &reference)?;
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
        backward: "block-jacobi",
        learning: LEARNING,
        delay: DELAY,
        in_process_threads: threads,
        rows: &rows,
        total_seconds,
        load_average_at_end: load_average(),
    };
    let text = table(args, &machine, &rows, threads);
    write_outputs(
        &args.out,
        "processes-learn",
        &rows,
        &report,
        &text,
        total_seconds,
    )
}

/// The row of one team of robot processes.
fn team_row(
    m: usize,
    delay_ms: f64,
    recs: &[LearnAgentRecord],
    wall_s: f64,
    reference: &[Vec<f64>],
) -> Result<LearnProcessesRow> {
    let first = recs.first().ok_or_else(|| anyhow!("no robots"))?;
    let evaluations = first.history.len() + first.rejected;
    let n = recs.len().max(1) as f64;
    let loop_s = recs.iter().map(|r| r.net.seconds).fold(0.0, f64::max);
    let rounds = recs.iter().map(|r| r.net.traffic.rounds).max().unwrap_or(0);
    let mut identical = true;
    for (r, want) in recs.iter().zip(reference) {
        for (p, w) in r.parameters.iter().zip(want) {
            identical &= p.value()?.to_bits() == w.to_bits();
        }
    }
    let per_eval = |x: f64| x / (n * evaluations.max(1) as f64);
    Ok(LearnProcessesRow {
        robots: m,
        transport: "processes".into(),
        delay_ms,
        stop: format!("{:?}", first.stop),
        evaluations,
        rounds,
        loop_s,
        per_iteration_s: loop_s / evaluations.max(1) as f64,
        wall_s,
        per_round_ms: 1e3 * loop_s / rounds.max(1) as f64,
        messages_per_robot: per_eval(recs.iter().map(|r| r.net.traffic.messages as f64).sum()),
        bytes_per_robot: per_eval(recs.iter().map(|r| r.net.traffic.bytes as f64).sum()),
        wait_share: recs
            .iter()
            .map(|r| r.net.waiting_percent() / 100.0)
            .sum::<f64>()
            / n,
        identical,
    })
}

fn progress(r: &LearnProcessesRow) {
    eprintln!(
        "  {} robots, {}{}: {} evaluations, {} per iteration",
        r.robots,
        r.transport,
        if r.transport == "processes" {
            format!(" (+{} ms per link)", r.delay_ms)
        } else {
            String::new()
        },
        r.evaluations,
        human_time(r.per_iteration_s)
    );
}

fn table(
    args: &ProcessesArgs,
    machine: &Machine,
    rows: &[LearnProcessesRow],
    threads: usize,
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Learning iterations of the {} grid game, T = {} ({} + block-jacobi, {}): every \
         robot's learner a thread of one process ({} compute at once) vs one `d3g agent` \
         process per robot (zenoh, loopback TCP); delay = per-link latency injected inside \
         the transport; per iteration = loop / evaluations.",
        args.model, args.horizon, args.solver, LEARNING, threads
    );
    let _ = writeln!(s, "machine: {}", machine.summary());
    let _ = writeln!(
        s,
        "{:>6}  {:<10} {:>6}  {:>5} {:>7}  {:>10} {:>10} {:>10} {:>9}  {:>9} {:>9}  {:>5}  {:>5}",
        "robots",
        "transport",
        "delay",
        "evals",
        "rounds",
        "loop",
        "per iter",
        "wall",
        "per round",
        "msgs/rob",
        "KB/rob",
        "wait",
        "same"
    );
    for r in rows {
        let procs = r.transport == "processes";
        let _ = writeln!(
            s,
            "{:>6}  {:<10} {:>6}  {:>5} {:>7}  {:>10} {:>10} {:>10} {:>9}  {:>9.0} {:>9.1}  {:>5}  {:>5}",
            r.robots,
            r.transport,
            if procs { format!("{} ms", r.delay_ms) } else { "-".into() },
            r.evaluations,
            if procs { r.rounds.to_string() } else { "-".into() },
            human_time(r.loop_s),
            human_time(r.per_iteration_s),
            human_time(r.wall_s),
            if procs { human_time(r.per_round_ms / 1e3) } else { "-".into() },
            r.messages_per_robot,
            r.bytes_per_robot / 1e3,
            if procs { format!("{:.0}%", 100.0 * r.wait_share) } else { "-".into() },
            if r.identical { "yes" } else { "NO" }
        );
    }
    s
}
