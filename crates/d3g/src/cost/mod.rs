//! Cost terms: each term is a weighted feature `w·φ`, evaluated at every running step
//! `t = 0..T-1` (weight `w`) and at the terminal step `T` (weight `terminal_weight`).
//!
//! A term is written once, generic over [`Scalar`]; pairwise terms are summed by the library
//! over the robot's neighbours. Exact formulas are in `docs/cost-terms.md`.

mod builtin;

pub use builtin::{
    Collision, Control, Formation, FormationDistance, Goal, GoalPoint, Obstacle as ObstacleTerm,
    PayloadBalance, PayloadHeight, Speed, VelocityConsensus, Waypoint,
};

use crate::model::Kinematics;
use crate::scalar::{Dual64, HyperDual64, Scalar};
use std::sync::Arc;

/// A circular obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Centre (m).
    pub center: [f64; 2],
    /// Radius (m).
    pub radius: f64,
}

/// Data a term may read besides the trajectories: time, goals, slots, obstacles, radii.
#[derive(Debug, Clone, Copy)]
pub struct TermContext<'a> {
    /// Time step (0..=T).
    pub t: usize,
    /// Horizon T.
    pub horizon: usize,
    /// Whether this is the terminal cost at t = T.
    pub terminal: bool,
    /// Step length (s).
    pub dt: f64,
    /// This robot's goal position.
    pub goal: [f64; 2],
    /// This robot's formation slot.
    pub slot: [f64; 2],
    /// The neighbour's formation slot (pairwise terms; else zero).
    pub other_slot: [f64; 2],
    /// This robot's footprint radius.
    pub radius: f64,
    /// The neighbour's footprint radius (pairwise terms; else zero).
    pub other_radius: f64,
    /// The obstacles of the scene.
    pub obstacles: &'a [Obstacle],
}

/// One robot's state (and control, for running costs) as a term sees it.
#[derive(Debug, Clone, Copy)]
pub struct Agent<'a, D> {
    /// State.
    pub x: &'a [D],
    /// Control (empty at the terminal step and for terms that do not use controls).
    pub u: &'a [D],
    /// Position, velocity and speed.
    pub kin: Kinematics<D>,
}

/// Whether a term reads only the robot itself or each neighbour in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coupling {
    /// `φ(x_i, u_i)`.
    Own,
    /// `Σ_{j∈N_i} φ(x_i, u_i, x_j)`: one evaluation per neighbour, `others = [x_j]`.
    Neighbours,
    /// `φ(x_i, u_i, x_{N_i})`: one evaluation that sees every neighbour at once (`others`
    /// in the graph's neighbour order), for team quantities such as a centroid.
    Group,
}

