//! Unknown initial states: components of a robot's `x^0` (e.g. a unicycle's `v` and
//! `heading`) learned per demonstration, jointly with the cost parameters.
//!
//! They ride in [`Theta`] as extra entries of their robot's vector, after its parameters:
//! robot i's entries are `(θ_i, x_i^{0,d=0}[k…], x_i^{0,d=1}[k…], …)`, so every optimizer
//! moves them and the distributed learner keeps each robot the owner of its own. Their
//! columns of the sensitivity systems are `∂K/∂x_i^0` (the KKT's `x0_own`/`x0_nbr`):
//! robot i's rows through its first dynamics constraint and its t = 0 terms, and the rows
//! of a neighbour whose terms couple its u^0 with `x_i^0`.

use super::record::IterationRecord;
use super::theta::Theta;
use crate::demo::Demo;
use crate::game::Game;
use crate::kkt::{Kkt, RobotKkt};
use crate::trajectory::Trajectory;

/// Which initial-state components each robot learns, and how many demonstrations.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InitialStates {
    /// Per robot, the indices of its learned x^0 components (empty: none).
    pub components: Vec<Vec<usize>>,
    /// Per robot, its number of parameters r_i (where its x^0 entries start in Θ).
    base: Vec<usize>,
    /// Number of demonstrations.
    demos: usize,
}

/// One column of the sensitivity systems: a parameter of its robot, or a component of a
/// robot's initial state in one demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Column {
    /// Parameter k of robot i (the KKT's `C_i` column k).
    Param(usize, usize),
    /// Component k of robot i's x^0.
    Initial(usize, usize),
}

impl Column {
    /// The column's entries in robot l's rows (`size_l` of them), `None` where they are all
    /// zero (another robot's parameter; an initial state robot l's rows do not read).
    pub fn rows<'a>(&self, kkt: &'a Kkt, game: &Game, l: usize) -> Option<&'a [f64]> {
        self.rows_of(&kkt.robots[l], game, l)
    }

    /// [`Column::rows`] from robot l's own blocks (what robot l holds in the distributed
    /// learner).
    pub fn rows_of<'a>(&self, rk: &'a RobotKkt, game: &Game, l: usize) -> Option<&'a [f64]> {
        let size = rk.residual.len();
        match *self {
            Column::Param(i, k) if i == l => Some(&rk.c[k * size..(k + 1) * size]),
            Column::Param(..) => None,
            Column::Initial(i, k) if i == l => Some(&rk.x0_own[k * size..(k + 1) * size]),
            Column::Initial(i, k) => {
                let s = game.graph.neighbours(l).iter().position(|&j| j == i)?;
                Some(&rk.x0_nbr[s][k * size..(k + 1) * size])
            }
        }
    }
}

impl InitialStates {
    /// Resolves component names against every robot's model: a robot learns the listed
    /// components its model has. Refuses a name no robot's model has (listing the
    /// models' state names), and a repeated name.
    pub fn resolve(game: &Game, names: &[String], demos: usize) -> Result<Self, String> {
        for (a, name) in names.iter().enumerate() {
            if names[..a].contains(name) {
                return Err(format!("`{name}` is listed twice"));
            }
            let known = game
                .robots
                .iter()
                .any(|r| r.model.state_names().contains(&name.as_str()));
            if !known {
                return Err(format!(
                    "`{name}` is no state component of the game's models (expected one of: {})",
                    state_names(game)
                ));
            }
        }
        Ok(InitialStates {
            components: game
                .robots
                .iter()
                .map(|r| {
                    let names_i = r.model.state_names();
                    names
                        .iter()
                        .filter_map(|n| names_i.iter().position(|m| m == n))
                        .collect()
                })
                .collect(),
            base: game.robots.iter().map(|r| r.params.len()).collect(),
            demos,
        })
    }

    /// Whether nothing is learned.
    pub fn is_empty(&self) -> bool {
        self.components.iter().all(Vec::is_empty)
    }

