//! `d3g bench forward` and `d3g bench learn` on tiny sizes: the files they write, their
//! headers and row counts. No test here asserts a wall-clock time.

mod common;

use common::{assert_nonempty, column, d3g, json, read_csv, run_ok, scratch, text};
use std::path::Path;

/// The machine description and the rows in a benchmark JSON file.
fn check_json(path: &Path, rows: usize) {
    let v: serde_json::Value = json(path);
    let machine = &v["machine"];
    assert!(machine["nproc"].as_u64().unwrap() >= 1, "{machine}");
    assert!(
        machine["date_utc"].as_str().unwrap().ends_with('Z'),
        "{machine}"
    );
    assert!(machine.get("cpu").is_some(), "{machine}");
    assert_eq!(v["rows"].as_array().unwrap().len(), rows, "{v}");
}

#[test]
fn bench_forward_writes_csv_json_and_plots() {
    let dir = scratch("bench-forward");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "forward",
            "--robots",
            "3",
            "--horizon",
            "10",
            "--repeats",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("forward.csv"));
    assert_eq!(
        header,
        [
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
            "runs"
        ]
    );
    // One row per solver at the one size.
    assert_eq!(rows.len(), 3, "{rows:?}");
    let mut solvers = column(&header, &rows, "solver");
    solvers.sort_unstable();
    assert_eq!(solvers, ["best-response", "gradient-play", "newton"]);
    assert!(column(&header, &rows, "robots").iter().all(|&r| r == "3"));
    assert!(column(&header, &rows, "horizon").iter().all(|&h| h == "10"));
    for t in column(&header, &rows, "median_s") {
        let t: f64 = t.parse().unwrap();
        assert!(t.is_finite() && t >= 0.0, "{t}");
    }
    let statuses = column(&header, &rows, "status");
    let k = column(&header, &rows, "solver")
        .iter()
        .position(|&s| s == "newton")
        .unwrap();
    assert_eq!(statuses[k], "converged", "{rows:?}");
    check_json(&out.join("forward.json"), 3);
    assert_nonempty(&out.join("forward.png"));
    assert_nonempty(&out.join("forward.svg"));
    for s in ["newton", "best-response", "gradient-play"] {
        assert!(stdout.contains(s), "{stdout}");
    }
    assert!(stdout.contains("machine:"), "{stdout}");
}

#[test]
fn bench_learn_writes_csv_json_and_plots() {
    let dir = scratch("bench-learn");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "learn",
            "--robots",
            "3",
            "--horizon",
            "10",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("learn.csv"));
    assert_eq!(
        header,
        [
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
            "runs"
        ]
    );
    // Four backward solvers × two gradient modes at the one size.
    assert_eq!(rows.len(), 8, "{rows:?}");
    let backward = column(&header, &rows, "backward");
    let modes = column(&header, &rows, "mode");
    for b in [
        "direct",
        "block-jacobi",
        "network-flow",
        "network-flow-plain",
    ] {
        for g in ["local", "full"] {
            assert!(
                backward.iter().zip(&modes).any(|(&x, &y)| x == b && y == g),
                "{b}/{g} missing: {rows:?}"
            );
        }
    }
    let status = column(&header, &rows, "backward_status");
    let rounds = column(&header, &rows, "backward_rounds");
    for (k, b) in backward.iter().enumerate() {
        if *b == "direct" {
            assert_eq!(status[k], "converged", "{rows:?}");
            assert_eq!(rounds[k], "0");
        }
    }
    check_json(&out.join("learn.json"), 8);
    assert_nonempty(&out.join("learn.png"));
    assert_nonempty(&out.join("learn.svg"));
    assert!(stdout.contains("target (docs/maths.md"), "{stdout}");
}

#[test]
fn bench_learn_skips_network_flow_above_its_size_limit() {
    let dir = scratch("bench-learn-skip");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "learn",
            "--robots",
            "3",
            "--horizon",
            "5",
            "--repeats",
            "1",
            "--backward",
            "network-flow,direct",
            "--modes",
            "full",
            "--network-flow-max-robots",
            "2",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("learn.csv"));
    assert_eq!(column(&header, &rows, "backward"), ["direct"]);
    assert!(
        stdout.contains("skipped: network-flow only up to 2 robots"),
        "{stdout}"
    );
    let v: serde_json::Value = json(&out.join("learn.json"));
    assert_eq!(v["skipped"].as_array().unwrap().len(), 1, "{v}");
}

#[test]
fn bench_refuses_unknown_names() {
    let dir = scratch("bench-bad");
    for args in [
        &["bench", "forward", "--solvers", "simplex"][..],
        &["bench", "forward", "--model", "tank"][..],
        &["bench", "learn", "--backward", "cholesky"][..],
        &["bench", "forward", "--robots", "1"][..],
        &["bench", "cold", "--workloads", "swap99"][..],
    ] {
        let out = d3g(args, &dir);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        assert!(!text(&out.stderr).is_empty(), "{args:?}");
    }
}

