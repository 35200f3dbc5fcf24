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
//!
//! What robot i sends (`d` its degree, `D` the graph's diameter, `n` the size of the whole
//! system, `c` right-hand sides):
//!
//! - set-up: for `Aᵀ`, one `Setup` round with `A_ij` to each neighbour j (its rows need
//!   `B_ji = A_ijᵀ`; 16 bytes an entry); for `Ψ`, one `Setup` round with its row block
//!   `B_iℓ` to each neighbour ℓ (plain `A`: the sparse `A_iℓ`, 16 bytes an entry;
//!   preconditioned: the dense `B_ii⁻¹ B_iℓ`, 8 bytes an entry; nothing for plain `Aᵀ`,
//!   where `B_ℓi = A_iℓᵀ` is robot i's own block); then one max-consensus of
//!   `(singular flag, ||Ψ_i||₁||Ψ_i||∞, d_i)` — the flag only when preconditioning, the step
//!   bound only without a given δ, no consensus when neither;
//! - every round: `Z_i` to each neighbour (`Iterate`, `8 n c` bytes); with `eps_y`, a
//!   max-consensus of `max |ΔY_i|` (the paper's rule, and the divergence test);
//! - every `check_every` rounds: `Y_i` to each neighbour and one max-consensus of its own
//!   rows' relative residual and a flag "ΔY_i was not finite since the last check";
//! - at the end: `Y_i` again unless the last round was a check, and one consensus of
//!   `(own rows' residual of the original system, ||R_i||∞, not-finite flag)` for the
//!   report.
//!
//! Without `eps_y` no consensus runs between checks, so a non-finite update stops the team
//! (`Diverged`) at the next check, not in the round it happened.

use super::blocks::{decode_triplets, Block, DiagonalFactor, Rows, Side};
use super::{final_status, malformed, own_rows, share, team_max, team_residual, zero_copy};
use super::{Problem, RobotBackward};
use crate::forward::Status;
use crate::game::Layout;
use crate::runtime::{Endpoint, Kind, NetError};

/// Robot `ep.robot()`'s part of `network-flow` (`preconditioned`: rows scaled by `A_ii⁻¹`
/// first) or `network-flow-plain`.
pub(super) fn agent(
    p: &Problem,
    rhs: Vec<f64>,
    preconditioned: bool,
    factor: &mut DiagonalFactor,
    ep: &mut Endpoint,
) -> Result<RobotBackward, NetError> {
    let (i, s, layout, c) = (ep.robot(), p.settings, p.layout, p.c);
    let original = own_rows(p, rhs, ep)?;
    let mut rows = original.clone();
    let singular = preconditioned
        && !(factor.factor(&p.own.a_own, rows.size).is_ok()
            && rows.precondition(factor, p.side).is_ok());
    let psi = psi_column(p, &rows, preconditioned, singular, ep)?;
    // The team agrees on a singular block anywhere and on the step bound.
    let mut mine = Vec::new();
    if preconditioned {
        mine.push(if singular { 1.0 } else { 0.0 });
    }
    if s.delta.is_none() {
        let bound = step_bound(&psi);
        mine.push(if bound.is_nan() { 0.0 } else { bound });
        mine.push(ep.neighbours().len() as f64);
    }
    let team = if mine.is_empty() {
        Vec::new()
    } else {
        team_max(ep, &mine)?
    };
    let team_singular = preconditioned && team[0] > 0.0;
    let delta = s.delta.unwrap_or_else(|| {
        let k = usize::from(preconditioned);
        1.0 / (team[k] + 2.0 * team[k + 1])
    });
    let flow = Flow {
        rows,
        psi,
        layout,
        degree: ep.neighbours().len(),
        delta,
    };
    // The paper initialises Y, Z randomly; zero is a valid (deterministic) choice.
    let mut z = zero_copy(ep, |_| layout.total * c);
    let mut y = zero_copy(ep, |j| layout.size(j) * c);
    let mut status = Status::MaxIterations;
    let mut rounds = 0;
    // Whether the copies of the neighbours' Y are those of this round.
    let mut y_shared = true;
    let mut not_finite = false;
    if team_singular {
        status = Status::Singular;
    } else {
        while rounds < s.max_rounds {
            rounds += 1;
            let dy = flow.update(i, &mut y, &mut z);
            y_shared = false;
            // Exchange Z_i with the neighbours (each message is the size of the whole system).
            share(ep, &mut z)?;
            not_finite |= !dy.is_finite();
            if let Some(eps) = s.eps_y {
                // The paper's rule: max_i |Y_i^{τ+1} − Y_i^τ| < ε_Y, by max-consensus.
                let dy_max = ep.max(dy)?;
                if !dy_max.is_finite() {
                    status = Status::Diverged;
                    break;
                }
                if dy_max < eps {
                    status = Status::Converged;
                    break;
                }
            }
            if rounds.is_multiple_of(s.check_every) {
                share(ep, &mut y)?;
                y_shared = true;
                if let Some(st) = flow.check(ep, &y, not_finite, s.tol)? {
                    status = st;
                    break;
                }
            }
        }
    }
    if !y_shared {
        share(ep, &mut y)?;
    }
    let flag = if not_finite { 1.0 } else { 0.0 };
    let (residual, team) = team_residual(ep, &original, &y, &[flag])?;
    if team[0] > 0.0 {
        status = Status::Diverged;
    }
    Ok(RobotBackward {
        x: std::mem::take(&mut y[i]),
        status: final_status(status, residual),
        rounds,
        residual,
        contraction: None,
        delta: (!team_singular).then_some(delta),
    })
}

