//! Sparse LU of KKT matrices with faer, reusing the symbolic factorisation: the pattern of a
//! game's KKT matrix never changes, so ordering and symbolic analysis happen once.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::perm::PermRef;
use faer::sparse::linalg::lu::supernodal::{self, SupernodalLu, SymbolicSupernodalLu};
use faer::sparse::linalg::lu::{
    factorize_symbolic_lu, LuRef, LuSymbolicParams, NumericLu, SymbolicLu,
};
use faer::sparse::linalg::qr;
use faer::sparse::linalg::{SupernodalThreshold, SymbolicSupernodalParams};
use faer::sparse::{Pair, SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par};
use std::sync::{Mutex, OnceLock};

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

/// A sparse LU solver for matrices of one fixed pattern. The symbolic analysis (column
/// ordering and, for the supernodal variant, the elimination structure) and the scratch
/// factorisation memory are computed once in [`SparseLu::new`]; [`SparseLu::factor`] only does numbers.
pub struct SparseLu {
    n: usize,
    symbolic: SymbolicSparseColMat<usize>,
    /// The pattern by rows, with each entry's position in `symbolic`'s column order: the
    /// residuals `r − M x` sum each row's products before subtracting them, as `r − Mᵀ x`
    /// does over columns (fewer stores, and the same loop for both sides). Made at the
    /// first such residual: most LUs (a robot's own blocks) never take one, and at 1024
    /// robots the copies were 9 % of the peak heap.
    by_rows: OnceLock<(SymbolicSparseColMat<usize>, Vec<usize>)>,
    /// Per stored entry in column order: the input entry and whether it is summed into
    /// the previous one (a duplicate).
    order: Vec<(usize, bool)>,
    /// The matrix's values in the pattern's column order (filled by each factorisation).
    values: Vec<f64>,
    engine: Engine,
    factored: bool,
    /// Numeric factorisations done so far.
    factorizations: usize,
    factor_scratch: MemBuffer,
    /// The solves' scratch buffers, kept between solves (a fresh one per solve costs page
    /// faults for many columns: quad6's 18 columns of 2 436 rows, 4 % of a learning
    /// iteration), each with the column count it was made for: one per solve running at
    /// once (threads solving groups of columns with the same factors).
    solve_scratch: Mutex<Vec<(usize, MemBuffer)>>,
}

impl SparseLu {
    /// Analyses the pattern of an `n × n` matrix given by its entries' rows and columns
    /// (duplicates are summed). Uses the supernodal factorisation, which keeps its
    /// structure between numeric factorisations (measured 2–4× faster than simplicial on
    /// KKT matrices of a few thousand unknowns).
    pub fn new(n: usize, rows: &[usize], cols: &[usize]) -> Result<Self, FactorError> {
        Self::build(n, rows, cols, true)
    }

    /// As [`SparseLu::new`] for the joint KKT matrix of a whole team (newton, `direct`):
    /// supernodal, with the columns eliminated in the order `column_order` (position k →
    /// column; e.g. [`Layout::stage_order`](crate::game::Layout::stage_order)) instead of
    /// COLAMD's, and larger supernodes ([`JOINT_SUPERNODE_RELAX`]). The robots' own blocks
    /// keep COLAMD and faer's default supernodes: best-response's cold solves are sensitive
    /// to their rounding. `Pattern` if `column_order` is not a permutation of `0..n`.
    pub fn joint(
        n: usize,
        rows: &[usize],
        cols: &[usize],
        column_order: &[usize],
    ) -> Result<Self, FactorError> {
        let (symbolic, order) = pattern(n, rows, cols)?;
        let ordered = Ordered::analyse(&symbolic, column_order, JOINT_SUPERNODE_RELAX)?;
        let factor_scratch = scratch(supernodal::factorize_supernodal_numeric_lu_scratch::<
            usize,
            f64,
        >(&ordered.symbolic, Default::default()))?;
        Ok(SparseLu {
            n,
            values: Vec::with_capacity(symbolic.row_idx().len()),
            by_rows: OnceLock::new(),
            symbolic,
            order,
            engine: Engine::Ordered(Box::new(ordered)),
            factored: false,
            factorizations: 0,
            factor_scratch,
            solve_scratch: empty_scratch(),
        })
    }

