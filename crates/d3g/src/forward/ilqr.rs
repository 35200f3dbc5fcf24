//! A robot's best response by iLQR: with its neighbours' trajectories fixed, robot i's
//! problem is an optimal control problem; iLQR (Gauss–Newton on the dynamics, Levenberg
//! regularisation of `Q_uu`, line search on the robot's own cost) decreases that cost at
//! every accepted step, so it makes progress where Newton on the KKT rows stalls (far from
//! the solution, saturations and barriers make those rows nearly singular).

use super::gradient_play::Agent as Costates;
use super::rollout;
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use nalgebra::{DMatrix, DVector};

/// Robot i's iLQR state: buffers and the regularisation μ (kept between calls).
pub(crate) struct LocalIlqr {
    kkt: RobotKkt,
    scratch: Scratch,
    costates: Costates,
    mu: f64,
}

impl LocalIlqr {
    /// The Levenberg–Marquardt regularisation it carries from one step to the next (what a
    /// solver that goes back to an earlier round must restore).
    pub(crate) fn regularisation(&self) -> f64 {
        self.mu
    }

    /// Restores a regularisation from [`regularisation`](Self::regularisation).
    pub(crate) fn set_regularisation(&mut self, mu: f64) {
        self.mu = mu;
    }

    pub(crate) fn new() -> Self {
        LocalIlqr {
            kkt: RobotKkt::default(),
            scratch: Scratch::default(),
            costates: Costates::default(),
            mu: 1e-6,
        }
    }

    /// Robot i's cost with its current controls (states rolled out) and neighbours fixed.
    fn cost(&mut self, game: &Game, layout: &Layout, i: usize, z: &mut [Vec<f64>]) -> f64 {
        rollout(game, layout, i, &mut z[i]);
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::Residual,
            &mut self.scratch,
            &mut self.kkt,
        );
        self.kkt.cost
    }

    /// One iLQR iteration on robot i (neighbours fixed in `z`), then co-states consistent
    /// with the new controls. Returns whether the cost decreased.
    pub(crate) fn step(
        &mut self,
        game: &Game,
        layout: &Layout,
        i: usize,
        z: &mut [Vec<f64>],
    ) -> bool {
        let (n, m, tt) = (layout.n[i], layout.m[i], game.horizon);
        let j0 = self.cost(game, layout, i, z);
        // Derivatives at the rolled-out trajectory with λ = 0: the x and u rows are the cost
        // gradients, the u/x blocks of A_ii the cost Hessians (Gauss–Newton: no λᵀ∇²f), and
        // the λ rows hold f_x, f_u.
        let l0 = layout.lambda(i, 1);
        let saved_lambda = z[i][l0..].to_vec();
        z[i][l0..].iter_mut().for_each(|v| *v = 0.0);
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::GaussNewton,
            &mut self.scratch,
            &mut self.kkt,
        );
        let blocks = Blocks::from_kkt(&self.kkt, layout, i);
        let grad = self.kkt.residual.clone();
        let base = z[i].clone();
        let mut improved = false;
        for _attempt in 0..8 {
            let Some((k, kk)) = backward_pass(&blocks, &grad, layout, i, self.mu) else {
                self.mu = (self.mu * 10.0).max(1e-6);
                continue;
            };
            let mut alpha = 1.0;
            for _ in 0..12 {
                // Forward pass with feedback.
                let mut x = game.robots[i].x0.clone();
                for t in 0..tt {
                    let xt_old: Vec<f64> = if t == 0 {
                        x.clone()
                    } else {
                        base[layout.x(i, t)..layout.x(i, t) + n].to_vec()
                    };
                    let dx = DVector::from_iterator(n, x.iter().zip(&xt_old).map(|(a, b)| a - b));
                    let du = &k[t] * alpha + &kk[t] * dx;
                    let u0 = layout.u(i, t);
                    for c in 0..m {
                        z[i][u0 + c] = base[u0 + c] + du[c];
                    }
                    {
                        let xo = layout.x(i, t + 1);
                        let r = &game.robots[i];
                        let p: Vec<f64> =
                            r.model_params.iter().map(|&q| r.params[q].value).collect();
                        let mut next = vec![0.0; n];
                        r.model
                            .step_f64(&x, &z[i][u0..u0 + m], &p, game.dt, &mut next);
                        z[i][xo..xo + n].copy_from_slice(&next);
                        x = next;
                    }
                }
                let j = self.cost(game, layout, i, z);
                if j.is_finite() && j < j0 - 1e-12 * j0.abs() {
                    improved = true;
                    break;
                }
                alpha *= 0.5;
            }
            if improved {
                self.mu = (self.mu / 10.0).max(1e-9);
                break;
            }
            z[i].copy_from_slice(&base);
            self.mu = (self.mu * 10.0).max(1e-6);
        }
        if !improved {
            z[i][l0..].copy_from_slice(&saved_lambda);
            return false;
        }
        // Co-states by the backward recursion for the accepted controls.
        let _ = self.costates.reduced_gradient(game, layout, i, z);
        true
    }
}

