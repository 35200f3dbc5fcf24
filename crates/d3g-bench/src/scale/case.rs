//! One size of the study: the game, its equilibrium at the true parameters, one noisy
//! demonstration of it, and the memory estimates that decide what is not run.

use super::{Method, ScaleSettings};
use crate::game::{graph_name, grid_game_with, learnable};
use d3g::demo::Demo;
use d3g::error::GameError;
use d3g::forward::{self, ForwardSettings, SolverKind, Status};
use d3g::game::Game;
use d3g::graph::GraphKind;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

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

impl Case {
    /// Builds the game, solves it at the true parameters (cold `best-response`: the
    /// equilibrium every method starts from) and makes one demonstration of that
    /// equilibrium plus Gaussian noise σ = 0.01 on states (t ≥ 1) and controls (seed 1).
    pub fn new(model: &str, m: usize, horizon: usize, kind: &GraphKind) -> Result<Case, GameError> {
        let game = grid_game_with(model, m, horizon, kind);
        let br = ForwardSettings::for_solver(SolverKind::BestResponse);
        let t = Instant::now();
        let sol = forward::solve(&game, &br, None)?;
        if sol.status != Status::Converged {
            return Err(GameError::Invalid(format!(
                "the equilibrium at the true parameters did not converge ({}, residual {:.2e})",
                sol.status, sol.residual
            )));
        }
        let mut demo = Demo {
            robots: d3g::trajectory::from_unknowns(&game, &sol.z),
        };
        add_noise(&mut demo, 0.01, 1);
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
        learnable(&self.game)
    }

    /// Largest number of neighbours.
    pub fn max_degree(&self) -> usize {
        (0..self.robots())
            .map(|i| self.game.graph.neighbours(i).len())
            .max()
            .unwrap_or(0)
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

/// Gaussian noise of standard deviation `sigma` on the states (t ≥ 1) and the controls,
/// robot by robot, from `seed`.
fn add_noise(demo: &mut Demo, sigma: f64, seed: u64) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let unit = Normal::new(0.0, 1.0).expect("valid normal");
    for tr in &mut demo.robots {
        for x in tr.states.iter_mut().skip(1) {
            x.iter_mut()
                .for_each(|v| *v += sigma * unit.sample(&mut rng));
        }
        for u in tr.controls.iter_mut() {
            u.iter_mut()
                .for_each(|v| *v += sigma * unit.sample(&mut rng));
        }
    }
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
