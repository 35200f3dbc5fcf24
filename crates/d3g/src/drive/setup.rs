//! Which game a drive plays: a scenario's own scene or its generalisation scene, with the
//! parameters of a learned game put in (checked to come from the same scenario).

use crate::scenario::{transfer, Scenario};
use crate::Game;

/// The scene a drive runs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scene {
    /// The scenario's own robots, start and goals.
    #[default]
    Scenario,
    /// Its `[generalize]` scene (more robots, new obstacles or goals).
    Generalize,
}

/// The game to drive: `scenario`'s scene (or its generalisation scene) with the learned
/// parameters of `learned` (a `learned.toml` parsed as a scenario) when given. A learned
/// game must have the scenario's robots (count and models) and parameters (names, in
/// order); the generalisation scene takes the learned values by [`transfer`].
pub fn drive_game(
    scenario: &Scenario,
    learned: Option<(&Scenario, &str)>,
    scene: Scene,
) -> Result<Game, String> {
    let trained = &scenario.game;
    let thetas = match learned {
        None => trained.thetas(),
        Some((l, origin)) => {
            check_same_robots(trained, &l.game, origin)?;
            l.game.thetas()
        }
    };
    match scene {
        Scene::Scenario => {
            let mut g = trained.clone();
            g.set_thetas(&thetas);
            Ok(g)
        }
        Scene::Generalize => {
            let gen = scenario.generalize.as_ref().ok_or_else(|| {
                format!(
                    "scenario `{}` has no [generalize] scene to drive",
                    scenario.name
                )
            })?;
            let mut g = gen.game.clone();
            let values = transfer(trained, &thetas, &g)?;
            g.set_thetas(&values);
            Ok(g)
        }
    }
}

/// Refuses a learned game that is not of the scenario: other robot count, models or
/// parameter names.
fn check_same_robots(trained: &Game, learned: &Game, origin: &str) -> Result<(), String> {
    if trained.robots.len() != learned.robots.len() {
        return Err(format!(
            "{origin}: the learned game has {} robots, the scenario {}: it was learned on \
             another scenario",
            learned.robots.len(),
            trained.robots.len()
        ));
    }
    for (i, (a, b)) in trained.robots.iter().zip(&learned.robots).enumerate() {
        if a.model.name() != b.model.name() {
            return Err(format!(
                "{origin}: robot {i} is a `{}` in the learned game, a `{}` in the scenario",
                b.model.name(),
                a.model.name()
            ));
        }
        let names =
            |r: &crate::game::Robot| r.params.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
        if names(a) != names(b) {
            return Err(format!(
                "{origin}: robot {i}'s parameters are [{}] in the learned game, [{}] in the \
                 scenario: it was learned on another scenario",
                names(b).join(", "),
                names(a).join(", ")
            ));
        }
    }
    Ok(())
}
