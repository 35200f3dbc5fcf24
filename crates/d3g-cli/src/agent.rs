//! `d3g agent`: one robot of a distributed solve as its own process, talking zenoh to its
//! graph neighbours (crate `d3g-zenoh`). It reads the scenario, computes only its own part
//! and writes only its own results: `agent.json` (its status, rounds, traffic, dropped
//! messages, times and its unknowns) and `trajectory.csv` (its own rows). When a neighbour
//! is lost (or cannot be reached at start-up) it exits with [`NETWORK_FAILURE`], writes no
//! result files and leaves `failure.json` saying which robot was lost in which round.

use crate::io::{write_csv, write_json};
use crate::learn_cmd::{BackwardArg, GradArg, OptimizerArg};
use crate::load::load;
use crate::outdir::{input, scenario_input, OutputDir};
use crate::output::{trajectory_table, Trajectory};
use crate::solve::{positive_finite, SolverOptions};
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use d3g::forward::{check_control_convexity, cold_start, ForwardSettings, RobotSolution, Status};
use d3g::runtime::{Dropped, Endpoint, NetError, Place, Traffic};
use d3g::Game;
use d3g_zenoh::{LinkConfig, TestHooks, ZenohLink};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Exit code of `d3g agent` (and of a launcher) when a robot was lost or unreachable.
pub const NETWORK_FAILURE: u8 = 3;

/// Options of `d3g agent`.
#[derive(Debug, Args)]
pub struct AgentArgs {
    /// Built-in scenario name or path to a scenario TOML file (every robot reads the
    /// same one).
    pub scenario: String,
    /// This robot's index in the scenario.
    #[arg(long, value_name = "I")]
    pub robot: usize,
    /// The zenoh endpoint this robot listens on, e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: String,
    /// A graph neighbour and where it listens, e.g. `--peer 1=tcp/192.168.1.12:7447`;
    /// one per neighbour (exactly the scenario graph's neighbours of this robot).
    #[arg(long = "peer", value_name = "J=ENDPOINT", value_parser = parse_peer)]
    pub peers: Vec<(usize, String)>,
    /// Seconds to wait for a neighbour's message (and for the start-up handshake) before
    /// declaring it lost.
    #[arg(long, value_name = "SECONDS", value_parser = positive_finite, default_value_t = 5.0)]
    pub timeout: f64,
    /// Names the run; robots of other runs on the same network are not heard.
    #[arg(long, value_name = "ID", default_value = "d3g", value_parser = parse_run_id)]
    pub run_id: String,
    /// The forward solver (a distributed one) and its settings; every robot must be given
    /// the same.
    #[command(flatten)]
    pub solver: SolverOptions,
    /// Output directory (this robot's files only).
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: PathBuf,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    pub force: bool,
    /// Learn instead of solving: this robot's part of the learning loop, from its own rows
    /// of the demonstrations in FILE (.csv, .json, .npy, .npz; the other robots' rows are
    /// not used), starting from the scenario's `init` values.
    #[arg(long, value_name = "FILE")]
    pub demos: Option<PathBuf>,
    /// Learning options (with --demos; every robot must get the same).
    #[command(flatten)]
    pub learning: AgentLearnOpts,
}

