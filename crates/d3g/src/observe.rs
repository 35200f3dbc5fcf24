//! The observation model of demonstrations: which state components are observed (e.g.
//! positions only), at which steps (samples missing at random, each robot observed only
//! up to some step), with which noise, and so with which loss weights.
//!
//! It works through what the loss already does: an unobserved entry of a demonstration is
//! NaN (the loss and the Gauss–Newton matrix skip it), and a component's loss weight is
//! `1/σ²` of its noise (or a weight given). The mask is a function of the seed, the
//! demonstration and the robot only, so every robot can mask its own rows alone (the
//! distributed learner) and masking twice changes nothing.

use crate::demo::Demo;
use crate::game::Game;
use crate::learn::loss::{ComponentWeights, LossWeights};
use crate::trajectory::Trajectory;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// What is observed of every demonstration, and how well.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Observed state components by name (`None`: all). The initial state is not masked:
    /// it is known, or learned (`learning.unknown_x0`).
    pub states: Option<Vec<String>>,
    /// Whether controls are observed.
    pub controls: bool,
    /// Noise standard deviation σ per component name (state or control): generated
    /// demonstrations get it added, and the component's loss weight is `1/σ²`.
    pub noise: Vec<(String, f64)>,
    /// Loss weight per component name (overrides `1/σ²`).
    pub weights: Vec<(String, f64)>,
    /// Probability that a sample (a robot's state at a step t ≥ 1, with its control
    /// u^{t−1}) is missing.
    pub missing: f64,
    /// Per robot, the last observed step (empty: every robot to the horizon).
    pub until: Vec<usize>,
    /// Seed of the missing samples and of the noise.
    pub seed: u64,
}

impl Default for Observation {
    fn default() -> Self {
        Observation {
            states: None,
            controls: true,
            noise: Vec::new(),
            weights: Vec::new(),
            missing: 0.0,
            until: Vec::new(),
            seed: 0,
        }
    }
}

/// A refused observation: the key (`states`, `noise.px`, `until`) and what was expected.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationError {
    /// The key within the observation, e.g. `noise.vx`.
    pub key: String,
    /// What was expected.
    pub message: String,
}

impl std::fmt::Display for ObservationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "observe.{}: {}", self.key, self.message)
    }
}

impl Observation {
    /// Whether everything is observed exactly (the model changes nothing).
    pub fn is_complete(&self) -> bool {
        *self == Observation::default()
    }

    /// Checks the names against the game's models and the values' ranges.
    pub fn check(&self, game: &Game) -> Result<(), ObservationError> {
        let err = |key: String, message: String| Err(ObservationError { key, message });
        let states = names(game, false);
        let all = names(game, true);
        for n in self.states.iter().flatten() {
            if !states.contains(n) {
                return err(
                    "states".into(),
                    format!(
                        "`{n}` is no state component of the game's models (expected some of: {})",
                        states.join(", ")
                    ),
                );
            }
        }
        for (what, list) in [("noise", &self.noise), ("weights", &self.weights)] {
            for (n, v) in list {
                if !all.contains(n) {
                    return err(
                        format!("{what}.{n}"),
                        format!(
                            "`{n}` is no state or control component of the game's models \
                             (expected one of: {})",
                            all.join(", ")
                        ),
                    );
                }
                let ok = if what == "noise" {
                    *v > 0.0 && v.is_finite()
                } else {
                    *v >= 0.0 && v.is_finite()
                };
                if !ok {
                    let want = if what == "noise" {
                        "a standard deviation > 0"
                    } else {
                        "a weight ≥ 0"
                    };
                    return err(format!("{what}.{n}"), format!("expected {want}, got {v}"));
                }
            }
        }
        if !(0.0..1.0).contains(&self.missing) {
            return err(
                "missing".into(),
                format!("expected a fraction in [0, 1), got {}", self.missing),
            );
        }
        let m = game.robots.len();
        if !self.until.is_empty() && self.until.len() != m {
            return err(
                "until".into(),
                format!(
                    "expected one last observed step per robot ({m}), got {}",
                    self.until.len()
                ),
            );
        }
        if let Some((i, &t)) = self
            .until
            .iter()
            .enumerate()
            .find(|(_, &t)| t == 0 || t > game.horizon)
        {
            return err(
                "until".into(),
                format!(
                    "robot {i}: expected a step in 1..={} (the horizon), got {t}",
                    game.horizon
                ),
            );
        }
        Ok(())
    }

    /// Sets what is not observed of every demonstration to NaN.
    pub fn mask(&self, game: &Game, demos: &mut [Demo]) {
        for (d, demo) in demos.iter_mut().enumerate() {
            for (i, tr) in demo.robots.iter_mut().enumerate() {
                self.mask_robot(game, d, i, tr);
            }
        }
    }

