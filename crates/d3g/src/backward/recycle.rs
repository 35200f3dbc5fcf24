//! Better starts for `direct`'s refinement of many columns, recycled from its last solves.
//!
//! A learner solves `A_k X_k = B_k` at parameters that move a little at each iteration,
//! so the solutions move along a path. Refinement starts from the last solution `X_{k−1}`,
//! whose residual is the whole step `A_k (X_k − X_{k−1})`, and each refinement step
//! removes only a factor of about 10³ of it (quad6: 2 or 3 steps to the tolerance). The
//! last changes of the solution `E_j = X_j − X_{j−1}` span most of the next one, and
//! their images `F_j = A_j E_j` are known without a product: the residual of the previous
//! solution minus the final one. So the start `X_{k−1} + Σ_j β_j E_j`, with `β`
//! minimising `‖r − Σ_j β_j F_j‖₂` for `r = B_k − A_k X_{k−1}`, removes most of the step
//! before any solve (`A_j` for `A_k` costs only the matrix's small move times `E_j`).
//!
//! Per column, as each column moves on its own path. The least squares are fitted on a
//! sketch of the rows (every [`SKETCH_STRIDE`]-th), so that `r` is needed on those rows
//! only and the images are stored on them only: the full products would cost more than
//! the refinement steps they save. The start only changes how many steps refinement
//! takes: it still stops on the true residual.

use std::collections::VecDeque;

/// How many past changes a start combines. quad6 (201 learning iterations, 130 of them
/// refined): 8 changes leave 21 solves done at the start and 91 after one step, 3 changes
/// none and 86.
pub(super) const DEPTH: usize = 8;

/// The rows the least squares are fitted on: every this many.
pub(super) const SKETCH_STRIDE: usize = 8;

/// One column's `⟨F_j, F_l⟩` on the sketch.
type Gram = [[f64; DEPTH]; DEPTH];

/// The last changes of the solution of one system shape (side, columns, rows) with
/// their images on the sketch, and the start of the solve in progress.
#[derive(Default)]
pub(super) struct Recycled {
    /// `(side is transposed, columns, rows)` of the stored changes.
    shape: Option<(bool, usize, usize)>,
    /// The sketch's rows.
    rows: Vec<usize>,
    /// Newest first: `(E, F)`, `E` `n × c` and `F` `rows × c`, column-major. `E` is
    /// held in single precision: the start needs no more (refinement corrects it), and
    /// reading the changes is most of a start's cost.
    changes: VecDeque<(Vec<f32>, Vec<f64>)>,
    /// Per column, the Gram matrix of the stored images (in `changes`' order): each
    /// image's products are computed once, when it is recorded.
    gram: Vec<Gram>,
    /// The solve in progress: its previous solution and `B − A X_prev` on the sketch.
    prev: Vec<f64>,
    prev_residual: Vec<f64>,
    begun: bool,
}

impl Recycled {
    /// Forgets the stored changes (the next solve has no path to follow).
    pub(super) fn clear(&mut self) {
        self.changes.clear();
        self.begun = false;
    }

    /// The sketch's rows for a solve of the shape `(side is transposed, columns, rows)`;
    /// changes of another shape are forgotten.
    pub(super) fn rows_for(&mut self, shape: (bool, usize, usize)) -> &[usize] {
        if self.shape != Some(shape) {
            self.changes.clear();
            self.begun = false;
            self.shape = Some(shape);
            self.rows = (0..shape.2).step_by(SKETCH_STRIDE).collect();
        }
        &self.rows
    }

    /// Starts a solve (of the shape last given to [`Recycled::rows_for`]) whose previous
    /// solution is `x_prev`, with `r_prev` = `B − A x_prev` on the sketch's rows.
    pub(super) fn begin(&mut self, x_prev: &[f64], r_prev: &[f64]) {
        self.prev.clear();
        self.prev.extend_from_slice(x_prev);
        self.prev_residual.clear();
        self.prev_residual.extend_from_slice(r_prev);
        self.begun = true;
    }

    /// Whether a solve was begun and not yet finished.
    pub(super) fn begun(&self) -> bool {
        self.begun
    }

