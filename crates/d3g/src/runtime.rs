//! The per-robot runtime: messages between neighbours over a [`Transport`], synchronous
//! rounds of agents (sequential or threaded), max-consensus for global stopping rules, and
//! the accounting of what crosses each edge.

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

/// A message from one robot to a neighbour: a round number and numbers. Serialisable so
/// that a multi-process transport can carry it; agents share no memory.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Message {
    /// Sender.
    pub from: usize,
    /// Receiver (must be a neighbour of the sender).
    pub to: usize,
    /// What the numbers are (algorithm-specific tag, e.g. "states", "max").
    pub tag: String,
    /// Payload.
    pub data: Vec<f64>,
}

/// Why a transport refused a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransportError {
    /// The receiver is not a neighbour of the sender.
    #[error("robot {from} tried to send to robot {to}, which is not its neighbour")]
    NotNeighbour {
        /// Sender.
        from: usize,
        /// Receiver.
        to: usize,
    },
}

/// Carries one synchronous round of messages between neighbours.
pub trait Transport {
    /// Delivers `outboxes[i]` (robot i's messages) and returns every robot's inbox,
    /// sorted by sender.
    fn exchange(
        &mut self,
        outboxes: Vec<Vec<Message>>,
    ) -> Result<Vec<Vec<Message>>, TransportError>;
    /// What crossed the edges so far.
    fn traffic(&self) -> &Traffic;
    /// Messages and bytes per directed edge `(from, to)`.
    fn per_edge(&self) -> Vec<((usize, usize), u64, u64)>;
}

/// In-process transport over a graph: checks that messages follow edges, counts messages
/// and bytes per directed edge.
pub struct InProcess {
    graph: Graph,
    traffic: Traffic,
    edges: std::collections::BTreeMap<(usize, usize), (u64, u64)>,
}

impl InProcess {
    /// A transport over this graph.
    pub fn new(graph: &Graph) -> Self {
        InProcess {
            graph: graph.clone(),
            traffic: Traffic::default(),
            edges: Default::default(),
        }
    }
}