    /// As [`SparseLu::new`], choosing the supernodal (`true`) or simplicial variant.
    pub fn with_variant(
        n: usize,
        rows: &[usize],
        cols: &[usize],
        supernodal: bool,
    ) -> Result<Self, FactorError> {
        Self::build(n, rows, cols, supernodal)
    }

    /// faer's own analysis (COLAMD), supernodal with faer's default supernodes or simplicial.
    fn build(
        n: usize,
        rows: &[usize],
        cols: &[usize],
        supernodal: bool,
    ) -> Result<Self, FactorError> {
        let (symbolic, order) = pattern(n, rows, cols)?;
        let params = LuSymbolicParams {
            supernodal_flop_ratio_threshold: if supernodal {
                SupernodalThreshold::FORCE_SUPERNODAL
            } else {
                SupernodalThreshold::FORCE_SIMPLICIAL
            },
            ..Default::default()
        };
        let lu_symbolic =
            factorize_symbolic_lu(symbolic.as_ref(), params).map_err(pattern_error)?;
        let factor_scratch =
            scratch(lu_symbolic.factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default()))?;
        Ok(SparseLu {
            n,
            values: Vec::with_capacity(symbolic.row_idx().len()),
            by_rows: OnceLock::new(),
            symbolic,
            order,
            engine: Engine::Colamd(Box::new((lu_symbolic, NumericLu::new()))),
            factored: false,
            factorizations: 0,
            factor_scratch,
            solve_scratch: empty_scratch(),
        })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Entries of the pattern given to [`SparseLu::new`] (duplicates counted): how many
    /// values [`SparseLu::factor`] and [`SparseLu::compress`] take.
    pub fn entries(&self) -> usize {
        self.order.len()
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
        let stack = MemStack::new(&mut self.factor_scratch);
        let ok = match &mut self.engine {
            Engine::Colamd(faer_lu) => {
                let (symbolic, numeric) = &mut **faer_lu;
                symbolic
                    .factorize_numeric_lu::<f64>(numeric, mat, Par::Seq, stack, Default::default())
                    .is_ok()
            }
            Engine::Ordered(o) => o.factor(mat, stack),
        };
        if !ok {
            return Err(FactorError::Singular);
        }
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
    /// Panics if `vals` has fewer than [`SparseLu::entries`] values.
    pub fn compress(&self, vals: &[f64], out: &mut Vec<f64>) {
        sum_in_order(&self.order, vals, out);
    }

    /// The values of the matrix last given to [`SparseLu::factor`], as
    /// [`SparseLu::compress`] gives them (what the residuals multiply with).
    pub fn factored_values(&self) -> &[f64] {
        &self.values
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
        let (ptr, idx, at) = self.summed_by(transpose);
        for j in 0..self.n {
            let (mut acc, mut abs) = (0.0, 0.0);
            for k in ptr[j]..ptr[j + 1] {
                let p = m[at(k)] * x[idx[k]];
                acc += p;
                abs += p.abs();
            }
            r[j] -= acc;
            scale[j] += abs;
        }
    }

    /// `‖M‖∞` (or `‖Mᵀ‖∞`), the largest absolute row sum, for the matrix `M` of this
    /// pattern with compressed values `m`.
    pub fn inf_norm(&self, m: &[f64], transpose: bool) -> f64 {
        let (ptr, _, at) = self.summed_by(transpose);
        (0..self.n)
            .map(|j| (ptr[j]..ptr[j + 1]).map(|k| m[at(k)].abs()).sum::<f64>())
            .fold(0.0, |a: f64, s| {
                // NaN-aware (`f64::max` would drop a NaN met earlier).
                if a.is_nan() || s.is_nan() {
                    f64::NAN
                } else {
                    a.max(s)
                }
            })
    }

    /// The pattern that sums `M x`'s (or `Mᵀ x`'s) entries: for entry `j` of the product,
    /// `k` in `ptr[j]..ptr[j + 1]` multiplies `m[at(k)]` by `x[idx[k]]`.
    fn summed_by(&self, transpose: bool) -> (&[usize], &[usize], impl Fn(usize) -> usize + '_) {
        let (pattern, from) = if transpose {
            (&self.symbolic, None)
        } else {
            let (pattern, from) = self
                .by_rows
                .get_or_init(|| transpose_pattern(&self.symbolic));
            (pattern, Some(from))
        };
        let at = move |k: usize| from.map_or(k, |f| f[k]);
        (pattern.col_ptr(), pattern.row_idx(), at)
    }

    /// `R ← R − M X` (or `R − Mᵀ X`) for `c` columns of `n` (column-major), as
    /// [`SparseLu::residual`] column by column (the same sums in the same order) but in
    /// one pass over `M`, with `X` held row-major in `work` (each entry of `M` then
    /// updates `c` adjacent sums); no rounding scale.
    pub fn residual_columns(
        &self,
        m: &[f64],
        x: &[f64],
        r: &mut [f64],
        c: usize,
        transpose: bool,
        work: &mut Vec<f64>,
    ) {
        self.residual_columns_impl(m, x, r, None, c, transpose, work);
    }

    /// [`SparseLu::residual_columns`] that also adds `|M||X|` to `scale` (column-major, as
    /// `R`), as [`SparseLu::residual`] does column by column (bit for bit).
    #[allow(clippy::too_many_arguments)]
    pub fn residual_columns_scaled(
        &self,
        m: &[f64],
        x: &[f64],
        r: &mut [f64],
        scale: &mut [f64],
        c: usize,
        transpose: bool,
        work: &mut Vec<f64>,
    ) {
        self.residual_columns_impl(m, x, r, Some(scale), c, transpose, work);
    }

    #[allow(clippy::too_many_arguments)]
    fn residual_columns_impl(
        &self,
        m: &[f64],
        x: &[f64],
        r: &mut [f64],
        mut scale: Option<&mut [f64]>,
        c: usize,
        transpose: bool,
        work: &mut Vec<f64>,
    ) {
        let n = self.n;
        let (ptr, idx, at) = self.summed_by(transpose);
        let xt = work;
        // Up to `MAX_LANES` columns at once, their rows of X adjacent (row-major), so that
        // each row's sums stay in registers.
        for c0 in (0..c).step_by(MAX_LANES) {
            let w = (c - c0).min(MAX_LANES);
            xt.clear();
            xt.resize(n * w, 0.0);
            for l in 0..w {
                let col = &x[(c0 + l) * n..(c0 + l + 1) * n];
                for (k, &v) in col.iter().enumerate() {
                    xt[k * w + l] = v;
                }
            }
            let product = Product {
                ptr,
                idx,
                at: &at,
                m,
                xt,
            };
            let r = &mut r[c0 * n..(c0 + w) * n];
            macro_rules! lanes {
                ($($w:literal)*) => {
                    match (w, scale.as_deref_mut()) {
                        $(
                            ($w, Some(s)) => {
                                let scale = &mut s[c0 * n..(c0 + w) * n];
                                subtract_products_fastest::<$w, true, _>(&product, Columns { r, scale, n })
                            }
                            ($w, None) => {
                                let scale = &mut [];
                                subtract_products_fastest::<$w, false, _>(&product, Columns { r, scale, n })
                            }
                        )*
                        _ => unreachable!("at most MAX_LANES columns"),
                    }
                };
            }
            lanes!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
        }
    }

    /// Scratch of a solve (either side) of `k` columns.
    fn solve_scratch_req(&self, k: usize) -> StackReq {
        match &self.engine {
            Engine::Colamd(faer_lu) => StackReq::any_of(&[
                faer_lu.0.solve_in_place_scratch::<f64>(k, Par::Seq),
                faer_lu
                    .0
                    .solve_transpose_in_place_scratch::<f64>(k, Par::Seq),
            ]),
            Engine::Ordered(_) => StackReq::any_of(&[
                supernodal::solve_in_place_scratch::<usize, f64>(self.n, k, Par::Seq),
                supernodal::solve_transpose_in_place_scratch::<usize, f64>(self.n, k, Par::Seq),
            ]),
        }
    }

    fn solve_impl(&self, rhs: &mut [f64], transpose: bool) -> Result<(), FactorError> {
        if !self.factored {
            return Err(FactorError::Singular);
        }
        if self.n == 0 {
            return Ok(());
        }
        let (n, k) = (self.n, rhs.len() / self.n);
        let mat = MatMut::from_column_major_slice_mut(rhs, n, k);
        let pool = || self.solve_scratch.lock().unwrap_or_else(|e| e.into_inner());
        let mut kept = match pool().pop() {
            Some(kept) if kept.0 >= k => kept,
            _ => (k, scratch(self.solve_scratch_req(k))?),
        };
        let stack = MemStack::new(&mut kept.1);
        match &self.engine {
            Engine::Colamd(faer_lu) => {
                let (symbolic, numeric) = &**faer_lu;
                let lu = LuRef::new_unchecked(symbolic, numeric);
                if transpose {
                    lu.solve_transpose_in_place_with_conj(Conj::No, mat, Par::Seq, stack);
                } else {
                    lu.solve_in_place_with_conj(Conj::No, mat, Par::Seq, stack);
                }
            }
            Engine::Ordered(o) => {
                let (row, col) = (o.row_perm(), o.col_perm());
                if transpose {
                    o.numeric.solve_transpose_in_place_with_conj(
                        row,
                        col,
                        Conj::No,
                        mat,
                        Par::Seq,
                        stack,
                    );
                } else {
                    o.numeric
                        .solve_in_place_with_conj(row, col, Conj::No, mat, Par::Seq, stack);
                }
            }
        }
        pool().push(kept);
        if all_finite(rhs) {
            Ok(())
        } else {
            Err(FactorError::Singular)
        }
    }
}

/// How the factors are computed and held.
enum Engine {
    /// faer's own analysis: COLAMD column ordering.
    Colamd(Box<(SymbolicLu<usize>, NumericLu<usize, f64>)>),
    /// faer's supernodal LU with the caller's column ordering.
    Ordered(Box<Ordered>),
}

/// A supernodal LU with a given column ordering: faer's `SymbolicLu` always orders by
/// COLAMD, so this holds the pieces it would (the permutations, the supernodal structure
/// of `AᵀA`'s Cholesky factor, and `Aᵀ`, which the numeric factorisation reads).
struct Ordered {
    col_fwd: Vec<usize>,
    col_inv: Vec<usize>,
    symbolic: SymbolicSupernodalLu<usize>,
    numeric: SupernodalLu<usize, f64>,
    row_fwd: Vec<usize>,
    row_inv: Vec<usize>,
    /// The pattern of `Aᵀ`; per stored entry of it, the position of that entry in `A`'s
    /// values; and its values (refilled by each factorisation).
    transposed: SymbolicSparseColMat<usize>,
    from_a: Vec<usize>,
    transposed_values: Vec<f64>,
}

impl Ordered {
    /// The symbolic analysis of the pattern `a` with columns eliminated in the order
    /// `column_order` (position k → column), as faer's `factorize_symbolic_lu` does it
    /// after COLAMD.
    fn analyse(
        a: &SymbolicSparseColMat<usize>,
        column_order: &[usize],
        relax: &'static [(usize, f64)],
    ) -> Result<Self, FactorError> {
        let n = a.ncols();
        let col_fwd = column_order.to_vec();
        let mut col_inv = vec![usize::MAX; n];
        if col_fwd.len() != n {
            return Err(FactorError::Pattern(format!(
                "a column order of {} entries for {n} columns",
                col_fwd.len()
            )));
        }
        for (k, &j) in col_fwd.iter().enumerate() {
            if j >= n || col_inv[j] != usize::MAX {
                return Err(FactorError::Pattern(
                    "the column order is not a permutation".into(),
                ));
            }
            col_inv[j] = k;
        }
        let (transposed, from_a) = transpose_pattern(a);
        let nnz = a.row_idx().len();
        let mut buf = scratch(StackReq::any_of(&[
            qr::col_etree_scratch::<usize>(n, n),
            qr::postorder_scratch::<usize>(n),
            qr::column_counts_aat_scratch::<usize>(n, n),
            supernodal::factorize_supernodal_symbolic_lu_scratch::<usize>(n, n),
        ]))?;
        let stack = MemStack::new(&mut buf);
        let col = PermRef::new_checked(&col_fwd, &col_inv, n);
        let (mut etree, mut post) = (vec![0usize; n], vec![0usize; n]);
        let (mut counts, mut min_col) = (vec![0usize; n], vec![0usize; n]);
        let etree = qr::col_etree(a.as_ref(), Some(col), &mut etree, stack);
        qr::postorder(&mut post, etree, stack);
        qr::column_counts_ata(
            &mut counts,
            &mut min_col,
            transposed.as_ref(),
            Some(col),
            etree,
            &post,
            stack,
        );
        let symbolic = supernodal::factorize_supernodal_symbolic_lu(
            a.as_ref(),
            Some(col),
            &min_col,
            etree,
            &counts,
            stack,
            SymbolicSupernodalParams { relax: Some(relax) },
        )
        .map_err(pattern_error)?;
        Ok(Ordered {
            col_fwd,
            col_inv,
            symbolic,
            numeric: SupernodalLu::new(),
            row_fwd: vec![0; n],
            row_inv: vec![0; n],
            transposed,
            from_a,
            transposed_values: vec![0.0; nnz],
        })
    }

