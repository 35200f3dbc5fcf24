//! One OS process per robot (`--transport zenoh`, `d3g agent`): the same results as in
//! process, and the faults — a robot killed mid-run, a message delayed by seconds,
//! duplicated and stale messages, an unreachable neighbour at start-up. Every wait polls
//! with a deadline; nothing sleeps a fixed time for a process.

mod common;

use common::{d3g, json, scratch, text};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

fn solve(dir: &Path, out: &str, extra: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut args = vec!["solve", "lq-formation", "--out", out];
    args.extend_from_slice(extra);
    Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args(&args)
        .envs(env.iter().copied())
        .current_dir(dir)
        .output()
        .expect("run d3g")
}

/// The files of an in-process and a zenoh run agree: the trajectory byte for byte, the
/// solution record in everything but the wall time.
fn same_results(a: &Path, b: &Path) {
    let ta = std::fs::read_to_string(a.join("trajectory.csv")).unwrap();
    let tb = std::fs::read_to_string(b.join("trajectory.csv")).unwrap();
    assert!(ta == tb, "trajectories differ");
    let (mut ja, mut jb) = (
        json(&a.join("solution.json")),
        json(&b.join("solution.json")),
    );
    for j in [&mut ja, &mut jb] {
        j.as_object_mut().unwrap().remove("seconds");
    }
    assert_eq!(ja, jb);
    for f in ["trajectories.png", "trajectories.svg"] {
        assert!(b.join(f).is_file(), "{f}");
    }
}

fn check_equal(name: &str, solver: &[&str], code: i32, env: &[(&str, &str)]) -> String {
    let dir = scratch(name);
    let inproc = solve(&dir, "inproc", solver, &[]);
    assert_eq!(inproc.status.code(), Some(code), "{}", text(&inproc.stderr));
    let mut args = solver.to_vec();
    args.extend(["--transport", "zenoh", "--timeout", "10"]);
    let zenoh = solve(&dir, "zenoh", &args, env);
    assert_eq!(
        zenoh.status.code(),
        Some(code),
        "stdout: {}\nstderr: {}",
        text(&zenoh.stdout),
        text(&zenoh.stderr)
    );
    same_results(&dir.join("inproc"), &dir.join("zenoh"));
    text(&zenoh.stdout)
}

#[test]
fn best_response_over_processes_equals_in_process() {
    let stdout = check_equal("proc-br", &["--solver", "best-response"], 0, &[]);
    assert!(stdout.contains("4 robot processes"), "{stdout}");
}

#[test]
fn gradient_play_over_processes_equals_in_process() {
    // 300 iterations (not converged: exit 2, files written) keep the test short.
    check_equal(
        "proc-gp",
        &["--solver", "gradient-play", "--max-iters", "300"],
        2,
        &[],
    );
}

#[test]
fn a_message_delayed_by_seconds_does_not_change_the_result() {
    let t = Instant::now();
    check_equal(
        "proc-delay",
        &["--solver", "best-response"],
        0,
        &[("D3G_TEST_DELAY_MS", "2000@3"), ("D3G_TEST_ROBOT", "1")],
    );
    assert!(
        t.elapsed() >= Duration::from_secs(2),
        "the delay was not applied"
    );
}

#[test]
fn duplicated_and_stale_messages_are_ignored_and_counted() {
    let stdout = check_equal(
        "proc-dup",
        &["--solver", "best-response", "--sweep", "colored"],
        0,
        &[
            ("D3G_TEST_FAULTS", "duplicate,stale"),
            ("D3G_TEST_ROBOT", "1"),
        ],
    );
    // Robot 1's neighbours (0 and 2 on the path) dropped its extra copies.
    for i in [0, 2] {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("robot {i}:")))
            .unwrap_or_else(|| panic!("no line for robot {i}: {stdout}"));
        let dup: u64 = field(line, "duplicate");
        let stale: u64 = field(line, "stale");
        // An extra copy is a duplicate if it comes while its round is still being
        // collected, stale once the robot has moved on: which one depends on timing.
        assert!(dup + stale > 10, "{line}");
    }
}

/// The number before ` NAME` in a summary line.
fn field(line: &str, name: &str) -> u64 {
    let words: Vec<&str> = line.split_whitespace().collect();
    let k = words
        .iter()
        .position(|w| w.trim_end_matches(',') == name)
        .unwrap_or_else(|| panic!("no `{name}` in {line}"));
    words[k - 1].parse().unwrap()
}