/// Per-step dense blocks of robot i's cost Hessian and dynamics Jacobians.
struct Blocks {
    lxx: Vec<DMatrix<f64>>, // t = 0..=T (t = 0 unused)
    luu: Vec<DMatrix<f64>>, // t = 0..T-1
    lux: Vec<DMatrix<f64>>, // t = 0..T-1 (t = 0 unused)
    fx: Vec<DMatrix<f64>>,  // t = 0..T-1 (t = 0 unused)
    fu: Vec<DMatrix<f64>>,  // t = 0..T-1
}

#[derive(Clone, Copy)]
enum Slot {
    X(usize, usize),
    U(usize, usize),
    L(usize, usize),
}

fn slot(layout: &Layout, i: usize, r: usize) -> Slot {
    let (n, m, tt) = (layout.n[i], layout.m[i], layout.horizon);
    if r < tt * n {
        Slot::X(r / n + 1, r % n)
    } else if r < tt * (n + m) {
        let q = r - tt * n;
        Slot::U(q / m, q % m)
    } else {
        let q = r - tt * (n + m);
        Slot::L(q / n + 1, q % n)
    }
}

impl Blocks {
    fn from_kkt(kkt: &RobotKkt, layout: &Layout, i: usize) -> Self {
        let (n, m, tt) = (layout.n[i], layout.m[i], layout.horizon);
        let mut b = Blocks {
            lxx: vec![DMatrix::zeros(n, n); tt + 1],
            luu: vec![DMatrix::zeros(m, m); tt],
            lux: vec![DMatrix::zeros(m, n); tt],
            fx: vec![DMatrix::zeros(n, n); tt],
            fu: vec![DMatrix::zeros(n, m); tt],
        };
        let a = &kkt.a_own;
        for k in 0..a.len() {
            let v = a.vals[k];
            if v == 0.0 {
                continue;
            }
            match (
                slot(layout, i, a.rows[k] as usize),
                slot(layout, i, a.cols[k] as usize),
            ) {
                (Slot::X(t, p), Slot::X(s, q)) if t == s => b.lxx[t][(p, q)] += v,
                (Slot::U(t, p), Slot::U(s, q)) if t == s => b.luu[t][(p, q)] += v,
                (Slot::U(t, p), Slot::X(s, q)) if t == s => b.lux[t][(p, q)] += v,
                // Row λ^{t+1}: f_x(t) in the x^t columns, f_u(t) in the u^t columns.
                (Slot::L(s, p), Slot::X(t, q)) if s == t + 1 => b.fx[t][(p, q)] += v,
                (Slot::L(s, p), Slot::U(t, q)) if s == t + 1 => b.fu[t][(p, q)] += v,
                _ => {}
            }
        }
        b
    }
}

/// Feed-forward and feedback gains `(k_t, K_t)` per step.
type Gains = (Vec<DVector<f64>>, Vec<DMatrix<f64>>);

/// Gains `(k_t, K_t)`, or `None` if some `Q_uu + μI` is not positive definite.
fn backward_pass(b: &Blocks, grad: &[f64], layout: &Layout, i: usize, mu: f64) -> Option<Gains> {
    let (n, m, tt) = (layout.n[i], layout.m[i], layout.horizon);
    let gx = |t: usize| DVector::from_column_slice(&grad[layout.x(i, t)..layout.x(i, t) + n]);
    let gu = |t: usize| DVector::from_column_slice(&grad[layout.u(i, t)..layout.u(i, t) + m]);
    let mut vx = gx(tt);
    let mut vxx = b.lxx[tt].clone();
    let mut ks = vec![DVector::zeros(m); tt];
    let mut kks = vec![DMatrix::zeros(m, n); tt];
    for t in (0..tt).rev() {
        // At t = 0 the state is data: f_x and the x-parts are irrelevant (zero blocks).
        let fx = &b.fx[t];
        let fu = &b.fu[t];
        let qu = gu(t) + fu.transpose() * &vx;
        let quu = &b.luu[t] + fu.transpose() * &vxx * fu + DMatrix::identity(m, m) * mu;
        let qux = &b.lux[t] + fu.transpose() * &vxx * fx;
        let chol = quu.clone().cholesky()?;
        let k = -chol.solve(&qu);
        let kk = -chol.solve(&qux);
        if t >= 1 {
            let qx = gx(t) + fx.transpose() * &vx;
            let qxx = &b.lxx[t] + fx.transpose() * &vxx * fx;
            vx = &qx + kk.transpose() * &quu * &k + kk.transpose() * &qu + qux.transpose() * &k;
            let v =
                &qxx + kk.transpose() * &quu * &kk + kk.transpose() * &qux + qux.transpose() * &kk;
            vxx = (&v + v.transpose()) * 0.5;
        }
        ks[t] = k;
        kks[t] = kk;
    }
    Some((ks, kks))
}
