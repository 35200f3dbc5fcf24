//! Sparse LU of KKT matrices with faer, reusing the symbolic factorisation: the pattern of a
//! game's KKT matrix never changes, so ordering and symbolic analysis happen once.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::lu::{
    factorize_symbolic_lu, LuRef, LuSymbolicParams, NumericLu, SymbolicLu,
};
use faer::sparse::linalg::{SupernodalThreshold, SymbolicSupernodalParams};
use faer::sparse::{Pair, SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par};

/// faer's supernode amalgamation thresholds `(columns, fraction of zeros)` for joint KKT
/// matrices (see `SymbolicSupernodalParams::relax`), merging somewhat larger supernodes than faer's default
/// `[(4, 1.0), (16, 0.8), (48, 0.1), (∞, 0.05)]`: the KKT matrices' supernodes are small, and
/// dense kernels on merged ones cost less than the bookkeeping of many. Measured (callgrind,
/// 2026-12-21) over nine settings: quad6 learning iteration −6.2 % instructions (−10 to
/// −25 % time), grid +0.6 %, swap +0.7 % (then also in the robots' blocks, where it changed
/// the rounding of `quadrotor-line`'s cold best-response demonstrations).
const JOINT_SUPERNODE_RELAX: &[(usize, f64)] = &[(8, 1.0), (24, 0.8), (64, 0.2), (usize::MAX, 0.1)];

/// Why a factorisation failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FactorError {
    /// The matrix is (numerically) singular or has non-finite entries.
    Singular,
    /// The pattern could not be built (out of memory, bad indices).
    Pattern(String),
}

/// A sparse LU solver for matrices of one fixed pattern. The symbolic analysis (COLAMD
/// ordering and, for the supernodal variant, the elimination structure) and the scratch
/// factorisation memory are computed once in [`SparseLu::new`]; [`SparseLu::factor`] only does numbers.
pub struct SparseLu {
    n: usize,
    symbolic: SymbolicSparseColMat<usize>,
    /// Per stored entry in column order: the input entry and whether it is summed into
    /// the previous one (a duplicate).
    order: Vec<(usize, bool)>,
    /// The matrix's values in the pattern's column order (filled by each factorisation).
    values: Vec<f64>,
    lu_symbolic: SymbolicLu<usize>,
    numeric: NumericLu<usize, f64>,
    factored: bool,
    /// Numeric factorisations done so far.
    factorizations: usize,
    factor_scratch: MemBuffer,
}

impl SparseLu {
    /// Analyses the pattern of an `n × n` matrix given by its entries' rows and columns
    /// (duplicates are summed). Uses the supernodal factorisation, which keeps its
    /// structure between numeric factorisations (measured 2–4× faster than simplicial on
    /// KKT matrices of a few thousand unknowns).
    pub fn new(n: usize, rows: &[usize], cols: &[usize]) -> Result<Self, FactorError> {
        Self::with_variant(n, rows, cols, true)
    }

    /// As [`SparseLu::new`] for the joint KKT matrix of a whole team (newton, `direct`),
    /// with larger supernodes ([`JOINT_SUPERNODE_RELAX`]). The robots' own blocks keep
    /// faer's default: best-response's cold solves are sensitive to their rounding.
    pub fn joint(n: usize, rows: &[usize], cols: &[usize]) -> Result<Self, FactorError> {
        Self::build(n, rows, cols, true, Some(JOINT_SUPERNODE_RELAX))
    }

    /// As [`SparseLu::new`], choosing the supernodal (`true`) or simplicial variant.
    pub fn with_variant(
        n: usize,
        rows: &[usize],
        cols: &[usize],
        supernodal: bool,
    ) -> Result<Self, FactorError> {
        Self::build(n, rows, cols, supernodal, None)
    }

