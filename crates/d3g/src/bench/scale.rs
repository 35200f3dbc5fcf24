//! The scalability study (issue 5): one learning iteration of D3G and of the baselines on
//! [`grid_game_with`](super::grid_game_with) against the number of robots, with the split
//! forward/backward, messages per robot and the per-robot local compute time.
//!
//! Every method starts its timed iterations from the same place: the Nash equilibrium at
//! the true parameters, found once per size by a cold `best-response` solve, of which the
//! demonstration is a noisy copy ([`Case::new`], untimed). Before each timed iteration the parameters
//! are moved slightly (the first one by 0.1–0.3 %), as a learning step would, and the forward
//! solve is warm-started from the previous iterate, as in learning. No file I/O here; memory
//! is measured by the caller (the CLI's counting allocator).

use super::Timing;
use crate::backward::{BackwardKind, BackwardSettings};
use crate::baselines::{ikkt, CentralForward, CentralGradientSettings, GtIrl, GtIrlSettings};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, SolverKind, Status};
use crate::game::{Game, Layout};
use crate::graph::GraphKind;
use crate::learn::{GradientMode, LearnSettings, Learner};
use crate::runtime::{agent_clock, Traffic};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

/// A method of the scalability study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// D3G as in the paper: `gradient-play` forward (Algorithm 3), `network-flow-plain`
    /// backward (Algorithm 2 as printed, sign repaired), `local` gradient (eq. 4–5).
    D3gPaper,
    /// D3G with our distributed fast solvers: `best-response` forward, `block-jacobi`
    /// backward, `full` gradient (one adjoint solve).
    D3gFast,
    /// D3G's centralized reference: `newton` forward, `direct` backward, `full` gradient.
    D3gNewton,
    /// GT-IRL with the dense backward (one dense LU of `A Y = −C`, as the original), forward
    /// by centralized gradient descent.
    GtIrlDense,
    /// GT-IRL with the sparse backward (sparse LU), forward by centralized gradient descent.
    GtIrlSparse,
    /// Inverse KKT: time to its solution (per-robot least squares, no forward solve).
    Ikkt,
}

impl Method {
    /// All methods, in table order.
    pub const ALL: [Method; 6] = [
        Method::D3gPaper,
        Method::D3gFast,
        Method::D3gNewton,
        Method::GtIrlDense,
        Method::GtIrlSparse,
        Method::Ikkt,
    ];

    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Method::D3gPaper => "d3g-paper",
            Method::D3gFast => "d3g-fast",
            Method::D3gNewton => "d3g-newton",
            Method::GtIrlDense => "gt-irl-dense",
            Method::GtIrlSparse => "gt-irl-sparse",
            Method::Ikkt => "ikkt",
        }
    }

    /// What it consists of, for tables.
    pub fn description(self) -> &'static str {
        match self {
            Method::D3gPaper => "gradient-play + network-flow-plain, local gradient",
            Method::D3gFast => "best-response + block-jacobi, full gradient",
            Method::D3gNewton => "newton + direct (sparse LU), full gradient",
            Method::GtIrlDense => "central gradient descent + dense LU of A Y = -C",
            Method::GtIrlSparse => "central gradient descent + sparse LU of A Y = -C",
            Method::Ikkt => "per-robot KKT-residual least squares, no forward solve",
        }
    }

    /// Whether its per-robot steps run as agents exchanging messages (so messages and the
    /// per-robot compute are measured).
    pub fn is_distributed(self) -> bool {
        matches!(self, Method::D3gPaper | Method::D3gFast)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown method `{s}`; expected one of {}",
                    Method::ALL.map(Method::name).join(", ")
                )
            })
    }
}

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

/// One size of the study: the game, one demonstration and the equilibrium every method
/// starts from.
pub struct Case {
    /// The game at the true parameters.
    pub game: Game,
    /// Graph name (`knn4`, `complete`, …).
    pub graph: String,
    /// One demonstration (equilibrium at the true parameters plus noise σ = 0.01).
    pub demos: Vec<Demo>,
    /// The equilibrium at the true parameters (warm start of every method).
    pub equilibrium: Vec<Vec<f64>>,
    /// Seconds to find the equilibrium (cold `best-response` solve) and make the
    /// demonstration.
    pub demo_seconds: f64,
    /// Rounds of that solve.
    pub warm_rounds: usize,
}

