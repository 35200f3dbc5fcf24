//! The pipeline a user runs: demonstrations → learning → fit equilibria → generalisation →
//! report records. Everything but argument parsing, file formats and drawing, so that the
//! CLI, the Python package and a robot process share it.
//!
//! - [`options`]: user overrides of a scenario's `[learning]` table → settings;
//! - [`strategy`]: forward solves that need more than one solver call (cold start with a
//!   newton polish; warm start from a demonstration with a cold fallback);
//! - [`learning`]: the learning stage and its learn.json record;
//! - [`experiment`]: the stages of `d3g run` and the whole run in one call;
//! - [`report`]: the records (Serialize; field names are the JSON keys).

pub mod experiment;
pub mod learning;
pub mod options;
pub mod report;
pub mod strategy;

pub use experiment::{
    experiment, generalize, generate_demos, Experiment, Generalized, EXPERIMENTS,
};
pub use learning::{learn, Learned, FIT_DEMOS};
pub use options::{cold_settings, DemoOptions, LearnOptions};
pub use report::{DemoSource, LearnRecord, MotionReport, ParamRecord, Report};
pub use strategy::{cold_solve, fit_solutions, Fit};

use crate::error::GameError;

/// Why a pipeline stage failed (numerical non-convergence is not an error: it is a status
/// in the records).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Generating demonstrations failed.
    #[error("generating demonstrations: {0}")]
    Demonstrations(GameError),
    /// The demonstrations or settings do not fit the game.
    #[error("{0}")]
    Setup(GameError),
    /// The learning loop failed.
    #[error("learning failed: {0}")]
    Learning(GameError),
    /// The learning loop produced no record.
    #[error("learning produced no iterations")]
    NoIterations,
    /// A forward solve at the learned parameters failed.
    #[error("forward solve at the learned parameters: {0}")]
    Fit(GameError),
    /// No fit equilibrium to reproduce the demonstrations with.
    #[error("no reproduced motion")]
    NoFit,
    /// The generalisation scene could not be set up or solved.
    #[error("[generalize]: {0}")]
    Generalize(String),
}
