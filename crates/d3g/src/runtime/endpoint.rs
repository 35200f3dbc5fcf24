//! One robot's endpoint: synchronous rounds with its neighbours over a [`Link`].
//!
//! A round is: send one message of the round's [`Kind`] to every neighbour, then wait for
//! one message of that round from every neighbour. The endpoint numbers the rounds, keeps
//! messages that arrive early (a fast neighbour already in the next round), ignores stale
//! (old round) and duplicated messages, refuses messages from robots that are not its
//! neighbours, and counts all of it. Every wait has a deadline: a neighbour that stays
//! silent is reported lost, and an `Abort` naming it is flooded so that every robot stops.

use super::message::{Kind, Message};
use super::Traffic;
use std::time::{Duration, Instant};

/// Why a round could not complete.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NetError {
    /// A neighbour sent nothing for this round before the deadline (or its link closed).
    #[error("robot {robot} was lost in round {round}: no message within {timeout_ms} ms")]
    Lost {
        /// The silent neighbour.
        robot: usize,
        /// The round that did not complete.
        round: u64,
        /// The deadline that passed.
        timeout_ms: u64,
    },
    /// Another robot lost a neighbour (or failed) and told everyone to stop.
    #[error("stopped because robot {robot} was lost in round {round} (reported by robot {by})")]
    Aborted {
        /// The robot that was lost (or failed).
        robot: usize,
        /// The round in which it was lost.
        round: u64,
        /// The robot that noticed.
        by: usize,
    },
    /// A neighbour sent a message of another kind for this round: the robots are not
    /// running the same algorithm or settings.
    #[error(
        "robots out of step in round {round}: expected a `{expected}` message from robot {from}, got `{got}`"
    )]
    OutOfStep {
        /// The round.
        round: u64,
        /// The neighbour.
        from: usize,
        /// The kind this robot expected.
        expected: &'static str,
        /// The kind that came.
        got: &'static str,
    },
    /// A neighbour's endpoint could not be reached at start-up.
    #[error("cannot reach robot {robot} at {endpoint}: {reason}")]
    Unreachable {
        /// The neighbour.
        robot: usize,
        /// Its endpoint.
        endpoint: String,
        /// What failed.
        reason: String,
    },
    /// The computation was asked to stop (Ctrl-C).
    #[error("interrupted")]
    Interrupted,
    /// The transport itself failed.
    #[error("transport failure: {0}")]
    Transport(String),
}

impl NetError {
    /// The robot this error blames and the round, when it names one.
    pub fn lost(&self) -> Option<(usize, u64)> {
        match self {
            NetError::Lost { robot, round, .. } | NetError::Aborted { robot, round, .. } => {
                Some((*robot, *round))
            }
            _ => None,
        }
    }
}

/// Carries messages of one robot: to its neighbours and from them.
pub trait Link: Send {
    /// Hands a message to the network (does not wait for delivery). A receiver that is gone
    /// is not an error here: its silence is found by the receiving side's deadline.
    fn send(&mut self, msg: Message) -> Result<(), NetError>;
    /// The next message for this robot, waiting at most until `deadline`; `Ok(None)` when
    /// the deadline passed.
    fn recv(&mut self, deadline: Instant) -> Result<Option<Message>, NetError>;
    /// The messages there are once at least `want` have arrived (or an abort has, or
    /// `deadline` passed: then whatever arrived, maybe none). A link that can wait for
    /// several at once (in-process) wakes its robot once per round instead of once per
    /// message; the default takes one.
    fn recv_batch(&mut self, want: usize, deadline: Instant) -> Result<Vec<Message>, NetError> {
        let _ = want;
        Ok(self.recv(deadline)?.into_iter().collect())
    }
}

/// Whether `inbox` holds what a [`Link::recv_batch`] for `want` messages waits for: that
/// many, or an abort (the in-process drivers' wake-up rule).
pub(super) fn batch_complete(inbox: &[Message], want: usize) -> bool {
    inbox.len() >= want || inbox.iter().any(|m| m.kind == Kind::Abort)
}

/// Messages an endpoint dropped, by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Dropped {
    /// From an earlier round than the one being collected.
    pub stale: u64,
    /// A second message from the same neighbour for the same round.
    pub duplicate: u64,
    /// From a robot that is not a neighbour, or addressed to another robot.
    pub refused: u64,
}

/// What an endpoint knows of the team without asking anyone: its robot, its neighbours,
/// the team size and the graph's diameter (the rounds a consensus needs). All of it is in
/// the scenario that every robot reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    /// This robot.
    pub robot: usize,
    /// Its neighbours, ascending.
    pub neighbours: Vec<usize>,
    /// Robots in the team.
    pub robots: usize,
    /// The graph's diameter.
    pub diameter: usize,
}

/// One robot's endpoint (see the module doc).
pub struct Endpoint {
    place: Place,
    link: Box<dyn Link>,
    round: u64,
    early: Vec<Message>,
    timeout: Duration,
    traffic: Traffic,
    dropped: Dropped,
    compute: Duration,
    waiting: Duration,
    since: Instant,
}