    /// Numeric factorisation of `a` (this pattern); `false` if it failed (singular).
    fn factor(&mut self, a: SparseColMatRef<'_, usize, f64>, stack: &mut MemStack) -> bool {
        let vals = a.val();
        for (t, &p) in self.transposed_values.iter_mut().zip(&self.from_a) {
            *t = vals[p];
        }
        let at = SparseColMatRef::new(self.transposed.as_ref(), &self.transposed_values);
        let n = self.col_fwd.len();
        let col = PermRef::new_checked(&self.col_fwd, &self.col_inv, n);
        supernodal::factorize_supernodal_numeric_lu(
            &mut self.row_fwd,
            &mut self.row_inv,
            &mut self.numeric,
            a,
            at,
            col,
            &self.symbolic,
            Par::Seq,
            stack,
            Default::default(),
        )
        .is_ok()
    }

    fn row_perm(&self) -> PermRef<'_, usize> {
        PermRef::new_checked(&self.row_fwd, &self.row_inv, self.row_fwd.len())
    }

    fn col_perm(&self) -> PermRef<'_, usize> {
        PermRef::new_checked(&self.col_fwd, &self.col_inv, self.col_fwd.len())
    }
}

/// Most columns of [`SparseLu::residual_columns`] summed in one pass over the matrix.
const MAX_LANES: usize = 16;

