//! One game per window: each player is a double integrator (position and velocity, control
//! the acceleration) starting at its last observed position with the velocity of its last
//! observed step; its intention is a preferred velocity estimated from the observed steps
//! only. Every player has the same cost, whose weights are the shared parameters:
//!
//! `J_i = Σ_t w_v ||v_i − κ v̄_i||² + w_u ||a_i||² + w_c Σ_{j∈N_i} exp(−||p_i − p_j||² / R²)`,
//!
//! with `v̄_i` the mean velocity over the last `intent_steps` observed steps, `κ` a shared
//! speed factor and a smooth, bounded repulsion of range `R` between neighbours. (The
//! library's collision barrier, infinite at contact, made the solves of crowded scenes ten
//! times slower and some fail: real people walk in groups closer than any barrier radius.)
//! Neighbours are the players that come within `neighbour_radius` of each other while both
//! keep their last velocity (the `max_neighbours` nearest); each connected group of the
//! resulting graph is its own game (people who cannot meet do not interact).

use super::Window;
use crate::cost::{Agent, Control, CostTerm, Coupling, TermContext};
use crate::demo::Demo;
use crate::error::GameError;
use crate::game::{Game, Robot};
use crate::graph::Graph;
use crate::model::DoubleIntegrator;
use crate::scalar::Scalar;
use crate::trajectory::Trajectory;
use std::sync::Arc;

/// The shared parameters, in the order of [`SharedParams::values`]: the names the games'
/// robots give them.
pub const SHARED_NAMES: [&str; 5] = [
    "velocity.weight",
    "velocity.scale",
    "control.weight",
    "repulsion.weight",
    "repulsion.radius",
];

/// One shared parameter: its value, whether learning may change it and its bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shared {
    /// Value.
    pub value: f64,
    /// Learnable.
    pub learnable: bool,
    /// Lower bound (positive: learning runs on the logarithm).
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
}

/// The pedestrian cost's parameters, one value for every person of every window.
#[derive(Debug, Clone, PartialEq)]
pub struct SharedParams {
    /// In [`SHARED_NAMES`] order.
    pub values: [Shared; 5],
}

impl Default for SharedParams {
    /// The starting point of learning: the game starts as the constant-velocity prediction
    /// nudged towards the preferred velocity, with a weak collision term. The control weight
    /// is fixed (the equilibrium does not change when every weight is scaled).
    fn default() -> Self {
        let p = |value, learnable, lower, upper| Shared {
            value,
            learnable,
            lower,
            upper,
        };
        SharedParams {
            values: [
                p(0.5, true, 1e-3, 1e3),
                p(1.0, true, 0.2, 2.0),
                p(1.0, false, 1e-3, 1e3),
                p(0.01, true, 1e-6, 1e2),
                p(0.6, true, 0.2, 2.0),
            ],
        }
    }
}

impl SharedParams {
    /// The current values in [`SHARED_NAMES`] order.
    pub fn current(&self) -> [f64; 5] {
        self.values.map(|s| s.value)
    }

    /// Sets the values (in [`SHARED_NAMES`] order).
    pub fn set(&mut self, v: &[f64; 5]) {
        for (s, &x) in self.values.iter_mut().zip(v) {
            s.value = x;
        }
    }

    /// Checks values against their bounds.
    pub fn validate(&self) -> Result<(), GameError> {
        for (name, s) in SHARED_NAMES.iter().zip(&self.values) {
            if !(s.value.is_finite() && s.lower > 0.0 && s.lower <= s.value && s.value <= s.upper) {
                return Err(GameError::Invalid(format!(
                    "{name} = {} must be finite and within its bounds [{}, {}] (lower > 0)",
                    s.value, s.lower, s.upper
                )));
            }
        }
        Ok(())
    }
}

/// How windows become games.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PedestrianSettings {
    /// Time between annotated frames (s).
    pub dt: f64,
    /// Observed steps averaged for the preferred velocity.
    pub intent_steps: usize,
    /// Players closer than this (m) at some step of their constant-velocity extrapolation
    /// are neighbours.
    pub neighbour_radius: f64,
    /// At most this many nearest neighbours per player (the graph is their union).
    pub max_neighbours: usize,
}

