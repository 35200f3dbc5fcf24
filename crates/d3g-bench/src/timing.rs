//! Repeated timed runs: their median, min and max, and repeats bounded by a time budget.

/// Timing of repeated runs: median, min and max seconds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Timing {
    /// Median (s).
    pub median: f64,
    /// Fastest (s).
    pub min: f64,
    /// Slowest (s).
    pub max: f64,
}

impl Timing {
    /// From samples (seconds); NaN for none.
    pub fn from_samples(mut s: Vec<f64>) -> Self {
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        };
        Timing {
            median,
            min: s.first().copied().unwrap_or(f64::NAN),
            max: s.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// Runs `run(k)` for `k = 0, 1, …` up to `repeats` times (at least once), stopping once
/// the seconds of the runs so far (the second value each run returns) add up to more than
/// `budget`, so that a slow configuration costs about one budget, not `repeats` of them.
pub fn repeat_within<T, E>(
    repeats: usize,
    budget: f64,
    mut run: impl FnMut(usize) -> Result<(T, f64), E>,
) -> Result<Vec<T>, E> {
    let mut out = Vec::new();
    let mut spent = 0.0;
    for k in 0..repeats.max(1) {
        let (value, seconds) = run(k)?;
        out.push(value);
        spent += seconds;
        if spent > budget {
            break;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;

    #[test]
    fn median_of_odd_and_even_counts() {
        let t = Timing::from_samples(vec![3.0, 1.0, 2.0]);
        assert_eq!((t.median, t.min, t.max), (2.0, 1.0, 3.0));
        assert_eq!(Timing::from_samples(vec![4.0, 1.0]).median, 2.5);
        assert!(Timing::from_samples(Vec::new()).median.is_nan());
    }

    #[test]
    fn repeats_stop_once_over_budget_but_run_at_least_once() {
        let runs = |repeats, budget| {
            repeat_within(repeats, budget, |k| Ok::<_, Infallible>((k, 1.0)))
                .unwrap()
                .len()
        };
        assert_eq!(runs(5, 10.0), 5);
        assert_eq!(runs(5, 2.5), 3);
        assert_eq!(runs(5, 0.0), 1);
        assert_eq!(runs(0, 10.0), 1);
    }
}