/// What a pass of [`SparseLu::residual_columns`] multiplies: entry `j` of the product sums
/// `m[at(k)] · X[idx[k]]` over `k` in `ptr[j]..ptr[j + 1]`, `X` row-major in `xt`.
struct Product<'a, F: Fn(usize) -> usize> {
    ptr: &'a [usize],
    idx: &'a [usize],
    at: &'a F,
    m: &'a [f64],
    xt: &'a [f64],
}

/// The columns of `R` a pass updates (column-major, `n` rows) and of its rounding scale
/// (empty without one).
struct Columns<'a> {
    r: &'a mut [f64],
    scale: &'a mut [f64],
    n: usize,
}

/// [`subtract_products`] with the widest vectors this processor has (AVX's four numbers
/// instead of SSE2's two; no fused multiply-adds, so the same bits).
fn subtract_products_fastest<const W: usize, const SCALED: bool, F: Fn(usize) -> usize>(
    p: &Product<'_, F>,
    out: Columns<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        #[target_feature(enable = "avx")]
        fn with_avx<const W: usize, const SCALED: bool, F: Fn(usize) -> usize>(
            p: &Product<'_, F>,
            out: Columns<'_>,
        ) {
            subtract_products::<W, SCALED, F>(p, out)
        }
        // SAFETY: the processor has AVX (checked above).
        return unsafe { with_avx::<W, SCALED, F>(p, out) };
    }
    subtract_products::<W, SCALED, F>(p, out)
}

