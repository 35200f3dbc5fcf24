//! End-to-end tests of the `d3g` binary: commands, output files, error lines, exit codes.

mod common;

use common::{d3g, json, scratch, text};
use std::path::PathBuf;

#[test]
fn scenarios_lists_the_default_builtin() {
    let out = d3g(&["scenarios"], &scratch("cli-scenarios"));
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(
        stdout.lines().any(|l| l.starts_with("lq-formation ")),
        "{stdout}"
    );
    // Every line: a name, then a one-line description.
    assert!(
        stdout.lines().all(|l| l.split_whitespace().count() > 1),
        "{stdout}"
    );
}

#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    // The reader is gone before d3g writes (as in `d3g scenarios | head -0`).
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_d3g"))
        .arg("scenarios")
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(141), "{}", text(&out.stderr));
    assert!(out.stderr.is_empty(), "{}", text(&out.stderr));
}

#[test]
fn solve_writes_trajectory_solution_and_plots() {
    let dir = scratch("cli-solve");
    let out_dir = dir.join("result");
    let out = d3g(
        &["solve", "lq-formation", "--out", out_dir.to_str().unwrap()],
        &dir,
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout: {}\nstderr: {}",
        text(&out.stdout),
        text(&out.stderr)
    );
    assert!(
        text(&out.stdout).contains("converged"),
        "{}",
        text(&out.stdout)
    );

    let json: serde_json::Value = json(&out_dir.join("solution.json"));
    assert_eq!(json["scenario"], "lq-formation");
    assert_eq!(json["solver"], "newton");
    assert_eq!(json["status"], "converged");
    assert!(json["residual"].as_f64().unwrap() <= 1e-9);
    let horizon = json["horizon"].as_u64().unwrap() as usize;
    let robots = json["robots"].as_array().unwrap();
    assert_eq!(json["costs"].as_array().unwrap().len(), robots.len());
    assert!(robots.iter().all(|r| r["model"] == "double_integrator"));
    for key in ["messages", "bytes", "consensus_messages", "rounds"] {
        assert!(json["traffic"][key].is_u64(), "traffic.{key}");
    }

    let csv = std::fs::read_to_string(out_dir.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("robot,t,px,py,vx,vy,ax,ay"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), robots.len() * (horizon + 1));
    for row in &rows {
        assert_eq!(row.len(), 8);
        let t: usize = row[1].parse().unwrap();
        // States always present; controls empty exactly at t = T.
        assert!(row[2..6]
            .iter()
            .all(|c| c.parse::<f64>().unwrap().is_finite()));
        assert_eq!(row[6].is_empty(), t == horizon, "{row:?}");
        assert_eq!(row[7].is_empty(), t == horizon, "{row:?}");
    }
    // Robot 0 starts at its x0.
    assert_eq!(rows[0][..2], ["0", "0"]);

    let png = std::fs::read(out_dir.join("trajectories.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(out_dir.join("trajectories.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("robot 3"));
    // Atomic writes leave no temporary files behind; the manifest names the four files.
    let mut names: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            ".d3g-manifest-solve",
            "solution.json",
            "trajectories.png",
            "trajectories.svg",
            "trajectory.csv"
        ]
    );
    let manifest = std::fs::read_to_string(out_dir.join(".d3g-manifest-solve")).unwrap();
    let listed: Vec<&str> = manifest.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(
        listed,
        [
            "solution.json",
            "trajectories.png",
            "trajectories.svg",
            "trajectory.csv"
        ]
    );
}

#[test]
fn solve_defaults_to_lq_formation_in_out_dir() {
    let dir = scratch("cli-default");
    let out = d3g(&["solve", "--solver", "best-response"], &dir);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let json = std::fs::read_to_string(dir.join("out/lq-formation/solution.json")).unwrap();
    assert!(json.contains("\"best-response\""));
    assert!(text(&out.stdout).contains("traffic"));
}

#[test]
fn iteration_limit_still_writes_files_and_exits_with_2() {
    let dir = scratch("cli-maxiter");
    let out = d3g(
        &[
            "solve",
            "--solver",
            "gradient-play",
            "--max-iters",
            "3",
            "--out",
            "o",
        ],
        &dir,
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("did not converge"),
        "{}",
        text(&out.stderr)
    );
    let json = std::fs::read_to_string(dir.join("o/solution.json")).unwrap();
    assert!(json.contains("\"max_iterations\""), "{json}");
    assert!(dir.join("o/trajectories.png").is_file());
}

/// A small valid scenario; the bad-file tests break one thing in it.
const GOOD: &str = r#"
name = "tiny"
description = "Three double integrators."
horizon = 10
dt = 0.1

[graph]
kind = "path"

[[objective]]
term = "goal"
weight = 1.0

[[objective]]
term = "control"
weight = 0.1

[[robots]]
model = "double_integrator"
x0 = [0.0, 0.0, 0.0, 0.0]
goal = [0.0, 1.0]

[[robots]]
model = "double_integrator"
x0 = [1.0, 0.0, 0.0, 0.0]
goal = [1.0, 1.0]

[[robots]]
model = "double_integrator"
x0 = [2.0, 0.0, 0.0, 0.0]
goal = [2.0, 1.0]
"#;

/// Runs `d3g solve FILE` on a scenario file and returns (exit code, stderr).
fn solve_file(name: &str, contents: &str) -> (Option<i32>, String, PathBuf) {
    let dir = scratch(&format!("cli-bad-{name}"));
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, contents).unwrap();
    let out = d3g(&["solve", file.to_str().unwrap(), "--out", "o"], &dir);
    (out.status.code(), text(&out.stderr), file)
}