impl Endpoint {
    /// An endpoint at `place` over `link`; every wait for a round gives up after `timeout`.
    pub fn new(place: Place, link: Box<dyn Link>, timeout: Duration) -> Self {
        Endpoint {
            place,
            link,
            round: 0,
            early: Vec::new(),
            timeout,
            traffic: Traffic::default(),
            dropped: Dropped::default(),
            compute: Duration::ZERO,
            waiting: Duration::ZERO,
            since: Instant::now(),
        }
    }

    /// This robot.
    pub fn robot(&self) -> usize {
        self.place.robot
    }

    /// Its neighbours, ascending.
    pub fn neighbours(&self) -> &[usize] {
        &self.place.neighbours
    }

    /// Robots in the team.
    pub fn robots(&self) -> usize {
        self.place.robots
    }

    /// Rounds a consensus over the graph takes.
    pub fn diameter(&self) -> usize {
        self.place.diameter
    }

    /// Rounds completed so far.
    pub fn round(&self) -> u64 {
        self.round
    }

    /// What this robot sent so far (its rounds, messages and bytes).
    pub fn traffic(&self) -> &Traffic {
        &self.traffic
    }

    /// Messages this robot dropped so far.
    pub fn dropped(&self) -> &Dropped {
        &self.dropped
    }

    /// Seconds spent computing (holding the gate, between rounds) and waiting for
    /// messages, so far.
    pub fn times(&self) -> (f64, f64) {
        let open = self.since.elapsed();
        (
            (self.compute + open).as_secs_f64(),
            self.waiting.as_secs_f64(),
        )
    }

    /// One round in which the same numbers go to every neighbour; returns every
    /// neighbour's numbers, in neighbour order.
    pub fn exchange(&mut self, kind: Kind, data: &[f64]) -> Result<Vec<Vec<f64>>, NetError> {
        let out = vec![data.to_vec(); self.place.neighbours.len()];
        self.exchange_each(kind, out)
    }

    /// One round in which `data[k]` goes to the k-th neighbour; returns every neighbour's
    /// numbers, in neighbour order.
    pub fn exchange_each(
        &mut self,
        kind: Kind,
        data: Vec<Vec<f64>>,
    ) -> Result<Vec<Vec<f64>>, NetError> {
        debug_assert_eq!(data.len(), self.place.neighbours.len());
        if crate::interrupt::requested() {
            return Err(NetError::Interrupted);
        }
        self.round += 1;
        let round = self.round;
        let consensus = matches!(kind, Kind::Max | Kind::Gather);
        for (&to, payload) in self.place.neighbours.iter().zip(data) {
            let msg = Message {
                from: self.place.robot,
                to,
                round,
                kind,
                data: payload,
            };
            self.traffic.messages += 1;
            self.traffic.bytes += msg.payload_bytes();
            if consensus {
                self.traffic.consensus_messages += 1;
            }
            self.link.send(msg)?;
        }
        self.traffic.rounds += 1;
        self.pause();
        let got = self.collect(kind, round);
        self.resume();
        match got {
            Ok(v) => Ok(v),
            Err(e) => {
                self.flood_abort(&e, None);
                Err(e)
            }
        }
    }

    /// Tells every neighbour to stop because of `err` (best effort; used when this robot
    /// fails for a reason of its own, e.g. its algorithm refused to go on).
    pub fn abort(&mut self, err: &NetError) {
        self.flood_abort(err, None);
    }

    /// Max-consensus: after `diameter` rounds every robot holds the largest value. NaN
    /// wins (a non-finite value anywhere must stop everyone).
    pub fn max(&mut self, value: f64) -> Result<f64, NetError> {
        Ok(self.max_all(&[value])?[0])
    }

    /// Max-consensus on several numbers at once (entry by entry, NaN wins): one
    /// consensus' messages for all of them.
    pub fn max_all(&mut self, values: &[f64]) -> Result<Vec<f64>, NetError> {
        let mut current = values.to_vec();
        for _ in 0..self.place.diameter {
            for v in self.exchange(Kind::Max, &current)? {
                for (k, c) in current.iter_mut().enumerate() {
                    let v = v.get(k).copied().unwrap_or(f64::NAN);
                    *c = if v.is_nan() || c.is_nan() {
                        f64::NAN
                    } else {
                        c.max(v)
                    };
                }
            }
        }
        Ok(current)
    }

    /// Everyone's numbers (index = robot), flooded over `diameter` rounds; each round a
    /// robot sends only what it learned in the round before. For exact team totals.
    pub fn gather(&mut self, own: &[f64]) -> Result<Vec<Vec<f64>>, NetError> {
        let m = self.place.robots;
        let mut known: Vec<Option<Vec<f64>>> = vec![None; m];
        known[self.place.robot] = Some(own.to_vec());
        let mut fresh = vec![self.place.robot];
        for _ in 0..self.place.diameter {
            let mut packet = Vec::new();
            for &r in &fresh {
                let v = known[r].as_ref().expect("fresh entries are known");
                packet.push(r as f64);
                packet.push(v.len() as f64);
                packet.extend_from_slice(v);
            }
            fresh.clear();
            for data in self.exchange(Kind::Gather, &packet)? {
                let mut k = 0;
                while k + 2 <= data.len() {
                    let (r, n) = (data[k] as usize, data[k + 1] as usize);
                    let Some(v) = data.get(k + 2..k + 2 + n) else {
                        break;
                    };
                    if r < m && known[r].is_none() {
                        known[r] = Some(v.to_vec());
                        fresh.push(r);
                    }
                    k += 2 + n;
                }
            }
            fresh.sort_unstable();
        }
        Ok(known.into_iter().map(Option::unwrap_or_default).collect())
    }

