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
    /// What the robot needs to go back to this round.
    pub snapshot: S,
}

/// The travelling rounds, oldest first.
pub(crate) struct Waves<S> {
    diameter: usize,
    /// Per open wave: its round, hops, number of maxima and snapshot.
    open: VecDeque<Open<S>>,
    /// Every open wave's running maxima, flattened in wave order: what goes on the next
    /// message, merged with the neighbours' in one pass over contiguous numbers.
    max: VecDeque<f64>,
}

struct Open<S> {
    round: usize,
    hops: usize,
    width: usize,
    snapshot: S,
}

impl<S> Waves<S> {
    pub(crate) fn new(diameter: usize) -> Self {
        Waves {
            diameter,
            open: VecDeque::new(),
            max: VecDeque::new(),
        }
    }

    /// Whether no wave is open.
    pub(crate) fn is_empty(&self) -> bool {
        self.open.is_empty()
    }

    /// Starts round `round`'s wave with this robot's own values.
    pub(crate) fn push(&mut self, round: usize, own: Vec<f64>, snapshot: S) {
        self.open.push_back(Open {
            round,
            hops: 0,
            width: own.len(),
            snapshot,
        });
        self.max.extend(own);
    }

    /// The running maxima of every open wave, oldest first, flattened (what goes on the
    /// next message).
    pub(crate) fn values(&self) -> Vec<f64> {
        self.max.iter().copied().collect()
    }

    /// Folds the neighbours' running maxima in (laid out as [`values`](Self::values)), one
    /// hop more for every wave. A maximum does not depend on the order it is taken in;
    /// NaN wins, and a missing number counts as NaN.
    pub(crate) fn merge(&mut self, theirs: &[Vec<f64>]) {
        for t in theirs {
            let (a, b) = self.max.as_mut_slices();
            let mut values = t.iter().copied().chain(std::iter::repeat(f64::NAN));
            for (slot, v) in a.iter_mut().chain(b.iter_mut()).zip(&mut values) {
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
        if self.open.front()?.hops < self.diameter {
            return None;
        }
        let w = self.open.pop_front()?;
        Some(Wave {
            round: w.round,
            max: self.max.drain(..w.width).collect(),
            snapshot: w.snapshot,
        })
    }

    /// Forgets every open wave (after going back to a decided round).
    pub(crate) fn clear(&mut self) {
        self.open.clear();
        self.max.clear();
    }
}
