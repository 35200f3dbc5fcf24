//! `--transport zenoh`: one `d3g agent` child process per robot on this machine (loopback
//! TCP on free ports), polled with deadlines; gathers what every robot wrote. A child that
//! fails (killed, lost a neighbour, unreachable) ends the run: the launcher waits at most
//! the timeout (plus a grace) for the others to stop on their own, kills what is left,
//! and reports which robot was lost in which round.

use crate::agent::{AgentRecord, FailureRecord, NetFailure};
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
    /// Each child's `--timeout`.
    pub timeout: Duration,
    /// Environment variables set in every child (test and benchmark hooks).
    pub env: Vec<(String, String)>,
    /// Copy the children's standard error lines to ours, prefixed with `[robot i]`.
    pub echo: bool,
}

/// What a successful team run gives back.
pub struct TeamOutput {
    /// Every robot's `agent.json`, by robot.
    pub records: Vec<AgentRecord>,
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
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Scratch> {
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
pub fn run_team(l: &Launch) -> Result<TeamOutput> {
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
            .envs(l.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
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
    loop {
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

fn read_record(dir: &Path) -> Result<AgentRecord> {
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
    spec: &str,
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
    let team = run_team(&Launch {
        spec,
        graph: &game.graph,
        args: options.to_args(),
        timeout,
        env: Vec::new(),
        echo: true,
    })?;
    print_team(&team);
    assemble(game, settings, &team)
}

/// One line per robot: what it sent and dropped, and how it spent its time.
pub fn print_team(team: &TeamOutput) {
    println!(
        "transport zenoh: {} robot processes, {:.3} s from the first start to the last exit",
        team.records.len(),
        team.wall_seconds
    );
    for r in &team.records {
        let busy = r.compute_seconds + r.waiting_seconds;
        println!(
            "  robot {}: {} messages, {} bytes sent, dropped {} stale, {} duplicate, {} \
             refused; handshake {:.0} ms, solve {:.3} s ({:.0} % waiting)",
            r.robot,
            r.traffic.messages,
            r.traffic.bytes,
            r.dropped.stale,
            r.dropped.duplicate,
            r.dropped.refused,
            r.handshake_seconds * 1e3,
            r.seconds,
            100.0 * r.waiting_seconds / busy.max(1e-12)
        );
    }
}

/// The team's solution from every robot's record.
pub fn assemble(game: &Game, settings: &ForwardSettings, team: &TeamOutput) -> Result<Solution> {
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
        traffic.messages += r.traffic.messages;
        traffic.bytes += r.traffic.bytes;
        traffic.consensus_messages += r.traffic.consensus_messages;
        traffic.rounds = traffic.rounds.max(r.traffic.rounds);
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
        seconds: recs.iter().map(|r| r.seconds).fold(0.0, f64::max),
        traffic,
        z,
    })
}
