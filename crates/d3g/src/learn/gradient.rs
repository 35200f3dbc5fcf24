//! One demonstration's gradient contribution from the diff-KKT system at its equilibrium,
//! through the backward solver, for the learnable columns of [`Theta`] only (parameters,
//! and the demonstration's own learned initial states):
//!
//! - [`full`]: `dL/dθ_i = −w_iᵀ C_i` with `Aᵀ w = ∂L/∂z` (one right-hand side);
//!   an initial-state column sums `−w_lᵀ ∂K_l/∂x_i^0` over the robots l it touches;
//! - [`local`]: `dL_i/dθ_i = (∂L_i/∂z_i) Y_i` with `A Y = −C` over every learnable column,
//!   plus each robot's Gauss–Newton matrix `J_iᵀ W J_i` over its own columns;
//! - [`local_by_adjoints`]: the same gradient as `−w_iᵀ C_i` with `Aᵀ w_i = ∂L_i/∂z_i`
//!   (robot i's rows only): one right-hand side per robot instead of one per column, and no
//!   `Y` (so no Gauss–Newton matrices).

use super::initial::Column;
use super::theta::Theta;
use crate::backward::{self, BackwardReport, BackwardSettings, BackwardWorkspace, Side};
use crate::error::GameError;
use crate::forward::Status;
use crate::game::{Game, Layout};
use crate::kkt::Kkt;
use crate::runtime::Traffic;

/// One demonstration's system: its game (initial states), the KKT blocks at its
/// equilibrium, and the backward solver with its workspace.
pub(crate) struct System<'a> {
    /// The demonstration's game.
    pub game: &'a Game,
    /// Its layout.
    pub layout: &'a Layout,
    /// KKT blocks (`Order::Full`) at the equilibrium.
    pub kkt: &'a Kkt,
    /// Backward settings.
    pub settings: &'a BackwardSettings,
    /// The demonstration's backward workspace.
    pub ws: &'a mut BackwardWorkspace,
}

/// Adds `−w_lᵀ (∂K_l/∂col)` summed over the robots l whose rows the column touches (with
/// `Aᵀ w = ∂L/∂z`) to `grads` on the columns `cols` (`(owner, Θ index, column)`).
pub(crate) fn full(
    sys: System<'_>,
    cols: &[(usize, usize, Column)],
    dl: &[Vec<f64>],
    grads: &mut [Vec<f64>],
) -> Result<BackwardReport, GameError> {
    let (w, report) = backward::solve(
        sys.game,
        sys.kkt,
        Side::Transposed,
        dl.to_vec(),
        1,
        sys.settings,
        sys.ws,
    )?;
    for &(i, k, col) in cols {
        for (l, wl) in w.iter().enumerate() {
            if let Some(rows) = col.rows(sys.kkt, sys.game, l) {
                grads[i][k] -= rows.iter().zip(wl).map(|(a, b)| a * b).sum::<f64>();
            }
        }
    }
    Ok(report)
}

/// Adds the `local` gradient `dL_i/dθ_i = −w_iᵀ C_i`, `Aᵀ w_i = ∂L_i/∂z_i` on robot i's
/// rows and zero elsewhere, to `grads` on the columns `cols`: one transposed solve per
/// robot that owns a column (quad6: 6 instead of 18 right-hand sides), where [`local`]
/// solves one per column. Equal to `local`'s gradient up to rounding
/// (`(∂L_i/∂z_i) Y_i = −(A⁻ᵀ ∂L_i/∂z_i)ᵀ C_i`).
pub(crate) fn local_by_adjoints(
    sys: System<'_>,
    cols: &[(usize, usize, Column)],
    dl: &[Vec<f64>],
    grads: &mut [Vec<f64>],
) -> Result<BackwardReport, GameError> {
    if cols.is_empty() {
        return Ok(no_columns(sys.settings));
    }
    let mut owners: Vec<usize> = cols.iter().map(|&(i, _, _)| i).collect();
    owners.sort_unstable();
    owners.dedup();
    let q = owners.len();
    let layout = sys.layout;
    let rhs: Vec<Vec<f64>> = (0..layout.n.len())
        .map(|l| {
            let size = layout.size(l);
            let mut r = vec![0.0; size * q];
            if let Ok(c) = owners.binary_search(&l) {
                r[c * size..(c + 1) * size].copy_from_slice(&dl[l]);
            }
            r
        })
        .collect();
    let (w, report) = backward::solve(
        sys.game,
        sys.kkt,
        Side::Transposed,
        rhs,
        q,
        sys.settings,
        sys.ws,
    )?;
    for &(i, k, col) in cols {
        let c = owners.binary_search(&i).expect("an owner of a column");
        for (l, wl) in w.iter().enumerate() {
            if let Some(rows) = col.rows(sys.kkt, sys.game, l) {
                let size = layout.size(l);
                let wc = &wl[c * size..(c + 1) * size];
                grads[i][k] -= rows.iter().zip(wc).map(|(a, b)| a * b).sum::<f64>();
            }
        }
    }
    Ok(report)
}

