//! Reliability of the `d3g` binary (issue 12): huge sizes, infeasible starts, failed
//! learning steps, demonstrations that fail, options that do not apply, and output folders
//! under SIGKILL and concurrent runs. No test sleeps a fixed time waiting for a process:
//! they poll with deadlines.

mod common;

use common::{d3g, json, read_csv, scratch, text};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn builtin_text(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenarios")
            .join(format!("{name}.toml")),
    )
    .unwrap()
}

fn code(out: &Output) -> Option<i32> {
    out.status.code()
}

fn streams(out: &Output) -> String {
    format!(
        "stdout: {}\nstderr: {}",
        text(&out.stdout),
        text(&out.stderr)
    )
}

#[test]
fn huge_horizons_are_refused_with_the_estimate() {
    let dir = scratch("rel-huge");
    for h in ["1000000000", "9223372036854775807"] {
        let file = dir.join(format!("h{h}.toml"));
        std::fs::write(
            &file,
            builtin_text("lq-formation").replace("horizon = 50", &format!("horizon = {h}")),
        )
        .unwrap();
        let out = d3g(&["solve", file.to_str().unwrap()], &dir);
        let err = text(&out.stderr);
        assert_eq!(code(&out), Some(1), "{}", streams(&out));
        assert!(
            err.contains(&format!("horizon = {h}"))
                && err.contains("memory limit")
                && err.contains("D3G_MEMORY_LIMIT"),
            "{err}"
        );
    }
}

#[test]
fn the_memory_limit_can_be_set_and_a_bad_one_is_refused() {
    let dir = scratch("rel-limit");
    let out = Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args(["solve", "--out", "o"])
        .env("D3G_MEMORY_LIMIT", "1k")
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(
        text(&out.stderr).contains("memory limit 1.0 kB"),
        "{}",
        streams(&out)
    );
    let out = Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args(["solve", "--out", "o"])
        .env("D3G_MEMORY_LIMIT", "lots")
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(text(&out.stderr).contains("D3G_MEMORY_LIMIT = `lots`"));
}

#[test]
fn a_huge_demonstration_count_is_refused() {
    let dir = scratch("rel-count");
    let out = d3g(&["demo", "--count", "100000000", "-o", "d.csv"], &dir);
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(
        text(&out.stderr).contains("100000000 demonstrations are too many"),
        "{}",
        streams(&out)
    );
    assert!(!dir.join("d.csv").exists());
}

#[test]
fn an_infeasible_start_is_named_before_solving() {
    let dir = scratch("rel-infeasible");
    let text_swap = builtin_text("swap");
    let x0: Vec<&str> = text_swap
        .lines()
        .filter(|l| l.trim_start().starts_with("x0 ="))
        .collect();
    let file = dir.join("same.toml");
    std::fs::write(&file, text_swap.replacen(x0[1], x0[0], 1)).unwrap();
    let out = d3g(&["solve", "same.toml", "--out", "o"], &dir);
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    let err = text(&out.stderr);
    assert!(
        err.contains("infeasible start") && err.contains("robots 0 and 1 start"),
        "{err}"
    );
}

#[test]
fn sweep_with_newton_warns() {
    let dir = scratch("rel-sweep");
    let out = d3g(&["solve", "--sweep", "colored", "--out", "o"], &dir);
    assert_eq!(code(&out), Some(0), "{}", streams(&out));
    assert!(
        text(&out.stderr)
            .contains("warning: --sweep colored only affects newton's best-response warm-up"),
        "{}",
        streams(&out)
    );
    let out = d3g(
        &[
            "solve",
            "--sweep",
            "colored",
            "--solver",
            "best-response",
            "--out",
            "o",
        ],
        &dir,
    );
    assert!(!text(&out.stderr).contains("warning"), "{}", streams(&out));
}

