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
use super::BackwardSettings;
use crate::forward::Status;
use crate::game::Game;
use crate::runtime::Traffic;

/// Returns `(Y, status, rounds, δ)`.
pub(super) fn solve(
    game: &Game,
    sys: &RowSystem,
    s: &BackwardSettings,
    traffic: &mut Traffic,
) -> (Vec<Vec<f64>>, Status, usize, f64) {
    let m = sys.sizes.len();
    let c = sys.c;
    let graph = &game.graph;
    let diameter = graph.diameter();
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
    // Ψ_i: column block i, entries (row robot ℓ, B_ℓi). Robot i receives B_ℓi from ℓ ∈ N_i.
    let psi: Vec<Vec<(usize, &Block)>> = (0..m)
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
        .collect();
    let delta = s.delta.unwrap_or_else(|| {
        // Each robot bounds ||Ψ_i||₂² ≤ ||Ψ_i||₁ ||Ψ_i||∞ locally; the network takes the max.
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
        let dmax = (0..m).map(|i| graph.neighbours(i).len()).max().unwrap_or(0) as f64;
        traffic.max_consensus(graph, diameter);
        1.0 / (psi_norm + 2.0 * dmax)
    });
    let eps_y = s.eps_y;
    // The paper initialises Y, Z randomly; zero is a valid (deterministic) choice.
    let mut y: Vec<Vec<f64>> = (0..m).map(|i| vec![0.0; sys.sizes[i] * c]).collect();
    let mut z: Vec<Vec<f64>> = (0..m).map(|_| vec![0.0; total * c]).collect();
    let mut v = vec![0.0; total * c];
    let mut status = Status::MaxIterations;
    let mut rounds = 0;
    // Rows of the whole system touched by robot i: its own and its neighbours'.
    while rounds < s.max_rounds {
        rounds += 1;
        let mut dy_max: f64 = 0.0;
        let mut new_z = Vec::with_capacity(m);
        let mut new_y = Vec::with_capacity(m);
        for i in 0..m {
            // v_i = −Σ_ℓ (Z_i − Z_ℓ) + Ψ_i Y_i − R_i (at i's rows)
            v.iter_mut()
                .zip(&z[i])
                .for_each(|(vv, zi)| *vv = -(graph.neighbours(i).len() as f64) * zi);
            for &l in graph.neighbours(i) {
                v.iter_mut().zip(&z[l]).for_each(|(vv, zl)| *vv += zl);
            }
            for &(l, b) in &psi[i] {
                let (o, n) = (offsets[l], sys.sizes[l]);
                let mut part = vec![0.0; n * c];
                b.mul_add(&y[i], c, &mut part, false);
                for col in 0..c {
                    let dst = &mut v[col * total + o..col * total + o + n];
                    dst.iter_mut()
                        .zip(&part[col * n..(col + 1) * n])
                        .for_each(|(d, p)| *d += p);
                }
            }
            let (oi, ni) = (offsets[i], sys.sizes[i]);
            for col in 0..c {
                let dst = &mut v[col * total + oi..col * total + oi + ni];
                dst.iter_mut()
                    .zip(&sys.rhs[i][col * ni..(col + 1) * ni])
                    .for_each(|(d, r)| *d -= r);
            }
            // Y_i ← Y_i − δ Ψ_iᵀ v_i (only the touched rows of v_i matter).
            let mut grad = vec![0.0; ni * c];
            for &(l, b) in &psi[i] {
                let (o, n) = (offsets[l], sys.sizes[l]);
                let mut vl = vec![0.0; n * c];
                for col in 0..c {
                    vl[col * n..(col + 1) * n]
                        .copy_from_slice(&v[col * total + o..col * total + o + n]);
                }
                b.mul_add(&vl, c, &mut grad, true);
            }
            let yi: Vec<f64> = y[i].iter().zip(&grad).map(|(a, g)| a - delta * g).collect();
            dy_max = yi
                .iter()
                .zip(&y[i])
                .fold(dy_max, |d, (a, b)| d.max((a - b).abs()));
            new_y.push(yi);
            new_z.push(
                z[i].iter()
                    .zip(&v)
                    .map(|(a, b)| a + delta * b)
                    .collect::<Vec<f64>>(),
            );
        }
        y = new_y;
        z = new_z;
        traffic.exchange(graph, |_| total * c);
        if !dy_max.is_finite() {
            status = Status::Diverged;
            break;
        }
        if let Some(eps) = eps_y {
            if dy_max < eps {
                traffic.max_consensus(graph, diameter);
                status = Status::Converged;
                break;
            }
        }
        if rounds % s.check_every == 0 {
            traffic.max_consensus(graph, diameter);
            let r = sys.relative_residual(&y);
            if r <= s.tol {
                status = Status::Converged;
                break;
            }
            if r.is_nan() || r >= 1e12 {
                status = Status::Diverged;
                break;
            }
        }
    }
    (y, status, rounds, delta)
}
