//! End-to-end tests of `d3g demo`, `d3g learn` and `d3g run`: output files, demonstration
//! formats, and the refusal of bad demonstration files.

mod common;

use common::{d3g, json, ok, scratch, text};
use std::path::Path;

#[test]
fn run_writes_every_file_and_recovers_the_parameters() {
    let dir = scratch("learn-run");
    let out = d3g(&["run", "lq-formation", "--out", "res"], &dir);
    ok(&out, "d3g run");
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("rel. error") && stdout.contains("goal.terminal_weight"),
        "{stdout}"
    );
    assert!(
        stdout.contains("loss:") && stdout.contains("drop"),
        "{stdout}"
    );
    let res = dir.join("res");
    let mut names: Vec<String> = std::fs::read_dir(&res)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            ".d3g-manifest",
            "demos.csv",
            "history.csv",
            "learn.json",
            "learn.png",
            "learn.svg",
            "learned.toml",
            "loss.png",
            "loss.svg",
            "report.json"
        ]
    );
    for png in ["learn.png", "loss.png"] {
        assert_eq!(&std::fs::read(res.join(png)).unwrap()[..4], b"\x89PNG");
    }
    // The summary names only files it wrote (lq-formation has no generalisation scene).
    let also = stdout
        .lines()
        .find_map(|l| l.split_once("also wrote: ").map(|(_, f)| f))
        .unwrap_or_else(|| panic!("no 'also wrote' line: {stdout}"));
    for file in also.split(", ") {
        assert!(
            names.iter().any(|n| n == file),
            "{file} named but not written: {also}"
        );
    }

    let j = json(&res.join("learn.json"));
    assert_eq!(j["scenario"], "lq-formation");
    // A normal end either way: the iteration limit, or (since newton's warm starts are
    // predicted from the sensitivities, the loss reaches 3e-19 instead of 1e-17) the
    // parameters no longer changing after 79 of the 200 iterations.
    let stop = j["stop"].as_str().unwrap();
    assert!(
        stop == "max_iterations" || stop == "parameter_change",
        "stopped: {stop}"
    );
    let drop = j["loss"]["drop"].as_f64().unwrap();
    assert!(drop >= 1e6, "loss dropped only {drop:.3e}x");
    let initial = j["loss"]["initial"].as_f64().unwrap();
    let last = j["loss"]["final"].as_f64().unwrap();
    assert!((initial / last - drop).abs() <= 1e-9 * drop);
    let params = j["parameters"].as_array().unwrap();
    assert_eq!(
        params.len(),
        12,
        "4 robots × (goal weight, terminal weight, formation)"
    );
    for p in params {
        let (t, l) = (p["true"].as_f64().unwrap(), p["learned"].as_f64().unwrap());
        assert!((l - t).abs() <= 1e-3 * t.abs(), "{p}");
    }
    assert!(j["max_relative_error"].as_f64().unwrap() <= 1e-3);

    // history.csv: one row per iteration, the learnable parameters as columns.
    let iters = j["iterations"].as_u64().unwrap() as usize;
    let csv = std::fs::read_to_string(res.join("history.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header[..6],
        ["iter", "total", "loss_0", "loss_1", "loss_2", "loss_3"]
    );
    assert_eq!(header[6], "r0.goal.weight");
    // ... and the gradient dL/dθ at each of them (finite).
    let g = header
        .iter()
        .position(|h| *h == "grad.r0.goal.weight")
        .expect("a gradient column per learnable parameter");
    let first: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert!(first[g].parse::<f64>().unwrap().is_finite(), "{}", first[g]);
    assert_eq!(
        header[header.len() - 6..],
        [
            "forward_seconds",
            "backward_seconds",
            "messages",
            "bytes",
            "forward_status",
            "backward_status"
        ]
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), iters + 1);
    assert!(rows.iter().all(|r| r.ends_with(",converged,converged")));

    // learned.toml is a scenario: it solves, and it has the learned values.
    let learned = std::fs::read_to_string(res.join("learned.toml")).unwrap();
    assert!(
        learned.contains("name = \"lq-formation-learned\""),
        "{learned}"
    );
    let solved = d3g(&["solve", "res/learned.toml", "--out", "again"], &dir);
    ok(&solved, "d3g solve learned.toml");
}

