//! Several games learned together: each game has its own robots, graph, initial states and
//! demonstrations, and some parameters are shared across games (and within them) by ties.
//!
//! The games' parameters are stacked into one Θ (game g's robot i is robot `offset_g + i`
//! of the stack, see [`Theta::stack`]); the loss is the sum of the games' losses, each
//! game's gradient comes from its own [`Learner`] (per copy), and the stacked ties sum the
//! copies' gradients across games. The loop, the optimizers and the stop rules are the
//! [driver](super::driver)'s, so a tie spanning games is one unknown exactly as within one.

use super::driver::{self, Objective};
use super::record::{Evaluation, IterationRecord, LearnResult};
use super::theta::Theta;
use super::tie::{merge, Tie};
use super::{LearnSettings, Learner};
use crate::demo::Demo;
use crate::error::GameError;
use crate::game::Game;

/// One game of a joint learning run.
#[derive(Clone)]
pub struct JointPart {
    /// For messages and output files.
    pub name: String,
    /// The game (its parameters' values are where learning starts unless `init` says).
    pub game: Game,
    /// Its demonstrations.
    pub demos: Vec<Demo>,
    /// Its own ties (robots of this game).
    pub ties: Vec<Tie>,
}

/// The stacked ties of `parts`: every game's own ties, and for every name in `shared`
/// one tie across the games made of each game's tie of that name, or, in a game without
/// one, of every robot that learns the parameter of that name. Refuses a shared name that
/// no game learns.
pub fn shared_ties(parts: &[JointPart], shared: &[String]) -> Result<Vec<Tie>, String> {
    let mut ties = Vec::new();
    let mut offset = 0;
    let mut across: Vec<Tie> = shared
        .iter()
        .map(|n| Tie {
            name: n.clone(),
            copies: Vec::new(),
        })
        .collect();
    for p in parts {
        for t in &p.ties {
            ties.push(t.shifted(offset));
        }
        for s in &mut across {
            let own = p
                .ties
                .iter()
                .find(|t| t.name == s.name)
                .cloned()
                .unwrap_or_else(|| Tie::all_learning(&p.game, &s.name));
            s.copies.extend(own.shifted(offset).copies);
        }
        offset += p.game.robots.len();
    }
    if let Some(s) = across.iter().find(|s| s.copies.is_empty()) {
        return Err(format!(
            "shared parameter `{}`: no game has a tie of that name or a robot that learns it",
            s.name
        ));
    }
    ties.extend(across);
    Ok(merge(&ties))
}

/// The games' learners and the stacked parameters with their ties.
pub struct JointLearner {
    learners: Vec<Learner>,
    names: Vec<String>,
    offsets: Vec<usize>,
    theta: Theta,
    settings: LearnSettings,
    rejected: usize,
}

impl JointLearner {
    /// One [`Learner`] per game with `settings` (its `ties` ignored: the ties are `ties`,
    /// over the stacked robots, e.g. from [`shared_ties`]).
    pub fn new(
        parts: Vec<JointPart>,
        ties: &[Tie],
        settings: LearnSettings,
    ) -> Result<Self, GameError> {
        if parts.is_empty() {
            return Err(GameError::Invalid(
                "joint learning needs at least one game".into(),
            ));
        }
        if !settings.unknown_x0.is_empty() {
            return Err(GameError::Invalid(format!(
                "joint learning does not learn initial states (unknown_x0 = {:?}): learn \
                 each game's initial states with `d3g learn`, or give them as known",
                settings.unknown_x0
            )));
        }
        let per_game = LearnSettings {
            ties: Vec::new(),
            ..settings.clone()
        };
        let mut learners = Vec::with_capacity(parts.len());
        let mut names = Vec::with_capacity(parts.len());
        let mut offsets = Vec::with_capacity(parts.len());
        let mut offset = 0;
        for p in parts {
            let l = Learner::new(&p.game, p.demos, per_game.clone())
                .map_err(|e| GameError::Invalid(format!("game `{}`: {e}", p.name)))?;
            offsets.push(offset);
            offset += p.game.robots.len();
            names.push(p.name);
            learners.push(l);
        }
        let stacked = Theta::stack(
            &learners
                .iter()
                .map(|l| l.theta().clone())
                .collect::<Vec<_>>(),
        );
        let theta = stacked.tied(&merge(ties)).map_err(GameError::Invalid)?;
        Ok(JointLearner {
            learners,
            names,
            offsets,
            theta,
            settings,
            rejected: 0,
        })
    }

    /// The stacked parameters with their ties (values: the games', as given).
    pub fn theta(&self) -> &Theta {
        &self.theta
    }

    /// The games' names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Game g's robot i in the stack.
    pub fn robot(&self, g: usize, i: usize) -> usize {
        self.offsets[g] + i
    }

    /// Stacked per-robot vectors split by game.
    pub fn split(&self, stacked: &[Vec<f64>]) -> Vec<Vec<Vec<f64>>> {
        self.learners
            .iter()
            .zip(&self.offsets)
            .map(|(l, &o)| stacked[o..o + l.game().robots.len()].to_vec())
            .collect()
    }

    /// Starts game g's demonstration d's next forward solve at `z` (see
    /// [`Learner::warm_start`]).
    pub fn warm_start(&mut self, g: usize, d: usize, z: Vec<Vec<f64>>) {
        if let Some(l) = self.learners.get_mut(g) {
            l.warm_start(d, z);
        }
    }

    /// Losses (stacked robots) and tied gradients at stacked values `thetas`.
    pub fn evaluate(&mut self, thetas: &[Vec<f64>]) -> Result<Evaluation, GameError> {
        let mut theta = self.theta.clone();
        theta.set_values(thetas);
        self.evaluate_at(&theta)
    }

    /// Runs the driver's loop from the stacked values `init` with the settings' optimizer.
    /// Refuses initial values in which a tie's copies differ.
    pub fn run(
        &mut self,
        init: &[Vec<f64>],
        observer: &mut dyn FnMut(&IterationRecord) -> bool,
    ) -> Result<LearnResult, GameError> {
        let mut theta = self.theta.clone();
        theta.set_values(init);
        theta.check_tied_values().map_err(GameError::Invalid)?;
        let settings = self.settings.clone();
        let (result, rejected) = driver::run_with_settings(self, theta, &settings, observer)?;
        self.rejected = rejected;
        Ok(result)
    }

    /// Evaluations the last [`JointLearner::run`] rejected.
    pub fn rejected(&self) -> usize {
        self.rejected
    }
}

impl Objective for JointLearner {
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        let mut total = Evaluation::zero(theta);
        let mut normal: Vec<Vec<f64>> = Vec::new();
        for (l, &o) in self.learners.iter_mut().zip(&self.offsets) {
            let m = l.game().robots.len();
            let mut own = l.theta().clone();
            own.set_values(&theta.values()[o..o + m]);
            let e = l.evaluate_copies(&own)?;
            total.losses[o..o + m].copy_from_slice(&e.losses);
            total.grads[o..o + m].clone_from_slice(&e.grads);
            if !e.normal.is_empty() {
                normal.resize(o, Vec::new());
                normal.extend(e.normal);
            }
            total.add_forward(e.forward_status, e.forward_iterations, e.forward_residual);
            total.add_backward(e.backward_status, e.backward_rounds, e.backward_residual);
            total.forward_seconds += e.forward_seconds;
            total.backward_seconds += e.backward_seconds;
            total.traffic.add(&e.traffic);
        }
        total.normal = normal;
        theta.sum_ties(&mut total.grads);
        Ok(total)
    }
}