    /// Θ with robot i's x^0 entries of every demonstration appended after its
    /// parameters: values from `demos` (the initial guesses), learnable, unbounded.
    pub fn extend(&self, theta: &Theta, demos: &[Demo]) -> Theta {
        let extra: Vec<Vec<f64>> = (0..self.components.len())
            .map(|i| {
                demos
                    .iter()
                    .flat_map(|d| self.components[i].iter().map(|&k| d.robots[i].states[0][k]))
                    .collect()
            })
            .collect();
        theta.with_extra(&extra)
    }

    /// [`InitialStates::extend`] as robot i builds it alone: its own entries from its rows
    /// `own` (one trajectory per demonstration, guessed), the others' zero (never read).
    pub fn extend_robot(&self, theta: &Theta, i: usize, own: &[Trajectory]) -> Theta {
        let extra: Vec<Vec<f64>> = (0..self.components.len())
            .map(|j| {
                if j == i {
                    own.iter()
                        .flat_map(|tr| self.components[i].iter().map(|&k| tr.states[0][k]))
                        .collect()
                } else {
                    vec![0.0; self.demos * self.components[j].len()]
                }
            })
            .collect();
        theta.with_extra(&extra)
    }

    /// Robot i's entry in Θ of its component number `c` (in `components[i]`) in
    /// demonstration d.
    pub fn index(&self, i: usize, d: usize, c: usize) -> usize {
        self.base[i] + d * self.components[i].len() + c
    }

    /// What Θ entry k of robot i is: parameter k, or (demonstration, state component) of
    /// its initial state.
    pub fn entry(&self, i: usize, k: usize) -> Result<usize, (usize, usize)> {
        let per = self.components.get(i).map_or(0, Vec::len);
        if per == 0 || k < self.base[i] {
            return Ok(k);
        }
        let off = k - self.base[i];
        Err((off / per, self.components[i][off % per]))
    }

    /// The columns of demonstration d's sensitivity systems among Θ's learnable entries:
    /// `(robot, Θ index, column)`; the other demonstrations' initial states are left out
    /// (their columns are zero here).
    pub(crate) fn columns(&self, theta: &Theta, d: usize) -> Vec<(usize, usize, Column)> {
        theta
            .columns()
            .iter()
            .filter_map(|&(i, k)| match self.entry(i, k) {
                Ok(k) => Some((i, k, Column::Param(i, k))),
                Err((dd, comp)) => (dd == d).then_some((i, k, Column::Initial(i, comp))),
            })
            .collect()
    }

    /// Writes demonstration d's learned x^0 entries of Θ into its game.
    pub fn apply(&self, theta: &Theta, d: usize, game: &mut Game) {
        for i in 0..self.components.len() {
            self.apply_robot(theta, d, i, game);
        }
    }

    /// [`InitialStates::apply`] for robot i alone.
    pub fn apply_robot(&self, theta: &Theta, d: usize, i: usize, game: &mut Game) {
        self.write(&theta.values()[i], d, i, &mut game.robots[i].x0);
    }

    /// Writes robot i's learned x^0 entries of demonstration d from its Θ vector `values`
    /// into `x0`.
    pub fn write(&self, values: &[f64], d: usize, i: usize, x0: &mut [f64]) {
        for (c, &k) in self.components[i].iter().enumerate() {
            if let Some(&v) = values.get(self.index(i, d, c)) {
                x0[k] = v;
            }
        }
    }

    /// Every demonstration's initial states with Θ's learned entries (`x0[d][i]`), from
    /// the demonstrations' own `x^0` for the rest.
    pub fn estimates(&self, params: &[Vec<f64>], demos: &[Demo]) -> Vec<Vec<Vec<f64>>> {
        (0..demos.len().min(self.demos))
            .map(|d| {
                (0..self.components.len())
                    .map(|i| {
                        let mut x0 = demos[d].robots[i].states[0].clone();
                        self.write(&params[i], d, i, &mut x0);
                        x0
                    })
                    .collect()
            })
            .collect()
    }