/// Unknowns `z_i = (x^1..x^T, u^0..u^{T-1}, λ = 0)` from a demonstration.
pub fn warm_from_demo(demo: &Demo, layout: &Layout) -> Vec<Vec<f64>> {
    demo.warm_start(layout)
}

/// A graph kind's short name.
pub fn graph_name(kind: &GraphKind) -> String {
    match kind {
        GraphKind::Complete => "complete".into(),
        GraphKind::Ring => "ring".into(),
        GraphKind::Path => "path".into(),
        GraphKind::Star => "star".into(),
        GraphKind::Knn(k) => format!("knn{k}"),
        GraphKind::Edges(_) => "edges".into(),
    }
}

impl Case {
    /// Builds the game, solves it at the true parameters (cold `best-response`: the
    /// equilibrium every method starts from) and makes one demonstration of that
    /// equilibrium plus Gaussian noise σ = 0.01 on states (t ≥ 1) and controls (seed 1).
    pub fn new(model: &str, m: usize, horizon: usize, kind: &GraphKind) -> Result<Case, GameError> {
        let game = super::grid_game_with(model, m, horizon, kind);
        let br = ForwardSettings::for_solver(SolverKind::BestResponse);
        let t = Instant::now();
        let sol = forward::solve(&game, &br, None)?;
        if sol.status != Status::Converged {
            return Err(GameError::Invalid(format!(
                "the equilibrium at the true parameters did not converge ({}, residual {:.2e})",
                sol.status, sol.residual
            )));
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let unit = Normal::new(0.0, 1.0).expect("valid normal");
        let mut demo = Demo {
            robots: crate::trajectory::from_unknowns(&game, &sol.z),
        };
        for tr in &mut demo.robots {
            for x in tr.states.iter_mut().skip(1) {
                x.iter_mut()
                    .for_each(|v| *v += 0.01 * unit.sample(&mut rng));
            }
            for u in tr.controls.iter_mut() {
                u.iter_mut()
                    .for_each(|v| *v += 0.01 * unit.sample(&mut rng));
            }
        }
        Ok(Case {
            graph: graph_name(kind),
            demos: vec![demo],
            warm_rounds: sol.iterations,
            equilibrium: sol.z,
            demo_seconds: t.elapsed().as_secs_f64(),
            game,
        })
    }

    /// Robots.
    pub fn robots(&self) -> usize {
        self.game.robots.len()
    }

    /// Learnable parameters of all robots.
    pub fn learnable(&self) -> usize {
        self.game
            .robots
            .iter()
            .map(|r| r.params.iter().filter(|p| p.learnable).count())
            .sum()
    }

    /// Estimated memory (bytes) of network-flow's agent states with `c` right-hand sides:
    /// every robot holds `Z` for itself and a copy per neighbour, each the size of the whole
    /// system (`total × c`).
    pub fn network_flow_bytes(&self, c: usize) -> f64 {
        let total = self.game.layout().total as f64;
        let copies: usize = (0..self.robots())
            .map(|i| self.game.graph.neighbours(i).len() + 1)
            .sum();
        copies as f64 * total * c as f64 * 8.0
    }

    /// Bytes of the dense `A` (total²) plus its right-hand sides and solution.
    pub fn dense_bytes(&self) -> f64 {
        let total = self.game.layout().total as f64;
        8.0 * total * (total + 2.0 * self.learnable() as f64)
    }
}

/// One measurement of the study.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScaleRow {
    /// Method name.
    pub method: &'static str,
    /// Graph name.
    pub graph: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Largest number of neighbours.
    pub max_degree: usize,
    /// Unknowns of the joint KKT system.
    pub unknowns: usize,
    /// Whole iteration (ikkt: its solution).
    pub total: Timing,
    /// Forward part (median, s); `None` for ikkt.
    pub forward_median: Option<f64>,
    /// Backward part incl. the KKT evaluation (median, s); `None` for ikkt.
    pub backward_median: Option<f64>,
    /// Forward status of the last timed iteration (ikkt: its status).
    pub forward_status: Status,
    /// Backward status of the last timed iteration.
    pub backward_status: Status,
    /// Forward iterations or rounds of the last timed iteration, where known.
    pub forward_iterations: Option<usize>,
    /// Backward rounds of the last timed iteration (0 for direct/dense).
    pub backward_rounds: usize,
    /// Backward relative residual of the last timed iteration.
    pub backward_residual: f64,
    /// Messages per robot per iteration (distributed methods).
    pub messages_per_robot: Option<f64>,
    /// Payload bytes per robot per iteration (distributed methods).
    pub bytes_per_robot: Option<f64>,
    /// Of the messages per robot, those of the max-consensus of global stopping rules.
    pub consensus_messages_per_robot: Option<f64>,
    /// Communication rounds of the iteration (distributed methods).
    pub rounds: Option<u64>,
    /// Per iteration, the most any robot spent inside its own steps (median over the timed
    /// iterations, s). ikkt: the slowest robot's problem.
    pub robot_max: Option<f64>,
    /// Per iteration, the mean over robots of the time inside their own steps (median, s).
    pub robot_mean: Option<f64>,
    /// Per iteration, the time outside the robots' steps (median, s): KKT evaluation,
    /// per-robot factorisations and bookkeeping the current code runs centrally, although
    /// each robot's share of it reads only its own and its neighbours' data.
    pub outside_agents: Option<f64>,
    /// Timed iterations.
    pub runs: usize,
    /// Caveats (caps reached, …).
    pub note: String,
}

