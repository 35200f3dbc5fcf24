//! Errors of the library. Numerical outcomes (not converged, diverged, singular) are a
//! [`crate::Status`] in a solution, not errors.

use thiserror::Error;

/// A game that cannot be built or solved as specified.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GameError {
    /// The communication graph is invalid.
    #[error("graph: {0}")]
    Graph(String),
    /// A robot's data has the wrong size or value.
    #[error("robot {robot}: {message}")]
    Robot {
        /// Robot index.
        robot: usize,
        /// What is wrong.
        message: String,
    },
    /// Assumption 1 fails: a robot's cost is not strictly convex in its controls.
    #[error(
        "robot {robot}: the running cost is not strictly convex in the controls at t = {t} \
         (smallest curvature {curvature:.3e}); add a `control` term with a positive weight"
    )]
    NotStrictlyConvex {
        /// Robot index.
        robot: usize,
        /// Time step.
        t: usize,
        /// Smallest eigenvalue found of the control Hessian.
        curvature: f64,
    },
    /// A game-level setting is invalid.
    #[error("{0}")]
    Invalid(String),
}
