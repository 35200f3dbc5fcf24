//! The parameters being learned, Θ = (θ_1, …, θ_m): one value vector per robot together
//! with which entries are learnable and the bounds of the projection Π.
//!
//! Built once from the game; the learner and the optimizers read the mask and the bounds
//! only from here, and an evaluation writes the values into its games at one point
//! ([`Theta::apply`]).

use crate::game::Game;

/// Per-robot parameter values with the learnable mask and the projection bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct Theta {
    values: Vec<Vec<f64>>,
    learnable: Vec<Vec<bool>>,
    lower: Vec<Vec<f64>>,
    upper: Vec<Vec<f64>>,
    /// `(robot, parameter index)` of every learnable parameter, robot by robot.
    columns: Vec<(usize, usize)>,
    /// Per robot, where the entries of [`Theta::with_extra`] start (empty: none).
    extra_from: Vec<usize>,
}

impl Theta {
    /// The game's parameters: its current values, learnable flags and bounds.
    pub fn from_game(game: &Game) -> Self {
        let per_robot = |f: &dyn Fn(&crate::game::Param) -> f64| -> Vec<Vec<f64>> {
            game.robots
                .iter()
                .map(|r| r.params.iter().map(f).collect())
                .collect()
        };
        let learnable: Vec<Vec<bool>> = game
            .robots
            .iter()
            .map(|r| r.params.iter().map(|p| p.learnable).collect())
            .collect();
        let columns = columns_of(&learnable);
        Theta {
            values: per_robot(&|p| p.value),
            learnable,
            lower: per_robot(&|p| p.lower),
            upper: per_robot(&|p| p.upper),
            columns,
            extra_from: Vec::new(),
        }
    }

    /// The same parameters with learnable, unbounded entries `extra[i]` appended to robot
    /// i's (the learned initial states of [`super::initial`]).
    pub fn with_extra(&self, extra: &[Vec<f64>]) -> Self {
        let mut t = self.clone();
        t.extra_from = t.values.iter().map(Vec::len).collect();
        for (i, e) in extra.iter().enumerate().take(t.values.len()) {
            t.values[i].extend_from_slice(e);
            t.learnable[i].extend(e.iter().map(|_| true));
            t.lower[i].extend(e.iter().map(|_| f64::NEG_INFINITY));
            t.upper[i].extend(e.iter().map(|_| f64::INFINITY));
        }
        t.columns = columns_of(&t.learnable);
        t
    }

    /// The same parameters with only robot i's learnable: what robot i's own optimizer
    /// moves (the other robots' entries are never read).
    pub fn only(&self, i: usize) -> Self {
        let mut t = self.clone();
        for (j, l) in t.learnable.iter_mut().enumerate() {
            if j != i {
                l.iter_mut().for_each(|on| *on = false);
            }
        }
        t.columns.retain(|&(j, _)| j == i);
        t
    }

    /// Per-robot values θ_i (all parameters, fixed ones included).
    pub fn values(&self) -> &[Vec<f64>] {
        &self.values
    }

    /// Replaces the values (one vector per robot, all parameters); entries beyond the
    /// game's shape are ignored, missing ones keep their value, as [`Game::set_thetas`].
    pub fn set_values(&mut self, values: &[Vec<f64>]) {
        for (mine, theirs) in self.values.iter_mut().zip(values) {
            for (a, &b) in mine.iter_mut().zip(theirs) {
                *a = b;
            }
        }
    }

    /// Number of robots.
    pub fn robots(&self) -> usize {
        self.values.len()
    }

    /// Number of robot i's parameters (learnable or not).
    pub fn len(&self, i: usize) -> usize {
        self.values[i].len()
    }

    /// Whether no robot has a parameter.
    pub fn is_empty(&self) -> bool {
        self.values.iter().all(Vec::is_empty)
    }

    /// Whether robot i's parameter k is learnable.
    pub fn is_learnable(&self, i: usize, k: usize) -> bool {
        self.learnable[i][k]
    }

    /// `(robot, parameter index)` of every learnable parameter, robot by robot (the
    /// columns of the sensitivity systems).
    pub fn columns(&self) -> &[(usize, usize)] {
        &self.columns
    }

    /// Indices of robot i's learnable parameters.
    pub fn learnable_indices(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.learnable[i]
            .iter()
            .enumerate()
            .filter(|(_, &on)| on)
            .map(|(k, _)| k)
    }

    /// The size a step of robot i's entry k is measured against: `max(|θ|, 1e-3)` for a
    /// parameter (weights live on their own scale), `max(|θ|, 1)` for an entry of
    /// [`Theta::with_extra`] (an initial state: a heading may be near zero).
    pub fn step_scale(&self, i: usize, k: usize) -> f64 {
        let floor = if self.extra_from.get(i).is_some_and(|&e| k >= e) {
            1.0
        } else {
            1e-3
        };
        self.values[i][k].abs().max(floor)
    }

    /// Moves robot i's parameter k to `new` projected onto its bounds and returns the
    /// relative change `|Δ| / max(1, |old|)`.
    pub fn update(&mut self, i: usize, k: usize, new: f64) -> f64 {
        let old = self.values[i][k];
        let new = new.clamp(self.lower[i][k], self.upper[i][k]);
        self.values[i][k] = new;
        (new - old).abs() / old.abs().max(1.0)
    }

    /// Zeroes the entries of per-robot vectors (e.g. gradients) that belong to fixed
    /// parameters.
    pub fn mask(&self, per_robot: &mut [Vec<f64>]) {
        for (l, v) in self.learnable.iter().zip(per_robot) {
            for (&on, x) in l.iter().zip(v.iter_mut()) {
                if !on {
                    *x = 0.0;
                }
            }
        }
    }

    /// One zero vector per robot, one entry per parameter.
    pub fn zeros(&self) -> Vec<Vec<f64>> {
        self.values.iter().map(|v| vec![0.0; v.len()]).collect()
    }

    /// Writes the values into a game with the same robots and parameters.
    pub fn apply(&self, game: &mut Game) {
        game.set_thetas(&self.values);
    }
}

/// `(robot, index)` of every learnable entry, robot by robot.
fn columns_of(learnable: &[Vec<bool>]) -> Vec<(usize, usize)> {
    learnable
        .iter()
        .enumerate()
        .flat_map(|(i, l)| {
            l.iter()
                .enumerate()
                .filter(|(_, &on)| on)
                .map(move |(k, _)| (i, k))
        })
        .collect()
}
