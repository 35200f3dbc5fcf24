//! Tied parameters: several robots' copies of a parameter (e.g. every robot's
//! `collision.weight`) that learning treats as one unknown.
//!
//! A tie lists its copies as `(robot, parameter index)`. Each copy keeps its own place in
//! Θ (its own column of the sensitivity systems), but every copy holds the same value, and
//! the gradient every copy receives is the sum of the copies' own gradients (see
//! [`Theta::sum_ties`](super::Theta::sum_ties)); so the copies move as one.

use crate::game::Game;

/// One shared unknown: the copies that hold it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tie {
    /// For messages and output files (by default the parameter's display name, e.g.
    /// `collision.weight`).
    pub name: String,
    /// `(robot, parameter index)` of every copy, in ascending order, without repeats.
    pub copies: Vec<(usize, usize)>,
}

impl Tie {
    /// The tie of parameter `param` (display name) over `robots`, with the tie's `name`.
    /// Refuses a robot out of range or one without that parameter.
    pub fn by_name(game: &Game, name: &str, param: &str, robots: &[usize]) -> Result<Tie, String> {
        let mut copies = Vec::with_capacity(robots.len());
        for &i in robots {
            let r = game.robots.get(i).ok_or_else(|| {
                format!("robot {i} is out of range ({} robots)", game.robots.len())
            })?;
            let k = r
                .param_index(param)
                .ok_or_else(|| format!("robot {i} has no parameter `{param}`"))?;
            copies.push((i, k));
        }
        copies.sort_unstable();
        copies.dedup();
        Ok(Tie {
            name: name.to_string(),
            copies,
        })
    }

    /// The tie of every robot whose parameter `param` is learnable (empty if none).
    pub fn all_learning(game: &Game, param: &str) -> Tie {
        let copies = game
            .robots
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                r.param_index(param)
                    .filter(|&k| r.params[k].learnable)
                    .map(|k| (i, k))
            })
            .collect();
        Tie {
            name: param.to_string(),
            copies,
        }
    }

    /// The robots the tie spans, ascending.
    pub fn robots(&self) -> Vec<usize> {
        let mut r: Vec<usize> = self.copies.iter().map(|&(i, _)| i).collect();
        r.dedup();
        r
    }

    /// The same tie with its robots moved up by `offset` (for stacking several games'
    /// parameters into one Θ).
    pub fn shifted(&self, offset: usize) -> Tie {
        Tie {
            name: self.name.clone(),
            copies: self.copies.iter().map(|&(i, k)| (i + offset, k)).collect(),
        }
    }
}

/// Merges ties that share a copy (transitively) into one, named after the first of them
/// in `ties`; the result's ties are disjoint and in order of their first copy.
pub fn merge(ties: &[Tie]) -> Vec<Tie> {
    // group[t]: the earliest tie that tie t is joined with.
    let mut group: Vec<usize> = (0..ties.len()).collect();
    fn root(g: &mut [usize], mut t: usize) -> usize {
        while g[t] != t {
            t = g[t];
        }
        t
    }
    for a in 0..ties.len() {
        for b in a + 1..ties.len() {
            if ties[a].copies.iter().any(|c| ties[b].copies.contains(c)) {
                let (ra, rb) = (root(&mut group, a), root(&mut group, b));
                group[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut out: Vec<Tie> = Vec::new();
    let mut slot = vec![usize::MAX; ties.len()];
    for t in 0..ties.len() {
        let r = root(&mut group, t);
        if slot[r] == usize::MAX {
            slot[r] = out.len();
            out.push(Tie {
                name: ties[r].name.clone(),
                copies: Vec::new(),
            });
        }
        out[slot[r]].copies.extend_from_slice(&ties[t].copies);
    }
    for t in &mut out {
        t.copies.sort_unstable();
        t.copies.dedup();
    }
    out.retain(|t| !t.copies.is_empty());
    out.sort_by_key(|t| t.copies.first().copied());
    out
}
