//! `gradient-play`: the paper's Algorithm 3. Each robot rolls its states out from its
//! controls, computes its co-states backward, and steps `u_i ← u_i − κ dH̄_i/du_i` using its
//! neighbours' last states (Jacobi). Stops when `max_i max_t |u_i^{τ+1} − u_i^τ| < ε_u`
//! (a max-consensus over the graph).

use super::share_states;
use super::{finish, require_at_least_one, require_positive, rollout};
use super::{ForwardSolver, ForwardWorkspace, Solution, SolverKind, Status};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, state, Order, RobotKkt, Scratch};
use crate::runtime::{for_each_agent, max_consensus, Execution, InProcess, Transport};
use crate::scalar::jacobian;

/// `gradient-play`'s settings.
#[derive(Debug, Clone, PartialEq)]
pub struct GradientPlaySettings {
    /// With `eps_u = None`: stop when the reduced gradient is at most `tol`.
    pub tol: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Step κ; `None` picks `1 / (1.2 ρ)` with ρ the power-iteration estimate of the
    /// largest curvature of the reduced game at the start.
    pub kappa: Option<f64>,
    /// The paper's stopping rule `max |u^{τ+1} − u^τ| < eps_u`; `None` uses `κ·tol`, i.e.
    /// stops when the reduced gradient is below `tol`.
    pub eps_u: Option<f64>,
    /// Declare divergence when the reduced gradient exceeds this.
    pub divergence: f64,
    /// How the agents run within a round.
    pub execution: Execution,
}

impl Default for GradientPlaySettings {
    fn default() -> Self {
        GradientPlaySettings {
            tol: 1e-9,
            max_iters: 200_000,
            kappa: None,
            eps_u: None,
            divergence: 1e12,
            execution: Execution::Sequential,
        }
    }
}

impl ForwardSolver for GradientPlaySettings {
    fn kind(&self) -> SolverKind {
        SolverKind::GradientPlay
    }

    fn validate(&self) -> Result<(), GameError> {
        require_positive(self.tol, "gradient-play tol")?;
        require_at_least_one(self.max_iters, "gradient-play max_iters")?;
        require_positive(self.divergence, "gradient-play divergence")?;
        if self.kappa.is_some_and(|k| !(k.is_finite() && k > 0.0)) {
            return Err(GameError::Invalid(
                "gradient-play kappa must be positive and finite".into(),
            ));
        }
        if let Some(e) = self.eps_u {
            require_positive(e, "gradient-play eps_u")?;
        }
        Ok(())
    }

    fn tol(&self) -> f64 {
        self.tol
    }

    fn max_iters(&self) -> usize {
        self.max_iters
    }

    fn run(
        &self,
        game: &Game,
        layout: &Layout,
        z: Vec<Vec<f64>>,
        _ws: &mut ForwardWorkspace,
    ) -> Solution {
        solve(game, layout, self, z)
    }
}

/// One robot's reduced-gradient computation with its buffers.
#[derive(Default)]
pub(crate) struct Agent {
    kkt: RobotKkt,
    scratch: Scratch,
}

