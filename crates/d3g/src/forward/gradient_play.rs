//! `gradient-play`: the paper's Algorithm 3. Each robot rolls its states out from its
//! controls, computes its co-states backward, and steps `u_i ← u_i − κ dH̄_i/du_i` using its
//! neighbours' last states (Jacobi). Stops when `max_i max_t |u_i^{τ+1} − u_i^τ| < ε_u`
//! (a max-consensus over the graph).

use super::{own_copy, require_at_least_one, require_positive, rollout};
use super::{share_states, share_states_with};
use super::{solve_in_process, ForwardSolver, ForwardWorkspace, RobotSolution, Solution};
use super::{SolverKind, Status};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, state, Order, RobotKkt, Scratch};
use crate::runtime::{Endpoint, Execution, Kind, NetError};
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

    fn agent(
        &self,
        game: &Game,
        layout: &Layout,
        zi: Vec<f64>,
        ep: &mut Endpoint,
    ) -> Option<Result<RobotSolution, NetError>> {
        Some(agent(game, layout, self, zi, ep))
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

/// Robot i's controls in its unknowns.
fn controls(layout: &Layout, i: usize) -> std::ops::Range<usize> {
    let u0 = layout.u(i, 0);
    u0..u0 + layout.horizon * layout.m[i]
}

/// `Σ_i ||v_i||²` over the team: every robot's own sum, gathered, added in robot order.
fn team_sum_of_squares(ep: &mut Endpoint, v: &[f64]) -> Result<f64, NetError> {
    let own = v.iter().map(|x| x * x).sum::<f64>();
    Ok(ep.gather(&[own])?.iter().flatten().sum())
}

/// Estimates a stable step for gradient play: `κ = 1 / (1.2 ρ)`, with ρ the spectral
/// radius of the pseudo-gradient's Jacobian at `z` from 30 power iterations on central
/// finite differences (step 1e-6). Runs the distributed estimate ([`kappa_agent`]) with
/// one agent per robot in this process.
pub fn estimate_kappa(game: &Game, z: &[Vec<f64>]) -> f64 {
    let layout = game.layout();
    let run = crate::runtime::run_in_process(&game.graph, Execution::Sequential, |i, ep| {
        kappa_agent(game, &layout, own_copy(z.len(), i, z[i].clone()), ep)
    });
    run.results
        .into_iter()
        .next()
        .and_then(Result::ok)
        .unwrap_or(f64::NAN)
}

/// Robot `ep.robot()`'s part of the κ estimate: a power iteration in which each robot
/// holds its block of the direction, perturbs its own controls, shares its states, and the
/// norms are team sums (a gather: the set-up's message cost, counted). `z` is the robot's
/// copy of the unknowns (its own entry filled).
pub fn kappa_agent(
    game: &Game,
    layout: &Layout,
    mut z: Vec<Vec<f64>>,
    ep: &mut Endpoint,
) -> Result<f64, NetError> {
    let i = ep.robot();
    let mut core = Agent::default();
    let range = controls(layout, i);
    let u0: Vec<f64> = z[i][range.clone()].to_vec();
    let mut v: Vec<f64> = (0..u0.len())
        .map(|k| 1.0 + 0.1 * ((i * 31 + k * 7) % 11) as f64)
        .collect();
    let mut rho = 1.0;
    let mut norm = team_sum_of_squares(ep, &v)?.sqrt();
    let h = 1e-6;
    for _ in 0..30 {
        if !(norm > 0.0 && norm.is_finite()) {
            break;
        }
        v.iter_mut().for_each(|x| *x /= norm);
        let mut gradient_at = |sign: f64, z: &mut Vec<Vec<f64>>| -> Result<Vec<f64>, NetError> {
            for (k, c) in range.clone().enumerate() {
                z[i][c] = u0[k] + sign * h * v[k];
            }
            // Everyone rolls out first, so each robot sees its neighbours' shifted states.
            rollout(game, layout, i, &mut z[i]);
            share_states(ep, layout, z)?;
            Ok(core.reduced_gradient(game, layout, i, z))
        };
        let gp = gradient_at(1.0, &mut z)?;
        let gm = gradient_at(-1.0, &mut z)?;
        v = gp
            .iter()
            .zip(&gm)
            .map(|(x, y)| (x - y) / (2.0 * h))
            .collect();
        rho = team_sum_of_squares(ep, &v)?.sqrt();
        norm = rho;
    }
    Ok(1.0 / (1.2 * rho.max(1e-12)))
}

/// `gradient-play` with one agent per robot in this process.
pub(super) fn solve(
    game: &Game,
    layout: &Layout,
    s: &GradientPlaySettings,
    z: Vec<Vec<f64>>,
) -> Solution {
    solve_in_process(
        game,
        layout,
        SolverKind::GradientPlay,
        s.execution,
        z,
        |_, zi, ep| agent(game, layout, s, zi, ep),
    )
}

/// Robot `ep.robot()`'s part of `gradient-play`. κ, when not given, is the distributed
/// power-iteration estimate at the start (a set-up step, its messages counted).
///
/// The stopping rule `max_i max_t |Δu_i| < ε_u` costs no messages of its own: the running
/// maxima of the last iterations ride on the states messages (see [`Pending`]); an
/// iteration is decided once its maximum has crossed the graph's diameter, and robots that
/// computed ahead go back to the decided iteration. The result is the one a max-consensus
/// after every iteration gives, bit for bit.
pub(super) fn agent(
    game: &Game,
    layout: &Layout,
    s: &GradientPlaySettings,
    zi: Vec<f64>,
    ep: &mut Endpoint,
) -> Result<RobotSolution, NetError> {
    let i = ep.robot();
    let mut z = own_copy(game.robots.len(), i, zi);
    let kappa = match s.kappa {
        Some(k) => k,
        None => kappa_agent(game, layout, z.clone(), ep)?,
    };
    let eps_u = s.eps_u.unwrap_or(kappa * s.tol);
    let decide = |du: f64| {
        if !du.is_finite() || du / kappa > s.divergence {
            Some(Status::Diverged)
        } else if du < eps_u {
            Some(Status::Converged)
        } else {
            None
        }
    };
    let mut core = Agent::default();
    rollout(game, layout, i, &mut z[i]);
    share_states(ep, layout, &mut z)?;
    let mut pending = Pending::new(ep.diameter());
    let mut stop: Option<(usize, Status, Vec<f64>)> = None;
    let mut iters = 0;
    while stop.is_none() && iters < s.max_iters {
        // Jacobi: every robot steps against the neighbour states of the last round.
        let g = core.reduced_gradient(game, layout, i, &mut z);
        let u0 = layout.u(i, 0);
        let mut du_max: f64 = 0.0;
        for (k, gk) in g.iter().enumerate() {
            let du = kappa * gk;
            z[i][u0 + k] -= du;
            du_max = if du.is_finite() {
                du_max.max(du.abs())
            } else {
                f64::NAN
            };
        }
        rollout(game, layout, i, &mut z[i]);
        iters += 1;
        pending.push(iters, du_max, z[i].clone());
        let theirs = share_states_with(ep, layout, &mut z, &pending.values())?;
        stop = pending.merge(&theirs, decide);
    }
    // At the iteration limit the last iterations are still undecided: their maxima travel
    // on alone (no states).
    while stop.is_none() && !pending.is_empty() {
        let theirs = ep.exchange(Kind::Max, &pending.values())?;
        stop = pending.merge(&theirs, decide);
    }
    let status = match stop {
        Some((p, st, zi)) => {
            // Everyone goes back to the decided iteration and shares its states once more.
            iters = p;
            z[i] = zi;
            share_states(ep, layout, &mut z)?;
            st
        }
        None => Status::MaxIterations,
    };
    // Make the co-states consistent with the final controls before reporting.
    core.reduced_gradient(game, layout, i, &mut z);
    Ok(RobotSolution {
        z: std::mem::take(&mut z[i]),
        status,
        iterations: iters,
        own_rows: None,
    })
}

/// The iterations whose team maximum of `|Δu|` is still travelling: per iteration the
/// running maximum so far, the hops it has made and the robot's unknowns after it.
struct Pending {
    diameter: usize,
    slots: std::collections::VecDeque<(usize, f64, usize, Vec<f64>)>,
}

impl Pending {
    fn new(diameter: usize) -> Self {
        Pending {
            diameter,
            slots: Default::default(),
        }
    }

    fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    fn push(&mut self, iteration: usize, own: f64, zi: Vec<f64>) {
        self.slots.push_back((iteration, own, 0, zi));
    }

    /// The running maxima, oldest iteration first (what goes on the next message).
    fn values(&self) -> Vec<f64> {
        self.slots.iter().map(|s| s.1).collect()
    }

    /// Folds the neighbours' maxima in (NaN wins), one hop more for every slot; decides
    /// the iterations whose maximum has crossed the diameter, oldest first, and returns
    /// the first that stops: its iteration, status and the robot's unknowns after it.
    fn merge(
        &mut self,
        theirs: &[Vec<f64>],
        decide: impl Fn(f64) -> Option<Status>,
    ) -> Option<(usize, Status, Vec<f64>)> {
        for (k, slot) in self.slots.iter_mut().enumerate() {
            for t in theirs {
                let v = t.get(k).copied().unwrap_or(f64::NAN);
                slot.1 = if v.is_nan() || slot.1.is_nan() {
                    f64::NAN
                } else {
                    slot.1.max(v)
                };
            }
            slot.2 += 1;
        }
        while self.slots.front().is_some_and(|s| s.2 >= self.diameter) {
            let (iteration, du, _, zi) = self.slots.pop_front().expect("checked");
            if let Some(st) = decide(du) {
                self.slots.clear();
                return Some((iteration, st, zi));
            }
        }
        None
    }
}
