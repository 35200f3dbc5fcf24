//! `best-response`: each robot takes Newton steps on its own KKT rows with its neighbours'
//! trajectories fixed (Jacobi rounds), then sends its new states to its neighbours. The
//! global stopping rule `max_i ||K_i||∞ ≤ tol` is a max-consensus over the graph.

use super::newton::MAX_BACKTRACKS;
use super::{finish, ForwardSettings, Solution, SolverKind, Status};
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use crate::linalg::SparseLu;
use crate::runtime::Traffic;

/// One robot's agent state: its factorisation (pattern analysed once) and buffers.
pub(crate) struct LocalNewton {
    lu: Option<SparseLu>,
    kkt: RobotKkt,
    trial: RobotKkt,
    scratch: Scratch,
    vals: Vec<f64>,
}

impl LocalNewton {
    pub(crate) fn new() -> Self {
        LocalNewton {
            lu: None,
            kkt: RobotKkt::default(),
            trial: RobotKkt::default(),
            scratch: Scratch::default(),
            vals: Vec::new(),
        }
    }

    /// `||K_i||∞` at `z` with robot i's own unknowns as in `z[i]`.
    pub(crate) fn residual(
        &mut self,
        game: &Game,
        layout: &Layout,
        i: usize,
        z: &[Vec<f64>],
    ) -> f64 {
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::Residual,
            &mut self.scratch,
            &mut self.kkt,
        );
        inf_norm(&self.kkt.residual)
    }

    /// One damped Newton step on robot i's rows, neighbours fixed. Updates `z[i]` in place.
    /// Returns `Err(status)` on a singular block or a failed line search.
    pub(crate) fn step(
        &mut self,
        game: &Game,
        layout: &Layout,
        i: usize,
        z: &mut [Vec<f64>],
    ) -> Result<(), Status> {
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::Full,
            &mut self.scratch,
            &mut self.kkt,
        );
        let size = layout.size(i);
        if self.lu.is_none() {
            let rows: Vec<usize> = self.kkt.a_own.rows.iter().map(|&r| r as usize).collect();
            let cols: Vec<usize> = self.kkt.a_own.cols.iter().map(|&c| c as usize).collect();
            self.lu = Some(SparseLu::new(size, &rows, &cols).map_err(|_| Status::Singular)?);
        }
        let lu = self.lu.as_mut().expect("analysed above");
        self.vals.clear();
        self.vals.extend_from_slice(&self.kkt.a_own.vals);
        let mut dz: Vec<f64> = self.kkt.residual.iter().map(|k| -k).collect();
        lu.factor(&self.vals).map_err(|_| Status::Singular)?;
        lu.solve_in_place(&mut dz).map_err(|_| Status::Singular)?;
        let merit0: f64 = self.kkt.residual.iter().map(|k| k * k).sum();
        let base = z[i].clone();
        let mut alpha = 1.0;
        for _ in 0..MAX_BACKTRACKS {
            for (k, v) in z[i].iter_mut().enumerate() {
                *v = base[k] + alpha * dz[k];
            }
            evaluate_robot(
                game,
                layout,
                i,
                z,
                Order::Residual,
                &mut self.scratch,
                &mut self.trial,
            );
            let merit: f64 = self.trial.residual.iter().map(|k| k * k).sum();
            if merit.is_finite() && merit <= (1.0 - 1e-4 * alpha) * merit0 {
                return Ok(());
            }
            alpha *= 0.5;
        }
        z[i].copy_from_slice(&base);
        if merit0 == 0.0 {
            Ok(())
        } else {
            Err(Status::Stalled)
        }
    }
}

pub(crate) fn inf_norm(v: &[f64]) -> f64 {
    v.iter()
        .try_fold(0.0f64, |m, x| {
            if x.is_finite() {
                Some(m.max(x.abs()))
            } else {
                None
            }
        })
        .unwrap_or(f64::NAN)
}

pub(super) fn solve(
    game: &Game,
    layout: &Layout,
    s: &ForwardSettings,
    mut z: Vec<Vec<f64>>,
) -> Solution {
    let m = game.robots.len();
    let diameter = game.graph.diameter();
    let mut agents: Vec<LocalNewton> = (0..m).map(|_| LocalNewton::new()).collect();
    let mut traffic = Traffic::default();
    let mut status = Status::MaxIterations;
    let mut rounds = 0;
    loop {
        // Every robot evaluates its own rows with its neighbours' latest states, then the
        // network agrees on the largest residual.
        let mut worst: f64 = 0.0;
        for (i, a) in agents.iter_mut().enumerate() {
            let r = a.residual(game, layout, i, &z);
            worst = if r.is_finite() {
                worst.max(r)
            } else {
                f64::NAN
            };
        }
        traffic.max_consensus(&game.graph, diameter);
        if !worst.is_finite() || worst > s.divergence {
            status = Status::Diverged;
            break;
        }
        if worst <= s.tol {
            status = Status::Converged;
            break;
        }
        if rounds == s.max_iters {
            break;
        }
        rounds += 1;
        // Jacobi: every robot responds to the same neighbour states.
        let mut next: Vec<Vec<f64>> = Vec::with_capacity(m);
        let mut failed = None;
        for (i, a) in agents.iter_mut().enumerate() {
            let previous = z[i].clone();
            for _ in 0..s.inner_iters {
                if let Err(st) = a.step(game, layout, i, &mut z) {
                    failed = Some(st);
                }
            }
            next.push(std::mem::replace(&mut z[i], previous));
        }
        z = next;
        traffic.exchange(&game.graph, |i| game.horizon * layout.n[i]);
        if let Some(st) = failed {
            // A robot could not improve its own rows: report instead of looping.
            if st == Status::Singular {
                status = st;
                break;
            }
        }
    }
    finish(
        game,
        layout,
        SolverKind::BestResponse,
        status,
        rounds,
        traffic,
        z,
    )
}
