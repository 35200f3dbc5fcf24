//! The memory limit of a solve (see `d3g::size`): half the machine's RAM (`MemTotal` of
//! /proc/meminfo) or 8 GiB where that cannot be read, overridden by `D3G_MEMORY_LIMIT`
//! (bytes, or with a suffix `K`, `M`, `G`, `T`: powers of 1024). A note on stderr before a
//! solve estimated to take long.

use d3g::forward::SolverKind;
use d3g::game::Game;

/// Sets `d3g::size`'s limit for this process; a bad `D3G_MEMORY_LIMIT` is an error.
pub fn init() -> anyhow::Result<()> {
    let limit = match std::env::var("D3G_MEMORY_LIMIT") {
        Ok(v) => parse_bytes(&v).ok_or_else(|| {
            anyhow::anyhow!(
                "D3G_MEMORY_LIMIT = `{v}`: expected a number of bytes, optionally with K, M, G \
                 or T (e.g. 64G)"
            )
        })?,
        Err(_) => mem_total().map_or(d3g::size::DEFAULT_LIMIT, |b| b / 2),
    };
    d3g::size::set_memory_limit(limit);
    Ok(())
}

/// `MemTotal` of /proc/meminfo in bytes.
fn mem_total() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// `123`, `64G`, `1.5T` → bytes.
pub fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last()? {
        (i, c) if c.is_ascii_alphabetic() => {
            let p = match c.to_ascii_uppercase() {
                'K' => 1u64 << 10,
                'M' => 1 << 20,
                'G' => 1 << 30,
                'T' => 1 << 40,
                _ => return None,
            };
            (&s[..i], p)
        }
        _ => (s, 1),
    };
    let v: f64 = num.trim().parse().ok()?;
    (v.is_finite() && v >= 1.0).then(|| (v * mult as f64).min(u64::MAX as f64) as u64)
}

/// A line on stderr before a solve estimated above 200 MB (or 10⁵ unknowns), so that a
/// long solve does not start in silence.
pub fn announce(what: &str, game: &Game) {
    let e = d3g::size::estimate(game);
    let big = e.bytes > 200_000_000 || e.unknowns > 100_000;
    // Above the limit the solve is refused with the estimate: no note then.
    if big && e.bytes <= d3g::size::memory_limit() {
        eprintln!(
            "note: {what}: {} robots, horizon {}: {}; this may take a while",
            game.robots.len(),
            game.horizon,
            e.describe()
        );
    }
}

/// The warning for a `--sweep` given with a solver it does not apply to (`None` if it does).
pub fn sweep_warning(sweep: Option<d3g::forward::Sweep>, solver: SolverKind) -> Option<String> {
    let sweep = sweep?;
    let name = match sweep {
        d3g::forward::Sweep::Jacobi => "jacobi",
        d3g::forward::Sweep::Colored => "colored",
    };
    match solver {
        SolverKind::BestResponse => None,
        SolverKind::Newton => Some(format!(
            "warning: --sweep {name} only affects newton's best-response warm-up (run when \
             plain Newton stalls), not newton itself; use --solver best-response to sweep"
        )),
        SolverKind::GradientPlay => Some(format!(
            "warning: --sweep {name} is ignored by gradient-play (it only applies to \
             best-response)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::parse_bytes;

    #[test]
    fn byte_counts_parse() {
        assert_eq!(parse_bytes("1024"), Some(1024));
        assert_eq!(parse_bytes("64G"), Some(64 << 30));
        assert_eq!(parse_bytes("2k"), Some(2048));
        assert_eq!(parse_bytes("x"), None);
        assert_eq!(parse_bytes("-1G"), None);
    }
}
