//! `best-response`: each robot takes Newton steps on its own KKT rows with its neighbours'
//! trajectories fixed (Jacobi rounds), then sends its new states to its neighbours. The
//! global stopping rule `max_i ||K_i||∞ ≤ tol` and the failure flags are team maxima: with
//! the Jacobi sweep they ride on the states messages ([`crate::runtime::waves`]: no consensus rounds;
//! the decided round is reached `diameter` rounds later and every robot goes back to it),
//! with the colored sweep (or `consensus_every_round`) a max-consensus after every round.
//! Both give the same result bit for bit.

use super::ilqr::LocalIlqr;
use super::newton::MAX_BACKTRACKS;
use super::share_states_with;
use super::{own_copy, require_at_least_one, require_positive, share_states, solve_in_process};
use super::{ForwardSolver, ForwardWorkspace, RobotSolution, Solution, SolverKind, Status, Sweep};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use crate::linalg::{same_bits, SparseLu};
use crate::runtime::waves::{Wave, Waves};
use crate::runtime::{Endpoint, Execution, Kind, NetError};
use std::rc::Rc;

/// One robot's agent state: its factorisation (pattern analysed once) and buffers.
pub(crate) struct LocalNewton {
    lu: Option<SparseLu>,
    kkt: RobotKkt,
    trial: RobotKkt,
    scratch: Scratch,
    vals: Vec<f64>,
    /// The unknowns `kkt.residual` was evaluated at (robot i's, then its neighbours' copies
    /// in graph order; empty: none). A round's response starts where the residual after
    /// the last share was evaluated, and a robot whose inputs did not change (its
    /// neighbours sent the same states) has the same residual: both are looked up.
    at: Vec<f64>,
    /// A step's direction and the point it starts from (buffers kept between steps).
    dz: Vec<f64>,
    base: Vec<f64>,
    /// Whether the next chord step may skip its trial evaluation (see
    /// [`LocalNewton::chord_step`]).
    trusted: bool,
    /// `Σ K_i²` where the last chord step started.
    last_merit0: f64,
}