impl Default for PedestrianSettings {
    fn default() -> Self {
        PedestrianSettings {
            dt: 0.4,
            intent_steps: 4,
            neighbour_radius: 2.0,
            max_neighbours: 4,
        }
    }
}

/// `||v − κ v̄||²`: tracking a person's own preferred velocity `v̄` (data of the term),
/// scaled by the shared speed factor `κ` (parameter `scale`).
#[derive(Debug, Clone, Copy)]
pub struct PreferredVelocity {
    /// The preferred velocity (m/s), estimated from the observed steps.
    pub target: [f64; 2],
}

impl CostTerm for PreferredVelocity {
    fn name(&self) -> &str {
        "velocity"
    }
    fn param_names(&self) -> &[&'static str] {
        &["scale"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![1.0]
    }
    fn feature<D: Scalar>(&self, _: &TermContext, me: &Agent<D>, _: &[Agent<D>], p: &[D]) -> D {
        let ex = me.kin.vel[0] - p[0] * self.target[0];
        let ey = me.kin.vel[1] - p[0] * self.target[1];
        ex * ex + ey * ey
    }
}

/// `exp(−||p_i − p_j||² / R²)` per neighbour: a smooth, bounded push apart of range `R`
/// (parameter `radius`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Repulsion;

impl CostTerm for Repulsion {
    fn name(&self) -> &str {
        "repulsion"
    }
    fn param_names(&self) -> &[&'static str] {
        &["radius"]
    }
    fn default_params(&self) -> Vec<f64> {
        vec![0.6]
    }
    fn coupling(&self) -> Coupling {
        Coupling::Neighbours
    }
    fn position_only(&self) -> bool {
        true
    }
    fn feature<D: Scalar>(&self, _: &TermContext, me: &Agent<D>, o: &[Agent<D>], p: &[D]) -> D {
        let dx = me.kin.pos[0] - o[0].kin.pos[0];
        let dy = me.kin.pos[1] - o[0].kin.pos[1];
        (-(dx * dx + dy * dy) / (p[0] * p[0])).exp()
    }
}

/// One connected group of a window's players and its game.
#[derive(Clone)]
pub struct GroupGame {
    /// The players (indices into the window's people).
    pub players: Vec<usize>,
    /// The game (robot k is player `players[k]`).
    pub game: Game,
}

impl GroupGame {
    /// The group's future as a demonstration: positions observed, velocities and controls
    /// not (NaN), the initial state the game's.
    pub fn demo(&self, w: &Window) -> Demo {
        let robots = self
            .players
            .iter()
            .zip(&self.game.robots)
            .map(|(&p, r)| {
                let mut states = vec![r.x0.clone()];
                states.extend(
                    w.future[p]
                        .iter()
                        .map(|q| vec![q[0], q[1], f64::NAN, f64::NAN]),
                );
                Trajectory {
                    states,
                    controls: vec![vec![f64::NAN; 2]; w.future[p].len()],
                }
            })
            .collect();
        Demo { robots }
    }
}

/// Velocity of the last observed step and the preferred velocity of player `p`.
fn velocities(w: &Window, p: usize, s: &PedestrianSettings) -> ([f64; 2], [f64; 2]) {
    let obs = &w.observed[p];
    let n = obs.len();
    let last = obs[n - 1];
    let v0 = [
        (last[0] - obs[n - 2][0]) / s.dt,
        (last[1] - obs[n - 2][1]) / s.dt,
    ];
    let k = s.intent_steps.clamp(1, n - 1);
    let first = obs[n - 1 - k];
    let vbar = [
        (last[0] - first[0]) / (k as f64 * s.dt),
        (last[1] - first[1]) / (k as f64 * s.dt),
    ];
    (v0, vbar)
}

/// Neighbour pairs: closest approach of the constant-velocity extrapolations (from the last
/// observed position) within the radius, the `max_neighbours` nearest of each player.
fn neighbour_edges(w: &Window, s: &PedestrianSettings) -> Vec<[usize; 2]> {
    let m = w.len();
    let steps = w.future.first().map_or(0, Vec::len);
    let extrapolate = |p: usize| -> Vec<[f64; 2]> {
        let (v0, _) = velocities(w, p, s);
        let last = w.observed[p][w.observed[p].len() - 1];
        (0..=steps)
            .map(|k| {
                let t = k as f64 * s.dt;
                [last[0] + t * v0[0], last[1] + t * v0[1]]
            })
            .collect()
    };
    let paths: Vec<Vec<[f64; 2]>> = (0..m).map(extrapolate).collect();
    let mut edges = Vec::new();
    for i in 0..m {
        let mut near: Vec<(f64, usize)> = (0..m)
            .filter(|&j| j != i)
            .map(|j| {
                let d = paths[i]
                    .iter()
                    .zip(&paths[j])
                    .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                    .fold(f64::INFINITY, f64::min);
                (d, j)
            })
            .filter(|&(d, _)| d < s.neighbour_radius)
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        edges.extend(
            near.iter()
                .take(s.max_neighbours)
                .map(|&(_, j)| [i.min(j), i.max(j)]),
        );
    }
    edges.sort_unstable();
    edges.dedup();
    edges
}

/// Connected groups of `m` players under `edges`, each sorted, in order of their first player.
fn groups(m: usize, edges: &[[usize; 2]]) -> Vec<Vec<usize>> {
    let mut label: Vec<usize> = (0..m).collect();
    fn root(label: &mut [usize], mut a: usize) -> usize {
        while label[a] != a {
            label[a] = label[label[a]];
            a = label[a];
        }
        a
    }
    for &[a, b] in edges {
        let (ra, rb) = (root(&mut label, a), root(&mut label, b));
        label[ra.max(rb)] = ra.min(rb);
    }
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut index = vec![usize::MAX; m];
    for p in 0..m {
        let r = root(&mut label, p);
        if index[r] == usize::MAX {
            index[r] = out.len();
            out.push(Vec::new());
        }
        out[index[r]].push(p);
    }
    out
}

/// A player's robot: the double integrator at its last observed state, the three terms and
/// the shared parameters (names [`SHARED_NAMES`]).
fn player(w: &Window, p: usize, params: &SharedParams, s: &PedestrianSettings) -> Robot {
    let (v0, vbar) = velocities(w, p, s);
    let last = w.observed[p][w.observed[p].len() - 1];
    let mut r = Robot::new(
        Arc::new(DoubleIntegrator),
        vec![last[0], last[1], v0[0], v0[1]],
        last,
    );
    r.add_term(Arc::new(PreferredVelocity { target: vbar }), 1.0, None);
    r.add_term(Arc::new(Control::default()), 1.0, None);
    r.add_term(Arc::new(Repulsion), 1.0, None);
    for (name, sh) in SHARED_NAMES.iter().zip(&params.values) {
        let k = r
            .param_index(name)
            .expect("the pedestrian robot has every shared parameter");
        let q = &mut r.params[k];
        q.value = sh.value;
        q.learnable = sh.learnable;
        q.lower = sh.lower;
        q.upper = sh.upper;
    }
    r
}

/// The window's games, one per connected group of players.
pub fn window_games(
    w: &Window,
    params: &SharedParams,
    s: &PedestrianSettings,
) -> Result<Vec<GroupGame>, GameError> {
    params.validate()?;
    let horizon = w.future.first().map_or(0, Vec::len);
    let edges = neighbour_edges(w, s);
    groups(w.len(), &edges)
        .into_iter()
        .map(|players| {
            let local = |p: usize| players.binary_search(&p).expect("edge inside its group");
            let group_edges: Vec<[usize; 2]> = edges
                .iter()
                .filter(|e| players.binary_search(&e[0]).is_ok())
                .map(|e| [local(e[0]), local(e[1])])
                .collect();
            let game = Game {
                horizon,
                dt: s.dt,
                robots: players.iter().map(|&p| player(w, p, params, s)).collect(),
                graph: Graph::from_edges(players.len(), &group_edges)?,
                obstacles: Vec::new(),
            };
            Ok(GroupGame { players, game })
        })
        .collect()
}

/// Indices of the shared parameters in a robot's θ (in [`SHARED_NAMES`] order).
pub fn shared_indices(r: &Robot) -> [usize; 5] {
    SHARED_NAMES.map(|n| {
        r.param_index(n)
            .expect("the pedestrian robot has every shared parameter")
    })
}
