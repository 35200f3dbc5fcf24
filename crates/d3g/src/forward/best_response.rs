//! `best-response`: each robot takes Newton steps on its own KKT rows with its neighbours'
//! trajectories fixed (Jacobi rounds), then sends its new states to its neighbours. The
//! global stopping rule `max_i ||K_i||∞ ≤ tol` is a max-consensus over the graph.

use super::ilqr::LocalIlqr;
use super::newton::MAX_BACKTRACKS;
use super::share_states;
use super::{finish, require_at_least_one, require_positive};
use super::{ForwardSolver, ForwardWorkspace, Solution, SolverKind, Status, Sweep};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use crate::linalg::SparseLu;
use crate::runtime::{for_each_agent, max_consensus, Execution, InProcess, Transport};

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
            Order::Jacobian,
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

/// One robot's agent: its own unknowns, its copies of its neighbours' states (received in
/// messages; other robots' entries stay empty) and its local Newton solver.
struct Agent {
    z: Vec<Vec<f64>>,
    newton: LocalNewton,
    ilqr: LocalIlqr,
    residual: f64,
    previous: Vec<f64>,
}

/// `best-response`'s settings.
#[derive(Debug, Clone, PartialEq)]
pub struct BestResponseSettings {
    /// Stop when the largest own-row residual `max_i ||K_i||∞ ≤ tol`.
    pub tol: f64,
    /// Round limit.
    pub max_iters: usize,
    /// Steps (iLQR far from the solution, Newton near it) per robot per round.
    pub inner_iters: usize,
    /// Declare divergence when the largest own-row residual exceeds this.
    pub divergence: f64,
    /// How the agents run within a round.
    pub execution: Execution,
    /// Who responds when within a round.
    pub sweep: Sweep,
}

impl Default for BestResponseSettings {
    fn default() -> Self {
        BestResponseSettings {
            tol: 1e-9,
            max_iters: 2000,
            inner_iters: 1,
            divergence: 1e12,
            execution: Execution::Sequential,
            sweep: Sweep::Jacobi,
        }
    }
}

impl ForwardSolver for BestResponseSettings {
    fn kind(&self) -> SolverKind {
        SolverKind::BestResponse
    }

