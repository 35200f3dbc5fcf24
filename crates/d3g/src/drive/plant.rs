//! The built-in plant: what the robots drive in when no real robot or simulator is
//! attached. It integrates each robot's own model at a finer step than the game's, with
//! hard actuator limits, seeded process and measurement noise, an optional control delay
//! and an optional model mismatch, so that the plant is not the game's own model.
//!
//! The models are defined in discrete time (`docs/models.md`), so "finer" means the
//! model's step applied `substeps` times at `dt / substeps`: for the Euler models
//! (unicycles, quadrotor) that is their continuous dynamics integrated ten times more
//! finely than the game assumes; with `substeps = 1` the plant is the game's model
//! exactly (what the time-consistency test uses).

use crate::game::{Game, Robot};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// How the plant departs from the game's model.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantOptions {
    /// Integration sub-steps per control period (≥ 1).
    pub substeps: usize,
    /// Standard deviation of the process noise added to every position component per
    /// control step (m).
    pub noise: f64,
    /// Standard deviation of the measurement noise on every position component (m).
    pub measurement_noise: f64,
    /// Relative model mismatch: the plant's `accel_gain`, `mass` and `inertia` are the
    /// game's times `1 + mismatch`; a model without such parameters gets its controls
    /// scaled by `1 + mismatch` instead.
    pub mismatch: f64,
    /// Control periods between a control being computed and the plant applying it (the
    /// plant applies zero controls until the first arrives).
    pub delay: usize,
    /// Seed of the noise (the same seed gives the same noise, whatever the controls).
    pub seed: u64,
    /// Clamp controls to the actuator limits of [`actuator_limits`].
    pub limits: bool,
}

impl Default for PlantOptions {
    fn default() -> Self {
        PlantOptions {
            substeps: 10,
            noise: 0.0,
            measurement_noise: 0.0,
            mismatch: 0.0,
            delay: 0,
            seed: 0,
            limits: true,
        }
    }
}

impl PlantOptions {
    /// The game's own model, exactly: one sub-step, no noise, no mismatch, no delay.
    pub fn exact() -> Self {
        PlantOptions {
            substeps: 1,
            ..PlantOptions::default()
        }
    }

    /// Refuses options the plant cannot run with (named as the CLI flags).
    pub fn validate(&self) -> Result<(), String> {
        if self.substeps == 0 {
            return Err("--substeps must be at least 1".into());
        }
        for (name, v) in [
            ("--noise", self.noise),
            ("--measurement-noise", self.measurement_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a finite number ≥ 0, got {v}"));
            }
        }
        if !(self.mismatch.is_finite() && self.mismatch > -1.0 && self.mismatch < 10.0) {
            return Err(format!(
                "--mismatch must be a fraction in (-1, 10), got {}",
                self.mismatch
            ));
        }
        Ok(())
    }
}

/// Hard limits on one robot's controls, `(lower, upper)` per control component, for the
/// built-in models: a quadrotor rotor pushes between 0 and the robot's weight (`[0, m g]`
/// each: a thrust-to-weight ratio of 2). The unicycles' limits are their speed and turn
/// rate (burger 0.22 m/s and 2.84 rad/s, waffle 0.26 m/s and 1.82 rad/s), which their
/// dynamics already saturate, in the plant as in the game; their commands are not
/// clamped. The double integrator is unlimited.
pub fn actuator_limits(robot: &Robot) -> Vec<(f64, f64)> {
    let m = robot.m();
    let value = |name: &str| {
        robot
            .param_index(&format!("dynamics.{name}"))
            .map(|k| robot.params[k].value)
    };
    match robot.model.name() {
        "planar_quadrotor" => {
            let weight = value("mass").unwrap_or(1.0) * value("gravity").unwrap_or(9.81);
            vec![(0.0, weight); m]
        }
        _ => vec![(f64::NEG_INFINITY, f64::INFINITY); m],
    }
}

