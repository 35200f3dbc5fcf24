//! `block-jacobi`: `X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j)` with neighbours' `X_j` from the last
//! round. Converges iff the spectral radius of `D⁻¹(B − D)` is below 1; the contraction is
//! estimated from the update norms at successive checks and a run that is not contracting
//! stops and says so.
//!
//! A robot whose own rows' relative residual is at most `tol / 2` rests: it keeps `X_i`,
//! and recomputes its right-hand side only when a neighbour's block changes. Near the
//! solution an update only moves `X_i` at the rounding level, and the `D` rounds between a
//! check and its decision were mostly such updates (1024 robots: 60 of 100 rounds). A robot
//! that never rests computes the same iterates as without resting.
//!
//! Robot i's agent holds its rows ([`Rows`]), its factorisation of `A_ii` and its copies of
//! its neighbours' blocks. What it sends, with `d` its degree and `D` the graph's diameter:
//!
//! - set-up, `Aᵀ` only: one `Setup` round, `A_ij` to each neighbour j (16 bytes an entry);
//! - every round: its new `X_i` to each neighbour (`Iterate`, `8 · size_i · c` bytes), and
//!   on it the running maxima of the checks still travelling ([`Waves`]);
//! - a check on the first round and every `check_every`-th: `(failure flag since the last
//!   check, ||ΔX_i||∞, own rows' relative residual)`, decided once its maxima have made `D`
//!   hops — every robot then holds the same numbers, so all stop at the same check and go
//!   back to their block of it (one more `Iterate` round). No consensus rounds of its own:
//!   the stopping rule costs `D` cheap rounds of iteration past the decided check;
//! - at the end: one consensus of `(own rows' residual, ||R_i||∞)` for the reported
//!   relative residual.
//!
//! A robot whose `A_ii` cannot be factored (or solved with) raises the failure flag of the
//! first check, and every robot stops `Singular` (a failed solve later is reported at the
//! next check; the robot keeps its block meanwhile).

use super::blocks::{self, DiagonalFactor, Rows, Side};
use super::{final_status, own_rows, share, share_with, team_residual, zero_copy};
use super::{Problem, RobotBackward};
use crate::forward::Status;
use crate::runtime::waves::{Wave, Waves};
use crate::runtime::{Endpoint, Kind, NetError};

/// A robot rests while its own rows' relative residual is at most this fraction of `tol`;
/// the margin keeps its neighbours' last updates from lifting it back above `tol`.
const REST: f64 = 0.5;

/// The failure flag of a round's consensus: robot i's `A_ii` could not be factored (stop
/// before iterating, zero blocks) or a solve with it failed (stop where it is).
const NOT_FACTORED: f64 = 2.0;
const SOLVE_FAILED: f64 = 1.0;

/// The iteration's progress: status, rounds, the update norm at the last check (and its
/// round), the mean per-round update ratio over each check interval and the residual at
/// the last check.
struct Run {
    status: Status,
    rounds: usize,
    prev_update: f64,
    prev_round: usize,
    ratios: Vec<f64>,
    last_residual: f64,
}

/// Robot `ep.robot()`'s part of `block-jacobi`.
pub(super) fn agent(
    p: &Problem,
    rhs: Vec<f64>,
    factor: &mut DiagonalFactor,
    ep: &mut Endpoint,
) -> Result<RobotBackward, NetError> {
    let (i, s) = (ep.robot(), p.settings);
    let rows = own_rows(p, rhs, ep)?;
    let factored = factor.factor(&p.own.a_own, rows.size).is_ok();
    let mut x = zero_copy(ep, |j| p.layout.size(j) * p.c);
    let mut run = Run {
        status: Status::MaxIterations,
        rounds: 0,
        prev_update: f64::NAN,
        prev_round: 0,
        ratios: Vec::new(),
        last_residual: f64::INFINITY,
    };
    // A singular A_jj somewhere, found before iterating: zero blocks, no rounds.
    let mut stopped = false;
    // The worst failure flag since the last check.
    let mut flag = 0.0f64;
    // The checks whose team maxima are still travelling on the Iterate messages.
    let mut waves: Waves<Vec<f64>> = Waves::new(ep.diameter());
    let mut decided: Option<(usize, Status)> = None;
    // The right-hand side of robot i's update and the one its X_i solves.
    let mut own = OwnRhs::new(&rows);
    let mut rounds = 0;
    while decided.is_none() {
        while let Some(w) = waves.pop_decided() {
            if let Some(status) = decide(&mut run, &w, s.tol) {
                stopped = status == Status::Singular && w.max[0] >= NOT_FACTORED;
                x[i].clone_from(&w.snapshot);
                decided = Some((w.round, status));
                break;
            }
        }
        if decided.is_some() {
            break;
        }
        if rounds == s.max_rounds {
            if waves.is_empty() {
                break;
            }
            // No more updates: the open checks' maxima travel on alone.
            let theirs = ep.exchange(Kind::Max, &waves.values())?;
            waves.merge(&theirs);
            continue;
        }
        rounds += 1;
        // X_i ← B_ii⁻¹ (R_i − Σ_j B_ij X_j) with the X_j it last received, unless its rows
        // already meet the tolerance (then it rests).
        own.refresh(&rows, &x);
        let change = if !factored {
            flag = flag.max(NOT_FACTORED);
            0.0
        } else if own.gap(&rows) <= REST * s.tol {
            0.0
        } else {
            match own.update(factor, p.side, &mut x[i]) {
                None => {
                    flag = flag.max(SOLVE_FAILED);
                    0.0
                }
                Some(change) => change,
            }
        };
        let (theirs, changed) =
            share_with(ep, &mut x, &waves.values(), |j| p.layout.size(j) * p.c)?;
        waves.merge(&theirs);
        own.stale |= changed;
        if rounds == 1 || rounds.is_multiple_of(s.check_every) {
            let change = if change.is_finite() { change } else { f64::NAN };
            let values = vec![flag, change, local_residual(&rows, &x)];
            waves.push(rounds, values, x[i].clone());
            flag = 0.0;
        }
    }
    match decided {
        Some((round, status)) => {
            run.status = status;
            run.rounds = round;
            // Everyone went back to the decided check: the neighbours' blocks of it.
            share(ep, &mut x)?;
        }
        None => run.rounds = rounds,
    }
    if stopped {
        x.iter_mut().flatten().for_each(|v| *v = 0.0);
    }
    let (residual, _) = team_residual(ep, &rows, &x, &[])?;
    Ok(RobotBackward {
        x: std::mem::take(&mut x[i]),
        status: final_status(run.status, residual),
        rounds: if stopped { 0 } else { run.rounds },
        residual,
        contraction: (!stopped).then(|| contraction(&run.ratios)),
        delta: None,
    })
}

