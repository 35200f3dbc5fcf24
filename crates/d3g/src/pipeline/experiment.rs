//! The experiment stages of `d3g run`: demonstrations from the true parameters, learning,
//! the reproduced motion, and the `[generalize]` scene solved with the learned game.

use super::learning::{learn, Learned};
use super::options::cold_settings;
use super::report::{DemoSource, GeneralizeReport, GeneratedRecord, MotionReport, Report, Times};
use super::strategy::cold_solve;
use super::PipelineError;
use crate::demo::{generate, Demo, DemoSpec};
use crate::forward::Solution;
use crate::learn::{IterationRecord, LearnSettings};
use crate::scenario::{transfer, Scenario};
use crate::trajectory::{self, Trajectory};
use crate::Game;
use std::time::Instant;

/// The built-in experiments (the paper's four and the authors' quadrotor example), in the
/// order `d3g run all` runs them.
pub const EXPERIMENTS: &[&str] = &[
    "swap",
    "formation-gap",
    "payload",
    "formation-hetero",
    "quadrotor-line",
];

/// Demonstrations as equilibria of the scenario's game at its true parameters, solved
/// from a cold start with the scenario's `cold_solver`, then seen through its
/// `learning.observe` (what it does not observe is NaN, its noise is added).
pub fn generate_demos(sc: &Scenario, spec: &DemoSpec) -> Result<Vec<Demo>, PipelineError> {
    crate::size::check_demos(&sc.game, spec.count).map_err(PipelineError::Setup)?;
    let mut demos =
        generate(&sc.game, spec, &cold_settings(sc)).map_err(PipelineError::Demonstrations)?;
    let observe = &sc.learning.observe;
    observe.mask(&sc.game, &mut demos);
    observe.add_noise(&sc.game, &mut demos);
    Ok(demos)
}

/// The record of generated demonstrations (`file`: where the caller wrote them).
pub fn generated_source(spec: &DemoSpec, file: Option<String>) -> DemoSource {
    DemoSource {
        file,
        generated: Some(GeneratedRecord {
            count: spec.count,
            noise: spec.noise,
            seed: spec.seed,
            perturbation: spec.perturbation,
        }),
    }
}

/// The learned game's motion from the first demonstration's start, measured.
pub fn reproduced(sc: &Scenario, learned: &Learned) -> Result<MotionReport, PipelineError> {
    let fit = learned.fits.first().ok_or(PipelineError::NoFit)?;
    Ok(MotionReport::new(&sc.game, &fit.motion, fit.status))
}

/// The generalisation scene solved with the learned game.
pub struct Generalized {
    /// The new scene's game with the transferred parameters.
    pub game: Game,
    /// The cold solve.
    pub solution: Solution,
    /// Every robot's motion.
    pub motion: Vec<Trajectory>,
    /// Its record.
    pub report: GeneralizeReport,
}

/// Solves the scenario's `[generalize]` scene (if it has one) from a cold start, each new
/// robot taking the mean learned value of the training robots of its model.
pub fn generalize(
    sc: &Scenario,
    learned: &[Vec<f64>],
) -> Result<Option<Generalized>, PipelineError> {
    let Some(g) = &sc.generalize else {
        return Ok(None);
    };
    let thetas = transfer(&sc.game, learned, &g.game).map_err(PipelineError::Generalize)?;
    let mut game = g.game.clone();
    game.set_thetas(&thetas);
    let t = Instant::now();
    let solution = cold_solve(&game, sc.learning.cold_solver, sc.learning.sweep)
        .map_err(|e| PipelineError::Generalize(e.to_string()))?;
    let seconds = t.elapsed().as_secs_f64();
    let motion = trajectory::from_unknowns(&game, &solution.z);
    let report = GeneralizeReport {
        description: g.description.clone(),
        robots: game.robots.len(),
        horizon: game.horizon,
        mapping: "each robot takes the mean learned value over the training robots of its model"
            .into(),
        params: game
            .robots
            .iter()
            .map(|r| r.params.iter().map(|p| (p.name.clone(), p.value)).collect())
            .collect(),
        solver: solution.solver.name().to_string(),
        iterations: solution.iterations,
        residual: solution.residual,
        seconds,
        motion: MotionReport::new(&game, &motion, solution.status),
    };
    Ok(Some(Generalized {
        game,
        solution,
        motion,
        report,
    }))
}

/// A whole experiment's results.
pub struct Experiment {
    /// The learning stage.
    pub learned: Learned,
    /// The reproduced motion.
    pub reproduced: MotionReport,
    /// The generalisation run, if the scenario has one.
    pub generalized: Option<Generalized>,
    /// Stage times (no plots: `plots` is 0).
    pub times: Times,
}

impl Experiment {
    /// Every solve converged.
    pub fn converged(&self) -> bool {
        self.learned.converged()
            && self
                .generalized
                .as_ref()
                .is_none_or(|g| g.solution.status.is_converged())
    }

    /// report.json, listing `files` (the learning record lists its own, `learned.record.files`).
    pub fn report(&self, origin: &str, files: Vec<String>) -> Report {
        let rec = &self.learned.record;
        Report {
            scenario: rec.scenario.clone(),
            origin: origin.to_string(),
            loss_initial: rec.loss.initial,
            loss_final: rec.loss.last,
            loss_drop: rec.loss.drop,
            max_relative_error: rec.max_relative_error,
            learning: rec.clone(),
            reproduced: self.reproduced.clone(),
            generalize: self.generalized.as_ref().map(|g| g.report.clone()),
            times: self.times.clone(),
            converged: self.converged(),
            files,
        }
    }
}

/// The whole experiment in one call, without files: demonstrations from `spec`, learning
/// with `settings`, the reproduced motion and the generalisation run.
pub fn experiment(
    sc: &Scenario,
    origin: &str,
    spec: &DemoSpec,
    settings: &LearnSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<Experiment, PipelineError> {
    super::preflight(sc)?;
    let t0 = Instant::now();
    let demos = generate_demos(sc, spec)?;
    let demo_seconds = t0.elapsed().as_secs_f64();
    let t = Instant::now();
    let learned = learn(
        sc,
        origin,
        demos,
        generated_source(spec, None),
        settings,
        observer,
    )?;
    let learn_seconds = t.elapsed().as_secs_f64();
    let reproduced = reproduced(sc, &learned)?;
    let generalized = generalize(sc, &learned.result.params)?;
    let times = Times {
        demos: demo_seconds,
        learning: learn_seconds,
        generalize: generalized.as_ref().map_or(0.0, |g| g.report.seconds),
        plots: 0.0,
        total: t0.elapsed().as_secs_f64(),
    };
    Ok(Experiment {
        learned,
        reproduced,
        generalized,
        times,
    })
}