impl Transport for InProcess {
    fn exchange(
        &mut self,
        outboxes: Vec<Vec<Message>>,
    ) -> Result<Vec<Vec<Message>>, TransportError> {
        let mut inboxes: Vec<Vec<Message>> = vec![Vec::new(); self.graph.len()];
        for msg in outboxes.into_iter().flatten() {
            if self
                .graph
                .neighbours(msg.from)
                .binary_search(&msg.to)
                .is_err()
            {
                return Err(TransportError::NotNeighbour {
                    from: msg.from,
                    to: msg.to,
                });
            }
            let bytes = 8 * msg.data.len() as u64;
            let e = self.edges.entry((msg.from, msg.to)).or_insert((0, 0));
            e.0 += 1;
            e.1 += bytes;
            self.traffic.messages += 1;
            self.traffic.bytes += bytes;
            if msg.tag == "max" {
                self.traffic.consensus_messages += 1;
            }
            inboxes[msg.to].push(msg);
        }
        for inbox in &mut inboxes {
            inbox.sort_by_key(|m| m.from);
        }
        self.traffic.rounds += 1;
        Ok(inboxes)
    }
    fn traffic(&self) -> &Traffic {
        &self.traffic
    }
    fn per_edge(&self) -> Vec<((usize, usize), u64, u64)> {
        self.edges.iter().map(|(&k, &(m, b))| (k, m, b)).collect()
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

/// Per-robot compute clock: while started (on the calling thread), [`for_each_agent`]
/// times every agent's step and adds it to that agent's total, so that a benchmark can
/// report what one robot's processor spends (the time inside its own steps, excluding
/// the transport and whatever the caller does between rounds).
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

/// Runs `f(i, agent)` for every agent, sequentially or on threads. While the
/// [`agent_clock`] runs on the calling thread, each call is timed and added to agent i's
/// total.
pub fn for_each_agent<A: Send, R: Send>(
    agents: &mut [A],
    exec: Execution,
    f: impl Fn(usize, &mut A) -> R + Sync,
) -> Vec<R> {
    if agent_clock::running() {
        let timed = run_agents(agents, exec, |i, a| {
            let t = std::time::Instant::now();
            let r = f(i, a);
            (r, t.elapsed().as_secs_f64())
        });
        let (results, times): (Vec<R>, Vec<f64>) = timed.into_iter().unzip();
        agent_clock::record(&times);
        results
    } else {
        run_agents(agents, exec, f)
    }
}

fn run_agents<A: Send, R: Send>(
    agents: &mut [A],
    exec: Execution,
    f: impl Fn(usize, &mut A) -> R + Sync,
) -> Vec<R> {
    match exec {
        Execution::Sequential | Execution::Threads(0) | Execution::Threads(1) => agents
            .iter_mut()
            .enumerate()
            .map(|(i, a)| f(i, a))
            .collect(),
        Execution::Threads(n) => {
            let chunk = agents.len().div_ceil(n).max(1);
            let f = &f;
            std::thread::scope(|scope| {
                let handles: Vec<_> = agents
                    .chunks_mut(chunk)
                    .enumerate()
                    .map(|(c, part)| {
                        scope.spawn(move || {
                            part.iter_mut()
                                .enumerate()
                                .map(|(k, a)| f(c * chunk + k, a))
                                .collect::<Vec<R>>()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .flat_map(|h| h.join().expect("agent thread panicked"))
                    .collect()
            })
        }
    }
}

/// Max-consensus: after `diameter` rounds in which every robot sends its running maximum to
/// its neighbours, every robot holds the global maximum. NaN wins (a non-finite value
/// anywhere must stop everyone).
pub fn max_consensus(
    transport: &mut dyn Transport,
    graph: &Graph,
    values: &[f64],
) -> Result<f64, TransportError> {
    let mut current = values.to_vec();
    for _ in 0..graph.diameter() {
        let outboxes: Vec<Vec<Message>> = (0..graph.len())
            .map(|i| {
                graph
                    .neighbours(i)
                    .iter()
                    .map(|&j| Message {
                        from: i,
                        to: j,
                        tag: "max".into(),
                        data: vec![current[i]],
                    })
                    .collect()
            })
            .collect();
        let inboxes = transport.exchange(outboxes)?;
        for (i, inbox) in inboxes.iter().enumerate() {
            for m in inbox {
                let v = m.data[0];
                current[i] = if v.is_nan() || current[i].is_nan() {
                    f64::NAN
                } else {
                    current[i].max(v)
                };
            }
        }
    }
    let first = current.first().copied().unwrap_or(0.0);
    debug_assert!(current.iter().all(|v| v.to_bits() == first.to_bits()) || graph.len() <= 1);
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::GraphKind;

    #[test]
    fn in_process_transport_counts_per_edge_and_refuses_non_neighbours() {
        let g = Graph::build(&GraphKind::Path, 3, &[]).unwrap();
        let mut t = InProcess::new(&g);
        let msg = |from, to, n| Message {
            from,
            to,
            tag: "x".into(),
            data: vec![1.0; n],
        };
        let inboxes = t
            .exchange(vec![
                vec![msg(0, 1, 3)],
                vec![msg(1, 0, 2), msg(1, 2, 2)],
                vec![],
            ])
            .unwrap();
        assert_eq!(inboxes[1].len(), 1);
        assert_eq!(inboxes[0][0].data.len(), 2);
        assert_eq!(t.traffic().messages, 3);
        assert_eq!(t.traffic().bytes, 8 * 7);
        assert_eq!(
            t.per_edge(),
            vec![((0, 1), 1, 24), ((1, 0), 1, 16), ((1, 2), 1, 16)]
        );
        assert_eq!(
            t.exchange(vec![vec![msg(0, 2, 1)], vec![], vec![]]),
            Err(TransportError::NotNeighbour { from: 0, to: 2 })
        );
    }

    #[test]
    fn max_consensus_reaches_everyone_in_diameter_rounds() {
        let g = Graph::build(&GraphKind::Path, 5, &[]).unwrap();
        let mut t = InProcess::new(&g);
        assert_eq!(
            max_consensus(&mut t, &g, &[1.0, 5.0, 2.0, 0.0, 3.0]).unwrap(),
            5.0
        );
        assert_eq!(t.traffic().rounds, 4);
        assert!(max_consensus(&mut t, &g, &[1.0, f64::NAN, 2.0, 0.0, 3.0])
            .unwrap()
            .is_nan());
    }

    #[test]
    fn threads_and_sequential_agree() {
        let mut a: Vec<usize> = (0..7).collect();
        let seq = for_each_agent(&mut a.clone(), Execution::Sequential, |i, v| i * 10 + *v);
        let par = for_each_agent(&mut a, Execution::Threads(3), |i, v| i * 10 + *v);
        assert_eq!(seq, par);
    }

    #[test]
    fn agent_clock_times_each_agent_only_while_started() {
        let mut a: Vec<usize> = (0..4).collect();
        let _ = for_each_agent(&mut a, Execution::Sequential, |i, v| i + *v);
        assert!(agent_clock::stop().is_none());
        agent_clock::start();
        for _ in 0..3 {
            let _ = for_each_agent(&mut a, Execution::Threads(2), |i, v| i + *v);
        }
        let t = agent_clock::stop().unwrap();
        assert_eq!(t.steps, vec![3; 4]);
        assert!(t.seconds.iter().all(|s| *s >= 0.0));
        assert!(t.max() >= t.mean() && t.sum() >= t.max());
        assert!(!agent_clock::running());
    }
}
