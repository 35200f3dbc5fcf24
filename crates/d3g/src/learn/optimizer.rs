//! Update rules: an optimizer writes only its step. Each moves the learnable parameters of
//! [`Theta`], projected onto their bounds, and returns the largest relative change
//! `|Δθ| / max(1, |θ|)`; the loop, the evaluations and the stop rules belong to the
//! [driver](super::driver).

use super::record::Evaluation;
use super::theta::Theta;
use super::OptimizerKind;

/// One parameter update from an evaluation at the current parameters.
pub trait Optimizer {
    /// Updates `theta` in place from `eval` (evaluated at `theta`) with learning rate `lr`;
    /// returns the largest relative change.
    fn step(&mut self, theta: &mut Theta, eval: &Evaluation, lr: f64) -> f64;
}

impl OptimizerKind {
    /// A fresh optimizer of this kind for parameters shaped like `theta`.
    pub fn build(self, theta: &Theta) -> Box<dyn Optimizer> {
        match self {
            OptimizerKind::Gd => Box::new(GradientDescent),
            OptimizerKind::Adam => Box::new(Adam::new(theta)),
            OptimizerKind::GaussNewton => Box::new(LevenbergMarquardt::new(theta.robots())),
        }
    }
}

/// Projected gradient descent `θ ← Π(θ − η g)` (the paper's).
#[derive(Debug, Clone, Copy, Default)]
pub struct GradientDescent;

impl Optimizer for GradientDescent {
    fn step(&mut self, theta: &mut Theta, eval: &Evaluation, lr: f64) -> f64 {
        let mut change: f64 = 0.0;
        for c in 0..theta.columns().len() {
            let (i, k) = theta.columns()[c];
            let old = theta.values()[i][k];
            change = change.max(theta.update(i, k, old - lr * eval.grads[i][k]));
        }
        change
    }
}

/// Projected Adam (β1 = 0.9, β2 = 0.999, ε = 1e-8), per parameter.
#[derive(Debug, Clone)]
pub struct Adam {
    m1: Vec<Vec<f64>>,
    m2: Vec<Vec<f64>>,
    t: i32,
}

impl Adam {
    /// Zero moments for parameters shaped like `theta`.
    pub fn new(theta: &Theta) -> Self {
        Adam {
            m1: theta.zeros(),
            m2: theta.zeros(),
            t: 0,
        }
    }
}

impl Optimizer for Adam {
    fn step(&mut self, theta: &mut Theta, eval: &Evaluation, lr: f64) -> f64 {
        self.t += 1;
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        let mut change: f64 = 0.0;
        for c in 0..theta.columns().len() {
            let (i, k) = theta.columns()[c];
            let g = eval.grads[i][k];
            self.m1[i][k] = b1 * self.m1[i][k] + (1.0 - b1) * g;
            self.m2[i][k] = b2 * self.m2[i][k] + (1.0 - b2) * g * g;
            let mh = self.m1[i][k] / (1.0 - b1.powi(self.t));
            let vh = self.m2[i][k] / (1.0 - b2.powi(self.t));
            let old = theta.values()[i][k];
            change = change.max(theta.update(i, k, old - lr * (mh / (vh.sqrt() + eps))));
        }
        change
    }
}

/// Per-robot Levenberg–Marquardt on robot i's own loss L_i, from the Gauss–Newton matrix
/// of [`Evaluation::normal`] (D3G's local mode). State: damping μ_i and the last loss L_i,
/// adapted without rejecting steps (a robot whose loss rose damps harder next time), so
/// that every robot moves once per iteration like the gradient methods.
#[derive(Debug, Clone)]
pub struct LevenbergMarquardt {
    mu: Vec<f64>,
    last: Vec<f64>,
}

impl LevenbergMarquardt {
    /// Initial damping 1e-3 for each of `m` robots.
    pub fn new(m: usize) -> Self {
        LevenbergMarquardt {
            mu: vec![1e-3; m],
            last: vec![f64::INFINITY; m],
        }
    }

    /// Adapts robot i's damping to its loss `li` and returns it.
    fn damping(&mut self, i: usize, li: f64) -> f64 {
        if li > self.last[i] {
            self.mu[i] = (self.mu[i] * 10.0).min(1e6);
        } else {
            self.mu[i] = (self.mu[i] / 3.0).max(1e-9);
        }
        self.last[i] = li;
        self.mu[i]
    }
}