/// A cost feature φ; the library multiplies it by the term's weight.
pub trait CostTerm: Send + Sync + 'static {
    /// Term name as used in scenario files.
    fn name(&self) -> &str;
    /// Names of the term's numeric parameters besides the weight (each may be learnable).
    fn param_names(&self) -> &[&'static str] {
        &[]
    }
    /// Default values of those parameters.
    fn default_params(&self) -> Vec<f64> {
        Vec::new()
    }
    /// Own, pairwise or group.
    fn coupling(&self) -> Coupling {
        Coupling::Own
    }
    /// Whether φ reads the control (running steps only).
    fn uses_control(&self) -> bool {
        false
    }
    /// Whether φ reads the states only through the positions `kin.pos` (its own and its
    /// neighbours'; the control may still be read). The library then differentiates it
    /// with respect to the position components alone, when the models declare them
    /// ([`crate::model::Model::position_indices`]), and passes it an empty state `x`.
    /// Claiming it for a term that reads anything else of the state gives wrong
    /// derivatives (the FD tests would catch it).
    fn position_only(&self) -> bool {
        false
    }
    /// Whether φ reads the states only through the velocities `kin.vel` (its own and its
    /// neighbours'): the library then differentiates it with respect to the velocity
    /// components alone, when the models declare them
    /// ([`crate::model::Model::velocity_indices`]), and passes it an empty state `x`. Same
    /// caveat as [`CostTerm::position_only`].
    fn velocity_only(&self) -> bool {
        false
    }
    /// The feature as a sum of squares `φ = Σ_k r_k²` whose residuals `r_k` are affine in
    /// what φ reads (`kin.pos`, `kin.vel`, `u`, the parameters): writes the `r_k` into `out`
    /// and returns how many, or `None` (the default) if φ is not of that form at this step
    /// or the residuals do not fit. Its Hessian is then `2 JᵀJ` exactly (J = ∂r, constant),
    /// which the library uses instead of second-order AD where the term is differentiated
    /// with respect to positions or velocities alone (the reduced slots above).
    fn affine_residuals<D: Scalar>(
        &self,
        _ctx: &TermContext,
        _me: &Agent<D>,
        _others: &[Agent<D>],
        _params: &[D],
        _out: &mut [D],
    ) -> Option<usize> {
        None
    }
    /// For a pairwise, position-only term whose feature depends on the two positions only
    /// through their squared distance `s = ||p_i − p_j||²` (and the parameters): φ as that
    /// function of `s`, or `None` (the default). The library then takes the second
    /// derivatives of this one-variable function and applies the chain rule, instead of
    /// differentiating φ pair by pair of position components. (A term gives either this
    /// or [`CostTerm::affine_residuals`], not both.)
    fn radial<D: Scalar>(&self, _ctx: &TermContext, _s: D, _params: &[D]) -> Option<D> {
        None
    }
    /// Whether the term has a terminal part at t = T.
    fn has_terminal(&self) -> bool {
        true
    }
    /// Whether the term is evaluated at this step. Must depend on time only, never on the
    /// state, so that the KKT sparsity pattern is fixed.
    fn active(&self, _ctx: &TermContext) -> bool {
        true
    }
    /// The same term for a game that starts `steps` steps later (a receding-horizon
    /// re-plan: its step 0 is this game's step `steps`); `None` when the term does not
    /// depend on the step (every built-in but `waypoint`).
    fn time_shifted(&self, _steps: usize) -> Option<Arc<dyn DynTerm>> {
        None
    }
    /// The feature φ. `others` is empty for [`Coupling::Own`], the one neighbour for
    /// [`Coupling::Neighbours`] and all neighbours for [`Coupling::Group`].
    fn feature<D: Scalar>(
        &self,
        ctx: &TermContext,
        me: &Agent<D>,
        others: &[Agent<D>],
        params: &[D],
    ) -> D;
}

