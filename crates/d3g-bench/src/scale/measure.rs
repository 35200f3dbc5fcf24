//! Measuring one method on one case: its timed iterations ([`Sample`]s) and their row.

use super::{Case, Method, ScaleRow, ScaleSettings};
use crate::game::nudge_learnable;
use crate::timing::{repeat_within, Timing};
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::baselines::{ikkt, CentralForward, CentralGradientSettings, GtIrl, GtIrlSettings};
use d3g::error::GameError;
use d3g::forward::{ForwardSettings, SolverKind, Status};
use d3g::learn::{GradientMode, LearnSettings, Learner};
use d3g::runtime::{agent_clock, Traffic};
use std::time::Instant;

/// One timed iteration. NaN: not measured for this method.
struct Sample {
    total: f64,
    forward: f64,
    backward: f64,
    traffic: Traffic,
    robot_max: f64,
    robot_mean: f64,
    robot_sum: f64,
    forward_status: Status,
    backward_status: Status,
    forward_iterations: Option<usize>,
    backward_rounds: usize,
    backward_residual: f64,
}

/// Measures `method` on `case`: up to `s.repeats` timed iterations (fewer once over the
/// budget).
pub fn measure(method: Method, case: &Case, s: &ScaleSettings) -> Result<ScaleRow, GameError> {
    let (samples, note) = match method {
        Method::Ikkt => (ikkt_samples(case, s)?, String::new()),
        Method::D3gPaper | Method::D3gFast | Method::D3gNewton => {
            let note = if method == Method::D3gPaper {
                format!(
                    "gradient-play capped at {} iterations, network-flow-plain at {} rounds",
                    s.gradient_iters, s.network_flow_rounds
                )
            } else {
                String::new()
            };
            (d3g_samples(method, case, s)?, note)
        }
        Method::GtIrlDense | Method::GtIrlSparse => (
            gt_irl_samples(method == Method::GtIrlDense, case, s)?,
            format!(
                "central gradient descent capped at {} iterations",
                s.gradient_iters
            ),
        ),
    };
    Ok(row(method, case, &samples, note))
}

/// IKKT's time to its solution, per repeat.
fn ikkt_samples(case: &Case, s: &ScaleSettings) -> Result<Vec<Sample>, GameError> {
    let m = case.robots();
    repeat_within(s.repeats, s.budget, |_| {
        let t = Instant::now();
        let r = ikkt(&case.game, &case.demos, &Default::default())?;
        let total = t.elapsed().as_secs_f64();
        let per: Vec<f64> = r.robots.iter().map(|p| p.seconds).collect();
        let sample = Sample {
            total,
            forward: f64::NAN,
            backward: f64::NAN,
            traffic: Traffic::default(),
            robot_max: per.iter().copied().fold(0.0, f64::max),
            robot_mean: per.iter().sum::<f64>() / m as f64,
            robot_sum: per.iter().sum(),
            forward_status: r.status,
            backward_status: r.status,
            forward_iterations: r.robots.iter().map(|p| p.iterations).max(),
            backward_rounds: 0,
            backward_residual: r.residual,
        };
        Ok((sample, total))
    })
}

/// The forward and backward solvers and gradient mode of a D3G method.
fn d3g_settings(method: Method, s: &ScaleSettings) -> LearnSettings {
    let (forward, backward, mode) = match method {
        Method::D3gPaper => (
            ForwardSettings::for_solver(SolverKind::GradientPlay).with_max_iters(s.gradient_iters),
            BackwardSettings {
                max_rounds: s.network_flow_rounds,
                tol: s.backward_tol,
                ..BackwardSettings::for_solver(BackwardKind::NetworkFlowPlain)
            },
            GradientMode::Local,
        ),
        Method::D3gFast => (
            ForwardSettings::for_solver(SolverKind::BestResponse),
            BackwardSettings {
                max_rounds: s.block_jacobi_rounds,
                tol: s.backward_tol,
                ..BackwardSettings::for_solver(BackwardKind::BlockJacobi)
            },
            GradientMode::Full,
        ),
        _ => (
            ForwardSettings::for_solver(SolverKind::Newton),
            BackwardSettings::for_solver(BackwardKind::Direct),
            GradientMode::Full,
        ),
    };
    LearnSettings {
        forward,
        backward,
        mode,
        ..Default::default()
    }
}

