//! Checks of a solve's starting point that would otherwise end as "diverged, ‖K‖∞ = NaN"
//! after 0 iterations: two robots that start (almost) at one point with a collision term
//! between them, a robot that starts inside (or on the rim of) an obstacle with an obstacle
//! term, states that overflow when rolled out from `x0`, and a non-finite cost at the
//! starting trajectory (naming the term). Called by [`crate::forward::solve_with`] before
//! any solver runs.
//!
//! Rules (`p_i` = robot i's position at t = 0, `r_i` its footprint radius):
//! - collision term of robot i with radius R, neighbour j: refused if
//!   `‖p_i − p_j‖ < 0.01 R` (the barrier there is ≥ 10⁶ times its scale: no solver moves the
//!   robots apart from it);
//! - obstacle term of robot i, obstacle k with centre c_k and radius ρ_k: refused if
//!   `‖p_i − c_k‖ ≤ ρ_k + r_i` (the barrier is infinite there);
//! - the starting trajectory's states and every term's cost must be finite (checked for
//!   cold starts; a warm start comes from an earlier solution or a demonstration).

use crate::cost::{Agent, TermContext};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::state;

/// The ratio of the collision radius under which two robots are taken to start at one point.
pub const SAME_POINT: f64 = 0.01;

/// Refuses a start no solver can leave; `cold` also checks the rolled-out states and every
/// term's cost at `z`.
pub fn check_start(game: &Game, z: &[Vec<f64>], cold: bool) -> Result<(), GameError> {
    check_geometry(game)?;
    if cold {
        check_costs(game, &game.layout(), z)?;
    }
    Ok(())
}

fn position(game: &Game, i: usize) -> [f64; 2] {
    let r = &game.robots[i];
    r.model.kin_f64(&r.x0).pos
}

fn infeasible(robot: usize, message: String) -> GameError {
    GameError::Robot {
        robot,
        message: format!("infeasible start: {message}"),
    }
}

/// The collision and obstacle rules at t = 0.
fn check_geometry(game: &Game) -> Result<(), GameError> {
    for (i, r) in game.robots.iter().enumerate() {
        let pi = position(game, i);
        for term in &r.terms {
            let name = term.term.name();
            let radius = term.params.first().map(|&k| r.params[k].value);
            if name == "collision" && i < game.graph.len() {
                let big_r = radius.unwrap_or(0.0);
                for &j in game.graph.neighbours(i) {
                    let d = dist(pi, position(game, j));
                    if d < SAME_POINT * big_r {
                        return Err(infeasible(
                            i,
                            format!(
                                "robots {i} and {j} start {d:.3e} m apart, inside robot {i}'s \
                                 collision radius {big_r} m (less than {SAME_POINT} of it: the \
                                 collision barrier cannot push them apart); move one of their \
                                 x0"
                            ),
                        ));
                    }
                }
            }
            if name == "obstacle" {
                let ri = r.radius();
                for (k, ob) in game.obstacles.iter().enumerate() {
                    let d = dist(pi, ob.center);
                    if d <= ob.radius + ri {
                        return Err(infeasible(
                            i,
                            format!(
                                "robot {i} starts inside obstacle {k} (obstacles[{k}]): its \
                                 position is {d:.4} m from the obstacle's centre, within the \
                                 obstacle radius {} m + the robot's footprint radius {ri:.4} m \
                                 = {:.4} m (the obstacle term is infinite there); move x0 or \
                                 the obstacle",
                                ob.radius,
                                ob.radius + ri
                            ),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Finite states along `z` and a finite cost of every term at every step.
fn check_costs(game: &Game, layout: &Layout, z: &[Vec<f64>]) -> Result<(), GameError> {
    for (i, zi) in z.iter().enumerate() {
        for t in 1..=game.horizon {
            if state(game, layout, i, zi, t).iter().any(|v| !v.is_finite()) {
                return Err(infeasible(
                    i,
                    format!(
                        "the states rolled out from x0 with zero controls are not finite at \
                         t = {t} (x0 = {:?} is too large for the model `{}`)",
                        game.robots[i].x0,
                        game.robots[i].model.name()
                    ),
                ));
            }
        }
    }
    for (i, r) in game.robots.iter().enumerate() {
        let theta = r.theta();
        let nbrs: &[usize] = if i < game.graph.len() {
            game.graph.neighbours(i)
        } else {
            &[]
        };
        for t in 0..=game.horizon {
            let terminal = t == game.horizon;
            let xi = state(game, layout, i, &z[i], t);
            let u: &[f64] = if terminal {
                &[]
            } else {
                &z[i][layout.u(i, t)..layout.u(i, t) + layout.m[i]]
            };
            for term in &r.terms {
                let tr = term.term.as_ref();
                let p: Vec<f64> = term.params.iter().map(|&k| theta[k]).collect();
                let w = theta[if terminal {
                    term.terminal_weight
                } else {
                    term.weight
                }];
                let uu = if tr.uses_control() { u } else { &[][..] };
                let me = Agent {
                    x: xi,
                    u: uu,
                    kin: r.model.kin_f64(xi),
                };
                let ctx = |other: Option<usize>| TermContext {
                    t,
                    horizon: game.horizon,
                    terminal,
                    dt: game.dt,
                    goal: r.goal,
                    slot: r.slot,
                    other_slot: other.map_or([0.0; 2], |j| game.robots[j].slot),
                    radius: r.radius(),
                    other_radius: other.map_or(0.0, |j| game.robots[j].radius()),
                    obstacles: &game.obstacles,
                };
                let agent = |j: usize| {
                    let xj = state(game, layout, j, &z[j], t);
                    Agent {
                        x: xj,
                        u: &[],
                        kin: game.robots[j].model.kin_f64(xj),
                    }
                };
                let values: Vec<f64> = match tr.coupling() {
                    crate::cost::Coupling::Own => {
                        let c = ctx(None);
                        if !tr.active(&c) {
                            continue;
                        }
                        vec![tr.feature_f64(&c, &me, &[], &p)]
                    }
                    crate::cost::Coupling::Neighbours => nbrs
                        .iter()
                        .filter(|&&j| z[j].len() == layout.size(j))
                        .filter_map(|&j| {
                            let c = ctx(Some(j));
                            tr.active(&c)
                                .then(|| tr.feature_f64(&c, &me, &[agent(j)], &p))
                        })
                        .collect(),
                    crate::cost::Coupling::Group => {
                        if nbrs.iter().any(|&j| z[j].len() != layout.size(j)) {
                            continue;
                        }
                        let c = ctx(None);
                        if !tr.active(&c) {
                            continue;
                        }
                        let others: Vec<Agent<f64>> = nbrs.iter().map(|&j| agent(j)).collect();
                        vec![tr.feature_f64(&c, &me, &others, &p)]
                    }
                };
                if let Some(v) = values.iter().find(|v| !(w * **v).is_finite()) {
                    return Err(infeasible(
                        i,
                        format!(
                            "the cost term `{}` is {} at t = {t} of the starting trajectory \
                             (zero controls from x0); check the robot's x0, goal and the \
                             term's parameters",
                            tr.name(),
                            w * v
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::builtin;

    #[test]
    fn every_builtin_start_is_feasible() {
        for (name, _) in crate::scenario::builtins() {
            let sc = builtin(name).unwrap().unwrap();
            let z = crate::forward::cold_start(&sc.game);
            check_start(&sc.game, &z, true).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }
}