    fn pause(&mut self) {
        self.compute += self.since.elapsed();
        self.since = Instant::now();
    }

    fn resume(&mut self) {
        self.waiting += self.since.elapsed();
        self.since = Instant::now();
    }

    /// Waits for one message of `round` from every neighbour.
    fn collect(&mut self, kind: Kind, round: u64) -> Result<Vec<Vec<f64>>, NetError> {
        let nbrs = self.place.neighbours.clone();
        let mut got: Vec<Option<Vec<f64>>> = vec![None; nbrs.len()];
        let mut missing = nbrs.len();
        let early = std::mem::take(&mut self.early);
        for msg in early {
            if msg.round == round {
                self.accept(msg, kind, round, &nbrs, &mut got, &mut missing)?;
            } else {
                self.early.push(msg);
            }
        }
        let deadline = Instant::now() + self.timeout;
        while missing > 0 {
            // Wake up at least every 100 ms to notice a stop request.
            let slice = deadline.min(Instant::now() + Duration::from_millis(100));
            let batch = self.link.recv_batch(missing, slice)?;
            if !batch.is_empty() {
                for msg in batch {
                    self.sort(msg, kind, round, &nbrs, &mut got, &mut missing)?;
                }
            } else if crate::interrupt::requested() {
                return Err(NetError::Interrupted);
            } else if Instant::now() >= deadline {
                let silent = nbrs
                    .iter()
                    .zip(&got)
                    .find(|(_, g)| g.is_none())
                    .map(|(&j, _)| j)
                    .expect("a neighbour is missing");
                return Err(NetError::Lost {
                    robot: silent,
                    round,
                    timeout_ms: self.timeout.as_millis() as u64,
                });
            }
        }
        Ok(got.into_iter().map(|g| g.expect("all arrived")).collect())
    }

    /// Files an arriving message: abort, refused, stale, early or this round's.
    fn sort(
        &mut self,
        msg: Message,
        kind: Kind,
        round: u64,
        nbrs: &[usize],
        got: &mut [Option<Vec<f64>>],
        missing: &mut usize,
    ) -> Result<(), NetError> {
        if msg.to != self.place.robot || nbrs.binary_search(&msg.from).is_err() {
            self.dropped.refused += 1;
            return Ok(());
        }
        if msg.kind == Kind::Abort {
            let lost = msg.data.first().map_or(msg.from, |&v| v as usize);
            let at = msg.data.get(1).map_or(round, |&v| v as u64);
            let err = NetError::Aborted {
                robot: lost,
                round: at,
                by: msg.data.get(2).map_or(msg.from, |&v| v as usize),
            };
            self.flood_abort(&err, Some(msg.from));
            return Err(err);
        }
        if msg.round < round {
            self.dropped.stale += 1;
            return Ok(());
        }
        if msg.round > round {
            if self
                .early
                .iter()
                .any(|e| e.from == msg.from && e.round == msg.round)
            {
                self.dropped.duplicate += 1;
            } else {
                self.early.push(msg);
            }
            return Ok(());
        }
        self.accept(msg, kind, round, nbrs, got, missing)
    }

    fn accept(
        &mut self,
        msg: Message,
        kind: Kind,
        round: u64,
        nbrs: &[usize],
        got: &mut [Option<Vec<f64>>],
        missing: &mut usize,
    ) -> Result<(), NetError> {
        let k = nbrs.binary_search(&msg.from).expect("checked neighbour");
        if got[k].is_some() {
            self.dropped.duplicate += 1;
            return Ok(());
        }
        if msg.kind != kind {
            return Err(NetError::OutOfStep {
                round,
                from: msg.from,
                expected: kind.name(),
                got: msg.kind.name(),
            });
        }
        got[k] = Some(msg.data);
        *missing -= 1;
        Ok(())
    }

    /// Sends `Abort [lost, round, by]` to every neighbour except `except` (best effort).
    fn flood_abort(&mut self, err: &NetError, except: Option<usize>) {
        let me = self.place.robot;
        let (lost, round, by) = match err {
            NetError::Aborted { robot, round, by } => (*robot, *round, *by),
            other => {
                let (r, q) = other.lost().unwrap_or((me, self.round));
                (r, q, me)
            }
        };
        for &to in &self.place.neighbours {
            if Some(to) == except || to == lost {
                continue;
            }
            let _ = self.link.send(Message {
                from: me,
                to,
                round: self.round,
                kind: Kind::Abort,
                data: vec![lost as f64, round as f64, by as f64],
            });
        }
    }
}