/// What a check's team maxima `(failure flag, update norm, residual)` decide, in check
/// order: a status that stops the team, or `None`.
fn decide(run: &mut Run, w: &Wave<Vec<f64>>, tol: f64) -> Option<Status> {
    if w.max[0] >= SOLVE_FAILED {
        return Some(Status::Singular);
    }
    let update = w.max[1];
    if !update.is_finite() {
        return Some(Status::Diverged);
    }
    if run.prev_update > 0.0 && update > 0.0 {
        let n = (w.round - run.prev_round) as f64;
        run.ratios.push((update / run.prev_update).powf(1.0 / n));
    }
    run.prev_update = update;
    run.prev_round = w.round;
    match judge(run, w.max[2], tol) {
        Err(status) => Some(status),
        Ok(()) if run.status == Status::Converged => Some(Status::Converged),
        Ok(()) => None,
    }
}

/// Robot i's right-hand side `r = R_i − Σ_j B_ij X_j` with the neighbours' blocks at hand
/// (recomputed only when one of them changed), and the `r` its `X_i` solves: its rows'
/// residual is `B_ii X_i − r = solved − r` up to the rounding of that solve, so whether
/// they meet the tolerance costs no product with `B_ii`.
struct OwnRhs {
    r: Vec<f64>,
    coupling: Vec<f64>,
    solved: Vec<f64>,
    /// The next `X_i` (a buffer swapped with it).
    next: Vec<f64>,
    /// A neighbour's block changed since `r` was computed.
    stale: bool,
}

impl OwnRhs {
    /// `X_i = 0` solves `r = 0`.
    fn new(rows: &Rows) -> Self {
        OwnRhs {
            r: Vec::new(),
            coupling: Vec::new(),
            solved: vec![0.0; rows.rhs.len()],
            next: Vec::new(),
            stale: true,
        }
    }

    fn refresh(&mut self, rows: &Rows, x: &[Vec<f64>]) {
        if !self.stale {
            return;
        }
        self.coupling.clear();
        self.coupling.resize(rows.rhs.len(), 0.0);
        for (j, b) in &rows.off {
            b.mul_add(&x[*j], rows.c, &mut self.coupling, false);
        }
        self.r.clear();
        self.r
            .extend(rows.rhs.iter().zip(&self.coupling).map(|(a, b)| a - b));
        self.stale = false;
    }

    /// `||r − solved||∞` relative to `max(1, ||R_i||∞)`: robot i's rows' relative residual
    /// (NaN when it is not finite).
    fn gap(&self, rows: &Rows) -> f64 {
        let d = self.r.iter().zip(&self.solved).map(|(a, b)| a - b);
        blocks::inf_norm_of_or_nan(d) / rows.scale()
    }

    /// `X_i ← B_ii⁻¹ r`; returns `||ΔX_i||∞`, or `None` when the solve with `A_ii` failed
    /// (then `X_i` is kept).
    fn update(&mut self, factor: &DiagonalFactor, side: Side, own: &mut Vec<f64>) -> Option<f64> {
        self.next.clone_from(&self.r);
        factor
            .solve(&mut self.next, side == Side::Transposed)
            .ok()?;
        let change = self
            .next
            .iter()
            .zip(own.iter())
            .fold(0.0f64, |u, (p, q)| u.max((p - q).abs()));
        std::mem::swap(own, &mut self.next);
        self.solved.clone_from(&self.r);
        Some(change)
    }
}

/// Robot i's rows' residual relative to `max(1, ||R_i||∞)`, with its neighbours' latest
/// blocks.
fn local_residual(rows: &Rows, x: &[Vec<f64>]) -> f64 {
    rows.residual(x).iter().fold(0.0f64, |a, v| a.max(v.abs())) / rows.scale()
}

/// The residual check on the team's residual `r`: `Converged` at the tolerance;
/// `Err(Diverged)` when not contracting.
fn judge(run: &mut Run, residual: f64, tol: f64) -> Result<(), Status> {
    if residual <= tol {
        run.status = Status::Converged;
        return Ok(());
    }
    // Not contracting: the residual grew since the last check and the update norm did not
    // shrink over the last check interval, after at least two intervals (rounding noise
    // near the solution shrinks the residual, so it is not mistaken for divergence).
    if run.ratios.len() >= 2 && contraction(&run.ratios) >= 1.0 && residual > run.last_residual {
        return Err(Status::Diverged);
    }
    run.last_residual = residual;
    Ok(())
}

/// The mean per-round update ratio over the last check interval,
/// `(||ΔX||ₖ / ||ΔX||ₖ₋ₙ)^(1/n)` — the geometric mean of the interval's per-round ratios.
fn contraction(ratios: &[f64]) -> f64 {
    ratios.last().copied().unwrap_or(0.0)
}
