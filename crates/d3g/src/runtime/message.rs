//! What robots send each other: a typed message of one synchronous round, and its wire
//! form for transports that cross process boundaries.

/// What a message's numbers are. Every round has one kind, the same for every robot (the
/// algorithms are synchronous), so a message of another kind means the robots are out of
/// step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Kind {
    /// A robot's states over the horizon (forward solvers).
    States,
    /// A running maximum of a max-consensus (global stopping rules and failure flags).
    Max,
    /// Everyone's values, flooded (exact totals for reporting, e.g. the total loss).
    Gather,
    /// A robot's colour in the distributed greedy colouring (coloured sweeps).
    Colour,
    /// Set-up data: a matrix block a neighbour needs (`A_ji`, a column of `Ψ`), an initial
    /// state.
    Setup,
    /// A backward iterate (a block `X_i`, `Y_i`, `Z_i`).
    Iterate,
    /// Learning: a robot's parameters, gradients or losses.
    Learn,
    /// A robot stopped: `[lost robot, round]`; flooded so that everyone stops.
    Abort,
}

impl Kind {
    /// Every kind, in wire order.
    pub const ALL: [Kind; 8] = [
        Kind::States,
        Kind::Max,
        Kind::Gather,
        Kind::Colour,
        Kind::Setup,
        Kind::Iterate,
        Kind::Learn,
        Kind::Abort,
    ];

    /// Lower-case name (for traffic tables).
    pub fn name(self) -> &'static str {
        match self {
            Kind::States => "states",
            Kind::Max => "max",
            Kind::Gather => "gather",
            Kind::Colour => "colour",
            Kind::Setup => "setup",
            Kind::Iterate => "iterate",
            Kind::Learn => "learn",
            Kind::Abort => "abort",
        }
    }

    fn code(self) -> u8 {
        Kind::ALL.iter().position(|&k| k == self).expect("listed") as u8
    }
}

/// A message from one robot to a neighbour in one round.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Message {
    /// Sender.
    pub from: usize,
    /// Receiver (must be a neighbour of the sender).
    pub to: usize,
    /// The sender's round number (rounds count from 1; 0 is never used by an algorithm).
    pub round: u64,
    /// What the numbers are.
    pub kind: Kind,
    /// Payload.
    pub data: Vec<f64>,
}

/// Header bytes of the wire form: from (u32), to (u32), round (u64), kind (u8).
const HEADER: usize = 4 + 4 + 8 + 1;

/// Why bytes are not a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed message ({0})")]
pub struct WireError(pub String);

impl Message {
    /// Payload bytes as counted in the traffic (8 per number).
    pub fn payload_bytes(&self) -> u64 {
        8 * self.data.len() as u64
    }

    /// Little-endian wire form: header, then the payload's f64 values.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER + 8 * self.data.len());
        out.extend_from_slice(&(self.from as u32).to_le_bytes());
        out.extend_from_slice(&(self.to as u32).to_le_bytes());
        out.extend_from_slice(&self.round.to_le_bytes());
        out.push(self.kind.code());
        for v in &self.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Reads the wire form back (bit-exact payload).
    pub fn decode(bytes: &[u8]) -> Result<Message, WireError> {
        if bytes.len() < HEADER || !(bytes.len() - HEADER).is_multiple_of(8) {
            return Err(WireError(format!("{} bytes", bytes.len())));
        }
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let round = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        let kind = *Kind::ALL
            .get(bytes[16] as usize)
            .ok_or_else(|| WireError(format!("unknown kind {}", bytes[16])))?;
        let data = bytes[HEADER..]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        Ok(Message {
            from: u32_at(0) as usize,
            to: u32_at(4) as usize,
            round,
            kind,
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_form_round_trips_bit_exactly() {
        let m = Message {
            from: 3,
            to: 70_000,
            round: 1 << 40,
            kind: Kind::Iterate,
            data: vec![1.0, -0.0, f64::NAN, f64::MIN_POSITIVE, 1e300],
        };
        let back = Message::decode(&m.encode()).unwrap();
        assert_eq!(
            (back.from, back.to, back.round, back.kind),
            (3, 70_000, 1 << 40, Kind::Iterate)
        );
        let bits = |d: &[f64]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.data), bits(&m.data));
        assert!(Message::decode(&m.encode()[..20]).is_err());
        let mut bad = m.encode();
        bad[16] = 200;
        assert!(Message::decode(&bad).is_err());
    }
}
