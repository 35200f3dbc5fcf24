//! Cold starts: the unknowns a solve starts from when there is no earlier solution. Each
//! robot computes its own from its own data, so a distributed agent needs no one else's
//! (and the team's start costs O(m), not O(m²)).

use super::rollout;
use crate::cost::{Agent, Coupling, TermContext};
use crate::game::{Game, Layout};
use crate::kkt::state;

/// Unknowns of a cold start of every robot ([`robot_cold_start`] robot by robot): what
/// [`crate::forward::solve`] starts from without a warm start.
pub fn cold_start(game: &Game) -> Vec<Vec<f64>> {
    let layout = game.layout();
    (0..game.robots.len())
        .map(|i| robot_cold_start(game, &layout, i))
        .collect()
}

/// Robot i's cold start: zero controls, the states rolled out from x^0 under them, zero
/// co-states. Measured better than the models' own starts ([`robot_model_start`]) on the
/// built-in experiments (docs/performance.md, `d3g bench cold`): robots that start at rest
/// (or fall away) leave the first responses uncoupled, where straight lines and hover put
/// every robot in its neighbours' barriers from the first round.
pub fn robot_cold_start(game: &Game, layout: &Layout, i: usize) -> Vec<f64> {
    let mut z = vec![0.0; layout.size(i)];
    rollout(game, layout, i, &mut z);
    z
}

/// [`robot_model_start`] of every robot: the physically meaningful start, for callers who
/// pass it as the warm start of a solve.
pub fn model_cold_start(game: &Game) -> Vec<Vec<f64>> {
    let layout = game.layout();
    (0..game.robots.len())
        .map(|i| robot_model_start(game, &layout, i))
        .collect()
}

/// Robot i's start from its model's [`cold_control`] (hover, a straight line towards the
/// goal), the states rolled out from x^0 under it, zero co-states; computed from the robot's
/// own data (model, parameters, x0, its goal if it has a goal term, the scene's obstacles).
/// Falls back to [`robot_cold_start`] where that start's own costs (the terms that read no
/// neighbour: goal, control, obstacles, …) are not finite or exceed those of zero controls
/// (e.g. a straight line through an obstacle's barrier).
///
/// [`cold_control`]: crate::model::Model::cold_control
pub fn robot_model_start(game: &Game, layout: &Layout, i: usize) -> Vec<f64> {
    let zero = robot_cold_start(game, layout, i);
    let guided = guided_rollout(game, layout, i);
    let (a, b) = (
        own_cost(game, layout, i, &guided),
        own_cost(game, layout, i, &zero),
    );
    if a.is_finite() && (a <= b || !b.is_finite()) {
        guided
    } else {
        zero
    }
}

/// The roll-out from x^0 under the model's cold-start control law.
fn guided_rollout(game: &Game, layout: &Layout, i: usize) -> Vec<f64> {
    let r = &game.robots[i];
    let (n, m) = (layout.n[i], layout.m[i]);
    let p: Vec<f64> = r.model_params.iter().map(|&k| r.params[k].value).collect();
    let goal = r
        .terms
        .iter()
        .any(|t| t.term.name() == "goal")
        .then_some(r.goal);
    let mut z = vec![0.0; layout.size(i)];
    let mut x = r.x0.clone();
    let mut next = vec![0.0; n];
    let mut u = vec![0.0; m];
    for t in 0..game.horizon {
        r.model
            .cold_control(&x, &p, goal, game.horizon - t, game.dt, &mut u);
        if u.iter().any(|v| !v.is_finite()) {
            u.fill(0.0);
        }
        z[layout.u(i, t)..layout.u(i, t) + m].copy_from_slice(&u);
        r.model.step_f64(&x, &u, &p, game.dt, &mut next);
        z[layout.x(i, t + 1)..layout.x(i, t + 1) + n].copy_from_slice(&next);
        std::mem::swap(&mut x, &mut next);
    }
    z
}

/// Robot i's cost over the horizon from its terms that read no neighbour, at its own
/// unknowns `zi` (infinite if any part is not finite).
fn own_cost(game: &Game, layout: &Layout, i: usize, zi: &[f64]) -> f64 {
    let r = &game.robots[i];
    let theta = r.theta();
    let mut total = 0.0;
    for t in 0..=game.horizon {
        let terminal = t == game.horizon;
        let x = state(game, layout, i, zi, t);
        if x.iter().any(|v| !v.is_finite()) {
            return f64::INFINITY;
        }
        let u: &[f64] = if terminal {
            &[]
        } else {
            &zi[layout.u(i, t)..layout.u(i, t) + layout.m[i]]
        };
        let ctx = TermContext {
            t,
            horizon: game.horizon,
            terminal,
            dt: game.dt,
            goal: r.goal,
            slot: r.slot,
            other_slot: [0.0; 2],
            radius: r.radius(),
            other_radius: 0.0,
            obstacles: &game.obstacles,
        };
        for term in &r.terms {
            let tr = term.term.as_ref();
            if tr.coupling() != Coupling::Own || (terminal && !tr.has_terminal()) {
                continue;
            }
            if !tr.active(&ctx) {
                continue;
            }
            let me = Agent {
                x,
                u: if tr.uses_control() { u } else { &[] },
                kin: r.model.kin_f64(x),
            };
            let p: Vec<f64> = term.params.iter().map(|&k| theta[k]).collect();
            let w = theta[if terminal {
                term.terminal_weight
            } else {
                term.weight
            }];
            total += w * tr.feature_f64(&ctx, &me, &[], &p);
        }
    }
    if total.is_finite() {
        total
    } else {
        f64::INFINITY
    }
}
