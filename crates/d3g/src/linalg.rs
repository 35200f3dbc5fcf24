//! Sparse LU of KKT matrices with faer, reusing the symbolic factorisation: the pattern of a
//! game's KKT matrix never changes, so ordering and symbolic analysis happen once.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::MatMut;

/// Why a factorisation failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FactorError {
    /// The matrix is (numerically) singular or has non-finite entries.
    Singular,
    /// The pattern could not be built (out of memory, bad indices).
    Pattern(String),
}

/// A sparse LU solver for matrices of one fixed pattern.
pub struct SparseLu {
    n: usize,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    lu_symbolic: SymbolicLu<usize>,
    lu: Option<Lu<usize, f64>>,
}

impl SparseLu {
    /// Analyses the pattern of an `n × n` matrix given by its entries' rows and columns
    /// (duplicates are summed).
    pub fn new(n: usize, rows: &[usize], cols: &[usize]) -> Result<Self, FactorError> {
        let idx: Vec<Pair<usize, usize>> = rows
            .iter()
            .zip(cols)
            .map(|(&r, &c)| Pair { row: r, col: c })
            .collect();
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &idx)
            .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        let lu_symbolic = SymbolicLu::try_new(symbolic.as_ref())
            .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        Ok(SparseLu {
            n,
            symbolic,
            argsort,
            lu_symbolic,
            lu: None,
        })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Numeric factorisation of the matrix with these values (in the order of the pattern
    /// given to [`SparseLu::new`]).
    pub fn factor(&mut self, vals: &[f64]) -> Result<(), FactorError> {
        self.lu = None;
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(FactorError::Singular);
        }
        let mat = SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, vals)
            .map_err(|e| FactorError::Pattern(format!("{e:?}")))?;
        let lu = Lu::try_new_with_symbolic(self.lu_symbolic.clone(), mat.as_ref())
            .map_err(|_| FactorError::Singular)?;
        self.lu = Some(lu);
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

    fn solve_impl(&self, rhs: &mut [f64], transpose: bool) -> Result<(), FactorError> {
        let lu = self.lu.as_ref().ok_or(FactorError::Singular)?;
        if self.n == 0 {
            return Ok(());
        }
        let k = rhs.len() / self.n;
        let mat = MatMut::from_column_major_slice_mut(rhs, self.n, k);
        if transpose {
            lu.solve_transpose_in_place(mat);
        } else {
            lu.solve_in_place(mat);
        }
        if rhs.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(FactorError::Singular)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
