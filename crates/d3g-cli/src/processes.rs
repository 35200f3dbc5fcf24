//! `--transport zenoh`: one `d3g agent` child process per robot on this machine (loopback
//! TCP on free ports), polled with deadlines; gathers what every robot wrote. A child that
//! fails (killed, lost a neighbour, unreachable) ends the run: the launcher waits at most
//! the timeout (plus a grace) for the others to stop on their own, kills what is left,
//! and reports which robot was lost in which round.

use crate::agent::{AgentRecord, FailureRecord, LearnAgentRecord, NetFailure, NetStats};
use crate::load::Loaded;
use crate::solve::SolverOptions;
use anyhow::{anyhow, bail, Context, Result};
use d3g::forward::{ForwardSettings, Solution, Status};
use d3g::graph::Graph;
use d3g::kkt::{Kkt, Order};
use d3g::runtime::Traffic;
use d3g::Game;
use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How a team of processes is started.
pub struct Launch<'a> {
    /// The scenario argument every child reads.
    pub spec: &'a str,
    /// The team's graph.
    pub graph: &'a Graph,
    /// Further arguments of every child (solver options).
    pub args: Vec<String>,
    /// Further arguments of robot 0 only (e.g. `--progress`).
    pub lead_args: Vec<String>,
    /// Each child's `--timeout`.
    pub timeout: Duration,
    /// Environment variables set in every child (test and benchmark hooks).
    pub env: Vec<(String, String)>,
    /// Copy the children's standard error lines to ours, prefixed with `[robot i]`.
    pub echo: bool,
}

/// What a successful team run gives back.
pub struct TeamOutput<R> {
    /// Every robot's `agent.json`, by robot.
    pub records: Vec<R>,
    /// Seconds from the first spawn to the last exit.
    pub wall_seconds: f64,
}

/// Free loopback TCP ports, one per robot (all held open while choosing, so distinct).
pub fn free_ports(n: usize) -> Result<Vec<u16>> {
    let listeners: Vec<TcpListener> = (0..n)
        .map(|_| TcpListener::bind("127.0.0.1:0"))
        .collect::<std::io::Result<_>>()
        .context("cannot find free loopback ports")?;
    listeners
        .iter()
        .map(|l| Ok(l.local_addr()?.port()))
        .collect::<std::io::Result<_>>()
        .context("cannot read a port")
}

/// A folder for the children's files, removed when dropped.
pub struct Scratch(PathBuf);

