//! d3g: distributed differentiable dynamic games.
//!
//! Model multi-robot coordination as the open-loop Nash equilibrium of a parameterised
//! dynamic game, solve it forward, and learn its parameters from
//! demonstrations. The maths and sign conventions: `docs/maths.md` in the repository.
#![warn(missing_docs)]
// Index loops over parallel per-robot and per-step arrays read closer to the maths.
#![allow(clippy::needless_range_loop)]

pub mod backward;
pub mod baselines;
pub mod cost;
pub mod demo;
pub mod drive;
pub mod error;
pub mod feasibility;
pub mod forward;
pub mod game;
pub mod graph;
pub mod interrupt;
pub mod kkt;
pub mod learn;
pub mod linalg;
pub mod metrics;
pub mod model;
pub mod observe;
pub mod parallel;
pub mod pipeline;
pub mod runtime;
pub mod scalar;
pub mod scenario;
pub mod size;
pub mod tracks;
pub mod trajectory;

pub use error::GameError;
pub use game::{Game, Layout, Param, Robot, TermInstance};
pub use graph::{Graph, GraphKind};
pub use trajectory::Trajectory;