impl Agent {
    /// Rolls robot i's states out from its controls, sets its co-states by the backward
    /// recursion, and returns `dH̄_i/du_i` (stacked over t), using neighbours' states in `z`.
    pub(crate) fn reduced_gradient(
        &mut self,
        game: &Game,
        layout: &Layout,
        i: usize,
        z: &mut [Vec<f64>],
    ) -> Vec<f64> {
        let (n, m, tt) = (layout.n[i], layout.m[i], game.horizon);
        rollout(game, layout, i, &mut z[i]);
        let l0 = layout.lambda(i, 1);
        z[i][l0..].iter_mut().for_each(|v| *v = 0.0);
        // With λ = 0 the x rows of K_i are ∂c/∂x and the u rows ∂c/∂u.
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::Residual,
            &mut self.scratch,
            &mut self.kkt,
        );
        let robot = &game.robots[i];
        // Dynamics parameters as constants of the Jacobian, converted once.
        let p: Vec<crate::scalar::Dual64> = robot
            .model_params
            .iter()
            .map(|&k| crate::scalar::Dual64::from(robot.params[k].value))
            .collect();
        let mut at = Vec::with_capacity(n + m);
        let (mut b1, mut b2) = (Vec::new(), Vec::new());
        let mut lam_next: Vec<f64> =
            self.kkt.residual[layout.x(i, tt)..layout.x(i, tt) + n].to_vec();
        let mut grad = vec![0.0; tt * m];
        for t in (0..tt).rev() {
            // λ^{t+1} is known: store it, then form the u-gradient and λ^t.
            let lo = layout.lambda(i, t + 1);
            z[i][lo..lo + n].copy_from_slice(&lam_next);
            at.clear();
            at.extend_from_slice(state(game, layout, i, &z[i], t));
            at.extend_from_slice(&z[i][layout.u(i, t)..layout.u(i, t) + m]);
            let (_, jac) = jacobian(&at, n, &mut b1, &mut b2, |v, o| {
                robot.model.step_dual(&v[..n], &v[n..n + m], &p, game.dt, o)
            });
            // column b of jac is ∂f/∂v_b; (f_vᵀ λ)_b = Σ_k jac[b n + k] λ_k
            let ft_lam = |b: usize| (0..n).map(|k| jac[b * n + k] * lam_next[k]).sum::<f64>();
            for k in 0..m {
                grad[t * m + k] = self.kkt.residual[layout.u(i, t) + k] + ft_lam(n + k);
            }
            if t >= 1 {
                let gx = &self.kkt.residual[layout.x(i, t)..layout.x(i, t) + n];
                lam_next = (0..n).map(|k| gx[k] + ft_lam(k)).collect();
            }
        }
        grad
    }
}

/// Stacked reduced gradients of all robots at the controls in `z` (states and co-states of
/// `z` are overwritten consistently).
fn all_gradients(
    game: &Game,
    layout: &Layout,
    agents: &mut [Agent],
    z: &mut [Vec<f64>],
) -> Vec<Vec<f64>> {
    // Roll everyone out first so each robot sees its neighbours' states of these controls.
    for i in 0..z.len() {
        rollout(game, layout, i, &mut z[i]);
    }
    (0..z.len())
        .map(|i| agents[i].reduced_gradient(game, layout, i, z))
        .collect()
}

fn set_controls(layout: &Layout, z: &mut [Vec<f64>], u: &[Vec<f64>]) {
    for (i, zi) in z.iter_mut().enumerate() {
        let u0 = layout.u(i, 0);
        zi[u0..u0 + u[i].len()].copy_from_slice(&u[i]);
    }
}

fn controls(layout: &Layout, z: &[Vec<f64>]) -> Vec<Vec<f64>> {
    z.iter()
        .enumerate()
        .map(|(i, zi)| zi[layout.u(i, 0)..layout.u(i, 0) + layout.horizon * layout.m[i]].to_vec())
        .collect()
}

/// Estimates a stable step for gradient play: `κ = 1 / (1.2 ρ)`, with ρ the spectral
/// radius of the pseudo-gradient's Jacobian at `z` from 30 power iterations on
/// central finite differences (step 1e-6).
pub fn estimate_kappa(game: &Game, z: &[Vec<f64>]) -> f64 {
    let layout = game.layout();
    let mut agents: Vec<Agent> = (0..z.len()).map(|_| Agent::default()).collect();
    let u0 = controls(&layout, z);
    let mut v: Vec<Vec<f64>> = u0
        .iter()
        .enumerate()
        .map(|(i, u)| {
            u.iter()
                .enumerate()
                .map(|(k, _)| 1.0 + 0.1 * ((i * 31 + k * 7) % 11) as f64)
                .collect()
        })
        .collect();
    let mut rho = 1.0;
    let mut work = z.to_vec();
    for _ in 0..30 {
        let norm = v.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm > 0.0 && norm.is_finite()) {
            break;
        }
        v.iter_mut().flatten().for_each(|x| *x /= norm);
        let h = 1e-6;
        let shifted = |sign: f64| -> Vec<Vec<f64>> {
            u0.iter()
                .zip(&v)
                .map(|(u, d)| u.iter().zip(d).map(|(a, b)| a + sign * h * b).collect())
                .collect()
        };
        set_controls(&layout, &mut work, &shifted(1.0));
        let gp = all_gradients(game, &layout, &mut agents, &mut work);
        set_controls(&layout, &mut work, &shifted(-1.0));
        let gm = all_gradients(game, &layout, &mut agents, &mut work);
        v = gp
            .iter()
            .zip(&gm)
            .map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y) / (2.0 * h)).collect())
            .collect();
        rho = v.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
    }
    1.0 / (1.2 * rho.max(1e-12))
}