    /// The analysis; `relax`: supernode amalgamation thresholds (faer's default if `None`).
    fn build(
        n: usize,
        rows: &[usize],
        cols: &[usize],
        supernodal: bool,
        relax: Option<&'static [(usize, f64)]>,
    ) -> Result<Self, FactorError> {
        let idx: Vec<Pair<usize, usize>> = rows
            .iter()
            .zip(cols)
            .map(|(&r, &c)| Pair { row: r, col: c })
            .collect();
        let (symbolic, _) = SymbolicSparseColMat::try_new_from_indices(n, n, &idx)
            .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        let order = value_order(n, rows, cols);
        let params = LuSymbolicParams {
            supernodal_flop_ratio_threshold: if supernodal {
                SupernodalThreshold::FORCE_SUPERNODAL
            } else {
                SupernodalThreshold::FORCE_SIMPLICIAL
            },
            supernodal_params: SymbolicSupernodalParams { relax },
            ..Default::default()
        };
        let lu_symbolic = factorize_symbolic_lu(symbolic.as_ref(), params)
            .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        let factor_scratch = MemBuffer::try_new(
            lu_symbolic.factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default()),
        )
        .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        Ok(SparseLu {
            n,
            values: Vec::with_capacity(symbolic.row_idx().len()),
            symbolic,
            order,
            lu_symbolic,
            numeric: NumericLu::new(),
            factored: false,
            factorizations: 0,
            factor_scratch,
        })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Whether the last [`SparseLu::factor`] succeeded (its factors can be solved with).
    pub fn is_factored(&self) -> bool {
        self.factored
    }

    /// How many numeric factorisations this LU has done (for tests and benchmarks of
    /// the work saved).
    pub fn factorizations(&self) -> usize {
        self.factorizations
    }