/// Ψ_i: column block i of `B`, entries (row robot ℓ, `B_ℓi`) — its own `B_ii`, then one
/// block per neighbour ℓ, which ℓ sends (one `Setup` round; a robot whose preconditioning
/// failed sends nothing). For plain `Aᵀ`, `B_ℓi = A_iℓᵀ` is robot i's own block and nothing
/// is sent.
fn psi_column(
    p: &Problem,
    rows: &Rows,
    preconditioned: bool,
    singular: bool,
    ep: &mut Endpoint,
) -> Result<Vec<(usize, Block)>, NetError> {
    let i = rows.robot;
    let size = rows.size;
    let nbrs = ep.neighbours().to_vec();
    let mut col = vec![(i, rows.diag.clone())];
    if !preconditioned && p.side == Side::Transposed {
        for (&l, t) in nbrs.iter().zip(&p.own.a_nbr) {
            let b = Block::Sparse {
                t: t.clone(),
                transposed: true,
                nrows: p.layout.size(l),
                ncols: size,
            };
            col.push((l, b));
        }
        return Ok(col);
    }
    let out = rows
        .off
        .iter()
        .map(|(_, b)| if singular { Vec::new() } else { b.encode() })
        .collect();
    let got = ep.exchange_each(Kind::Setup, out)?;
    for (&l, data) in nbrs.iter().zip(got) {
        let nrows = p.layout.size(l);
        let b = if preconditioned {
            let data = if data.len() == nrows * size {
                data
            } else {
                // Its preconditioning failed: the team stops `Singular` after the consensus.
                vec![f64::NAN; nrows * size]
            };
            Block::Dense {
                data,
                nrows,
                ncols: size,
            }
        } else {
            let Some(t) = decode_triplets(&data, nrows, size) else {
                return Err(malformed(ep, l));
            };
            Block::Sparse {
                t,
                transposed: false,
                nrows,
                ncols: size,
            }
        };
        col.push((l, b));
    }
    Ok(col)
}

/// Robot i's part of the step bound: `||Ψ_i||₂² ≤ ||Ψ_i||₁ ||Ψ_i||∞`; the network takes the
/// max, and `δ = 1 / (max_i ||Ψ_i||₁||Ψ_i||∞ + 2 d_max)`.
fn step_bound(psi: &[(usize, Block)]) -> f64 {
    let mut col_sums = vec![0.0; psi[0].1.ncols()];
    let mut row_max: f64 = 0.0;
    for (_, b) in psi {
        let (r, c) = b.abs_sums();
        row_max = r.iter().fold(row_max, |a, &v| a.max(v));
        col_sums.iter_mut().zip(&c).for_each(|(a, v)| *a += v);
    }
    row_max * col_sums.iter().fold(0.0f64, |a, &v| a.max(v))
}