/// `d3g agent --demos`'s learning options (those of `d3g learn`; the forward solver is
/// `--solver`, the backward one must be distributed).
#[derive(Debug, Clone, Args)]
pub struct AgentLearnOpts {
    /// Gradient each robot descends [default: the scenario's learning.grad, else local].
    #[arg(long, value_enum)]
    pub grad: Option<GradArg>,
    /// Update rule [default: learning.optimizer, else gauss-newton (adam with --grad full)].
    #[arg(long, value_enum)]
    pub optimizer: Option<OptimizerArg>,
    /// Learning rate η [default: the scenario's learning.lr].
    #[arg(long, value_name = "ETA", value_parser = positive_finite)]
    pub lr: Option<f64>,
    /// Learning iterations [default: learning.iters].
    #[arg(long, value_name = "K")]
    pub iters: Option<usize>,
    /// Backward (diff-KKT) solver: block-jacobi, network-flow or network-flow-plain.
    #[arg(long, value_enum, default_value_t = BackwardArg::BlockJacobi)]
    pub backward: BackwardArg,
    /// Stop when the total loss is at most this.
    #[arg(long, value_name = "X", default_value_t = 0.0)]
    pub loss_tol: f64,
    /// Stop when no parameter moves by more than this (relative to max(1, |θ|)).
    #[arg(long, value_name = "X", default_value_t = d3g::learn::DEFAULT_PARAM_TOL)]
    pub param_tol: f64,
    /// Stop when the total loss fell by at most this fraction of itself over the last 10
    /// steps.
    #[arg(long, value_name = "X", default_value_t = d3g::learn::DEFAULT_LOSS_STALL)]
    pub loss_stall: f64,
    /// Step rule: safe or plain [default: learning.step_rule, else safe].
    #[arg(long, value_name = "RULE")]
    pub step_rule: Option<d3g::learn::StepRule>,
    /// Round limit of every iterative backward solve while learning [default: as `d3g
    /// learn`].
    #[arg(long, value_name = "N", value_parser = crate::solve::at_least_one)]
    pub max_rounds: Option<usize>,
    /// Print the team's loss every 10 iterations on stderr.
    #[arg(long)]
    pub progress: bool,
    /// What the demonstrations observe (an inline TOML table, as `d3g learn --observe`).
    #[arg(long, value_name = "TOML")]
    pub observe: Option<String>,
    /// Initial-state components learned per demonstration (as `d3g learn --unknown-x0`).
    #[arg(long, value_name = "NAMES")]
    pub unknown_x0: Option<String>,
}

/// One parameter of the robot as `agent.json` (learn mode) records it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnedParam {
    /// Name, e.g. `goal.weight`.
    pub name: String,
    /// Whether learning could change it.
    pub learnable: bool,
    /// Initial value.
    pub init: f64,
    /// Learned value.
    pub learned: f64,
    /// The learned value bit for bit (`f64::to_bits`, hex).
    pub learned_bits: String,
}

/// What `agent.json` holds in learn mode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnAgentRecord {
    /// Scenario name.
    pub scenario: String,
    /// This robot.
    pub robot: usize,
    /// Its neighbours.
    pub neighbours: Vec<usize>,
    /// `learn`.
    pub mode: String,
    /// Forward and backward solvers.
    pub solvers: [String; 2],
    /// Its parameters: initial and learned.
    pub parameters: Vec<LearnedParam>,
    /// Why learning stopped.
    pub stop: d3g::learn::StopReason,
    /// Learning iterations run.
    pub iterations: usize,
    /// Evaluations the team rejected (failed steps taken back).
    pub rejected: usize,
    /// Why each of them was rejected (the step rule's test), in order.
    #[serde(default)]
    pub rejections: Vec<d3g::learn::Rejection>,
    /// The team's record per iteration as this robot received it (every robot's loss and
    /// parameters, from the gathers).
    pub history: Vec<d3g::learn::IterationRecord>,
    /// Its traffic and times (from the end of the handshake to the end of learning).
    #[serde(flatten)]
    pub net: NetStats,
    /// Its learned initial state per demonstration (`--unknown-x0`; absent if none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub initial_states: Vec<Vec<f64>>,
}

impl LearnedParam {
    /// The learned value exactly as the robot held it.
    pub fn value(&self) -> Result<f64> {
        u64::from_str_radix(&self.learned_bits, 16)
            .map(f64::from_bits)
            .map_err(|e| anyhow!("parameter {}: learned_bits: {e}", self.name))
    }
}

