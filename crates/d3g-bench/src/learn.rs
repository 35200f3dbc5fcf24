//! Timed learning iterations on the [`grid_game`](crate::grid_game) (`d3g bench learn`):
//! a warm-started `newton` forward solve, then the backward solve, split.

use crate::csv::{num, opt_num};
use crate::game::{grid_game, learnable, nudge_learnable};
use crate::timing::{repeat_within, Timing};
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::demo::{generate, DemoSpec};
use d3g::forward::{ForwardSettings, Status};
use d3g::game::Game;
use d3g::learn::{Evaluation, GradientMode, LearnSettings, Learner};
use serde::Serialize;
use std::convert::Infallible;
use std::time::Instant;

/// One learning-iteration measurement (a row of `learn.json`).
#[derive(Debug, Clone, Serialize)]
pub struct LearnRow {
    /// Backward solver.
    pub backward: &'static str,
    /// Gradient mode.
    pub mode: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Whole iteration (forward warm-started + backward).
    pub total: Timing,
    /// Forward part (median, s).
    pub forward_median: f64,
    /// Backward part incl. KKT evaluation (median, s).
    pub backward_median: f64,
    /// Forward status of the last iteration.
    pub forward_status: Status,
    /// Backward status of the last iteration.
    pub backward_status: Status,
    /// Backward rounds of the last iteration.
    pub backward_rounds: usize,
    /// Backward relative residual `||A X − R||∞ / max(1, ||R||∞)` of the last iteration.
    pub backward_residual: f64,
    /// Messages per robot per iteration.
    pub messages_per_robot: f64,
    /// Payload bytes sent per robot per iteration.
    pub bytes_per_robot: f64,
    /// Timed iterations (fewer than asked for when over the time budget).
    pub runs: usize,
    /// Unknowns of the joint KKT system (rows of `A`).
    pub unknowns: usize,
    /// Right-hand sides of the backward solve: 1 for `full` (one adjoint), the number of
    /// learnable parameters of all robots for `local` (sensitivities `dz/dθ`).
    pub rhs_columns: usize,
}

impl LearnRow {
    /// Backward time per round (s) of an iterative solver, `None` for `direct` (0 rounds).
    pub fn per_round(&self) -> Option<f64> {
        (self.backward_rounds > 0).then(|| self.backward_median / self.backward_rounds as f64)
    }
}

/// Times learning iterations on [`grid_game`] with one demonstration (generated from the
/// true parameters with noise σ = 0.01, evaluated at them, each timed iteration moving the
/// first parameter slightly): warm-started `newton` forward solve, then the backward solve.
/// The first (cold) iteration is not timed; for `network-flow` it is a forward solve only.
pub fn learning_iteration(
    model: &str,
    m: usize,
    horizon: usize,
    backward: BackwardKind,
    mode: GradientMode,
    max_rounds: usize,
    repeats: usize,
) -> LearnRow {
    learning_iteration_within(
        model,
        m,
        horizon,
        backward,
        mode,
        max_rounds,
        repeats,
        f64::INFINITY,
    )
}

/// Like [`learning_iteration`], but stops repeating once the timed iterations so far took
/// more than `budget` seconds in total (at least one is always timed; [`LearnRow::runs`]
/// says how many were).
#[allow(clippy::too_many_arguments)]
pub fn learning_iteration_within(
    model: &str,
    m: usize,
    horizon: usize,
    backward: BackwardKind,
    mode: GradientMode,
    max_rounds: usize,
    repeats: usize,
    budget: f64,
) -> LearnRow {
    let truth = grid_game(model, m, horizon);
    let mut learner = warm_learner(&truth, backward, mode, max_rounds);
    let mut theta: Vec<Vec<f64>> = truth.thetas();
    let runs = repeat_within(repeats, budget, |k| {
        // (Until 2026-12-21 this moved each robot's first parameter, a model parameter
        // that is not learned.)
        nudge_learnable(&mut theta, &truth, k);
        let t = Instant::now();
        let e = learner.evaluate(&theta).expect("iteration");
        let seconds = t.elapsed().as_secs_f64();
        Ok::<_, Infallible>(((e, seconds), seconds))
    })
    .unwrap_or_else(|e| match e {});
    row(&truth, backward, mode, runs)
}