impl LocalNewton {
    pub(crate) fn new() -> Self {
        LocalNewton {
            lu: None,
            kkt: RobotKkt::default(),
            trial: RobotKkt::default(),
            scratch: Scratch::default(),
            vals: Vec::new(),
            at: Vec::new(),
            dz: Vec::new(),
            base: Vec::new(),
            trusted: false,
            last_merit0: f64::INFINITY,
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
        self.evaluate_residual(game, layout, i, z);
        inf_norm(&self.kkt.residual)
    }

    /// `J_i` of the last evaluation (at the point of the last [`LocalNewton::residual`]).
    pub(crate) fn cost(&self) -> f64 {
        self.kkt.cost
    }

    /// Robot i's rows at `z` into `kkt.residual`, unless they are there already.
    fn evaluate_residual(&mut self, game: &Game, layout: &Layout, i: usize, z: &[Vec<f64>]) {
        if !self.holds(game, i, z) {
            evaluate_robot(
                game,
                layout,
                i,
                z,
                Order::Residual,
                &mut self.scratch,
                &mut self.kkt,
            );
            self.remember(game, i, z);
        }
    }

    /// Whether `kkt` was evaluated at exactly these unknowns (bit for bit).
    fn holds(&self, game: &Game, i: usize, z: &[Vec<f64>]) -> bool {
        let mut k = 0;
        for j in std::iter::once(i).chain(game.graph.neighbours(i).iter().copied()) {
            let v = &z[j];
            let Some(seen) = self.at.get(k..k + v.len()) else {
                return false;
            };
            if !same_bits(seen, v) {
                return false;
            }
            k += v.len();
        }
        k == self.at.len() && k > 0
    }

    /// Records that `kkt` holds the rows at `z`.
    fn remember(&mut self, game: &Game, i: usize, z: &[Vec<f64>]) {
        self.at.clear();
        for j in std::iter::once(i).chain(game.graph.neighbours(i).iter().copied()) {
            self.at.extend_from_slice(&z[j]);
        }
    }

    /// The trial evaluation was accepted at `z`: it becomes the current one.
    fn accept_trial(&mut self, game: &Game, i: usize, z: &[Vec<f64>]) {
        std::mem::swap(&mut self.kkt, &mut self.trial);
        self.remember(game, i, z);
    }

    /// One damped Newton step on robot i's rows, neighbours fixed — or a chord step with
    /// the factors of the last one where that shrinks the rows' residual as much (see
    /// [`LocalNewton::chord_step`]). Updates `z[i]` in place. Returns `Err(status)` on a
    /// singular block or a failed line search.
    pub(crate) fn step(
        &mut self,
        game: &Game,
        layout: &Layout,
        i: usize,
        z: &mut [Vec<f64>],
    ) -> Result<(), Status> {
        if self.chord_step(game, layout, i, z) {
            return Ok(());
        }
        evaluate_robot(
            game,
            layout,
            i,
            z,
            Order::Jacobian,
            &mut self.scratch,
            &mut self.kkt,
        );
        self.remember(game, i, z);
        let size = layout.size(i);
        if self.lu.is_none() {
            let rows: Vec<usize> = self.kkt.a_own.rows.iter().map(|&r| r as usize).collect();
            let cols: Vec<usize> = self.kkt.a_own.cols.iter().map(|&c| c as usize).collect();
            self.lu = Some(SparseLu::new(size, &rows, &cols).map_err(|_| Status::Singular)?);
        }
        let lu = self.lu.as_mut().expect("analysed above");
        self.vals.clear();
        self.vals.extend_from_slice(&self.kkt.a_own.vals);
        let (dz, base) = (&mut self.dz, &mut self.base);
        dz.clear();
        dz.extend(self.kkt.residual.iter().map(|k| -k));
        lu.factor(&self.vals).map_err(|_| Status::Singular)?;
        lu.solve_in_place(dz).map_err(|_| Status::Singular)?;
        let merit0: f64 = self.kkt.residual.iter().map(|k| k * k).sum();
        base.clone_from(&z[i]);
        let mut alpha = 1.0;
        for _ in 0..MAX_BACKTRACKS {
            for (k, v) in z[i].iter_mut().enumerate() {
                *v = self.base[k] + alpha * self.dz[k];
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
                self.accept_trial(game, i, z);
                return Ok(());
            }
            alpha *= 0.5;
        }
        z[i].copy_from_slice(&self.base);
        if merit0 == 0.0 {
            Ok(())
        } else {
            Err(Status::Stalled)
        }
    }

    /// `Δz_i = −A₀⁻¹ K_i(z)` with the factors `A₀` of this robot's last Newton step (no
    /// Jacobian, no factorisation), kept if it shrinks `||K_i||₂` by
    /// [`RESPONSE_CHORD_CONTRACTION`]; otherwise `z[i]` is restored and `false` returned.
    /// Between Jacobi rounds near the equilibrium the neighbours move little, so the old
    /// factors are nearly exact.
    ///
    /// Deep in Newton's zone a step is taken without its trial evaluation (half of a warm
    /// round's evaluations) while trusted: after a checked step that shrank `||K_i||₂` by
    /// [`TRUSTED_CONTRACTION`] or more, from `||K_i||∞ ≤` [`TRUSTED_ZONE`], for as long as
    /// the residual where each step starts keeps falling. The round's evaluation after the
    /// states are shared then plays the trial's part.
    fn chord_step(&mut self, game: &Game, layout: &Layout, i: usize, z: &mut [Vec<f64>]) -> bool {
        if !self.lu.as_ref().is_some_and(|lu| lu.is_factored()) {
            return false;
        }
        self.evaluate_residual(game, layout, i, z);
        let merit0: f64 = self.kkt.residual.iter().map(|k| k * k).sum();
        if !merit0.is_finite() || merit0 == 0.0 {
            return false;
        }
        let trusted = self.trusted && merit0 < self.last_merit0;
        self.last_merit0 = merit0;
        let (dz, base) = (&mut self.dz, &mut self.base);
        dz.clear();
        dz.extend(self.kkt.residual.iter().map(|k| -k));
        let lu = self.lu.as_ref().expect("factored above");
        if lu.solve_in_place(dz).is_err() {
            return false;
        }
        base.clone_from(&z[i]);
        for (v, d) in z[i].iter_mut().zip(dz.iter()) {
            *v += d;
        }
        if trusted {
            // `kkt` no longer holds the rows at `z`.
            self.at.clear();
            return true;
        }
        let (scratch, trial) = (&mut self.scratch, &mut self.trial);
        evaluate_robot(game, layout, i, z, Order::Residual, scratch, trial);
        let merit: f64 = trial.residual.iter().map(|k| k * k).sum();
        if merit.is_finite() && merit <= RESPONSE_CHORD_CONTRACTION.powi(2) * merit0 {
            self.trusted = merit <= TRUSTED_CONTRACTION.powi(2) * merit0
                && inf_norm(&self.kkt.residual) <= TRUSTED_ZONE;
            self.accept_trial(game, i, z);
            true
        } else {
            self.trusted = false;
            z[i].copy_from_slice(&self.base);
            false
        }
    }
}

/// A chord step must leave at most this fraction of the own rows' residual: the response
/// has to be nearly exact, or the Jacobi rounds around it converge more slowly (with 0.3,
/// as newton uses, a quadrotor game's rounds stalled).
const RESPONSE_CHORD_CONTRACTION: f64 = 0.01;

/// A checked chord step that shrank the residual by this factor (ten times what
/// [`RESPONSE_CHORD_CONTRACTION`] asks), from a residual below [`TRUSTED_ZONE`], lets the
/// next ones skip their trial evaluation.
const TRUSTED_CONTRACTION: f64 = 1e-3;
const TRUSTED_ZONE: f64 = 1e-2;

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
    /// Agree on the stopping rule by a max-consensus after every round (`diameter` message
    /// rounds each) instead of carrying it on the states messages; the same result, more
    /// messages, fewer rounds of computation. The colored sweep always does.
    pub consensus_every_round: bool,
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
            consensus_every_round: false,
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

/// One robot's agent: its copy of the unknowns (its own, and its neighbours' states as
/// received; everyone else's entries stay empty), its local solvers and its last
/// own-row residual.
struct Agent<'a> {
    game: &'a Game,
    layout: &'a Layout,
    s: &'a BestResponseSettings,
    i: usize,
    z: Vec<Vec<f64>>,
    newton: LocalNewton,
    ilqr: LocalIlqr,
    residual: f64,
    previous: Vec<f64>,
    /// `(‖K_i‖∞, J_i)` at the point the run ends at, once known (see
    /// [`RobotSolution::own_rows`]).
    rows: Option<(f64, f64)>,
    /// Buffers of decided rounds' snapshots, for the next rounds' (up to `diameter`
    /// trajectories are held at any time, fewer when rounds do not move them; at 1024
    /// robots allocating them afresh every round was a tenth of the forward solve).
    spare: Vec<Vec<f64>>,
}

