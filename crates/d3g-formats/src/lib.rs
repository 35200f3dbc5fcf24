//! Demonstration files of d3g: CSV, JSON, NumPy `.npy` and `.npz`, chosen by the file
//! extension; and the record files of a learning run ([`records`]: history.csv, the JSON
//! records). One implementation for the command-line tool and the Python package.
//!
//! Every reader checks the data against the scenario's game (robot count, horizon, state and
//! control dimensions, finiteness, duplicate and missing rows) and refuses it with one message
//! that names the file, the place in it (CSV line and column, JSON path, NumPy array and
//! element) and what was expected; then it runs [`Demo::check`]. Layouts: `docs/cli.md`.
//! Output folders that never lose a file d3g did not write: [`outdir`].

#![warn(missing_docs)]

mod csv_file;
mod fsio;
mod json_file;
mod numpy;
pub mod outdir;
pub mod records;
pub mod table;
pub mod tracks;

pub use fsio::{temp_path, write_atomic};

use d3g::demo::Demo;
use d3g::Game;
use std::path::Path;

/// Why a demonstration file could not be read or written. The messages name the file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The extension is none of the four.
    #[error(
        "{0}: unknown demonstration file type; the name must end in .csv, .json, .npy or .npz"
    )]
    UnknownType(String),
    /// The file could not be read.
    #[error("cannot read demonstration file `{file}`")]
    Read {
        /// The file.
        file: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The file's content does not fit the game (`msg` names the place in it).
    #[error("{file}: {msg}")]
    Invalid {
        /// The file.
        file: String,
        /// What is wrong, and where.
        msg: String,
    },
    /// The demonstrations cannot be written in this format.
    #[error("cannot write `{path}`: {msg}")]
    Encode {
        /// The file.
        path: String,
        /// Why.
        msg: String,
    },
    /// The output directory could not be created.
    #[error("cannot create directory `{dir}`")]
    CreateDir {
        /// The directory.
        dir: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("cannot write `{path}`")]
    Write {
        /// The file.
        path: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
}

/// A demonstration file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `demo,robot,t,<states>,<controls>` rows.
    Csv,
    /// One JSON document.
    Json,
    /// One float64 array `(D, m, T+1, n+mu)`.
    Npy,
    /// Arrays `states`, `controls`, `x0`.
    Npz,
}

impl Format {
    /// The format of a path, from its extension.
    pub fn of(path: &Path) -> Result<Format, FormatError> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("csv") => Ok(Format::Csv),
            Some("json") => Ok(Format::Json),
            Some("npy") => Ok(Format::Npy),
            Some("npz") => Ok(Format::Npz),
            _ => Err(FormatError::UnknownType(path.display().to_string())),
        }
    }
}

/// The bytes of demonstrations of `game` (scenario `scenario`) in `format`, or why they
/// cannot be written in it (`.npy` needs a homogeneous game).
pub fn encode(
    format: Format,
    scenario: &str,
    game: &Game,
    demos: &[Demo],
) -> Result<Vec<u8>, String> {
    match format {
        Format::Csv => csv_file::csv_bytes(game, demos),
        Format::Json => {
            let mut bytes = serde_json::to_vec_pretty(&json_file::to_json(scenario, game, demos))
                .map_err(|e| e.to_string())?;
            bytes.push(b'\n');
            Ok(bytes)
        }
        Format::Npy => numpy::npy_bytes(game, demos),
        Format::Npz => numpy::npz_bytes(game, demos),
    }
}

/// Demonstrations decoded from `bytes` in `format` and checked against `game`; the error
/// names the place in the data and what was expected.
pub fn decode(format: Format, bytes: &[u8], game: &Game) -> Result<Vec<Demo>, String> {
    let text = || std::str::from_utf8(bytes).map_err(|e| format!("not UTF-8 text: {e}"));
    let demos = match format {
        Format::Csv => csv_file::read_csv(text()?, game)?,
        Format::Json => json_file::read_json(text()?, game)?,
        Format::Npy => numpy::read_npy(bytes, game)?,
        Format::Npz => numpy::read_npz(bytes, game)?,
    };
    check(demos, game)
}

