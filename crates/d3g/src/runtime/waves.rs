//! Stopping rules that ride on the messages a solver sends anyway: per round, a few
//! numbers whose team maximum decides the round (a residual, failure flags). Each round's
//! running maxima travel on the next rounds' states messages; once they have made as many
//! hops as the graph's diameter every robot holds the team maximum and decides that round,
//! the same way everywhere. Robots keep computing meanwhile and go back to the decided
//! round's snapshot when it stops them, so the result is the one a max-consensus after
//! every round gives — at the price of `diameter` rounds of computation at the end, and no
//! consensus rounds of its own.

use std::collections::VecDeque;

/// A round whose team maxima are still travelling.
pub(crate) struct Wave<S> {
    /// The round it belongs to.
    pub round: usize,
    /// The running maxima so far (NaN wins).
    pub max: Vec<f64>,
    /// Hops made.
    hops: usize,
    /// What the robot needs to go back to this round.
    pub snapshot: S,
}

/// The travelling rounds, oldest first.
pub(crate) struct Waves<S> {
    diameter: usize,
    open: VecDeque<Wave<S>>,
}

impl<S> Waves<S> {
    pub(crate) fn new(diameter: usize) -> Self {
        Waves {
            diameter,
            open: VecDeque::new(),
        }
    }

    /// Whether no wave is open.
    pub(crate) fn is_empty(&self) -> bool {
        self.open.is_empty()
    }

    /// Starts round `round`'s wave with this robot's own values.
    pub(crate) fn push(&mut self, round: usize, own: Vec<f64>, snapshot: S) {
        self.open.push_back(Wave {
            round,
            max: own,
            hops: 0,
            snapshot,
        });
    }

    /// The running maxima of every open wave, oldest first, flattened (what goes on the
    /// next message); `width` numbers per wave.
    pub(crate) fn values(&self) -> Vec<f64> {
        self.open
            .iter()
            .flat_map(|w| w.max.iter().copied())
            .collect()
    }

    /// Folds the neighbours' running maxima in (laid out as [`values`](Self::values)), one
    /// hop more for every wave.
    pub(crate) fn merge(&mut self, theirs: &[Vec<f64>]) {
        // Neighbour by neighbour, each one's numbers in order (a maximum does not depend
        // on the order it is taken in; at 1024 robots some 60 waves are open, and
        // jumping between the neighbours' vectors per number was 8 % of an iteration).
        for t in theirs {
            let mut values = t.iter();
            for slot in self.open.iter_mut().flat_map(|w| w.max.iter_mut()) {
                let v = values.next().copied().unwrap_or(f64::NAN);
                *slot = if v.is_nan() || slot.is_nan() {
                    f64::NAN
                } else {
                    slot.max(v)
                };
            }
        }
        for w in &mut self.open {
            w.hops += 1;
        }
    }

    /// The oldest wave, if it has crossed the diameter (every robot now holds its team
    /// maxima).
    pub(crate) fn pop_decided(&mut self) -> Option<Wave<S>> {
        if self.open.front()?.hops >= self.diameter {
            self.open.pop_front()
        } else {
            None
        }
    }

    /// Forgets every open wave (after going back to a decided round).
    pub(crate) fn clear(&mut self) {
        self.open.clear();
    }
}