/// A learner on one demonstration of `truth` (noise σ = 0.01), after its untimed cold
/// iteration.
fn warm_learner(
    truth: &Game,
    backward: BackwardKind,
    mode: GradientMode,
    max_rounds: usize,
) -> Learner {
    let demos = generate(
        truth,
        &DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise: 0.01,
            seed: 1,
        },
        &ForwardSettings::default(),
    )
    .expect("demos");
    let settings = LearnSettings {
        mode,
        backward: BackwardSettings {
            max_rounds,
            tol: 1e-10,
            ..BackwardSettings::for_solver(backward)
        },
        ..Default::default()
    };
    let mut learner = Learner::new(truth, demos, settings).expect("learner");
    let theta = truth.thetas();
    if matches!(
        backward,
        BackwardKind::NetworkFlow | BackwardKind::NetworkFlowPlain
    ) {
        // Its cost is all in the rounds (the same in every iteration): warm up only the
        // forward solve rather than pay for an untimed backward solve as well.
        let _ = learner.loss(&theta).expect("cold forward solve");
    } else {
        let _ = learner.evaluate(&theta).expect("cold iteration");
    }
    learner
}

/// The row of the timed iterations `runs` (evaluation, wall-clock seconds).
fn row(
    truth: &Game,
    backward: BackwardKind,
    mode: GradientMode,
    runs: Vec<(Evaluation, f64)>,
) -> LearnRow {
    let m = truth.robots.len();
    let tot: Vec<f64> = runs.iter().map(|(_, s)| *s).collect();
    let fw: Vec<f64> = runs.iter().map(|(e, _)| e.forward_seconds).collect();
    let bw: Vec<f64> = runs.iter().map(|(e, _)| e.backward_seconds).collect();
    let (e, _) = runs.into_iter().last().expect("one run");
    LearnRow {
        backward: backward.name(),
        mode: mode.to_string(),
        robots: m,
        horizon: truth.horizon,
        runs: tot.len(),
        total: Timing::from_samples(tot),
        forward_median: Timing::from_samples(fw).median,
        backward_median: Timing::from_samples(bw).median,
        forward_status: e.forward_status,
        backward_status: e.backward_status,
        backward_rounds: e.backward_rounds,
        backward_residual: e.backward_residual,
        messages_per_robot: e.traffic.messages as f64 / m as f64,
        bytes_per_robot: e.traffic.bytes as f64 / m as f64,
        unknowns: truth.layout().total,
        rhs_columns: match mode {
            GradientMode::Full => 1,
            GradientMode::Local => learnable(truth),
        },
    }
}

/// A line of `learn.csv` (its columns, in order).
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnCsvRow {
    /// Backward solver.
    pub backward: String,
    /// Gradient mode.
    pub mode: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Median whole iteration (s).
    #[serde(serialize_with = "num")]
    pub total_median_s: f64,
    /// Fastest (s).
    #[serde(serialize_with = "num")]
    pub total_min_s: f64,
    /// Slowest (s).
    #[serde(serialize_with = "num")]
    pub total_max_s: f64,
    /// Median forward part (s).
    #[serde(serialize_with = "num")]
    pub forward_median_s: f64,
    /// Median backward part (s).
    #[serde(serialize_with = "num")]
    pub backward_median_s: f64,
    /// Forward status of the last iteration.
    pub forward_status: Option<Status>,
    /// Backward status of the last iteration.
    pub backward_status: Option<Status>,
    /// Backward rounds of the last iteration.
    pub backward_rounds: usize,
    /// Backward relative residual of the last iteration.
    #[serde(serialize_with = "num")]
    pub backward_residual: f64,
    /// [`LearnRow::per_round`] (empty for `direct`).
    #[serde(serialize_with = "opt_num")]
    pub backward_per_round_s: Option<f64>,
    /// Messages per robot per iteration.
    #[serde(serialize_with = "num")]
    pub messages_per_robot: f64,
    /// Unknowns of the joint KKT system.
    pub unknowns: usize,
    /// Right-hand sides of the backward solve.
    pub rhs_columns: usize,
    /// Timed iterations.
    pub runs: usize,
}

impl From<&LearnRow> for LearnCsvRow {
    fn from(r: &LearnRow) -> Self {
        LearnCsvRow {
            backward: r.backward.to_string(),
            mode: r.mode.clone(),
            robots: r.robots,
            horizon: r.horizon,
            total_median_s: r.total.median,
            total_min_s: r.total.min,
            total_max_s: r.total.max,
            forward_median_s: r.forward_median,
            backward_median_s: r.backward_median,
            forward_status: Some(r.forward_status),
            backward_status: Some(r.backward_status),
            backward_rounds: r.backward_rounds,
            backward_residual: r.backward_residual,
            backward_per_round_s: r.per_round(),
            messages_per_robot: r.messages_per_robot,
            unknowns: r.unknowns,
            rhs_columns: r.rhs_columns,
            runs: r.runs,
        }
    }
}
