//! Per-robot block form of a linear system `Σ_j B_ij X_j = R_i` built from the KKT blocks:
//! either `A` itself or `Aᵀ`, optionally preconditioned row-wise by the diagonal block.
//!
//! [`Rows`] is one robot's part: what its agent holds. [`RowSystem`] puts every robot's
//! rows in one place, for the centralized `direct` solve and its residual.

use crate::game::Layout;
use crate::graph::Graph;
use crate::kkt::{Kkt, RobotKkt, Triplets};
use crate::linalg::{FactorError, SparseLu};

/// A sparse or dense block (`nrows × ncols`), acting on `c` right-hand sides at once
/// (column-major `ncols × c` in, `nrows × c` out).
#[derive(Debug, Clone)]
pub enum Block {
    /// Sparse entries (duplicates summed), optionally read transposed.
    Sparse {
        /// Entries.
        t: Triplets,
        /// Use the transpose of the entries.
        transposed: bool,
        /// Rows of the block as used.
        nrows: usize,
        /// Columns of the block as used.
        ncols: usize,
    },
    /// Dense, column-major.
    Dense {
        /// Values.
        data: Vec<f64>,
        /// Rows.
        nrows: usize,
        /// Columns.
        ncols: usize,
    },
    /// The identity.
    Identity(usize),
}

impl Block {
    /// Rows.
    pub fn nrows(&self) -> usize {
        match self {
            Block::Sparse { nrows, .. } | Block::Dense { nrows, .. } => *nrows,
            Block::Identity(n) => *n,
        }
    }

    /// Columns.
    pub fn ncols(&self) -> usize {
        match self {
            Block::Sparse { ncols, .. } | Block::Dense { ncols, .. } => *ncols,
            Block::Identity(n) => *n,
        }
    }

