//! Prediction: the equilibrium of each window group's game at the shared parameters, its
//! players' positions over the predicted steps.

use super::baseline::constant_velocity;
use super::game::{window_games, PedestrianSettings, SharedParams};
use super::Window;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, Status};

/// One window's prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowPrediction {
    /// Per player, the predicted positions (one per predicted step).
    pub positions: Vec<Vec<[f64; 2]>>,
    /// Number of groups (games) in the window.
    pub groups: usize,
    /// Players whose group's solve did not converge: their prediction is the
    /// constant-velocity one (counted, never hidden).
    pub fallback: usize,
}

/// Solves every group of `w` (cold start: the constant-velocity rollout of zero controls)
/// and collects the predicted positions.
pub fn predict_window(
    w: &Window,
    params: &SharedParams,
    s: &PedestrianSettings,
    forward: &ForwardSettings,
) -> Result<WindowPrediction, GameError> {
    let games = window_games(w, params, s)?;
    let mut positions = constant_velocity(w);
    let mut fallback = 0;
    for g in &games {
        let sol = forward::solve(&g.game, forward, None)?;
        if sol.status != Status::Converged {
            fallback += g.players.len();
            continue;
        }
        for (k, &p) in g.players.iter().enumerate() {
            positions[p] = sol
                .states(&g.game, k)
                .iter()
                .skip(1)
                .map(|x| [x[0], x[1]])
                .collect();
        }
    }
    Ok(WindowPrediction {
        positions,
        groups: games.len(),
        fallback,
    })
}