/// The report of a backward solve with no columns to solve for.
fn no_columns(settings: &BackwardSettings) -> BackwardReport {
    BackwardReport {
        solver: settings.solver.name(),
        status: Status::Converged,
        rounds: 0,
        residual: 0.0,
        contraction: None,
        delta: None,
        traffic: Traffic::default(),
        seconds: 0.0,
    }
}

/// Adds `(∂L_i/∂z_i) Y_i` to `grads` and `Σ J_iᵀ W J_i` to `normal` (with `A Y = −C` over
/// the columns `cols`); `weights` are the loss weights of every ξ entry, `theta` gives
/// the size of each robot's normal matrix. Returns the report and `Y = dz/dθ` (per robot,
/// `size_i × c`, column-major).
pub(crate) fn local(
    sys: System<'_>,
    theta: &Theta,
    cols: &[(usize, usize, Column)],
    dl: &[Vec<f64>],
    weights: &[Vec<f64>],
    grads: &mut [Vec<f64>],
    normal: &mut [Vec<f64>],
) -> Result<(BackwardReport, Vec<Vec<f64>>), GameError> {
    let c = cols.len();
    if c == 0 {
        return Ok((
            no_columns(sys.settings),
            vec![Vec::new(); sys.layout.n.len()],
        ));
    }
    let layout = sys.layout;
    let rhs = minus_c(sys.kkt, sys.game, layout, cols);
    let (y, report) = backward::solve(
        sys.game,
        sys.kkt,
        Side::Forward,
        rhs,
        c,
        sys.settings,
        sys.ws,
    )?;
    for (col, &(i, k, _)) in cols.iter().enumerate() {
        let size = layout.size(i);
        let yc = &y[i][col * size..(col + 1) * size];
        grads[i][k] += dl[i].iter().zip(yc).map(|(a, b)| a * b).sum::<f64>();
    }
    add_normal(layout, theta, cols, &y, weights, normal);
    Ok((report, y))
}

/// Per robot, `−C` restricted to the columns (column-major, zero where the column does
/// not touch the robot's rows).
pub(crate) fn minus_c(
    kkt: &Kkt,
    game: &Game,
    layout: &Layout,
    cols: &[(usize, usize, Column)],
) -> Vec<Vec<f64>> {
    let c = cols.len();
    (0..layout.n.len())
        .map(|l| {
            // Column by column, without zeroing the whole block first.
            let size = layout.size(l);
            let mut r = Vec::with_capacity(size * c);
            for &(_, _, column) in cols {
                let start = r.len();
                if let Some(ck) = column.rows(kkt, game, l) {
                    r.extend(ck.iter().take(size).map(|b| -b));
                }
                r.resize(start + size, 0.0);
            }
            r
        })
        .collect()
}

/// Adds `J_iᵀ W J_i` over robot i's own columns and own ξ rows of `Y` to `normal[i]`.
fn add_normal(
    layout: &Layout,
    theta: &Theta,
    cols: &[(usize, usize, Column)],
    y: &[Vec<f64>],
    weights: &[Vec<f64>],
    normal: &mut [Vec<f64>],
) {
    for (ca, &(i, ka, _)) in cols.iter().enumerate() {
        let size = layout.size(i);
        let r = theta.len(i);
        let ya = &y[i][ca * size..(ca + 1) * size];
        for (cb, &(ib, kb, _)) in cols.iter().enumerate() {
            if ib != i {
                continue;
            }
            let yb = &y[i][cb * size..(cb + 1) * size];
            let v: f64 = weights[i]
                .iter()
                .zip(ya.iter().zip(yb))
                .map(|(w, (a, b))| w * a * b)
                .sum();
            normal[i][ka * r + kb] += v;
        }
    }
}