fn parse_peer(s: &str) -> Result<(usize, String), String> {
    let (j, e) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected J=ENDPOINT, e.g. 1=tcp/127.0.0.1:7448"))?;
    let j = j
        .trim()
        .parse::<usize>()
        .map_err(|_| format!("`{s}`: `{j}` is not a robot index"))?;
    if e.trim().is_empty() {
        return Err(format!("`{s}`: no endpoint"));
    }
    Ok((j, e.trim().to_string()))
}

fn parse_run_id(s: &str) -> Result<String, String> {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        Ok(s.to_string())
    } else {
        Err("letters, digits, `-` and `_` only".into())
    }
}

/// What `agent.json` holds: one robot's outcome, traffic and unknowns.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentRecord {
    /// Scenario name.
    pub scenario: String,
    /// Where the scenario came from.
    pub origin: String,
    /// This robot.
    pub robot: usize,
    /// Its neighbours.
    pub neighbours: Vec<usize>,
    /// Solver name.
    pub solver: String,
    /// The team's outcome as this robot reached it (`converged`, `max_iterations`, …).
    pub status: String,
    /// Rounds of the solver's main loop.
    pub iterations: usize,
    /// Its traffic and times.
    #[serde(flatten)]
    pub net: NetStats,
    /// Neighbours that did not say bye before this robot closed its session.
    pub missing_byes: Vec<usize>,
    /// The robot's unknowns `z_i` (for reading by humans).
    pub z: Vec<f64>,
    /// The same, bit for bit: 16 hex digits (`f64::to_bits`) per value.
    pub z_bits: String,
}

/// What one robot sent, dropped and how it spent its time (in both kinds of `agent.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NetStats {
    /// What this robot sent: messages, payload bytes, consensus messages, rounds.
    pub traffic: Sent,
    /// Messages this robot's endpoint dropped: stale, duplicate, refused.
    pub dropped: DroppedRecord,
    /// Seconds from the end of the handshake to the end of the solve (or of learning).
    pub seconds: f64,
    /// Of which computing (between rounds).
    pub compute_seconds: f64,
    /// Of which waiting for neighbours' messages.
    pub waiting_seconds: f64,
    /// Seconds the start-up handshake took.
    pub handshake_seconds: f64,
}

impl NetStats {
    fn of(ep: &Endpoint, seconds: f64, handshake_seconds: f64) -> Self {
        let (compute_seconds, waiting_seconds) = ep.times();
        NetStats {
            traffic: Sent::from(ep.traffic()),
            dropped: DroppedRecord::from(ep.dropped()),
            seconds,
            compute_seconds,
            waiting_seconds,
            handshake_seconds,
        }
    }

    /// Share of the busy time spent waiting, in per cent.
    pub fn waiting_percent(&self) -> f64 {
        100.0 * self.waiting_seconds / (self.compute_seconds + self.waiting_seconds).max(1e-12)
    }
}

/// What one robot sent (its [`Traffic`]).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Sent {
    /// Point-to-point messages.
    pub messages: u64,
    /// Payload bytes (8 per number).
    pub bytes: u64,
    /// Of which max-consensus and gather messages.
    pub consensus_messages: u64,
    /// Rounds.
    pub rounds: u64,
}

impl From<&Traffic> for Sent {
    fn from(t: &Traffic) -> Self {
        Sent {
            messages: t.messages,
            bytes: t.bytes,
            consensus_messages: t.consensus_messages,
            rounds: t.rounds,
        }
    }
}

/// Messages one robot's endpoint dropped (its [`Dropped`]).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct DroppedRecord {
    /// From an earlier round.
    pub stale: u64,
    /// A second copy for the same round.
    pub duplicate: u64,
    /// From a robot that is not a neighbour (or addressed to another robot).
    pub refused: u64,
}

impl From<&Dropped> for DroppedRecord {
    fn from(d: &Dropped) -> Self {
        DroppedRecord {
            stale: d.stale,
            duplicate: d.duplicate,
            refused: d.refused,
        }
    }
}