/// The plant: every robot's true state, held robots, the pending delayed controls and the
/// noise stream.
pub struct Plant {
    game: Game,
    options: PlantOptions,
    /// True states.
    states: Vec<Vec<f64>>,
    /// The plant's dynamics parameters per robot (the game's, mismatched).
    params: Vec<Vec<f64>>,
    /// Control gain per robot (1 unless the model has no parameter to mismatch).
    gain: Vec<f64>,
    limits: Vec<Vec<(f64, f64)>>,
    /// Robots held where they stopped (killed or lost).
    held: Vec<bool>,
    /// Controls waiting out the delay, oldest first.
    queue: std::collections::VecDeque<Vec<Vec<f64>>>,
    rng: StdRng,
}

/// Dynamics parameters the mismatch scales.
const MISMATCHED: [&str; 3] = ["accel_gain", "mass", "inertia"];

impl Plant {
    /// A plant for `game`'s robots starting at their `x0`.
    pub fn new(game: &Game, options: &PlantOptions) -> Self {
        let mut params = Vec::new();
        let mut gain = Vec::new();
        for r in &game.robots {
            let mut scaled = false;
            let p: Vec<f64> = r
                .model_params
                .iter()
                .enumerate()
                .map(|(j, &k)| {
                    let name = r.model.param_names()[j];
                    let v = r.params[k].value;
                    if MISMATCHED.contains(&name) {
                        scaled = true;
                        v * (1.0 + options.mismatch)
                    } else {
                        v
                    }
                })
                .collect();
            params.push(p);
            gain.push(if scaled { 1.0 } else { 1.0 + options.mismatch });
        }
        Plant {
            game: game.clone(),
            options: options.clone(),
            states: game.robots.iter().map(|r| r.x0.clone()).collect(),
            params,
            gain,
            limits: game.robots.iter().map(actuator_limits).collect(),
            held: vec![false; game.robots.len()],
            queue: Default::default(),
            rng: StdRng::seed_from_u64(options.seed),
        }
    }

    /// The true states.
    pub fn states(&self) -> &[Vec<f64>] {
        &self.states
    }

    /// Holds robot `i` where it is from now on (zero control, no noise).
    pub fn hold(&mut self, i: usize) {
        self.held[i] = true;
    }

    /// Whether robot `i` is held.
    pub fn is_held(&self, i: usize) -> bool {
        self.held[i]
    }

    /// What each robot measures: its true state with measurement noise on the position.
    /// Draws the same numbers whatever the states are.
    pub fn measure(&mut self) -> Vec<Vec<f64>> {
        let mut out = self.states.clone();
        let sigma = self.options.measurement_noise;
        for (i, y) in out.iter_mut().enumerate() {
            let draws = self.draw_pair(sigma);
            if let Some(p) = self.game.robots[i].model.position_indices() {
                y[p[0]] += draws[0];
                y[p[1]] += draws[1];
            }
        }
        out
    }

    /// One control period: queues `controls` (one per robot) behind the delay, applies
    /// the controls due now (clamped, gained) with `substeps` model steps, then adds
    /// process noise to the positions. Returns the controls applied (after the limits).
    pub fn step(&mut self, controls: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.queue.push_back(controls.to_vec());
        let due = if self.queue.len() > self.options.delay {
            self.queue.pop_front().expect("queued")
        } else {
            self.game.robots.iter().map(|r| vec![0.0; r.m()]).collect()
        };
        let mut applied = Vec::with_capacity(due.len());
        let h = self.game.dt / self.options.substeps as f64;
        for (i, u) in due.into_iter().enumerate() {
            let noise = self.draw_pair(self.options.noise);
            let r = &self.game.robots[i];
            let u: Vec<f64> = if self.held[i] {
                vec![0.0; u.len()]
            } else if self.options.limits {
                u.iter()
                    .zip(&self.limits[i])
                    .map(|(&v, &(lo, hi))| v.clamp(lo, hi))
                    .collect()
            } else {
                u
            };
            if !self.held[i] {
                let pushed: Vec<f64> = u.iter().map(|v| v * self.gain[i]).collect();
                let mut next = vec![0.0; r.n()];
                for _ in 0..self.options.substeps {
                    r.model
                        .step_f64(&self.states[i], &pushed, &self.params[i], h, &mut next);
                    std::mem::swap(&mut self.states[i], &mut next);
                }
                if let Some(p) = r.model.position_indices() {
                    self.states[i][p[0]] += noise[0];
                    self.states[i][p[1]] += noise[1];
                }
            }
            applied.push(u);
        }
        applied
    }

