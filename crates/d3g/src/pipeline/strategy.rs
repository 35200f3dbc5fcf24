//! How the pipeline solves a game forward where a single solver call is not enough: from a
//! cold start with a newton polish, and from a demonstration with a cold-start fallback.

use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{self, ForwardSettings, Solution, SolverKind, Status, Sweep};
use crate::trajectory::{self, Trajectory};
use crate::Game;

/// A forward solve from a cold start with `solver` (best-response responding in `sweep`
/// order); if it does not converge and is not newton, newton polishes from where it
/// stopped, and the better of the two is returned.
pub fn cold_solve(game: &Game, solver: SolverKind, sweep: Sweep) -> Result<Solution, GameError> {
    let settings = ForwardSettings::for_solver(solver).with_sweep(sweep);
    let sol = forward::solve(game, &settings, None)?;
    if sol.status.is_converged() || solver == SolverKind::Newton {
        return Ok(sol);
    }
    let polish = forward::solve(
        game,
        &ForwardSettings::for_solver(SolverKind::Newton),
        Some(&sol.z),
    )?;
    Ok(
        if polish.status.is_converged() || polish.residual < sol.residual {
            polish
        } else {
            sol
        },
    )
}

/// An equilibrium drawn against a demonstration: every robot's motion and the solve's status.
#[derive(Debug, Clone)]
pub struct Fit {
    /// Every robot's trajectory.
    pub motion: Vec<Trajectory>,
    /// Forward status.
    pub status: Status,
}

/// Equilibria at parameters `thetas` from the initial states of the first `count`
/// demonstrations, each warm-started from its demonstration and cold-started if that does
/// not converge (the better of the two is kept).
pub fn fit_solutions(
    game: &Game,
    demos: &[Demo],
    thetas: &[Vec<f64>],
    count: usize,
    settings: &ForwardSettings,
) -> Result<Vec<Fit>, GameError> {
    let mut g = game.clone();
    g.set_thetas(thetas);
    let layout = g.layout();
    demos
        .iter()
        .take(count)
        .map(|d| {
            let gd = d.game_for(&g);
            let warm = d.warm_start(&layout);
            let mut sol = forward::solve(&gd, settings, Some(&warm))?;
            if !sol.status.is_converged() {
                if let Ok(cold) = forward::solve(&gd, settings, None) {
                    if cold.status.is_converged() || cold.residual < sol.residual {
                        sol = cold;
                    }
                }
            }
            Ok(Fit {
                motion: trajectory::from_unknowns(&gd, &sol.z),
                status: sol.status,
            })
        })
        .collect()
}