impl Optimizer for LevenbergMarquardt {
    /// `Δθ_i = −(2N_i + μ_i diag(2N_i))⁻¹ g_i` over robot i's learnable parameters, scaled
    /// so that no parameter changes by more than `lr·`[`Theta::step_scale`], then projected onto
    /// the bounds. Robots linked by tied parameters take one joint step over their
    /// unknowns (a tie is one unknown): the normal equations `Σ_i Pᵢᵀ(2N_i + μ_i
    /// diag(2N_i))Pᵢ Δu = −g` summed over the linked robots (`P_i` maps the unknowns to
    /// robot i's copies; `g` is the tied gradient, already summed over the copies).
    fn step(&mut self, theta: &mut Theta, e: &Evaluation, lr: f64) -> f64 {
        let mut change: f64 = 0.0;
        let mut done = vec![false; theta.robots()];
        for i in 0..theta.robots() {
            if done[i] || theta.learnable_indices(i).next().is_none() {
                continue;
            }
            let robots: Vec<usize> = theta
                .linked(i)
                .into_iter()
                .filter(|&j| theta.learnable_indices(j).next().is_some())
                .collect();
            robots.iter().for_each(|&j| done[j] = true);
            change = change.max(self.joint_step(theta, e, lr, &robots));
        }
        change
    }
}

/// The unknowns of a group of linked robots.
struct Unknowns {
    /// Every learnable copy `(robot, k, unknown)`, in robot order.
    copies: Vec<(usize, usize, usize)>,
    /// Each unknown's first copy `(robot, k)` (tied copies share one unknown).
    first: Vec<(usize, usize)>,
}

fn unknowns(theta: &Theta, robots: &[usize]) -> Unknowns {
    let mut copies = Vec::new();
    let mut first: Vec<(usize, usize)> = Vec::new();
    let mut of_tie: Vec<(usize, usize)> = Vec::new();
    for &j in robots {
        for k in theta.learnable_indices(j) {
            let u = match theta.tie_of(j, k) {
                Some(t) => match of_tie.iter().find(|&&(tt, _)| tt == t) {
                    Some(&(_, u)) => u,
                    None => {
                        of_tie.push((t, first.len()));
                        first.push((j, k));
                        first.len() - 1
                    }
                },
                None => {
                    first.push((j, k));
                    first.len() - 1
                }
            };
            copies.push((j, k, u));
        }
    }
    Unknowns { copies, first }
}

impl LevenbergMarquardt {
    /// One damped Gauss–Newton step of the linked `robots` (one robot without ties).
    fn joint_step(&mut self, theta: &mut Theta, e: &Evaluation, lr: f64, robots: &[usize]) -> f64 {
        let Unknowns { copies, first } = unknowns(theta, robots);
        let q = first.len();
        let mut h = nalgebra::DMatrix::<f64>::zeros(q, q);
        for &j in robots {
            let mu = self.damping(j, e.losses[j]);
            let rn = theta.len(j);
            let own: Vec<&(usize, usize, usize)> =
                copies.iter().filter(|&&(r, _, _)| r == j).collect();
            for &&(_, ka, ua) in &own {
                for &&(_, kb, ub) in &own {
                    let v = 2.0 * e.normal[j][ka * rn + kb];
                    h[(ua, ub)] += if ka == kb { v * (1.0 + mu) } else { v };
                }
            }
        }
        for u in 0..q {
            h[(u, u)] += 1e-12;
        }
        let g = nalgebra::DVector::from_fn(q, |u, _| -e.grads[first[u].0][first[u].1]);
        let step = match h.lu().solve(&g) {
            Some(s) if s.iter().all(|v| v.is_finite()) => s,
            _ => return 0.0,
        };
        let scale = first
            .iter()
            .zip(step.iter())
            .map(|(&(j, k), d)| {
                let cap = lr * theta.step_scale(j, k);
                if d.abs() > cap {
                    cap / d.abs()
                } else {
                    1.0
                }
            })
            .fold(1.0, f64::min);
        let mut change: f64 = 0.0;
        for &(j, k, u) in &copies {
            let old = theta.values()[j][k];
            change = change.max(theta.update(j, k, old + scale * step[u]));
        }
        change
    }
}
