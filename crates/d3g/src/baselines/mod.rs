//! Baselines the paper compares D3G to:
//!
//! - [`ikkt()`] — Inverse KKT (Englert, Vien, Toussaint 2017): per robot, find θ_i and the
//!   co-states λ_i that minimise the squared KKT residual of the *demonstrated*
//!   trajectories, with no forward solve. See [`ikkt`](mod@ikkt) for the formulation,
//!   the normalisation and the solvers.
//! - [`gt_irl()`] — the centralized bi-level method (GT-IRL style): forward by a centralized
//!   gradient-based game solve (or centralized Newton), backward by one centralized linear
//!   solve of the whole diff-KKT system `A Y = −C` (dense LU or sparse LU), then projected
//!   GD/Adam on Θ. See [`gt_irl`](mod@gt_irl).
//!
//! Both are library code without I/O; [`demo_loss`] evaluates the D3G loss (paper eq. 3) of
//! any parameters against the demonstrations, so that the methods can be compared on how
//! well they reproduce them.

pub mod gt_irl;
pub mod ikkt;

pub use gt_irl::{
    central_gradient_solve, gt_irl, CentralForward, CentralGradientSettings, CentralSolution,
    GtIrl, GtIrlSettings,
};
pub use ikkt::{ikkt, IkktMethod, IkktResult, IkktRobotReport, IkktSettings};

use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{ForwardSettings, Status};
use crate::game::Game;
use crate::learn::{LearnSettings, Learner, LossWeights};
use std::time::Instant;

/// The D3G loss (paper eq. 3) of some parameters: forward solves at Θ, one per
/// demonstration, compared with the demonstrations.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoLoss {
    /// Per-robot losses `L_i = Σ_d ||ξ_i(Θ) − ξ_i^d||²` (weighted).
    pub losses: Vec<f64>,
    /// `Σ_i L_i`.
    pub total: f64,
    /// Worst forward status over the demonstrations.
    pub status: Status,
    /// Wall time of the forward solves (s).
    pub seconds: f64,
}

/// Evaluates the D3G loss (paper eq. 3, with the given weights) of the parameters `thetas`
/// (one vector per robot, all parameters) against `demos`, by a forward solve per
/// demonstration from a cold start.
pub fn demo_loss(
    game: &Game,
    thetas: &[Vec<f64>],
    demos: &[Demo],
    forward: &ForwardSettings,
    weights: &LossWeights,
) -> Result<DemoLoss, GameError> {
    check_thetas(game, thetas)?;
    let start = Instant::now();
    let mut learner = Learner::new(
        game,
        demos.to_vec(),
        LearnSettings {
            forward: forward.clone(),
            weights: weights.clone(),
            ..Default::default()
        },
    )?;
    let (losses, status) = learner.loss(thetas)?;
    Ok(DemoLoss {
        total: losses.iter().sum(),
        losses,
        status,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Validates the game and the demonstrations' shapes (via [`Demo::check`]).
pub(crate) fn check_inputs(game: &Game, demos: &[Demo]) -> Result<(), GameError> {
    game.validate()?;
    if demos.is_empty() {
        return Err(GameError::Invalid(
            "the baselines need at least one demonstration".into(),
        ));
    }
    for (d, demo) in demos.iter().enumerate() {
        demo.check(game)
            .map_err(|e| GameError::Invalid(format!("demonstration {d}: {e}")))?;
    }
    Ok(())
}

/// Checks that `thetas` has one finite vector of the right length per robot.
pub(crate) fn check_thetas(game: &Game, thetas: &[Vec<f64>]) -> Result<(), GameError> {
    if thetas.len() != game.robots.len() {
        return Err(GameError::Invalid(format!(
            "parameters given for {} robots, the game has {}",
            thetas.len(),
            game.robots.len()
        )));
    }
    for (i, (r, th)) in game.robots.iter().zip(thetas).enumerate() {
        if th.len() != r.params.len() {
            return Err(GameError::Robot {
                robot: i,
                message: format!(
                    "{} parameter values given, the robot has {}",
                    th.len(),
                    r.params.len()
                ),
            });
        }
        if let Some(k) = th.iter().position(|v| !v.is_finite()) {
            return Err(GameError::Robot {
                robot: i,
                message: format!("parameter {} is not finite", r.params[k].name),
            });
        }
    }
    Ok(())
}