    /// Drops the x^0 entries from per-robot vectors (parameters, gradients): what records
    /// and results show as θ.
    pub fn strip(&self, per_robot: &mut [Vec<f64>]) {
        if self.is_empty() {
            return;
        }
        for (v, &r) in per_robot.iter_mut().zip(&self.base) {
            v.truncate(r);
        }
    }

    /// A record with the x^0 entries dropped from its parameters and gradients.
    pub fn without_states(&self, r: &IterationRecord) -> IterationRecord {
        let mut r = r.clone();
        self.strip(&mut r.params);
        self.strip(&mut r.grads);
        r
    }

    /// Sets the learned components of every demonstration's x^0 to an initial guess (the
    /// demonstration's own value for them is not read): from the positions observed in
    /// the first steps after t = 0 (a least-squares velocity through x^0's position: `v`/`speed` their speed, `heading`/`theta` their
    /// direction, `vx`/`vy` their velocity); else the scenario's x^0.
    pub fn guess(&self, game: &Game, demos: &mut [Demo]) {
        if self.is_empty() {
            return;
        }
        for demo in demos.iter_mut() {
            for (i, tr) in demo.robots.iter_mut().enumerate() {
                self.guess_robot(game, i, tr);
            }
        }
    }

    /// [`InitialStates::guess`] for robot i's trajectory alone (what robot i does in the
    /// distributed learner). Shapes that do not fit the game are left to
    /// [`Demo::check`] to refuse.
    pub fn guess_robot(&self, game: &Game, i: usize, tr: &mut Trajectory) {
        let (Some(r), Some(comps)) = (game.robots.get(i), self.components.get(i)) else {
            return;
        };
        let vel = first_velocity(r, &tr.states, game.dt);
        let names = r.model.state_names();
        let Some(x0) = tr.states.first_mut().filter(|x| x.len() == r.n()) else {
            return;
        };
        for &k in comps {
            let from_data = vel.and_then(|v| match names[k] {
                "v" | "speed" => Some(v[0].hypot(v[1])),
                "heading" | "theta" => Some(v[1].atan2(v[0])),
                "vx" => Some(v[0]),
                "vy" => Some(v[1]),
                _ => None,
            });
            x0[k] = from_data.unwrap_or(r.x0[k]);
        }
    }
}

/// Steps after t = 0 whose observed positions the velocity guess fits.
const GUESS_STEPS: usize = 4;

/// The velocity at t = 0 fitted (least squares through the known x^0 position) to the
/// positions observed in the first [`GUESS_STEPS`] steps, else to the first observed one;
/// `None` if the model has no positions or nothing is observed.
fn first_velocity(robot: &crate::game::Robot, states: &[Vec<f64>], dt: f64) -> Option<[f64; 2]> {
    let [a, b] = robot.model.position_indices()?;
    let x0 = states.first().filter(|x| x.len() == robot.n())?;
    let p0 = [x0[a], x0[b]];
    if !(p0[0].is_finite() && p0[1].is_finite()) {
        return None;
    }
    let seen: Vec<(f64, [f64; 2])> = states
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, x)| x.len() == robot.n() && x[a].is_finite() && x[b].is_finite())
        .map(|(t, x)| (t as f64 * dt, [x[a] - p0[0], x[b] - p0[1]]))
        .collect();
    let first = seen.first()?.0;
    let near: Vec<&(f64, [f64; 2])> = seen
        .iter()
        .filter(|(h, _)| *h <= first.max(GUESS_STEPS as f64 * dt) + 1e-12)
        .collect();
    let hh: f64 = near.iter().map(|(h, _)| h * h).sum();
    let fit = |c: usize| near.iter().map(|(h, p)| h * p[c]).sum::<f64>() / hh;
    Some([fit(0), fit(1)])
}

/// Every state name of the game's models, once each.
fn state_names(game: &Game) -> String {
    let mut names: Vec<&str> = Vec::new();
    for r in &game.robots {
        for n in r.model.state_names() {
            if !names.contains(n) {
                names.push(n);
            }
        }
    }
    names.join(", ")
}