/// Demonstrations of lq-formation in `dir/demos.<ext>`.
fn demos(dir: &Path, ext: &str) -> String {
    let name = format!("demos.{ext}");
    let out = d3g(&["demo", "lq-formation", "-o", &name], dir);
    assert_eq!(code(&out), Some(0), "{}", streams(&out));
    name
}

#[test]
fn a_step_that_breaks_the_solver_is_rejected_and_the_last_good_parameters_kept() {
    let dir = scratch("rel-reject");
    let demos = demos(&dir, "csv");
    // Weights near 1e302 after the first step: the robots' own factorisations in
    // best-response overflow (‖K‖ NaN). newton's joint LU, eliminating stage by stage,
    // solves this linear-quadratic game even there.
    let out = d3g(
        &[
            "learn",
            "--demos",
            &demos,
            "--solver",
            "best-response",
            "--optimizer",
            "gd",
            "--grad",
            "full",
            "--lr",
            "1e300",
            "--iters",
            "3",
            "-o",
            "o",
        ],
        &dir,
    );
    assert_eq!(code(&out), Some(2), "{}", streams(&out));
    let learn = json(&dir.join("o/learn.json"));
    // The first step and its 10 halvings (the safe rule's budget; 1e300 / 1024 still
    // breaks the solve).
    assert_eq!(learn["status"]["rejected_iterations"], 11, "{learn}");
    assert_eq!(
        learn["status"]["rejected_by"]["solver_failure"], 11,
        "{learn}"
    );
    assert_eq!(learn["stop"], "solver_failure");
    assert!(
        text(&out.stdout).contains("rejected steps: 11"),
        "{}",
        streams(&out)
    );
    assert!(
        text(&out.stderr).contains("the last good parameters"),
        "{}",
        streams(&out)
    );
    // learned = init, and no record of a failed evaluation in the history.
    for p in learn["parameters"].as_array().unwrap() {
        assert_eq!(p["learned"], p["init"], "{p}");
    }
    let (_, rows) = read_csv(&dir.join("o/history.csv"));
    assert_eq!(rows.len(), 1);
    let toml = std::fs::read_to_string(dir.join("o/learned.toml")).unwrap();
    assert!(!toml.contains("e300") && !toml.contains("e+300"), "{toml}");
}

#[test]
fn a_json_step_length_other_than_the_scenarios_is_refused() {
    let dir = scratch("rel-dt");
    let demos = demos(&dir, "json");
    let path = dir.join(&demos);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["dt"] = serde_json::json!(0.5);
    std::fs::write(&path, v.to_string()).unwrap();
    let out = d3g(
        &["learn", "--demos", &demos, "--iters", "1", "-o", "o"],
        &dir,
    );
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(
        text(&out.stderr).contains("dt: 0.5, expected 0.1"),
        "{}",
        streams(&out)
    );
}

#[test]
fn a_demonstration_whose_solve_fails_is_named() {
    // One state cell of demonstration 0 is 1e308: its loss is not finite.
    let dir = scratch("rel-demo-fails");
    let demos = demos(&dir, "csv");
    let path = dir.join(&demos);
    let body = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = body.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[2].split(',').map(String::from).collect();
    cells[3] = "1e308".into();
    lines[2] = cells.join(",");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let out = d3g(
        &["learn", "--demos", &demos, "--iters", "2", "-o", "o"],
        &dir,
    );
    assert_eq!(code(&out), Some(2), "{}", streams(&out));
    let err = text(&out.stderr);
    assert!(err.contains("demonstration 0:"), "{err}");
    let learn = json(&dir.join("o/learn.json"));
    assert_eq!(learn["status"]["failed_demos"][0]["demo"], 0, "{learn}");
}