/// Refuses an empty list and demonstrations that do not fit the game.
fn check(demos: Vec<Demo>, game: &Game) -> Result<Vec<Demo>, String> {
    if demos.is_empty() {
        return Err("contains no demonstrations".into());
    }
    for (d, demo) in demos.iter().enumerate() {
        demo.check(game)
            .map_err(|e| format!("demonstration {d}: {e}"))?;
    }
    Ok(demos)
}

/// Writes demonstrations of `game` (scenario `scenario`) to `path`, in the format of its
/// extension, atomically; creates the parent directory if needed.
pub fn write(path: &Path, scenario: &str, game: &Game, demos: &[Demo]) -> Result<(), FormatError> {
    let format = Format::of(path)?;
    fsio::ensure_parent(path)?;
    let bytes = encode(format, scenario, game, demos).map_err(|msg| FormatError::Encode {
        path: path.display().to_string(),
        msg,
    })?;
    fsio::write_atomic(path, &bytes)
}

/// Reads demonstrations from `path` (format by extension) and checks them against `game`.
pub fn read(path: &Path, game: &Game) -> Result<Vec<Demo>, FormatError> {
    let format = Format::of(path)?;
    let file = path.display().to_string();
    let unreadable = |source| FormatError::Read {
        file: file.clone(),
        source,
    };
    let fail = |msg: String| FormatError::Invalid {
        file: file.clone(),
        msg,
    };
    let demos = match format {
        Format::Csv | Format::Json => {
            let text = std::fs::read_to_string(path).map_err(unreadable)?;
            if format == Format::Csv {
                csv_file::read_csv(&text, game).map_err(fail)?
            } else {
                json_file::read_json(&text, game).map_err(fail)?
            }
        }
        Format::Npy | Format::Npz => {
            let bytes = std::fs::read(path).map_err(unreadable)?;
            if format == Format::Npy {
                numpy::read_npy(&bytes, game).map_err(fail)?
            } else {
                numpy::read_npz(&bytes, game).map_err(fail)?
            }
        }
    };
    check(demos, game).map_err(fail)
}

fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csv_file::read_csv;
    use crate::json_file::{read_json, to_json};
    use crate::numpy::{fortran_to_c, read_npy, read_npz};
    use d3g::demo::{generate, DemoSpec};
    use d3g::forward::ForwardSettings;
    use d3g::Trajectory;
    use serde_json::{json, Value};

    fn game() -> Game {
        d3g::scenario::builtin("lq-formation")
            .unwrap()
            .unwrap()
            .game
    }

    fn demos(game: &Game) -> Vec<Demo> {
        let spec = DemoSpec {
            count: 2,
            perturbation: 0.1,
            noise: 0.01,
            seed: 4,
        };
        generate(game, &spec, &ForwardSettings::default()).unwrap()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("d3g-demo-io-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn close(a: &[Demo], b: &[Demo]) -> bool {
        let flat = |d: &[Demo]| -> Vec<f64> {
            d.iter()
                .flat_map(|x| &x.robots)
                .flat_map(|tr| tr.states.iter().chain(&tr.controls).flatten().copied())
                .collect()
        };
        let (fa, fb) = (flat(a), flat(b));
        fa.len() == fb.len()
            && fa
                .iter()
                .zip(&fb)
                .all(|(x, y)| (x - y).abs() <= 1e-15 * x.abs().max(1.0))
    }

    #[test]
    fn every_format_round_trips() {
        let g = game();
        let ds = demos(&g);
        let dir = scratch("round-trip");
        for ext in ["csv", "json", "npy", "npz"] {
            let p = dir.join(format!("demos.{ext}"));
            write(&p, "lq-formation", &g, &ds).unwrap();
            let back = read(&p, &g).unwrap();
            assert!(close(&back, &ds), "{ext} does not round-trip");
            if ext != "json" {
                assert_eq!(back, ds, "{ext} is not exact");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn npz_pads_heterogeneous_games_and_npy_refuses_them() {
        let mut g = game();
        let uni = d3g::model::builtin("planar_quadrotor").unwrap();
        g.robots[1] = {
            let mut r = g.robots[1].clone();
            r.model = uni;
            r
        };
        let ds = vec![Demo {
            robots: g
                .robots
                .iter()
                .map(|r| Trajectory {
                    states: vec![vec![0.5; r.n()]; g.horizon + 1],
                    controls: vec![vec![0.25; r.m()]; g.horizon],
                })
                .collect(),
        }];
        let dir = scratch("hetero");
        let p = dir.join("d.npz");
        write(&p, "x", &g, &ds).unwrap();
        assert_eq!(read(&p, &g).unwrap(), ds);
        let err = write(&dir.join("d.npy"), "x", &g, &ds)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("d.npy") && err.contains("heterogeneous"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fortran_order_is_reordered() {
        // shape (2, 3): C order [[0, 1, 2], [3, 4, 5]] stored column-major.
        let f = [0.0, 3.0, 1.0, 4.0, 2.0, 5.0];
        assert_eq!(
            fortran_to_c(&f, &[2, 3]),
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
        );
    }

    fn csv_text(g: &Game, ds: &[Demo], name: &str) -> String {
        let dir = scratch(name);
        let p = dir.join("d.csv");
        write(&p, "lq-formation", g, ds).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        text
    }

    /// Replaces line `k` (1-based) of `text` using `f`.
    fn edit_line(text: &str, k: usize, f: impl Fn(&str) -> String) -> String {
        text.lines()
            .enumerate()
            .map(|(j, l)| if j + 1 == k { f(l) } else { l.to_string() })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn csv_errors_name_the_line_and_what_was_expected() {
        let g = game();
        let ds = demos(&g);
        let text = csv_text(&g, &ds, "csv-errors");
        let err = |t: &str| read_csv(t, &g).unwrap_err();
        // A non-number and a NaN.
        let e = err(&edit_line(&text, 5, |l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c[4] = "abc";
            c.join(",")
        }));
        assert_eq!(e, "line 5, column `py`: `abc` is not a number");
        let e = err(&edit_line(&text, 5, |l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c[3] = "nan";
            c.join(",")
        }));
        assert!(e.contains("line 5, column `px`: nan is not finite"), "{e}");
        // A malformed row (a missing cell).
        let e = err(&edit_line(&text, 7, |l| {
            l.rsplit_once(',').unwrap().0.to_string()
        }));
        assert!(
            e.starts_with("line 7: malformed row: 8 cells, expected 9"),
            "{e}"
        );
        // A robot index out of range.
        let e = err(&edit_line(&text, 3, |l| l.replacen("0,0,", "0,4,", 1)));
        assert!(
            e.starts_with("line 3: robot 4 does not exist; the scenario has 4 robots"),
            "{e}"
        );
        // A duplicate row.
        let e = err(&edit_line(&text, 3, |l| l.replacen("0,0,1,", "0,0,0,", 1)));
        assert!(
            e.contains("line 3: duplicate row for demo 0, robot 0, t = 0 (first at line 2)"),
            "{e}"
        );
        // Missing and unknown columns.
        let e = err(&edit_line(&text, 1, |l| l.replace(",vy", ",vz")));
        assert!(e.starts_with("line 1: unknown column `vz`"), "{e}");
        // A control at t = T.
        let last = 2 + 51 - 1;
        let e = err(&edit_line(&text, last, |l| format!("{l}1.0")));
        assert!(
            e.contains(&format!("line {last}, column `ay`"))
                && e.contains("no control at the last step"),
            "{e}"
        );
    }

    #[test]
    fn csv_shape_errors_say_what_was_expected() {
        let g = game();
        let ds = demos(&g);
        let text = csv_text(&g, &ds, "csv-shape");
        // Three robots instead of four: drop robot 3's rows.
        let three: String = text
            .lines()
            .filter(|l| l.split(',').nth(1).is_none_or(|r| r != "3"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = read_csv(&three, &g).unwrap_err();
        assert_eq!(
            e,
            "no rows for robot 3: the file has 3 robots, the scenario has 4 robots"
        );
        // A shorter horizon: drop t = 50.
        let short: String = text
            .lines()
            .filter(|l| l.split(',').nth(2).is_none_or(|t| t != "50"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = read_csv(&short, &g).unwrap_err();
        assert!(
            e.contains("demo 0, robot 0: rows stop at t = 49; expected t = 0..=50"),
            "{e}"
        );
        // A longer one.
        let e = read_csv(&format!("{text}0,0,51,0,0,0,0,,\n"), &g).unwrap_err();
        assert!(e.contains("t = 51 is beyond the horizon"), "{e}");
        assert!(read_csv("", &g).unwrap_err().contains("empty"));
    }

    #[test]
    fn a_json_step_length_other_than_the_scenarios_is_refused() {
        let g = game();
        let ds = demos(&g);
        let mut v = to_json("lq-formation", &g, &ds);
        assert!(read_json(&v.to_string(), &g).is_ok());
        v["dt"] = serde_json::json!(0.5);
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert!(e.starts_with("dt: 0.5, expected 0.1"), "{e}");
    }

    #[test]
    fn garbage_headers_are_cut_and_escaped() {
        let g = game();
        let junk: String = (0..2000)
            .map(|k| char::from(b'a' + (k % 26) as u8))
            .collect();
        let e = read_csv(&format!("\u{1}\u{0}{junk}\n1,2,3\n"), &g).unwrap_err();
        assert!(e.len() < 400, "{} bytes: {e}", e.len());
        assert!(!e.chars().any(|c| c.is_control()), "{e:?}");
        assert!(e.contains("characters in all"), "{e}");
    }

    #[test]
    fn a_csv_of_another_game_is_named_as_such() {
        let g = game();
        let ds = demos(&g);
        let mut small = g.clone();
        small.horizon = 20;
        small.robots.truncate(2);
        small.graph = d3g::Graph::from_edges(2, &[[0, 1]]).unwrap();
        let text = csv_text(&g, &ds, "csv-other-game");
        let e = read_csv(&text, &small).unwrap_err();
        assert!(
            e.contains("robots 0..=3 and t = 0..=50")
                && e.contains("2 robots")
                && e.contains("T = 20"),
            "{e}"
        );
    }

    #[test]
    fn json_and_numpy_errors_name_the_place() {
        let g = game();
        let ds = demos(&g);
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][1]["robots"][2]["states"][13][1] = Value::Null;
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(
            e,
            "demos[1].robots[2].states[13][1] (`py`): expected a finite number, got null"
        );
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][0]["robots"].as_array_mut().unwrap().pop();
        v.as_object_mut().unwrap().remove("robots");
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(e, "demos[0].robots: 3 robots, the scenario has 4 robots");
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][0]["robots"][0]["controls"][3] = json!([1.0]);
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(
            e,
            "demos[0].robots[0].controls[3]: 1 numbers, expected 2 (ax, ay)"
        );
        assert!(read_json("{", &g)
            .unwrap_err()
            .starts_with("malformed JSON"));

        // npy: wrong horizon, NaN state.
        let dir = scratch("npy-errors");
        let p = dir.join("d.npy");
        write(&p, "lq-formation", &g, &ds).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let mut short = g.clone();
        short.horizon = 40;
        let e = read_npy(&bytes, &short).unwrap_err();
        assert!(e.contains("axis 2 (T+1) is 51, expected 41"), "{e}");
        let mut bad = ds.clone();
        bad[1].robots[2].states[7][3] = f64::NAN;
        write(&p, "lq-formation", &g, &bad).unwrap();
        let e = read_npy(&std::fs::read(&p).unwrap(), &g).unwrap_err();
        assert!(
            e.contains("element [1, 2, 7, 3] (demo 1, robot 2, t = 7, state `vy`) is NaN"),
            "{e}"
        );
        let q = dir.join("d.npz");
        write(&q, "lq-formation", &g, &ds).unwrap();
        let mut three = g.clone();
        three.robots.pop();
        let e = read_npz(&std::fs::read(&q).unwrap(), &three).unwrap_err();
        assert!(
            e.contains("array `states` has shape (2, 4, 51, 4); axis 1 (robots) is 4, expected 3"),
            "{e}"
        );
        let e = read_npy(b"garbage", &g).unwrap_err();
        assert!(e.starts_with("not a NumPy .npy file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