impl Scratch {
    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// A new empty folder under the system's temporary folder.
    pub fn new() -> Result<Scratch> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let p = std::env::temp_dir().join(format!("d3g-team-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p)
            .with_context(|| format!("cannot create folder `{}`", p.display()))?;
        Ok(Scratch(p))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

struct Robot {
    child: Child,
    exit: Option<ExitStatus>,
    out: PathBuf,
    echo: Option<std::thread::JoinHandle<Vec<String>>>,
}

/// Kills every child still running when dropped (an error anywhere leaves no orphans).
struct Team(Vec<Robot>);

impl Drop for Team {
    fn drop(&mut self) {
        for r in &mut self.0 {
            if r.exit.is_none() {
                let _ = r.child.kill();
                let _ = r.child.wait();
            }
        }
    }
}

/// Extra time, past the children's own timeout, that the launcher gives the others to stop
/// by themselves after one failed.
const GRACE: Duration = Duration::from_secs(3);

/// Starts one `d3g agent` per robot, waits (polling, with deadlines) until all have exited,
/// and returns their records; on a failure, an error naming the lost robot and round.
pub fn run_team<R: serde::de::DeserializeOwned>(l: &Launch) -> Result<TeamOutput<R>> {
    let m = l.graph.len();
    let exe = std::env::current_exe().context("cannot find the d3g executable")?;
    let ports = free_ports(m)?;
    let endpoint = |i: usize| format!("tcp/127.0.0.1:{}", ports[i]);
    let scratch = Scratch::new()?;
    let run_id = format!(
        "p{}x{}",
        std::process::id(),
        scratch.0.file_name().map_or(0, |n| n.len())
    );
    let start = Instant::now();
    let mut team = Team(Vec::with_capacity(m));
    for i in 0..m {
        let out = scratch.0.join(format!("robot-{i}"));
        let mut cmd = Command::new(&exe);
        cmd.arg("agent")
            .arg(l.spec)
            .args(["--robot", &i.to_string(), "--listen", &endpoint(i)]);
        for &j in l.graph.neighbours(i) {
            cmd.arg("--peer").arg(format!("{j}={}", endpoint(j)));
        }
        cmd.args(["--timeout", &format!("{}", l.timeout.as_secs_f64())])
            .args(["--run-id", &run_id])
            .arg("--out")
            .arg(&out)
            .args(&l.args)
            .args(if i == 0 { &l.lead_args[..] } else { &[] })
            .envs(l.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        die_with_launcher(&mut cmd);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start robot {i}'s process"))?;
        if l.echo {
            eprintln!(
                "[robot {i}] pid {} listening on {}",
                child.id(),
                endpoint(i)
            );
        }
        let stderr = child.stderr.take().expect("piped");
        let echo = l.echo;
        let lines = std::thread::spawn(move || {
            let mut kept = Vec::new();
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if echo {
                    eprintln!("[robot {i}] {line}");
                }
                kept.push(line);
            }
            kept
        });
        team.0.push(Robot {
            child,
            exit: None,
            out,
            echo: Some(lines),
        });
    }
    // Poll until everyone has exited; after a failure give the others timeout + grace.
    let mut failed_at: Option<Instant> = None;
    let mut forwarded = false;
    loop {
        if !forwarded && crate::outdir::interrupted() {
            // A Ctrl-C that reached only the launcher: pass it on (learning robots then
            // stop together after the iteration).
            forwarded = true;
            interrupt_all(&team);
        }
        for r in team.0.iter_mut().filter(|r| r.exit.is_none()) {
            if let Some(s) = r
                .child
                .try_wait()
                .context("cannot poll a robot's process")?
            {
                r.exit = Some(s);
                if !s.success() && failed_at.is_none() {
                    failed_at = Some(Instant::now());
                }
            }
        }
        if team.0.iter().all(|r| r.exit.is_some()) {
            break;
        }
        if failed_at.is_some_and(|t| t.elapsed() > l.timeout + GRACE) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let wall_seconds = start.elapsed().as_secs_f64();
    let stragglers: Vec<usize> = (0..m).filter(|&i| team.0[i].exit.is_none()).collect();
    for &i in &stragglers {
        let r = &mut team.0[i];
        let _ = r.child.kill();
        r.exit = r.child.wait().ok();
    }
    let stderr: Vec<Vec<String>> = team
        .0
        .iter_mut()
        .map(|r| {
            r.echo
                .take()
                .and_then(|h| h.join().ok())
                .unwrap_or_default()
        })
        .collect();
    if team.0.iter().all(|r| r.exit.is_some_and(|s| s.success())) {
        let records = team
            .0
            .iter()
            .map(|r| read_record(&r.out))
            .collect::<Result<Vec<_>>>()?;
        return Ok(TeamOutput {
            records,
            wall_seconds,
        });
    }
    Err(failure(&team, &stderr, &stragglers).into())
}

/// Makes the child die with the launcher however the launcher ends (SIGKILL included,
/// where no handler or guard of ours runs): Linux sends it SIGKILL when the launching
/// thread exits. A launcher that died before the child set this is caught by the parent
/// check.
fn die_with_launcher(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: getpid before the fork; in the child only prctl, getppid and _exit run,
        // all async-signal-safe.
        let launcher = unsafe { libc::getpid() };
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if libc::getppid() != launcher {
                    libc::_exit(137);
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

/// Sends SIGINT to every child still running.
fn interrupt_all(team: &Team) {
    #[cfg(unix)]
    for r in team.0.iter().filter(|r| r.exit.is_none()) {
        if let Ok(pid) = libc::pid_t::try_from(r.child.id()) {
            // SAFETY: kill has no memory effects; the pid is our own child's.
            unsafe {
                libc::kill(pid, libc::SIGINT);
            }
        }
    }
}

fn read_record<R: serde::de::DeserializeOwned>(dir: &Path) -> Result<R> {
    let p = dir.join("agent.json");
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("cannot read `{}`", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("`{}`", p.display()))
}

fn read_failure(dir: &Path) -> Option<FailureRecord> {
    let text = std::fs::read_to_string(dir.join("failure.json")).ok()?;
    serde_json::from_str(&text).ok()
}

fn describe(s: &ExitStatus) -> String {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(sig) = s.signal() {
            return format!("killed by signal {sig}");
        }
    }
    match s.code() {
        Some(c) => format!("exit code {c}"),
        None => "no exit code".into(),
    }
}

/// The launcher's error: who was lost in which round, and what every robot said.
fn failure(team: &Team, stderr: &[Vec<String>], stragglers: &[usize]) -> NetFailure {
    let reports: Vec<Option<FailureRecord>> = team.0.iter().map(|r| read_failure(&r.out)).collect();
    // The lost robot: one that died without a report (killed, crashed), else the one the
    // reports name most often.
    let died: Vec<usize> = (0..team.0.len())
        .filter(|&i| {
            !stragglers.contains(&i)
                && reports[i].is_none()
                && !team.0[i].exit.is_some_and(|s| s.success())
        })
        .collect();
    let mut votes = std::collections::BTreeMap::<usize, usize>::new();
    for r in reports.iter().flatten() {
        if let Some(l) = r.lost {
            *votes.entry(l).or_default() += 1;
        }
    }
    let lost = died
        .first()
        .copied()
        .or_else(|| votes.iter().max_by_key(|(_, n)| **n).map(|(l, _)| *l));
    let round = lost.and_then(|l| {
        reports
            .iter()
            .flatten()
            .filter(|r| r.lost == Some(l))
            .filter_map(|r| r.round)
            .min()
    });
    let mut lines = Vec::new();
    match (lost, round) {
        (Some(l), Some(q)) => lines.push(format!("robot {l} was lost in round {q}")),
        (Some(l), None) => lines.push(format!("robot {l} was lost")),
        _ => lines.push("the team failed".to_string()),
    }
    for (i, r) in team.0.iter().enumerate() {
        let how = r.exit.as_ref().map_or("still running".into(), describe);
        let what = if stragglers.contains(&i) {
            "did not stop in time; killed".to_string()
        } else if let Some(f) = &reports[i] {
            f.error.clone()
        } else if r.exit.is_some_and(|s| s.success()) {
            "finished".to_string()
        } else if died.contains(&i) && r.exit.is_some_and(|s| s.code().is_none()) {
            "died without a report".to_string()
        } else {
            stderr[i]
                .iter()
                .rev()
                .find(|l| !l.trim().is_empty())
                .cloned()
                .unwrap_or_else(|| "no report".into())
        };
        lines.push(format!("  robot {i} ({how}): {what}"));
    }
    NetFailure(lines.join("\n"))
}

/// `d3g solve --transport zenoh`: the distributed solve with one process per robot, put
/// together as the in-process solve's [`Solution`] (the same unknowns, status, iterations
/// and traffic; residual and costs evaluated the same way).
pub fn solve(
    loaded: &Loaded,
    settings: &ForwardSettings,
    options: &SolverOptions,
    timeout: Duration,
) -> Result<Solution> {
    let game = &loaded.scenario.game;
    let origin = &loaded.origin;
    game.validate().map_err(|e| anyhow!("{origin}: {e}"))?;
    crate::agent::check_distributed(settings)?;
    let z0 = d3g::forward::cold_start(game);
    d3g::forward::check_control_convexity(game, &z0).map_err(|e| anyhow!("{origin}: {e}"))?;
    let team = run_team::<AgentRecord>(&Launch {
        spec: &loaded.spec,
        graph: &game.graph,
        args: options.to_args(),
        lead_args: Vec::new(),
        timeout,
        env: Vec::new(),
        echo: true,
    })?;
    print_team(
        team.wall_seconds,
        team.records.iter().map(|r| (r.robot, &r.net)),
    );
    assemble(game, settings, &team)
}

/// One line per robot: what it sent and dropped, and how it spent its time.
pub fn print_team<'a>(
    wall_seconds: f64,
    robots: impl ExactSizeIterator<Item = (usize, &'a NetStats)>,
) {
    println!(
        "transport zenoh: {} robot processes, {wall_seconds:.3} s from the first start to the \
         last exit",
        robots.len()
    );
    for (i, r) in robots {
        println!(
            "  robot {i}: {} messages, {} bytes sent, dropped {} stale, {} duplicate, {} \
             refused; handshake {:.0} ms, {:.3} s ({:.0} % waiting)",
            r.traffic.messages,
            r.traffic.bytes,
            r.dropped.stale,
            r.dropped.duplicate,
            r.dropped.refused,
            r.handshake_seconds * 1e3,
            r.seconds,
            r.waiting_percent()
        );
    }
}

/// The team's solution from every robot's record.
pub fn assemble(
    game: &Game,
    settings: &ForwardSettings,
    team: &TeamOutput<AgentRecord>,
) -> Result<Solution> {
    let recs = &team.records;
    let first = recs.first().ok_or_else(|| anyhow!("no robots"))?;
    let first_status = crate::agent::status_named(&first.status)?;
    if let Some(r) = recs
        .iter()
        .find(|r| r.status != first.status || r.iterations != first.iterations)
    {
        bail!(
            "robots disagree on the outcome: robot 0 {} after {} rounds, robot {} {} after {}",
            first.status,
            first.iterations,
            r.robot,
            r.status,
            r.iterations
        );
    }
    let z = recs
        .iter()
        .map(AgentRecord::unknowns)
        .collect::<Result<Vec<_>>>()?;
    let layout = game.layout();
    let mut traffic = Traffic::default();
    for r in recs {
        let t = &r.net.traffic;
        traffic.messages += t.messages;
        traffic.bytes += t.bytes;
        traffic.consensus_messages += t.consensus_messages;
        traffic.rounds = traffic.rounds.max(t.rounds);
    }
    let mut kkt = Kkt::default();
    kkt.evaluate(game, &layout, &z, Order::Residual);
    let residual = kkt.residual_inf();
    let status = if residual.is_finite() {
        first_status
    } else {
        Status::Diverged
    };
    Ok(Solution {
        solver: settings.solver,
        status,
        iterations: first.iterations,
        residual,
        costs: kkt.costs(),
        seconds: recs.iter().map(|r| r.net.seconds).fold(0.0, f64::max),
        traffic,
        z,
    })
}

/// `d3g learn --transport zenoh` (and `d3g run`'s learning stage): every robot's learning
/// loop in its own `d3g agent --demos` process, reading its own rows of the demonstrations
/// (written to a temporary file first); the learned parameters (bit for bit), the team's
/// history and stop reason come back from every robot's `agent.json` and go on as the
/// in-process loop's outcome (the fit solves for the figures then run in this process).
pub fn learn(
    loaded: &Loaded,
    demos: Vec<d3g::demo::Demo>,
    source: d3g::pipeline::DemoSource,
    settings: &d3g::learn::LearnSettings,
    timeout: Duration,
    progress: bool,
) -> Result<d3g::pipeline::Learned> {
    let sc = &loaded.scenario;
    let game = &sc.game;
    let origin = &loaded.origin;
    if !d3g::pipeline::learning::runs_as_agents(settings) {
        bail!(
            "--transport zenoh runs distributed solvers only: --solver {} with --backward {} \
             (give --solver best-response or gradient-play and --backward block-jacobi, \
             network-flow or network-flow-plain)",
            settings.forward.solver,
            settings.backward.solver
        );
    }
    let files = Scratch::new()?;
    let demo_file = files.0.join("demos.npz");
    crate::demo_io::write(&demo_file, &sc.name, game, &demos)?;
    let t0 = Instant::now();
    let team = run_team::<LearnAgentRecord>(&Launch {
        spec: &loaded.spec,
        graph: &game.graph,
        args: learn_args(&demo_file, settings),
        lead_args: if progress {
            vec!["--progress".into()]
        } else {
            Vec::new()
        },
        timeout,
        env: Vec::new(),
        echo: progress,
    })?;
    let seconds = t0.elapsed().as_secs_f64();
    if progress {
        print_team(
            team.wall_seconds,
            team.records.iter().map(|r| (r.robot, &r.net)),
        );
    }
    let outcome = team_outcome(&team.records, seconds)?;
    let demos = d3g::pipeline::learning::as_learned(game, settings, demos);
    d3g::pipeline::learning::finish(sc, origin, demos, source, settings, outcome)
        .map_err(|e| anyhow!("{origin}: {e}"))
}

/// The `d3g agent` options that give every robot exactly `settings`.
pub(crate) fn learn_args(demo_file: &Path, s: &d3g::learn::LearnSettings) -> Vec<String> {
    let mut a: Vec<String> = vec!["--demos".into(), demo_file.display().to_string()];
    let mut put = |k: &str, v: String| a.extend([k.to_string(), v]);
    put("--solver", s.forward.solver.name().into());
    put("--max-iters", s.forward.max_iters().to_string());
    put("--grad", s.mode.to_string());
    put("--optimizer", s.optimizer.to_string());
    put("--lr", format!("{:e}", s.lr));
    put("--iters", s.max_iters.to_string());
    put("--backward", s.backward.solver.name().into());
    put("--max-rounds", s.backward.max_rounds.to_string());
    put("--loss-tol", format!("{:e}", s.loss_tol));
    put("--param-tol", format!("{:e}", s.param_tol));
    put("--loss-stall", format!("{:e}", s.loss_stall));
    put("--step-rule", s.step_rule.to_string());
    if !s.observe.is_complete() {
        put("--observe", d3g::scenario::observation_toml(&s.observe));
    }
    if !s.unknown_x0.is_empty() {
        put("--unknown-x0", s.unknown_x0.join(","));
    }
    a
}

/// Every robot's learned initial states `[d][i]` from its record (empty if none learned).
fn team_initial_states(recs: &[LearnAgentRecord]) -> Vec<Vec<Vec<f64>>> {
    let demos = recs
        .iter()
        .map(|r| r.initial_states.len())
        .max()
        .unwrap_or(0);
    if demos == 0 || recs.iter().any(|r| r.initial_states.len() != demos) {
        return Vec::new();
    }
    (0..demos)
        .map(|d| recs.iter().map(|r| r.initial_states[d].clone()).collect())
        .collect()
}

/// The team's learning outcome from every robot's record: robot i's own learned values
/// (bit for bit), robot 0's copy of the team history (every robot holds the same one;
/// checked).
fn team_outcome(
    recs: &[LearnAgentRecord],
    seconds: f64,
) -> Result<d3g::pipeline::learning::LoopOutcome> {
    let first = recs.first().ok_or_else(|| anyhow!("no robots"))?;
    if let Some(r) = recs.iter().find(|r| {
        r.stop != first.stop || r.iterations != first.iterations || r.rejected != first.rejected
    }) {
        bail!(
            "robots disagree on the outcome: robot 0 stopped ({:?}) after {} iterations, \
             robot {} ({:?}) after {}",
            first.stop,
            first.iterations,
            r.robot,
            r.stop,
            r.iterations
        );
    }
    let params = recs
        .iter()
        .map(|r| {
            r.parameters
                .iter()
                .map(|p| p.value())
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(d3g::pipeline::learning::LoopOutcome {
        result: d3g::learn::LearnResult {
            params,
            history: first.history.clone(),
            stop: first.stop,
            rejections: first.rejections.clone(),
        },
        rejected: first.rejected,
        failed_demos: Vec::new(),
        seconds,
        initial_states: team_initial_states(recs),
    })
}
