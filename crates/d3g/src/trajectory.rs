//! One robot's trajectory — the one type for demonstrations, solutions, metrics and plots —
//! and its conversions to and from the solvers' unknowns `z_i = (x^{1..T}, u^{0..T-1},
//! λ^{1..T})`.

use crate::game::{Game, Layout};

/// One robot's motion: states `x^0..x^T` and controls `u^0..u^{T-1}`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// States, `T + 1` of them (`states[0]` is the initial state).
    pub states: Vec<Vec<f64>>,
    /// Controls, `T` of them.
    pub controls: Vec<Vec<f64>>,
}

impl Trajectory {
    /// Robot i's trajectory in the unknowns `z_i` of `game` (x^0 from the game).
    pub fn from_unknowns(game: &Game, layout: &Layout, i: usize, zi: &[f64]) -> Self {
        let (n, m) = (layout.n[i], layout.m[i]);
        let mut states = Vec::with_capacity(game.horizon + 1);
        states.push(game.robots[i].x0.clone());
        states.extend((1..=game.horizon).map(|t| zi[layout.x(i, t)..layout.x(i, t) + n].to_vec()));
        let controls = (0..game.horizon)
            .map(|t| zi[layout.u(i, t)..layout.u(i, t) + m].to_vec())
            .collect();
        Trajectory { states, controls }
    }

    /// `ξ_i = (x^1..x^T, u^0..u^{T-1})` in the layout's order: the first
    /// `layout.xi_size(i)` entries of `z_i`.
    pub fn xi(&self, layout: &Layout, i: usize) -> Vec<f64> {
        let mut v = Vec::with_capacity(layout.xi_size(i));
        for x in &self.states[1..] {
            v.extend_from_slice(x);
        }
        for u in &self.controls {
            v.extend_from_slice(u);
        }
        v
    }

    /// Unknowns `z_i` with this trajectory's states and controls and zero co-states: a warm
    /// start for a forward solve (near the equilibrium when the parameters fit). Entries
    /// that were not observed (NaN, see [`Trajectory::is_complete`]) are filled in first.
    pub fn unknowns(&self, layout: &Layout, i: usize) -> Vec<f64> {
        let mut z = if self.is_complete() {
            self.xi(layout, i)
        } else {
            self.filled().xi(layout, i)
        };
        z.resize(layout.size(i), 0.0);
        z
    }

    /// Whether every entry was observed (no NaN). Demonstrations may leave states after
    /// `t = 0` and controls unobserved (NaN): the loss skips them.
    pub fn is_complete(&self) -> bool {
        self.states
            .iter()
            .chain(&self.controls)
            .flatten()
            .all(|v| !v.is_nan())
    }

    /// The trajectory with every unobserved entry filled in, component by component: linear
    /// in time between observed values, held beyond the last one (states start from the
    /// known `x^0`); a control never observed is zero.
    pub fn filled(&self) -> Trajectory {
        let mut t = self.clone();
        fill_in_time(&mut t.states, 0.0);
        fill_in_time(&mut t.controls, 0.0);
        t
    }
}

/// Fills NaN entries of a series of vectors per component: linear between observed values,
/// the nearest observed value before the first and after the last, `none` if never observed.
fn fill_in_time(series: &mut [Vec<f64>], none: f64) {
    let width = series.first().map_or(0, Vec::len);
    for k in 0..width {
        let seen: Vec<usize> = (0..series.len())
            .filter(|&t| series[t].get(k).is_some_and(|v| !v.is_nan()))
            .collect();
        for t in 0..series.len() {
            if k >= series[t].len() || !series[t][k].is_nan() {
                continue;
            }
            let before = seen.iter().rev().find(|&&s| s < t);
            let after = seen.iter().find(|&&s| s > t);
            series[t][k] = match (before, after) {
                (Some(&a), Some(&b)) => {
                    let w = (t - a) as f64 / (b - a) as f64;
                    series[a][k] + w * (series[b][k] - series[a][k])
                }
                (Some(&a), None) => series[a][k],
                (None, Some(&b)) => series[b][k],
                (None, None) => none,
            };
        }
    }
}

/// Every robot's trajectory in the unknowns `z` of `game`.
pub fn from_unknowns(game: &Game, z: &[Vec<f64>]) -> Vec<Trajectory> {
    let layout = game.layout();
    z.iter()
        .enumerate()
        .map(|(i, zi)| Trajectory::from_unknowns(game, &layout, i, zi))
        .collect()
}

/// A warm start (one `z_i` per robot, zero co-states) from every robot's trajectory.
pub fn warm_start(trajectories: &[Trajectory], layout: &Layout) -> Vec<Vec<f64>> {
    trajectories
        .iter()
        .enumerate()
        .map(|(i, tr)| tr.unknowns(layout, i))
        .collect()
}