#[test]
fn learn_caps_its_forward_and_backward_work() {
    let dir = scratch("rel-caps");
    let demos = demos(&dir, "csv");
    let out = d3g(
        &[
            "learn",
            "--demos",
            &demos,
            "--iters",
            "1",
            "--max-iters",
            "7",
            "--max-rounds",
            "11",
            "--backward",
            "block-jacobi",
            "-o",
            "o",
        ],
        &dir,
    );
    assert!(matches!(code(&out), Some(0 | 2)), "{}", streams(&out));
    let learn = json(&dir.join("o/learn.json"));
    assert_eq!(learn["settings"]["forward_max_iters"], 7, "{learn}");
    assert_eq!(learn["settings"]["backward_max_rounds"], 11, "{learn}");
    // Defaults: the method that works, bounded network-flow and gradient-play.
    let out = d3g(
        &["learn", "--demos", &demos, "--iters", "0", "-o", "p"],
        &dir,
    );
    assert_eq!(code(&out), Some(0), "{}", streams(&out));
    let learn = json(&dir.join("p/learn.json"));
    assert_eq!(learn["settings"]["grad"], "local", "{learn}");
    assert_eq!(learn["settings"]["optimizer"], "gauss-newton", "{learn}");
    let out = d3g(
        &[
            "learn", "--demos", &demos, "--iters", "0", "--grad", "full", "-o", "q",
        ],
        &dir,
    );
    assert_eq!(code(&out), Some(0), "{}", streams(&out));
    assert_eq!(
        json(&dir.join("q/learn.json"))["settings"]["optimizer"],
        "adam"
    );
}

// ---- output folders under SIGKILL and concurrent runs ----

/// Waits until `done()` or the deadline; returns whether it happened.
fn poll(deadline: Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < deadline {
        if done() {
            return true;
        }
        std::thread::yield_now();
        std::thread::sleep(Duration::from_millis(5));
    }
    done()
}

/// The run id of an output folder: learn.json's and report.json's demos and iterations
/// must agree with demos.csv, else the set is mixed.
fn consistent_set(dir: &Path) -> Option<String> {
    if !dir.exists() {
        return None;
    }
    let learn = json(&dir.join("learn.json"));
    let report = json(&dir.join("report.json"));
    let demos = std::fs::read_to_string(dir.join("demos.csv")).unwrap();
    let id = format!("{}", learn["demos"]["generated"]["noise"]);
    assert_eq!(
        format!("{}", report["learning"]["demos"]["generated"]["noise"]),
        id,
        "report.json and learn.json of different runs in {dir:?}"
    );
    assert_eq!(
        learn["iterations"], report["learning"]["iterations"],
        "report.json and learn.json of different runs"
    );
    Some(format!("{id}/{}", demos.len()))
}

fn run_cmd(dir: &Path, noise: &str, iters: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_d3g"));
    c.args([
        "run",
        "lq-formation",
        "--noise",
        noise,
        "--iters",
        iters,
        "-q",
        "-o",
        "out",
    ])
    .current_dir(dir)
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

/// The staging folder of a run writing `dir/out`, if there is one.
fn staging(dir: &Path) -> Option<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().contains(".partial-"))
        .map(|e| e.path())
}

fn stray_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        // The lock file stays (an advisory lock on it is what excludes a second run).
        .filter(|n| n != "out" && !n.ends_with(".lock"))
        .collect()
}

#[test]
fn sigkill_during_run_leaves_the_earlier_set_or_the_new_one() {
    let dir = scratch("rel-kill");
    let first = run_cmd(&dir, "0.001", "2").output().unwrap();
    assert_eq!(first.status.code(), Some(0), "{}", text(&first.stderr));
    let before = consistent_set(&dir.join("out")).expect("a first run");
    // Kill a second run at several points of its life, found by polling: right away, once
    // its staging folder exists (learning), once it holds learned.toml (writing the
    // learning files), once it holds report.json (writing the last files).
    for wait_for in [None, Some(""), Some("learned.toml"), Some("report.json")] {
        let mut child = run_cmd(&dir, "0.002", "30").spawn().unwrap();
        if let Some(file) = wait_for {
            poll(Duration::from_secs(120), || {
                staging(&dir).is_some_and(|s| file.is_empty() || s.join(file).exists())
                    || child.try_wait().unwrap().is_some()
            });
        }
        let _ = child.kill();
        let _ = child.wait();
        // Killed within the renames (each file is replaced by one rename): the staging
        // folder holds its manifest, and the next writer finishes the set first.
        let mid_commit = staging(&dir).is_some_and(|s| s.join(".d3g-manifest").exists());
        if mid_commit {
            let out = run_cmd(&dir, "0.002", "0").output().unwrap();
            assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        }
        let now = consistent_set(&dir.join("out")).expect("a complete set");
        assert!(
            now == before || now.starts_with("0.002"),
            "neither the old set nor the new one: {now} vs {before}"
        );
        let before_after = now;
        // A later run finishes or cleans the dead run's staging folder.
        let out = run_cmd(&dir, "0.001", "2").output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
        assert!(
            stray_files(&dir).is_empty(),
            "left behind: {:?} (after {before_after})",
            stray_files(&dir)
        );
    }
}