/// Below this own-row residual a robot takes Newton steps on its KKT rows (quadratic
/// convergence); above it, iLQR steps on its own cost (robust far from the solution).
const NEWTON_ZONE: f64 = 1e-2;

/// A team flag agreed by max-consensus after every response: a robot's own block was
/// singular (stop), or its residual is not finite (damp the responses).
const SINGULAR: f64 = 2.0;
const NOT_FINITE: f64 = 1.0;

/// The failure flag of a residual: [`NOT_FINITE`] if it is not finite.
fn finite_flag(residual: f64) -> f64 {
    if residual.is_finite() {
        0.0
    } else {
        NOT_FINITE
    }
}

/// `best-response` with one agent per robot in this process.
pub(super) fn solve(
    game: &Game,
    layout: &Layout,
    s: &BestResponseSettings,
    z: Vec<Vec<f64>>,
) -> Solution {
    solve_in_process(
        game,
        layout,
        SolverKind::BestResponse,
        s.execution,
        z,
        |_, zi, ep| agent(game, layout, s, zi, ep),
    )
}

/// Robot `ep.robot()`'s part of `best-response`.
pub(super) fn agent(
    game: &Game,
    layout: &Layout,
    s: &BestResponseSettings,
    zi: Vec<f64>,
    ep: &mut Endpoint,
) -> Result<RobotSolution, NetError> {
    let i = ep.robot();
    let mut a = Agent {
        game,
        layout,
        s,
        i,
        z: own_copy(game.robots.len(), i, zi),
        newton: LocalNewton::new(),
        ilqr: LocalIlqr::new(),
        residual: f64::INFINITY,
        previous: Vec::new(),
        rows: None,
        spare: Vec::new(),
    };
    let (status, rounds) = match s.sweep {
        Sweep::Jacobi if !s.consensus_every_round => a.run_carried(ep)?,
        sweep => {
            // Who responds when: everyone at once (Jacobi) or colour class by colour class.
            let (my_phase, phases) = match sweep {
                Sweep::Jacobi => (0, 1),
                Sweep::Colored => distributed_colouring(ep)?,
            };
            a.run_consensus(ep, my_phase, phases)?
        }
    };
    Ok(RobotSolution {
        z: std::mem::take(&mut a.z[i]),
        status,
        iterations: rounds,
        own_rows: a.rows,
    })
}

