//! The pipeline a user runs: demonstrations → learning → fit equilibria → generalisation →
//! report records. Everything but argument parsing, file formats and drawing, so that the
//! CLI, the Python package and a robot process share it.
//!
//! - [`options`]: user overrides of a scenario's `[learning]` table → settings;
//! - [`strategy`]: forward solves that need more than one solver call (cold start with a
//!   newton polish; warm start from a demonstration with a cold fallback);
//! - [`learning`]: the learning stage and its learn.json record;
//! - [`experiment`]: the stages of `d3g run` and the whole run in one call;
//! - [`report`]: the records (Serialize; field names are the JSON keys).

pub mod experiment;
pub mod learning;
pub mod options;
pub mod report;
pub mod strategy;

pub use experiment::{
    experiment, generalize, generate_demos, Experiment, Generalized, EXPERIMENTS,
};
pub use learning::{learn, Learned, FIT_DEMOS};
pub use options::{cold_settings, execution, DemoOptions, LearnOptions};
pub use report::{DemoSource, LearnRecord, MotionReport, ParamRecord, Report};
pub use strategy::{cold_solve, fit_solutions, Fit};

use crate::error::GameError;
use crate::scenario::{transfer, Scenario};

/// Checks what can be checked before any work: something is learnable, and every robot of
/// the `[generalize]` scene has training robots of its model to take values from.
pub fn preflight(sc: &Scenario) -> Result<(), PipelineError> {
    let learnable = sc
        .game
        .robots
        .iter()
        .any(|r| r.params.iter().any(|p| p.learnable));
    if !learnable {
        return Err(PipelineError::NothingToLearn);
    }
    if let Some(g) = &sc.generalize {
        transfer(&sc.game, &sc.init, &g.game).map_err(PipelineError::Generalize)?;
    }
    Ok(())
}

/// Why a pipeline stage failed (numerical non-convergence is not an error: it is a status
/// in the records).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Generating demonstrations failed.
    #[error(
        "generating demonstrations: {0} (demonstrations are equilibria from perturbed initial \
         states: try another seed, a smaller perturbation, or learning.cold_solver = \"newton\")"
    )]
    Demonstrations(GameError),
    /// The scenario has no learnable parameter.
    #[error(
        "nothing to learn: no parameter has `learn = true` (mark a weight, a term field or a \
         dynamics parameter learnable)"
    )]
    NothingToLearn,
    /// The demonstrations or settings do not fit the game.
    #[error("{0}")]
    Setup(GameError),
    /// The learning loop failed.
    #[error("learning failed: {0}")]
    Learning(GameError),
    /// The learning loop produced no record.
    #[error("learning produced no iterations")]
    NoIterations,
    /// A forward solve at the learned parameters failed.
    #[error("forward solve at the learned parameters: {0}")]
    Fit(GameError),
    /// No fit equilibrium to reproduce the demonstrations with.
    #[error("no reproduced motion")]
    NoFit,
    /// The generalisation scene could not be set up or solved.
    #[error("[generalize]: {0}")]
    Generalize(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preflight_refuses_a_scenario_with_nothing_to_learn() {
        let mut sc = crate::scenario::builtin("lq-formation").unwrap().unwrap();
        assert!(preflight(&sc).is_ok());
        for r in &mut sc.game.robots {
            r.params.iter_mut().for_each(|p| p.learnable = false);
        }
        let err = preflight(&sc).unwrap_err();
        assert!(matches!(err, PipelineError::NothingToLearn), "{err}");
        assert!(err.to_string().contains("learn = true"));
    }

    #[test]
    fn preflight_refuses_a_generalisation_robot_of_an_untrained_model() {
        let mut sc = crate::scenario::builtin("formation-gap").unwrap().unwrap();
        let quad = crate::model::builtin("planar_quadrotor").unwrap();
        let g = sc
            .generalize
            .as_mut()
            .expect("formation-gap has [generalize]");
        g.game.robots[0].model = quad;
        assert!(matches!(
            preflight(&sc).unwrap_err(),
            PipelineError::Generalize(_)
        ));
    }
}
