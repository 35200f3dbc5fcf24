//! The models d3g ships. Formulas are in `docs/models.md`.

use super::{Footprint, Kinematics, Model, StepDerivatives};
use crate::scalar::{smooth_saturate, smooth_sqrt, Scalar};

/// Planar double integrator, exact discretisation: `p⁺ = p + dt v + ½dt² a`, `v⁺ = v + dt a`.
/// State `(px, py, vx, vy)`, control `(ax, ay)`, no dynamics parameters.
#[derive(Debug, Clone, Copy, Default)]
pub struct DoubleIntegrator;

impl Model for DoubleIntegrator {
    fn name(&self) -> &str {
        "double_integrator"
    }
    fn state_names(&self) -> &[&'static str] {
        &["px", "py", "vx", "vy"]
    }
    fn control_names(&self) -> &[&'static str] {
        &["ax", "ay"]
    }
    fn step<D: Scalar>(&self, x: &[D], u: &[D], _p: &[D], dt: f64, out: &mut [D]) {
        let h = 0.5 * dt * dt;
        out[0] = x[0] + x[2] * dt + u[0] * h;
        out[1] = x[1] + x[3] * dt + u[1] * h;
        out[2] = x[2] + u[0] * dt;
        out[3] = x[3] + u[1] * dt;
    }
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D> {
        Kinematics {
            pos: [x[0], x[1]],
            vel: [x[2], x[3]],
            speed: smooth_sqrt(x[2] * x[2] + x[3] * x[3], 1e-3),
        }
    }
    fn position_indices(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }
    fn velocity_indices(&self) -> Option<[usize; 2]> {
        Some([2, 3])
    }
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 0.2,
            width: 0.2,
        }
    }
    /// Linear: a constant Jacobian, no curvature.
    fn step_derivatives(
        &self,
        _x: &[f64],
        _u: &[f64],
        _p: &[f64],
        dt: f64,
        _lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool {
        let h = 0.5 * dt * dt;
        out.reset(4, 2, 0);
        for k in 0..4 {
            out.set_jac(k, k, 1.0);
        }
        for k in 0..2 {
            out.set_jac(k, 2 + k, dt);
            out.set_jac(k, 4 + k, h);
            out.set_jac(2 + k, 4 + k, dt);
        }
        true
    }
}

/// Unicycle, explicit Euler: state `(px, py, heading, v)`, control `(a, omega)`.
///
/// `p⁺ = p + dt·s(v)·(cos h, sin h)`, `h⁺ = h + dt·ω_max·tanh(ω/ω_max)`,
/// `v⁺ = v + dt·k·a`, where `s(v) = v_max·tanh(v/v_max)` is the smooth speed saturation and
/// `k` the learnable acceleration gain (`accel_gain`, default 1).
#[derive(Debug, Clone)]
pub struct Unicycle {
    name: &'static str,
    /// Speed limit (m/s).
    pub v_max: f64,
    /// Turn-rate limit (rad/s).
    pub omega_max: f64,
    /// Footprint.
    pub footprint: Footprint,
}

impl Unicycle {
    /// A generic unicycle: 1 m/s, 2 rad/s, 0.2 m square footprint.
    pub fn generic() -> Self {
        Unicycle {
            name: "unicycle",
            v_max: 1.0,
            omega_max: 2.0,
            footprint: Footprint {
                length: 0.2,
                width: 0.2,
            },
        }
    }
    /// TurtleBot3 Burger: 0.22 m/s, 2.84 rad/s, 138 × 178 mm.
    pub fn burger() -> Self {
        Unicycle {
            name: "burger",
            v_max: 0.22,
            omega_max: 2.84,
            footprint: Footprint {
                length: 0.138,
                width: 0.178,
            },
        }
    }
    /// TurtleBot3 Waffle Pi: 0.26 m/s, 1.82 rad/s, 281 × 306 mm.
    pub fn waffle() -> Self {
        Unicycle {
            name: "waffle",
            v_max: 0.26,
            omega_max: 1.82,
            footprint: Footprint {
                length: 0.281,
                width: 0.306,
            },
        }
    }
}

