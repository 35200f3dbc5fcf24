//! Helpers the CLI's end-to-end tests share: run the `d3g` binary, fresh scratch
//! directories, exit-code checks, and reading the JSON and CSV files it writes.
// Each test file uses some of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `d3g args…` in `cwd`.
pub fn d3g(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_d3g"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run d3g")
}

/// A fresh, empty scratch directory `d3g-<name>` for one test (names are unique across
/// the test files: `bench-…`, `cli-…`, `learn-…`, `exp-…`).
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("d3g-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Output bytes as text.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Insists on exit code 0, showing `what` and both streams otherwise.
pub fn ok(out: &Output, what: &str) {
    assert_eq!(
        out.status.code(),
        Some(0),
        "{what}\nstdout: {}\nstderr: {}",
        text(&out.stdout),
        text(&out.stderr)
    );
}

/// Runs `d3g args…` in `dir`, insists on exit code 0 and returns its standard output.
pub fn run_ok(args: &[&str], dir: &Path) -> String {
    let out = d3g(args, dir);
    ok(&out, &format!("d3g {}", args.join(" ")));
    text(&out.stdout)
}

/// A JSON file's contents.
pub fn json(path: &Path) -> serde_json::Value {
    let s = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// The header and the data rows of a CSV file.
pub fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let header = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|rec| rec.unwrap().iter().map(String::from).collect())
        .collect();
    (header, rows)
}

/// The cells of column `name`.
pub fn column<'a>(header: &[String], rows: &'a [Vec<String>], name: &str) -> Vec<&'a str> {
    let k = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    rows.iter().map(|r| r[k].as_str()).collect()
}

/// Insists that the file exists and is not empty.
pub fn assert_nonempty(path: &Path) {
    let len = std::fs::metadata(path)
        .unwrap_or_else(|e| panic!("{path:?}: {e}"))
        .len();
    assert!(len > 0, "{path:?} is empty");
}
