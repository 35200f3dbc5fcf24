//! `network-flow`: the paper's Algorithm 2 (distributed network flow for `Σ_i Ψ_i Y_i = R`).
//!
//! Robot i holds `Y_i` (its block of the unknowns), `Z_i` (a copy-sized state of the whole
//! system: its memory is the size of everything) and `Ψ_i`, the i-th column block of `B`
//! (its own `B_ii` and the `B_ℓi` of its neighbours ℓ, received once). Per round:
//!
//! ```text
//! v_i = Ψ_i Y_i + Ĉ_i − Σ_{ℓ∈N_i} (Z_i − Z_ℓ)      (Ĉ_i = −R at robot i's rows; sign repaired)
//! Y_i ← Y_i − δ Ψ_iᵀ v_i,   Z_i ← Z_i + δ v_i
//! ```
//!
//! Step: the iteration is `w ← (I − δG)w + const` with `G = [[PᵀP, −PᵀL̃], [−P, L̃]] = QR`,
//! `Q = [Pᵀ; −I]`, `R = [P, −L̃]`, `P = blkdiag(Ψ_i)`, `L̃ = L ⊗ I` (L the graph Laplacian).
//! The non-zero eigenvalues of G are those of `RQ = PPᵀ + L̃`, real and at most
//! `max_i ||Ψ_i||² + λ_max(L) ≤ max_i ||Ψ_i||₁||Ψ_i||∞ + 2 d_max`. We take δ as the inverse of that
//! bound (both maxima by max-consensus), so that `δλ ≤ 1` for every eigenvalue.

use super::blocks::{Block, RowSystem};
use super::{BackwardSettings, BackwardWorkspace, LinearOutcome, LinearProblem, LinearSolver};
use crate::forward::Status;
use crate::game::Game;
use crate::graph::Graph;
use crate::runtime::legacy::{max_consensus, InProcess, Message, Transport, TransportError};
use crate::runtime::{for_each_agent, Traffic};

/// The `network-flow` solver; `preconditioned` first scales each robot's rows by `A_ii⁻¹`
/// (`network-flow`), otherwise runs on the plain rows (`network-flow-plain`).
pub(super) struct NetworkFlow {
    pub(super) preconditioned: bool,
}

impl LinearSolver for NetworkFlow {
    fn solve(
        &self,
        p: &LinearProblem,
        ws: &mut BackwardWorkspace,
        traffic: &mut Traffic,
    ) -> LinearOutcome {
        let mut sys = p.system.clone();
        if self.preconditioned
            && !(ws.diag.factor(p.kkt, p.layout).is_ok()
                && sys.precondition(&ws.diag, p.side).is_ok())
        {
            return LinearOutcome::stopped(p.system, Status::Singular);
        }
        let run = iterate(p.game, &sys, p.settings, traffic);
        LinearOutcome {
            x: run.y,
            status: run.status,
            rounds: run.rounds,
            contraction: None,
            delta: Some(run.delta),
        }
    }
}

/// How the iteration ended: the blocks `Y_i`, status, rounds and the step δ used.
struct FlowRun {
    y: Vec<Vec<f64>>,
    status: Status,
    rounds: usize,
    delta: f64,
}

/// What every robot's update reads: the system, its column blocks `Ψ_i`, the offsets of the
/// blocks in the stacked unknowns, the graph and the step.
struct Flow<'a> {
    sys: &'a RowSystem,
    psi: Vec<Vec<(usize, &'a Block)>>,
    offsets: Vec<usize>,
    total: usize,
    graph: &'a Graph,
    delta: f64,
}

