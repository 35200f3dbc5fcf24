//! The scalability study (issue 5): one learning iteration of D3G and of the baselines on
//! [`grid_game_with`](crate::grid_game_with) against the number of robots, with the split
//! forward/backward, messages per robot and the per-robot local compute time.
//!
//! Every method starts its timed iterations from the same place: the Nash equilibrium at
//! the true parameters, found once per size by a cold `best-response` solve, of which the
//! demonstration is a noisy copy ([`Case::new`], untimed). Before each timed iteration the
//! parameters are moved slightly (the first one by 0.1–0.3 %), as a learning step would,
//! and the forward solve is warm-started from the previous iterate, as in learning. Memory
//! is measured by the caller (the CLI's counting allocator).

mod case;
mod measure;
mod method;
mod row;

pub use case::{skip_reason, Case};
pub use measure::measure;
pub use method::Method;
pub use row::{ScaleCsvRow, ScaleRow, StudyRow};

/// Caps and limits of the study.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScaleSettings {
    /// Timed iterations per configuration (the median is reported).
    pub repeats: usize,
    /// Repeats stop once their total exceeds this (s); at least one is always timed.
    pub budget: f64,
    /// Iteration cap of the gradient-based forward solves (`gradient-play`, GT-IRL's central
    /// gradient descent).
    pub gradient_iters: usize,
    /// Round cap of `network-flow-plain`.
    pub network_flow_rounds: usize,
    /// Round cap of `block-jacobi`.
    pub block_jacobi_rounds: usize,
    /// Relative-residual tolerance of the iterative backward solvers.
    pub backward_tol: f64,
    /// Skip network-flow when the estimated memory of its Z_i copies exceeds this (bytes).
    pub network_flow_memory_limit: f64,
    /// Skip the dense GT-IRL backward when the dense `A` exceeds this (bytes).
    pub dense_memory_limit: f64,
    /// Make one untimed iteration before the timed ones (symbolic analyses, workspaces);
    /// never for network-flow and the dense GT-IRL backward, whose cost is the same in
    /// every iteration.
    pub warm_up: bool,
}

impl Default for ScaleSettings {
    fn default() -> Self {
        ScaleSettings {
            repeats: 3,
            budget: 30.0,
            gradient_iters: 500,
            network_flow_rounds: 50,
            block_jacobi_rounds: 20_000,
            backward_tol: 1e-10,
            network_flow_memory_limit: 2.0 * (1u64 << 30) as f64,
            dense_memory_limit: 2.0 * (1u64 << 30) as f64,
            warm_up: true,
        }
    }
}
