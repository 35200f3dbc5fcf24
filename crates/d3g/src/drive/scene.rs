//! The game a team re-plans in at a control step: every robot at its measured state,
//! over the step's horizon, with every lost (or parked) robot held where it was last
//! seen: an obstacle the others keep clear of with the collision terms they had for it.

use crate::game::{Game, Robot};
use crate::model::{DynModel, Footprint, Kinematics, StepDerivatives};
use crate::scalar::{Dual64, HyperDual64, Scalar};
use std::sync::Arc;

/// The team's scene at the `measured` states, over `horizon` steps starting `offset`
/// steps into the scenario: time-dependent terms shifted by `offset`. A robot that is
/// held (lost, or
/// parked at its goal: `held[i]`) stays in the scene as a robot that cannot move
/// ([`Held`]) at its last known state, with only a control cost of its own: its
/// neighbours keep clear of it with the same collision terms as when it moved, and its
/// own equilibrium is to stand still, so it needs no messages.
pub fn scene(
    game: &Game,
    measured: &[Vec<f64>],
    horizon: usize,
    offset: usize,
    held: &[bool],
) -> Game {
    let mut robots = Vec::with_capacity(game.robots.len());
    for i in 0..game.robots.len() {
        let mut r = game.robots[i].clone();
        r.x0.clone_from(&measured[i]);
        if held[i] {
            r = held_robot(&r);
        } else if offset > 0 {
            for t in &mut r.terms {
                if let Some(shifted) = t.term.time_shifted(offset) {
                    t.term = shifted;
                }
            }
        }
        robots.push(r);
    }
    Game {
        horizon,
        dt: game.dt,
        robots,
        graph: game.graph.clone(),
        obstacles: game.obstacles.clone(),
    }
}

/// Robot `r` held where it is: its model replaced by [`Held`], its terms by a unit
/// control cost (which makes its own problem strictly convex: stand still).
fn held_robot(r: &Robot) -> Robot {
    let mut h = Robot::new(Arc::new(Held(r.model.clone())), r.x0.clone(), r.goal);
    h.slot = r.slot;
    h.params.clone_from(&r.params);
    h.params.truncate(r.model_params.len());
    h.model_params.clone_from(&r.model_params);
    h.add_term(Arc::new(crate::cost::Control::default()), 1.0, None);
    h
}

/// A robot that cannot move: `x⁺ = x` whatever the control, with the kinematics (position,
/// footprint) of the model it wraps and zero velocity.
pub struct Held(pub Arc<dyn DynModel>);

impl DynModel for Held {
    fn name(&self) -> &str {
        "held"
    }
    fn state_names(&self) -> &[&'static str] {
        self.0.state_names()
    }
    fn control_names(&self) -> &[&'static str] {
        self.0.control_names()
    }
    fn param_names(&self) -> &[&'static str] {
        self.0.param_names()
    }
    fn default_params(&self) -> Vec<f64> {
        self.0.default_params()
    }
    fn heading(&self, x: &[f64]) -> Option<f64> {
        self.0.heading(x)
    }
    fn footprint(&self) -> Footprint {
        self.0.footprint()
    }
    fn position_indices(&self) -> Option<[usize; 2]> {
        self.0.position_indices()
    }
    fn velocity_indices(&self) -> Option<[usize; 2]> {
        None
    }
    fn step_f64(&self, x: &[f64], _u: &[f64], _p: &[f64], _dt: f64, out: &mut [f64]) {
        out.copy_from_slice(x);
    }
    fn cold_control(
        &self,
        _x: &[f64],
        _p: &[f64],
        _goal: Option<[f64; 2]>,
        _steps_left: usize,
        _dt: f64,
        u: &mut [f64],
    ) {
        u.iter_mut().for_each(|v| *v = 0.0);
    }
    fn step_dual(&self, x: &[Dual64], _u: &[Dual64], _p: &[Dual64], _dt: f64, out: &mut [Dual64]) {
        out.copy_from_slice(x);
    }
    fn step_hyper(
        &self,
        x: &[HyperDual64],
        _u: &[HyperDual64],
        _p: &[HyperDual64],
        _dt: f64,
        out: &mut [HyperDual64],
    ) {
        out.copy_from_slice(x);
    }
    fn kin_f64(&self, x: &[f64]) -> Kinematics<f64> {
        still(self.0.kin_f64(x))
    }
    fn kin_dual(&self, x: &[Dual64]) -> Kinematics<Dual64> {
        still(self.0.kin_dual(x))
    }
    fn kin_hyper(&self, x: &[HyperDual64]) -> Kinematics<HyperDual64> {
        still(self.0.kin_hyper(x))
    }
    fn step_derivatives(
        &self,
        x: &[f64],
        u: &[f64],
        p: &[f64],
        _dt: f64,
        _lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool {
        out.reset(x.len(), u.len(), p.len());
        for k in 0..x.len() {
            out.set_jac(k, k, 1.0);
        }
        true
    }
}

/// The kinematics `k` at rest.
fn still<D: Scalar>(k: Kinematics<D>) -> Kinematics<D> {
    Kinematics {
        pos: k.pos,
        vel: [D::from(0.0), D::from(0.0)],
        speed: D::from(0.0),
    }
}