    /// Two normal draws of standard deviation `sigma` (always drawn, so that the stream
    /// does not depend on which robots are held or how noisy the plant is).
    fn draw_pair(&mut self, sigma: f64) -> [f64; 2] {
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        let a: f64 = unit.sample(&mut self.rng);
        let b: f64 = unit.sample(&mut self.rng);
        [a * sigma, b * sigma]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario;

    fn swap() -> Game {
        scenario::builtin("swap").unwrap().unwrap().game
    }

    #[test]
    fn an_exact_plant_is_the_game_model() {
        let game = swap();
        let mut plant = Plant::new(&game, &PlantOptions::exact());
        let u: Vec<Vec<f64>> = game.robots.iter().map(|_| vec![0.3, 0.2]).collect();
        plant.step(&u);
        for (i, r) in game.robots.iter().enumerate() {
            let p: Vec<f64> = r.model_params.iter().map(|&k| r.params[k].value).collect();
            let mut next = vec![0.0; r.n()];
            r.model.step_f64(&r.x0, &u[i], &p, game.dt, &mut next);
            assert_eq!(plant.states()[i], next);
        }
    }

    #[test]
    fn the_noise_depends_on_the_seed_alone_and_held_robots_stay() {
        let game = swap();
        let opts = PlantOptions {
            noise: 0.01,
            measurement_noise: 0.01,
            mismatch: 0.1,
            seed: 7,
            ..PlantOptions::default()
        };
        let run = |u: f64, hold: bool| {
            let mut plant = Plant::new(&game, &opts);
            if hold {
                plant.hold(2);
            }
            let c: Vec<Vec<f64>> = game.robots.iter().map(|_| vec![u, 0.0]).collect();
            let mut y = Vec::new();
            for _ in 0..5 {
                plant.step(&c);
                y.push(plant.measure());
            }
            (plant.states().to_vec(), y)
        };
        let (a, ya) = run(0.2, false);
        let (b, yb) = run(0.2, false);
        assert_eq!(a, b);
        assert_eq!(ya, yb);
        // Robot 0's noise does not change when robot 2 is held.
        let (c, _) = run(0.2, true);
        assert_eq!(a[0], c[0]);
        assert_eq!(c[2], game.robots[2].x0);
        // Measurement noise is noise on the truth (1 cm: within 6 σ).
        let err = (ya[4][0][0] - a[0][0]).abs();
        assert!(err > 0.0 && err < 0.06, "{err}");
    }

    #[test]
    fn a_delay_applies_zero_controls_first_and_thrust_limits_clamp() {
        let game = swap();
        let opts = PlantOptions {
            delay: 2,
            substeps: 1,
            ..PlantOptions::default()
        };
        let mut plant = Plant::new(&game, &opts);
        let c: Vec<Vec<f64>> = game.robots.iter().map(|_| vec![1.0, 0.5]).collect();
        assert_eq!(plant.step(&c)[0], vec![0.0, 0.0]);
        assert_eq!(plant.step(&c)[0], vec![0.0, 0.0]);
        assert_eq!(plant.step(&c)[0], vec![1.0, 0.5]);
        // A quadrotor's rotors push between 0 and the weight.
        let quad = scenario::builtin("quadrotor-line").unwrap().unwrap().game;
        let mut plant = Plant::new(&quad, &opts);
        let c: Vec<Vec<f64>> = quad.robots.iter().map(|_| vec![-1.0, 100.0]).collect();
        for _ in 0..2 {
            plant.step(&c);
        }
        let r0 = &quad.robots[0];
        let w = 9.81 * r0.params[r0.param_index("dynamics.mass").unwrap()].value;
        assert_eq!(plant.step(&c)[0], vec![0.0, w]);
        assert!(PlantOptions {
            substeps: 0,
            ..opts.clone()
        }
        .validate()
        .is_err());
        assert!(PlantOptions {
            noise: -1.0,
            ..opts
        }
        .validate()
        .is_err());
    }
}