/// Object-safe view of a [`CostTerm`] at the three scalar types the library uses.
#[allow(missing_docs)]
pub trait DynTerm: Send + Sync {
    fn name(&self) -> &str;
    fn param_names(&self) -> &[&'static str];
    fn default_params(&self) -> Vec<f64>;
    fn coupling(&self) -> Coupling;
    fn uses_control(&self) -> bool;
    fn position_only(&self) -> bool;
    fn velocity_only(&self) -> bool;
    fn has_terminal(&self) -> bool;
    fn active(&self, ctx: &TermContext) -> bool;
    fn time_shifted(&self, steps: usize) -> Option<Arc<dyn DynTerm>>;
    fn feature_f64(
        &self,
        ctx: &TermContext,
        me: &Agent<f64>,
        others: &[Agent<f64>],
        p: &[f64],
    ) -> f64;
    fn feature_dual(
        &self,
        ctx: &TermContext,
        me: &Agent<Dual64>,
        others: &[Agent<Dual64>],
        p: &[Dual64],
    ) -> Dual64;
    fn feature_hyper(
        &self,
        ctx: &TermContext,
        me: &Agent<HyperDual64>,
        others: &[Agent<HyperDual64>],
        p: &[HyperDual64],
    ) -> HyperDual64;
    fn affine_residuals_f64(
        &self,
        ctx: &TermContext,
        me: &Agent<f64>,
        others: &[Agent<f64>],
        p: &[f64],
        out: &mut [f64],
    ) -> Option<usize>;
    fn affine_residuals_dual(
        &self,
        ctx: &TermContext,
        me: &Agent<Dual64>,
        others: &[Agent<Dual64>],
        p: &[Dual64],
        out: &mut [Dual64],
    ) -> Option<usize>;
    fn radial_hyper(
        &self,
        ctx: &TermContext,
        s: HyperDual64,
        p: &[HyperDual64],
    ) -> Option<HyperDual64>;
}

impl<T: CostTerm> DynTerm for T {
    fn name(&self) -> &str {
        CostTerm::name(self)
    }
    fn param_names(&self) -> &[&'static str] {
        CostTerm::param_names(self)
    }
    fn default_params(&self) -> Vec<f64> {
        CostTerm::default_params(self)
    }
    fn coupling(&self) -> Coupling {
        CostTerm::coupling(self)
    }
    fn uses_control(&self) -> bool {
        CostTerm::uses_control(self)
    }
    fn position_only(&self) -> bool {
        CostTerm::position_only(self)
    }
    fn velocity_only(&self) -> bool {
        CostTerm::velocity_only(self)
    }
    fn has_terminal(&self) -> bool {
        CostTerm::has_terminal(self)
    }
    fn active(&self, ctx: &TermContext) -> bool {
        CostTerm::active(self, ctx)
    }
    fn time_shifted(&self, steps: usize) -> Option<Arc<dyn DynTerm>> {
        CostTerm::time_shifted(self, steps)
    }
    fn feature_f64(
        &self,
        ctx: &TermContext,
        me: &Agent<f64>,
        others: &[Agent<f64>],
        p: &[f64],
    ) -> f64 {
        self.feature(ctx, me, others, p)
    }
    fn feature_dual(
        &self,
        ctx: &TermContext,
        me: &Agent<Dual64>,
        others: &[Agent<Dual64>],
        p: &[Dual64],
    ) -> Dual64 {
        self.feature(ctx, me, others, p)
    }
    fn feature_hyper(
        &self,
        ctx: &TermContext,
        me: &Agent<HyperDual64>,
        others: &[Agent<HyperDual64>],
        p: &[HyperDual64],
    ) -> HyperDual64 {
        self.feature(ctx, me, others, p)
    }
    fn affine_residuals_f64(
        &self,
        ctx: &TermContext,
        me: &Agent<f64>,
        others: &[Agent<f64>],
        p: &[f64],
        out: &mut [f64],
    ) -> Option<usize> {
        self.affine_residuals(ctx, me, others, p, out)
    }
    fn affine_residuals_dual(
        &self,
        ctx: &TermContext,
        me: &Agent<Dual64>,
        others: &[Agent<Dual64>],
        p: &[Dual64],
        out: &mut [Dual64],
    ) -> Option<usize> {
        self.affine_residuals(ctx, me, others, p, out)
    }
    fn radial_hyper(
        &self,
        ctx: &TermContext,
        s: HyperDual64,
        p: &[HyperDual64],
    ) -> Option<HyperDual64> {
        self.radial(ctx, s, p)
    }
}

/// Reciprocal barrier with compact support, C² everywhere on `d > 0`:
/// `b(d) = max(0, 1/d − 1/R)³`. Infinite for `d ≤ 0` (inside), so that a solver's line
/// search rejects such points.
pub fn barrier<D: Scalar>(d: D, radius: D) -> D {
    if d.re() <= 0.0 {
        return D::from(f64::INFINITY);
    }
    let s = d.recip() - radius.recip();
    if s.re() <= 0.0 {
        D::from(0.0)
    } else {
        s * s * s
    }
}