fn lines_of(child: &mut std::process::Child) -> Receiver<String> {
    let (tx, rx) = channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

#[test]
fn a_robot_killed_mid_run_stops_everyone_with_its_name_and_no_files() {
    let dir = scratch("proc-kill");
    // A solve that does not end by itself: gradient-play with an unreachable tolerance.
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args([
            "solve",
            "lq-formation",
            "--out",
            "out",
            "--solver",
            "gradient-play",
            "--tol",
            "1e-300",
            "--max-iters",
            "100000000",
            "--transport",
            "zenoh",
            "--timeout",
            "2",
        ])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = lines_of(&mut launcher);
    let mut seen = Vec::new();
    let mut pid = None;
    let mut running = 0;
    let deadline = Instant::now() + Duration::from_secs(30);
    // Wait until every robot runs its rounds, then kill robot 2.
    while running < 4 {
        let line = lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("robots did not start: {seen:#?}"));
        if let Some(rest) = line.strip_prefix("[robot 2] pid ") {
            pid = rest.split_whitespace().next().map(str::to_string);
        }
        if line.contains(": connected to ") {
            running += 1;
        }
        seen.push(line);
    }
    let pid = pid.expect("robot 2's pid");
    let killed = Command::new("kill").args(["-KILL", &pid]).status().unwrap();
    assert!(killed.success());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(15) {
            let _ = launcher.kill();
            panic!("the launcher did not stop");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Timeout 2 s: the neighbours notice, the rest hear the abort; all well within 2 + 3 s.
    assert!(t.elapsed() < Duration::from_secs(8), "{:?}", t.elapsed());
    assert_eq!(status.code(), Some(3));
    let stderr: Vec<String> = seen.into_iter().chain(lines.try_iter()).collect();
    let all = stderr.join("\n");
    let head = stderr
        .iter()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("{all}"));
    assert!(head.contains("robot 2 was lost in round "), "{all}");
    assert!(
        all.contains("robot 2 (killed by signal 9): died without a report"),
        "{all}"
    );
    for i in [0, 1, 3] {
        let line = stderr
            .iter()
            .find(|l| {
                l.trim_start()
                    .starts_with(&format!("robot {i} (exit code 3)"))
            })
            .unwrap_or_else(|| panic!("robot {i}: {all}"));
        assert!(
            line.contains("robot 2 was lost in round"),
            "robot {i} must name the lost robot and round: {line}"
        );
    }
    assert!(!dir.join("out").exists(), "no result files on failure");
}

