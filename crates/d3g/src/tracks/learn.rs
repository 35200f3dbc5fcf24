//! Learning the shared parameters over many windows: one θ for every person of every
//! window (parameters tied across robots and games).
//!
//! Each window group is a game with one demonstration (its players' future positions), held
//! by the library's [`Learner`]: the forward solve (newton, warm-started from the last
//! equilibrium) and the exact gradient of the group's loss with respect to every robot's
//! parameters (`full`, adjoint). Because robot `i`'s copy of a shared parameter enters only
//! robot `i`'s cost, the gradient of the total loss with respect to the shared value is the
//! sum of the per-robot gradients of its copies, summed over the groups. The update is Adam
//! on the logarithm of each learnable value (every shared value is positive), projected onto
//! its bounds; the best point seen is returned.

use super::game::{shared_indices, window_games, PedestrianSettings, SharedParams};
use super::Window;
use crate::error::GameError;
use crate::forward::ForwardSettings;
use crate::learn::{LearnSettings, Learner};

/// Settings of a shared-parameter learning run.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackLearnSettings {
    /// Adam iterations.
    pub iterations: usize,
    /// Adam's step on the logarithm of each value.
    pub lr: f64,
    /// How windows become games.
    pub pedestrians: PedestrianSettings,
    /// The forward solver of every group.
    pub forward: ForwardSettings,
}

impl Default for TrackLearnSettings {
    fn default() -> Self {
        TrackLearnSettings {
            iterations: 40,
            lr: 0.15,
            pedestrians: PedestrianSettings::default(),
            forward: ForwardSettings::default(),
        }
    }
}

/// One iteration of the run.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackIteration {
    /// Iteration (0 = the initial values).
    pub iteration: usize,
    /// Mean over the training people of the sum of squared position errors over the
    /// predicted steps (m²).
    pub loss: f64,
    /// The values evaluated (in `SHARED_NAMES` order).
    pub values: [f64; 5],
    /// The gradient of `loss` with respect to them (zero for fixed ones).
    pub gradient: [f64; 5],
    /// Groups whose forward solve failed or whose loss was not finite (left out).
    pub failed: usize,
}

/// What [`learn_shared`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackLearnResult {
    /// The learned parameters (the best iterate by training loss).
    pub params: SharedParams,
    /// Every iteration.
    pub history: Vec<TrackIteration>,
    /// Training windows, groups (games) and people.
    pub windows: usize,
    /// Games (connected groups of players).
    pub groups: usize,
    /// People (players summed over windows).
    pub people: usize,
    /// Players in the largest group.
    pub largest_group: usize,
}

/// The training loss of the shared parameters over every group of every window, with its
/// gradient: the object learning descends and the FD tests check.
pub struct SharedObjective {
    learners: Vec<Learner>,
    /// Per learner, per robot, the indices of the shared parameters in its θ.
    indices: Vec<Vec<[usize; 5]>>,
    params: SharedParams,
    people: usize,
    largest: usize,
}

impl SharedObjective {
    /// One learner per group of every window, at the parameters `params`.
    pub fn new(
        windows: &[Window],
        params: &SharedParams,
        s: &TrackLearnSettings,
    ) -> Result<Self, GameError> {
        let settings = LearnSettings {
            forward: s.forward.clone(),
            ..LearnSettings::default()
        };
        let mut learners = Vec::new();
        let mut indices = Vec::new();
        let (mut people, mut largest) = (0, 0);
        for w in windows {
            for g in window_games(w, params, &s.pedestrians)? {
                people += g.players.len();
                largest = largest.max(g.players.len());
                indices.push(g.game.robots.iter().map(shared_indices).collect());
                learners.push(Learner::new(&g.game, vec![g.demo(w)], settings.clone())?);
            }
        }
        if learners.is_empty() {
            return Err(GameError::Invalid(
                "learning needs at least one window with a player".into(),
            ));
        }
        Ok(SharedObjective {
            learners,
            indices,
            params: params.clone(),
            people,
            largest,
        })
    }

    /// Number of groups (games).
    pub fn groups(&self) -> usize {
        self.learners.len()
    }

    /// Number of people (players over all windows).
    pub fn people(&self) -> usize {
        self.people
    }

