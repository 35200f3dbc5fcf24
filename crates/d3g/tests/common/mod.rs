//! Small games shared by the learning tests.
#![allow(dead_code)]

use d3g::cost::{Collision, Control, Formation, Goal, Obstacle, ObstacleTerm};
use d3g::model::builtin;
use d3g::{Game, Graph, GraphKind, Robot};
use std::sync::Arc;

/// LQ game: `m` double integrators on a path graph, goal + control + formation.
/// Learnable: goal weight, terminal goal weight, formation weight.
pub fn lq_game(m: usize, horizon: usize) -> Game {
    let mut robots = Vec::new();
    for i in 0..m {
        let mut r = Robot::new(
            builtin("double_integrator").unwrap(),
            vec![i as f64, 0.1 * i as f64, 0.0, 0.0],
            [0.8 * i as f64, 3.0],
        );
        r.slot = [0.8 * i as f64, 0.0];
        r.add_term(Arc::new(Goal), 1.0 + 0.1 * i as f64, Some(5.0));
        r.add_term(Arc::new(Control::default()), 0.1, None);
        r.add_term(Arc::new(Formation), 0.5, None);
        for name in ["goal.weight", "goal.terminal_weight", "formation.weight"] {
            let k = r.param_index(name).unwrap();
            r.params[k].learnable = true;
            r.params[k].lower = 1e-6;
        }
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Path, m, &pos).unwrap(),
        robots,
        obstacles: vec![],
    }
}

/// Nonlinear game: unicycles crossing with collision and obstacle terms; learnable goal
/// weight, collision weight and the dynamics parameter `accel_gain`.
pub fn unicycle_game(horizon: usize) -> Game {
    let starts = [
        [0.0, 0.0, 0.3, 0.2],
        [2.0, 0.1, 2.8, 0.2],
        [1.0, -1.0, 1.5, 0.2],
    ];
    let goals = [[2.0, 0.3], [0.0, -0.2], [1.1, 1.2]];
    let mut robots = Vec::new();
    for i in 0..3 {
        let mut r = Robot::new(builtin("unicycle").unwrap(), starts[i].to_vec(), goals[i]);
        r.add_term(Arc::new(Goal), 1.0, Some(10.0));
        r.add_term(Arc::new(Control::default()), 0.2, None);
        let c = r.add_term(Arc::new(Collision::default()), 0.05, None);
        let _ = c;
        r.add_term(Arc::new(ObstacleTerm), 0.05, None);
        for name in ["goal.weight", "collision.weight", "dynamics.accel_gain"] {
            let k = r.param_index(name).unwrap();
            r.params[k].learnable = true;
            r.params[k].lower = 1e-6;
        }
        // A larger collision support so the barrier is active on the way.
        let k = r.param_index("collision.radius").unwrap();
        r.params[k].value = 1.2;
        let k = r.param_index("obstacle.radius").unwrap();
        r.params[k].value = 0.6;
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    let _ = Formation;
    Game {
        horizon,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Complete, 3, &pos).unwrap(),
        robots,
        obstacles: vec![Obstacle {
            center: [1.0, 0.6],
            radius: 0.2,
        }],
    }
}

/// A small, well-conditioned LQ game (2 robots, horizon 2, dt 0.5, unit control weight) on
/// which the unpreconditioned network flow converges in a reasonable number of rounds.
pub fn small_lq() -> Game {
    let mut g = lq_game(2, 1);
    g.dt = 0.5;
    for r in &mut g.robots {
        let k = r.param_index("control.weight").unwrap();
        r.params[k].value = 1.0;
    }
    g
}
