//! Safety and task measures of a solved motion: closest approach between robots against
//! their footprints, obstacle clearance, payload height, formation error at the goal and
//! order swaps. Inputs are every robot's [`Trajectory`]; positions come from each model's
//! kinematics.

use crate::game::{Game, Robot};
use crate::trajectory::Trajectory;
use serde::Serialize;

/// Closest approach of two robots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClosestPair {
    /// The two robots.
    pub robots: [usize; 2],
    /// Time step.
    pub t: usize,
    /// Centre distance (m).
    pub distance: f64,
    /// Sum of the two footprint radii (m): below it the footprints may overlap.
    pub footprints: f64,
    /// `distance − footprints` (m); positive means no contact.
    pub margin: f64,
}

/// Closest approach of a robot to an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObstacleClearance {
    /// Robot.
    pub robot: usize,
    /// Obstacle index.
    pub obstacle: usize,
    /// Time step.
    pub t: usize,
    /// Distance from the footprint circle to the obstacle's rim (m); positive means
    /// outside.
    pub clearance: f64,
}

/// Lowest point of a slung payload.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PayloadLow {
    /// Robot whose tether gives the height.
    pub robot: usize,
    /// Time step.
    pub t: usize,
    /// Height `sqrt(ℓ² − ρ²)` (m); NaN-free: 0 when the tether cannot reach.
    pub height: f64,
    /// The clearance it must stay above (m).
    pub clearance: f64,
}

/// Formation error at the final step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FormationError {
    /// Largest error over neighbour pairs (m): `|(p_i − p_j) − (s_i − s_j)|` for `formation`,
    /// `| ||p_i − p_j|| − d_i |` for `formation_distance`.
    pub max: f64,
    /// Root mean square over the same pairs (m).
    pub rms: f64,
}

fn positions(game: &Game, motion: &[Trajectory]) -> Vec<Vec<[f64; 2]>> {
    motion
        .iter()
        .zip(&game.robots)
        .map(|(tr, r)| tr.states.iter().map(|x| r.model.kin_f64(x).pos).collect())
        .collect()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The closest approach over every pair of robots (neighbours or not) and every step.
pub fn closest_pair(game: &Game, motion: &[Trajectory]) -> Option<ClosestPair> {
    let p = positions(game, motion);
    let mut best: Option<ClosestPair> = None;
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            let footprints = game.robots[i].radius() + game.robots[j].radius();
            for (t, (a, b)) in p[i].iter().zip(&p[j]).enumerate() {
                let distance = dist(*a, *b);
                let margin = distance - footprints;
                if best.is_none_or(|c| margin < c.margin) {
                    best = Some(ClosestPair {
                        robots: [i, j],
                        t,
                        distance,
                        footprints,
                        margin,
                    });
                }
            }
        }
    }
    best
}

/// The smallest clearance between any robot's footprint and any obstacle.
pub fn obstacle_clearance(game: &Game, motion: &[Trajectory]) -> Option<ObstacleClearance> {
    let p = positions(game, motion);
    let mut best: Option<ObstacleClearance> = None;
    for (i, pi) in p.iter().enumerate() {
        let r = game.robots[i].radius();
        for (k, ob) in game.obstacles.iter().enumerate() {
            for (t, &q) in pi.iter().enumerate() {
                let clearance = dist(q, ob.center) - ob.radius - r;
                if best.is_none_or(|c| clearance < c.clearance) {
                    best = Some(ObstacleClearance {
                        robot: i,
                        obstacle: k,
                        t,
                        clearance,
                    });
                }
            }
        }
    }
    best
}

/// Value of the parameter `name` of robot r's first term called `term`.
fn term_param(r: &Robot, term: &str, name: &str) -> Option<f64> {
    let inst = r.terms.iter().find(|t| t.term.name() == term)?;
    let k = inst.term.param_names().iter().position(|n| *n == name)?;
    Some(r.params[inst.params[k]].value)
}

/// The lowest payload height seen from any robot with a `payload_height` term: the
/// payload hangs at the centroid of the robot and its neighbours, `h = sqrt(ℓ² − ρ²)`.
pub fn payload_low(game: &Game, motion: &[Trajectory]) -> Option<PayloadLow> {
    let p = positions(game, motion);
    let mut best: Option<PayloadLow> = None;
    for (i, r) in game.robots.iter().enumerate() {
        let (Some(tether), Some(clearance)) = (
            term_param(r, "payload_height", "tether"),
            term_param(r, "payload_height", "clearance"),
        ) else {
            continue;
        };
        let group: Vec<usize> = std::iter::once(i)
            .chain(game.graph.neighbours(i).iter().copied())
            .collect();
        for t in 0..p[i].len() {
            let k = group.len() as f64;
            let c = group.iter().fold([0.0, 0.0], |acc, &j| {
                [acc[0] + p[j][t][0] / k, acc[1] + p[j][t][1] / k]
            });
            let rho = dist(p[i][t], c);
            let height = (tether * tether - rho * rho).max(0.0).sqrt();
            if best.is_none_or(|b| height < b.height) {
                best = Some(PayloadLow {
                    robot: i,
                    t,
                    height,
                    clearance,
                });
            }
        }
    }
    best
}