/// `d3g demo` then `d3g learn` with every demonstration format: the same demonstrations
/// give the same initial loss, and learning runs.
#[test]
fn demo_and_learn_round_trip_in_every_format() {
    let dir = scratch("learn-formats");
    let mut initial = Vec::new();
    for ext in ["csv", "json", "npy", "npz"] {
        let file = format!("demos.{ext}");
        let out = d3g(
            &[
                "demo",
                "lq-formation",
                "--count",
                "2",
                "--seed",
                "5",
                "--noise",
                "0.01",
                "-o",
                &file,
            ],
            &dir,
        );
        ok(&out, &format!("d3g demo -o {file}"));
        assert!(text(&out.stdout).contains(&file), "{}", text(&out.stdout));
        let res = format!("learn-{ext}");
        let out = d3g(
            &[
                "learn",
                "lq-formation",
                "--demos",
                &file,
                "--iters",
                "5",
                "-o",
                &res,
                "--grad",
                "local",
            ],
            &dir,
        );
        ok(&out, &format!("d3g learn --demos {file}"));
        let j = json(&dir.join(&res).join("learn.json"));
        assert_eq!(j["demo_count"], 2);
        assert_eq!(j["settings"]["grad"], "local");
        assert_eq!(j["demos"]["file"], file.as_str());
        let first = j["loss"]["initial"].as_f64().unwrap();
        assert!(
            j["loss"]["final"].as_f64().unwrap() < first,
            "{ext}: the loss did not drop"
        );
        initial.push(first);
    }
    for (k, v) in initial.iter().enumerate() {
        assert!(
            (v - initial[0]).abs() <= 1e-12 * initial[0],
            "format {k}: initial loss {v} vs {}",
            initial[0]
        );
    }
    // The CSV is the trajectory table with a leading demo column.
    let csv = std::fs::read_to_string(dir.join("demos.csv")).unwrap();
    assert_eq!(csv.lines().next(), Some("demo,robot,t,px,py,vx,vy,ax,ay"));
    assert_eq!(csv.lines().count(), 1 + 2 * 4 * 51);
}

/// Runs `d3g learn` on a bad demonstration file: exit code 1, one `error:` line that names
/// the file and contains `place`, and no output directory.
fn refused(dir: &Path, file: &str, contents: &[u8], place: &str) {
    let path = dir.join(file);
    std::fs::write(&path, contents).unwrap();
    let out = d3g(
        &[
            "learn",
            "lq-formation",
            "--demos",
            path.to_str().unwrap(),
            "-o",
            "never",
        ],
        dir,
    );
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{file}: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{file}: {stderr}");
    assert!(lines[0].starts_with("error: "), "{file}: {stderr}");
    assert!(
        lines[0].contains(path.to_str().unwrap()),
        "{file}: does not name the file: {stderr}"
    );
    assert!(
        lines[0].contains(place),
        "{file}: does not contain `{place}`: {stderr}"
    );
    assert!(!dir.join("never").exists(), "{file}: wrote output");
}