    /// Players in the largest group.
    pub fn largest_group(&self) -> usize {
        self.largest
    }

    /// Every robot's θ with the shared values `v`.
    fn thetas(&self, l: usize, v: &[f64; 5]) -> Vec<Vec<f64>> {
        let mut th = self.learners[l].game().thetas();
        for (t, idx) in th.iter_mut().zip(&self.indices[l]) {
            for (j, &k) in idx.iter().enumerate() {
                t[k] = v[j];
            }
        }
        th
    }

    /// The mean loss per person at `v` and, if asked, its gradient with respect to `v`
    /// (zero for fixed parameters); groups that fail are left out and counted.
    pub fn evaluate(
        &mut self,
        v: &[f64; 5],
        with_gradient: bool,
    ) -> Result<(f64, [f64; 5], usize), GameError> {
        let (mut loss, mut grad, mut failed) = (0.0, [0.0; 5], 0);
        for l in 0..self.learners.len() {
            let th = self.thetas(l, v);
            let (losses, grads) = if with_gradient {
                let e = self.learners[l].evaluate(&th)?;
                (e.losses, Some(e.grads))
            } else {
                (self.learners[l].loss(&th)?.0, None)
            };
            let total: f64 = losses.iter().sum();
            if !total.is_finite() {
                failed += 1;
                continue;
            }
            loss += total;
            for (g, idx) in grads.iter().flatten().zip(&self.indices[l]) {
                for (j, &k) in idx.iter().enumerate() {
                    if g[k].is_finite() {
                        grad[j] += g[k];
                    }
                }
            }
        }
        let n = self.people as f64;
        for (j, g) in grad.iter_mut().enumerate() {
            *g = if self.params.values[j].learnable {
                *g / n
            } else {
                0.0
            };
        }
        Ok((loss / n, grad, failed))
    }
}

/// Adam on `ln v` for the learnable values, projected onto the bounds.
struct LogAdam {
    m: [f64; 5],
    s: [f64; 5],
    t: i32,
}

impl LogAdam {
    fn step(&mut self, params: &SharedParams, v: &mut [f64; 5], grad: &[f64; 5], lr: f64) {
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        self.t += 1;
        for j in 0..5 {
            let sh = &params.values[j];
            if !sh.learnable {
                continue;
            }
            let g = grad[j] * v[j];
            self.m[j] = b1 * self.m[j] + (1.0 - b1) * g;
            self.s[j] = b2 * self.s[j] + (1.0 - b2) * g * g;
            let mh = self.m[j] / (1.0 - b1.powi(self.t));
            let sh2 = self.s[j] / (1.0 - b2.powi(self.t));
            let u = v[j].ln() - lr * mh / (sh2.sqrt() + eps);
            v[j] = u.exp().clamp(sh.lower, sh.upper);
        }
    }
}

/// Learns the shared parameters from `init` over the windows; `observer` sees every
/// iteration and may return `false` to stop.
pub fn learn_shared(
    windows: &[Window],
    init: &SharedParams,
    s: &TrackLearnSettings,
    observer: &mut dyn FnMut(&TrackIteration) -> bool,
) -> Result<TrackLearnResult, GameError> {
    init.validate()?;
    let mut objective = SharedObjective::new(windows, init, s)?;
    let mut v = init.current();
    let mut adam = LogAdam {
        m: [0.0; 5],
        s: [0.0; 5],
        t: 0,
    };
    let mut history: Vec<TrackIteration> = Vec::new();
    let mut best = (f64::INFINITY, v);
    for it in 0..=s.iterations {
        let (loss, gradient, failed) = objective.evaluate(&v, true)?;
        let rec = TrackIteration {
            iteration: it,
            loss,
            values: v,
            gradient,
            failed,
        };
        if loss < best.0 {
            best = (loss, v);
        }
        let go_on = observer(&rec);
        history.push(rec);
        if !go_on || it == s.iterations || crate::interrupt::requested() {
            break;
        }
        adam.step(init, &mut v, &gradient, s.lr);
    }
    let mut params = init.clone();
    params.set(&best.1);
    Ok(TrackLearnResult {
        params,
        history,
        windows: windows.len(),
        groups: objective.groups(),
        people: objective.people(),
        largest_group: objective.largest_group(),
    })
}
