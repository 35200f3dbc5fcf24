//! Size estimates of a solve, checked before anything is allocated: a `horizon` of 10⁹, or
//! a thousand robots on a complete graph, is refused with the estimate instead of aborting
//! on an allocation (or running for minutes without a word).
//!
//! The estimate of one forward solve (calibrated on newton, which holds the most: the joint
//! KKT Jacobian in triplets, its sparse LU and a few copies of the unknowns) is
//!
//! - unknowns `N = T Σ_i (2 n_i + m_i)` (states, controls, co-states of every robot),
//! - KKT non-zeros `nnz ≤ T Σ_i s_i (s_i + Σ_{j ∈ N(i)} s_j)` with `s_i = 2 n_i + m_i`
//!   (robot i's own block per step and its coupling to each graph neighbour),
//! - bytes `≈ 64 nnz + 256 N` (lq-formation with T = 20000: 800 k unknowns, 2·10⁷
//!   non-zeros, estimate 1.5 GB, measured peak 1.49 GB).
//!
//! All arithmetic saturates, so `horizon = 9223372036854775807` gives a (huge) estimate,
//! not an overflow. The limit is process-wide ([`set_memory_limit`]); the library's default
//! is [`DEFAULT_LIMIT`] (the CLI sets half the machine's RAM).

use crate::error::GameError;
use crate::game::Game;
use std::sync::atomic::{AtomicU64, Ordering};

/// The limit when nobody set one: 8 GiB.
pub const DEFAULT_LIMIT: u64 = 8 << 30;

static LIMIT: AtomicU64 = AtomicU64::new(DEFAULT_LIMIT);

/// Sets the memory a single solve (or a set of demonstrations) may be estimated to take.
pub fn set_memory_limit(bytes: u64) {
    LIMIT.store(bytes.max(1), Ordering::Relaxed);
}

/// The current limit (bytes).
pub fn memory_limit() -> u64 {
    LIMIT.load(Ordering::Relaxed)
}

/// The estimated size of one forward solve of a game.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SizeEstimate {
    /// Unknowns of the joint KKT system.
    pub unknowns: u64,
    /// Upper bound on the KKT Jacobian's non-zeros.
    pub nonzeros: u64,
    /// Estimated peak memory (bytes).
    pub bytes: u64,
}

/// Estimates one forward solve of `game` (saturating arithmetic; never allocates by size).
pub fn estimate(game: &Game) -> SizeEstimate {
    let t = game.horizon as u64;
    let s: Vec<u64> = game
        .robots
        .iter()
        .map(|r| (2 * r.n() as u64).saturating_add(r.m() as u64))
        .collect();
    let mut per_step_unknowns = 0u64;
    let mut per_step_nnz = 0u64;
    for (i, &si) in s.iter().enumerate() {
        per_step_unknowns = per_step_unknowns.saturating_add(si);
        let nbrs: u64 = if i < game.graph.len() {
            game.graph
                .neighbours(i)
                .iter()
                .map(|&j| s.get(j).copied().unwrap_or(0))
                .fold(0u64, u64::saturating_add)
        } else {
            0
        };
        per_step_nnz = per_step_nnz.saturating_add(si.saturating_mul(si.saturating_add(nbrs)));
    }
    let unknowns = t.saturating_mul(per_step_unknowns);
    let nonzeros = t.saturating_mul(per_step_nnz);
    let bytes = nonzeros
        .saturating_mul(64)
        .saturating_add(unknowns.saturating_mul(256));
    SizeEstimate {
        unknowns,
        nonzeros,
        bytes,
    }
}

/// A byte count in words (`1.5 GB`, `80 TB`).
pub fn fmt_bytes(b: u64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1000.0 && u + 1 < units.len() {
        v /= 1000.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

impl SizeEstimate {
    /// One line: `N unknowns, M KKT non-zeros, ~X`.
    pub fn describe(&self) -> String {
        format!(
            "{:.3e} unknowns, {:.3e} KKT non-zeros, estimated {}",
            self.unknowns as f64,
            self.nonzeros as f64,
            fmt_bytes(self.bytes)
        )
    }
}

/// Refuses a game whose forward solve is estimated above the memory limit, naming the
/// scenario keys that set its size.
pub fn check(game: &Game) -> Result<SizeEstimate, GameError> {
    let e = estimate(game);
    let limit = memory_limit();
    if e.bytes > limit {
        return Err(GameError::Invalid(format!(
            "the game is too large to solve: horizon = {}, {} robots ({} graph edges): {} > \
             the memory limit {} (set D3G_MEMORY_LIMIT, e.g. D3G_MEMORY_LIMIT=64G, to raise it)",
            game.horizon,
            game.robots.len(),
            edges(game),
            e.describe(),
            fmt_bytes(limit)
        )));
    }
    Ok(e)
}

/// Refuses `count` demonstrations of `game` whose trajectories alone are estimated above
/// the memory limit (`count` = the `demos` key or `--count`).
pub fn check_demos(game: &Game, count: usize) -> Result<(), GameError> {
    let t = game.horizon as u64 + 1;
    let per_demo: u64 = game
        .robots
        .iter()
        .map(|r| {
            t.saturating_mul((r.n() + r.m()) as u64)
                .saturating_mul(8 * 3)
        })
        .fold(0u64, u64::saturating_add);
    let bytes = per_demo.saturating_mul(count as u64);
    let limit = memory_limit();
    if bytes > limit {
        return Err(GameError::Invalid(format!(
            "{count} demonstrations are too many: estimated {} (horizon = {}, {} robots) > the \
             memory limit {} (lower the count, or set D3G_MEMORY_LIMIT to raise the limit)",
            fmt_bytes(bytes),
            game.horizon,
            game.robots.len(),
            fmt_bytes(limit)
        )));
    }
    Ok(())
}

fn edges(game: &Game) -> usize {
    (0..game.graph.len())
        .map(|i| game.graph.neighbours(i).len())
        .sum::<usize>()
        / 2
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lq(horizon: usize) -> Game {
        let mut g = crate::scenario::builtin("lq-formation")
            .unwrap()
            .unwrap()
            .game;
        g.horizon = horizon;
        g
    }

    #[test]
    fn the_estimate_saturates_and_is_refused() {
        let e = estimate(&lq(usize::MAX));
        assert_eq!(e.bytes, u64::MAX);
        let err = check(&lq(usize::MAX)).unwrap_err().to_string();
        assert!(err.contains("horizon = 18446744073709551615"), "{err}");
        let err = check(&lq(1_000_000_000)).unwrap_err().to_string();
        assert!(
            err.contains("horizon = 1000000000") && err.contains("memory limit"),
            "{err}"
        );
    }

    #[test]
    fn a_normal_game_is_small() {
        let e = check(&lq(50)).unwrap();
        assert_eq!(e.unknowns, 4 * 50 * 10);
        assert!(e.bytes < 10_000_000, "{e:?}");
        assert!(check_demos(&lq(50), 5).is_ok());
        assert!(check_demos(&lq(50), 100_000_000).is_err());
    }
}
