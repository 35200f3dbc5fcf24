//! What a user may override of a scenario's `[learning]` table, and the settings that
//! result: one place for the CLI flags, the Python keywords and the pipeline.

use crate::backward::{BackwardKind, BackwardSettings};
use crate::demo::DemoSpec;
use crate::forward::{ForwardSettings, SolverKind};
use crate::learn::{GradientMode, LearnSettings, OptimizerKind, StepRule};
use crate::runtime::Execution;
use crate::scenario::Scenario;

/// How demonstrations are generated; `None` takes the scenario's `[learning]` value.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DemoOptions {
    /// Number of demonstrations (`learning.demos`).
    pub count: Option<usize>,
    /// Noise σ on states (t ≥ 1) and controls (`learning.noise`).
    pub noise: Option<f64>,
    /// Random seed (`learning.seed`).
    pub seed: Option<u64>,
    /// Initial-position perturbation σ between demonstrations (`learning.perturbation`).
    pub perturbation: Option<f64>,
}

impl DemoOptions {
    /// The generation spec for scenario `sc`.
    pub fn spec(&self, sc: &Scenario) -> DemoSpec {
        let l = &sc.learning;
        DemoSpec {
            count: self.count.unwrap_or(l.demos),
            noise: self.noise.unwrap_or(l.noise),
            seed: self.seed.unwrap_or(l.seed),
            perturbation: self.perturbation.unwrap_or(l.perturbation),
        }
    }
}

/// Learning options; `None` takes the scenario's `[learning]` value.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnOptions {
    /// Gradient mode (`learning.grad`).
    pub grad: Option<GradientMode>,
    /// Update rule (`learning.optimizer`).
    pub optimizer: Option<OptimizerKind>,
    /// Learning rate (`learning.lr`).
    pub lr: Option<f64>,
    /// Iteration limit (`learning.iters`).
    pub iters: Option<usize>,
    /// Backward (diff-KKT) linear solver.
    pub backward: BackwardKind,
    /// Forward solver while learning (`learning.solver`).
    pub solver: Option<SolverKind>,
    /// Stop when the total loss is at most this.
    pub loss_tol: f64,
    /// Stop when no parameter moves by more than this (relative to max(1, |θ|));
    /// default [`crate::learn::DEFAULT_PARAM_TOL`], 0: never.
    pub param_tol: f64,
    /// Stop when the total loss fell by at most this fraction of itself over the last
    /// [`crate::learn::driver::STALL_WINDOW`] steps; default
    /// [`crate::learn::DEFAULT_LOSS_STALL`], 0: never.
    pub loss_stall: f64,
    /// Which steps are taken (`learning.step_rule`; default safe).
    pub step_rule: Option<StepRule>,
    /// How many robots' agents compute at once in this process (distributed solvers);
    /// `None`: the machine's cores. The results do not depend on it.
    pub threads: Option<usize>,
    /// Iteration (newton) or round limit of every forward solve while learning; `None`:
    /// [`learn_forward_limit`].
    pub max_iters: Option<usize>,
    /// Round limit of every iterative backward solve; `None`: [`learn_backward_limit`].
    pub max_rounds: Option<usize>,
}

/// The forward limit of a solve within learning when the user sets none: the solver's
/// own (newton 300 iterations, best-response 2000 rounds) but 5000 rounds for
/// gradient-play (not its 200000 of `d3g solve`: one learning iteration on
/// unicycle-crossing took 9 minutes with those).
pub fn learn_forward_limit(solver: SolverKind) -> usize {
    match solver {
        SolverKind::GradientPlay => 5000,
        _ => ForwardSettings::for_solver(solver).max_iters(),
    }
}

/// The round limit of a backward solve within learning when the user sets none: the
/// solver's default, but 200 for the network-flow variants (which need 10⁴–10⁶ rounds
/// here: capped, their inexact gradients are reported as `max_iterations`, instead of one
/// iteration taking minutes).
pub fn learn_backward_limit(kind: BackwardKind) -> usize {
    match kind {
        BackwardKind::NetworkFlow | BackwardKind::NetworkFlowPlain => 200,
        _ => BackwardSettings::for_solver(kind).max_rounds,
    }
}

impl Default for LearnOptions {
    fn default() -> Self {
        LearnOptions {
            grad: None,
            optimizer: None,
            lr: None,
            iters: None,
            backward: BackwardKind::Direct,
            solver: None,
            loss_tol: 0.0,
            param_tol: crate::learn::DEFAULT_PARAM_TOL,
            loss_stall: crate::learn::DEFAULT_LOSS_STALL,
            step_rule: None,
            threads: None,
            max_iters: None,
            max_rounds: None,
        }
    }
}

impl LearnOptions {
    /// The learning settings for scenario `sc`.
    pub fn settings(&self, sc: &Scenario) -> LearnSettings {
        let l = &sc.learning;
        let execution = execution(self.threads);
        let solver = self.solver.unwrap_or(l.solver);
        let mode = self.grad.unwrap_or(l.grad);
        // `--grad full` over a table's (default) gauss-newton: adam, which works with it.
        let optimizer = self.optimizer.unwrap_or(
            if mode == GradientMode::Full && l.optimizer == OptimizerKind::GaussNewton {
                OptimizerKind::Adam
            } else {
                l.optimizer
            },
        );
        LearnSettings {
            forward: ForwardSettings::for_solver(solver)
                .with_sweep(l.sweep)
                .with_execution(execution)
                .with_max_iters(self.max_iters.unwrap_or(learn_forward_limit(solver))),
            backward: BackwardSettings {
                execution,
                max_rounds: self
                    .max_rounds
                    .unwrap_or(learn_backward_limit(self.backward)),
                ..BackwardSettings::for_solver(self.backward)
            },
            mode,
            optimizer,
            lr: self.lr.unwrap_or(l.lr),
            max_iters: self.iters.unwrap_or(l.iters),
            loss_tol: self.loss_tol,
            param_tol: self.param_tol,
            loss_stall: self.loss_stall,
            step_rule: self.step_rule.unwrap_or(l.step_rule),
            ties: l.ties.clone(),
            observe: l.observe.clone(),
            unknown_x0: l.unknown_x0.clone(),
            ..Default::default()
        }
    }
}

/// Agents on `threads` threads (`None`: the machine's cores; 1: one after the other).
pub fn execution(threads: Option<usize>) -> Execution {
    Execution::with_threads(threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    }))
}

/// Forward settings of the scenario's cold solves (demonstrations, generalisation).
pub fn cold_settings(sc: &Scenario) -> ForwardSettings {
    ForwardSettings::for_solver(sc.learning.cold_solver).with_sweep(sc.learning.sweep)
}