#[test]
fn bench_forward_skips_larger_sizes_over_budget() {
    let dir = scratch("bench-forward-budget");
    let out = dir.join("bench");
    // Any solve takes longer than a nanosecond: every size after the first is skipped.
    let stdout = run_ok(
        &[
            "bench",
            "forward",
            "--robots",
            "4,3",
            "--horizon",
            "5",
            "--repeats",
            "2",
            "--solvers",
            "newton",
            "--budget",
            "1e-9",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("forward.csv"));
    assert_eq!(column(&header, &rows, "robots"), ["3"]);
    // The repeats stop once over budget too.
    assert_eq!(column(&header, &rows, "runs"), ["1"]);
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("newton") && l.contains("4 skipped: over budget")),
        "{stdout}"
    );
    let v: serde_json::Value = json(&out.join("forward.json"));
    assert_eq!(v["skipped"][0]["robots"], 4, "{v}");
}

#[test]
fn bench_scale_writes_csv_json_and_plots_with_every_method() {
    let dir = scratch("bench-scale");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "scale",
            "--robots",
            "3",
            "--horizon",
            "5",
            "--repeats",
            "1",
            "--complete-max-robots",
            "3",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("scale.csv"));
    for col in [
        "method",
        "graph",
        "robots",
        "total_median_s",
        "forward_median_s",
        "backward_median_s",
        "messages_per_robot",
        "robot_max_s",
        "robot_mean_s",
        "peak_mib",
        "skipped",
        "note",
    ] {
        assert!(header.iter().any(|h| h == col), "no {col} in {header:?}");
    }
    // Six methods on the k-NN and on the complete graph at the one size.
    assert_eq!(rows.len(), 12, "{rows:?}");
    let methods = column(&header, &rows, "method");
    for m in [
        "d3g-paper",
        "d3g-fast",
        "d3g-newton",
        "gt-irl-dense",
        "gt-irl-sparse",
        "ikkt",
    ] {
        assert_eq!(
            methods.iter().filter(|&&x| x == m).count(),
            2,
            "{m}: {rows:?}"
        );
        assert!(stdout.contains(m), "{stdout}");
    }
    let graphs = column(&header, &rows, "graph");
    assert!(
        graphs.contains(&"knn4") && graphs.contains(&"complete"),
        "{graphs:?}"
    );
    let msgs = column(&header, &rows, "messages_per_robot");
    let robot = column(&header, &rows, "robot_max_s");
    for (k, m) in methods.iter().enumerate() {
        let t: f64 = rows[k][header.iter().position(|h| h == "total_median_s").unwrap()]
            .parse()
            .unwrap();
        assert!(t.is_finite() && t > 0.0, "{m}: {t}");
        if m.starts_with("d3g-paper") || *m == "d3g-fast" {
            assert!(msgs[k].parse::<f64>().unwrap() > 0.0, "{m}: {rows:?}");
            assert!(robot[k].parse::<f64>().unwrap() > 0.0, "{m}: {rows:?}");
        } else if *m != "ikkt" {
            assert_eq!(msgs[k], "", "{m} is centralized: {rows:?}");
        }
    }
    check_json(&out.join("scale.json"), 12);
    for f in [
        "scale.png",
        "scale.svg",
        "scale-robot.png",
        "scale-complete.png",
    ] {
        assert_nonempty(&out.join(f));
    }
    assert!(stdout.contains("machine:"), "{stdout}");
}

#[test]
fn bench_scale_says_why_a_configuration_is_skipped() {
    let dir = scratch("bench-scale-skip");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "scale",
            "--robots",
            "3",
            "--horizon",
            "5",
            "--repeats",
            "1",
            "--complete-max-robots",
            "0",
            "--methods",
            "d3g-paper,gt-irl-dense,ikkt",
            "--network-flow-memory-gib",
            "0.000001",
            "--dense-memory-gib",
            "0.000001",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let (header, rows) = read_csv(&out.join("scale.csv"));
    assert_eq!(rows.len(), 3, "{rows:?}");
    let skipped = column(&header, &rows, "skipped");
    let methods = column(&header, &rows, "method");
    for (m, s) in methods.iter().zip(&skipped) {
        match *m {
            "d3g-paper" => assert!(s.contains("Z_i is the size of the whole system"), "{s}"),
            "gt-irl-dense" => assert!(s.contains("dense A"), "{s}"),
            _ => assert_eq!(*s, ""),
        }
    }
    assert!(stdout.contains("out of memory estimate"), "{stdout}");
}