/// Why a method is not run on a case (memory estimates), or `None`.
pub fn skip_reason(method: Method, case: &Case, s: &ScaleSettings) -> Option<String> {
    let gib = |b: f64| b / (1u64 << 30) as f64;
    match method {
        Method::D3gPaper => {
            let b = case.network_flow_bytes(case.learnable());
            (b > s.network_flow_memory_limit).then(|| {
                format!(
                    "out of memory estimate: network-flow's Z_i is the size of the whole \
                     system ({} unknowns × {} columns), one per robot and per neighbour copy: \
                     {:.1} GiB > limit {:.1} GiB",
                    case.game.layout().total,
                    case.learnable(),
                    gib(b),
                    gib(s.network_flow_memory_limit)
                )
            })
        }
        Method::GtIrlDense => {
            let b = case.dense_bytes();
            (b > s.dense_memory_limit).then(|| {
                format!(
                    "out of memory estimate: the dense A is {n}×{n}: {:.1} GiB > limit {:.1} GiB",
                    gib(b),
                    gib(s.dense_memory_limit),
                    n = case.game.layout().total
                )
            })
        }
        _ => None,
    }
}

/// Moves every learnable parameter's first value slightly, as a learning step would.
fn nudge(theta: &mut [Vec<f64>], k: usize) {
    for th in theta.iter_mut() {
        th[0] *= 1.0 + 1e-3 * (1 + k % 3) as f64;
    }
}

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
    let m = case.robots();
    let layout = case.game.layout();
    let mut samples: Vec<Sample> = Vec::new();
    let mut note = String::new();
    match method {
        Method::Ikkt => {
            for _ in 0..s.repeats.max(1) {
                let t = Instant::now();
                let r = ikkt(&case.game, &case.demos, &Default::default())?;
                let total = t.elapsed().as_secs_f64();
                let per: Vec<f64> = r.robots.iter().map(|p| p.seconds).collect();
                samples.push(Sample {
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
                });
                if samples.iter().map(|x| x.total).sum::<f64>() > s.budget {
                    break;
                }
            }
        }
        Method::D3gPaper | Method::D3gFast | Method::D3gNewton => {
            let (forward, backward, mode) = match method {
                Method::D3gPaper => (
                    ForwardSettings::for_solver(SolverKind::GradientPlay)
                        .with_max_iters(s.gradient_iters),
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
            let settings = LearnSettings {
                forward,
                backward,
                mode,
                ..Default::default()
            };
            let mut learner = Learner::new(&case.game, case.demos.clone(), settings)?;
            learner.warm_start(0, case.equilibrium.clone());
            let mut theta = case.game.thetas();
            if s.warm_up && method != Method::D3gPaper {
                // Untimed first iteration: symbolic analyses, workspaces, convexity check.
                // (network-flow's cost is all in its rounds, the same every iteration.)
                nudge(&mut theta, 2);
                let _ = learner.evaluate(&theta)?;
            }
            for k in 0..s.repeats.max(1) {
                nudge(&mut theta, k);
                agent_clock::start();
                let t = Instant::now();
                let e = learner.evaluate(&theta);
                let total = t.elapsed().as_secs_f64();
                let clock = agent_clock::stop().unwrap_or_default();
                let e = e?;
                let distributed = method.is_distributed();
                samples.push(Sample {
                    total,
                    forward: e.forward_seconds,
                    backward: e.backward_seconds,
                    traffic: e.traffic.clone(),
                    robot_max: if distributed { clock.max() } else { f64::NAN },
                    robot_mean: if distributed { clock.mean() } else { f64::NAN },
                    robot_sum: if distributed { clock.sum() } else { f64::NAN },
                    forward_status: e.forward_status,
                    backward_status: e.backward_status,
                    forward_iterations: None,
                    backward_rounds: e.backward_rounds,
                    backward_residual: e.backward_residual,
                });
                if samples.iter().map(|x| x.total).sum::<f64>() > s.budget {
                    break;
                }
            }
            if method == Method::D3gPaper {
                note = format!(
                    "gradient-play capped at {} iterations, network-flow-plain at {} rounds",
                    s.gradient_iters, s.network_flow_rounds
                );
            }
        }
        Method::GtIrlDense | Method::GtIrlSparse => {
            let dense = method == Method::GtIrlDense;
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
                nudge(&mut theta, 2);
                let _ = g.evaluate(&theta)?;
            }
            for k in 0..s.repeats.max(1) {
                nudge(&mut theta, k);
                let t = Instant::now();
                let e = g.evaluate(&theta)?;
                let total = t.elapsed().as_secs_f64();
                samples.push(Sample {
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
                });
                if samples.iter().map(|x| x.total).sum::<f64>() > s.budget {
                    break;
                }
            }
            note = format!(
                "central gradient descent capped at {} iterations",
                s.gradient_iters
            );
        }
    }
    let last = samples.last().expect("at least one sample");
    let med = |f: &dyn Fn(&Sample) -> f64| -> Option<f64> {
        let v: Vec<f64> = samples.iter().map(f).collect();
        v.iter()
            .all(|x| x.is_finite())
            .then(|| Timing::from_samples(v).median)
    };
    let distributed = method.is_distributed();
    let row = ScaleRow {
        method: method.name(),
        graph: case.graph.clone(),
        robots: m,
        horizon: case.game.horizon,
        max_degree: (0..m)
            .map(|i| case.game.graph.neighbours(i).len())
            .max()
            .unwrap_or(0),
        unknowns: layout.total,
        total: Timing::from_samples(samples.iter().map(|x| x.total).collect()),
        forward_median: med(&|x| x.forward),
        backward_median: med(&|x| x.backward),
        forward_status: last.forward_status,
        backward_status: last.backward_status,
        forward_iterations: last.forward_iterations,
        backward_rounds: last.backward_rounds,
        backward_residual: last.backward_residual,
        messages_per_robot: distributed.then(|| last.traffic.messages as f64 / m as f64),
        bytes_per_robot: distributed.then(|| last.traffic.bytes as f64 / m as f64),
        consensus_messages_per_robot: distributed
            .then(|| last.traffic.consensus_messages as f64 / m as f64),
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
    };
    Ok(row)
}