/// `R ← R − M X` (and with `SCALED`, `scale ← scale + |M||X|`) for `W` columns: each
/// entry of the product summed from zero in the order of `p`, then subtracted, as
/// [`SparseLu::residual`] does one column at a time.
#[inline(always)]
fn subtract_products<const W: usize, const SCALED: bool, F: Fn(usize) -> usize>(
    p: &Product<'_, F>,
    out: Columns<'_>,
) {
    let (rows, _) = p.xt.as_chunks::<W>();
    let n = out.n;
    for j in 0..n {
        let (mut sum, mut abs) = ([0.0; W], [0.0; W]);
        for k in p.ptr[j]..p.ptr[j + 1] {
            let (v, x) = (p.m[(p.at)(k)], &rows[p.idx[k]]);
            for l in 0..W {
                let product = v * x[l];
                sum[l] += product;
                if SCALED {
                    abs[l] += product.abs();
                }
            }
        }
        for l in 0..W {
            out.r[l * n + j] -= sum[l];
            if SCALED {
                out.scale[l * n + j] += abs[l];
            }
        }
    }
}

/// The pattern of `Aᵀ` (rows sorted in each column) and, per stored entry of it, the
/// position of the same entry in `A`'s stored values.
fn transpose_pattern(a: &SymbolicSparseColMat<usize>) -> (SymbolicSparseColMat<usize>, Vec<usize>) {
    let (m, n) = (a.nrows(), a.ncols());
    let (ptr, idx) = (a.col_ptr(), a.row_idx());
    let t_ptr = bucket_starts(idx, m);
    let mut next = t_ptr.clone();
    let (mut t_idx, mut from_a) = (vec![0usize; idx.len()], vec![0usize; idx.len()]);
    for j in 0..n {
        for p in ptr[j]..ptr[j + 1] {
            let q = next[idx[p]];
            next[idx[p]] += 1;
            t_idx[q] = j;
            from_a[q] = p;
        }
    }
    (
        SymbolicSparseColMat::new_checked(n, m, t_ptr, None, t_idx),
        from_a,
    )
}

