//! A user-defined dynamics model, written once and differentiated automatically.
//!
//! `DragPoint` is a planar point mass with linear drag, explicit Euler:
//! `p⁺ = p + dt·v`, `v⁺ = v + dt·(a − c·v)`, with the drag coefficient `c` a learnable
//! dynamics parameter (`dynamics.drag`).
//! Run with `cargo run --release -p d3g --example custom_model`.

use d3g::cost::{Collision, Control, Goal};
use d3g::forward::{solve, ForwardSettings, SolverKind};
use d3g::model::{Footprint, Kinematics, Model};
use d3g::scalar::{smooth_sqrt, Scalar};
use d3g::{Game, Graph, GraphKind, Robot};
use std::sync::Arc;

/// Point mass with linear drag: state `(px, py, vx, vy)`, control `(ax, ay)`.
struct DragPoint;

impl Model for DragPoint {
    fn name(&self) -> &str {
        "drag_point"
    }
    fn state_names(&self) -> &[&'static str] {
        &["px", "py", "vx", "vy"]
    }
    fn control_names(&self) -> &[&'static str] {
        &["ax", "ay"]
    }
    fn param_names(&self) -> &[&'static str] {
        &["drag"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.5]
    }
    fn step<D: Scalar>(&self, x: &[D], u: &[D], p: &[D], dt: f64, out: &mut [D]) {
        let c = p[0];
        out[0] = x[0] + x[2] * dt;
        out[1] = x[1] + x[3] * dt;
        out[2] = x[2] + (u[0] - c * x[2]) * dt;
        out[3] = x[3] + (u[1] - c * x[3]) * dt;
    }
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D> {
        Kinematics {
            pos: [x[0], x[1]],
            vel: [x[2], x[3]],
            // Smooth norm: C² at zero velocity, like the built-in models.
            speed: smooth_sqrt(x[2] * x[2] + x[3] * x[3], 1e-3),
        }
    }
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 0.3,
            width: 0.3,
        }
    }
}

fn main() {
    // Two robots swapping sides, passing each other inside the collision support.
    let starts = [[0.0, 0.0], [2.0, 0.4]];
    let goals = [[2.0, 0.0], [0.0, 0.4]];
    let mut robots = Vec::new();
    for i in 0..2 {
        let x0 = vec![starts[i][0], starts[i][1], 0.0, 0.0];
        let mut r = Robot::new(Arc::new(DragPoint), x0, goals[i]);
        r.add_term(Arc::new(Goal), 0.5, Some(5.0));
        r.add_term(Arc::new(Control::default()), 0.2, None);
        r.add_term(
            Arc::new(Collision {
                from_footprint: true,
            }),
            0.01,
            None,
        );
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    let game = Game {
        horizon: 25,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Complete, 2, &pos).expect("graph"),
        robots,
        obstacles: Vec::new(),
    };
    let sol = solve(
        &game,
        &ForwardSettings::for_solver(SolverKind::Newton),
        None,
    )
    .expect("a valid game");
    println!(
        "custom model `drag_point`: newton {} after {} iterations, ||K||∞ = {:.2e}",
        sol.status, sol.iterations, sol.residual
    );
    let xs: Vec<Vec<Vec<f64>>> = (0..2).map(|i| sol.states(&game, i)).collect();
    let closest = (0..=game.horizon)
        .map(|t| (xs[0][t][0] - xs[1][t][0]).hypot(xs[0][t][1] - xs[1][t][1]))
        .fold(f64::INFINITY, f64::min);
    println!("closest approach {closest:.3} m");
    for (i, x) in xs.iter().enumerate() {
        let last = &x[game.horizon];
        println!("robot {i}: final position ({:.3}, {:.3})", last[0], last[1]);
    }
}
