//! Learning from demonstrations (paper Algorithm 1): per robot
//! `θ_i ← Π(θ_i − η ∂L_i/∂θ_i)`, with the gradient from the diff-KKT system at the current
//! equilibrium.
//!
//! - `local` (paper eq. 4–5): `dL_i/dθ_i = (∂L_i/∂ξ_i)(∂ξ_i/∂θ_i)`, from `A Y = −C`;
//! - `full` (adjoint): `dL/dθ_i = −w_iᵀ C_i` with `Aᵀ w = ∂L/∂z`, the exact gradient of
//!   `L = Σ_i L_i` with one right-hand side.

//!
//! The pieces: [`Theta`] (values, learnable mask and bounds, built once from the game),
//! [`loss`] (paper eq. 3), [`gradient`] (one demonstration's contribution through the
//! backward solver), [`Optimizer`] (gd, adam, Levenberg–Marquardt: each writes only its
//! step), [`driver`] (the one loop, its stop rules and the observer, shared with the
//! GT-IRL baseline) and [`record`] (evaluation, iteration record, stop reason).
//! [`tie`]: parameters shared by several robots (one unknown, the copies' gradients
//! summed); [`joint`]: several games learned together, sharing parameters by ties.

pub mod agent;
pub mod driver;
mod gradient;
pub mod initial;
pub mod joint;
mod learner;
pub mod loss;
pub mod optimizer;
pub mod record;
pub mod theta;
pub mod tie;

pub use driver::{LoopSettings, Objective, Rejection, StepRule};
pub use initial::InitialStates;
pub use joint::{JointLearner, JointPart};
pub use learner::{DemoFailure, Learner};
pub(crate) use loss::loss_gradient;
pub use loss::{ComponentWeights, LossWeights};
pub use optimizer::{Adam, GradientDescent, LevenbergMarquardt, Optimizer};
pub use record::{Evaluation, IterationRecord, LearnResult, StopReason};
pub use theta::Theta;
pub use tie::Tie;

use crate::backward::BackwardSettings;
use crate::forward::ForwardSettings;
use std::fmt;
use std::str::FromStr;

/// Which gradient each robot descends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradientMode {
    /// The paper's: robot i's own loss through the network's response to θ_i.
    Local,
    /// The exact gradient of the total loss (adjoint).
    Full,
}

impl FromStr for GradientMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "local" => Ok(GradientMode::Local),
            "full" => Ok(GradientMode::Full),
            _ => Err(format!(
                "unknown gradient mode `{s}`; expected local or full"
            )),
        }
    }
}

impl fmt::Display for GradientMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GradientMode::Local => "local",
            GradientMode::Full => "full",
        })
    }
}

/// The parameter update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OptimizerKind {
    /// Projected gradient descent (the paper's).
    Gd,
    /// Projected Adam (β1 = 0.9, β2 = 0.999, ε = 1e-8).
    Adam,
    /// Per-robot Levenberg–Marquardt on robot i's own loss L_i, with the Jacobian
    /// `∂ξ_i/∂θ_i` from the same local sensitivities `A Y = −C` as the paper's local
    /// gradient (so it needs `GradientMode::Local`). `lr` caps the relative change of a
    /// parameter per iteration. Each robot uses only its own rows of Y: still distributed.
    GaussNewton,
}

impl FromStr for OptimizerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "gd" => Ok(OptimizerKind::Gd),
            "adam" => Ok(OptimizerKind::Adam),
            "gauss-newton" => Ok(OptimizerKind::GaussNewton),
            _ => Err(format!(
                "unknown optimizer `{s}`; expected gd, adam or gauss-newton"
            )),
        }
    }
}

impl fmt::Display for OptimizerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            OptimizerKind::Gd => "gd",
            OptimizerKind::Adam => "adam",
            OptimizerKind::GaussNewton => "gauss-newton",
        })
    }
}

/// The default parameter-change stop: learning ends once the parameters are within 1e-6
/// (relative) of where their steps are going ([`driver::settled`],
/// [`StopReason::ParameterChange`]).
pub const DEFAULT_PARAM_TOL: f64 = 1e-6;

/// The default loss-stagnation stop: a total loss that fell by at most 1e-9 of itself over
/// the last [`driver::STALL_WINDOW`] steps ends learning ([`StopReason::LossStagnation`]).
pub const DEFAULT_LOSS_STALL: f64 = 1e-9;

/// Learning settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnSettings {
    /// Forward solver settings.
    pub forward: ForwardSettings,
    /// Backward solver settings.
    pub backward: BackwardSettings,
    /// Gradient mode.
    pub mode: GradientMode,
    /// Update rule.
    pub optimizer: OptimizerKind,
    /// Learning rate η.
    pub lr: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Stop when the total loss is at most this.
    pub loss_tol: f64,
    /// Stop when the parameters are within this of where their steps are going (relative,
    /// [`driver::settled`]; 0: only when a step moves nothing).
    pub param_tol: f64,
    /// Stop when the total loss fell by at most this fraction of itself over the last
    /// [`driver::STALL_WINDOW`] steps (0: never).
    pub loss_stall: f64,
    /// Which steps are taken ([`StepRule::Safe`] unless the paper's plain rule is asked).
    pub step_rule: StepRule,
    /// Loss weights.
    pub weights: LossWeights,
    /// Tied parameters: each tie's copies are one unknown (its gradient the sum of the
    /// copies' gradients); disjoint (see [`tie::merge`]).
    pub ties: Vec<Tie>,
    /// What the demonstrations observe (masking and per-component loss weights; the
    /// learner applies it to the demonstrations it is given).
    pub observe: crate::observe::Observation,
    /// Initial-state components learned per demonstration (state names, e.g. `v`,
    /// `heading`; each robot learns those its model has).
    pub unknown_x0: Vec<String>,
}

impl Default for LearnSettings {
    fn default() -> Self {
        LearnSettings {
            forward: ForwardSettings::default(),
            backward: BackwardSettings::default(),
            mode: GradientMode::Full,
            optimizer: OptimizerKind::Adam,
            lr: 0.05,
            max_iters: 200,
            loss_tol: 0.0,
            param_tol: DEFAULT_PARAM_TOL,
            loss_stall: DEFAULT_LOSS_STALL,
            step_rule: StepRule::Safe,
            weights: LossWeights::default(),
            ties: Vec::new(),
            observe: crate::observe::Observation::default(),
            unknown_x0: Vec::new(),
        }
    }
}

impl LearnSettings {
    /// The loop's step size, limits and tolerances.
    pub fn loop_settings(&self) -> LoopSettings {
        LoopSettings {
            lr: self.lr,
            max_iters: self.max_iters,
            loss_tol: self.loss_tol,
            param_tol: self.param_tol,
            loss_stall: self.loss_stall,
            step_rule: self.step_rule,
        }
    }
}
