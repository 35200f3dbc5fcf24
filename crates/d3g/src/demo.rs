//! Demonstrations: trajectories of every robot, generated from a game's true parameters or
//! read from files (the CLI does the I/O; this module checks shapes).

use crate::error::GameError;
use crate::forward::{solve, ForwardSettings, Status};
use crate::game::{Game, Layout};
use crate::trajectory::{self, Trajectory};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// One demonstration: every robot's trajectory; `robots[i].states[0]` is robot i's initial
/// state in this demonstration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Demo {
    /// Per robot.
    pub robots: Vec<Trajectory>,
}

impl Demo {
    /// Robot i's ξ_i = (x^1..x^T, u^0..u^{T-1}) in the layout's order (the first
    /// `layout.xi_size(i)` entries of z_i).
    pub fn xi(&self, layout: &Layout, i: usize) -> Vec<f64> {
        self.robots[i].xi(layout, i)
    }

    /// Whether every robot's every entry was observed.
    pub fn is_complete(&self) -> bool {
        self.robots.iter().all(Trajectory::is_complete)
    }

    /// Unknowns from the demonstration itself (zero co-states; unobserved entries filled
    /// in): the warm start of the first forward solve of its game.
    pub fn warm_start(&self, layout: &Layout) -> Vec<Vec<f64>> {
        trajectory::warm_start(&self.robots, layout)
    }

    /// The game with this demonstration's initial states.
    pub fn game_for(&self, game: &Game) -> Game {
        let mut g = game.clone();
        for (r, tr) in g.robots.iter_mut().zip(&self.robots) {
            r.x0 = tr.states[0].clone();
        }
        g
    }

    /// Checks robot count, horizon, dimensions and values against a game: the initial
    /// states finite, everything else finite or NaN (not observed: the loss skips it).
    /// Errors name the robot, the time step and what was expected.
    pub fn check(&self, game: &Game) -> Result<(), String> {
        let m = game.robots.len();
        if self.robots.len() != m {
            return Err(format!(
                "has {} robots, the scenario has {m}",
                self.robots.len()
            ));
        }
        for (i, (r, tr)) in game.robots.iter().zip(&self.robots).enumerate() {
            if tr.states.len() != game.horizon + 1 {
                return Err(format!(
                    "robot {i} has {} time steps, expected {} (horizon {} + 1)",
                    tr.states.len(),
                    game.horizon + 1,
                    game.horizon
                ));
            }
            if tr.controls.len() != game.horizon {
                return Err(format!(
                    "robot {i} has {} controls, expected {}",
                    tr.controls.len(),
                    game.horizon
                ));
            }
            for (t, x) in tr.states.iter().enumerate() {
                if x.len() != r.n() {
                    return Err(format!(
                        "robot {i}, t = {t}: state has {} entries, model `{}` has {}",
                        x.len(),
                        r.model.name(),
                        r.n()
                    ));
                }
                // Unobserved (NaN) is allowed after t = 0; infinities never.
                if let Some(k) = x
                    .iter()
                    .position(|v| !v.is_finite() && (t == 0 || !v.is_nan()))
                {
                    let why = if t == 0 {
                        "is not finite (the initial state must be known, or the component learned: learning.unknown_x0)"
                    } else {
                        "is infinite (an unobserved entry is NaN)"
                    };
                    return Err(format!(
                        "robot {i}, t = {t}: state `{}` {why}",
                        r.model.state_names()[k]
                    ));
                }
            }
            for (t, u) in tr.controls.iter().enumerate() {
                if u.len() != r.m() {
                    return Err(format!(
                        "robot {i}, t = {t}: control has {} entries, model `{}` has {}",
                        u.len(),
                        r.model.name(),
                        r.m()
                    ));
                }
                if let Some(k) = u.iter().position(|v| v.is_infinite()) {
                    return Err(format!(
                        "robot {i}, t = {t}: control `{}` is infinite (an unobserved entry is NaN)",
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
            robots: trajectory::from_unknowns(&g, &sol.z),
        };
        if spec.noise > 0.0 {
            for tr in &mut demo.robots {
                for x in tr.states.iter_mut().skip(1) {
                    x.iter_mut()
                        .for_each(|v| *v += spec.noise * unit.sample(&mut rng));
                }
                for u in tr.controls.iter_mut() {
                    u.iter_mut()
                        .for_each(|v| *v += spec.noise * unit.sample(&mut rng));
                }
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}
