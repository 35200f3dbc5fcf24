//! The paper's experiments end to end: `d3g run all` on the five built-in experiments, and
//! the numbers each report.json must show (issue: learning reduces the total loss at least
//! 100x from noisy demonstrations; the generalisation run keeps every pairwise distance above
//! the sum of the two footprint radii, every robot outside every obstacle, and the payload
//! above its clearance). No timing is asserted.

mod common;

use common::{d3g, json, scratch, text};
use serde_json::Value;

/// The experiments `d3g run all` runs (the library's list).
use ::d3g::pipeline::EXPERIMENTS;

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{} is not a number: {x}", path.join(".")))
}

#[test]
fn run_all_learns_every_experiment_and_generalises_safely() {
    let dir = scratch("exp-all");
    let out = d3g(&["run", "all", "--out", "res"], &dir);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(
        out.status.code(),
        Some(0),
        "d3g run all\nstdout: {stdout}\nstderr: {stderr}"
    );
    let res = dir.join("res");
    let summary = std::fs::read_to_string(res.join("summary.md")).expect("summary.md");
    for &name in EXPERIMENTS {
        assert!(summary.contains(&format!("| {name} |")), "{summary}");
        let d = res.join(name);
        for f in ["learn.png", "generalize.png", "loss.png"] {
            let bytes = std::fs::read(d.join(f)).unwrap_or_else(|e| panic!("{name}/{f}: {e}"));
            assert_eq!(&bytes[..4], b"\x89PNG", "{name}/{f}");
        }
        let gif = std::fs::read(d.join("motion.gif")).expect("motion.gif");
        assert_eq!(&gif[..6], b"GIF89a", "{name}/motion.gif");
        let report: Value = json(&d.join("report.json"));
        let drop = num(&report, &["loss_drop"]);
        assert!(drop >= 100.0, "{name}: loss drop {drop} < 100");
        assert!(
            num(&report, &["learning", "demos", "generated", "noise"]) > 0.0,
            "{name}: the demonstrations must be noisy"
        );
        assert_eq!(report["converged"], Value::Bool(true), "{name}: {report}");
        let g = &report["generalize"]["motion"];
        assert_eq!(g["status"], "converged", "{name}");
        let pair = &g["closest_pair"];
        let margin = num(pair, &["distance"]) - num(pair, &["footprints"]);
        assert!(
            margin > 0.0 && g["collision_free"] == Value::Bool(true),
            "{name}: robots {} come {:.3} m close, footprints need {:.3} m",
            pair["robots"],
            num(pair, &["distance"]),
            num(pair, &["footprints"])
        );
        if !g["obstacle_clearance"].is_null() {
            let c = num(g, &["obstacle_clearance", "clearance"]);
            assert!(c > 0.0, "{name}: a robot enters an obstacle ({c} m)");
        }
        if name == "payload" {
            let h = num(g, &["payload", "height"]);
            let c = num(g, &["payload", "clearance"]);
            assert!(h > c, "{name}: payload {h} m under its clearance {c} m");
        }
    }
    // The generalisation scenes are the new ones the issue asks for.
    let robots = |name: &str| -> f64 {
        num(
            &json(&res.join(name).join("report.json")),
            &["generalize", "robots"],
        )
    };
    assert_eq!(robots("swap"), 16.0);
    assert_eq!(robots("formation-hetero"), 8.0);
    assert_eq!(robots("quadrotor-line"), 6.0);
}