#[test]
fn bench_scale_refuses_bad_arguments() {
    let dir = scratch("bench-scale-bad");
    for args in [
        &["bench", "scale", "--robots", "1"][..],
        &["bench", "scale", "--methods", "nope"][..],
        &["bench", "scale", "--budget", "0"][..],
        &["bench", "loss", "--backward", "nope"][..],
    ] {
        let out = d3g(args, &dir);
        let err = text(&out.stderr);
        assert!(
            matches!(out.status.code(), Some(c) if c != 0),
            "{args:?}: {err}"
        );
        assert!(err.contains("invalid value"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn bench_loss_skips_unknown_scenarios_with_a_message() {
    let dir = scratch("bench-loss");
    let out = dir.join("bench");
    let stdout = run_ok(
        &[
            "bench",
            "loss",
            "lq-formation",
            "no-such-scenario",
            "--iters",
            "2",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    assert!(
        stdout.contains("no-such-scenario: not a built-in scenario"),
        "{stdout}"
    );
    let v: serde_json::Value = json(&out.join("loss.json"));
    assert_eq!(v["scenarios"].as_array().unwrap().len(), 1);
    assert_eq!(v["skipped"].as_array().unwrap().len(), 1);
    let s = &v["scenarios"][0];
    assert_eq!(s["d3g"]["loss"].as_array().unwrap().len(), 3, "{s}");
    assert!(s["ikkt"]["param_error"].as_f64().unwrap() < 1e-6, "{s}");
    let (header, rows) = read_csv(&out.join("loss-lq-formation.csv"));
    assert_eq!(rows.len(), 3);
    for col in [
        "iteration",
        "d3g_loss",
        "d3g_param_error",
        "ikkt_loss",
        "ikkt_param_error",
    ] {
        assert!(header.iter().any(|h| h == col), "no {col} in {header:?}");
    }
    assert_nonempty(&out.join("loss-lq-formation.png"));
    assert_nonempty(&out.join("loss-lq-formation.svg"));

    // A scenario file by path; its name comes from the file.
    let (_, text) = d3g::scenario::builtins()
        .into_iter()
        .find(|(n, _)| *n == "lq-formation")
        .unwrap();
    let file = dir.join("mine.toml");
    std::fs::write(
        &file,
        text.replace("name = \"lq-formation\"", "name = \"mine\""),
    )
    .unwrap();
    run_ok(
        &[
            "bench",
            "loss",
            "mine.toml",
            "--iters",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    assert_nonempty(&out.join("loss-mine.png"));
}

#[test]
fn bench_cold_writes_csv_json_and_text() {
    let dir = scratch("bench-cold");
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let stdout = run_ok(
        &[
            "bench",
            "cold",
            "--workloads",
            "payload-best-response",
            "--repeats",
            "1",
            "--out",
            o,
        ],
        &dir,
    );
    assert!(stdout.contains("payload-best-response"), "{stdout}");
    let (header, rows) = read_csv(&out.join("cold.csv"));
    assert_eq!(rows.len(), 2, "zero and model starts");
    for col in [
        "workload",
        "start",
        "status",
        "iterations",
        "median_s",
        "before",
        "target",
    ] {
        assert!(header.iter().any(|h| h == col), "no {col} in {header:?}");
    }
    assert_eq!(column(&header, &rows, "start"), ["zero", "model"]);
    check_json(&out.join("cold.json"), 2);
    assert_nonempty(&out.join("cold.txt"));
}

#[test]
fn bench_drive_writes_csv_json_and_table() {
    let dir = scratch("bench-drive");
    let out = dir.join("bench");
    let o = out.to_str().unwrap();
    let stdout = run_ok(
        &[
            "bench",
            "drive",
            "--workloads",
            "swap",
            "--steps",
            "3",
            "--repeats",
            "1",
            "--replanners",
            "local",
            "-o",
            o,
        ],
        &dir,
    );
    assert!(stdout.contains("swap"), "{stdout}");
    let (header, rows) = read_csv(&out.join("drive.csv"));
    assert_eq!(rows.len(), 1, "{rows:?}");
    for col in [
        "workload",
        "replanner",
        "steps",
        "p50_ms",
        "p95_ms",
        "p99_ms",
        "max_ms",
        "messages_per_step",
        "misses",
        "real_time_factor",
    ] {
        assert!(header.iter().any(|h| h == col), "no {col} in {header:?}");
    }
    assert_eq!(column(&header, &rows, "workload"), ["swap"]);
    assert_eq!(column(&header, &rows, "replanner"), ["local"]);
    assert_eq!(column(&header, &rows, "steps"), ["3"]);
    assert_eq!(column(&header, &rows, "robots"), ["6"]);
    for c in ["p50_ms", "p99_ms", "real_time_factor"] {
        let v: f64 = column(&header, &rows, c)[0].parse().unwrap();
        assert!(v.is_finite() && v >= 0.0, "{c} = {v}");
    }
    check_json(&out.join("drive.json"), 1);
    let table = std::fs::read_to_string(out.join("drive.txt")).unwrap();
    assert!(
        table.contains("local") && table.contains("machine:"),
        "{table}"
    );
}
