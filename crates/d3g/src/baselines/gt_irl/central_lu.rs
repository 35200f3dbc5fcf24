//! GT-IRL's backward pass: one centralized linear solve of the whole diff-KKT system
//! `A Y = −C` for all learnable columns at once, by a dense partial-pivot LU (A assembled
//! as a dense faer matrix from [`Kkt::pattern`]/[`Kkt::values`], as the original) or the
//! sparse LU (symbolic analysis reused across iterations).

use crate::game::{Game, Layout};
use crate::kkt::Kkt;
use crate::linalg::SparseLu;
use faer::linalg::solvers::Solve;
use faer::Mat;

/// `Y = −A⁻¹ C` (total × columns, column-major) for the KKT blocks in `kkt` over the
/// `(robot, parameter)` columns, and the relative residual of the solve; `None` if
/// singular. `lu` keeps the sparse factorisation between calls (unused when `dense`).
pub(super) fn sensitivities(
    kkt: &Kkt,
    game: &Game,
    layout: &Layout,
    cols: &[(usize, usize)],
    dense: bool,
    lu: &mut Option<SparseLu>,
) -> Option<(Vec<f64>, f64)> {
    let rhs = minus_c(kkt, layout, cols);
    if cols.is_empty() {
        return Some((rhs, 0.0));
    }
    let (rows, cc) = kkt.pattern(game, layout);
    let mut vals = Vec::new();
    kkt.values(&mut vals);
    let n = layout.total;
    let y = if dense {
        dense_solve(n, &rows, &cc, &vals, &rhs, cols.len())
    } else {
        if lu.as_ref().is_none_or(|lu| lu.dim() != n) {
            *lu = Some(SparseLu::new(n, &rows, &cc).ok()?);
        }
        let lu = lu.as_mut()?;
        lu.factor(&vals).ok()?;
        let mut y = rhs.clone();
        lu.solve_in_place(&mut y).ok()?;
        y
    };
    if y.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let rel = relative_residual(n, &rows, &cc, &vals, &rhs, &y);
    Some((y, rel))
}

/// −C stacked: column `col` is the learnable parameter's column of C_i at z_i's rows.
fn minus_c(kkt: &Kkt, layout: &Layout, cols: &[(usize, usize)]) -> Vec<f64> {
    let n = layout.total;
    let mut rhs = vec![0.0; n * cols.len()];
    for (col, &(i, k)) in cols.iter().enumerate() {
        let (o, s) = (layout.offset[i], layout.size(i));
        let ck = &kkt.robots[i].c[k * s..(k + 1) * s];
        rhs[col * n + o..col * n + o + s]
            .iter_mut()
            .zip(ck)
            .for_each(|(r, v)| *r = -v);
    }
    rhs
}

/// Solves `A Y = rhs` with A (n × n, triplets) assembled dense, by partial-pivot LU.
fn dense_solve(
    n: usize,
    rows: &[usize],
    cols: &[usize],
    vals: &[f64],
    rhs: &[f64],
    c: usize,
) -> Vec<f64> {
    let mut a = Mat::<f64>::zeros(n, n);
    for ((&r, &cc), &v) in rows.iter().zip(cols).zip(vals) {
        a[(r, cc)] += v;
    }
    let b = Mat::<f64>::from_fn(n, c, |r, j| rhs[j * n + r]);
    let x = a.partial_piv_lu().solve(&b);
    let mut y = vec![0.0; n * c];
    for j in 0..c {
        for r in 0..n {
            y[j * n + r] = x[(r, j)];
        }
    }
    y
}

/// `||A Y − rhs||∞ / max(1, ||rhs||∞)` over all columns.
fn relative_residual(
    n: usize,
    rows: &[usize],
    cols: &[usize],
    vals: &[f64],
    rhs: &[f64],
    y: &[f64],
) -> f64 {
    let mut worst: f64 = 0.0;
    let scale = rhs.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
    let mut ay = vec![0.0; n];
    for (yj, bj) in y.chunks(n).zip(rhs.chunks(n)) {
        ay.iter_mut().for_each(|v| *v = 0.0);
        for ((&r, &cc), &v) in rows.iter().zip(cols).zip(vals) {
            ay[r] += v * yj[cc];
        }
        for r in 0..n {
            worst = worst.max((ay[r] - bj[r]).abs());
        }
    }
    worst / scale
}