    /// Sets what is not observed of robot i's trajectory in demonstration d to NaN (the
    /// same whichever process does it).
    pub fn mask_robot(&self, game: &Game, d: usize, i: usize, tr: &mut Trajectory) {
        if self.is_complete() {
            return;
        }
        let Some(robot) = game.robots.get(i) else {
            return;
        };
        let observed = self.observed_states(robot);
        let until = self.until.get(i).copied().unwrap_or(usize::MAX);
        let mut rng = stream(self.seed, 1, d, i);
        for t in 1..tr.states.len() {
            // One draw per sample, whatever else hides it, so that the mask of one step
            // does not depend on the others.
            let dropped = rng.gen::<f64>() < self.missing || t > until;
            let x = &mut tr.states[t];
            for (k, v) in x.iter_mut().enumerate() {
                if dropped || !observed.get(k).copied().unwrap_or(true) {
                    *v = f64::NAN;
                }
            }
            if let Some(u) = tr.controls.get_mut(t - 1) {
                if dropped || !self.controls {
                    u.iter_mut().for_each(|v| *v = f64::NAN);
                }
            }
        }
    }

    /// Adds the noise σ of each component to the observed entries (t ≥ 1) of generated
    /// demonstrations.
    pub fn add_noise(&self, game: &Game, demos: &mut [Demo]) {
        if self.noise.is_empty() {
            return;
        }
        let unit = Normal::new(0.0, 1.0).expect("valid normal");
        for (d, demo) in demos.iter_mut().enumerate() {
            for (i, (tr, robot)) in demo.robots.iter_mut().zip(&game.robots).enumerate() {
                let mut rng = stream(self.seed, 2, d, i);
                let sx = self.sigmas(robot.model.state_names());
                let su = self.sigmas(robot.model.control_names());
                for x in tr.states.iter_mut().skip(1) {
                    add(x, &sx, &unit, &mut rng);
                }
                for u in tr.controls.iter_mut() {
                    add(u, &su, &unit, &mut rng);
                }
            }
        }
    }

    /// `base` with each robot's per-component weights: the weight given, else `1/σ²` of
    /// the component's noise, else 1 (times `base`'s own).
    pub fn weights(&self, game: &Game, base: &LossWeights) -> LossWeights {
        if self.noise.is_empty() && self.weights.is_empty() {
            return base.clone();
        }
        let mut w = base.clone();
        w.robots = game
            .robots
            .iter()
            .map(|r| ComponentWeights {
                state: self.component_weights(r.model.state_names()),
                control: self.component_weights(r.model.control_names()),
            })
            .collect();
        w
    }

    fn component_weights(&self, names: &[&str]) -> Vec<f64> {
        names
            .iter()
            .map(|n| {
                let given = self.weights.iter().find(|(m, _)| m == n).map(|&(_, w)| w);
                let noise = self.noise.iter().find(|(m, _)| m == n).map(|&(_, s)| s);
                given.or(noise.map(|s| 1.0 / (s * s))).unwrap_or(1.0)
            })
            .collect()
    }

    fn sigmas(&self, names: &[&str]) -> Vec<f64> {
        names
            .iter()
            .map(|n| {
                self.noise
                    .iter()
                    .find(|(m, _)| m == n)
                    .map_or(0.0, |&(_, s)| s)
            })
            .collect()
    }

    /// Per state component of the robot's model, whether it is observed.
    fn observed_states(&self, robot: &crate::game::Robot) -> Vec<bool> {
        robot
            .model
            .state_names()
            .iter()
            .map(|n| {
                self.states
                    .as_ref()
                    .is_none_or(|s| s.iter().any(|m| m == n))
            })
            .collect()
    }
}

fn add(v: &mut [f64], sigma: &[f64], unit: &Normal<f64>, rng: &mut rand::rngs::StdRng) {
    for (x, &s) in v.iter_mut().zip(sigma) {
        let e = unit.sample(rng);
        if !x.is_nan() && s > 0.0 {
            *x += s * e;
        }
    }
}

/// The random stream `kind` of robot i in demonstration d.
fn stream(seed: u64, kind: u64, d: usize, i: usize) -> rand::rngs::StdRng {
    let mix = |a: u64, b: u64| (a ^ b).wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(29);
    rand::rngs::StdRng::seed_from_u64(mix(mix(mix(seed, kind), d as u64), i as u64))
}

/// Every state (and with `controls`, control) name of the game's models, once each.
fn names(game: &Game, controls: bool) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in &game.robots {
        let c: &[&str] = if controls {
            r.model.control_names()
        } else {
            &[]
        };
        for n in r.model.state_names().iter().chain(c) {
            if !out.iter().any(|m| m == n) {
                out.push((*n).to_string());
            }
        }
    }
    out
}
