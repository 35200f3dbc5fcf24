//! d3g-bench: the workloads and measurements behind `d3g bench`.
//!
//! - [`game`]: the benchmark game ([`grid_game`]: robots on a grid driving 3 m forward in
//!   formation, k-nearest-neighbour graph).
//! - [`forward`] and [`learn`]: timed cold-start forward solves and timed learning
//!   iterations on it.
//! - [`drive`]: the closed-loop driving workloads and their timed drives (re-plan time
//!   per control step, real-time factor).
//! - [`scale`]: the scalability study: one learning iteration of D3G and of the baselines
//!   (GT-IRL, IKKT) per [`scale::Case`] and [`scale::Method`].
//! - [`sweep`]: running sizes in increasing order and skipping the larger ones once a size
//!   went over the time budget, recording why; [`timing`]: repeats under a budget.
//! - [`csv`]: the rows as CSV text through `Serialize`.
//!
//! No file or terminal I/O here: the caller (the `d3g` binary) writes the files, prints the
//! tables and measures memory.
#![warn(missing_docs)]

pub mod csv;
pub mod drive;
pub mod forward;
pub mod game;
pub mod learn;
pub mod scale;
pub mod sweep;
pub mod timing;

pub use forward::{forward_solve, forward_solve_within, ForwardCsvRow, ForwardRow};
pub use game::{graph_name, grid_game, grid_game_with};
pub use learn::{learning_iteration, learning_iteration_within, LearnCsvRow, LearnRow};
pub use sweep::{sizes, Entry, Outcome, Sweep, SweepJob};
pub use timing::{repeat_within, Timing};