    /// Numeric factorisation of the matrix with these values (in the order of the pattern
    /// given to [`SparseLu::new`]).
    pub fn factor(&mut self, vals: &[f64]) -> Result<(), FactorError> {
        self.factored = false;
        self.factorizations += 1;
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(FactorError::Singular);
        }
        if vals.len() != self.order.len() {
            return Err(FactorError::Pattern("wrong number of values".into()));
        }
        sum_in_order(&self.order, vals, &mut self.values);
        let mat = SparseColMatRef::new(self.symbolic.as_ref(), &self.values);
        self.lu_symbolic
            .factorize_numeric_lu::<f64>(
                &mut self.numeric,
                mat,
                Par::Seq,
                MemStack::new(&mut self.factor_scratch),
                Default::default(),
            )
            .map_err(|_| FactorError::Singular)?;
        self.factored = true;
        Ok(())
    }

    /// Solves `A x = b` in place for `k` right-hand sides stored column-major in `rhs`.
    /// Returns `Singular` if the result is not finite (a zero pivot).
    pub fn solve_in_place(&self, rhs: &mut [f64]) -> Result<(), FactorError> {
        self.solve_impl(rhs, false)
    }

    /// Solves `Aᵀ x = b` in place (column-major right-hand sides).
    pub fn solve_transpose_in_place(&self, rhs: &mut [f64]) -> Result<(), FactorError> {
        self.solve_impl(rhs, true)
    }

    /// The values `vals` (in the order of the pattern given to [`SparseLu::new`]) of another
    /// matrix of this pattern, duplicates summed, in this solver's column order: what
    /// [`SparseLu::residual`] multiplies with.
    pub fn compress(&self, vals: &[f64], out: &mut Vec<f64>) {
        sum_in_order(&self.order, vals, out);
    }

    /// `r ← r − M x` (or `r − Mᵀ x`) for the matrix `M` of this pattern with compressed
    /// values `m` ([`SparseLu::compress`]), and `scale ← scale + |M||x|` (the rounding
    /// scale of the product); one column of `n`.
    pub fn residual(
        &self,
        m: &[f64],
        x: &[f64],
        r: &mut [f64],
        scale: &mut [f64],
        transpose: bool,
    ) {
        let (ptr, idx) = (self.symbolic.col_ptr(), self.symbolic.row_idx());
        for j in 0..self.n {
            let (start, end) = (ptr[j], ptr[j + 1]);
            let (rows, vals) = (&idx[start..end], &m[start..end]);
            if transpose {
                let (mut acc, mut abs) = (0.0, 0.0);
                for (&i, &v) in rows.iter().zip(vals) {
                    let p = v * x[i];
                    acc += p;
                    abs += p.abs();
                }
                r[j] -= acc;
                scale[j] += abs;
            } else {
                let xj = x[j];
                for (&i, &v) in rows.iter().zip(vals) {
                    let p = v * xj;
                    r[i] -= p;
                    scale[i] += p.abs();
                }
            }
        }
    }

    /// `R ← R − M X` (or `R − Mᵀ X`) for `c` columns of `n` (column-major), as
    /// [`SparseLu::residual`] column by column (the same sums in the same order) but in
    /// one pass over `M`, with `X` and `R` held row-major in `work` (each entry of `M`
    /// then updates `c` adjacent numbers); no rounding scale.
    pub fn residual_columns(
        &self,
        m: &[f64],
        x: &[f64],
        r: &mut [f64],
        c: usize,
        transpose: bool,
        work: &mut (Vec<f64>, Vec<f64>),
    ) {
        let n = self.n;
        let (xt, rt) = work;
        for (buf, src) in [(&mut *xt, x), (&mut *rt, &*r)] {
            buf.clear();
            buf.resize(n * c, 0.0);
            for col in 0..c {
                for (k, &v) in src[col * n..(col + 1) * n].iter().enumerate() {
                    buf[k * c + col] = v;
                }
            }
        }
        let (ptr, idx) = (self.symbolic.col_ptr(), self.symbolic.row_idx());
        let mut acc = vec![0.0; c];
        for j in 0..n {
            let (start, end) = (ptr[j], ptr[j + 1]);
            let (rows, vals) = (&idx[start..end], &m[start..end]);
            if transpose {
                acc.iter_mut().for_each(|a| *a = 0.0);
                for (&i, &v) in rows.iter().zip(vals) {
                    let xi = &xt[i * c..(i + 1) * c];
                    acc.iter_mut().zip(xi).for_each(|(a, &xv)| *a += v * xv);
                }
                let rj = &mut rt[j * c..(j + 1) * c];
                rj.iter_mut().zip(&acc).for_each(|(rv, a)| *rv -= a);
            } else {
                let xj = &xt[j * c..(j + 1) * c];
                for (&i, &v) in rows.iter().zip(vals) {
                    let ri = &mut rt[i * c..(i + 1) * c];
                    ri.iter_mut().zip(xj).for_each(|(rv, &xv)| *rv -= v * xv);
                }
            }
        }
        for col in 0..c {
            for (k, v) in r[col * n..(col + 1) * n].iter_mut().enumerate() {
                *v = rt[k * c + col];
            }
        }
    }

    fn solve_impl(&self, rhs: &mut [f64], transpose: bool) -> Result<(), FactorError> {
        if !self.factored {
            return Err(FactorError::Singular);
        }
        if self.n == 0 {
            return Ok(());
        }
        let k = rhs.len() / self.n;
        let mut scratch =
            MemBuffer::try_new(self.lu_symbolic.solve_in_place_scratch::<f64>(k, Par::Seq))
                .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        let mat = MatMut::from_column_major_slice_mut(rhs, self.n, k);
        let lu = LuRef::new_unchecked(&self.lu_symbolic, &self.numeric);
        let stack = MemStack::new(&mut scratch);
        if transpose {
            lu.solve_transpose_in_place_with_conj(Conj::No, mat, Par::Seq, stack);
        } else {
            lu.solve_in_place_with_conj(Conj::No, mat, Par::Seq, stack);
        }
        if rhs.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(FactorError::Singular)
        }
    }
}

/// `vals` (input order) into `out` in the stored order `order` ([`value_order`]), each
/// duplicate summed into the entry before it.
fn sum_in_order(order: &[(usize, bool)], vals: &[f64], out: &mut Vec<f64>) {
    out.clear();
    for &(k, dup) in order {
        match out.last_mut() {
            Some(last) if dup => *last += vals[k],
            _ => out.push(vals[k]),
        }
    }
}