/// Robot i's agent: its copy of the unknowns (own, and neighbours' states as received)
/// and its reduced-gradient buffers.
struct PlayAgent {
    z: Vec<Vec<f64>>,
    core: Agent,
}

pub(super) fn solve(
    game: &Game,
    layout: &Layout,
    s: &GradientPlaySettings,
    z: Vec<Vec<f64>>,
) -> Solution {
    let m = game.robots.len();
    let graph = &game.graph;
    // κ is a global set-up step (power iteration on the stacked game), reported as such.
    let kappa = s.kappa.unwrap_or_else(|| estimate_kappa(game, &z));
    let eps_u = s.eps_u.unwrap_or(kappa * s.tol);
    let mut transport = InProcess::new(graph);
    let mut agents: Vec<PlayAgent> = z
        .into_iter()
        .enumerate()
        .map(|(i, zi)| {
            let mut own = vec![Vec::new(); m];
            own[i] = zi;
            rollout(game, layout, i, &mut own[i]);
            PlayAgent {
                z: own,
                core: Agent::default(),
            }
        })
        .collect();
    let mut status = Status::MaxIterations;
    let mut iters = 0;
    if share_states(&mut transport, layout, graph, &mut agents, |a| &mut a.z).is_err() {
        status = Status::Diverged;
    }
    while status == Status::MaxIterations && iters < s.max_iters {
        // Jacobi: every robot steps against the neighbour states of the last round.
        let steps = for_each_agent(&mut agents, s.execution, |i, a| {
            let g = a.core.reduced_gradient(game, layout, i, &mut a.z);
            let u0 = layout.u(i, 0);
            let mut du_max: f64 = 0.0;
            for (k, gk) in g.iter().enumerate() {
                let du = kappa * gk;
                a.z[i][u0 + k] -= du;
                du_max = if du.is_finite() {
                    du_max.max(du.abs())
                } else {
                    f64::NAN
                };
            }
            rollout(game, layout, i, &mut a.z[i]);
            du_max
        });
        iters += 1;
        if share_states(&mut transport, layout, graph, &mut agents, |a| &mut a.z).is_err() {
            status = Status::Diverged;
            break;
        }
        // The paper's stopping rule max_i max_t |Δu_i| < ε_u, by max-consensus.
        let du_max = max_consensus(&mut transport, graph, &steps).unwrap_or(f64::NAN);
        if !du_max.is_finite() || du_max / kappa > s.divergence {
            status = Status::Diverged;
        } else if du_max < eps_u {
            status = Status::Converged;
        }
    }
    // Make the co-states consistent with the final controls before reporting.
    for_each_agent(&mut agents, s.execution, |i, a| {
        a.core.reduced_gradient(game, layout, i, &mut a.z);
    });
    let traffic = transport.traffic().clone();
    let z: Vec<Vec<f64>> = agents
        .into_iter()
        .enumerate()
        .map(|(i, mut a)| std::mem::take(&mut a.z[i]))
        .collect();
    finish(
        game,
        layout,
        SolverKind::GradientPlay,
        status,
        iters,
        traffic,
        z,
    )
}