/// A status back from its name.
pub fn status_named(name: &str) -> Result<Status> {
    Status::named(name).ok_or_else(|| anyhow!("unknown status `{name}`"))
}

impl AgentRecord {
    /// `z_i` exactly as the robot held it.
    pub fn unknowns(&self) -> Result<Vec<f64>> {
        let s = &self.z_bits;
        if !s.len().is_multiple_of(16) {
            bail!("robot {}: z_bits has {} digits", self.robot, s.len());
        }
        (0..s.len() / 16)
            .map(|k| {
                u64::from_str_radix(&s[16 * k..16 * k + 16], 16)
                    .map(f64::from_bits)
                    .map_err(|e| anyhow!("robot {}: z_bits: {e}", self.robot))
            })
            .collect()
    }
}

fn bits(z: &[f64]) -> String {
    z.iter().map(|v| format!("{:016x}", v.to_bits())).collect()
}

/// What `failure.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FailureRecord {
    /// This robot.
    pub robot: usize,
    /// What went wrong, in words.
    pub error: String,
    /// The robot that was lost (or could not be reached), when the error names one.
    pub lost: Option<usize>,
    /// The round in which it was lost.
    pub round: Option<u64>,
    /// The rounds this robot completed.
    pub rounds_completed: u64,
}

/// A scenario as an agent reads it: a built-in, a file, or (for `d3g bench processes`)
/// `bench-grid:MODEL:ROBOTS:HORIZON`, the benchmark grid game.
pub struct AgentScenario {
    /// Name.
    pub name: String,
    /// Origin.
    pub origin: String,
    /// The game.
    pub game: Game,
}

/// Reads `spec` (see [`AgentScenario`]).
pub fn agent_scenario(spec: &str) -> Result<AgentScenario> {
    let (sc, origin) = full_scenario(spec)?;
    Ok(AgentScenario {
        name: sc.name,
        origin,
        game: sc.game,
    })
}

/// The scenario `spec` names, with its origin: a built-in name, a file, or
/// `bench-grid:MODEL:ROBOTS:HORIZON` (the benchmarks' grid game, learnable weights starting
/// at 1.5 × their true values).
fn full_scenario(spec: &str) -> Result<(d3g::scenario::Scenario, String)> {
    if let Some(rest) = spec.strip_prefix("bench-grid:") {
        let parts: Vec<&str> = rest.split(':').collect();
        let [model, m, t] = parts[..] else {
            bail!("`{spec}`: expected bench-grid:MODEL:ROBOTS:HORIZON");
        };
        if !d3g::model::BUILTIN_MODELS.contains(&model) {
            bail!("`{spec}`: unknown model `{model}`");
        }
        let m: usize = m.parse().context("robots")?;
        let t: usize = t.parse().context("horizon")?;
        if m < 2 || t == 0 {
            bail!("`{spec}`: needs at least 2 robots and a horizon of at least 1");
        }
        return Ok((
            d3g_bench::game::grid_scenario(model, m, t),
            spec.to_string(),
        ));
    }
    let loaded = load(spec)?;
    Ok((loaded.scenario, loaded.origin))
}

/// Robot i's place in the team, from the scenario's graph.
pub fn place(game: &Game, i: usize) -> Place {
    Place {
        robot: i,
        neighbours: game.graph.neighbours(i).to_vec(),
        robots: game.graph.len(),
        diameter: game.graph.diameter(),
    }
}

/// Refuses settings that cannot run as one process per robot.
pub fn check_distributed(settings: &ForwardSettings) -> Result<()> {
    if !settings.solver.is_distributed() {
        bail!(
            "solver `{}` is centralised and cannot run one process per robot; use \
             --solver best-response or gradient-play",
            settings.solver
        );
    }
    settings.validate().map_err(|e| anyhow!("{e}"))
}

/// A robot's network failure, as `d3g agent` reports it (exit [`NETWORK_FAILURE`]).
#[derive(Debug)]
pub struct NetFailure(pub String);