/// What a robot needs to go back to a round: its unknowns after the round and before its
/// response, and its iLQR regularisation.
struct Snapshot {
    z: Rc<Vec<f64>>,
    before: Rc<Vec<f64>>,
    mu: f64,
    /// The own rows' `(‖K_i‖∞, J_i)` after the round.
    rows: (f64, f64),
}

/// What a decided round means for the loop.
enum Decision {
    /// Stop with this status after that many rounds (the unknowns are that round's).
    Stop(Status, usize),
    /// The round's responses collided: the team went back to it, damped, and goes on
    /// from there.
    Resume(usize),
    /// Nothing: keep going.
    Continue,
}

impl Agent<'_> {
    /// Rounds with a max-consensus after each (the colored sweep's phases each share and
    /// agree). Returns the status and the rounds.
    fn run_consensus(
        &mut self,
        ep: &mut Endpoint,
        my_phase: usize,
        phases: usize,
    ) -> Result<(Status, usize), NetError> {
        let s = self.s;
        share_states(ep, self.layout, &mut self.z)?;
        self.update_residual();
        let mut status = Status::MaxIterations;
        let mut rounds = 0;
        // The network agrees on the largest own-row residual by max-consensus (after a
        // round, on the same consensus as the round's failure flags).
        let mut worst = ep.max(self.residual)?;
        loop {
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
            match self.round(ep, my_phase, phases) {
                Ok(w) => worst = w,
                // (Stopped inside the round: its own rows are left to the team's evaluation.)
                Err(st) => return Ok((st, rounds)),
            }
        }
        self.rows = Some(self.current_rows());
        Ok((status, rounds))
    }

    /// Jacobi rounds whose stopping rule and failure flags ride on the states messages
    /// ([`Waves`]); a decided round that stops the team (or needs damping) sends every robot
    /// back to it. The same iterates, status and rounds as [`run_consensus`] with one
    /// phase.
    fn run_carried(&mut self, ep: &mut Endpoint) -> Result<(Status, usize), NetError> {
        let i = self.i;
        share_states(ep, self.layout, &mut self.z)?;
        self.update_residual();
        let mut waves = Waves::new(ep.diameter());
        let start = self.snapshot(self.z[i].clone());
        // The unknowns of the last snapshot: a round that does not move them shares it.
        let mut last = Rc::clone(&start.z);
        waves.push(0, vec![0.0, self.residual], start);
        let mut rounds = 0;
        loop {
            while let Some(w) = waves.pop_decided() {
                match self.decide(&w, ep)? {
                    Decision::Stop(status, round) => return Ok((status, round)),
                    Decision::Resume(round) => {
                        rounds = round;
                        waves.clear();
                    }
                    Decision::Continue => {}
                }
                let Snapshot { z, before, .. } = w.snapshot;
                self.spare.extend(
                    [z, before]
                        .into_iter()
                        .filter_map(|v| Rc::try_unwrap(v).ok()),
                );
            }
            if rounds == self.s.max_iters {
                // No more responses: the open rounds' maxima travel on alone.
                let theirs = ep.exchange(Kind::Max, &waves.values())?;
                waves.merge(&theirs);
                continue;
            }
            rounds += 1;
            let before = self.shared_copy(&last);
            self.previous.clone_from(&before);
            let failure = self.respond();
            let theirs = share_states_with(ep, self.layout, &mut self.z, &waves.values())?;
            waves.merge(&theirs);
            self.update_residual();
            let flag = if failure == Some(Status::Singular) {
                SINGULAR
            } else {
                finite_flag(self.residual)
            };
            let z = self.shared_copy(&before);
            last = Rc::clone(&z);
            let snapshot = Snapshot {
                z,
                before,
                mu: self.ilqr.regularisation(),
                rows: self.current_rows(),
            };
            waves.push(rounds, vec![flag, self.residual], snapshot);
        }
    }

    fn snapshot(&self, z: Vec<f64>) -> Snapshot {
        let z = Rc::new(z);
        Snapshot {
            before: Rc::clone(&z),
            z,
            mu: self.ilqr.regularisation(),
            rows: self.current_rows(),
        }
    }

    /// Robot i's unknowns for a snapshot: `like` itself when they equal it bit for bit,
    /// else a copy in a spare buffer.
    fn shared_copy(&mut self, like: &Rc<Vec<f64>>) -> Rc<Vec<f64>> {
        let zi = &self.z[self.i];
        if same_bits(zi, like) {
            return Rc::clone(like);
        }
        let mut out = self.spare.pop().unwrap_or_default();
        out.clear();
        out.extend_from_slice(zi);
        Rc::new(out)
    }

    /// The own rows' `(‖K_i‖∞, J_i)` at the current point (evaluated by the last
    /// [`Agent::update_residual`]).
    fn current_rows(&self) -> (f64, f64) {
        (self.residual, self.newton.cost())
    }

    /// Goes back to a decided round's unknowns (and the regularisation after it, and its
    /// own rows' values).
    fn go_back(&mut self, w: &Wave<Snapshot>) {
        self.z[self.i].clone_from(&w.snapshot.z);
        self.previous.clone_from(&w.snapshot.before);
        self.ilqr.set_regularisation(w.snapshot.mu);
        self.rows = Some(w.snapshot.rows);
    }

    /// What round `w`'s team maxima decide, exactly as the consensus after that round
    /// would: stop (singular, diverged, converged, the round limit), or damp the round's
    /// collided responses (back to it; the damping agrees by consensus, as it is rare).
    fn decide(&mut self, w: &Wave<Snapshot>, ep: &mut Endpoint) -> Result<Decision, NetError> {
        let s = self.s;
        if w.max[0] >= SINGULAR {
            self.go_back(w);
            return Ok(Decision::Stop(Status::Singular, w.round));
        }
        let mut worst = w.max[1];
        let mut damped = false;
        if w.max[0] > 0.0 {
            self.go_back(w);
            share_states(ep, self.layout, &mut self.z)?;
            self.update_residual();
            let mut team = w.max.clone();
            for _ in 0..20 {
                if team[0] == 0.0 {
                    break;
                }
                let i = self.i;
                for (v, p) in self.z[i].iter_mut().zip(&self.previous) {
                    *v = 0.5 * (*v + p);
                }
                share_states(ep, self.layout, &mut self.z)?;
                self.update_residual();
                team = ep.max_all(&[finite_flag(self.residual), self.residual])?;
            }
            worst = team[1];
            damped = true;
            self.rows = Some(self.current_rows());
        }
        let stop = if !worst.is_finite() || worst > s.divergence {
            Some(Status::Diverged)
        } else if worst <= s.tol {
            Some(Status::Converged)
        } else if w.round == s.max_iters {
            Some(Status::MaxIterations)
        } else {
            None
        };
        match stop {
            Some(status) => {
                if !damped {
                    self.go_back(w);
                }
                Ok(Decision::Stop(status, w.round))
            }
            None if damped => Ok(Decision::Resume(w.round)),
            None => Ok(Decision::Continue),
        }
    }

    fn update_residual(&mut self) {
        self.residual = self
            .newton
            .residual(self.game, self.layout, self.i, &self.z);
    }

    /// One round: phase by phase, the phase's robots respond to their neighbours' latest
    /// states and everyone shares states; then one max-consensus on the failure flags and
    /// the residuals after the whole round (damping, if responses collided, takes every
    /// robot halfway back to where the round started). A robot evaluates its own rows only
    /// before its response and after the round: on a complete graph every phase changes
    /// every robot's rows, and evaluating them after each of the colored sweep's phases was
    /// half of a 16-robot round's time (docs/performance.md). Returns the team's largest
    /// own-row residual after it; `Err` stops with that status.
    fn round(&mut self, ep: &mut Endpoint, my_phase: usize, phases: usize) -> Result<f64, Status> {
        self.previous.clone_from(&self.z[self.i]);
        let mut failure = None;
        for phase in 0..phases {
            // Robots of this phase respond to their neighbours' latest states; the others
            // keep theirs (Jacobi: one phase with every robot).
            if phase == my_phase {
                self.update_residual();
                failure = self.respond();
            }
            if phase + 1 < phases {
                share_states(ep, self.layout, &mut self.z).map_err(|_| Status::Diverged)?;
            }
        }
        self.share_damped(ep, failure == Some(Status::Singular))
    }

    /// Shares the new states. Simultaneous responses can collide (a barrier becomes
    /// infinite for some robot); then every robot moves only halfway back towards its
    /// previous trajectory, agreed by max-consensus, up to 20 times. A robot whose own
    /// block was singular stops the team. One max-consensus carries both the flag and the
    /// own-row residual, so the team's largest residual (returned) costs no extra messages.
    fn share_damped(&mut self, ep: &mut Endpoint, singular: bool) -> Result<f64, Status> {
        let lost = |_| Status::Diverged;
        share_states(ep, self.layout, &mut self.z).map_err(lost)?;
        self.update_residual();
        let flag = finite_flag;
        let first = if singular {
            SINGULAR
        } else {
            flag(self.residual)
        };
        let mut team = ep.max_all(&[first, self.residual]).map_err(lost)?;
        if team[0] >= SINGULAR {
            // A robot's own block is singular: report instead of looping.
            return Err(Status::Singular);
        }
        for _ in 0..20 {
            if team[0] == 0.0 {
                break;
            }
            let i = self.i;
            for (v, p) in self.z[i].iter_mut().zip(&self.previous) {
                *v = 0.5 * (*v + p);
            }
            share_states(ep, self.layout, &mut self.z).map_err(lost)?;
            self.update_residual();
            team = ep
                .max_all(&[flag(self.residual), self.residual])
                .map_err(lost)?;
        }
        Ok(team[1])
    }

    /// This robot's response: `inner_iters` steps, iLQR far from the solution (or when
    /// Newton fails), Newton near it; a non-finite result is undone. Returns the failure.
    /// A robot whose own rows already meet the tolerance keeps its trajectory: a step there
    /// only moves it at the rounding level (and, below what a chord step can contract,
    /// costs a factorisation), while the team waits for the robots that are not there yet.
    fn respond(&mut self) -> Option<Status> {
        if self.residual <= self.s.tol {
            return None;
        }
        let (game, layout, i) = (self.game, self.layout, self.i);
        let failure = (0..self.s.inner_iters).find_map(|_| {
            if self.residual > NEWTON_ZONE && self.ilqr.step(game, layout, i, &mut self.z) {
                return None;
            }
            match self.newton.step(game, layout, i, &mut self.z) {
                Err(_) if self.ilqr.step(game, layout, i, &mut self.z) => None,
                other => other.err(),
            }
        });
        if self.z[i].iter().any(|v| !v.is_finite()) {
            self.z[i].clone_from(&self.previous);
        }
        failure
    }
}