/// Network-flow rounds until a stopping rule holds or the rounds run out.
fn iterate(game: &Game, sys: &RowSystem, s: &BackwardSettings, traffic: &mut Traffic) -> FlowRun {
    let m = sys.sizes.len();
    let graph = &game.graph;
    let offsets: Vec<usize> = sys
        .sizes
        .iter()
        .scan(0, |acc, &n| {
            let o = *acc;
            *acc += n;
            Some(o)
        })
        .collect();
    let total: usize = sys.sizes.iter().sum();
    let psi = psi_columns(sys, graph, traffic);
    let delta = s
        .delta
        .unwrap_or_else(|| default_step(&psi, graph, traffic));
    let flow = Flow {
        sys,
        psi,
        offsets,
        total,
        graph,
        delta,
    };
    let mut transport = InProcess::new(graph);
    // The paper initialises Y, Z randomly; zero is a valid (deterministic) choice.
    let mut agents: Vec<FlowAgent> = (0..m)
        .map(|i| {
            let mut z = vec![Vec::new(); m];
            let mut y = vec![Vec::new(); m];
            z[i] = vec![0.0; total * sys.c];
            y[i] = vec![0.0; sys.sizes[i] * sys.c];
            for &l in graph.neighbours(i) {
                z[l] = vec![0.0; total * sys.c];
                y[l] = vec![0.0; sys.sizes[l] * sys.c];
            }
            FlowAgent { z, y }
        })
        .collect();
    let mut status = Status::MaxIterations;
    let mut rounds = 0;
    while rounds < s.max_rounds {
        rounds += 1;
        if let Some(st) = flow.round(rounds, &mut agents, &mut transport, s) {
            status = st;
            break;
        }
    }
    traffic.add(transport.traffic());
    let y = agents
        .into_iter()
        .enumerate()
        .map(|(i, mut a)| std::mem::take(&mut a.y[i]))
        .collect();
    FlowRun {
        y,
        status,
        rounds,
        delta,
    }
}

/// Ψ_i: column block i, entries (row robot ℓ, B_ℓi). Robot i receives B_ℓi from ℓ ∈ N_i.
fn psi_columns<'a>(
    sys: &'a RowSystem,
    graph: &Graph,
    traffic: &mut Traffic,
) -> Vec<Vec<(usize, &'a Block)>> {
    (0..sys.sizes.len())
        .map(|i| {
            let mut col = vec![(i, &sys.diag[i])];
            for &l in graph.neighbours(i) {
                let b = sys.off[l]
                    .iter()
                    .find(|(j, _)| *j == i)
                    .map(|(_, b)| b)
                    .expect("undirected graph");
                traffic.messages += 1;
                traffic.bytes += b.bytes();
                col.push((l, b));
            }
            col
        })
        .collect()
}

/// The step `δ = 1 / (max_i ||Ψ_i||₁||Ψ_i||∞ + 2 d_max)`: each robot bounds
/// `||Ψ_i||₂² ≤ ||Ψ_i||₁ ||Ψ_i||∞` locally; the network takes the max.
fn default_step(psi: &[Vec<(usize, &Block)>], graph: &Graph, traffic: &mut Traffic) -> f64 {
    let psi_norm = psi
        .iter()
        .map(|col| {
            let mut col_sums = vec![0.0; col[0].1.ncols()];
            let mut row_max: f64 = 0.0;
            for (_, b) in col {
                let (r, c) = b.abs_sums();
                row_max = r.iter().fold(row_max, |a, &v| a.max(v));
                col_sums.iter_mut().zip(&c).for_each(|(a, v)| *a += v);
            }
            row_max * col_sums.iter().fold(0.0f64, |a, &v| a.max(v))
        })
        .fold(0.0, f64::max);
    let dmax = (0..psi.len())
        .map(|i| graph.neighbours(i).len())
        .max()
        .unwrap_or(0) as f64;
    traffic.max_consensus(graph, graph.diameter());
    1.0 / (psi_norm + 2.0 * dmax)
}

