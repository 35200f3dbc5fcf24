//! Tied parameters on the command line: a scenario's `[learning] tie` learned by robot
//! processes (`--transport zenoh`) writes what the in-process team writes, and
//! `d3g learn-joint` learns two scenarios together with a shared parameter.

mod common;

use common::{d3g, json, ok, read_csv, run_ok, scratch, text};
use std::path::Path;

fn lq_text() -> String {
    ::d3g::scenario::builtins()
        .into_iter()
        .find(|(n, _)| *n == "lq-formation")
        .unwrap()
        .1
        .to_string()
}

/// lq-formation with a shorter horizon, another graph and ties.
fn scenario(dir: &Path, file: &str, horizon: usize, graph: &str, ties: &str) {
    let t = lq_text()
        .replacen("horizon = 50", &format!("horizon = {horizon}"), 1)
        .replacen("kind = \"path\"", &format!("kind = \"{graph}\""), 1);
    std::fs::write(dir.join(file), format!("{t}{ties}")).unwrap();
}

#[test]
fn tied_learning_over_processes_writes_what_in_process_learning_writes() {
    let dir = scratch("ties-proc");
    scenario(
        &dir,
        "tied.toml",
        20,
        "path",
        "tie = [\"goal.weight\", { param = \"formation.weight\", robots = [1, 3] }]\n",
    );
    run_ok(
        &["demo", "tied.toml", "--count", "2", "-o", "demos.csv"],
        &dir,
    );
    let mut files = Vec::new();
    for (out, transport) in [("inproc", "in-process"), ("zenoh", "zenoh")] {
        let o = d3g(
            &[
                "learn",
                "tied.toml",
                "--demos",
                "demos.csv",
                "--solver",
                "best-response",
                "--backward",
                "block-jacobi",
                "--iters",
                "3",
                "-o",
                out,
                "--transport",
                transport,
                "--timeout",
                "20",
                "-q",
            ],
            &dir,
        );
        assert!(
            matches!(o.status.code(), Some(0 | 2)),
            "{transport}: {}",
            text(&o.stderr)
        );
        let toml = std::fs::read_to_string(dir.join(out).join("learned.toml")).unwrap();
        let mut record = json(&dir.join(out).join("learn.json"));
        record.as_object_mut().unwrap().remove("timing");
        record.as_object_mut().unwrap().remove("files");
        files.push((toml, record["parameters"].clone()));
    }
    assert!(files[0].0 == files[1].0, "learned.toml differs");
    assert_eq!(files[0].1, files[1].1, "learned parameters differ");
    // Every robot's copy of the tied goal weight learned the same value.
    let params = files[1].1.as_array().unwrap();
    let goal: Vec<f64> = params
        .iter()
        .filter(|p| p["name"] == "goal.weight")
        .map(|p| p["learned"].as_f64().unwrap())
        .collect();
    assert_eq!(goal.len(), 4);
    assert!(
        goal.iter().all(|&v| v.to_bits() == goal[0].to_bits()),
        "{goal:?}"
    );
    assert_ne!(goal[0], 0.5, "learning moved the shared value");
}

#[test]
fn learn_joint_learns_two_scenarios_with_a_shared_parameter() {
    let dir = scratch("ties-joint");
    scenario(&dir, "a.toml", 20, "path", "tie = [\"formation.weight\"]\n");
    scenario(&dir, "b.toml", 15, "complete", "");
    std::fs::write(
        dir.join("study.toml"),
        "share = [\"goal.weight\"]\n\n[[game]]\nscenario = \"a.toml\"\nname = \"a\"\n\n\
         [[game]]\nscenario = \"b.toml\"\nname = \"b\"\n\n[learning]\niters = 40\n",
    )
    .unwrap();
    let out = d3g(&["learn-joint", "study.toml", "-o", "res"], &dir);
    ok(&out, "d3g learn-joint");
    assert!(
        text(&out.stdout).contains("shared goal.weight"),
        "{}",
        text(&out.stdout)
    );
    let res = dir.join("res");
    for f in [
        "shared.csv",
        "parameters.csv",
        "history.csv",
        "joint.json",
        "a/learned.toml",
        "b/learned.toml",
    ] {
        assert!(res.join(f).is_file(), "no {f}");
    }
    let (h, rows) = read_csv(&res.join("shared.csv"));
    assert_eq!(h, ["name", "copies", "init", "learned", "truth"]);
    let goal = rows.iter().find(|r| r[0] == "goal.weight").unwrap();
    assert_eq!(
        goal[1].split(' ').count(),
        8,
        "4 robots of each game: {}",
        goal[1]
    );
    assert_eq!(goal[4], "1.0", "the common truth");
    let learned: f64 = goal[3].parse().unwrap();
    assert!((learned - 1.0).abs() < 1e-3, "shared goal.weight {learned}");
    assert!(rows
        .iter()
        .any(|r| r[0] == "formation.weight" && r[1].split(' ').count() == 4));
    let (h, rows) = read_csv(&res.join("parameters.csv"));
    let col = |n: &str| h.iter().position(|c| c == n).unwrap();
    let copies: Vec<&str> = rows
        .iter()
        .filter(|r| r[col("parameter")] == "goal.weight")
        .map(|r| r[col("learned")].as_str())
        .collect();
    assert_eq!(copies.len(), 8);
    assert!(copies.iter().all(|&v| v == copies[0]));
    let j = json(&res.join("joint.json"));
    assert!(j["final_loss"].as_f64().unwrap() < j["initial_loss"].as_f64().unwrap() / 10.0);
    // The learned scenario parses back with the shared value in every robot.
    let back = ::d3g::scenario::parse(
        &std::fs::read_to_string(res.join("b/learned.toml")).unwrap(),
        "b/learned.toml",
    )
    .unwrap();
    for r in &back.game.robots {
        let k = r.param_index("goal.weight").unwrap();
        assert_eq!(format!("{:?}", r.params[k].value), copies[0]);
    }
}

#[test]
fn learn_joint_refuses_a_bad_study_with_the_key() {
    let dir = scratch("ties-joint-bad");
    scenario(&dir, "a.toml", 10, "path", "");
    let cases = [
        (
            "share = [\"goal.wieght\"]\n[[game]]\nscenario = \"a.toml\"\n",
            "share: shared parameter `goal.wieght`",
        ),
        (
            "[[game]]\nscenario = \"a.toml\"\ndemo = \"x.csv\"\n",
            "game[0].demo: unknown key",
        ),
        (
            "[[game]]\nscenario = \"a.toml\"\n[learning]\ntie = [\"goal.weight\"]\n",
            "learning.tie",
        ),
        ("[[game]]\nscenario = \"missing.toml\"\n", "missing.toml"),
    ];
    for (study, want) in cases {
        std::fs::write(dir.join("s.toml"), study).unwrap();
        let o = d3g(&["learn-joint", "s.toml", "-o", "res"], &dir);
        assert_eq!(o.status.code(), Some(1), "{study}");
        let err = text(&o.stderr);
        assert!(err.contains(want), "{study}: {err}");
    }
}
