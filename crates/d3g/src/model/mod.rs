//! Robot dynamics `x⁺ = f(x, u; θ_dyn)`.
//!
//! A model is written once, generic over [`Scalar`]; the library differentiates it
//! automatically. Implement [`Model`] for your own type and wrap it in an `Arc` to use it in a
//! [`crate::Game`] (every `Model` is a [`DynModel`]).

mod builtin;

pub use builtin::{DoubleIntegrator, PlanarQuadrotor, Unicycle};

use crate::scalar::{Dual64, HyperDual64, Scalar};
use std::sync::Arc;

/// Position, planar velocity and forward speed of a robot, derived from its state.
#[derive(Debug, Clone, Copy)]
pub struct Kinematics<D> {
    /// Position in the plane (metres).
    pub pos: [D; 2],
    /// Velocity vector in the plane (m/s).
    pub vel: [D; 2],
    /// Forward speed (m/s): the model's own notion (e.g. a unicycle's saturated `v`).
    pub speed: D,
}

/// A robot's rectangular footprint, for collision radii and drawing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Length along the heading (m).
    pub length: f64,
    /// Width across the heading (m).
    pub width: f64,
}

impl Footprint {
    /// Radius of the smallest circle around the footprint (half its diagonal).
    pub fn radius(&self) -> f64 {
        0.5 * self.length.hypot(self.width)
    }
}

