//! The cost terms d3g ships. Formulas: `docs/cost-terms.md`.

use super::{barrier, Agent, CostTerm, Coupling, TermContext};
use crate::scalar::{smooth_sqrt, Scalar};

fn sq_dist<D: Scalar>(a: [D; 2], b: [D; 2]) -> D {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy
}

/// Copies the residuals `r` into `out` (`None` if they do not fit).
fn put<D: Scalar>(r: &[D], out: &mut [D]) -> Option<usize> {
    out.get_mut(..r.len())?.copy_from_slice(r);
    Some(r.len())
}

/// `p − q`.
fn offset<D: Scalar>(p: [D; 2], q: [f64; 2]) -> [D; 2] {
    [p[0] - q[0], p[1] - q[1]]
}

/// `Σ r_k²`.
fn sum_sq<D: Scalar>(r: &[D]) -> D {
    r.iter().fold(D::from(0.0), |acc, &e| acc + e * e)
}

/// Smoothing length inside square roots of distances (m); keeps `||·||` C² at 0.
pub const DISTANCE_SMOOTHING: f64 = 1e-3;

/// `||p_i − g_i||²`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Goal;
impl CostTerm for Goal {
    fn name(&self) -> &str {
        "goal"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn feature<D: Scalar>(&self, c: &TermContext, me: &Agent<D>, _: &[Agent<D>], _: &[D]) -> D {
        sq_dist(me.kin.pos, [D::from(c.goal[0]), D::from(c.goal[1])])
    }
    fn affine_residuals<D: Scalar>(
        &self,
        c: &TermContext,
        me: &Agent<D>,
        _: &[Agent<D>],
        _: &[D],
        out: &mut [D],
    ) -> Option<usize> {
        put(&offset(me.kin.pos, c.goal), out)
    }
}

/// `||p_i − (goal_x, goal_y)||²`: the goal term with the goal position as parameters, so
/// that it can be learned (a scenario defaults them to the robot's `goal`).
#[derive(Debug, Clone, Copy, Default)]
pub struct GoalPoint;
impl CostTerm for GoalPoint {
    fn name(&self) -> &str {
        "goal_point"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn param_names(&self) -> &[&'static str] {
        &["goal_x", "goal_y"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.0, 0.0]
    }
    fn feature<D: Scalar>(&self, _: &TermContext, me: &Agent<D>, _: &[Agent<D>], p: &[D]) -> D {
        sq_dist(me.kin.pos, [p[0], p[1]])
    }
}

/// `||u_i − u_ref||²` (running only). `u_ref` is fixed data (e.g. hover thrust), default 0.
#[derive(Debug, Clone, Default)]
pub struct Control {
    /// Reference control; empty means zero.
    pub reference: Vec<f64>,
}
impl CostTerm for Control {
    fn name(&self) -> &str {
        "control"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn uses_control(&self) -> bool {
        true
    }
    fn has_terminal(&self) -> bool {
        false
    }
    fn feature<D: Scalar>(&self, _: &TermContext, me: &Agent<D>, _: &[Agent<D>], _: &[D]) -> D {
        me.u.iter().enumerate().fold(D::from(0.0), |acc, (k, &u)| {
            let e = u - self.reference.get(k).copied().unwrap_or(0.0);
            acc + e * e
        })
    }
    fn affine_residuals<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        _: &[Agent<D>],
        _: &[D],
        out: &mut [D],
    ) -> Option<usize> {
        let out = out.get_mut(..me.u.len())?;
        for (k, (o, &u)) in out.iter_mut().zip(me.u).enumerate() {
            *o = u - self.reference.get(k).copied().unwrap_or(0.0);
        }
        Some(me.u.len())
    }
}

/// `(v_i − v_ref)²` with `v_ref` a parameter.
#[derive(Debug, Clone, Copy, Default)]
pub struct Speed;
impl CostTerm for Speed {
    fn name(&self) -> &str {
        "speed"
    }
    fn param_names(&self) -> &[&'static str] {
        &["v_ref"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.0]
    }
    fn feature<D: Scalar>(&self, _: &TermContext, me: &Agent<D>, _: &[Agent<D>], p: &[D]) -> D {
        let e = me.kin.speed - p[0];
        e * e
    }
}

/// `||(p_i − p_j) − scale·(s_i − s_j)||²` per neighbour: slots in units of `scale` (a
/// parameter, default 1), so a learnable `scale` is the formation's spacing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Formation;
impl CostTerm for Formation {
    fn name(&self) -> &str {
        "formation"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn coupling(&self) -> Coupling {
        Coupling::Neighbours
    }
    fn param_names(&self) -> &[&'static str] {
        &["scale"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0]
    }
    fn feature<D: Scalar>(
        &self,
        c: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
    ) -> D {
        sum_sq(&formation_residuals(c, me, others, p))
    }
    fn affine_residuals<D: Scalar>(
        &self,
        c: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
        out: &mut [D],
    ) -> Option<usize> {
        put(&formation_residuals(c, me, others, p), out)
    }
}

/// `(p_i − p_j) − scale·(s_i − s_j)`.
fn formation_residuals<D: Scalar>(
    c: &TermContext,
    me: &Agent<D>,
    others: &[Agent<D>],
    p: &[D],
) -> [D; 2] {
    let o = &others[0];
    [0, 1].map(|k| me.kin.pos[k] - o.kin.pos[k] - p[0] * (c.slot[k] - c.other_slot[k]))
}

/// `(||p_i − p_j||_ε − d)²` per neighbour, with the smooth norm `sqrt(|·|² + ε²) − ε`.
#[derive(Debug, Clone, Copy, Default)]
pub struct FormationDistance;
impl CostTerm for FormationDistance {
    fn name(&self) -> &str {
        "formation_distance"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn coupling(&self) -> Coupling {
        Coupling::Neighbours
    }
    fn param_names(&self) -> &[&'static str] {
        &["distance"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0]
    }
    fn feature<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
    ) -> D {
        let o = &others[0];
        distance_error(sq_dist(me.kin.pos, o.kin.pos), p)
    }
    fn radial<D: Scalar>(&self, _: &TermContext, s: D, p: &[D]) -> Option<D> {
        Some(distance_error(s, p))
    }
}

/// `(||·||_ε − distance)²` of a squared distance `s`.
fn distance_error<D: Scalar>(s: D, p: &[D]) -> D {
    let e = smooth_sqrt(s, DISTANCE_SMOOTHING) - p[0];
    e * e
}

/// `||v_i − v_j||²` per neighbour (velocity vectors).
#[derive(Debug, Clone, Copy, Default)]
pub struct VelocityConsensus;
impl CostTerm for VelocityConsensus {
    fn name(&self) -> &str {
        "velocity_consensus"
    }
    fn coupling(&self) -> Coupling {
        Coupling::Neighbours
    }
    fn velocity_only(&self) -> bool {
        true
    }
    fn feature<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        _: &[D],
    ) -> D {
        let o = &others[0];
        sq_dist(me.kin.vel, o.kin.vel)
    }
    fn affine_residuals<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        _: &[D],
        out: &mut [D],
    ) -> Option<usize> {
        let o = &others[0];
        put(&[0, 1].map(|k| me.kin.vel[k] - o.kin.vel[k]), out)
    }
}

/// `b(||p_i − p_j||)` per neighbour, `b` the compact-support barrier with radius `R`:
/// `R = radius` or, with `from_footprint`, `R = r_i + r_j + radius` (radius is a margin).
#[derive(Debug, Clone, Copy, Default)]
pub struct Collision {
    /// Add the two robots' footprint radii to the `radius` parameter.
    pub from_footprint: bool,
}
impl CostTerm for Collision {
    fn name(&self) -> &str {
        "collision"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn coupling(&self) -> Coupling {
        Coupling::Neighbours
    }
    fn param_names(&self) -> &[&'static str] {
        &["radius"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.5]
    }
    fn feature<D: Scalar>(
        &self,
        c: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
    ) -> D {
        let o = &others[0];
        self.of_squared_distance(c, sq_dist(me.kin.pos, o.kin.pos), p)
    }
    fn radial<D: Scalar>(&self, c: &TermContext, s: D, p: &[D]) -> Option<D> {
        Some(self.of_squared_distance(c, s, p))
    }
}

impl Collision {
    /// The barrier of a squared distance `s`.
    fn of_squared_distance<D: Scalar>(&self, c: &TermContext, s: D, p: &[D]) -> D {
        let d = smooth_sqrt(s, DISTANCE_SMOOTHING);
        let r = if self.from_footprint {
            p[0] + c.radius + c.other_radius
        } else {
            p[0]
        };
        barrier(d, r)
    }
}

/// `Σ_obstacles b(||p_i − c_k|| − r_k − r_i)`: the barrier on the distance from the robot's
/// footprint to each obstacle's rim, support `radius` (a parameter).
#[derive(Debug, Clone, Copy, Default)]
pub struct Obstacle;
impl CostTerm for Obstacle {
    fn name(&self) -> &str {
        "obstacle"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn param_names(&self) -> &[&'static str] {
        &["radius"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.5]
    }
    fn feature<D: Scalar>(&self, c: &TermContext, me: &Agent<D>, _: &[Agent<D>], p: &[D]) -> D {
        c.obstacles.iter().fold(D::from(0.0), |acc, ob| {
            let centre = [D::from(ob.center[0]), D::from(ob.center[1])];
            let d = smooth_sqrt(sq_dist(me.kin.pos, centre), DISTANCE_SMOOTHING)
                - (ob.radius + c.radius);
            acc + barrier(d, p[0])
        })
    }
}

/// `||p_i^{t_k} − q_k||²` at the listed time steps `t_k` (zero elsewhere).
#[derive(Debug, Clone, Default)]
pub struct Waypoint {
    /// `(t_k, q_k)` pairs.
    pub points: Vec<(usize, [f64; 2])>,
}
impl CostTerm for Waypoint {
    fn name(&self) -> &str {
        "waypoint"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn active(&self, c: &TermContext) -> bool {
        self.points.iter().any(|(t, _)| *t == c.t)
    }
    fn time_shifted(&self, steps: usize) -> Option<std::sync::Arc<dyn super::DynTerm>> {
        let points = self
            .points
            .iter()
            .filter(|(t, _)| *t >= steps)
            .map(|&(t, q)| (t - steps, q))
            .collect();
        Some(std::sync::Arc::new(Waypoint { points }))
    }
    fn feature<D: Scalar>(&self, c: &TermContext, me: &Agent<D>, _: &[Agent<D>], _: &[D]) -> D {
        self.points
            .iter()
            .filter(|(t, _)| *t == c.t)
            .fold(D::from(0.0), |acc, (_, q)| {
                acc + sq_dist(me.kin.pos, [D::from(q[0]), D::from(q[1])])
            })
    }
    fn affine_residuals<D: Scalar>(
        &self,
        c: &TermContext,
        me: &Agent<D>,
        _: &[Agent<D>],
        _: &[D],
        out: &mut [D],
    ) -> Option<usize> {
        let mut k = 0;
        for (_, q) in self.points.iter().filter(|(t, _)| *t == c.t) {
            put(
                &[me.kin.pos[0] - q[0], me.kin.pos[1] - q[1]],
                out.get_mut(k..)?,
            )?;
            k += 2;
        }
        Some(k)
    }
}

/// Squared distance from robot i to the centroid of itself and all its neighbours
/// (the point a payload slung from every robot hangs under).
fn sq_dist_to_centroid<D: Scalar>(me: &Agent<D>, others: &[Agent<D>]) -> D {
    let k = D::from((others.len() + 1) as f64);
    let mut c = me.kin.pos;
    for o in others {
        c[0] += o.kin.pos[0];
        c[1] += o.kin.pos[1];
    }
    sq_dist(me.kin.pos, [c[0] / k, c[1] / k])
}

/// Payload clearance: a payload hangs from every robot of the group by a tether of length
/// `tether` (ℓ) at the group's centroid; from robot i it hangs at height
/// `h_i = sqrt(ℓ² − ρ_i²)`, `ρ_i` the distance to the centroid. The feature is the barrier
/// `b(h_i − clearance)` with support `radius`: zero while the payload is at least
/// `clearance + radius` high, infinite when it touches the clearance (or the tether cannot
/// reach, `ρ_i ≥ ℓ`). Group term: robot i reads all its neighbours (use a graph in which
/// the carrying team is fully connected).
#[derive(Debug, Clone, Copy, Default)]
pub struct PayloadHeight;
impl CostTerm for PayloadHeight {
    fn name(&self) -> &str {
        "payload_height"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn coupling(&self) -> Coupling {
        Coupling::Group
    }
    fn param_names(&self) -> &[&'static str] {
        &["tether", "clearance", "radius"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0, 0.5, 0.2]
    }
    fn feature<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
    ) -> D {
        let h2 = p[0] * p[0] - sq_dist_to_centroid(me, others);
        if h2.re() <= 0.0 {
            return D::from(f64::INFINITY);
        }
        barrier(h2.sqrt() - p[1], p[2])
    }
}

/// Payload balance: `(ρ_i − distance)²`, robot i's distance `ρ_i` to the group's centroid
/// against a reference. Equal `ρ_i` for all robots (equal tether angles) keep the payload's
/// equilibrium at the centroid; with `formation_distance` it asks for an equilateral
/// triangle of side `√3·distance` for three robots. Group term, like [`PayloadHeight`].
#[derive(Debug, Clone, Copy, Default)]
pub struct PayloadBalance;
impl CostTerm for PayloadBalance {
    fn name(&self) -> &str {
        "payload_balance"
    }
    fn position_only(&self) -> bool {
        true
    }
    fn coupling(&self) -> Coupling {
        Coupling::Group
    }
    fn param_names(&self) -> &[&'static str] {
        &["distance"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.5]
    }
    fn feature<D: Scalar>(
        &self,
        _: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        p: &[D],
    ) -> D {
        let e = smooth_sqrt(sq_dist_to_centroid(me, others), DISTANCE_SMOOTHING) - p[0];
        e * e
    }
}