#[test]
fn bad_demonstration_files_are_refused_with_the_place() {
    let dir = scratch("learn-bad");
    ok(
        &d3g(&["demo", "--count", "2", "-o", "good.csv"], &dir),
        "demo csv",
    );
    ok(
        &d3g(&["demo", "--count", "2", "-o", "good.json"], &dir),
        "demo json",
    );
    let csv = std::fs::read_to_string(dir.join("good.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    let join = |ls: Vec<String>| ls.join("\n") + "\n";
    let keep = |f: &dyn Fn(&[&str]) -> bool| {
        join(
            lines
                .iter()
                .filter(|l| f(&l.split(',').collect::<Vec<_>>()))
                .map(|l| l.to_string())
                .collect(),
        )
    };
    let edit = |k: usize, f: &dyn Fn(&str) -> String| {
        join(
            lines
                .iter()
                .enumerate()
                .map(|(j, l)| if j + 1 == k { f(l) } else { l.to_string() })
                .collect(),
        )
    };

    // Wrong robot count: robot 3's rows removed.
    refused(
        &dir,
        "robots.csv",
        keep(&|c| c[1] != "3").as_bytes(),
        "no rows for robot 3: the file has 3 robots, the scenario has 4",
    );
    // Wrong horizon: t = 50 removed, or an extra t = 51.
    refused(
        &dir,
        "short.csv",
        keep(&|c| c[2] != "50").as_bytes(),
        "rows stop at t = 49; expected t = 0..=50",
    );
    refused(
        &dir,
        "long.csv",
        format!("{csv}0,0,51,0,0,0,0,,\n").as_bytes(),
        "line 410: t = 51 is beyond the horizon",
    );
    // Wrong dimension: a state column missing.
    let no_vy = join(
        lines
            .iter()
            .map(|l| {
                let mut c: Vec<&str> = l.split(',').collect();
                c.remove(6);
                c.join(",")
            })
            .collect(),
    );
    refused(
        &dir,
        "dimension.csv",
        no_vy.as_bytes(),
        "line 1: missing column `vy`",
    );
    // A NaN and a non-number.
    let cell = |k: usize, col: usize, v: &'static str| {
        edit(k, &move |l: &str| {
            let mut c: Vec<&str> = l.split(',').collect();
            c[col] = v;
            c.join(",")
        })
    };
    refused(
        &dir,
        "nan.csv",
        cell(7, 4, "NaN").as_bytes(),
        "line 7, column `py`: NaN is not finite",
    );
    refused(
        &dir,
        "word.csv",
        cell(7, 3, "abc").as_bytes(),
        "line 7, column `px`: `abc` is not a number",
    );
    // A malformed row: a cell missing.
    let short_row = edit(9, &|l: &str| l.rsplit_once(',').unwrap().0.to_string());
    refused(
        &dir,
        "row.csv",
        short_row.as_bytes(),
        "line 9: malformed row: 8 cells, expected 9",
    );
    // A duplicate row.
    refused(
        &dir,
        "dup.csv",
        edit(3, &|l: &str| l.replacen("0,0,1,", "0,0,0,", 1)).as_bytes(),
        "line 3: duplicate row",
    );

    // JSON: a null where a number belongs, and too few time steps.
    let good: serde_json::Value = json(&dir.join("good.json"));
    let mut j = good.clone();
    j["demos"][1]["robots"][2]["controls"][4][0] = serde_json::Value::Null;
    refused(
        &dir,
        "null.json",
        j.to_string().as_bytes(),
        "demos[1].robots[2].controls[4][0] (`ax`)",
    );
    let mut j = good.clone();
    j["demos"][0]["robots"][1]["states"]
        .as_array_mut()
        .unwrap()
        .pop();
    refused(
        &dir,
        "steps.json",
        j.to_string().as_bytes(),
        "demos[0].robots[1].states: 50 entries, expected 51",
    );
    refused(&dir, "broken.json", b"{\"demos\": [", "malformed JSON");

    // NumPy: demonstrations of another scenario (horizon 40) are refused by shape.
    let variant = dir.join("short.toml");
    std::fs::write(
        &variant,
        builtin_text().replace("horizon = 50", "horizon = 40"),
    )
    .unwrap();
    for ext in ["npy", "npz"] {
        let file = format!("h40.{ext}");
        ok(
            &d3g(
                &[
                    "demo",
                    variant.to_str().unwrap(),
                    "--count",
                    "2",
                    "-o",
                    &file,
                ],
                &dir,
            ),
            "demo h40",
        );
        let bytes = std::fs::read(dir.join(&file)).unwrap();
        let array = if ext == "npy" {
            "array `demos`"
        } else {
            "array `states`"
        };
        refused(
            &dir,
            &format!("copy-{file}"),
            &bytes,
            &format!("{array} has shape (2, 4, 41, "),
        );
    }
    refused(&dir, "garbage.npy", b"not numpy", "not a NumPy .npy file");
    refused(
        &dir,
        "garbage.npz",
        b"not a zip",
        "not a NumPy .npz (zip) file",
    );
    // An unknown extension and a missing file.
    refused(
        &dir,
        "demos.txt",
        b"",
        "the name must end in .csv, .json, .npy or .npz",
    );
    let out = d3g(&["learn", "--demos", "missing.csv", "-o", "never"], &dir);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("missing.csv"),
        "{}",
        text(&out.stderr)
    );
}

/// The lq-formation scenario text, from the repository.
fn builtin_text() -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/lq-formation.toml");
    std::fs::read_to_string(p).unwrap()
}

#[test]
fn bad_learning_options_exit_with_1() {
    let dir = scratch("learn-options");
    for args in [
        &["run", "--lr", "0"][..],
        &["run", "--backward", "magic"],
        &["run", "--grad", "both"],
        &["demo", "--noise", "-1"],
        &["demo", "--count", "0"],
        &["learn"],
    ] {
        let out = d3g(args, &dir);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{args:?}: {}",
            text(&out.stderr)
        );
    }
}

/// A parameter whose gradient is exactly 0 throughout (quad6: the formation scales of the
/// ring's robots 1–4 cancel out of their equilibrium conditions) gets a warning on stderr
/// and `zero_gradient: true` in learn.json; the others are not flagged.
#[test]
fn run_names_parameters_the_loss_does_not_depend_on() {
    let dir = scratch("learn-zero-gradient");
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/quad6.toml");
    let out = d3g(
        &[
            "run",
            scenario.to_str().unwrap(),
            "--iters",
            "3",
            "--out",
            "res",
        ],
        &dir,
    );
    ok(&out, "d3g run bench/quad6.toml");
    let stderr = text(&out.stderr);
    for i in 0..6 {
        let named = stderr.contains(&format!(
            "robot {i} formation.scale: its gradient was exactly 0 in all 4 evaluations"
        ));
        assert_eq!(named, (1..=4).contains(&i), "robot {i}: {stderr}");
    }
    let j = json(&dir.join("res/learn.json"));
    for p in j["parameters"].as_array().unwrap() {
        let robot = p["robot"].as_u64().unwrap();
        let expected = p["name"] == "formation.scale" && (1..=4).contains(&robot);
        assert_eq!(p["zero_gradient"].as_bool(), Some(expected), "{p}");
    }
}
