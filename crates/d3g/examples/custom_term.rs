//! A user-defined cost term, written once and differentiated automatically.
//!
//! `Lane` pulls a robot towards the horizontal line `y = lane.y`: `φ = (p_y − y)²`, with the
//! lane's height a parameter of the robot (so it can be learned like any built-in one).
//! Run with `cargo run --release -p d3g --example custom_term`.

use d3g::cost::{Agent, Control, CostTerm, Goal, TermContext};
use d3g::forward::{solve, ForwardSettings, SolverKind};
use d3g::model::builtin;
use d3g::scalar::Scalar;
use d3g::{Game, Graph, GraphKind, Robot};
use std::sync::Arc;

/// `(p_y − y)²`: stay near the lane at height `y`.
struct Lane;

impl CostTerm for Lane {
    fn name(&self) -> &str {
        "lane"
    }
    fn param_names(&self) -> &[&'static str] {
        &["y"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.0]
    }
    // `coupling` (Own), `uses_control` (false), `has_terminal` (true) and `active` (always)
    // keep their defaults.
    fn feature<D: Scalar>(
        &self,
        _ctx: &TermContext,
        me: &Agent<D>,
        _others: &[Agent<D>],
        params: &[D],
    ) -> D {
        let e = me.kin.pos[1] - params[0];
        e * e
    }
}

fn main() {
    let mut robots = Vec::new();
    for i in 0..2 {
        let y0 = 0.6 * i as f64;
        let model = builtin("unicycle").expect("built-in model");
        let mut r = Robot::new(model, vec![0.0, y0, 0.0, 0.2], [2.0, y0]);
        r.add_term(Arc::new(Goal), 0.5, Some(5.0));
        r.add_term(Arc::new(Control::default()), 0.3, None);
        // The custom term, weight 2 (running and terminal); its parameter is `lane.y`.
        r.add_term(Arc::new(Lane), 2.0, None);
        let y = r
            .param_index("lane.y")
            .expect("parameter added with the term");
        r.params[y].value = 0.3;
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    let game = Game {
        horizon: 20,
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
        "custom term `lane`: newton {} after {} iterations, ||K||∞ = {:.2e}",
        sol.status, sol.iterations, sol.residual
    );
    for i in 0..game.robots.len() {
        let last = sol.states(&game, i).last().cloned().unwrap_or_default();
        println!(
            "robot {i}: final position ({:.3}, {:.3}), cost {:.4}",
            last[0], last[1], sol.costs[i]
        );
    }
}