impl std::fmt::Display for NetFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NetFailure {}

/// Runs `d3g agent`.
pub fn run(args: &AgentArgs) -> Result<()> {
    let sc = agent_scenario(&args.scenario)?;
    let game = &sc.game;
    game.validate().map_err(|e| anyhow!("{}: {e}", sc.origin))?;
    let m = game.robots.len();
    let i = args.robot;
    if i >= m {
        bail!("--robot {i}: the scenario has {m} robots (0..{})", m - 1);
    }
    let settings = args.solver.settings();
    check_distributed(&settings)?;
    let learning = match &args.demos {
        Some(path) => Some(learn_setup(args, path, i)?),
        None => None,
    };
    if learning.is_some() {
        // Ctrl-C ends learning after the iteration, agreed by the team (the stop flag goes
        // through the loop's max-consensus), as in process.
        crate::outdir::catch_ctrl_c();
    }
    let place = place(game, i);
    let mut given: Vec<usize> = args.peers.iter().map(|p| p.0).collect();
    given.sort_unstable();
    if let Some(w) = given.windows(2).find(|w| w[0] == w[1]) {
        bail!("--peer {} given twice", w[0]);
    }
    if given != place.neighbours {
        bail!(
            "robot {i}'s graph neighbours are {:?}, but --peer was given for {:?}: give \
             exactly one --peer J=ENDPOINT per neighbour",
            place.neighbours,
            given
        );
    }
    let hooks = TestHooks::from_env(i).map_err(|e| anyhow!(e))?;
    let timeout = Duration::from_secs_f64(args.timeout);
    let layout = game.layout();
    let z0 = cold_start(game);
    check_control_convexity(game, &z0).map_err(|e| anyhow!("{}: {e}", sc.origin))?;
    let zi = z0.into_iter().nth(i).expect("robot in range");
    let inputs: Vec<_> = scenario_input(&args.scenario)
        .into_iter()
        .chain(
            args.demos
                .as_deref()
                .map(|d| input(d, "demonstration file")),
        )
        .collect();
    let out = OutputDir::begin(&args.out, &inputs, args.force)?;

    let t0 = Instant::now();
    let cfg = LinkConfig {
        robot: i,
        listen: args.listen.clone(),
        peers: args.peers.clone(),
        run_id: args.run_id.clone(),
        timeout,
        hooks,
    };
    let (link, closer) = match ZenohLink::open(&cfg) {
        Ok(v) => v,
        Err(e) => return fail(out, i, &e, 0),
    };
    let handshake = t0.elapsed().as_secs_f64();
    eprintln!(
        "robot {i}: connected to {} ({:.0} ms); running {}",
        list(&place.neighbours),
        handshake * 1e3,
        settings.solver
    );
    let mut ep = Endpoint::new(place.clone(), Box::new(link), timeout);
    if let Some(l) = learning {
        return learn_run(l, &sc, game, place, ep, closer, out, handshake, timeout);
    }
    let t1 = Instant::now();
    let result: Result<RobotSolution, NetError> = settings
        .active()
        .agent(game, &layout, zi, &mut ep)
        .expect("a distributed solver has an agent");
    let net = NetStats::of(&ep, t1.elapsed().as_secs_f64(), handshake);
    let rounds = ep.round();
    drop(ep);
    let sol = match result {
        Ok(sol) => sol,
        Err(e) => {
            // Let the abort reach the neighbours that are still there.
            let lost = e.lost().map(|l| l.0);
            let _ = closer.close(Instant::now() + timeout.min(Duration::from_secs(1)), lost);
            return fail(out, i, &e, rounds);
        }
    };
    let missing_byes = closer.close(Instant::now() + timeout, None);

    let record = AgentRecord {
        scenario: sc.name.clone(),
        origin: sc.origin.clone(),
        robot: i,
        neighbours: place.neighbours.clone(),
        solver: settings.solver.name().to_string(),
        status: sol.status.name().to_string(),
        iterations: sol.iterations,
        net,
        missing_byes,
        z: sol.z.clone(),
        z_bits: bits(&sol.z),
    };
    let mut trajs = vec![
        Trajectory {
            states: Vec::new(),
            controls: Vec::new(),
        };
        m
    ];
    trajs[i] = Trajectory::from_unknowns(game, &layout, i, &sol.z);
    let (header, rows) = trajectory_table(game, &trajs);
    write_json(&out.path().join("agent.json"), &record)?;
    write_csv(&out.path().join("trajectory.csv"), &header, &rows)?;
    let target = out.target().to_path_buf();
    out.commit()?;
    println!(
        "robot {i}: {} ({} rounds of {}), {} messages, {} bytes sent; dropped {} stale, {} \
         duplicate, {} refused; {:.3} s ({:.0} % waiting); wrote agent.json, trajectory.csv \
         in {}",
        sol.status,
        record.iterations,
        record.solver,
        record.net.traffic.messages,
        record.net.traffic.bytes,
        record.net.dropped.stale,
        record.net.dropped.duplicate,
        record.net.dropped.refused,
        record.net.seconds,
        record.net.waiting_percent(),
        target.display()
    );
    Ok(())
}

