//! Scenario files (TOML): parsing, validation and the built-in scenarios.
//!
//! The library does no file I/O: callers pass the text and an `origin` (the file path or
//! `builtin:NAME`) that every error message names. Schema: `docs/scenario-format.md`.

use crate::game::Game;
use std::fmt;

/// A parsed scenario: the game with its true parameters, plus the learning set-up.
#[derive(Clone)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// One-paragraph description.
    pub description: String,
    /// The game with the parameters' true values (`weight`, `radius`, …).
    pub game: Game,
    /// Per robot, the initial guess θ_i for learning (`init`, else the true value).
    pub init: Vec<Vec<f64>>,
    /// Optional `[learning]` settings.
    pub learning: LearningSpec,
}

/// The optional `[learning]` table: defaults for `d3g demo` / `d3g learn` / `d3g run`.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningSpec {
    /// Number of demonstrations.
    pub demos: usize,
    /// Standard deviation of the noise added to demonstrations.
    pub noise: f64,
    /// Random seed.
    pub seed: u64,
    /// Scale of the initial-state perturbation between demonstrations (m, and m/s, rad …).
    pub perturbation: f64,
    /// Learning rate.
    pub lr: f64,
    /// Learning iterations.
    pub iters: usize,
}

impl Default for LearningSpec {
    fn default() -> Self {
        LearningSpec { demos: 3, noise: 0.0, seed: 0, perturbation: 0.1, lr: 0.05, iters: 200 }
    }
}

/// A scenario that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// File path or `builtin:NAME`.
    pub origin: String,
    /// The offending key, e.g. `robots[2].x0` or `graph.kind`.
    pub key: String,
    /// What was expected.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}: {}", self.origin, self.key, self.message)
    }
}

impl std::error::Error for ScenarioError {}

/// Parses and validates a scenario.
pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    let _ = text;
    Err(ScenarioError { origin: origin.into(), key: String::new(), message: "not implemented yet".into() })
}

/// The built-in scenarios: `(name, TOML text)`.
pub fn builtins() -> Vec<(&'static str, &'static str)> {
    Vec::new()
}

/// Parses the built-in scenario of this name, or `None`.
pub fn builtin(name: &str) -> Option<Result<Scenario, ScenarioError>> {
    builtins().into_iter().find(|(n, _)| *n == name).map(|(n, t)| parse(t, &format!("builtin:{n}")))
}