/// The order in which the entries `(rows[k], cols[k])` fill the compressed columns, with
/// duplicates marked: the same bucketing and sort as faer's `try_new_from_indices`, so that
/// duplicates are summed in the same order as by `SparseColMat::new_from_argsort` (and the
/// values are bit-identical) without copying the pattern for every factorisation.
fn value_order(n: usize, rows: &[usize], cols: &[usize]) -> Vec<(usize, bool)> {
    let mut start = vec![0usize; n + 1];
    for &c in cols {
        start[c + 1] += 1;
    }
    for c in 0..n {
        start[c + 1] += start[c];
    }
    let mut next = start.clone();
    let mut sorted = vec![0usize; cols.len()];
    for (k, &c) in cols.iter().enumerate() {
        sorted[next[c]] = k;
        next[c] += 1;
    }
    for w in start.windows(2) {
        sorted[w[0]..w[1]].sort_unstable_by_key(|&k| (rows[k], cols[k]));
    }
    let mut prev = (usize::MAX, usize::MAX);
    sorted
        .into_iter()
        .map(|k| {
            let at = (rows[k], cols[k]);
            let dup = at == prev;
            prev = at;
            (k, dup)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_summed_as_by_faer_itself() {
        // Many duplicates in scrambled order: the compressed values must be bit-identical
        // to faer's `new_from_argsort` (same summation order).
        let n = 7;
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..200usize {
            rows.push((k * 5 + k / 7) % n);
            cols.push((k * 3 + k / 11) % n);
            vals.push(1.0 / (k as f64 + 0.3) * if k % 3 == 0 { -1.0 } else { 1.0 });
        }
        let idx: Vec<Pair<usize, usize>> = rows
            .iter()
            .zip(&cols)
            .map(|(&row, &col)| Pair { row, col })
            .collect();
        let (sym, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &idx).unwrap();
        let faer_mat = faer::sparse::SparseColMat::new_from_argsort(sym, &argsort, &vals).unwrap();
        let mut lu = SparseLu::new(n, &rows, &cols).unwrap();
        let _ = lu.factor(&vals);
        assert_eq!(lu.values, faer_mat.val());
    }

    #[test]
    fn residual_columns_equal_the_column_by_column_residuals_bit_for_bit() {
        let n = 9;
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..60usize {
            rows.push((k * 5 + k / 7) % n);
            cols.push((k * 4 + k / 3) % n);
            vals.push((k as f64 * 0.37).sin() + if k % 4 == 0 { 2.0 } else { 0.0 });
        }
        let lu = SparseLu::new(n, &rows, &cols).unwrap();
        let mut m = Vec::new();
        lu.compress(&vals, &mut m);
        let c = 4;
        let x: Vec<f64> = (0..n * c).map(|k| (k as f64 * 0.91).cos()).collect();
        let b: Vec<f64> = (0..n * c).map(|k| (k as f64 * 0.53).sin()).collect();
        for transpose in [false, true] {
            let mut one = b.clone();
            let mut scale = vec![0.0; n];
            for col in 0..c {
                let span = col * n..(col + 1) * n;
                lu.residual(&m, &x[span.clone()], &mut one[span], &mut scale, transpose);
            }
            let mut all = b.clone();
            let mut work = (Vec::new(), Vec::new());
            lu.residual_columns(&m, &x, &mut all, c, transpose, &mut work);
            assert_eq!(one, all, "transpose = {transpose}");
            assert!(one.iter().zip(&b).any(|(r, b)| r != b));
        }
    }

    #[test]
    fn solves_and_transposes_a_small_nonsymmetric_system() {
        // A = [[4, 1, 0], [2, 5, 1], [0, 3, 6]] with a duplicate entry split in two.
        let rows = [0, 0, 1, 1, 1, 2, 2, 0];
        let cols = [0, 1, 0, 1, 2, 1, 2, 0];
        let vals = [3.0, 1.0, 2.0, 5.0, 1.0, 3.0, 6.0, 1.0];
        let mut lu = SparseLu::new(3, &rows, &cols).unwrap();
        lu.factor(&vals).unwrap();
        let mut b = vec![5.0, 8.0, 9.0]; // A·(1,1,1)
        lu.solve_in_place(&mut b).unwrap();
        b.iter().for_each(|v| assert!((v - 1.0).abs() < 1e-12));
        let mut bt = vec![6.0, 9.0, 7.0]; // Aᵀ·(1,1,1)
        lu.solve_transpose_in_place(&mut bt).unwrap();
        bt.iter().for_each(|v| assert!((v - 1.0).abs() < 1e-12));
        // Same pattern, new values: refactor reuses the symbolic analysis.
        let vals2: Vec<f64> = vals.iter().map(|v| 2.0 * v).collect();
        lu.factor(&vals2).unwrap();
        let mut b = vec![10.0, 16.0, 18.0];
        lu.solve_in_place(&mut b).unwrap();
        b.iter().for_each(|v| assert!((v - 1.0).abs() < 1e-12));
    }
}
