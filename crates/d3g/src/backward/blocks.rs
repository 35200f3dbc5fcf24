//! Per-robot block form of a linear system `Σ_j B_ij X_j = R_i` built from the KKT blocks:
//! either `A` itself or `Aᵀ`, optionally preconditioned row-wise by the diagonal block.

use crate::game::Layout;
use crate::graph::Graph;
use crate::kkt::{Kkt, Triplets};
use crate::linalg::{FactorError, SparseLu};
use crate::runtime::Traffic;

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
                let mut summed = std::collections::HashMap::new();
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

/// Which matrix the row system is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// `A Y = R` (sensitivities).
    Forward,
    /// `Aᵀ W = R` (adjoint).
    Transposed,
}

/// The system in per-robot row form: robot i knows `B_ii`, `B_ij` (j ∈ N_i) and `R_i`.
#[derive(Clone)]
pub struct RowSystem {
    /// Block sizes.
    pub sizes: Vec<usize>,
    /// Right-hand-side columns.
    pub c: usize,
    /// Diagonal blocks.
    pub diag: Vec<Block>,
    /// Off-diagonal blocks `(j, B_ij)` in neighbour order.
    pub off: Vec<Vec<(usize, Block)>>,
    /// Right-hand sides, `size_i × c` column-major.
    pub rhs: Vec<Vec<f64>>,
    /// Whether rows were multiplied by the diagonal block's inverse (then `diag` is `I`).
    pub preconditioned: bool,
}

/// Per-robot factorisations of the diagonal KKT blocks `A_ii`, with symbolic analyses
/// kept across calls (the pattern is fixed for a game).
#[derive(Default)]
pub struct DiagonalFactors {
    lus: Vec<Option<SparseLu>>,
}

impl DiagonalFactors {
    /// Factors every `A_ii` at the current KKT values.
    pub fn factor(&mut self, kkt: &Kkt, layout: &Layout) -> Result<(), FactorError> {
        self.lus.resize_with(kkt.robots.len(), || None);
        for (i, rk) in kkt.robots.iter().enumerate() {
            if self.lus[i].is_none() {
                let rows: Vec<usize> = rk.a_own.rows.iter().map(|&r| r as usize).collect();
                let cols: Vec<usize> = rk.a_own.cols.iter().map(|&c| c as usize).collect();
                self.lus[i] = Some(SparseLu::new(layout.size(i), &rows, &cols)?);
            }
            self.lus[i]
                .as_mut()
                .expect("set above")
                .factor(&rk.a_own.vals)?;
        }
        Ok(())
    }

    /// Solves `A_ii x = b` (or `A_iiᵀ x = b`) in place.
    pub fn solve(&self, i: usize, rhs: &mut [f64], transpose: bool) -> Result<(), FactorError> {
        let lu = self.lus[i].as_ref().ok_or(FactorError::Singular)?;
        if transpose {
            lu.solve_transpose_in_place(rhs)
        } else {
            lu.solve_in_place(rhs)
        }
    }
}

impl RowSystem {
    /// Builds the row form of `A` or `Aᵀ` from the KKT blocks. For `Aᵀ`, robot i receives
    /// `A_ji` from each neighbour j once (counted in `traffic`).
    pub fn new(
        kkt: &Kkt,
        graph: &Graph,
        layout: &Layout,
        side: Side,
        rhs: Vec<Vec<f64>>,
        c: usize,
        traffic: &mut Traffic,
    ) -> Self {
        let m = kkt.robots.len();
        let sizes: Vec<usize> = (0..m).map(|i| layout.size(i)).collect();
        let mut diag = Vec::with_capacity(m);
        let mut off = Vec::with_capacity(m);
        let mut setup = 0u64;
        for i in 0..m {
            let transposed = side == Side::Transposed;
            diag.push(Block::Sparse {
                t: kkt.robots[i].a_own.clone(),
                transposed,
                nrows: sizes[i],
                ncols: sizes[i],
            });
            let mut row = Vec::new();
            for (s, &j) in graph.neighbours(i).iter().enumerate() {
                let b = match side {
                    Side::Forward => Block::Sparse {
                        t: kkt.robots[i].a_nbr[s].clone(),
                        transposed: false,
                        nrows: sizes[i],
                        ncols: sizes[j],
                    },
                    Side::Transposed => {
                        // B_ij = A_jiᵀ: robot j's block for neighbour i, sent to i.
                        let sj = graph
                            .neighbours(j)
                            .iter()
                            .position(|&x| x == i)
                            .expect("undirected graph");
                        let b = Block::Sparse {
                            t: kkt.robots[j].a_nbr[sj].clone(),
                            transposed: true,
                            nrows: sizes[i],
                            ncols: sizes[j],
                        };
                        setup += b.bytes();
                        traffic.messages += 1;
                        b
                    }
                };
                row.push((j, b));
            }
            off.push(row);
        }
        traffic.bytes += setup;
        RowSystem {
            sizes,
            c,
            diag,
            off,
            rhs,
            preconditioned: false,
        }
    }

    /// Multiplies every robot's rows by its diagonal block's inverse (no communication):
    /// `B_ij ← B_ii⁻¹ B_ij` (dense), `R_i ← B_ii⁻¹ R_i`, `B_ii ← I`.
    pub fn precondition(
        &mut self,
        factors: &DiagonalFactors,
        side: Side,
    ) -> Result<(), FactorError> {
        let transpose = side == Side::Transposed;
        for i in 0..self.sizes.len() {
            for (_, b) in self.off[i].iter_mut() {
                let mut d = b.to_dense();
                factors.solve(i, &mut d, transpose)?;
                *b = Block::Dense {
                    data: d,
                    nrows: self.sizes[i],
                    ncols: b.ncols(),
                };
            }
            factors.solve(i, &mut self.rhs[i], transpose)?;
            self.diag[i] = Block::Identity(self.sizes[i]);
        }
        self.preconditioned = true;
        Ok(())
    }

    /// Robot i's rows of `B X − R` given everyone's `X` (reads only neighbours').
    pub fn row_residual(&self, i: usize, x: &[Vec<f64>]) -> Vec<f64> {
        let mut r: Vec<f64> = self.rhs[i].iter().map(|v| -v).collect();
        self.diag[i].mul_add(&x[i], self.c, &mut r, false);
        for (j, b) in &self.off[i] {
            b.mul_add(&x[*j], self.c, &mut r, false);
        }
        r
    }

    /// `max_i ||B X − R||∞ / max(1, ||R||∞)`.
    pub fn relative_residual(&self, x: &[Vec<f64>]) -> f64 {
        let scale = self
            .rhs
            .iter()
            .flatten()
            .fold(1.0f64, |m, v| m.max(v.abs()));
        let worst = (0..self.sizes.len())
            .flat_map(|i| self.row_residual(i, x))
            .fold(0.0f64, |m, v| {
                if v.is_finite() && m.is_finite() {
                    m.max(v.abs())
                } else {
                    f64::NAN
                }
            });
        worst / scale
    }
}