#[test]
fn an_unreachable_neighbour_at_start_up_is_a_clear_error() {
    let dir = scratch("proc-unreachable");
    // Robot 1 of the path 0 - 1 - 2 - 3; nobody listens on its neighbours' ports.
    let ports: Vec<u16> = {
        let l: Vec<_> = (0..3)
            .map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap())
            .collect();
        l.iter().map(|l| l.local_addr().unwrap().port()).collect()
    };
    let ep = |p: u16| format!("tcp/127.0.0.1:{p}");
    let t = Instant::now();
    let out = d3g(
        &[
            "agent",
            "lq-formation",
            "--robot",
            "1",
            "--listen",
            &ep(ports[0]),
            "--peer",
            &format!("0={}", ep(ports[1])),
            "--peer",
            &format!("2={}", ep(ports[2])),
            "--timeout",
            "1",
            "--solver",
            "best-response",
            "-o",
            "robot1",
        ],
        &dir,
    );
    assert!(t.elapsed() < Duration::from_secs(6), "{:?}", t.elapsed());
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains(&format!("cannot reach robot 0 at {}", ep(ports[1]))),
        "{err}"
    );
    let mut files: Vec<String> = std::fs::read_dir(dir.join("robot1"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    // The lone failure record, and the manifest that names it as d3g's.
    assert_eq!(files, [".d3g-manifest", "failure.json"]);
    let report = json(&dir.join("robot1/failure.json"));
    assert_eq!(report["lost"], 0);
    // A wrong peer list is refused before any networking.
    let out = d3g(
        &[
            "agent",
            "lq-formation",
            "--robot",
            "1",
            "--listen",
            &ep(ports[0]),
            "--peer",
            &format!("3={}", ep(ports[1])),
            "--solver",
            "best-response",
            "-o",
            "bad",
        ],
        &dir,
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("neighbours are [0, 2]"));
}

#[test]
fn newton_cannot_run_as_processes() {
    let dir = scratch("proc-newton");
    let out = solve(&dir, "x", &["--transport", "zenoh"], &[]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("centralised"),
        "{}",
        text(&out.stderr)
    );
    assert!(!dir.join("x").exists());
}

/// Polls `children` until all have exited (at most `limit`), killing them all on timeout.
fn wait_all(
    children: &mut [std::process::Child],
    limit: Duration,
) -> Vec<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    let mut done: Vec<Option<std::process::ExitStatus>> = vec![None; children.len()];
    while done.iter().any(Option::is_none) {
        for (c, d) in children.iter_mut().zip(done.iter_mut()) {
            if d.is_none() {
                *d = c.try_wait().unwrap();
            }
        }
        if Instant::now() > deadline {
            for c in children.iter_mut() {
                let _ = c.kill();
            }
            panic!("robot processes did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    done.into_iter().map(Option::unwrap).collect()
}

#[test]
fn robots_learning_as_processes_learn_what_the_in_process_team_learns() {
    let dir = scratch("proc-learn");
    common::run_ok(
        &[
            "demo",
            "lq-formation",
            "--count",
            "2",
            "--noise",
            "0.01",
            "-o",
            "demos.csv",
        ],
        &dir,
    );
    let learn = [
        "--solver",
        "best-response",
        "--backward",
        "block-jacobi",
        "--iters",
        "3",
    ];
    let mut args = vec![
        "learn",
        "lq-formation",
        "--demos",
        "demos.csv",
        "-o",
        "inproc",
        "-q",
    ];
    args.extend_from_slice(&learn);
    let out = d3g(&args, &dir);
    assert!(
        matches!(out.status.code(), Some(0 | 2)),
        "{}",
        text(&out.stderr)
    );
    let report = json(&dir.join("inproc/learn.json"));
    // Four robots on the path 0 - 1 - 2 - 3, each its own process.
    let ports: Vec<u16> = {
        let l: Vec<_> = (0..4)
            .map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap())
            .collect();
        l.iter().map(|l| l.local_addr().unwrap().port()).collect()
    };
    let ep = |i: usize| format!("tcp/127.0.0.1:{}", ports[i]);
    let mut children: Vec<_> = (0..4usize)
        .map(|i| {
            let mut c = Command::new(env!("CARGO_BIN_EXE_d3g"));
            c.args([
                "agent",
                "lq-formation",
                "--robot",
                &i.to_string(),
                "--listen",
                &ep(i),
            ]);
            for j in [i.wrapping_sub(1), i + 1] {
                if j < 4 {
                    c.args(["--peer", &format!("{j}={}", ep(j))]);
                }
            }
            c.args([
                "--demos",
                "demos.csv",
                "--timeout",
                "10",
                "--run-id",
                "learn",
            ])
            .args(["-o", &format!("robot{i}")])
            .args(learn)
            .current_dir(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
        })
        .collect();
    let status = wait_all(&mut children, Duration::from_secs(120));
    assert!(status.iter().all(|s| s.success()), "{status:?}");
    let mut compared = 0;
    for p in report["parameters"].as_array().unwrap() {
        let robot = p["robot"].as_u64().unwrap() as usize;
        let rec = json(&dir.join(format!("robot{robot}/agent.json")));
        let mine = rec["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| q["name"] == p["name"])
            .unwrap_or_else(|| panic!("robot {robot}: no {}", p["name"]));
        let (a, b) = (
            mine["learned"].as_f64().unwrap(),
            p["learned"].as_f64().unwrap(),
        );
        assert!(
            (a - b).abs() <= 1e-12 * b.abs().max(1.0),
            "robot {robot} {}: {a} vs {b}",
            p["name"]
        );
        assert_eq!(rec["iterations"], report["iterations"]);
        compared += 1;
    }
    assert!(compared >= 4, "{report}");
}

/// learn.json without its times, history.csv without its time columns: what an in-process
/// and a zenoh run must agree on exactly.
fn learning_files(dir: &Path) -> (String, serde_json::Value, Vec<Vec<String>>) {
    let toml = std::fs::read_to_string(dir.join("learned.toml")).unwrap();
    let mut record = json(&dir.join("learn.json"));
    record.as_object_mut().unwrap().remove("timing");
    // `d3g run` names its own output folder's demos.csv.
    record["demos"].as_object_mut().unwrap().remove("file");
    let history = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    let rows: Vec<Vec<&str>> = history.lines().map(|l| l.split(',').collect()).collect();
    let timed: Vec<usize> = (0..rows[0].len())
        .filter(|&k| rows[0][k].ends_with("_seconds"))
        .collect();
    assert!(!timed.is_empty(), "{:?}", rows[0]);
    let table = rows
        .iter()
        .map(|r| {
            (0..r.len())
                .filter(|k| !timed.contains(k))
                .map(|k| r[k].to_string())
                .collect()
        })
        .collect();
    (toml, record, table)
}

/// `d3g <cmd> ... --transport zenoh` writes what the in-process run writes: learned.toml
/// byte for byte, learn.json and history.csv but for their times.
fn learning_equal(name: &str, cmd: &[&str], files: &[&str]) {
    let dir = scratch(name);
    let mut runs = Vec::new();
    for (out, transport) in [("inproc", "in-process"), ("zenoh", "zenoh")] {
        let mut args = cmd.to_vec();
        args.extend(["-o", out, "--transport", transport, "--timeout", "20", "-q"]);
        let o = d3g(&args, &dir);
        runs.push(o.status.code());
        assert!(
            matches!(o.status.code(), Some(0 | 2)),
            "{transport}: {}",
            text(&o.stderr)
        );
        for f in files {
            assert!(dir.join(out).join(f).is_file(), "{transport}: no {f}");
        }
    }
    assert_eq!(runs[0], runs[1]);
    let (a, b) = (
        learning_files(&dir.join("inproc")),
        learning_files(&dir.join("zenoh")),
    );
    assert!(a.0 == b.0, "learned.toml differs");
    assert_eq!(a.1, b.1, "learn.json differs");
    assert_eq!(a.2, b.2, "history.csv differs");
}

#[test]
fn learn_over_processes_writes_what_in_process_learning_writes() {
    let dir = scratch("proc-learn-cli");
    common::run_ok(
        &["demo", "lq-formation", "--count", "2", "-o", "demos.csv"],
        &dir,
    );
    let demos = dir.join("demos.csv").display().to_string();
    for backward in ["block-jacobi", "network-flow"] {
        learning_equal(
            &format!("proc-learn-{backward}"),
            &[
                "learn",
                "lq-formation",
                "--demos",
                &demos,
                "--solver",
                "best-response",
                "--backward",
                backward,
                "--iters",
                "3",
            ],
            &["learned.toml", "history.csv", "learn.json", "fit.png"],
        );
    }
}

#[test]
fn run_over_processes_writes_what_the_in_process_run_writes() {
    learning_equal(
        "proc-run",
        &[
            "run",
            "formation-gap",
            "--iters",
            "2",
            "--solver",
            "best-response",
            "--backward",
            "block-jacobi",
        ],
        &["demos.csv", "learned.toml", "report.json", "generalize.png"],
    );
}

#[test]
fn ctrl_c_ends_learning_as_processes_after_the_iteration_with_results() {
    let dir = scratch("proc-learn-sigint");
    common::run_ok(
        &["demo", "lq-formation", "--count", "1", "-o", "demos.csv"],
        &dir,
    );
    // Many iterations (a loss tolerance of 0 is never met); stopped by the SIGINT below.
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args([
            "learn",
            "lq-formation",
            "--demos",
            "demos.csv",
            "--iters",
            "100000",
            "--transport",
            "zenoh",
            "--timeout",
            "10",
            "-o",
            "out",
        ])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = lines_of(&mut launcher);
    let deadline = Instant::now() + Duration::from_secs(60);
    // Robot 0 reports every 10 iterations: wait for iteration 10.
    let mut seen = Vec::new();
    loop {
        let line = lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("no progress: {seen:#?}"));
        let at_ten = line.contains("learning: iteration") && line.contains(" 10/");
        seen.push(line);
        if at_ten {
            break;
        }
    }
    // Only the launcher gets the signal: it passes it on to the robots.
    let pid = launcher.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(30) {
            let _ = launcher.kill();
            panic!("the launcher did not stop");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let all: Vec<String> = seen.into_iter().chain(lines.try_iter()).collect();
    assert_eq!(status.code(), Some(130), "{all:#?}");
    let record = json(&dir.join("out/learn.json"));
    assert_eq!(record["stop"], "interrupted", "{record}");
    let iterations = record["iterations"].as_u64().unwrap();
    assert!(iterations >= 10, "{iterations}");
    let history = std::fs::read_to_string(dir.join("out/history.csv")).unwrap();
    assert_eq!(
        history.lines().count() as u64,
        iterations + 2,
        "header + 0..=n"
    );
}

/// The live processes whose command line holds `needle` (zombies, already dead and only
/// waiting to be reaped, left out).
fn processes_with(needle: &str) -> Vec<u32> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        if !String::from_utf8_lossy(&cmd)
            .replace('\0', " ")
            .contains(needle)
        {
            continue;
        }
        // The state is the first field after the command name in parentheses.
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let zombie = stat
            .rsplit(')')
            .next()
            .is_some_and(|rest| matches!(rest.trim_start().chars().next(), Some('Z' | 'X')));
        if !zombie {
            found.push(pid);
        }
    }
    found
}

#[cfg(target_os = "linux")]
#[test]
fn robots_die_with_their_launcher_however_it_is_killed() {
    let dir = scratch("proc-orphans");
    for signal in ["-KILL", "-TERM", "-INT"] {
        // The probe's command: a gradient-play solve of some 20 s, 4 robot processes.
        let mut launcher = Command::new(env!("CARGO_BIN_EXE_d3g"))
            .args(["solve", "lq-formation", "--solver", "gradient-play"])
            .args(["--transport", "zenoh", "--out", "o"])
            .current_dir(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = lines_of(&mut launcher);
        // The robots carry the launcher's run id (`p<pid>x…`) on their command lines.
        let needle = format!("--run-id p{}x", launcher.id());
        // Wait until every robot runs its rounds (quiet then: a robot that prints dies on
        // its closed stderr pipe anyway, which is not what this checks).
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut running = 0;
        while running < 4 {
            let line = lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .unwrap_or_else(|_| panic!("{signal}: the robots did not start"));
            running += usize::from(line.contains(": connected to "));
        }
        assert_eq!(processes_with(&needle).len(), 4, "{signal}");
        let pid = launcher.id().to_string();
        assert!(Command::new("kill")
            .args([signal, &pid])
            .status()
            .unwrap()
            .success());
        let status = launcher.wait().unwrap();
        assert!(!status.success(), "{signal}: {status:?}");
        let t = Instant::now();
        while !processes_with(&needle).is_empty() && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let left = processes_with(&needle);
        for pid in &left {
            // Not to leave them behind when this fails.
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
        assert!(
            left.is_empty(),
            "{signal}: robots {left:?} left running 5 s after their launcher"
        );
    }
}

#[cfg(unix)]
#[test]
fn sigterm_ends_learning_as_ctrl_c_does_with_143_and_a_message() {
    let dir = scratch("proc-learn-sigterm");
    common::run_ok(
        &["demo", "lq-formation", "--count", "1", "-o", "demos.csv"],
        &dir,
    );
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args([
            "learn",
            "lq-formation",
            "--demos",
            "demos.csv",
            "--iters",
            "1000000",
        ])
        .args(["-o", "out"])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = lines_of(&mut launcher);
    // Wait for a progress line: learning runs.
    let line = loop {
        let line = lines
            .recv_timeout(Duration::from_secs(60))
            .expect("no progress");
        if line.contains("iteration") {
            break line;
        }
    };
    let pid = launcher.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(30) {
            let _ = launcher.kill();
            panic!("learning did not stop on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(50));
    let all: Vec<String> = std::iter::once(line).chain(lines.try_iter()).collect();
    assert_eq!(status.code(), Some(143), "{all:#?}");
    assert!(all.iter().any(|l| l.contains("SIGTERM")), "{all:#?}");
    assert_eq!(json(&dir.join("out/learn.json"))["stop"], "interrupted");
}
