//! The parameters being learned, Θ = (θ_1, …, θ_m): one value vector per robot together
//! with which entries are learnable and the bounds of the projection Π.
//!
//! Built once from the game; the learner and the optimizers read the mask and the bounds
//! only from here, and an evaluation writes the values into its games at one point
//! ([`Theta::apply`]).
//!
//! Ties ([`Theta::tied`]) make several robots' copies of a parameter one unknown: the
//! copies keep their own columns, hold the same value, and [`Theta::sum_ties`] gives every
//! copy the sum of the copies' gradients.

use super::tie::Tie;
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
    /// Display names (for messages).
    names: Vec<Vec<String>>,
    /// The ties (disjoint), and per robot and parameter the tie it belongs to.
    ties: Vec<Tie>,
    tie_of: Vec<Vec<Option<usize>>>,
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
            tie_of: learnable.iter().map(|l| vec![None; l.len()]).collect(),
            learnable,
            lower: per_robot(&|p| p.lower),
            upper: per_robot(&|p| p.upper),
            columns,
            names: game
                .robots
                .iter()
                .map(|r| r.params.iter().map(|p| p.name.clone()).collect())
                .collect(),
            ties: Vec::new(),
            extra_from: Vec::new(),
        }
    }

    /// Several parameter sets as one, robot after robot (e.g. the games of a joint
    /// learning run: game g's robot i is robot `offset_g + i` here), with their ties.
    pub fn stack(parts: &[Theta]) -> Theta {
        let mut t = Theta {
            values: Vec::new(),
            learnable: Vec::new(),
            lower: Vec::new(),
            upper: Vec::new(),
            columns: Vec::new(),
            names: Vec::new(),
            ties: Vec::new(),
            tie_of: Vec::new(),
            extra_from: Vec::new(),
        };
        for p in parts {
            let offset = t.values.len();
            let n_ties = t.ties.len();
            t.values.extend(p.values.iter().cloned());
            t.learnable.extend(p.learnable.iter().cloned());
            t.lower.extend(p.lower.iter().cloned());
            t.upper.extend(p.upper.iter().cloned());
            t.names.extend(p.names.iter().cloned());
            // A part without extra entries: every entry is a parameter.
            if p.extra_from.is_empty() {
                t.extra_from.extend(p.values.iter().map(Vec::len));
            } else {
                t.extra_from.extend(p.extra_from.iter().copied());
            }
            t.columns
                .extend(p.columns.iter().map(|&(i, k)| (i + offset, k)));
            t.ties.extend(p.ties.iter().map(|x| x.shifted(offset)));
            t.tie_of.extend(
                p.tie_of
                    .iter()
                    .map(|r| r.iter().map(|o| o.map(|x| x + n_ties)).collect()),
            );
        }
        t
    }

    /// The same parameters with `ties` (disjoint, see [`merge`](super::tie::merge)) added:
    /// refuses a copy that is out of range, not learnable, already tied, or whose bounds
    /// differ from the tie's first copy (naming the tie, the robot and the parameter).
    pub fn tied(mut self, ties: &[Tie]) -> Result<Theta, String> {
        for tie in ties {
            let t = self.ties.len();
            let Some(&(i0, k0)) = tie.copies.first() else {
                return Err(format!("tie `{}` has no parameter", tie.name));
            };
            for &(i, k) in &tie.copies {
                if i >= self.robots() || k >= self.len(i) {
                    return Err(format!(
                        "tie `{}`: robot {i} has no parameter {k}",
                        tie.name
                    ));
                }
                let what = format!("tie `{}`: robot {i}'s `{}`", tie.name, self.names[i][k]);
                if !self.learnable[i][k] {
                    return Err(format!("{what} is not learnable"));
                }
                if let Some(other) = self.tie_of[i][k] {
                    return Err(format!(
                        "{what} is already in tie `{}`",
                        self.ties[other].name
                    ));
                }
                let (lo, hi) = (self.lower[i][k], self.upper[i][k]);
                let (lo0, hi0) = (self.lower[i0][k0], self.upper[i0][k0]);
                if lo.to_bits() != lo0.to_bits() || hi.to_bits() != hi0.to_bits() {
                    return Err(format!(
                        "{what} has bounds [{lo}, {hi}], robot {i0}'s `{}` [{lo0}, {hi0}]: \
                         tied copies need the same bounds",
                        self.names[i0][k0]
                    ));
                }
                self.tie_of[i][k] = Some(t);
            }
            self.ties.push(tie.clone());
        }
        Ok(self)
    }

    /// The ties.
    pub fn ties(&self) -> &[Tie] {
        &self.ties
    }

    /// The tie robot i's parameter k belongs to, if any.
    pub fn tie_of(&self, i: usize, k: usize) -> Option<usize> {
        self.tie_of[i][k]
    }

    /// Refuses values in which the copies of a tie differ (naming the tie and two
    /// copies): a tie is one unknown, so it starts from one value.
    pub fn check_tied_values(&self) -> Result<(), String> {
        for tie in &self.ties {
            let (i0, k0) = tie.copies[0];
            let v0 = self.values[i0][k0];
            for &(i, k) in &tie.copies[1..] {
                let v = self.values[i][k];
                if v.to_bits() != v0.to_bits() {
                    return Err(format!(
                        "tie `{}`: robot {i0} starts `{}` at {v0}, robot {i} at {v}: tied \
                         copies need the same initial value",
                        tie.name, self.names[i0][k0]
                    ));
                }
            }
        }
        Ok(())
    }

    /// Replaces every tied copy's entry of per-robot vectors (gradients) by the sum of the
    /// tie's copies, summed in the order of the copies (ascending robot), so that every
    /// copy gets the same bits. A missing entry (a robot's vector too short, e.g. a
    /// message that did not arrive) makes the sum NaN: a failed evaluation, not a panic.
    pub fn sum_ties(&self, per_robot: &mut [Vec<f64>]) {
        for tie in &self.ties {
            let total = tie.copies.iter().fold(0.0, |acc, &(i, k)| {
                acc + per_robot
                    .get(i)
                    .and_then(|v| v.get(k))
                    .copied()
                    .unwrap_or(f64::NAN)
            });
            for &(i, k) in &tie.copies {
                if let Some(x) = per_robot.get_mut(i).and_then(|v| v.get_mut(k)) {
                    *x = total;
                }
            }
        }
    }

    /// The robots linked to robot i through ties (directly or through other robots),
    /// robot i included, ascending: the robots whose parameters move together with its.
    pub fn linked(&self, i: usize) -> Vec<usize> {
        let mut seen = vec![false; self.robots()];
        let mut stack = vec![i];
        seen[i] = true;
        while let Some(j) = stack.pop() {
            for t in self.tie_of[j].iter().flatten() {
                for r in self.ties[*t].robots() {
                    if !seen[r] {
                        seen[r] = true;
                        stack.push(r);
                    }
                }
            }
        }
        (0..self.robots()).filter(|&j| seen[j]).collect()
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
            t.names[i].extend((0..e.len()).map(|c| format!("x0[{c}]")));
            t.tie_of[i].extend(e.iter().map(|_| None));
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

    /// The same parameters with only the robots in `robots` learnable (e.g. robot i's
    /// [`linked`](Theta::linked) robots: what robot i's own optimizer must move together
    /// when it shares parameters); without ties, `only_robots(&[i])` is [`Theta::only`].
    pub fn only_robots(&self, robots: &[usize]) -> Self {
        let mut t = self.clone();
        for (j, l) in t.learnable.iter_mut().enumerate() {
            if !robots.contains(&j) {
                l.iter_mut().for_each(|on| *on = false);
            }
        }
        t.columns.retain(|&(j, _)| robots.contains(&j));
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

    /// Replaces robot i's values (all its parameters).
    pub fn set_robot_values(&mut self, i: usize, values: &[f64]) {
        for (a, &b) in self.values[i].iter_mut().zip(values) {
            *a = b;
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
