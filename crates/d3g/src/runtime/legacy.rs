//! The lock-step transport of the solvers not yet written as per-robot agents (every
//! outbox handed over at once). Being replaced by [`super::Endpoint`].

use super::Traffic;
use crate::graph::Graph;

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
    use crate::graph::Graph;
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
}
