//! Finding and parsing scenarios: a built-in name or a TOML file.

use anyhow::{anyhow, Context, Result};
use d3g::scenario::{self, Scenario, ScenarioError};
use std::path::Path;

/// A parsed scenario and where it came from (`builtin:NAME` or the file path).
pub struct Loaded {
    /// The scenario.
    pub scenario: Scenario,
    /// `builtin:NAME` or the path as given.
    pub origin: String,
    /// The argument as given (a built-in name or a path): what a robot process is given
    /// to read the same scenario.
    pub spec: String,
}

/// The one-line form of a scenario error: `<origin>: <key>: <message>`.
pub fn scenario_error(e: ScenarioError) -> anyhow::Error {
    if e.key.is_empty() {
        anyhow!("{}: {}", e.origin, e.message)
    } else {
        anyhow!("{e}")
    }
}

/// Whether `spec` names a file rather than a built-in: it contains a path separator, ends
/// in `.toml`, or is an existing file.
pub fn is_path(spec: &str) -> bool {
    spec.contains('/')
        || spec.contains(std::path::MAIN_SEPARATOR)
        || spec.ends_with(".toml")
        || Path::new(spec).is_file()
}

/// Loads a built-in scenario by name or a scenario file by path.
pub fn load(spec: &str) -> Result<Loaded> {
    if is_path(spec) {
        let text = std::fs::read_to_string(spec)
            .with_context(|| format!("cannot read scenario file `{spec}`"))?;
        let scenario = scenario::parse(&text, spec).map_err(scenario_error)?;
        return Ok(Loaded {
            scenario,
            origin: spec.to_string(),
            spec: spec.to_string(),
        });
    }
    match scenario::builtin(spec) {
        Some(parsed) => {
            let scenario = parsed.map_err(scenario_error)?;
            Ok(Loaded {
                scenario,
                origin: format!("builtin:{spec}"),
                spec: spec.to_string(),
            })
        }
        None => {
            let names: Vec<&str> = scenario::builtins().iter().map(|(n, _)| *n).collect();
            let list = if names.is_empty() {
                "(none)".to_string()
            } else {
                names.join(", ")
            };
            Err(anyhow!(
                "unknown scenario `{spec}`: not a built-in (built-ins: {list}) and no such file; \
                 give a path to a .toml file or see `d3g scenarios`"
            ))
        }
    }
}

/// The first non-empty line of a description, cut after its first sentence if it is
/// longer than 100 characters (descriptions are often one long paragraph).
pub fn first_line(text: &str) -> &str {
    let line = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("");
    if line.chars().count() <= 100 {
        return line;
    }
    match line.find(". ") {
        Some(k) => &line[..=k],
        None => line,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_line_keeps_short_lines_and_cuts_long_ones_at_a_sentence() {
        assert_eq!(first_line("\n  Short one. Two.\nmore"), "Short one. Two.");
        let long = format!("First sentence. {}", "x".repeat(120));
        assert_eq!(first_line(&long), "First sentence.");
    }

    #[test]
    fn paths_and_names() {
        assert!(is_path("a/b"));
        assert!(is_path("x.toml"));
        assert!(!is_path("lq-formation"));
    }
}