#[test]
fn the_test_scenario_itself_is_good() {
    let (code, stderr, _) = solve_file("good", GOOD);
    assert_eq!(code, Some(0), "{stderr}");
}

fn assert_one_error_line(name: &str, contents: &str, key: &str) {
    assert_ne!(contents, GOOD, "{name}: the replacement did not apply");
    let (code, stderr, file) = solve_file(name, contents);
    assert_eq!(code, Some(1), "{name}: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{name}: {stderr}");
    assert!(lines[0].starts_with("error: "), "{name}: {stderr}");
    assert!(
        lines[0].contains(file.to_str().unwrap()),
        "{name}: does not name the file: {stderr}"
    );
    assert!(
        lines[0].contains(key),
        "{name}: does not name `{key}`: {stderr}"
    );
    assert!(
        !file.parent().unwrap().join("o").exists(),
        "{name}: wrote output"
    );
}

#[test]
fn unknown_key_is_one_error_line() {
    assert_one_error_line(
        "unknown-key",
        &GOOD.replace("horizon = 10", "horizon = 10\nhorizn = 3"),
        "horizn",
    );
}

#[test]
fn non_finite_number_is_one_error_line() {
    assert_one_error_line(
        "non-finite",
        &GOOD.replace("goal = [1.0, 1.0]", "goal = [1.0, nan]"),
        "goal",
    );
    assert_one_error_line("infinite", &GOOD.replace("dt = 0.1", "dt = inf"), "dt");
}

#[test]
fn wrong_x0_length_is_one_error_line() {
    assert_one_error_line(
        "x0-length",
        &GOOD.replace("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [1.0, 0.0, 0.0]"),
        "x0",
    );
}

#[test]
fn disconnected_graph_is_one_error_line() {
    assert_one_error_line(
        "disconnected",
        &GOOD.replace("kind = \"path\"", "kind = \"edges\"\nedges = [[0, 1]]"),
        "graph",
    );
}

#[test]
fn missing_file_and_unknown_builtin_are_errors() {
    let dir = scratch("cli-missing");
    for spec in ["nope/missing.toml", "no-such-scenario"] {
        let out = d3g(&["solve", spec], &dir);
        assert_eq!(out.status.code(), Some(1), "{spec}");
        let stderr = text(&out.stderr);
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(spec),
            "{stderr}"
        );
    }
}

#[test]
fn bad_options_exit_with_1() {
    let dir = scratch("cli-options");
    for args in [
        &["solve", "--tol", "0"][..],
        &["solve", "--solver", "magic"],
        &["frobnicate"],
    ] {
        let out = d3g(args, &dir);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
    }
    assert_eq!(d3g(&["--help"], &dir).status.code(), Some(0));
}

#[test]
fn drive_writes_its_files_and_a_lost_robot_is_recorded() {
    let dir = scratch("cli-drive");
    let stdout = common::run_ok(
        &[
            "drive",
            "swap",
            "--horizon",
            "30",
            "--noise",
            "0.01",
            "--seed",
            "1",
            "--kill",
            "2@20",
            "-o",
            "d",
        ],
        &dir,
    );
    assert!(stdout.contains("robot 2 lost at step 20"), "{stdout}");
    for f in [
        "executed.csv",
        "drive.json",
        "drive.png",
        "drive.svg",
        "drive.gif",
    ] {
        common::assert_nonempty(&dir.join("d").join(f));
    }
    let m = json(&dir.join("d/drive.json"));
    assert_eq!(m["lost"][0]["robot"], 2);
    assert_eq!(m["lost"][0]["step"], 20);
    assert_eq!(m["collisions"], 0);
    assert_eq!(m["all_goals_reached"], true);
    for key in [
        "open_loop",
        "min_clearance",
        "messages_per_step",
        "solve_ms",
    ] {
        assert!(!m[key].is_null(), "{key} missing");
    }
    let r = &m["robots"][0];
    for key in [
        "goal_reached",
        "final_goal_error",
        "time_to_goal",
        "misses",
        "solve_ms",
    ] {
        assert!(!r[key].is_null(), "robots[0].{key} missing");
    }
    let (header, rows) = common::read_csv(&dir.join("d/executed.csv"));
    for c in [
        "robot", "t", "px", "py", "heading", "v", "a", "omega", "true_px", "solve_ms", "status",
    ] {
        assert!(header.iter().any(|h| h == c), "{c} not in {header:?}");
    }
    let status = common::column(&header, &rows, "status");
    let robot = common::column(&header, &rows, "robot");
    assert!(status
        .iter()
        .zip(&robot)
        .any(|(s, r)| *s == "lost" && *r == "2"));
}

#[test]
fn drive_refuses_bad_options_and_a_learned_game_of_another_scenario_without_files() {
    let dir = scratch("cli-drive-bad");
    let other = dir.join("other.toml");
    let lq = d3g::scenario::builtin("lq-formation").unwrap().unwrap();
    std::fs::write(&other, lq.text()).unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["--horizon", "500"], "longer than the scenario's horizon"),
        (&["--horizon", "0"], "--horizon"),
        (&["--budget-ms", "0"], "--budget-ms"),
        (&["--kill", "0@999"], "--kill 0@999"),
        (&["--kill", "7@1"], "robots 0..5"),
        (&["--learned", "other.toml"], "another scenario"),
    ];
    for (extra, expect) in cases {
        let mut args = vec!["drive", "swap", "-o", "bad"];
        args.extend_from_slice(extra);
        let out = d3g(&args, &dir);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{extra:?}: {}",
            text(&out.stderr)
        );
        let err = text(&out.stderr);
        assert!(err.contains(expect), "{extra:?}: {err}");
        assert!(!dir.join("bad").exists(), "{extra:?} left files");
    }
}
