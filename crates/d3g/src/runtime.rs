//! Message accounting for distributed algorithms: what crosses each edge of the graph.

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
