//! Benchmark games and timing loops (no file I/O: callers write the results).

use crate::backward::{BackwardKind, BackwardSettings};
use crate::cost::{Collision, Control, Formation, Goal};
use crate::demo::{generate, DemoSpec};
use crate::forward::{solve, ForwardSettings, SolverKind, Status};
use crate::game::{Game, Robot};
use crate::graph::{Graph, GraphKind};
use crate::learn::{GradientMode, LearnSettings, Learner};
use crate::model::builtin;
use std::sync::Arc;
use std::time::Instant;

pub mod scale;

/// `m` robots of `model` on a grid (spacing 1 m), each driving 3 m forward (+y) to a goal
/// while keeping its grid slot relative to its neighbours and avoiding them; k-nearest-
/// neighbour graph (k = 4, or complete for m ≤ 5). Goal, control, formation, collision.
/// Learnable: goal and formation weights.
pub fn grid_game(model: &str, m: usize, horizon: usize) -> Game {
    let kind = if m <= 5 {
        GraphKind::Complete
    } else {
        GraphKind::Knn(4)
    };
    grid_game_with(model, m, horizon, &kind)
}

/// [`grid_game`] with another communication graph (e.g. [`GraphKind::Complete`] at every
/// size, or k-nearest neighbours with another k).
pub fn grid_game_with(model: &str, m: usize, horizon: usize, kind: &GraphKind) -> Game {
    let cols = (m as f64).sqrt().ceil() as usize;
    let mut robots = Vec::with_capacity(m);
    for i in 0..m {
        let (cx, cy) = ((i % cols) as f64, (i / cols) as f64);
        let mdl = builtin(model).expect("built-in model");
        let mut x0 = vec![0.0; mdl.state_names().len()];
        x0[0] = cx;
        x0[1] = cy;
        if model != "double_integrator" && model != "planar_quadrotor" {
            x0[2] = std::f64::consts::FRAC_PI_2; // heading +y
        }
        // Small deterministic offsets break symmetry.
        let jitter = 0.05 * (((i * 37) % 11) as f64 / 10.0 - 0.5);
        let mut r = Robot::new(mdl, x0, [cx + jitter, cy + 3.0]);
        r.slot = [cx, cy];
        r.add_term(Arc::new(Goal), 1.0, Some(10.0));
        r.add_term(Arc::new(Control::default()), 0.1, None);
        r.add_term(Arc::new(Formation), 0.5, None);
        r.add_term(Arc::new(Collision::default()), 0.01, None);
        for name in ["goal.weight", "formation.weight"] {
            let k = r.param_index(name).expect("param");
            r.params[k].learnable = true;
            r.params[k].lower = 1e-6;
        }
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon,
        dt: 0.1,
        graph: Graph::build(kind, m, &pos).expect("connected grid graph"),
        robots,
        obstacles: Vec::new(),
    }
}

/// Timing of repeated runs: median, min and max seconds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Timing {
    /// Median (s).
    pub median: f64,
    /// Fastest (s).
    pub min: f64,
    /// Slowest (s).
    pub max: f64,
}

impl Timing {
    /// From samples (seconds).
    pub fn from_samples(mut s: Vec<f64>) -> Self {
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        };
        Timing {
            median,
            min: s.first().copied().unwrap_or(f64::NAN),
            max: s.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// One forward-solve measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ForwardRow {
    /// Solver name.
    pub solver: &'static str,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Cold-start solve time.
    pub time: Timing,
    /// Iterations or rounds.
    pub iterations: usize,
    /// Final status.
    pub status: Status,
    /// Final ||K||∞.
    pub residual: f64,
    /// Messages per robot (distributed solvers).
    pub messages_per_robot: f64,
    /// Payload bytes sent per robot (distributed solvers).
    pub bytes_per_robot: f64,
    /// Timed runs (fewer than asked for when over the time budget).
    pub runs: usize,
    /// Unknowns of the joint KKT system (states, controls, co-states of all robots).
    pub unknowns: usize,
}

/// Times cold-start forward solves of [`grid_game`] (`repeats` runs, median reported).
pub fn forward_solve(
    model: &str,
    m: usize,
    horizon: usize,
    solver: SolverKind,
    max_iters: usize,
    repeats: usize,
) -> ForwardRow {
    forward_solve_within(model, m, horizon, solver, max_iters, repeats, f64::INFINITY)
}

/// Like [`forward_solve`], but stops repeating once the runs so far took more than
/// `budget` seconds in total (at least one run is always made; [`ForwardRow::runs`] says
/// how many were).
pub fn forward_solve_within(
    model: &str,
    m: usize,
    horizon: usize,
    solver: SolverKind,
    max_iters: usize,
    repeats: usize,
    budget: f64,
) -> ForwardRow {
    let game = grid_game(model, m, horizon);
    let settings = ForwardSettings::for_solver(solver).with_max_iters(max_iters);
    let mut samples = Vec::new();
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let sol = solve(&game, &settings, None).expect("valid benchmark game");
        samples.push(t.elapsed().as_secs_f64());
        last = Some(sol);
        if samples.iter().sum::<f64>() > budget {
            break;
        }
    }
    let sol = last.expect("at least one run");
    ForwardRow {
        solver: solver.name(),
        robots: m,
        horizon,
        runs: samples.len(),
        time: Timing::from_samples(samples),
        iterations: sol.iterations,
        status: sol.status,
        residual: sol.residual,
        messages_per_robot: sol.traffic.messages as f64 / m as f64,
        bytes_per_robot: sol.traffic.bytes as f64 / m as f64,
        unknowns: game.layout().total,
    }
}

/// One learning-iteration measurement.
#[derive(Debug, Clone, serde::Serialize)]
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
    let demos = generate(
        &truth,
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
    let mut learner = Learner::new(&truth, demos, settings).expect("learner");
    let mut theta: Vec<Vec<f64>> = truth.thetas();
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
    let (mut tot, mut fw, mut bw) = (Vec::new(), Vec::new(), Vec::new());
    let mut last = None;
    for k in 0..repeats.max(1) {
        // Move the parameters a little, as a learning step would.
        for th in theta.iter_mut() {
            th[0] *= 1.0 + 1e-3 * (1 + k % 3) as f64;
        }
        let t = Instant::now();
        let e = learner.evaluate(&theta).expect("iteration");
        tot.push(t.elapsed().as_secs_f64());
        fw.push(e.forward_seconds);
        bw.push(e.backward_seconds);
        last = Some(e);
        if tot.iter().sum::<f64>() > budget {
            break;
        }
    }
    let e = last.expect("one run");
    let learnable: usize = truth
        .robots
        .iter()
        .map(|r| r.params.iter().filter(|p| p.learnable).count())
        .sum();
    LearnRow {
        backward: backward.name(),
        mode: mode.to_string(),
        robots: m,
        horizon,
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
            GradientMode::Local => learnable,
        },
    }
}