    /// Moves `x` (the previous solution on entry) to the recycled start, column by column:
    /// each column whose sketched residual is above `accept` gets `Σ_j β_j E_j` when that
    /// is estimated to at least halve its residual (else it stays).
    pub(super) fn extrapolate(&self, x: &mut [f64], accept: f64) {
        let s = self.rows.len();
        let n = self.shape.map_or(0, |(_, _, n)| n);
        if !self.begun || self.changes.is_empty() || n == 0 || s == 0 {
            return;
        }
        let m = self.changes.len();
        for (col, xc) in x.chunks_mut(n).enumerate() {
            let sk = col * s..(col + 1) * s;
            let r = &self.prev_residual[sk.clone()];
            let worst = super::blocks::inf_norm_or_nan(r);
            if worst.is_nan() || worst <= accept {
                continue;
            }
            let mut h = [0.0; DEPTH];
            for (j, (_, fj)) in self.changes.iter().enumerate() {
                h[j] = dot(&fj[sk.clone()], r);
            }
            let Some(beta) = least_squares(&self.gram[col], &h, m) else {
                continue;
            };
            // ‖r − Fβ‖² = ‖r‖² − hᵀβ at the least-squares solution.
            let r2 = dot(r, r);
            let left = r2 - (0..m).map(|j| h[j] * beta[j]).sum::<f64>();
            // (NaN: not worth it either.)
            if left.is_nan() || left > 0.25 * r2 {
                continue;
            }
            for (j, (ej, _)) in self.changes.iter().enumerate() {
                let b = beta[j];
                xc.iter_mut()
                    .zip(&ej[col * n..(col + 1) * n])
                    .for_each(|(v, &e)| *v += b * f64::from(e));
            }
        }
    }

    /// Ends the solve begun with the solution `x` and its residual `r = B − A x` (all
    /// rows): records the change `x − x_prev` and its image `r_prev − r` on the sketch.
    /// Nothing when none was begun; a number that is not finite forgets the path.
    pub(super) fn finish(&mut self, x: &[f64], r: &[f64]) {
        let n = self.shape.map_or(0, |(_, _, n)| n);
        if !std::mem::take(&mut self.begun) || x.len() != self.prev.len() || n == 0 {
            return;
        }
        if !crate::linalg::all_finite(x) || !crate::linalg::all_finite(r) {
            self.changes.clear();
            return;
        }
        let (mut e, mut f) = if self.changes.len() == DEPTH {
            self.changes.pop_back().expect("full")
        } else {
            Default::default()
        };
        e.clear();
        e.extend(x.iter().zip(&self.prev).map(|(a, b)| (a - b) as f32));
        let c = x.len() / n;
        f.clear();
        for col in 0..c {
            let rc = &r[col * n..(col + 1) * n];
            let pc = &self.prev_residual[col * self.rows.len()..];
            f.extend(self.rows.iter().zip(pc).map(|(&i, p)| p - rc[i]));
        }
        // The Gram matrices move one place on; the new image's products come first.
        let s = self.rows.len();
        self.gram.resize(c, [[0.0; DEPTH]; DEPTH]);
        let kept = self.changes.len();
        for (col, g) in self.gram.iter_mut().enumerate() {
            let sk = col * s..(col + 1) * s;
            let fc = &f[sk.clone()];
            for j in (0..kept).rev() {
                for l in (0..kept).rev() {
                    g[j + 1][l + 1] = g[j][l];
                }
            }
            g[0][0] = dot(fc, fc);
            for (l, (_, fl)) in self.changes.iter().enumerate() {
                g[0][l + 1] = dot(fc, &fl[sk.clone()]);
                g[l + 1][0] = g[0][l + 1];
            }
        }
        self.changes.push_front((e, f));
    }
}

/// `Σ a_i b_i` in four lanes (vectorised).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            lanes[k] += x[k] * y[k];
        }
    }
    lanes.iter().sum::<f64>() + tail
}

