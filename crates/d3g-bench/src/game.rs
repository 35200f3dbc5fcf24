//! The benchmark game: `m` robots of one built-in model on a grid, each driving 3 m forward
//! (+y) to its goal while keeping its grid slot relative to its neighbours.

use d3g::cost::{Collision, Control, Formation, Goal};
use d3g::game::{Game, Robot};
use d3g::graph::{Graph, GraphKind};
use d3g::model::builtin;
use std::sync::Arc;

/// `m` robots of `model` on a grid (spacing 1 m), each driving 3 m forward (+y) to a goal
/// while keeping its grid slot relative to its neighbours and avoiding them; k-nearest-
/// neighbour graph (k = 4, or complete for m ≤ 5). Goal, control, formation, collision.
/// Learnable: goal and formation weights.
pub fn grid_game(model: &str, m: usize, horizon: usize) -> Game {
    let kind = if m <= 5 {
        GraphKind::Complete
    } else {
        GraphKind::Knn(4)
    };
    grid_game_with(model, m, horizon, &kind)
}

/// [`grid_game`] with another communication graph (e.g. [`GraphKind::Complete`] at every
/// size, or k-nearest neighbours with another k).
pub fn grid_game_with(model: &str, m: usize, horizon: usize, kind: &GraphKind) -> Game {
    let cols = (m as f64).sqrt().ceil() as usize;
    let robots: Vec<Robot> = (0..m).map(|i| grid_robot(model, i, cols)).collect();
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon,
        dt: 0.1,
        graph: Graph::build(kind, m, &pos).expect("connected grid graph"),
        robots,
        obstacles: Vec::new(),
    }
}

/// Robot `i` of a grid `cols` wide: its start, goal, slot, terms and learnable weights.
fn grid_robot(model: &str, i: usize, cols: usize) -> Robot {
    let (cx, cy) = ((i % cols) as f64, (i / cols) as f64);
    let mdl = builtin(model).expect("built-in model");
    let mut x0 = vec![0.0; mdl.state_names().len()];
    x0[0] = cx;
    x0[1] = cy;
    if model != "double_integrator" && model != "planar_quadrotor" {
        x0[2] = std::f64::consts::FRAC_PI_2; // heading +y
    }
    // Small deterministic offsets break symmetry.
    let jitter = 0.05 * (((i * 37) % 11) as f64 / 10.0 - 0.5);
    let mut r = Robot::new(mdl, x0, [cx + jitter, cy + 3.0]);
    r.slot = [cx, cy];
    r.add_term(Arc::new(Goal), 1.0, Some(10.0));
    r.add_term(Arc::new(Control::default()), 0.1, None);
    r.add_term(Arc::new(Formation), 0.5, None);
    r.add_term(Arc::new(Collision::default()), 0.01, None);
    for name in ["goal.weight", "formation.weight"] {
        let k = r.param_index(name).expect("param");
        r.params[k].learnable = true;
        r.params[k].lower = 1e-6;
    }
    r
}

/// [`grid_game`] as a scenario to learn: the learnable weights start at 1.5 × their true
/// values; learning with the local gradient and gauss-newton, lr 0.5 (what `d3g bench
/// processes` and `d3g agent bench-grid:…` learn with).
pub fn grid_scenario(model: &str, m: usize, horizon: usize) -> d3g::scenario::Scenario {
    let game = grid_game(model, m, horizon);
    let init = game
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| if p.learnable { 1.5 * p.value } else { p.value })
                .collect()
        })
        .collect();
    let learning = d3g::scenario::LearningSpec {
        lr: 0.5,
        ..Default::default()
    };
    d3g::scenario::Scenario::from_game(&format!("grid-{m}"), game, init, learning)
}

/// A graph kind's short name (`knn4`, `complete`, …), as the study's files spell it.
pub fn graph_name(kind: &GraphKind) -> String {
    match kind {
        GraphKind::Complete => "complete".into(),
        GraphKind::Ring => "ring".into(),
        GraphKind::Path => "path".into(),
        GraphKind::Star => "star".into(),
        GraphKind::Knn(k) => format!("knn{k}"),
        GraphKind::Edges(_) => "edges".into(),
    }
}

/// Moves every learnable parameter of `theta` (`game`'s parameter vectors) by
/// 0.1, 0.2 or 0.3 % (`k` mod 3), as a learning step would; model parameters that are not
/// learned stay.
pub fn nudge_learnable(theta: &mut [Vec<f64>], game: &Game, k: usize) {
    for (th, robot) in theta.iter_mut().zip(&game.robots) {
        for (v, p) in th.iter_mut().zip(&robot.params) {
            if p.learnable {
                *v *= 1.0 + 1e-3 * (1 + k % 3) as f64;
            }
        }
    }
}

/// Learnable parameters of all robots of `game`.
pub fn learnable(game: &Game) -> usize {
    game.robots
        .iter()
        .map(|r| r.params.iter().filter(|p| p.learnable).count())
        .sum()
}