/// What robot i's update reads: its (possibly preconditioned) rows, its column block `Ψ_i`,
/// the layout (offsets of every block in the stacked unknowns), its degree and the step.
struct Flow<'a> {
    rows: Rows,
    psi: Vec<(usize, Block)>,
    layout: &'a Layout,
    degree: usize,
    delta: f64,
}

impl Flow<'_> {
    /// Robot i's update of `y[i]` and `z[i]` with its neighbours' `z` as last received;
    /// returns `max |ΔY_i|` (NaN if not finite).
    fn update(&self, i: usize, y: &mut [Vec<f64>], z: &mut [Vec<f64>]) -> f64 {
        let (rows, layout) = (&self.rows, self.layout);
        let (total, c, ni) = (layout.total, rows.c, rows.size);
        // v_i = −Σ_ℓ (Z_i − Z_ℓ) + Ψ_i Y_i − R (R at i's rows: Ĉ_i = −R_i)
        let deg = self.degree as f64;
        let mut v: Vec<f64> = z[i].iter().map(|zi| -deg * zi).collect();
        for &(l, _) in &self.psi[1..] {
            v.iter_mut().zip(&z[l]).for_each(|(vv, zl)| *vv += zl);
        }
        for (l, b) in &self.psi {
            let (o, n) = (layout.offset[*l], layout.size(*l));
            let mut part = vec![0.0; n * c];
            b.mul_add(&y[i], c, &mut part, false);
            for col in 0..c {
                let dst = &mut v[col * total + o..col * total + o + n];
                dst.iter_mut()
                    .zip(&part[col * n..(col + 1) * n])
                    .for_each(|(d, p)| *d += p);
            }
        }
        let oi = layout.offset[i];
        for col in 0..c {
            let dst = &mut v[col * total + oi..col * total + oi + ni];
            dst.iter_mut()
                .zip(&rows.rhs[col * ni..(col + 1) * ni])
                .for_each(|(d, r)| *d -= r);
        }
        // Y_i ← Y_i − δ Ψ_iᵀ v_i (only the rows of v_i that Ψ_i touches matter).
        let mut grad = vec![0.0; ni * c];
        for (l, b) in &self.psi {
            let (o, n) = (layout.offset[*l], layout.size(*l));
            let mut vl = vec![0.0; n * c];
            for col in 0..c {
                vl[col * n..(col + 1) * n]
                    .copy_from_slice(&v[col * total + o..col * total + o + n]);
            }
            b.mul_add(&vl, c, &mut grad, true);
        }
        let delta = self.delta;
        let mut dy: f64 = 0.0;
        for (yk, g) in y[i].iter_mut().zip(&grad) {
            let step = delta * g;
            *yk -= step;
            dy = if step.is_finite() {
                dy.max(step.abs())
            } else {
                f64::NAN
            };
        }
        z[i].iter_mut()
            .zip(&v)
            .for_each(|(zk, vk)| *zk += delta * vk);
        dy
    }

    /// The residual check: robot i's own rows with its neighbours' `Y` (just received),
    /// relative to `max(1, ||R_i||∞)`, and its not-finite flag, by max-consensus. `Some`
    /// ends the iteration with that status.
    fn check(
        &self,
        ep: &mut Endpoint,
        y: &[Vec<f64>],
        not_finite: bool,
        tol: f64,
    ) -> Result<Option<Status>, NetError> {
        let rows = &self.rows;
        let local = rows.residual(y).iter().fold(0.0f64, |a, v| {
            if v.is_nan() {
                f64::NAN
            } else {
                a.max(v.abs())
            }
        }) / rows.scale();
        let team = team_max(ep, &[local, if not_finite { 1.0 } else { 0.0 }])?;
        let r = team[0];
        Ok(if team[1] > 0.0 || r.is_nan() || r >= 1e12 {
            Some(Status::Diverged)
        } else if r <= tol {
            Some(Status::Converged)
        } else {
            None
        })
    }
}
