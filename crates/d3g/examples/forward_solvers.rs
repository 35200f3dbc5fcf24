//! Every forward solver on one game: the open-loop Nash equilibrium sought by the
//! centralized `newton` and the distributed `best-response` and `gradient-play`, with each
//! one's status, iterations, residual, time, costs and messages.
//!
//! Four robots of one built-in model (default `double_integrator`, or the model named as
//! the first argument) in a line, driving 3 m forward in formation past an obstacle, on a
//! path communication graph.
//! Run with `cargo run --release -p d3g --example forward_solvers [model]`.

use d3g::cost::{Collision, Control, Formation, Goal, Obstacle, ObstacleTerm};
use d3g::forward::{solve, ForwardSettings, SolverKind};
use d3g::model::builtin;
use d3g::{Game, Graph, GraphKind, Robot};
use std::sync::Arc;

fn main() {
    let kind = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "double_integrator".into());
    let m = 4;
    let mut robots = Vec::new();
    for i in 0..m {
        let model = builtin(&kind).expect("a built-in model name");
        let mut x0 = vec![0.0; model.state_names().len()];
        x0[0] = i as f64;
        x0[1] = 0.0;
        let mut r = Robot::new(model, x0, [i as f64 * 0.8, 3.0]);
        r.slot = [i as f64 * 0.8, 0.0];
        r.add_term(Arc::new(Goal), 1.0, Some(10.0));
        r.add_term(Arc::new(Control::default()), 0.1, None);
        r.add_term(Arc::new(Formation), 0.5, None);
        r.add_term(Arc::new(Collision::default()), 0.1, None);
        r.add_term(Arc::new(ObstacleTerm), 0.1, None);
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    let game = Game {
        horizon: 30,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Path, m, &pos).expect("a connected graph"),
        robots,
        obstacles: vec![Obstacle {
            center: [1.5, 1.5],
            radius: 0.3,
        }],
    };
    for s in SolverKind::ALL {
        let sol = solve(&game, &ForwardSettings::for_solver(s), None).expect("a valid game");
        println!(
            "{s}: {} iters {} res {:.3e} t {:.4}s costs {:?} traffic {:?}",
            sol.status, sol.iterations, sol.residual, sol.seconds, sol.costs, sol.traffic
        );
    }
}
