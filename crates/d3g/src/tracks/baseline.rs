//! The constant-velocity prediction (the velocity of the last observed step, held) and the
//! field's displacement metrics: ADE (mean over the predicted steps) and FDE (last step).

use super::Window;

/// The constant-velocity prediction of every player of `w`: from the last observed position,
/// each step adds the last observed step's displacement.
pub fn constant_velocity(w: &Window) -> Vec<Vec<[f64; 2]>> {
    w.observed
        .iter()
        .zip(&w.future)
        .map(|(obs, fut)| {
            let n = obs.len();
            let last = obs[n - 1];
            let d = [last[0] - obs[n - 2][0], last[1] - obs[n - 2][1]];
            (1..=fut.len())
                .map(|k| [last[0] + k as f64 * d[0], last[1] + k as f64 * d[1]])
                .collect()
        })
        .collect()
}

/// Sums of displacement errors over predicted people; [`Displacement::ade`] and
/// [`Displacement::fde`] average them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Displacement {
    /// Σ over people of the mean displacement over the predicted steps (m).
    pub ade_sum: f64,
    /// Σ over people of the displacement at the last predicted step (m).
    pub fde_sum: f64,
    /// People counted.
    pub people: usize,
}

impl Displacement {
    /// Adds one window's predictions (per player, the predicted positions) against its truth.
    pub fn add(&mut self, predicted: &[Vec<[f64; 2]>], truth: &[Vec<[f64; 2]>]) {
        for (p, t) in predicted.iter().zip(truth) {
            let d: Vec<f64> = p
                .iter()
                .zip(t)
                .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                .collect();
            if d.is_empty() {
                continue;
            }
            self.ade_sum += d.iter().sum::<f64>() / d.len() as f64;
            self.fde_sum += d[d.len() - 1];
            self.people += 1;
        }
    }

    /// Average displacement error (m); NaN with no people.
    pub fn ade(&self) -> f64 {
        self.ade_sum / self.people as f64
    }

    /// Final displacement error (m); NaN with no people.
    pub fn fde(&self) -> f64 {
        self.fde_sum / self.people as f64
    }
}
