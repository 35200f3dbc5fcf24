//! The undirected communication graph between robots.

use crate::error::GameError;

/// Undirected graph over robots `0..m`, as sorted neighbour lists.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    neighbours: Vec<Vec<usize>>,
}

/// How to build a graph.
#[derive(Debug, Clone, PartialEq)]
pub enum GraphKind {
    /// Every pair.
    Complete,
    /// `0-1-…-(m-1)-0`.
    Ring,
    /// `0-1-…-(m-1)`.
    Path,
    /// Robot 0 linked to every other.
    Star,
    /// Each robot linked to its `k` nearest robots (by initial position), symmetrised.
    Knn(usize),
    /// An explicit edge list.
    Edges(Vec<[usize; 2]>),
}

impl Graph {
    /// Builds a graph of `m` robots; `positions` are used by `Knn`. Refuses self-loops,
    /// out-of-range indices and disconnected graphs.
    pub fn build(kind: &GraphKind, m: usize, positions: &[[f64; 2]]) -> Result<Self, GameError> {
        let mut edges: Vec<[usize; 2]> = Vec::new();
        match kind {
            GraphKind::Complete => {
                for i in 0..m {
                    for j in i + 1..m {
                        edges.push([i, j]);
                    }
                }
            }
            GraphKind::Ring => {
                for i in 0..m {
                    if m > 1 && (m > 2 || i == 0) {
                        edges.push([i, (i + 1) % m]);
                    }
                }
            }
            GraphKind::Path => edges.extend((1..m).map(|i| [i - 1, i])),
            GraphKind::Star => edges.extend((1..m).map(|i| [0, i])),
            GraphKind::Knn(k) => {
                for i in 0..m {
                    let mut others: Vec<(f64, usize)> = (0..m)
                        .filter(|&j| j != i)
                        .map(|j| {
                            let d = (positions[i][0] - positions[j][0])
                                .hypot(positions[i][1] - positions[j][1]);
                            (d, j)
                        })
                        .collect();
                    others.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    edges.extend(others.iter().take(*k).map(|&(_, j)| [i, j]));
                }
            }
            GraphKind::Edges(list) => edges.extend(list.iter().copied()),
        }
        Self::from_edges(m, &edges)
    }

    /// Builds a graph from an edge list (duplicates allowed, self-loops refused).
    pub fn from_edges(m: usize, edges: &[[usize; 2]]) -> Result<Self, GameError> {
        let mut neighbours = vec![Vec::new(); m];
        for &[a, b] in edges {
            if a >= m || b >= m {
                return Err(GameError::Graph(format!(
                    "edge [{a}, {b}] names a robot outside 0..{m}"
                )));
            }
            if a == b {
                return Err(GameError::Graph(format!("edge [{a}, {b}] is a self-loop")));
            }
            neighbours[a].push(b);
            neighbours[b].push(a);
        }
        for n in &mut neighbours {
            n.sort_unstable();
            n.dedup();
        }
        let g = Graph { neighbours };
        if m > 1 && !g.is_connected() {
            return Err(GameError::Graph(format!(
                "the graph is disconnected (components: {})",
                g.components()
                    .iter()
                    .map(|c| format!("{c:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        Ok(g)
    }

    /// Number of robots.
    pub fn len(&self) -> usize {
        self.neighbours.len()
    }

    /// Whether the graph has no robots.
    pub fn is_empty(&self) -> bool {
        self.neighbours.is_empty()
    }

    /// Sorted neighbours of robot `i`.
    pub fn neighbours(&self, i: usize) -> &[usize] {
        &self.neighbours[i]
    }

    /// Number of undirected edges.
    pub fn edge_count(&self) -> usize {
        self.neighbours.iter().map(Vec::len).sum::<usize>() / 2
    }

    /// Undirected edges `[a, b]`, `a < b`.
    pub fn edges(&self) -> Vec<[usize; 2]> {
        let mut e = Vec::new();
        for (a, ns) in self.neighbours.iter().enumerate() {
            e.extend(ns.iter().filter(|&&b| b > a).map(|&b| [a, b]));
        }
        e
    }

    /// Graph diameter (longest shortest path), the rounds a max-consensus needs.
    pub fn diameter(&self) -> usize {
        (0..self.len())
            .map(|s| self.bfs(s).into_iter().max().unwrap_or(0))
            .max()
            .unwrap_or(0)
    }

    fn bfs(&self, s: usize) -> Vec<usize> {
        let mut dist = vec![usize::MAX; self.len()];
        let mut queue = std::collections::VecDeque::from([s]);
        dist[s] = 0;
        while let Some(a) = queue.pop_front() {
            for &b in &self.neighbours[a] {
                if dist[b] == usize::MAX {
                    dist[b] = dist[a] + 1;
                    queue.push_back(b);
                }
            }
        }
        dist
    }

    fn is_connected(&self) -> bool {
        self.bfs(0).iter().all(|&d| d != usize::MAX)
    }

    fn components(&self) -> Vec<Vec<usize>> {
        let mut seen = vec![false; self.len()];
        let mut out = Vec::new();
        for s in 0..self.len() {
            if seen[s] {
                continue;
            }
            let c: Vec<usize> = self
                .bfs(s)
                .iter()
                .enumerate()
                .filter(|(_, &d)| d != usize::MAX)
                .map(|(i, _)| i)
                .collect();
            c.iter().for_each(|&i| seen[i] = true);
            out.push(c);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_and_refusals() {
        let pos: Vec<[f64; 2]> = (0..5).map(|i| [i as f64, 0.0]).collect();
        assert_eq!(
            Graph::build(&GraphKind::Complete, 5, &pos)
                .unwrap()
                .edge_count(),
            10
        );
        assert_eq!(
            Graph::build(&GraphKind::Ring, 5, &pos)
                .unwrap()
                .edge_count(),
            5
        );
        assert_eq!(
            Graph::build(&GraphKind::Path, 5, &pos).unwrap().diameter(),
            4
        );
        assert_eq!(
            Graph::build(&GraphKind::Star, 5, &pos)
                .unwrap()
                .neighbours(0)
                .len(),
            4
        );
        let knn = Graph::build(&GraphKind::Knn(1), 5, &pos).unwrap();
        assert_eq!(knn.neighbours(2), &[1, 3]);
        assert!(Graph::from_edges(3, &[[0, 0]]).is_err());
        assert!(Graph::from_edges(4, &[[0, 1], [2, 3]]).is_err());
        assert!(Graph::from_edges(2, &[[0, 2]]).is_err());
    }
}