/// The `m` coefficients `β` of `g β = h` (`g` the Gram matrix of the `F_j`) by a Cholesky
/// factorisation that leaves out (β_j = 0) a direction nearly dependent on the ones
/// before it (its pivot at most 1e-10 of its norm²); `None` if nothing is left or a
/// number is not finite.
fn least_squares(g: &Gram, h: &[f64; DEPTH], m: usize) -> Option<[f64; DEPTH]> {
    let mut l = [[0.0; DEPTH]; DEPTH];
    let mut kept = [false; DEPTH];
    for j in 0..m {
        let mut d = g[j][j];
        for k in 0..j {
            if kept[k] {
                let mut v = g[j][k];
                for p in 0..k {
                    v -= l[j][p] * l[k][p];
                }
                l[j][k] = v / l[k][k];
                d -= l[j][k] * l[j][k];
            }
        }
        if d.is_finite() && g[j][j] > 0.0 && d > 1e-10 * g[j][j] {
            l[j][j] = d.sqrt();
            kept[j] = true;
        } else {
            (0..j).for_each(|k| l[j][k] = 0.0);
        }
    }
    if !kept.iter().take(m).any(|&k| k) {
        return None;
    }
    // L y = h, then Lᵀ β = y, over the kept directions.
    let mut y = [0.0; DEPTH];
    for j in (0..m).filter(|&j| kept[j]) {
        let s: f64 = (0..j).filter(|&k| kept[k]).map(|k| l[j][k] * y[k]).sum();
        y[j] = (h[j] - s) / l[j][j];
    }
    let mut beta = [0.0; DEPTH];
    for j in (0..m).rev().filter(|&j| kept[j]) {
        let s: f64 = (j + 1..m)
            .filter(|&k| kept[k])
            .map(|k| l[k][j] * beta[k])
            .sum();
        beta[j] = (y[j] - s) / l[j][j];
    }
    beta.iter().all(|b| b.is_finite()).then_some(beta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_squares_solves_the_normal_equations_and_leaves_out_a_dependent_direction() {
        // F = [f0, f1, 2·f0]: the third direction repeats the first.
        let f = [[1.0, 0.0, 2.0], [0.5, 1.0, 0.0], [2.0, 0.0, 4.0]];
        let r = [3.0, 1.0, 4.0];
        let mut g: Gram = [[0.0; DEPTH]; DEPTH];
        let mut h = [0.0; DEPTH];
        for j in 0..3 {
            for l in 0..3 {
                g[j][l] = dot(&f[j], &f[l]);
            }
            h[j] = dot(&f[j], &r);
        }
        let beta = least_squares(&g, &h, 3).unwrap();
        assert_eq!(beta[2], 0.0);
        for j in 0..2 {
            let gb: f64 = (0..2).map(|l| g[j][l] * beta[l]).sum();
            assert!((gb - h[j]).abs() < 1e-12, "row {j}: {gb} vs {}", h[j]);
        }
        assert!(least_squares(&[[0.0; DEPTH]; DEPTH], &[0.0; DEPTH], 3).is_none());
    }

    /// `A = diag(1, 2, …)` on `n` rows, `c` columns; solutions on the line
    /// `X_k = X_0 + k·D`, `B_k = A X_k`.
    struct Line {
        n: usize,
        x0: Vec<f64>,
        d: Vec<f64>,
    }

    impl Line {
        fn x(&self, k: f64) -> Vec<f64> {
            self.x0
                .iter()
                .zip(&self.d)
                .map(|(x, d)| x + k * d)
                .collect()
        }
        fn a_times(&self, x: &[f64]) -> Vec<f64> {
            x.iter()
                .enumerate()
                .map(|(i, v)| v * (1 + i % self.n) as f64)
                .collect()
        }
        /// `B_k − A x` on the sketch's rows.
        fn sketch(&self, rows: &[usize], k: f64, x: &[f64]) -> Vec<f64> {
            let (b, ax) = (self.a_times(&self.x(k)), self.a_times(x));
            let c = x.len() / self.n;
            (0..c)
                .flat_map(|col| rows.iter().map(move |&i| col * self.n + i))
                .map(|q| b[q] - ax[q])
                .collect()
        }
    }

    #[test]
    fn a_start_on_the_path_of_the_last_solutions_lands_on_the_next_one() {
        let (n, c) = (20, 2);
        let line = Line {
            n,
            x0: (0..n * c).map(|i| (i as f64 * 0.37).sin()).collect(),
            d: (0..n * c).map(|i| (i as f64 * 0.11).cos() * 1e-2).collect(),
        };
        let shape = (false, c, n);
        let mut rec = Recycled::default();
        let rows = rec.rows_for(shape).to_vec();
        assert_eq!(rows, vec![0, 8, 16]);
        // Solve 1 went from X_0 to X_1 (its final residual zero).
        let (x0, x1, x2) = (line.x(0.0), line.x(1.0), line.x(2.0));
        rec.begin(&x0, &line.sketch(&rows, 1.0, &x0));
        rec.finish(&x1, &vec![0.0; n * c]);
        // Solve 2 starts from X_1 and lands on X_2 before any step.
        let mut x = x1.clone();
        rec.begin(&x1, &line.sketch(&rows, 2.0, &x1));
        rec.extrapolate(&mut x, 1e-14);
        for (v, w) in x.iter().zip(&x2) {
            assert!((v - w).abs() < 1e-7, "{v} vs {w}");
        }
        // A column already at `accept` stays where it was.
        let mut y = x1.clone();
        rec.extrapolate(&mut y, 1.0);
        assert_eq!(y, x1);
        // Another shape forgets the path: the start stays.
        rec.finish(&x2, &vec![0.0; n * c]);
        let rows = rec.rows_for((true, c, n)).to_vec();
        rec.begin(&x2, &line.sketch(&rows, 3.0, &x2));
        let mut z = x2.clone();
        rec.extrapolate(&mut z, 1e-14);
        assert_eq!(z, x2);
    }

    #[test]
    fn a_change_that_is_not_finite_forgets_the_path() {
        let (n, c) = (8, 1);
        let mut rec = Recycled::default();
        let rows = rec.rows_for((false, c, n)).to_vec();
        let x0 = vec![1.0; n];
        rec.begin(&x0, &vec![1.0; rows.len()]);
        let mut bad = vec![2.0; n];
        bad[3] = f64::NAN;
        rec.finish(&bad, &vec![0.0; n]);
        assert!(rec.changes.is_empty());
        assert!(!rec.begun());
    }
}