    fn validate(&self) -> Result<(), GameError> {
        require_positive(self.tol, "best-response tol")?;
        require_at_least_one(self.max_iters, "best-response max_iters")?;
        require_at_least_one(self.inner_iters, "best-response inner_iters")?;
        require_positive(self.divergence, "best-response divergence")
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

/// Every robot's `||K_i||∞` with its neighbours' latest states (also kept in the agent).
fn own_residuals(
    game: &Game,
    layout: &Layout,
    s: &BestResponseSettings,
    agents: &mut [Agent],
) -> Vec<f64> {
    for_each_agent(agents, s.execution, |i, a| {
        a.residual = a.newton.residual(game, layout, i, &a.z);
        a.residual
    })
}

/// Below this own-row residual a robot takes Newton steps on its KKT rows (quadratic
/// convergence); above it, iLQR steps on its own cost (robust far from the solution).
const NEWTON_ZONE: f64 = 1e-2;

/// What every round reads: the game, its layout, the settings and the response phases.
struct Rounds<'a> {
    game: &'a Game,
    layout: &'a Layout,
    s: &'a BestResponseSettings,
    phases: Vec<Vec<usize>>,
}

pub(super) fn solve(
    game: &Game,
    layout: &Layout,
    s: &BestResponseSettings,
    z: Vec<Vec<f64>>,
) -> Solution {
    let m = game.robots.len();
    let graph = &game.graph;
    let mut transport = InProcess::new(graph);
    let mut agents: Vec<Agent> = z
        .into_iter()
        .enumerate()
        .map(|(i, zi)| {
            let mut own = vec![Vec::new(); m];
            own[i] = zi;
            Agent {
                z: own,
                newton: LocalNewton::new(),
                ilqr: LocalIlqr::new(),
                residual: f64::INFINITY,
                previous: Vec::new(),
            }
        })
        .collect();
    let r = Rounds {
        game,
        layout,
        s,
        phases: match s.sweep {
            Sweep::Jacobi => vec![(0..m).collect()],
            Sweep::Colored => graph_colouring(graph, m),
        },
    };
    let mut status = Status::MaxIterations;
    let mut rounds = 0;
    let ok = share_states(&mut transport, layout, graph, &mut agents, |a| &mut a.z).is_ok();
    let mut residuals = if ok {
        own_residuals(game, layout, s, &mut agents)
    } else {
        vec![f64::NAN]
    };
    loop {
        // The network agrees on the largest own-row residual by max-consensus.
        let worst = max_consensus(&mut transport, graph, &residuals).unwrap_or(f64::NAN);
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
        if let Err(st) = r.round(&mut agents, &mut transport, &mut residuals) {
            status = st;
            break;
        }
    }
    let traffic = transport.traffic().clone();
    let z: Vec<Vec<f64>> = agents
        .into_iter()
        .enumerate()
        .map(|(i, mut a)| std::mem::take(&mut a.z[i]))
        .collect();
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

impl Rounds<'_> {
    /// One round: phase by phase, the phase's robots respond and everyone shares states;
    /// leaves the own-row residuals in `residuals`. `Err` stops with that status.
    fn round(
        &self,
        agents: &mut [Agent],
        transport: &mut InProcess,
        residuals: &mut Vec<f64>,
    ) -> Result<(), Status> {
        let (game, layout, s) = (self.game, self.layout, self.s);
        for phase in &self.phases {
            // Robots of this phase respond to their neighbours' latest states; the others
            // keep theirs (Jacobi: one phase with every robot).
            let failures = for_each_agent(agents, s.execution, |i, a| {
                a.previous.clone_from(&a.z[i]);
                if !phase.contains(&i) {
                    return None;
                }
                respond(game, layout, s, i, a)
            });
            if failures.contains(&Some(Status::Singular)) {
                // A robot's own block is singular: report instead of looping.
                return Err(Status::Singular);
            }
            *residuals = self.share_damped(agents, transport)?;
        }
        Ok(())
    }

    /// Shares the new states. Simultaneous responses can collide (a barrier becomes
    /// infinite for some robot); then every robot moves only halfway back towards its
    /// previous trajectory, agreed by max-consensus, up to 20 times. Returns the own-row
    /// residuals.
    fn share_damped(
        &self,
        agents: &mut [Agent],
        transport: &mut InProcess,
    ) -> Result<Vec<f64>, Status> {
        let (game, layout, s) = (self.game, self.layout, self.s);
        let graph = &game.graph;
        let mut shared = share_states(transport, layout, graph, agents, |a| &mut a.z);
        let mut residuals = own_residuals(game, layout, s, agents);
        for _ in 0..20 {
            let any_bad = residuals
                .iter()
                .map(|r| if r.is_finite() { 0.0 } else { 1.0 })
                .collect::<Vec<f64>>();
            if shared.is_err() || max_consensus(transport, graph, &any_bad).unwrap_or(1.0) == 0.0 {
                break;
            }
            for_each_agent(agents, s.execution, |i, a| {
                let prev = std::mem::take(&mut a.previous);
                for (v, p) in a.z[i].iter_mut().zip(&prev) {
                    *v = 0.5 * (*v + p);
                }
                a.previous = prev;
            });
            shared = share_states(transport, layout, graph, agents, |a| &mut a.z);
            residuals = own_residuals(game, layout, s, agents);
        }
        shared.map(|()| residuals)
    }
}

/// Robot i's response: `inner_iters` steps, iLQR far from the solution (or when Newton
/// fails), Newton near it; a non-finite result is undone. Returns the failure, if any.
fn respond(
    game: &Game,
    layout: &Layout,
    s: &BestResponseSettings,
    i: usize,
    a: &mut Agent,
) -> Option<Status> {
    let failure = (0..s.inner_iters).find_map(|_| {
        if a.residual > NEWTON_ZONE && a.ilqr.step(game, layout, i, &mut a.z) {
            return None;
        }
        match a.newton.step(game, layout, i, &mut a.z) {
            Err(_) if a.ilqr.step(game, layout, i, &mut a.z) => None,
            other => other.err(),
        }
    });
    if a.z[i].iter().any(|v| !v.is_finite()) {
        a.z[i].clone_from(&a.previous);
    }
    failure
}

/// Greedy colouring in index order: robots of one colour are pairwise non-adjacent, so
/// they may respond at the same time without reading each other's new states.
fn graph_colouring(graph: &crate::graph::Graph, m: usize) -> Vec<Vec<usize>> {
    let mut colour = vec![usize::MAX; m];
    let mut classes: Vec<Vec<usize>> = Vec::new();
    for i in 0..m {
        let used: Vec<usize> = graph.neighbours(i).iter().map(|&j| colour[j]).collect();
        let c = (0..).find(|c| !used.contains(c)).unwrap_or(0);
        colour[i] = c;
        if c == classes.len() {
            classes.push(Vec::new());
        }
        classes[c].push(i);
    }
    classes
}