#[test]
fn two_runs_into_one_folder_do_not_mix() {
    let dir = scratch("rel-concurrent");
    for _ in 0..3 {
        let a = run_cmd(&dir, "0.001", "3").spawn().unwrap();
        let b = run_cmd(&dir, "0.002", "3").spawn().unwrap();
        let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let codes = (a.status.code(), b.status.code());
        // Either both ran one after the other, or one was refused clearly.
        for out in [&a, &b] {
            if out.status.code() == Some(1) {
                assert!(
                    text(&out.stderr).contains("is being written by another d3g run"),
                    "{}",
                    text(&out.stderr)
                );
            } else {
                assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
            }
        }
        assert!(codes.0 == Some(0) || codes.1 == Some(0), "{codes:?}");
        consistent_set(&dir.join("out")).expect("a complete set");
        assert!(stray_files(&dir).is_empty(), "{:?}", stray_files(&dir));
    }
}

// ---- `d3g solve`'s files: one set among the folder's other files ----

const SOLVE_SET: [&str; 4] = [
    "trajectory.csv",
    "solution.json",
    "trajectories.png",
    "trajectories.svg",
];

/// The scenario whose solve set `dir` holds: its csv and plots must be byte-equal to one
/// reference solve (`refs`: scenario name, folder), and solution.json must name it.
fn solve_set_of(dir: &Path, refs: &[(&str, std::path::PathBuf)]) -> String {
    let record = json(&dir.join("solution.json"));
    let name = record["scenario"].as_str().unwrap().to_string();
    let (_, reference) = refs
        .iter()
        .find(|(n, _)| *n == name)
        .unwrap_or_else(|| panic!("solution.json of an unknown scenario {name}"));
    for f in &SOLVE_SET[..] {
        if *f != "solution.json" {
            assert!(
                std::fs::read(dir.join(f)).unwrap() == std::fs::read(reference.join(f)).unwrap(),
                "{f} in {dir:?} is not {name}'s: a mixed set"
            );
        }
    }
    name
}

/// Hidden entries other than d3g's manifests (which stay: they name d3g's files).
fn hidden_entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && !n.starts_with(".d3g-manifest"))
        .collect()
}

fn references(dir: &Path) -> Vec<(&'static str, std::path::PathBuf)> {
    ["swap", "lq-formation"]
        .into_iter()
        .map(|s| {
            let out = d3g(&["solve", s, "--out", &format!("ref-{s}")], dir);
            assert_eq!(code(&out), Some(0), "{}", streams(&out));
            (s, dir.join(format!("ref-{s}")))
        })
        .collect()
}