fn list(v: &[usize]) -> String {
    v.iter()
        .map(|j| j.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Replaces the output folder by a lone `failure.json` and returns the error.
fn fail(out: OutputDir, robot: usize, e: &NetError, rounds: u64) -> Result<()> {
    let (lost, round) = match e {
        NetError::Unreachable { robot, .. } => (Some(*robot), None),
        other => match other.lost() {
            Some((r, q)) => (Some(r), Some(q)),
            None => (None, None),
        },
    };
    let report = FailureRecord {
        robot,
        error: e.to_string(),
        lost,
        round,
        rounds_completed: rounds.saturating_sub(1),
    };
    write_json(&out.path().join("failure.json"), &report)?;
    out.commit()?;
    Err(NetFailure(format!("robot {robot}: {e}")).into())
}

/// What a learning robot needs, read and checked before any networking.
pub struct LearnSetup {
    settings: d3g::learn::LearnSettings,
    demos: Vec<Trajectory>,
    warm: Vec<Option<Vec<f64>>>,
    init: Vec<f64>,
    progress: bool,
}

fn learn_setup(args: &AgentArgs, path: &std::path::Path, i: usize) -> Result<LearnSetup> {
    let (mut sc, origin) = full_scenario(&args.scenario)?;
    let l = &args.learning;
    if let Some(text) = &l.observe {
        sc.learning.observe = d3g::scenario::parse_observation(text, "--observe", &sc.game)?;
    }
    if let Some(text) = &l.unknown_x0 {
        sc.learning.unknown_x0 = d3g::scenario::parse_unknown_x0(text, "--unknown-x0", &sc.game)?;
    }
    let sc = &sc;
    d3g::pipeline::preflight(sc).map_err(|e| anyhow!("{origin}: {e}"))?;
    let options = d3g::pipeline::LearnOptions {
        grad: l.grad.map(Into::into),
        optimizer: l.optimizer.map(Into::into),
        lr: l.lr,
        iters: l.iters,
        backward: l.backward.into(),
        solver: Some(args.solver.solver.into()),
        loss_tol: l.loss_tol,
        param_tol: l.param_tol,
        loss_stall: l.loss_stall,
        step_rule: l.step_rule,
        threads: Some(1),
        // `--max-iters` limits every forward solve while learning, as in `d3g learn`.
        max_iters: args.solver.max_iters,
        max_rounds: l.max_rounds,
    };
    // The forward settings of `d3g learn` with this solver (`--max-iters`, `--tol` and
    // `--sweep` are for solving only).
    let settings = options.settings(sc);
    if !d3g::pipeline::learning::runs_as_agents(&settings) {
        bail!(
            "--backward {}: a robot process needs a distributed backward solver \
             (block-jacobi, network-flow, network-flow-plain)",
            settings.backward.solver
        );
    }
    let game = &sc.game;
    let all = crate::demo_io::read(path, game)?;
    let layout = game.layout();
    // Only this robot's rows (and its own warm start) are kept.
    let warm = all
        .iter()
        .map(|d| d.warm_start(&layout).into_iter().nth(i))
        .collect();
    let demos: Vec<Trajectory> = all.into_iter().map(|d| d.robots[i].clone()).collect();
    let init = sc.init[i].clone();
    Ok(LearnSetup {
        settings,
        demos,
        warm,
        init,
        progress: l.progress,
    })
}

#[allow(clippy::too_many_arguments)]
fn learn_run(
    l: LearnSetup,
    sc: &AgentScenario,
    game: &Game,
    place: Place,
    mut ep: Endpoint,
    closer: d3g_zenoh::Closer,
    out: OutputDir,
    handshake: f64,
    timeout: Duration,
) -> Result<()> {
    let i = place.robot;
    let task = d3g::learn::agent::RobotTask {
        game,
        demos: l.demos,
        init: l.init.clone(),
        warm: l.warm,
    };
    d3g::learn::agent::check_task(&task, i).map_err(|e| anyhow!("{}: {e}", sc.origin))?;
    let t1 = Instant::now();
    let iters = l.settings.max_iters;
    let mut progress = |r: &d3g::learn::IterationRecord| {
        if l.progress && (r.iter.is_multiple_of(10) || r.iter == iters) {
            eprintln!(
                "learning: iteration {:>5}/{iters}  loss {:.4e}  {:.1} it/s",
                r.iter,
                r.total,
                r.iter as f64 / t1.elapsed().as_secs_f64().max(1e-9)
            );
        }
        !crate::outdir::interrupted()
    };
    let result = d3g::learn::agent::learn_agent(task, &l.settings, &mut ep, &mut progress);
    let net = NetStats::of(&ep, t1.elapsed().as_secs_f64(), handshake);
    let rounds = ep.round();
    drop(ep);
    let learned = match result {
        Ok(r) => r,
        Err(e) => {
            let lost = e.lost().map(|l| l.0);
            let _ = closer.close(Instant::now() + timeout.min(Duration::from_secs(1)), lost);
            return fail(out, i, &e, rounds);
        }
    };
    let missing = closer.close(Instant::now() + timeout, None);
    let parameters = game.robots[i]
        .params
        .iter()
        .enumerate()
        .map(|(k, p)| LearnedParam {
            name: p.name.clone(),
            learnable: p.learnable,
            init: l.init.get(k).copied().unwrap_or(p.value),
            learned: learned.params[k],
            learned_bits: bits(&learned.params[k..k + 1]),
        })
        .collect();
    let record = LearnAgentRecord {
        scenario: sc.name.clone(),
        robot: i,
        neighbours: place.neighbours.clone(),
        mode: "learn".into(),
        solvers: [
            l.settings.forward.solver.name().to_string(),
            l.settings.backward.solver.to_string(),
        ],
        parameters,
        stop: learned.result.stop,
        iterations: learned.result.history.len().saturating_sub(1),
        rejected: learned.rejected,
        rejections: learned.result.rejections,
        history: learned.result.history,
        net,
        initial_states: learned.initial_states,
    };
    write_json(&out.path().join("agent.json"), &record)?;
    let target = out.target().to_path_buf();
    out.commit()?;
    println!(
        "robot {i}: learned in {} iterations ({:?}), {} messages sent, {:.3} s ({:.0} % \
         waiting){}; wrote agent.json in {}",
        record.iterations,
        learned.result.stop,
        record.net.traffic.messages,
        record.net.seconds,
        record.net.waiting_percent(),
        if missing.is_empty() {
            String::new()
        } else {
            format!("; no bye from {missing:?}")
        },
        target.display()
    );
    Ok(())
}