/// Formation error at the final step over neighbour pairs, for robots with a `formation`
/// (slots) or `formation_distance` term; `None` if no robot has one.
pub fn formation_error(game: &Game, motion: &[Trajectory]) -> Option<FormationError> {
    let p = positions(game, motion);
    let mut errors = Vec::new();
    for (i, r) in game.robots.iter().enumerate() {
        let last = |j: usize| *p[j].last().expect("states include x^0");
        let has_slots = r.terms.iter().any(|t| t.term.name() == "formation");
        let distance = term_param(r, "formation_distance", "distance");
        for &j in game.graph.neighbours(i) {
            let (a, b) = (last(i), last(j));
            if has_slots {
                let s = (r.slot, game.robots[j].slot);
                let e = [
                    a[0] - b[0] - (s.0[0] - s.1[0]),
                    a[1] - b[1] - (s.0[1] - s.1[1]),
                ];
                errors.push(e[0].hypot(e[1]));
            }
            if let Some(d) = distance {
                errors.push((dist(a, b) - d).abs());
            }
        }
    }
    if errors.is_empty() {
        return None;
    }
    let max = errors.iter().copied().fold(0.0, f64::max);
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    Some(FormationError { max, rms })
}

/// Pairs of robots whose order across the direction of travel (perpendicular to the
/// team's mean displacement) differs between the first and the last step.
pub fn order_swaps(game: &Game, motion: &[Trajectory]) -> Vec<[usize; 2]> {
    let p = positions(game, motion);
    let m = p.len();
    if m < 2 {
        return Vec::new();
    }
    let first = |i: usize| p[i][0];
    let last = |i: usize| *p[i].last().expect("states include x^0");
    let mut d = [0.0, 0.0];
    for i in 0..m {
        d[0] += last(i)[0] - first(i)[0];
        d[1] += last(i)[1] - first(i)[1];
    }
    let norm = d[0].hypot(d[1]);
    if norm < 1e-9 {
        return Vec::new();
    }
    let lateral = [-d[1] / norm, d[0] / norm];
    let s = |q: [f64; 2]| q[0] * lateral[0] + q[1] * lateral[1];
    let mut swaps = Vec::new();
    for i in 0..m {
        for j in i + 1..m {
            let before = s(first(i)) - s(first(j));
            let after = s(last(i)) - s(last(j));
            if before * after < 0.0 {
                swaps.push([i, j]);
            }
        }
    }
    swaps
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Graph, GraphKind};
    use crate::model::builtin;

    fn game(xs: &[[f64; 2]]) -> Game {
        let robots: Vec<Robot> = xs
            .iter()
            .map(|p| {
                Robot::new(
                    builtin("double_integrator").unwrap(),
                    vec![p[0], p[1], 0.0, 0.0],
                    [0.0; 2],
                )
            })
            .collect();
        let pos: Vec<[f64; 2]> = xs.to_vec();
        Game {
            horizon: 1,
            dt: 1.0,
            graph: Graph::build(&GraphKind::Complete, pos.len(), &pos).unwrap(),
            robots,
            obstacles: vec![crate::cost::Obstacle {
                center: [0.0, 5.0],
                radius: 1.0,
            }],
        }
    }

    #[test]
    fn closest_pair_clearance_and_swaps_on_a_hand_made_motion() {
        // Robot 0 moves from (0,0) to (0,2); robot 1 from (1,0) to (-1,2): it crosses
        // robot 0's lane (a swap across the direction of travel, which is +y).
        let g = game(&[[0.0, 0.0], [1.0, 0.0]]);
        let s = [
            vec![vec![0.0, 0.0, 0.0, 0.0], vec![0.0, 2.0, 0.0, 0.0]],
            vec![vec![1.0, 0.0, 0.0, 0.0], vec![-1.0, 2.0, 0.0, 0.0]],
        ]
        .map(|states| Trajectory {
            states,
            controls: vec![vec![0.0, 0.0]],
        });
        let c = closest_pair(&g, &s).unwrap();
        let r = g.robots[0].radius();
        assert_eq!(c.robots, [0, 1]);
        assert!((c.distance - 1.0).abs() < 1e-12 && (c.footprints - 2.0 * r).abs() < 1e-12);
        let o = obstacle_clearance(&g, &s).unwrap();
        // Closest: robot 0 at (0,2), 3 m from the centre: 3 − 1 − r.
        assert_eq!((o.robot, o.t), (0, 1));
        assert!((o.clearance - (2.0 - r)).abs() < 1e-12);
        assert_eq!(order_swaps(&g, &s), vec![[0, 1]]);
        assert!(payload_low(&g, &s).is_none() && formation_error(&g, &s).is_none());
    }
}
