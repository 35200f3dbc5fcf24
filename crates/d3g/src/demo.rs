//! Demonstrations: trajectories of every robot, generated from a game's true parameters or
//! read from files (the CLI does the I/O; this module checks shapes).

use crate::error::GameError;
use crate::forward::{solve, ForwardSettings, Status};
use crate::game::{Game, Layout};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// One demonstration: per robot, states `x^0..x^T` and controls `u^0..u^{T-1}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// `states[i][t]` (t = 0..=T); `states[i][0]` is the demonstration's initial state.
    pub states: Vec<Vec<Vec<f64>>>,
    /// `controls[i][t]` (t = 0..T-1).
    pub controls: Vec<Vec<Vec<f64>>>,
}

impl Demo {
    /// Robot i's ξ_i = (x^1..x^T, u^0..u^{T-1}) in the layout's order (the first
    /// `layout.xi_size(i)` entries of z_i).
    pub fn xi(&self, layout: &Layout, i: usize) -> Vec<f64> {
        let mut v = Vec::with_capacity(layout.xi_size(i));
        for x in &self.states[i][1..] {
            v.extend_from_slice(x);
        }
        for u in &self.controls[i] {
            v.extend_from_slice(u);
        }
        v
    }

    /// The game with this demonstration's initial states.
    pub fn game_for(&self, game: &Game) -> Game {
        let mut g = game.clone();
        for (r, s) in g.robots.iter_mut().zip(&self.states) {
            r.x0 = s[0].clone();
        }
        g
    }

    /// Checks robot count, horizon, dimensions and finiteness against a game. Errors name
    /// the robot, the time step and what was expected.
    pub fn check(&self, game: &Game) -> Result<(), String> {
        let m = game.robots.len();
        if self.states.len() != m || self.controls.len() != m {
            return Err(format!(
                "has {} robots, the scenario has {m}",
                self.states.len()
            ));
        }
        for (i, r) in game.robots.iter().enumerate() {
            if self.states[i].len() != game.horizon + 1 {
                return Err(format!(
                    "robot {i} has {} time steps, expected {} (horizon {} + 1)",
                    self.states[i].len(),
                    game.horizon + 1,
                    game.horizon
                ));
            }
            if self.controls[i].len() != game.horizon {
                return Err(format!(
                    "robot {i} has {} controls, expected {}",
                    self.controls[i].len(),
                    game.horizon
                ));
            }
            for (t, x) in self.states[i].iter().enumerate() {
                if x.len() != r.n() {
                    return Err(format!(
                        "robot {i}, t = {t}: state has {} entries, model `{}` has {}",
                        x.len(),
                        r.model.name(),
                        r.n()
                    ));
                }
                if let Some(k) = x.iter().position(|v| !v.is_finite()) {
                    return Err(format!(
                        "robot {i}, t = {t}: state `{}` is not finite",
                        r.model.state_names()[k]
                    ));
                }
            }
            for (t, u) in self.controls[i].iter().enumerate() {
                if u.len() != r.m() {
                    return Err(format!(
                        "robot {i}, t = {t}: control has {} entries, model `{}` has {}",
                        u.len(),
                        r.model.name(),
                        r.m()
                    ));
                }
                if let Some(k) = u.iter().position(|v| !v.is_finite()) {
                    return Err(format!(
                        "robot {i}, t = {t}: control `{}` is not finite",
                        r.model.control_names()[k]
                    ));
                }
            }
        }
        Ok(())
    }
}

/// How to generate demonstrations.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoSpec {
    /// Number of demonstrations.
    pub count: usize,
    /// Standard deviation of the positions' perturbation of x^0 between demonstrations (the
    /// first demonstration starts at the scenario's x^0).
    pub perturbation: f64,
    /// Standard deviation of Gaussian noise added to states (t ≥ 1) and controls.
    pub noise: f64,
    /// Random seed.
    pub seed: u64,
}

/// Generates demonstrations as Nash equilibria of `game` (its current parameters are the
/// truth) from perturbed initial states, plus noise. Fails if a solve does not converge.
pub fn generate(
    game: &Game,
    spec: &DemoSpec,
    forward: &ForwardSettings,
) -> Result<Vec<Demo>, GameError> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed);
    let unit = Normal::new(0.0, 1.0).expect("valid normal");
    let mut demos = Vec::with_capacity(spec.count);
    for d in 0..spec.count {
        let mut g = game.clone();
        if d > 0 {
            for r in &mut g.robots {
                r.x0[0] += spec.perturbation * unit.sample(&mut rng);
                r.x0[1] += spec.perturbation * unit.sample(&mut rng);
            }
        }
        let sol = solve(&g, forward, None)?;
        if sol.status != Status::Converged {
            return Err(GameError::Invalid(format!(
                "demonstration {d}: the forward solve did not converge ({}, residual {:.2e})",
                sol.status, sol.residual
            )));
        }
        let mut demo = Demo {
            states: (0..g.robots.len()).map(|i| sol.states(&g, i)).collect(),
            controls: (0..g.robots.len()).map(|i| sol.controls(&g, i)).collect(),
        };
        if spec.noise > 0.0 {
            for i in 0..g.robots.len() {
                for x in demo.states[i].iter_mut().skip(1) {
                    x.iter_mut()
                        .for_each(|v| *v += spec.noise * unit.sample(&mut rng));
                }
                for u in demo.controls[i].iter_mut() {
                    u.iter_mut()
                        .for_each(|v| *v += spec.noise * unit.sample(&mut rng));
                }
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}