/// Per stored entry in column order: the input entry and whether it is summed into the
/// previous one (see [`value_order`]).
type ValueOrder = Vec<(usize, bool)>;

/// Where each of the buckets `0..n` starts when `keys` are sorted into them (a counting
/// sort's prefix sums; `n + 1` entries, the last one `keys.len()`).
fn bucket_starts(keys: &[usize], n: usize) -> Vec<usize> {
    let mut start = vec![0usize; n + 1];
    for &k in keys {
        start[k + 1] += 1;
    }
    for k in 0..n {
        start[k + 1] += start[k];
    }
    start
}

/// The compressed pattern of the entries (duplicates summed) and the order in which the
/// input values are summed into it.
fn pattern(
    n: usize,
    rows: &[usize],
    cols: &[usize],
) -> Result<(SymbolicSparseColMat<usize>, ValueOrder), FactorError> {
    let idx: Vec<Pair<usize, usize>> = rows
        .iter()
        .zip(cols)
        .map(|(&r, &c)| Pair { row: r, col: c })
        .collect();
    let (symbolic, _) =
        SymbolicSparseColMat::try_new_from_indices(n, n, &idx).map_err(pattern_error)?;
    Ok((symbolic, value_order(n, rows, cols)))
}

/// Whether every number is finite: `x · 0` is zero for a finite `x` and NaN otherwise, and
/// a sum of them in eight lanes vectorises (a short-circuiting test does not).
pub(crate) fn all_finite(v: &[f64]) -> bool {
    let mut lanes = [0.0f64; 8];
    let chunks = v.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (s, x) in lanes.iter_mut().zip(c) {
            *s += x * 0.0;
        }
    }
    let tail_sum: f64 = tail.iter().map(|x| x * 0.0).sum();
    (lanes.iter().sum::<f64>() + tail_sum).is_finite()
}