impl Model for Unicycle {
    fn name(&self) -> &str {
        self.name
    }
    fn state_names(&self) -> &[&'static str] {
        &["px", "py", "heading", "v"]
    }
    fn control_names(&self) -> &[&'static str] {
        &["a", "omega"]
    }
    fn param_names(&self) -> &[&'static str] {
        &["accel_gain"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0]
    }
    fn step<D: Scalar>(&self, x: &[D], u: &[D], p: &[D], dt: f64, out: &mut [D]) {
        let s = smooth_saturate(x[3], self.v_max);
        let (sin, cos) = x[2].sin_cos();
        out[0] = x[0] + s * cos * dt;
        out[1] = x[1] + s * sin * dt;
        out[2] = x[2] + smooth_saturate(u[1], self.omega_max) * dt;
        out[3] = x[3] + p[0] * u[0] * dt;
    }
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D> {
        let s = smooth_saturate(x[3], self.v_max);
        let (sin, cos) = x[2].sin_cos();
        Kinematics {
            pos: [x[0], x[1]],
            vel: [s * cos, s * sin],
            speed: s,
        }
    }
    fn heading(&self, x: &[f64]) -> Option<f64> {
        Some(x[2])
    }
    /// Turn towards the goal (at most 0.8 ω_max) and drive at the speed that reaches it at
    /// the end of the horizon (at most 0.8 v_max, scaled down while facing away), i.e. a
    /// straight line at constant speed once turned; no goal: stand still.
    fn cold_control(
        &self,
        x: &[f64],
        p: &[f64],
        goal: Option<[f64; 2]>,
        steps_left: usize,
        dt: f64,
        u: &mut [f64],
    ) {
        u.fill(0.0);
        let Some(goal) = goal else { return };
        // Where this step takes the robot (the control acts on the next steps).
        let s = smooth_saturate(x[3], self.v_max);
        let p1 = [x[0] + s * x[2].cos() * dt, x[1] + s * x[2].sin() * dt];
        let (dx, dy) = (goal[0] - p1[0], goal[1] - p1[1]);
        let dist = dx.hypot(dy);
        let err = wrap_angle(dy.atan2(dx) - x[2]);
        let turn = (err / dt).clamp(-0.8 * self.omega_max, 0.8 * self.omega_max);
        u[1] = self.omega_max * (turn / self.omega_max).atanh();
        let speed = if steps_left > 1 && dist > 1e-9 {
            (dist / ((steps_left - 1) as f64 * dt)).min(0.8 * self.v_max) * err.cos().max(0.0)
        } else {
            0.0
        };
        let v_next = self.v_max * (speed / self.v_max).atanh();
        if p[0].abs() > 1e-12 {
            u[0] = (v_next - x[3]) / (p[0] * dt);
        }
    }
    fn position_indices(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }
    fn footprint(&self) -> Footprint {
        self.footprint
    }
    /// Closed forms; variables `(px, py, h, v, a, ω, k)`.
    fn step_derivatives(
        &self,
        x: &[f64],
        u: &[f64],
        p: &[f64],
        dt: f64,
        lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool {
        let (th, tw) = ((x[3] / self.v_max).tanh(), (u[1] / self.omega_max).tanh());
        // s(v) = v_max·tanh(v/v_max) and its first two derivatives; likewise for ω.
        let (s, s1) = (self.v_max * th, 1.0 - th * th);
        let s2 = -2.0 * th * s1 / self.v_max;
        let w2 = -2.0 * tw * (1.0 - tw * tw) / self.omega_max;
        let (sin, cos) = x[2].sin_cos();
        out.reset(4, 2, 1);
        out.set_jac(0, 0, 1.0);
        out.set_jac(1, 1, 1.0);
        out.set_jac(2, 2, 1.0);
        out.set_jac(3, 3, 1.0);
        out.set_jac(0, 2, -s * sin * dt);
        out.set_jac(0, 3, s1 * cos * dt);
        out.set_jac(1, 2, s * cos * dt);
        out.set_jac(1, 3, s1 * sin * dt);
        out.set_jac(2, 5, (1.0 - tw * tw) * dt);
        out.set_jac(3, 4, p[0] * dt);
        out.set_jac(3, 6, u[0] * dt);
        if let Some(l) = lam {
            out.add_hess(2, 2, -s * dt * (cos * l[0] + sin * l[1]));
            out.add_hess(2, 3, s1 * dt * (cos * l[1] - sin * l[0]));
            out.add_hess(3, 3, s2 * dt * (cos * l[0] + sin * l[1]));
            out.add_hess(5, 5, w2 * dt * l[2]);
            out.add_hess(4, 6, dt * l[3]);
        }
        true
    }
}

/// `a` wrapped into `(−π, π]`.
fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// Planar quadrotor, explicit Euler: state `(px, py, vx, vy, phi, omega)`, control `(f1, f2)`
/// rotor thrusts. `v̇ = (1/mass)(−sin φ, cos φ)(f1 + f2) − (0, g)`,
/// `ω̇ = (arm/J)(f1 − f2)`. Parameters `mass`, `inertia` (J), `gravity` (g) and `arm`, all
/// learnable-capable; the fields are the defaults of the last two (the footprint is drawn
/// with the default arm).
#[derive(Debug, Clone)]
pub struct PlanarQuadrotor {
    /// Default gravity (m/s²).
    pub gravity: f64,
    /// Default rotor arm length (m); also the footprint's half length.
    pub arm: f64,
}

impl Default for PlanarQuadrotor {
    fn default() -> Self {
        PlanarQuadrotor {
            gravity: 9.81,
            arm: 0.25,
        }
    }
}

/// Indices of the quadrotor's parameters in `p`.
const MASS: usize = 0;
const INERTIA: usize = 1;
const GRAVITY: usize = 2;
const ARM: usize = 3;

impl Model for PlanarQuadrotor {
    fn name(&self) -> &str {
        "planar_quadrotor"
    }
    fn state_names(&self) -> &[&'static str] {
        &["px", "py", "vx", "vy", "phi", "omega"]
    }
    fn control_names(&self) -> &[&'static str] {
        &["f1", "f2"]
    }
    fn param_names(&self) -> &[&'static str] {
        &["mass", "inertia", "gravity", "arm"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0, 0.1, self.gravity, self.arm]
    }
    fn step<D: Scalar>(&self, x: &[D], u: &[D], p: &[D], dt: f64, out: &mut [D]) {
        let thrust = (u[0] + u[1]) / p[MASS];
        let (sin, cos) = x[4].sin_cos();
        out[0] = x[0] + x[2] * dt;
        out[1] = x[1] + x[3] * dt;
        out[2] = x[2] - sin * thrust * dt;
        out[3] = x[3] + (cos * thrust - p[GRAVITY]) * dt;
        out[4] = x[4] + x[5] * dt;
        out[5] = x[5] + (u[0] - u[1]) * p[ARM] * dt / p[INERTIA];
    }
    fn kinematics<D: Scalar>(&self, x: &[D]) -> Kinematics<D> {
        Kinematics {
            pos: [x[0], x[1]],
            vel: [x[2], x[3]],
            speed: smooth_sqrt(x[2] * x[2] + x[3] * x[3], 1e-3),
        }
    }
    fn heading(&self, x: &[f64]) -> Option<f64> {
        Some(x[4])
    }
    /// Hover: both rotors at `m g / 2` (from the robot's own mass and gravity).
    fn cold_control(
        &self,
        _x: &[f64],
        p: &[f64],
        _goal: Option<[f64; 2]>,
        _steps_left: usize,
        _dt: f64,
        u: &mut [f64],
    ) {
        u.fill(0.5 * p[MASS] * p[GRAVITY]);
    }
    fn position_indices(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }
    fn velocity_indices(&self) -> Option<[usize; 2]> {
        Some([2, 3])
    }
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 2.0 * self.arm,
            width: 0.1,
        }
    }
    /// Closed forms; variables `(px, py, vx, vy, φ, ω, f1, f2, mass, J, g, arm)`.
    fn step_derivatives(
        &self,
        x: &[f64],
        u: &[f64],
        p: &[f64],
        dt: f64,
        lam: Option<&[f64]>,
        out: &mut StepDerivatives,
    ) -> bool {
        let (mass, inertia, arm) = (p[MASS], p[INERTIA], p[ARM]);
        let thrust = (u[0] + u[1]) / mass;
        let (sin, cos) = x[4].sin_cos();
        let c = arm * dt;
        out.reset(6, 2, 4);
        for k in 0..6 {
            out.set_jac(k, k, 1.0);
        }
        out.set_jac(0, 2, dt);
        out.set_jac(1, 3, dt);
        out.set_jac(4, 5, dt);
        out.set_jac(2, 4, -cos * thrust * dt);
        out.set_jac(3, 4, -sin * thrust * dt);
        for f in [6, 7] {
            out.set_jac(2, f, -sin * dt / mass);
            out.set_jac(3, f, cos * dt / mass);
        }
        out.set_jac(2, 8, sin * thrust * dt / mass);
        out.set_jac(3, 8, -cos * thrust * dt / mass);
        out.set_jac(5, 6, c / inertia);
        out.set_jac(5, 7, -c / inertia);
        out.set_jac(5, 9, -(u[0] - u[1]) * c / (inertia * inertia));
        out.set_jac(3, 10, -dt);
        out.set_jac(5, 11, (u[0] - u[1]) * dt / inertia);
        if let Some(l) = lam {
            // λ2·(−sin φ·T·dt) + λ3·(cos φ·T·dt) + λ5·(f1 − f2)·c/J, T = (f1 + f2)/mass.
            let (a, b) = (l[2] * dt, l[3] * dt);
            out.add_hess(4, 4, (a * sin - b * cos) * thrust);
            for f in [6, 7] {
                out.add_hess(4, f, -(a * cos + b * sin) / mass);
                out.add_hess(f, 8, (a * sin - b * cos) / (mass * mass));
            }
            out.add_hess(4, 8, (a * cos + b * sin) * thrust / mass);
            out.add_hess(6, 9, -l[5] * c / (inertia * inertia));
            out.add_hess(7, 9, l[5] * c / (inertia * inertia));
            out.add_hess(6, 11, l[5] * dt / inertia);
            out.add_hess(7, 11, -l[5] * dt / inertia);
        }
        true
    }
}
