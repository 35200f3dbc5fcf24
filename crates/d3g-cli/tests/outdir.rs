//! Output folders never lose a file d3g did not write (issue 37, bad-input probe 3): an
//! `-o` that holds an input, that is the working directory or a parent of it, or that holds
//! other files (without `--force`) is refused before any work with one message naming the
//! folder; with `--force` d3g writes beside the other files and replaces only its own.
//! The cases are the probe's commands.

mod common;
use common::{d3g, run_ok, scratch, text};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;

/// Every file under `dir` with its contents (relative paths).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn visit(root: &Path, rel: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in fs::read_dir(root.join(rel)).unwrap().flatten() {
            let r = rel.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                visit(root, &r, out);
            } else {
                out.insert(r.clone(), fs::read(root.join(&r)).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    visit(dir, Path::new(""), &mut out);
    out
}

/// Insists on a refusal (exit 1) whose one error line contains every one of `words`.
fn refused(out: &Output, words: &[&str]) {
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    for w in words {
        assert!(err.contains(w), "`{w}` not in: {err}");
    }
    assert_eq!(err.lines().count(), 1, "one clear error: {err}");
}

fn slice(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/pedestrians/slices")
        .join(name)
        .display()
        .to_string()
}

/// `data/` with demonstrations and the user's notes.
fn data_folder(dir: &Path) {
    run_ok(
        &["demo", "lq-formation", "--count", "2", "-o", "data/lq.csv"],
        dir,
    );
    fs::write(dir.join("data/notes.md"), "my notes").unwrap();
}

#[test]
fn learn_into_the_demonstrations_folder_is_refused_and_deletes_nothing() {
    let dir = scratch("outdir-demos");
    data_folder(&dir);
    let before = snapshot(&dir.join("data"));
    for force in [false, true] {
        let mut args = vec![
            "learn",
            "lq-formation",
            "--demos",
            "data/lq.csv",
            "--iters",
            "2",
        ];
        args.extend(["-o", "data"]);
        if force {
            args.push("--force");
        }
        let out = d3g(&args, &dir);
        refused(
            &out,
            &[
                "output folder `data`",
                "`data/lq.csv`",
                "demonstration file",
            ],
        );
        assert_eq!(snapshot(&dir.join("data")), before, "--force {force}");
    }
    // A folder of its own beside the inputs is fine.
    run_ok(
        &[
            "learn",
            "lq-formation",
            "--demos",
            "data/lq.csv",
            "--iters",
            "1",
            "-q",
            "-o",
            "data/learned",
        ],
        &dir,
    );
    assert!(dir.join("data/learned/learned.toml").is_file());
    let mut after = snapshot(&dir.join("data"));
    // Beside the new folder only its lock (an empty file that excludes a second run).
    after.retain(|p, _| !p.starts_with("learned") && p != Path::new(".learned.lock"));
    assert_eq!(after, before);
}

#[test]
fn the_working_directory_and_its_parents_are_refused() {
    let dir = scratch("outdir-cwd");
    let cwd = dir.join("a/b");
    fs::create_dir_all(&cwd).unwrap();
    run_ok(
        &["demo", "lq-formation", "--count", "2", "-o", "lq.csv"],
        &cwd,
    );
    fs::write(dir.join("a/canary.txt"), "keep").unwrap();
    let before = snapshot(&dir);
    let abs = dir.join("a").display().to_string();
    for o in [".", "..", "./", "../..", abs.as_str()] {
        let out = d3g(
            &[
                "learn",
                "lq-formation",
                "--demos",
                "lq.csv",
                "--iters",
                "2",
                "-o",
                o,
                "--force",
            ],
            &cwd,
        );
        refused(
            &out,
            &[&format!("output folder `{o}`"), "working directory"],
        );
        assert_eq!(snapshot(&dir), before, "-o {o}");
    }
    // `run` and `solve` too (no input files: the rule is the working directory's).
    for cmd in [
        &["run", "lq-formation", "--iters", "1", "-o", ".."][..],
        &["solve", "lq-formation", "--out", "."],
    ] {
        refused(&d3g(cmd, &cwd), &["working directory"]);
        assert_eq!(snapshot(&dir), before, "{cmd:?}");
    }
}

#[test]
fn tracks_into_the_folder_of_their_inputs_are_refused() {
    let dir = scratch("outdir-tracks");
    fs::create_dir_all(dir.join("data")).unwrap();
    fs::copy(slice("zara01_head.txt"), dir.join("data/clean.txt")).unwrap();
    fs::write(dir.join("data/notes.md"), "my notes").unwrap();
    let before = snapshot(&dir.join("data"));
    let out = d3g(
        &[
            "tracks",
            "learn",
            "data/clean.txt",
            "--iterations",
            "2",
            "-o",
            "data",
        ],
        &dir,
    );
    refused(
        &out,
        &["output folder `data`", "`data/clean.txt`", "track file"],
    );
    assert_eq!(snapshot(&dir.join("data")), before);
    // The README's one-folder workflow: the model's folder is refused as predict's -o.
    run_ok(
        &[
            "tracks",
            "learn",
            "data/clean.txt",
            "--iterations",
            "1",
            "--max-windows",
            "2",
            "-o",
            "m",
        ],
        &dir,
    );
    let model = snapshot(&dir.join("m"));
    let students = slice("students003_part.txt");
    let out = d3g(
        &[
            "tracks",
            "predict",
            &students,
            "--model",
            "m/learned.toml",
            "-o",
            "m",
            "--force",
        ],
        &dir,
    );
    refused(
        &out,
        &["output folder `m`", "`m/learned.toml`", "model file"],
    );
    assert_eq!(snapshot(&dir.join("m")), model);
}

#[test]
fn a_folder_with_other_files_needs_force_and_keeps_them() {
    let dir = scratch("outdir-force");
    data_folder(&dir);
    fs::create_dir_all(dir.join("res")).unwrap();
    fs::write(dir.join("res/notes.md"), "my notes").unwrap();
    let learn = |extra: &[&str]| {
        let mut a = vec![
            "learn",
            "lq-formation",
            "--demos",
            "data/lq.csv",
            "--iters",
            "1",
            "-q",
            "-o",
            "res",
        ];
        a.extend(extra);
        d3g(&a, &dir)
    };
    let out = learn(&[]);
    refused(&out, &["output folder `res`", "`notes.md`", "--force"]);
    assert_eq!(snapshot(&dir.join("res")).len(), 1, "nothing written");
    assert!(
        !text(&out.stderr).contains("learning"),
        "refused before any work"
    );
    let out = learn(&["--force"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(
        fs::read_to_string(dir.join("res/notes.md")).unwrap(),
        "my notes"
    );
    assert!(dir.join("res/learned.toml").is_file() && dir.join("res/.d3g-manifest").is_file());
    // A run into the same folder replaces learn's set with its own (report.json among
    // them); a learn after it removes the run's extra files, never the notes.
    let run = d3g(
        &[
            "run",
            "lq-formation",
            "--iters",
            "1",
            "-q",
            "-o",
            "res",
            "--force",
        ],
        &dir,
    );
    assert_eq!(run.status.code(), Some(0), "{}", text(&run.stderr));
    assert!(dir.join("res/report.json").is_file());
    assert_eq!(learn(&["--force"]).status.code(), Some(0));
    assert!(!dir.join("res/report.json").exists() && !dir.join("res/demos.csv").exists());
    assert_eq!(
        fs::read_to_string(dir.join("res/notes.md")).unwrap(),
        "my notes"
    );
    // A folder d3g wrote alone needs no --force; a user's file named like one of d3g's is
    // never replaced, even with --force.
    fs::remove_file(dir.join("res/notes.md")).unwrap();
    assert_eq!(learn(&[]).status.code(), Some(0));
    let manifest = fs::read_to_string(dir.join("res/.d3g-manifest")).unwrap();
    fs::write(
        dir.join("res/.d3g-manifest"),
        manifest.replace("history.csv\n", ""),
    )
    .unwrap();
    fs::write(dir.join("res/history.csv"), "the user's own").unwrap();
    let out = learn(&["--force"]);
    refused(
        &out,
        &[
            "`res/history.csv` is a file d3g did not write",
            "nothing in `res` was changed",
        ],
    );
    assert_eq!(
        fs::read_to_string(dir.join("res/history.csv")).unwrap(),
        "the user's own"
    );
}