    /// `out += self · x` (`transpose`: `out += selfᵀ · x`), `c` columns.
    pub fn mul_add(&self, x: &[f64], c: usize, out: &mut [f64], transpose: bool) {
        let (nr, nc) = if transpose {
            (self.ncols(), self.nrows())
        } else {
            (self.nrows(), self.ncols())
        };
        match self {
            Block::Identity(_) => out.iter_mut().zip(x).for_each(|(o, v)| *o += v),
            Block::Sparse { t, transposed, .. } => {
                let flip = *transposed != transpose;
                for col in 0..c {
                    let xs = &x[col * nc..(col + 1) * nc];
                    let os = &mut out[col * nr..(col + 1) * nr];
                    if flip {
                        t.mul_t_add(xs, os);
                    } else {
                        t.mul_add(xs, os);
                    }
                }
            }
            Block::Dense { data, nrows, ncols } => {
                for col in 0..c {
                    let xs = &x[col * nc..(col + 1) * nc];
                    let os = &mut out[col * nr..(col + 1) * nr];
                    if transpose {
                        for (j, o) in os.iter_mut().enumerate() {
                            let colj = &data[j * nrows..(j + 1) * nrows];
                            *o += colj.iter().zip(xs).map(|(a, b)| a * b).sum::<f64>();
                        }
                    } else {
                        for (k, &xv) in xs.iter().enumerate().take(*ncols) {
                            if xv != 0.0 {
                                let colk = &data[k * nrows..(k + 1) * nrows];
                                os.iter_mut().zip(colk).for_each(|(o, a)| *o += a * xv);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Bytes to send this block to a neighbour (sparse: 16 per entry; dense: 8 per entry).
    pub fn bytes(&self) -> u64 {
        match self {
            Block::Sparse { t, .. } => 16 * t.len() as u64,
            Block::Dense { data, .. } => 8 * data.len() as u64,
            Block::Identity(_) => 0,
        }
    }

    /// Absolute row sums (length `nrows`) and column sums (length `ncols`) of the block as
    /// used; they give the Hölder bound `||M||₂² ≤ ||M||₁ ||M||∞`.
    pub fn abs_sums(&self) -> (Vec<f64>, Vec<f64>) {
        let (nr, nc) = (self.nrows(), self.ncols());
        let mut rows = vec![0.0; nr];
        let mut cols = vec![0.0; nc];
        match self {
            Block::Identity(_) => {
                rows.iter_mut().for_each(|v| *v = 1.0);
                cols.iter_mut().for_each(|v| *v = 1.0);
            }
            Block::Sparse { t, transposed, .. } => {
                // Sum duplicates first: |a + b| ≠ |a| + |b|.
                // (In a fixed order, so that the sums are the same on every run.)
                let mut summed = std::collections::BTreeMap::new();
                for k in 0..t.len() {
                    *summed.entry((t.rows[k], t.cols[k])).or_insert(0.0) += t.vals[k];
                }
                for (&(r, c), v) in &summed {
                    let (r, c) = if *transposed {
                        (c as usize, r as usize)
                    } else {
                        (r as usize, c as usize)
                    };
                    rows[r] += f64::abs(*v);
                    cols[c] += f64::abs(*v);
                }
            }
            Block::Dense { data, nrows, ncols } => {
                for j in 0..*ncols {
                    for i in 0..*nrows {
                        let v = data[j * nrows + i].abs();
                        rows[i] += v;
                        cols[j] += v;
                    }
                }
            }
        }
        (rows, cols)
    }

    /// The numbers that carry this block (as used) to a neighbour who knows its size:
    /// sparse entries as `(row · ncols + col, value)` pairs of the stored triplets, dense
    /// values column-major, nothing for the identity.
    pub fn encode(&self) -> Vec<f64> {
        match self {
            Block::Sparse {
                t,
                transposed,
                nrows,
                ncols,
            } => {
                // The stored triplets' column count.
                let stored_cols = if *transposed { *nrows } else { *ncols };
                encode_triplets(t, stored_cols)
            }
            Block::Dense { data, .. } => data.clone(),
            Block::Identity(_) => Vec::new(),
        }
    }

    fn to_dense(&self) -> Vec<f64> {
        let (nr, nc) = (self.nrows(), self.ncols());
        let mut out = vec![0.0; nr * nc];
        let mut e = vec![0.0; nc];
        for j in 0..nc {
            e[j] = 1.0;
            self.mul_add(&e, 1, &mut out[j * nr..(j + 1) * nr], false);
            e[j] = 0.0;
        }
        out
    }
}

/// Sparse entries as `(row · ncols + col, value)` pairs (16 bytes an entry; the index is
/// exact in an f64 while `nrows · ncols < 2⁵³`), in their stored order.
pub fn encode_triplets(t: &Triplets, ncols: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(2 * t.len());
    for k in 0..t.len() {
        out.push((t.rows[k] as usize * ncols + t.cols[k] as usize) as f64);
        out.push(t.vals[k]);
    }
    out
}

/// Reads [`encode_triplets`] back (same order, bit-exact values); `None` when the numbers
/// are not entries of an `nrows × ncols` block.
pub fn decode_triplets(data: &[f64], nrows: usize, ncols: usize) -> Option<Triplets> {
    if !data.len().is_multiple_of(2) {
        return None;
    }
    let mut t = Triplets::default();
    let cells = (nrows * ncols) as f64;
    for pair in data.chunks_exact(2) {
        let idx = pair[0];
        if !(idx >= 0.0 && idx < cells && idx.fract() == 0.0) {
            return None;
        }
        let idx = idx as usize;
        t.rows.push((idx / ncols) as u32);
        t.cols.push((idx % ncols) as u32);
        t.vals.push(pair[1]);
    }
    Some(t)
}

/// Which matrix the row system is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// `A Y = R` (sensitivities).
    Forward,
    /// `Aᵀ W = R` (adjoint).
    Transposed,
}

/// One robot's rows of the system, `B_ii X_i + Σ_{j∈N_i} B_ij X_j = R_i`: what robot i's
/// agent holds. For `A`, all of it is robot i's own KKT data; for `Aᵀ`, `B_ij = A_jiᵀ` is
/// neighbour j's block for i, received once.
#[derive(Debug, Clone)]
pub struct Rows {
    /// The robot.
    pub robot: usize,
    /// Its block size.
    pub size: usize,
    /// Right-hand-side columns.
    pub c: usize,
    /// `B_ii`.
    pub diag: Block,
    /// `(j, B_ij)` in neighbour order.
    pub off: Vec<(usize, Block)>,
    /// `R_i`, `size × c` column-major.
    pub rhs: Vec<f64>,
    /// Whether the rows were multiplied by `B_ii⁻¹` (then `diag` is `I`).
    pub preconditioned: bool,
}

impl Rows {
    /// Robot i's rows of `A`: its own `A_ii` and `A_ij` (`own.a_nbr`, neighbour order).
    pub fn forward(
        i: usize,
        own: &RobotKkt,
        neighbours: &[usize],
        layout: &Layout,
        rhs: Vec<f64>,
        c: usize,
    ) -> Self {
        let size = layout.size(i);
        let off = neighbours
            .iter()
            .zip(&own.a_nbr)
            .map(|(&j, t)| {
                let b = Block::Sparse {
                    t: t.clone(),
                    transposed: false,
                    nrows: size,
                    ncols: layout.size(j),
                };
                (j, b)
            })
            .collect();
        Rows {
            robot: i,
            size,
            c,
            diag: Block::Sparse {
                t: own.a_own.clone(),
                transposed: false,
                nrows: size,
                ncols: size,
            },
            off,
            rhs,
            preconditioned: false,
        }
    }

    /// Robot i's rows of `Aᵀ`: `A_iiᵀ` (its own) and `B_ij = A_jiᵀ`, where `a_ji[k]` is the
    /// block `A_ji` that its k-th neighbour j sent it.
    pub fn transposed(
        i: usize,
        own: &RobotKkt,
        neighbours: &[usize],
        a_ji: Vec<Triplets>,
        layout: &Layout,
        rhs: Vec<f64>,
        c: usize,
    ) -> Self {
        let size = layout.size(i);
        let off = neighbours
            .iter()
            .zip(a_ji)
            .map(|(&j, t)| {
                let b = Block::Sparse {
                    t,
                    transposed: true,
                    nrows: size,
                    ncols: layout.size(j),
                };
                (j, b)
            })
            .collect();
        Rows {
            robot: i,
            size,
            c,
            diag: Block::Sparse {
                t: own.a_own.clone(),
                transposed: true,
                nrows: size,
                ncols: size,
            },
            off,
            rhs,
            preconditioned: false,
        }
    }

    /// Multiplies the rows by the diagonal block's inverse (no communication):
    /// `B_ij ← B_ii⁻¹ B_ij` (dense), `R_i ← B_ii⁻¹ R_i`, `B_ii ← I`.
    pub fn precondition(&mut self, factor: &DiagonalFactor, side: Side) -> Result<(), FactorError> {
        let transpose = side == Side::Transposed;
        for (_, b) in self.off.iter_mut() {
            let mut d = b.to_dense();
            factor.solve(&mut d, transpose)?;
            *b = Block::Dense {
                data: d,
                nrows: self.size,
                ncols: b.ncols(),
            };
        }
        factor.solve(&mut self.rhs, transpose)?;
        self.diag = Block::Identity(self.size);
        self.preconditioned = true;
        Ok(())
    }

    /// These rows of `B X − R`, with `x[i]` this robot's block and `x[j]` its copies of the
    /// neighbours' (nothing else is read).
    pub fn residual(&self, x: &[Vec<f64>]) -> Vec<f64> {
        let mut r: Vec<f64> = self.rhs.iter().map(|v| -v).collect();
        self.diag.mul_add(&x[self.robot], self.c, &mut r, false);
        for (j, b) in &self.off {
            b.mul_add(&x[*j], self.c, &mut r, false);
        }
        r
    }

    /// `||R_i||∞`, at least 1: the scale of this robot's part of the relative residual.
    pub fn scale(&self) -> f64 {
        self.rhs.iter().fold(1.0f64, |m, v| m.max(v.abs()))
    }
}

/// `||v||∞`, NaN when an entry is not finite, in one vectorised pass ([`lanes_max_abs`];
/// a plain fold cannot be vectorised: the direct backward's 18 columns of 2 436 rows took
/// 4 % of a quad6 learning iteration so).
pub(crate) fn inf_norm_or_nan(v: &[f64]) -> f64 {
    let chunks = v.chunks_exact(8);
    let tail = chunks.remainder();
    let eights = chunks.map(|c| std::array::from_fn(|k| c[k]));
    lanes_max_abs(eights, tail.iter().copied())
}

/// `||a − b||∞` (over the common length), NaN when a difference is not finite: as
/// [`inf_norm_or_nan`] of the differences, without storing them (`direct`'s test of how
/// far the matrix moved from the factored one, 40 548 values on quad6).
pub(crate) fn inf_norm_of_difference_or_nan(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (ca, cb) = (a[..len].chunks_exact(8), b[..len].chunks_exact(8));
    let tail = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x - y);
    let eights = ca
        .zip(cb)
        .map(|(x, y)| std::array::from_fn(|k| x[k] - y[k]));
    lanes_max_abs(eights, tail)
}

/// The largest `|x|` over `eights` (then `tail`), NaN when an `x` is not finite: eight
/// running maxima and beside them eight sums of `x · 0`, which stay zero unless an `x` is
/// not finite (the same number as one fold, with no branch in the loop).
fn lanes_max_abs(
    eights: impl Iterator<Item = [f64; 8]>,
    tail: impl Iterator<Item = f64> + Clone,
) -> f64 {
    let (mut lanes, mut finite) = ([0.0f64; 8], [0.0f64; 8]);
    for x in eights {
        for k in 0..8 {
            lanes[k] = lanes[k].max(x[k].abs());
            finite[k] += x[k] * 0.0;
        }
    }
    let zero = finite.iter().sum::<f64>() + tail.clone().map(|x| x * 0.0).sum::<f64>();
    if !zero.is_finite() {
        return f64::NAN;
    }
    let m = lanes.iter().fold(0.0f64, |m, &v| m.max(v));
    tail.fold(m, |m, x| m.max(x.abs()))
}

/// [`inf_norm_or_nan`] of numbers computed on the fly.
pub(crate) fn inf_norm_of_or_nan(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(0.0f64, |m, x| {
        if x.is_finite() && m.is_finite() {
            m.max(x.abs())
        } else {
            f64::NAN
        }
    })
}

/// The whole system in one place: every robot's [`Rows`] (centralized; for `direct`).
#[derive(Clone)]
pub struct RowSystem {
    /// Robot i's rows.
    pub rows: Vec<Rows>,
}

impl RowSystem {
    /// Every robot's rows of `A` or `Aᵀ`, read from all the KKT blocks at once.
    pub fn new(
        kkt: &Kkt,
        graph: &Graph,
        layout: &Layout,
        side: Side,
        rhs: Vec<Vec<f64>>,
        c: usize,
    ) -> Self {
        let rows = rhs
            .into_iter()
            .enumerate()
            .map(|(i, r)| {
                let nbrs = graph.neighbours(i);
                match side {
                    Side::Forward => Rows::forward(i, &kkt.robots[i], nbrs, layout, r, c),
                    Side::Transposed => {
                        let a_ji = nbrs
                            .iter()
                            .map(|&j| {
                                let s = graph
                                    .neighbours(j)
                                    .iter()
                                    .position(|&x| x == i)
                                    .expect("undirected graph");
                                kkt.robots[j].a_nbr[s].clone()
                            })
                            .collect();
                        Rows::transposed(i, &kkt.robots[i], nbrs, a_ji, layout, r, c)
                    }
                }
            })
            .collect();
        RowSystem { rows }
    }

    /// `max_i ||B X − R||∞ / max(1, ||R||∞)` (NaN when an entry is not finite).
    pub fn relative_residual(&self, x: &[Vec<f64>]) -> f64 {
        let scale = self.rows.iter().fold(1.0f64, |m, r| m.max(r.scale()));
        let worst = self.rows.iter().fold(0.0f64, |m, r| {
            let v = inf_norm_or_nan(&r.residual(x));
            if v.is_finite() && m.is_finite() {
                m.max(v)
            } else {
                f64::NAN
            }
        });
        worst / scale
    }
}

/// One robot's factorisation of its diagonal KKT block `A_ii`, with the symbolic analysis
/// kept across calls (the pattern is fixed for a game).
#[derive(Default)]
pub struct DiagonalFactor {
    lu: Option<SparseLu>,
}

impl DiagonalFactor {
    /// Factors `A_ii` (`size × size`, the robot's `a_own`) at its current values. Simplicial:
    /// one robot's banded block has small supernodes, and block-Jacobi solves with it every
    /// round (measured at 32 robots: its solves take half the instructions of supernodal ones).
    pub fn factor(&mut self, a_own: &Triplets, size: usize) -> Result<(), FactorError> {
        if self.lu.as_ref().is_none_or(|lu| lu.dim() != size) {
            self.lu = None;
            let rows: Vec<usize> = a_own.rows.iter().map(|&r| r as usize).collect();
            let cols: Vec<usize> = a_own.cols.iter().map(|&c| c as usize).collect();
            self.lu = Some(SparseLu::with_variant(size, &rows, &cols, false)?);
        }
        self.lu.as_mut().expect("set above").factor(&a_own.vals)
    }

    /// Solves `A_ii x = b` (or `A_iiᵀ x = b`) in place, column-major right-hand sides.
    pub fn solve(&self, rhs: &mut [f64], transpose: bool) -> Result<(), FactorError> {
        let lu = self.lu.as_ref().ok_or(FactorError::Singular)?;
        if transpose {
            lu.solve_transpose_in_place(rhs)
        } else {
            lu.solve_in_place(rhs)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lane_wise_norm_equals_the_fold_and_finds_every_non_finite_entry() {
        for len in 0..27 {
            let v: Vec<f64> = (0..len)
                .map(|k| ((k * 37) % 11) as f64 - 5.5 + 1e-3 * k as f64)
                .collect();
            let fold = inf_norm_of_or_nan(v.iter().copied());
            assert_eq!(inf_norm_or_nan(&v).to_bits(), fold.to_bits(), "len {len}");
            assert!(crate::linalg::all_finite(&v));
            for at in 0..len {
                for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert!(inf_norm_or_nan(&w).is_nan(), "len {len}, {bad} at {at}");
                    assert!(!crate::linalg::all_finite(&w), "len {len}, {bad} at {at}");
                }
            }
        }
        assert_eq!(inf_norm_or_nan(&[-0.0, 0.0]), 0.0);
        // Of differences: the same as of the stored differences, NaN for any bad one.
        for len in [0, 3, 8, 21] {
            let a: Vec<f64> = (0..len).map(|k| (k as f64 * 0.7).sin()).collect();
            let b: Vec<f64> = (0..len).map(|k| (k as f64 * 0.3).cos()).collect();
            let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
            let got = inf_norm_of_difference_or_nan(&a, &b);
            assert_eq!(got.to_bits(), inf_norm_or_nan(&d).to_bits(), "len {len}");
            for at in 0..len {
                let mut w = a.clone();
                w[at] = f64::INFINITY;
                assert!(
                    inf_norm_of_difference_or_nan(&w, &b).is_nan(),
                    "len {len}, at {at}"
                );
            }
        }
        assert_eq!(inf_norm_or_nan(&[f64::MAX, -f64::MAX]), f64::MAX);
    }

    fn triplets() -> Triplets {
        Triplets {
            rows: vec![0, 2, 2, 1],
            cols: vec![4, 0, 0, 3],
            vals: vec![1.5, -0.0, f64::MIN_POSITIVE, 1e300],
        }
    }

    #[test]
    fn sparse_blocks_travel_bit_exactly_in_their_order() {
        let t = triplets();
        let data = encode_triplets(&t, 5);
        assert_eq!(data.len(), 2 * t.len());
        let back = decode_triplets(&data, 3, 5).unwrap();
        assert_eq!((back.rows, back.cols), (t.rows.clone(), t.cols.clone()));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.vals), bits(&t.vals));
        // A transposed block sends its stored triplets (columns of the stored form).
        let b = Block::Sparse {
            t: t.clone(),
            transposed: true,
            nrows: 5,
            ncols: 3,
        };
        assert_eq!(b.encode(), data);
    }

    #[test]
    fn malformed_sparse_blocks_are_refused() {
        let data = encode_triplets(&triplets(), 5);
        assert!(decode_triplets(&data[..3], 3, 5).is_none(), "odd length");
        assert!(decode_triplets(&data, 2, 5).is_none(), "row out of range");
        assert!(decode_triplets(&[0.5, 1.0], 3, 5).is_none(), "not an index");
        assert!(decode_triplets(&[f64::NAN, 1.0], 3, 5).is_none());
        assert!(decode_triplets(&[], 3, 5).is_some_and(|t| t.is_empty()));
    }

    #[test]
    fn abs_sums_sum_duplicates_first() {
        let b = Block::Sparse {
            t: triplets(),
            transposed: false,
            nrows: 3,
            ncols: 5,
        };
        let (rows, cols) = b.abs_sums();
        assert_eq!(rows, vec![1.5, 1e300, f64::MIN_POSITIVE]);
        assert_eq!(cols, vec![f64::MIN_POSITIVE, 0.0, 0.0, 1e300, 1.5]);
    }
}