impl Flow<'_> {
    /// One round: every robot updates, `Z` is shared, then the stopping rules. `Some` ends
    /// the iteration with that status.
    fn round(
        &self,
        rounds: usize,
        agents: &mut [FlowAgent],
        transport: &mut InProcess,
        s: &BackwardSettings,
    ) -> Option<Status> {
        let graph = self.graph;
        let changes = for_each_agent(agents, s.execution, |i, a| self.update(i, a));
        // Exchange Z_i with the neighbours (each message is the size of the whole system).
        if share(transport, graph, agents, "z", |a| &mut a.z).is_err() {
            return Some(Status::Diverged);
        }
        let dy_max = changes.iter().fold(0.0f64, |d, &v| {
            if v.is_nan() || d.is_nan() {
                f64::NAN
            } else {
                d.max(v)
            }
        });
        if !dy_max.is_finite() {
            return Some(Status::Diverged);
        }
        if let Some(eps) = s.eps_y {
            // The paper's rule: max_i |Y_i^{τ+1} − Y_i^τ| < ε_Y, by max-consensus.
            if max_consensus(transport, graph, &changes).unwrap_or(f64::NAN) < eps {
                return Some(Status::Converged);
            }
        }
        if rounds.is_multiple_of(s.check_every) {
            return self.check(agents, transport, s);
        }
        None
    }

    /// Robot i's update; returns `max |ΔY_i|` (NaN if not finite).
    fn update(&self, i: usize, a: &mut FlowAgent) -> f64 {
        let (sys, total, c) = (self.sys, self.total, self.sys.c);
        let ni = sys.sizes[i];
        // v_i = −Σ_ℓ (Z_i − Z_ℓ) + Ψ_i Y_i − R (R at i's rows: Ĉ_i = −R_i)
        let deg = self.graph.neighbours(i).len() as f64;
        let mut v: Vec<f64> = a.z[i].iter().map(|zi| -deg * zi).collect();
        for &l in self.graph.neighbours(i) {
            v.iter_mut().zip(&a.z[l]).for_each(|(vv, zl)| *vv += zl);
        }
        for &(l, b) in &self.psi[i] {
            let (o, n) = (self.offsets[l], sys.sizes[l]);
            let mut part = vec![0.0; n * c];
            b.mul_add(&a.y[i], c, &mut part, false);
            for col in 0..c {
                let dst = &mut v[col * total + o..col * total + o + n];
                dst.iter_mut()
                    .zip(&part[col * n..(col + 1) * n])
                    .for_each(|(d, p)| *d += p);
            }
        }
        let oi = self.offsets[i];
        for col in 0..c {
            let dst = &mut v[col * total + oi..col * total + oi + ni];
            dst.iter_mut()
                .zip(&sys.rhs[i][col * ni..(col + 1) * ni])
                .for_each(|(d, r)| *d -= r);
        }
        // Y_i ← Y_i − δ Ψ_iᵀ v_i (only the rows of v_i that Ψ_i touches matter).
        let mut grad = vec![0.0; ni * c];
        for &(l, b) in &self.psi[i] {
            let (o, n) = (self.offsets[l], sys.sizes[l]);
            let mut vl = vec![0.0; n * c];
            for col in 0..c {
                vl[col * n..(col + 1) * n]
                    .copy_from_slice(&v[col * total + o..col * total + o + n]);
            }
            b.mul_add(&vl, c, &mut grad, true);
        }
        let delta = self.delta;
        let mut dy: f64 = 0.0;
        for (yk, g) in a.y[i].iter_mut().zip(&grad) {
            let step = delta * g;
            *yk -= step;
            dy = if step.is_finite() {
                dy.max(step.abs())
            } else {
                f64::NAN
            };
        }
        a.z[i]
            .iter_mut()
            .zip(&v)
            .for_each(|(zk, vk)| *zk += delta * vk);
        dy
    }

    /// Residual of each robot's own rows with its neighbours' `Y`, then max-consensus.
    fn check(
        &self,
        agents: &mut [FlowAgent],
        transport: &mut InProcess,
        s: &BackwardSettings,
    ) -> Option<Status> {
        let (graph, sys) = (self.graph, self.sys);
        if share(transport, graph, agents, "y", |a| &mut a.y).is_err() {
            return Some(Status::Diverged);
        }
        let local: Vec<f64> = (0..agents.len())
            .map(|i| {
                let scale = sys.rhs[i].iter().fold(1.0f64, |a, v| a.max(v.abs()));
                sys.row_residual(i, &agents[i].y)
                    .iter()
                    .fold(
                        0.0f64,
                        |a, v| if v.is_nan() { f64::NAN } else { a.max(v.abs()) },
                    )
                    / scale
            })
            .collect();
        let r = max_consensus(transport, graph, &local).unwrap_or(f64::NAN);
        if r <= s.tol {
            return Some(Status::Converged);
        }
        if r.is_nan() || r >= 1e12 {
            return Some(Status::Diverged);
        }
        None
    }
}

/// Robot i's state: its `Y_i` and `Z_i`, and the copies of its neighbours' it last received.
struct FlowAgent {
    z: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
}

/// Every robot sends its own entry of `field` to each neighbour, who stores it.
fn share(
    transport: &mut dyn Transport,
    graph: &Graph,
    agents: &mut [FlowAgent],
    tag: &str,
    field: impl Fn(&mut FlowAgent) -> &mut Vec<Vec<f64>>,
) -> Result<(), TransportError> {
    let outboxes: Vec<Vec<Message>> = (0..agents.len())
        .map(|i| {
            let own = field(&mut agents[i])[i].clone();
            graph
                .neighbours(i)
                .iter()
                .map(|&j| Message {
                    from: i,
                    to: j,
                    tag: tag.into(),
                    data: own.clone(),
                })
                .collect()
        })
        .collect();
    for (i, inbox) in transport.exchange(outboxes)?.into_iter().enumerate() {
        for msg in inbox {
            field(&mut agents[i])[msg.from] = msg.data;
        }
    }
    Ok(())
}
