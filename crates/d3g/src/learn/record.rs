//! What one evaluation of the loss returns, what one iteration of the loop records, why
//! the loop stopped and what it returns — shared by D3G's learner and the GT-IRL baseline.

use super::theta::Theta;
use crate::forward::Status;
use crate::runtime::Traffic;

/// Loss and gradient at one parameter point.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Per-robot losses L_i (summed over demonstrations).
    pub losses: Vec<f64>,
    /// Per-robot gradients (length r_i; zero for parameters that are not learnable; every
    /// copy of a tied parameter holds the tie's gradient, the sum over its copies).
    pub grads: Vec<Vec<f64>>,
    /// Worst forward status over the demonstrations.
    pub forward_status: Status,
    /// Forward iterations (summed over demonstrations).
    pub forward_iterations: usize,
    /// Largest final forward `||K||∞` over the demonstrations.
    pub forward_residual: f64,
    /// Worst backward status.
    pub backward_status: Status,
    /// Largest backward relative residual.
    pub backward_residual: f64,
    /// Backward rounds (summed over demonstrations; 0 for centralized solves).
    pub backward_rounds: usize,
    /// Time in forward solves (s).
    pub forward_seconds: f64,
    /// Time in KKT evaluation and backward solves (s).
    pub backward_seconds: f64,
    /// Messages and bytes (forward and backward; none for centralized solves).
    pub traffic: Traffic,
    /// Per robot, the Gauss–Newton matrix `Σ_d J_iᵀ W J_i` of its own loss over its own
    /// parameters (`r_i × r_i`, row-major; `J_i = ∂ξ_i/∂θ_i`), summed over demonstrations.
    /// Filled by D3G's local mode only (else empty).
    pub normal: Vec<Vec<f64>>,
}

impl Evaluation {
    /// An evaluation with zero losses and gradients and converged statuses, to be
    /// accumulated over the demonstrations.
    pub fn zero(theta: &Theta) -> Self {
        Evaluation {
            losses: vec![0.0; theta.robots()],
            grads: theta.zeros(),
            forward_status: Status::Converged,
            forward_iterations: 0,
            forward_residual: 0.0,
            backward_status: Status::Converged,
            backward_residual: 0.0,
            backward_rounds: 0,
            forward_seconds: 0.0,
            backward_seconds: 0.0,
            traffic: Traffic::default(),
            normal: Vec::new(),
        }
    }

    /// Σ_i L_i.
    pub fn total(&self) -> f64 {
        self.losses.iter().sum()
    }

    /// Folds one demonstration's forward outcome in: the worst status, summed iterations,
    /// the largest residual (NaN sticks).
    pub(crate) fn add_forward(&mut self, status: Status, iterations: usize, residual: f64) {
        self.forward_iterations += iterations;
        self.forward_residual = worst(self.forward_residual, residual);
        if status != Status::Converged {
            self.forward_status = status;
        }
    }

    /// Adds one demonstration's evaluation (from [`Evaluation::zero`]; its times are not
    /// added: the caller times the demonstrations' solves as a whole).
    pub(crate) fn absorb(&mut self, part: &Evaluation) {
        let add = |acc: &mut [f64], v: &[f64]| acc.iter_mut().zip(v).for_each(|(a, b)| *a += b);
        add(&mut self.losses, &part.losses);
        self.grads
            .iter_mut()
            .zip(&part.grads)
            .for_each(|(a, b)| add(a, b));
        self.normal
            .iter_mut()
            .zip(&part.normal)
            .for_each(|(a, b)| add(a, b));
        self.add_forward(
            part.forward_status,
            part.forward_iterations,
            part.forward_residual,
        );
        self.add_backward(
            part.backward_status,
            part.backward_rounds,
            part.backward_residual,
        );
        self.traffic.add(&part.traffic);
    }

    /// Folds one demonstration's backward outcome in (status, rounds, relative residual).
    pub(crate) fn add_backward(&mut self, status: Status, rounds: usize, residual: f64) {
        self.backward_rounds += rounds;
        self.backward_residual = worst(self.backward_residual, residual);
        if status != Status::Converged {
            self.backward_status = status;
        }
    }
}

/// The larger residual, NaN if the new one is NaN.
fn worst(acc: f64, new: f64) -> f64 {
    if new.is_nan() {
        f64::NAN
    } else {
        acc.max(new)
    }
}

