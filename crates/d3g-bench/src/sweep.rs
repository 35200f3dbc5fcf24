//! The budget rule of every benchmark: sizes run in increasing order, and a key (a solver,
//! a solver/mode configuration, a method) whose run took more than the time budget at one
//! size is not run at the larger ones; each skip records why.

/// One benchmark's work, run by [`Sweep::run`]: per size a setup shared by every key (the
/// game, its equilibrium, …), then one run per key.
pub trait SweepJob {
    /// What is compared across sizes (solver, configuration, method).
    type Key: Clone + PartialEq;
    /// What one size prepares for all keys.
    type Setup;
    /// One measurement.
    type Row;
    /// Why a size or a run failed.
    type Error;

    /// Prepares the size `robots` (called once per size, before its keys).
    fn setup(&mut self, robots: usize) -> Result<Self::Setup, Self::Error>;

    /// Runs `key` at `robots` robots.
    fn run(
        &mut self,
        setup: &Self::Setup,
        key: &Self::Key,
        robots: usize,
    ) -> Result<Self::Row, Self::Error>;

    /// The seconds of a row compared with the budget (e.g. its slowest repeat).
    fn seconds(row: &Self::Row) -> f64;

    /// Why `key` is not run at this size: `over_budget` (the budget rule's reason, if it
    /// applies) unless the job has reasons of its own (memory estimates, size limits).
    fn skip(
        &self,
        _setup: &Self::Setup,
        _key: &Self::Key,
        _robots: usize,
        over_budget: Option<String>,
    ) -> Option<String> {
        over_budget
    }

    /// Told about every skip (e.g. to print a progress line).
    fn skipped(&mut self, _key: &Self::Key, _robots: usize, _reason: &str) {}
}

/// What happened to one key at one size.
#[derive(Debug, Clone)]
pub enum Outcome<R> {
    /// It ran.
    Ran(R),
    /// It was not run, and why.
    Skipped(String),
}

/// One key at one size.
#[derive(Debug, Clone)]
pub struct Entry<K, R> {
    /// The key.
    pub key: K,
    /// Robots.
    pub robots: usize,
    /// Its row or why it was skipped.
    pub outcome: Outcome<R>,
}

/// What a sweep of `J` returns: every key at every size, in run order.
pub type Entries<J> = Vec<Entry<<J as SweepJob>::Key, <J as SweepJob>::Row>>;

/// The budget rule: a key whose run took more than `budget` seconds at one size is skipped
/// at every larger size ("over budget: one `what` at `m` robots took more than `budget` s").
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// Seconds.
    pub budget: f64,
    /// What one run is called in the reason (`solve`, `iteration`).
    pub what: &'static str,
}

impl Sweep {
    /// Runs `job` at each of `robots` (increasing, without repeats) for each of `keys`, in
    /// that order (sizes outer, keys inner).
    pub fn run<J: SweepJob>(
        &self,
        job: &mut J,
        robots: &[usize],
        keys: &[J::Key],
    ) -> Result<Entries<J>, J::Error> {
        let mut entries = Vec::new();
        let mut over: Vec<Option<usize>> = vec![None; keys.len()];
        for m in sizes(robots) {
            let setup = job.setup(m)?;
            for (k, key) in keys.iter().enumerate() {
                let budget = over[k].map(|at| self.reason(at));
                let outcome = match job.skip(&setup, key, m, budget) {
                    Some(reason) => {
                        job.skipped(key, m, &reason);
                        Outcome::Skipped(reason)
                    }
                    None => {
                        let row = job.run(&setup, key, m)?;
                        if J::seconds(&row) > self.budget {
                            over[k] = Some(m);
                        }
                        Outcome::Ran(row)
                    }
                };
                entries.push(Entry {
                    key: key.clone(),
                    robots: m,
                    outcome,
                });
            }
        }
        Ok(entries)
    }

    /// The reason recorded for a key that went over budget at `at` robots.
    pub fn reason(&self, at: usize) -> String {
        format!(
            "over budget: one {} at {at} robots took more than {} s",
            self.what, self.budget
        )
    }
}

/// Distinct sizes in increasing order (the budget rule skips sizes above an over-budget one).
pub fn sizes(robots: &[usize]) -> Vec<usize> {
    let mut r = robots.to_vec();
    r.sort_unstable();
    r.dedup();
    r
}

/// The rows of `entries` that ran.
pub fn rows<K, R>(entries: Vec<Entry<K, R>>) -> Vec<R> {
    entries
        .into_iter()
        .filter_map(|e| match e.outcome {
            Outcome::Ran(r) => Some(r),
            Outcome::Skipped(_) => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;

    /// Seconds per (key, size); records what it was asked to run.
    struct Fake {
        ran: Vec<(char, usize)>,
    }

    impl SweepJob for Fake {
        type Key = char;
        type Setup = ();
        type Row = f64;
        type Error = Infallible;
        fn setup(&mut self, _: usize) -> Result<(), Infallible> {
            Ok(())
        }
        fn run(&mut self, _: &(), key: &char, m: usize) -> Result<f64, Infallible> {
            self.ran.push((*key, m));
            Ok(if *key == 'a' { m as f64 } else { 0.0 })
        }
        fn seconds(row: &f64) -> f64 {
            *row
        }
    }

    #[test]
    fn sizes_sorted_unique() {
        assert_eq!(sizes(&[12, 3, 6, 3]), vec![3, 6, 12]);
    }

    #[test]
    fn a_key_over_budget_is_skipped_at_larger_sizes_only() {
        let sweep = Sweep {
            budget: 5.0,
            what: "solve",
        };
        let mut job = Fake { ran: Vec::new() };
        let entries = sweep.run(&mut job, &[12, 3, 6, 24], &['a', 'b']).unwrap();
        // 'a' takes m seconds: 3 is within budget, 6 is over, so 12 and 24 are skipped.
        assert_eq!(
            job.ran,
            [('a', 3), ('b', 3), ('a', 6), ('b', 6), ('b', 12), ('b', 24)]
        );
        assert_eq!(entries.len(), 8);
        let why: Vec<&str> = entries
            .iter()
            .filter_map(|e| match &e.outcome {
                Outcome::Skipped(s) => Some(s.as_str()),
                Outcome::Ran(_) => None,
            })
            .collect();
        assert_eq!(
            why,
            ["over budget: one solve at 6 robots took more than 5 s"; 2]
        );
        assert_eq!(rows(entries).len(), 6);
    }
}