#[test]
fn a_solve_that_fails_while_writing_leaves_the_earlier_solves_files() {
    let dir = scratch("rel-solve-fail");
    let refs = references(&dir);
    let solve = |s: &str| d3g(&["solve", s, "--out", "o"], &dir);
    assert_eq!(code(&solve("lq-formation")), Some(0));
    // A folder where a plot goes (the user's: d3g did not make it): refused before any
    // work; with --force the new set cannot be put in place, and nothing moves.
    std::fs::remove_file(dir.join("o/trajectories.png")).unwrap();
    std::fs::create_dir(dir.join("o/trajectories.png")).unwrap();
    let out = solve("swap");
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(
        text(&out.stderr).contains("holds files d3g did not write (`trajectories.png`)"),
        "{}",
        streams(&out)
    );
    let out = d3g(&["solve", "swap", "--out", "o", "--force"], &dir);
    assert_eq!(code(&out), Some(1), "{}", streams(&out));
    assert!(
        text(&out.stderr).contains("`o/trajectories.png` is a folder; nothing in `o` was changed"),
        "{}",
        streams(&out)
    );
    for f in ["trajectory.csv", "trajectories.svg"] {
        assert!(
            std::fs::read(dir.join("o").join(f)).unwrap()
                == std::fs::read(refs[1].1.join(f)).unwrap(),
            "{f} was changed by the failed solve"
        );
    }
    assert_eq!(
        json(&dir.join("o/solution.json"))["scenario"],
        "lq-formation"
    );
    assert!(
        hidden_entries(&dir.join("o")).is_empty(),
        "{:?}",
        hidden_entries(&dir.join("o"))
    );
    std::fs::remove_dir(dir.join("o/trajectories.png")).unwrap();
    assert_eq!(code(&solve("swap")), Some(0));
    assert_eq!(solve_set_of(&dir.join("o"), &refs), "swap");
}

#[test]
fn two_solves_into_one_folder_never_mix_and_keep_a_runs_files() {
    let dir = scratch("rel-solve-concurrent");
    let refs = references(&dir);
    let spawn = |s: &str| {
        Command::new(env!("CARGO_BIN_EXE_d3g"))
            .args(["solve", s, "--out", "o"])
            .current_dir(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    for _ in 0..5 {
        let (a, b) = (spawn("swap"), spawn("lq-formation"));
        for out in [a.wait_with_output().unwrap(), b.wait_with_output().unwrap()] {
            if out.status.code() == Some(1) {
                assert!(
                    text(&out.stderr).contains("is being written by another d3g run"),
                    "{}",
                    text(&out.stderr)
                );
            } else {
                assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
            }
        }
        solve_set_of(&dir.join("o"), &refs);
        assert!(hidden_entries(&dir.join("o")).is_empty());
    }
    // SIGKILL while the set is being written: the earlier set or the new one.
    for wait_for_staging in [false, true] {
        let before = solve_set_of(&dir.join("o"), &refs);
        let other = if before == "swap" {
            "lq-formation"
        } else {
            "swap"
        };
        let mut child = spawn(other);
        if wait_for_staging {
            poll(Duration::from_secs(60), || {
                staging(&dir).is_some() || child.try_wait().unwrap().is_some()
            });
        }
        let _ = child.kill();
        let _ = child.wait();
        let now = solve_set_of(&dir.join("o"), &refs);
        assert!(now == before || now == other);
    }
    // A run into the folder replaces its own set and keeps the solve's; a solve after it
    // leaves the run's files.
    let out = d3g(
        &["run", "lq-formation", "--iters", "1", "-q", "-o", "o"],
        &dir,
    );
    assert_eq!(code(&out), Some(0), "{}", streams(&out));
    let solved = solve_set_of(&dir.join("o"), &refs);
    let learned = std::fs::read(dir.join("o/learned.toml")).unwrap();
    let other = if solved == "swap" {
        "lq-formation"
    } else {
        "swap"
    };
    assert_eq!(code(&d3g(&["solve", other, "--out", "o"], &dir)), Some(0));
    assert_eq!(solve_set_of(&dir.join("o"), &refs), other);
    assert_eq!(std::fs::read(dir.join("o/learned.toml")).unwrap(), learned);
    assert!(dir.join("o/report.json").exists() && dir.join("o/learn.json").exists());
    assert!(hidden_entries(&dir.join("o")).is_empty());
}