/// One learning iteration's record. Read back from JSON (a robot process's `agent.json`)
/// with `null` as NaN: JSON has no NaN, and serde_json writes non-finite numbers as `null`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct IterationRecord {
    /// Iteration (0 = the initial parameters).
    pub iter: usize,
    /// Total loss.
    #[serde(deserialize_with = "nullable::number")]
    pub total: f64,
    /// Per-robot losses.
    #[serde(deserialize_with = "nullable::list")]
    pub losses: Vec<f64>,
    /// Per-robot parameter values at which the loss was evaluated.
    #[serde(deserialize_with = "nullable::lists")]
    pub params: Vec<Vec<f64>>,
    /// Per-robot gradients there, `dL/dθ_i` (the update's: the local or the full one;
    /// zero for parameters that are not learnable).
    #[serde(deserialize_with = "nullable::lists")]
    pub grads: Vec<Vec<f64>>,
    /// Forward time (s).
    #[serde(deserialize_with = "nullable::number")]
    pub forward_seconds: f64,
    /// Backward time (s).
    #[serde(deserialize_with = "nullable::number")]
    pub backward_seconds: f64,
    /// Forward iterations (summed over demonstrations).
    pub forward_iterations: usize,
    /// Messages exchanged in this iteration.
    pub messages: u64,
    /// Bytes exchanged in this iteration.
    pub bytes: u64,
    /// Forward status.
    pub forward_status: Status,
    /// Backward status.
    pub backward_status: Status,
}

impl IterationRecord {
    /// The record of iteration `iter`, evaluated at `theta`.
    pub fn new(iter: usize, e: &Evaluation, theta: &Theta) -> Self {
        IterationRecord {
            iter,
            total: e.total(),
            losses: e.losses.clone(),
            params: theta.values().to_vec(),
            grads: e.grads.clone(),
            forward_seconds: e.forward_seconds,
            backward_seconds: e.backward_seconds,
            forward_iterations: e.forward_iterations,
            messages: e.traffic.messages,
            bytes: e.traffic.bytes,
            forward_status: e.forward_status,
            backward_status: e.backward_status,
        }
    }
}

/// Numbers that JSON wrote as `null` (NaN, ±∞) read back as NaN.
mod nullable {
    use serde::{Deserialize, Deserializer};

    fn nan(v: Option<f64>) -> f64 {
        v.unwrap_or(f64::NAN)
    }

    pub fn number<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Option::<f64>::deserialize(d).map(nan)
    }

    pub fn list<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Vec::<Option<f64>>::deserialize(d).map(|v| v.into_iter().map(nan).collect())
    }

    pub fn lists<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
        Vec::<Vec<Option<f64>>>::deserialize(d).map(|v| {
            v.into_iter()
                .map(|r| r.into_iter().map(nan).collect())
                .collect()
        })
    }
}

/// Why learning stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Iteration limit.
    MaxIterations,
    /// Total loss at or below `loss_tol`.
    LossTolerance,
    /// Parameters stopped moving (`param_tol`).
    ParameterChange,
    /// The observer asked to stop.
    Interrupted,
    /// A forward solve failed or the loss is not finite (status in the last record); or,
    /// after a step, even the shortest step broke the forward solve (the last record is at
    /// the last good parameters).
    SolverFailure,
    /// The safe step rule refused even the shortest step: its forward solve did not
    /// converge (the last record is at the last good parameters).
    ForwardNotConverged,
    /// The safe step rule refused even the shortest step: its backward solve did not
    /// converge.
    BackwardNotConverged,
    /// The safe step rule refused even the shortest step: it raised the total loss by more
    /// than the slack.
    LossIncrease,
    /// The total loss stopped falling (`loss_stall` over the last
    /// [`STALL_WINDOW`](super::driver::STALL_WINDOW) steps).
    LossStagnation,
}

/// Result of learning.
#[derive(Debug, Clone)]
pub struct LearnResult {
    /// Per-robot learned parameters θ_i (all parameters; fixed ones unchanged).
    pub params: Vec<Vec<f64>>,
    /// Per-iteration history; the last record is at the returned parameters.
    pub history: Vec<IterationRecord>,
    /// Why it stopped.
    pub stop: StopReason,
    /// Why each rejected evaluation was rejected, in the order of the loop (its length is
    /// the number of rejected evaluations).
    pub rejections: Vec<super::driver::Rejection>,
}