/// Discrete-time dynamics of one robot, generic over the AD scalar.
pub trait Model: Send + Sync + 'static {
    /// Model name as used in scenario files.
    fn name(&self) -> &str;
    /// Names of the state components (CSV column names).
    fn state_names(&self) -> &[&'static str];
    /// Names of the control components (CSV column names).
    fn control_names(&self) -> &[&'static str];
    /// Names of the dynamics parameters θ_dyn (may be empty).
    fn param_names(&self) -> &[&'static str] {
        &[]
    }
    /// Default values of the dynamics parameters.
    fn default_params(&self) -> Vec<f64> {
        Vec::new()
    }
    /// One step: writes `f(x, u; p)` into `out` (same length as `x`).
    fn step<D: Scalar>(&self, x: &[D], u: &[D], p: &[D], dt: f64, out: &mut [D]);
    /// Position, velocity and speed of state `x`.
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D>;
    /// Heading angle of state `x` for drawing (radians); `None` if the model has none.
    fn heading(&self, _x: &[f64]) -> Option<f64> {
        None
    }
    /// Footprint used for collision radii and plots.
    fn footprint(&self) -> Footprint;
    /// The state components `[a, b]` with `kinematics(x).pos == [x[a], x[b]]` exactly, if
    /// there are such. Lets the library differentiate position-only cost terms with
    /// respect to those two components alone (much cheaper second derivatives).
    fn position_indices(&self) -> Option<[usize; 2]> {
        None
    }
    /// The state components `[a, b]` with `kinematics(x).vel == [x[a], x[b]]` exactly, if
    /// there are such (a velocity that is part of the state): velocity-only cost terms
    /// are then differentiated with respect to those two components alone.
    fn velocity_indices(&self) -> Option<[usize; 2]> {
        None
    }
    /// The control a cold start applies at state `x` with `steps_left` (≥ 1) steps of the
    /// horizon to go: what the robot would do on its own, knowing only its model, its
    /// parameters `p` and its `goal` (if it has a goal term). The cold start rolls the
    /// dynamics out under it. The default is zero controls (nothing better is known); the
    /// built-ins hover (quadrotor) or drive straight towards the goal (unicycles).
    fn cold_control(
        &self,
        _x: &[f64],
        _p: &[f64],
        _goal: Option<[f64; 2]>,
        _steps_left: usize,
        _dt: f64,
        u: &mut [f64],
    ) {
        u.fill(0.0);
    }
    /// Closed-form derivatives of one step at `(x, u; p)`, if the model has them: the
    /// library then skips automatic differentiation of the dynamics (the built-ins' are a
    /// few lines and several times cheaper than hyper-dual numbers). Fill `out` after
    /// [`StepDerivatives::reset`] and return `true`; with `lam = Some(λ)` also the curvature
    /// `Σ_k λ_k ∇²f_k`. The default returns `false` (derivatives by AD of [`Model::step`]).
    /// A test compares every built-in's closed forms with AD.
    fn step_derivatives(
        &self,
        _x: &[f64],
        _u: &[f64],
        _p: &[f64],
        _dt: f64,
        _lam: Option<&[f64]>,
        _out: &mut StepDerivatives,
    ) -> bool {
        false
    }
}

/// Derivatives of one step `f(x, u; p)` with respect to `v = (x, u, p)` (`n` states, `m`
/// controls, `r` parameters), as [`Model::step_derivatives`] fills them.
#[derive(Debug, Clone, Default)]
pub struct StepDerivatives {
    n: usize,
    rows: usize,
    /// `∂f_k/∂v_b` at `jac[b·n + k]` (`n × (n+m+r)`, column-major).
    pub jac: Vec<f64>,
    /// `Σ_k λ_k ∂²f_k/∂v_a∂v_b` at `hess[a·(n+m+r) + b]` for `a < n+m` (row-major; the
    /// parameter rows are not stored).
    pub hess: Vec<f64>,
}

impl StepDerivatives {
    /// Zeroes and sizes the buffers for `n` states, `m` controls and `r` parameters.
    pub fn reset(&mut self, n: usize, m: usize, r: usize) {
        let nv = n + m + r;
        self.n = n;
        self.rows = n + m;
        self.jac.clear();
        self.jac.resize(n * nv, 0.0);
        self.hess.clear();
        self.hess.resize((n + m) * nv, 0.0);
    }
    /// Sets `∂f_k/∂v_b`.
    pub fn set_jac(&mut self, k: usize, b: usize, v: f64) {
        self.jac[b * self.n + k] = v;
    }
    /// Adds `v` to the curvature entry `(a, b)` and, when both are states or controls, to
    /// `(b, a)` (so each unordered pair is given once; `a` must be a state or control).
    pub fn add_hess(&mut self, a: usize, b: usize, v: f64) {
        let nv = self.hess.len() / self.rows.max(1);
        self.hess[a * nv + b] += v;
        if b < self.rows && b != a {
            self.hess[b * nv + a] += v;
        }
    }
}

/// Object-safe view of a [`Model`]: the generic methods at the three scalar types the
/// library differentiates with. Implemented for every `Model`.
#[allow(missing_docs)]
pub trait DynModel: Send + Sync {
    fn name(&self) -> &str;
    fn state_names(&self) -> &[&'static str];
    fn control_names(&self) -> &[&'static str];
    fn param_names(&self) -> &[&'static str];
    fn default_params(&self) -> Vec<f64>;
    fn heading(&self, x: &[f64]) -> Option<f64>;
    fn footprint(&self) -> Footprint;
    fn position_indices(&self) -> Option<[usize; 2]>;
    fn velocity_indices(&self) -> Option<[usize; 2]>;
    fn step_f64(&self, x: &[f64], u: &[f64], p: &[f64], dt: f64, out: &mut [f64]);
    fn cold_control(
        &self,
        x: &[f64],
        p: &[f64],
        goal: Option<[f64; 2]>,
        steps_left: usize,
        dt: f64,
        u: &mut [f64],
    );
    fn step_dual(&self, x: &[Dual64], u: &[Dual64], p: &[Dual64], dt: f64, out: &mut [Dual64]);
    fn step_hyper(
        &self,
        x: &[HyperDual64],
        u: &[HyperDual64],
        p: &[HyperDual64],
        dt: f64,
        out: &mut [HyperDual64],
    );
    fn kin_f64(&self, x: &[f64]) -> Kinematics<f64>;
    fn kin_dual(&self, x: &[Dual64]) -> Kinematics<Dual64>;
    fn kin_hyper(&self, x: &[HyperDual64]) -> Kinematics<HyperDual64>;
    fn step_derivatives(
        &self,
        x: &[f64],
        u: &[f64],
        p: &[f64],
        dt: f64,
        lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool;
}

impl<M: Model> DynModel for M {
    fn name(&self) -> &str {
        Model::name(self)
    }
    fn state_names(&self) -> &[&'static str] {
        Model::state_names(self)
    }
    fn control_names(&self) -> &[&'static str] {
        Model::control_names(self)
    }
    fn param_names(&self) -> &[&'static str] {
        Model::param_names(self)
    }
    fn default_params(&self) -> Vec<f64> {
        Model::default_params(self)
    }
    fn heading(&self, x: &[f64]) -> Option<f64> {
        Model::heading(self, x)
    }
    fn footprint(&self) -> Footprint {
        Model::footprint(self)
    }
    fn position_indices(&self) -> Option<[usize; 2]> {
        Model::position_indices(self)
    }
    fn velocity_indices(&self) -> Option<[usize; 2]> {
        Model::velocity_indices(self)
    }
    fn step_f64(&self, x: &[f64], u: &[f64], p: &[f64], dt: f64, out: &mut [f64]) {
        self.step(x, u, p, dt, out)
    }
    fn step_dual(&self, x: &[Dual64], u: &[Dual64], p: &[Dual64], dt: f64, out: &mut [Dual64]) {
        self.step(x, u, p, dt, out)
    }
    fn cold_control(
        &self,
        x: &[f64],
        p: &[f64],
        goal: Option<[f64; 2]>,
        steps_left: usize,
        dt: f64,
        u: &mut [f64],
    ) {
        Model::cold_control(self, x, p, goal, steps_left, dt, u)
    }
    fn step_hyper(
        &self,
        x: &[HyperDual64],
        u: &[HyperDual64],
        p: &[HyperDual64],
        dt: f64,
        out: &mut [HyperDual64],
    ) {
        self.step(x, u, p, dt, out)
    }
    fn kin_f64(&self, x: &[f64]) -> Kinematics<f64> {
        self.kinematics(x)
    }
    fn kin_dual(&self, x: &[Dual64]) -> Kinematics<Dual64> {
        self.kinematics(x)
    }
    fn kin_hyper(&self, x: &[HyperDual64]) -> Kinematics<HyperDual64> {
        self.kinematics(x)
    }
    fn step_derivatives(
        &self,
        x: &[f64],
        u: &[f64],
        p: &[f64],
        dt: f64,
        lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool {
        Model::step_derivatives(self, x, u, p, dt, lam, out)
    }
}

/// Makes a fresh instance of a built-in model.
type MakeModel = fn() -> Arc<dyn DynModel>;

/// The built-in models by scenario name: the one place a model is registered.
const MODELS: &[(&str, MakeModel)] = &[
    ("double_integrator", || Arc::new(DoubleIntegrator)),
    ("unicycle", || Arc::new(Unicycle::generic())),
    ("burger", || Arc::new(Unicycle::burger())),
    ("waffle", || Arc::new(Unicycle::waffle())),
    ("planar_quadrotor", || Arc::new(PlanarQuadrotor::default())),
];

/// The built-in model of a given scenario name, or `None`.
pub fn builtin(name: &str) -> Option<Arc<dyn DynModel>> {
    MODELS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, make)| make())
}

/// Names of the built-in models (from the registry above).
pub const BUILTIN_MODELS: &[&str] = &{
    let mut names = [""; MODELS.len()];
    let mut k = 0;
    while k < MODELS.len() {
        names[k] = MODELS[k].0;
        k += 1;
    }
    names
};