/// No solve scratch yet.
fn empty_scratch() -> Mutex<Vec<(usize, MemBuffer)>> {
    Mutex::new(Vec::new())
}

fn scratch(req: StackReq) -> Result<MemBuffer, FactorError> {
    MemBuffer::try_new(req).map_err(pattern_error)
}

fn pattern_error(e: impl std::fmt::Debug) -> FactorError {
    FactorError::Pattern(format!("{e:?}"))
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
    let start = bucket_starts(cols, n);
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

/// Whether `a` and `b` hold the same numbers bit for bit (NaNs and signed zeros included):
/// a cache of results computed from `a` is then valid for `b`. Eight numbers at a time
/// without an early exit inside a chunk, so that the comparison vectorises.
pub(crate) fn same_bits(a: &[f64], b: &[f64]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tails_equal = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .all(|(x, y)| x.to_bits() == y.to_bits());
    tails_equal
        && ca.zip(cb).all(|(x, y)| {
            x.iter()
                .zip(y)
                .fold(0u64, |d, (p, q)| d | (p.to_bits() ^ q.to_bits()))
                == 0
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_bits_tells_signed_zeros_and_nans_apart_at_every_position() {
        let a: Vec<f64> = (0..19).map(|k| k as f64 * 0.25).collect();
        assert!(same_bits(&a, &a.clone()));
        assert!(!same_bits(&a, &a[..18]));
        for k in 0..a.len() {
            let mut b = a.clone();
            b[k] = if a[k] == 0.0 {
                -0.0
            } else {
                a[k] + a[k] * f64::EPSILON
            };
            assert!(!same_bits(&a, &b), "entry {k}");
            b[k] = f64::NAN;
            assert!(!same_bits(&a, &b), "entry {k}");
        }
        let nan = [f64::NAN; 9];
        assert!(same_bits(&nan, &nan));
    }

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
        // What `direct` multiplies its residuals with: the same as compressing anew.
        let mut compressed = Vec::new();
        lu.compress(&vals, &mut compressed);
        assert_eq!(lu.factored_values(), &compressed[..]);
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
        // One column, several, and more than one pass takes (`MAX_LANES`).
        for (c, transpose) in [1, 4, 9, 17]
            .into_iter()
            .flat_map(|c| [(c, false), (c, true)])
        {
            let x: Vec<f64> = (0..n * c).map(|k| (k as f64 * 0.91).cos()).collect();
            let b: Vec<f64> = (0..n * c).map(|k| (k as f64 * 0.53).sin()).collect();
            let mut one = b.clone();
            let mut scale = vec![0.0; n];
            for col in 0..c {
                let span = col * n..(col + 1) * n;
                lu.residual(&m, &x[span.clone()], &mut one[span], &mut scale, transpose);
            }
            let mut all = b.clone();
            let mut work = Vec::new();
            lu.residual_columns(&m, &x, &mut all, c, transpose, &mut work);
            assert_eq!(one, all, "c = {c}, transpose = {transpose}");
            assert!(one.iter().zip(&b).any(|(r, b)| r != b));
            // With the rounding scale, starting from |B| (as `refine`).
            let mut one = b.clone();
            let mut one_scale: Vec<f64> = b.iter().map(|v| v.abs()).collect();
            for col in 0..c {
                let span = col * n..(col + 1) * n;
                let (r, sc) = (&mut one[span.clone()], &mut one_scale[span.clone()]);
                lu.residual(&m, &x[span], r, sc, transpose);
            }
            let mut all = b.clone();
            let mut all_scale: Vec<f64> = b.iter().map(|v| v.abs()).collect();
            lu.residual_columns_scaled(&m, &x, &mut all, &mut all_scale, c, transpose, &mut work);
            assert_eq!(one, all, "scaled, c = {c}, transpose = {transpose}");
            assert_eq!(
                one_scale, all_scale,
                "scale, c = {c}, transpose = {transpose}"
            );
        }
    }

    /// A nonsymmetric n × n test matrix with duplicates: a band plus scattered entries,
    /// diagonally dominant so that every ordering factorises it.
    fn scattered(n: usize) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            for (j, v) in [(i, 8.0), ((i + 1) % n, -1.5), ((i * 7 + 3) % n, 0.7)] {
                rows.push(i);
                cols.push(j);
                vals.push(v + 0.01 * (i as f64 * 0.3 + j as f64).sin());
            }
            rows.push((i * 5 + 1) % n);
            cols.push(i);
            vals.push(-0.9);
        }
        (rows, cols, vals)
    }

    #[test]
    fn a_given_column_order_solves_as_colamd_does() {
        let n = 41;
        let (rows, cols, vals) = scattered(n);
        let mut colamd = SparseLu::new(n, &rows, &cols).unwrap();
        colamd.factor(&vals).unwrap();
        let natural: Vec<usize> = (0..n).collect();
        let reversed: Vec<usize> = (0..n).rev().collect();
        let strided: Vec<usize> = (0..n).map(|k| (k * 17) % n).collect();
        let b: Vec<f64> = (0..3 * n).map(|k| (k as f64 * 0.71).cos()).collect();
        for order in [natural, reversed, strided] {
            let mut lu = SparseLu::joint(n, &rows, &cols, &order).unwrap();
            // Twice: the second factorisation reuses the analysis and the buffers.
            for scale in [1.0, -2.0] {
                let v: Vec<f64> = vals.iter().map(|v| scale * v).collect();
                colamd.factor(&v).unwrap();
                lu.factor(&v).unwrap();
                for transpose in [false, true] {
                    let (mut x, mut y) = (b.clone(), b.clone());
                    if transpose {
                        colamd.solve_transpose_in_place(&mut x).unwrap();
                        lu.solve_transpose_in_place(&mut y).unwrap();
                    } else {
                        colamd.solve_in_place(&mut x).unwrap();
                        lu.solve_in_place(&mut y).unwrap();
                    }
                    let diff = x
                        .iter()
                        .zip(&y)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(
                        diff < 1e-13,
                        "order {order:?}, transpose {transpose}: {diff:e}"
                    );
                    // And the residual of the ordered solve itself, through `residual`.
                    let mut m = Vec::new();
                    lu.compress(&v, &mut m);
                    for col in 0..3 {
                        let span = col * n..(col + 1) * n;
                        let mut r = b[span.clone()].to_vec();
                        let mut sc = vec![0.0; n];
                        lu.residual(&m, &y[span], &mut r, &mut sc, transpose);
                        assert!(r.iter().all(|r| r.abs() < 1e-13));
                    }
                }
            }
        }
    }

    #[test]
    fn a_column_order_that_is_not_a_permutation_is_refused() {
        let n = 5;
        let (rows, cols, _) = scattered(n);
        for order in [vec![0, 1, 2, 3], vec![0, 1, 2, 3, 3], vec![0, 1, 2, 3, 5]] {
            assert!(matches!(
                SparseLu::joint(n, &rows, &cols, &order),
                Err(FactorError::Pattern(_))
            ));
        }
        // An empty matrix: nothing to factor, nothing to solve, no panic.
        let mut empty = SparseLu::joint(0, &[], &[], &[]).unwrap();
        empty.factor(&[]).unwrap();
        empty.solve_in_place(&mut []).unwrap();
    }

    #[test]
    fn an_ordered_singular_matrix_is_reported_singular() {
        // Column 2 is empty of values (zeros in the pattern).
        let rows = [0, 1, 2, 0, 1];
        let cols = [0, 1, 2, 2, 0];
        let vals = [1.0, 2.0, 0.0, 0.0, 1.0];
        let mut lu = SparseLu::joint(3, &rows, &cols, &[2, 0, 1]).unwrap();
        let failed = match lu.factor(&vals) {
            Err(e) => e == FactorError::Singular,
            Ok(()) => lu.solve_in_place(&mut [1.0, 1.0, 1.0]) == Err(FactorError::Singular),
        };
        assert!(failed);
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