/// D3G's learning iterations, warm-started from the case's equilibrium; the distributed
/// methods' per-robot compute from the agent clock.
fn d3g_samples(method: Method, case: &Case, s: &ScaleSettings) -> Result<Vec<Sample>, GameError> {
    let mut learner = Learner::new(&case.game, case.demos.clone(), d3g_settings(method, s))?;
    learner.warm_start(0, case.equilibrium.clone());
    let mut theta = case.game.thetas();
    if s.warm_up && method != Method::D3gPaper {
        // Untimed first iteration: symbolic analyses, workspaces, convexity check.
        // (network-flow's cost is all in its rounds, the same every iteration.)
        nudge_learnable(&mut theta, &case.game, 2);
        let _ = learner.evaluate(&theta)?;
    }
    let distributed = method.is_distributed();
    let clocked = |v: f64| if distributed { v } else { f64::NAN };
    repeat_within(s.repeats, s.budget, |k| {
        nudge_learnable(&mut theta, &case.game, k);
        agent_clock::start();
        let t = Instant::now();
        let e = learner.evaluate(&theta);
        let total = t.elapsed().as_secs_f64();
        let clock = agent_clock::stop().unwrap_or_default();
        let e = e?;
        let sample = Sample {
            total,
            forward: e.forward_seconds,
            backward: e.backward_seconds,
            traffic: e.traffic.clone(),
            robot_max: clocked(clock.max()),
            robot_mean: clocked(clock.mean()),
            robot_sum: clocked(clock.sum()),
            forward_status: e.forward_status,
            backward_status: e.backward_status,
            forward_iterations: None,
            backward_rounds: e.backward_rounds,
            backward_residual: e.backward_residual,
        };
        Ok((sample, total))
    })
}

/// GT-IRL's iterations (dense or sparse backward), warm-started from the equilibrium.
fn gt_irl_samples(dense: bool, case: &Case, s: &ScaleSettings) -> Result<Vec<Sample>, GameError> {
    let settings = GtIrlSettings {
        forward: CentralForward::Gradient(CentralGradientSettings {
            max_iters: s.gradient_iters,
            ..Default::default()
        }),
        dense,
        dense_limit: usize::MAX,
        ..Default::default()
    };
    let mut g = GtIrl::new(&case.game, &case.demos, &settings)?;
    g.warm_start(0, case.equilibrium.clone());
    let mut theta = case.game.thetas();
    if s.warm_up && !dense {
        nudge_learnable(&mut theta, &case.game, 2);
        let _ = g.evaluate(&theta)?;
    }
    repeat_within(s.repeats, s.budget, |k| {
        nudge_learnable(&mut theta, &case.game, k);
        let t = Instant::now();
        let e = g.evaluate(&theta)?;
        let total = t.elapsed().as_secs_f64();
        let sample = Sample {
            total,
            forward: e.forward_seconds,
            backward: e.backward_seconds,
            traffic: Traffic::default(),
            robot_max: f64::NAN,
            robot_mean: f64::NAN,
            robot_sum: f64::NAN,
            forward_status: e.forward_status,
            backward_status: e.backward_status,
            forward_iterations: Some(e.forward_iterations),
            backward_rounds: 0,
            backward_residual: e.backward_residual,
        };
        Ok((sample, total))
    })
}

/// The row of `samples`: medians over them, statuses and traffic of the last one.
fn row(method: Method, case: &Case, samples: &[Sample], note: String) -> ScaleRow {
    let m = case.robots();
    let last = samples.last().expect("at least one sample");
    let med = |f: &dyn Fn(&Sample) -> f64| -> Option<f64> {
        let v: Vec<f64> = samples.iter().map(f).collect();
        v.iter()
            .all(|x| x.is_finite())
            .then(|| Timing::from_samples(v).median)
    };
    let distributed = method.is_distributed();
    let per_robot = |n: u64| distributed.then(|| n as f64 / m as f64);
    ScaleRow {
        method: method.name(),
        graph: case.graph.clone(),
        robots: m,
        horizon: case.game.horizon,
        max_degree: case.max_degree(),
        unknowns: case.game.layout().total,
        total: Timing::from_samples(samples.iter().map(|x| x.total).collect()),
        forward_median: med(&|x| x.forward),
        backward_median: med(&|x| x.backward),
        forward_status: last.forward_status,
        backward_status: last.backward_status,
        forward_iterations: last.forward_iterations,
        backward_rounds: last.backward_rounds,
        backward_residual: last.backward_residual,
        messages_per_robot: per_robot(last.traffic.messages),
        bytes_per_robot: per_robot(last.traffic.bytes),
        consensus_messages_per_robot: per_robot(last.traffic.consensus_messages),
        rounds: distributed.then_some(last.traffic.rounds),
        robot_max: med(&|x| x.robot_max),
        robot_mean: med(&|x| x.robot_mean),
        outside_agents: if distributed {
            med(&|x| (x.total - x.robot_sum).max(0.0))
        } else {
            None
        },
        runs: samples.len(),
        note,
    }
}
