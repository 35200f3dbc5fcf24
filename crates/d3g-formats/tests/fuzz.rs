//! Property/fuzz tests (issue 12): random mutations of every built-in scenario's TOML and
//! of demonstration files in every format never panic, and every error names the file
//! (and, for scenarios, the key path or the TOML line).
//!
//! Counts (cases per property) are in docs/reliability.md; set PROPTEST_CASES to run more.

use d3g::demo::Demo;
use d3g::scenario::{builtin, builtins, parse};
use d3g::Trajectory;
use d3g_formats::{read, write};
use proptest::prelude::*;
use std::path::PathBuf;

/// Values that stress a parser: huge, tiny, negative, non-finite, wrong types.
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "9223372036854775807",
    "18446744073709551616",
    "1000000000",
    "0.0",
    "\"x\"",
    "[]",
    "[1, 2]",
    "{}",
    "true",
    "\"../../x\"",
    "\"\\u0000\"",
    "[[1]]",
];

/// One mutation of a scenario text.
fn mutate_toml(text: &str, kind: u8, line: usize, value: usize) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    if lines.is_empty() {
        return String::new();
    }
    let k = line % lines.len();
    let v = VALUES[value % VALUES.len()];
    match kind % 6 {
        // Delete a line.
        0 => {
            lines.remove(k);
        }
        // Duplicate a line.
        1 => {
            let l = lines[k].clone();
            lines.insert(k, l);
        }
        // Replace the value of a `key = value` line.
        2 => {
            if let Some(eq) = lines[k].find('=') {
                lines[k] = format!("{}= {v}", &lines[k][..eq]);
            }
        }
        // Replace the first number of a line.
        3 => {
            let l = &lines[k];
            if let Some(s) = l.find(|c: char| c.is_ascii_digit()) {
                let e = l[s..]
                    .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-'))
                    .map_or(l.len(), |e| s + e);
                lines[k] = format!("{}{v}{}", &l[..s], &l[e..]);
            }
        }
        // Cut the text in the middle of a line.
        4 => {
            let l = lines[k].clone();
            lines.truncate(k);
            let cut = (0..=l.len() / 2)
                .rev()
                .find(|&c| l.is_char_boundary(c))
                .unwrap_or(0);
            lines.push(l[..cut].to_string());
        }
        // Insert an unknown key.
        _ => lines.insert(k, format!("zz_unknown = {v}")),
    }
    lines.join("\n")
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("d3g-fuzz-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Robots at rest at their x0 with zero controls.
fn rest(game: &d3g::Game) -> Demo {
    Demo {
        robots: game
            .robots
            .iter()
            .map(|r| Trajectory {
                states: vec![r.x0.clone(); game.horizon + 1],
                controls: vec![vec![0.0; r.m()]; game.horizon],
            })
            .collect(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn mutated_scenarios_never_panic_and_errors_name_the_file_and_key(
        which in 0usize..64, kind in any::<u8>(), line in any::<usize>(), value in any::<usize>(),
        second in any::<bool>(), kind2 in any::<u8>(), line2 in any::<usize>(),
    ) {
        let all = builtins();
        let (name, text) = all[which % all.len()];
        let mut t = mutate_toml(text, kind, line, value);
        if second {
            t = mutate_toml(&t, kind2, line2, value / 7);
        }
        let origin = format!("fuzz-{name}.toml");
        match parse(&t, &origin) {
            Ok(sc) => {
                // What a solve checks first must not panic either (no solve: sizes are
                // random), with a small memory limit.
                d3g::size::set_memory_limit(50_000_000);
                if d3g::size::check(&sc.game).is_ok() && sc.game.validate().is_ok() {
                    let z = d3g::forward::cold_start(&sc.game);
                    let _ = d3g::feasibility::check_start(&sc.game, &z, true);
                }
            }
            Err(e) => {
                prop_assert_eq!(&e.origin, &origin);
                let shown = e.to_string();
                prop_assert!(shown.starts_with(&origin), "{}", shown);
                prop_assert!(
                    !e.key.is_empty() || shown.contains("line") || shown.contains("TOML"),
                    "neither a key nor a line: {}", shown
                );
            }
        }
    }

    #[test]
    fn mutated_demonstration_files_never_panic_and_errors_name_the_file(
        fmt in 0usize..4,
        ops in proptest::collection::vec((any::<u8>(), any::<usize>(), any::<u8>()), 1..4),
    ) {
        let game = builtin("lq-formation").unwrap().unwrap().game;
        let dir = scratch(&format!("demo-{fmt}"));
        let ext = ["csv", "json", "npy", "npz"][fmt];
        let path = dir.join(format!("d.{ext}"));
        write(&path, "lq-formation", &game, &[rest(&game)]).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        for (op, at, b) in ops {
            if bytes.is_empty() {
                break;
            }
            let k = at % bytes.len();
            match op % 4 {
                0 => bytes[k] = b,
                1 => {
                    bytes.remove(k);
                }
                2 => bytes.insert(k, b),
                _ => bytes.truncate(k),
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        if let Err(e) = read(&path, &game) {
            let shown = e.to_string();
            prop_assert!(shown.contains(&path.display().to_string()), "{}", shown);
            prop_assert!(shown.len() < 2000, "{} bytes: {}", shown.len(), shown);
        }
    }
}
