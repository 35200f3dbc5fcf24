//! The per-robot runtime: each robot's [`Endpoint`] (synchronous rounds of typed messages
//! with its neighbours, consensus, deadlines), the in-process drivers that run a team of
//! agents as fibers or on threads ([`run_in_process`]), and the accounting of what crosses
//! each edge.

mod endpoint;
mod fibers;
mod message;
mod team;
pub(crate) mod waves;

pub use endpoint::{Dropped, Endpoint, Link, NetError, Place};
pub use message::{Kind, Message, WireError};
pub use team::{
    first_error, places, run_in_process, run_in_process_led, TeamRun, IN_PROCESS_TIMEOUT,
};

use crate::graph::Graph;

/// Messages and bytes exchanged between neighbours.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Traffic {
    /// Number of point-to-point messages.
    pub messages: u64,
    /// Payload bytes (8 per f64).
    pub bytes: u64,
    /// Of which: messages spent on max-consensus for global stopping rules.
    pub consensus_messages: u64,
    /// Communication rounds (each robot sends to all neighbours once per round).
    pub rounds: u64,
}

impl Traffic {
    /// One round in which every robot i sends `floats(i)` numbers to each neighbour.
    pub fn exchange(&mut self, graph: &Graph, floats: impl Fn(usize) -> usize) {
        for i in 0..graph.len() {
            let deg = graph.neighbours(i).len() as u64;
            self.messages += deg;
            self.bytes += deg * 8 * floats(i) as u64;
        }
        self.rounds += 1;
    }

    /// A max-consensus over the graph on one number per robot: `diameter` rounds in which
    /// every robot sends its running maximum to every neighbour.
    pub fn max_consensus(&mut self, graph: &Graph, diameter: usize) {
        let directed = 2 * graph.edge_count() as u64;
        let msgs = directed * diameter as u64;
        self.messages += msgs;
        self.consensus_messages += msgs;
        self.bytes += 8 * msgs;
        self.rounds += diameter as u64;
    }

    /// Adds another tally.
    pub fn add(&mut self, other: &Traffic) {
        self.messages += other.messages;
        self.bytes += other.bytes;
        self.consensus_messages += other.consensus_messages;
        self.rounds += other.rounds;
    }
}

/// How agents are executed within a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Execution {
    /// One agent after another (deterministic, the default).
    #[default]
    Sequential,
    /// Agents split over this many threads. Rounds are synchronous (Jacobi), so the result
    /// is identical to `Sequential`.
    Threads(usize),
}

impl Execution {
    /// `Sequential` for at most one thread, else that many threads.
    pub fn with_threads(threads: usize) -> Self {
        if threads <= 1 {
            Execution::Sequential
        } else {
            Execution::Threads(threads)
        }
    }

    /// Threads the work may use (1 for `Sequential`).
    pub fn threads(self) -> usize {
        match self {
            Execution::Sequential => 1,
            Execution::Threads(n) => n.max(1),
        }
    }
}

/// Per-robot compute clock: while started (on the calling thread), [`run_in_process`]
/// adds every robot's compute time (its time between rounds, excluding the waits for its
/// neighbours) to that robot's total, so that a benchmark can report what one robot's
/// processor spends.
pub mod agent_clock {
    use std::cell::RefCell;

    thread_local! {
        static CLOCK: RefCell<Option<AgentTimes>> = const { RefCell::new(None) };
    }

    /// Accumulated per-agent step time.
    #[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
    pub struct AgentTimes {
        /// Seconds spent in each agent's steps (index = agent; grown as agents appear).
        pub seconds: Vec<f64>,
        /// Steps timed per agent.
        pub steps: Vec<u64>,
    }

    impl AgentTimes {
        /// Largest per-agent total (s); 0 when nothing was timed.
        pub fn max(&self) -> f64 {
            self.seconds.iter().copied().fold(0.0, f64::max)
        }
        /// Mean per-agent total over the agents that ran (s); 0 when nothing was timed.
        pub fn mean(&self) -> f64 {
            if self.seconds.is_empty() {
                0.0
            } else {
                self.seconds.iter().sum::<f64>() / self.seconds.len() as f64
            }
        }
        /// Sum over agents (s).
        pub fn sum(&self) -> f64 {
            self.seconds.iter().sum()
        }
    }

    /// Starts (or restarts from zero) the clock on this thread.
    pub fn start() {
        CLOCK.with(|c| *c.borrow_mut() = Some(AgentTimes::default()));
    }

    /// Stops the clock on this thread and returns what it measured (`None` if it was not
    /// started).
    pub fn stop() -> Option<AgentTimes> {
        CLOCK.with(|c| c.borrow_mut().take())
    }

    /// Whether the clock runs on this thread.
    pub fn running() -> bool {
        CLOCK.with(|c| c.borrow().is_some())
    }

    /// Adds one step's time per agent, `times[i]` for agent i.
    pub(crate) fn record(times: &[f64]) {
        CLOCK.with(|c| {
            if let Some(t) = c.borrow_mut().as_mut() {
                if t.seconds.len() < times.len() {
                    t.seconds.resize(times.len(), 0.0);
                    t.steps.resize(times.len(), 0);
                }
                for (i, &s) in times.iter().enumerate() {
                    t.seconds[i] += s;
                    t.steps[i] += 1;
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agent_clock_times_each_agent_only_while_started() {
        use crate::graph::{Graph, GraphKind};
        let g = Graph::build(&GraphKind::Path, 4, &[]).unwrap();
        let step = |i: usize, ep: &mut Endpoint| ep.exchange(Kind::States, &[i as f64]);
        let _ = run_in_process(&g, Execution::Sequential, step);
        assert!(agent_clock::stop().is_none());
        agent_clock::start();
        for _ in 0..3 {
            let _ = run_in_process(&g, Execution::Threads(2), step);
        }
        let t = agent_clock::stop().unwrap();
        assert_eq!(t.steps, vec![3; 4]);
        assert!(t.seconds.iter().all(|s| *s >= 0.0));
        assert!(t.max() >= t.mean() && t.sum() >= t.max());
        assert!(!agent_clock::running());
    }
}
