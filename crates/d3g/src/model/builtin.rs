//! The models d3g ships. Formulas are in `docs/models.md`.

use super::{Footprint, Kinematics, Model};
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
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 0.2,
            width: 0.2,
        }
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
    fn position_indices(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }
    fn footprint(&self) -> Footprint {
        self.footprint
    }
}

/// Planar quadrotor, explicit Euler: state `(px, py, vx, vy, phi, omega)`, control `(f1, f2)`
/// rotor thrusts. `v̇ = (1/mass)(−sin φ, cos φ)(f1 + f2) − (0, g)`,
/// `ω̇ = (arm/J)(f1 − f2)`. Learnable `mass` and `inertia` (J).
#[derive(Debug, Clone)]
pub struct PlanarQuadrotor {
    /// Gravity (m/s²).
    pub gravity: f64,
    /// Rotor arm length (m).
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
        &["mass", "inertia"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0, 0.1]
    }
    fn step<D: Scalar>(&self, x: &[D], u: &[D], p: &[D], dt: f64, out: &mut [D]) {
        let thrust = (u[0] + u[1]) / p[0];
        let (sin, cos) = x[4].sin_cos();
        out[0] = x[0] + x[2] * dt;
        out[1] = x[1] + x[3] * dt;
        out[2] = x[2] - sin * thrust * dt;
        out[3] = x[3] + (cos * thrust - self.gravity) * dt;
        out[4] = x[4] + x[5] * dt;
        out[5] = x[5] + (u[0] - u[1]) * (self.arm * dt) / p[1];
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
    fn position_indices(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }
    fn footprint(&self) -> Footprint {
        Footprint {
            length: 2.0 * self.arm,
            width: 0.1,
        }
    }
}
