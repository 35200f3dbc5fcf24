//! `d3g tracks learn` and `d3g tracks predict` end to end on small slices of the real
//! scenes (seconds): the files, the metrics' keys, the learned loss below the initial one,
//! and clear errors for bad track and model files.

mod common;
use common::{d3g, json, read_csv, run_ok, scratch, text};
use std::path::{Path, PathBuf};

fn slice(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/pedestrians/slices")
        .join(name)
}

#[test]
fn learn_then_predict_on_slices() {
    let dir = scratch("tracks-e2e");
    let (zara, hotel, students) = (
        slice("zara01_head.txt"),
        slice("hotel_head.txt"),
        slice("students003_part.txt"),
    );
    run_ok(
        &[
            "tracks",
            "learn",
            zara.to_str().unwrap(),
            hotel.to_str().unwrap(),
            "-o",
            "model",
            "--iterations",
            "4",
            "--max-windows",
            "4",
        ],
        &dir,
    );
    let learn = json(&dir.join("model/learn.json"));
    let history = learn["history"].as_array().unwrap();
    assert_eq!(history.len(), 5);
    let first = history[0]["loss"].as_f64().unwrap();
    let best = history
        .iter()
        .map(|h| h["loss"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    assert!(
        best < first,
        "learning lowers the training loss: {first} → {best}"
    );
    assert_eq!(learn["windows"], 8);
    let (header, rows) = read_csv(&dir.join("model/history.csv"));
    assert_eq!(header[..3], ["iteration", "loss", "failed"]);
    assert_eq!(rows.len(), 5);

    let out = run_ok(
        &[
            "tracks",
            "predict",
            students.to_str().unwrap(),
            "--model",
            "model/learned.toml",
            "-o",
            "pred",
        ],
        &dir,
    );
    assert!(out.contains("constant velocity ADE"), "{out}");
    let m = json(&dir.join("pred/metrics.json"));
    for key in ["ade", "fde"] {
        let v = m[key].as_f64().unwrap();
        let cv = m["constant_velocity"][key].as_f64().unwrap();
        assert!(
            v.is_finite() && v > 0.0 && cv.is_finite() && cv > 0.0,
            "{key}: {v} {cv}"
        );
    }
    assert_eq!(m["windows"], 10);
    let people = m["people"].as_u64().unwrap() as usize;
    let (header, rows) = read_csv(&dir.join("pred/predictions.csv"));
    assert_eq!(
        header,
        [
            "window",
            "start_frame",
            "person",
            "step",
            "x",
            "y",
            "true_x",
            "true_y",
            "cv_x",
            "cv_y"
        ]
    );
    assert_eq!(
        rows.len(),
        people * 12,
        "12 predicted steps per person of every window"
    );
    assert!(
        std::fs::metadata(dir.join("pred/windows.png"))
            .unwrap()
            .len()
            > 10_000
    );
}

#[test]
fn bad_track_and_model_files_are_refused_clearly() {
    let dir = scratch("tracks-errors");
    std::fs::write(dir.join("cut.txt"), "0\t1\t1.0\t2.0\n10\t1\t1.0\n").unwrap();
    let out = d3g(&["tracks", "learn", "cut.txt", "-o", "m"], &dir);
    assert_eq!(out.status.code(), Some(1));
    let e = text(&out.stderr);
    assert!(
        e.contains("cut.txt, line 2") && e.contains("expected 4"),
        "{e}"
    );
    assert!(!dir.join("m").exists(), "no output folder on error");

    std::fs::write(
        dir.join("bad.toml"),
        "format = \"d3g-tracks\"\nobserved = 8\n",
    )
    .unwrap();
    let zara = slice("zara01_head.txt");
    let out = d3g(
        &[
            "tracks",
            "predict",
            zara.to_str().unwrap(),
            "--model",
            "bad.toml",
            "-o",
            "p",
        ],
        &dir,
    );
    assert_eq!(out.status.code(), Some(1));
    let e = text(&out.stderr);
    assert!(e.contains("bad.toml") && e.contains("missing field"), "{e}");
}