/// Greedy colouring in index order, by messages: every round each robot sends its colour
/// (−1 while undecided) and takes the smallest colour none of its lower-index neighbours
/// has once all of them have decided; a max-consensus tells when everyone has. Robots of
/// one colour are pairwise non-adjacent, so they may respond at the same time. Returns
/// this robot's colour and the number of colours.
pub fn distributed_colouring(ep: &mut Endpoint) -> Result<(usize, usize), NetError> {
    let me = ep.robot();
    let lower: Vec<usize> = (0..ep.neighbours().len())
        .filter(|&k| ep.neighbours()[k] < me)
        .collect();
    let mut colour: Option<usize> = None;
    let mut seen: Vec<Option<usize>> = vec![None; ep.neighbours().len()];
    loop {
        if colour.is_none() && lower.iter().all(|&k| seen[k].is_some()) {
            let used: Vec<usize> = lower.iter().filter_map(|&k| seen[k]).collect();
            colour = (0..).find(|c| !used.contains(c));
        }
        let mine = colour.map_or(-1.0, |c| c as f64);
        for (k, v) in ep.exchange(Kind::Colour, &[mine])?.into_iter().enumerate() {
            let c = v.first().copied().unwrap_or(-1.0);
            seen[k] = (c >= 0.0).then_some(c as usize);
        }
        let undecided = if colour.is_none() { 1.0 } else { 0.0 };
        if ep.max(undecided)? == 0.0 {
            break;
        }
    }
    let c = colour.expect("decided");
    let colours = ep.max(c as f64)? as usize + 1;
    Ok((c, colours))
}
