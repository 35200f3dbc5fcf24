//! One robot's learning loop (Algorithm 1 as robot i runs it): its own parameters θ_i,
//! its own rows of every demonstration, its own optimizer, and its endpoint.
//!
//! Per iteration and demonstration: the distributed forward solve (the robot's part of
//! it), one exchange of states at the equilibrium so that the robot can evaluate its own
//! KKT rows, its own loss and loss gradient, and its part of the distributed backward
//! solve (local mode: `A Y = −C` over every learnable column of the team; full mode:
//! `Aᵀ w = ∂L/∂z`). Then one gather carries every robot's loss, message counts and
//! parameters (the team's record, which every robot keeps), the stop rules are agreed by
//! max-consensus, and the robot moves θ_i with its own optimizer. The arithmetic is the
//! centralized [`Learner`](super::Learner)'s, robot by robot, so the two agree bit for bit.

use super::initial::{Column, InitialStates};
use super::record::{Evaluation, IterationRecord, LearnResult, StopReason};
use super::theta::Theta;
use super::{driver, GradientMode, LearnSettings};
use crate::backward::Side;
use crate::error::GameError;
use crate::forward::{own_copy, robot_cold_start, share_states, Status};
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use crate::runtime::{Endpoint, Kind, NetError, Traffic};
use crate::trajectory::Trajectory;
use std::time::Instant;

/// What robot i brings to learning: the scenario's game (everyone's static description;
/// only its own parameters are its to change), its own rows of each demonstration, its
/// initial parameters and, per demonstration, its own warm start.
pub struct RobotTask<'a> {
    /// The game as every robot reads it from the scenario.
    pub game: &'a Game,
    /// Robot i's trajectory in each demonstration (`states[0]` is its initial state).
    pub demos: Vec<Trajectory>,
    /// Robot i's initial parameter values θ_i (all its parameters).
    pub init: Vec<f64>,
    /// Robot i's unknowns to start each demonstration's first forward solve from (e.g. its
    /// demonstration with zero co-states); `None`: a cold start.
    pub warm: Vec<Option<Vec<f64>>>,
}

/// What robot i learned: its parameters, the team's history (the same at every robot,
/// except its own timings) and why learning stopped.
#[derive(Debug, Clone)]
pub struct RobotLearned {
    /// The robot.
    pub robot: usize,
    /// Its learned parameters θ_i.
    pub params: Vec<f64>,
    /// The team's learning result as this robot saw it (every robot's parameters per
    /// iteration, from the gathers).
    pub result: LearnResult,
    /// Its unknowns at the last evaluation, per demonstration.
    pub z: Vec<Vec<f64>>,
    /// Evaluations rejected (failed steps taken back), as the driver counts them.
    pub rejected: usize,
    /// Its learned initial state per demonstration (`learning.unknown_x0`; the known
    /// components as given), empty if none is learned.
    pub initial_states: Vec<Vec<f64>>,
    /// Every robot's learned initial states `[d][i]`: filled by [`learn_in_process`]
    /// (which sees every robot's outcome), else empty.
    pub team_initial_states: Vec<Vec<Vec<f64>>>,
}

/// Robot i's evaluation at its current parameters.
struct RobotEval {
    loss: f64,
    grad: Vec<f64>,
    normal: Vec<f64>,
    forward_status: Status,
    forward_iterations: usize,
    forward_residual: f64,
    backward_status: Status,
    backward_residual: f64,
    backward_rounds: usize,
    forward_seconds: f64,
    backward_seconds: f64,
}

/// One forward solve's result at robot i: its copy of the unknowns, the team's status,
/// rounds and residual.
struct Attempt {
    z: Vec<Vec<f64>>,
    status: Status,
    iterations: usize,
    residual: f64,
}

/// Robot i's state across iterations.
struct RobotLearner<'a> {
    i: usize,
    layout: Layout,
    s: &'a LearnSettings,
    /// One game per demonstration: the robot's and its neighbours' initial states.
    games: Vec<Game>,
    targets: Vec<Vec<f64>>,
    /// Per demonstration, the loss weight of every ξ_i entry (zero where not observed).
    weights: Vec<Vec<f64>>,
    /// Per demonstration, every learnable column of the team `(owner, Θ index, column)`
    /// (static: the scenario says what is learnable).
    columns: Vec<Vec<(usize, usize, Column)>>,
    /// The learned initial-state components (every robot's, as the scenario says).
    initial: InitialStates,
    /// The team's parameters with their ties (what the gathered gradients are summed by).
    team: Theta,
    /// The robots linked to this one by ties (itself included): its optimizer moves
    /// their parameters too, from the gathered evaluation, so that every copy of a tied
    /// parameter takes the same step.
    linked: Vec<usize>,
    warm: Vec<Option<Vec<f64>>>,
    scratch: Scratch,
    kkt: RobotKkt,
    backward: Vec<crate::backward::RobotWorkspace>,
}

/// Runs robot `ep.robot()`'s learning loop (the [driver](super::driver)'s stop rules,
/// agreed over the network). `observer` sees the team's record of every iteration and may
/// return `false` to stop everyone.
pub fn learn_agent(
    task: RobotTask<'_>,
    s: &LearnSettings,
    ep: &mut Endpoint,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<RobotLearned, NetError> {
    let i = ep.robot();
    let game = task.game;
    let layout = game.layout();
    let n_demos = task.demos.len();
    let initial = InitialStates::resolve(game, &s.unknown_x0, n_demos)
        .map_err(|e| NetError::Transport(format!("learning.unknown_x0: {e}")))?;
    // Robot i's own rows as observed, with its guessed initial states.
    let mut rows = task.demos;
    for (d, tr) in rows.iter_mut().enumerate() {
        s.observe.mask_robot(game, d, i, tr);
        initial.guess_robot(game, i, tr);
    }
    // The initial states of the neighbours in each demonstration: set-up messages.
    let mut games = Vec::with_capacity(n_demos);
    for tr in &rows {
        let mut g = game.clone();
        g.robots[i].x0 = tr.states[0].clone();
        for (&j, x0) in ep
            .neighbours()
            .to_vec()
            .iter()
            .zip(ep.exchange(Kind::Setup, &tr.states[0])?)
        {
            g.robots[j].x0 = x0;
        }
        games.push(g);
    }
    let tied = Theta::from_game(game)
        .tied(&s.ties)
        .map_err(|e| NetError::Transport(format!("robot {i}'s tied parameters: {e}")))?;
    let full_theta = initial.extend_robot(&tied, i, &rows);
    let linked = full_theta.linked(i);
    // Without ties: only robot i's own parameters.
    let mut theta = full_theta.only_robots(&linked);
    // The initial values of θ_i; its initial-state entries keep their guesses.
    let mut values = theta.values().to_vec();
    values[i].clone_from(&task.init);
    theta.set_values(&values);
    let mut me = RobotLearner {
        i,
        s,
        weights: {
            let all = s
                .observe
                .weights(game, &s.weights)
                .entries(&layout)
                .swap_remove(i);
            rows.iter()
                .map(|d| super::loss::observed(&d.xi(&layout, i), &all))
                .collect()
        },
        targets: rows.iter().map(|d| d.xi(&layout, i)).collect(),
        columns: (0..n_demos)
            .map(|d| initial.columns(&full_theta, d))
            .collect(),
        initial: initial.clone(),
        team: full_theta,
        linked,
        warm: task.warm,
        games,
        layout,
        scratch: Scratch::default(),
        kkt: RobotKkt::default(),
        backward: (0..n_demos).map(|_| Default::default()).collect(),
    };
    me.warm.resize(n_demos, None);
    let mut optimizer = s.optimizer.build(&theta);
    let mut history = Vec::new();
    let mut stop = StopReason::MaxIterations;
    let mut rejections = Vec::new();
    let mut previous = None;
    let mut scale = 1.0;
    let ls = s.loop_settings();
    // The driver's loop (learn/driver.rs: `run_counted`), robot by robot: a step that the
    // step rule refuses is halved towards the last good parameters (at most
    // driver::halvings times; under the safe rule the next step starts from the scale the
    // last one was accepted at, doubled); every decision is the team's (the total loss is the sum of the gathered
    // losses in robot order, the statuses are the team's), so every robot decides alike.
    let (mut e, mut record) = me.evaluate_team(&mut theta, ep, 0)?;
    for iter in 0..=s.max_iters {
        // Records show θ; the learned initial states are kept apart.
        let shown = initial.without_states(&record);
        let keep_going = observer(&shown) && !crate::interrupt::requested();
        history.push(shown);
        let go = ep.max(if keep_going { 0.0 } else { 1.0 })? == 0.0;
        if let Some(reason) = driver::stop_after(&e, go, &ls) {
            stop = reason;
            break;
        }
        if driver::stagnated(&history, ls.loss_stall) {
            stop = StopReason::LossStagnation;
            break;
        }
        if iter == s.max_iters {
            break;
        }
        let mut trial = theta.clone();
        optimizer.step(&mut trial, &e, s.lr);
        // The team's largest change (robot i's own and linked parameters; the max is
        // exact, so it equals the central learner's).
        let change = ep.max(driver::relative_change(&theta, &trial))?;
        driver::scale_towards(&mut trial, &theta, scale);
        // A stop request (Ctrl-C) ends learning with the iterations recorded so far; every
        // robot holds the same records.
        let mut evaluated = match me.evaluate_team(&mut trial, ep, iter + 1) {
            Err(NetError::Interrupted) => {
                stop = StopReason::Interrupted;
                break;
            }
            other => other?,
        };
        let ceiling = driver::loss_ceiling(e.total(), history[0].total);
        let mut refused = driver::judge(ls.step_rule, ceiling, &e, &evaluated.0);
        let mut halvings = 0;
        while let Some(why) = refused.filter(|_| halvings < driver::halvings(ls.step_rule)) {
            rejections.push(why);
            halvings += 1;
            if ls.step_rule == driver::StepRule::Safe {
                scale *= 0.5;
            }
            driver::halve_towards(&mut trial, &theta);
            evaluated = me.evaluate_team(&mut trial, ep, iter + 1)?;
            refused = driver::judge(ls.step_rule, ceiling, &e, &evaluated.0);
        }
        if let Some(why) = refused {
            rejections.push(why);
            stop = why.stop();
            break;
        }
        if halvings == 0 {
            scale = (2.0 * scale).min(1.0);
        }
        theta = trial;
        (e, record) = evaluated;
        if driver::settled(change, previous, s.param_tol) {
            history.push(initial.without_states(&record));
            stop = StopReason::ParameterChange;
            break;
        }
        previous = Some(change);
    }
    let mut params = history.last().map_or_else(
        || theta.values().to_vec(),
        |r: &IterationRecord| r.params.clone(),
    );
    initial.strip(&mut params);
    let z = me
        .warm
        .iter()
        .map(|w| w.clone().unwrap_or_default())
        .collect();
    let initial_states = if initial.is_empty() {
        Vec::new()
    } else {
        rows.iter()
            .enumerate()
            .map(|(d, tr)| {
                let mut x0 = tr.states[0].clone();
                initial.write(&theta.values()[i], d, i, &mut x0);
                x0
            })
            .collect()
    };
    Ok(RobotLearned {
        robot: i,
        params: params[i].clone(),
        result: LearnResult {
            params,
            history,
            stop,
            rejections: rejections.clone(),
        },
        z,
        rejected: rejections.len(),
        initial_states,
        team_initial_states: Vec::new(),
    })
}

impl RobotLearner<'_> {
    /// Evaluates robot i and gathers the team: the evaluation the optimizer reads (robot
    /// i's entries and everyone's losses; with ties, its linked robots' gradients and
    /// Gauss–Newton matrices too, every tie's gradient summed over its copies in robot
    /// order) and the team's record of iteration `iter`. With ties, the linked robots'
    /// values in `theta` are set to what they sent.
    fn evaluate_team(
        &mut self,
        theta: &mut Theta,
        ep: &mut Endpoint,
        iter: usize,
    ) -> Result<(Evaluation, IterationRecord), NetError> {
        let i = self.i;
        let before = ep.traffic().clone();
        let mine = self.evaluate(theta, ep)?;
        let sent = sent_since(ep.traffic(), &before);
        let share_normal = self.linked.len() > 1 && !mine.normal.is_empty();
        // The team's record: every robot's loss, message counts, parameters and gradient
        // (and, for linked robots' joint Gauss–Newton steps, its Gauss–Newton matrix).
        let r = theta.len(i);
        let mut packet = vec![mine.loss, sent.messages as f64, sent.bytes as f64, r as f64];
        packet.extend_from_slice(&theta.values()[i]);
        packet.extend_from_slice(&mine.grad);
        if share_normal {
            packet.extend_from_slice(&mine.normal);
        }
        let team = ep.gather(&packet)?;
        let losses: Vec<f64> = team.iter().map(|p| p[0]).collect();
        // Each packet: [loss, messages, bytes, r, θ (r), gradient (r), N (r², if shared)].
        let part = |p: &Vec<f64>, which: usize| -> Vec<f64> {
            let rj = p.get(3).map_or(0, |&v| v as usize);
            let body = p.get(4..).unwrap_or(&[]);
            let start = (which * rj).min(body.len());
            let end = if which == 2 {
                body.len()
            } else {
                (start + rj).min(body.len())
            };
            body[start..end].to_vec()
        };
        let mut params: Vec<Vec<f64>> = team.iter().map(|p| part(p, 0)).collect();
        let mut grads: Vec<Vec<f64>> = team.iter().map(|p| part(p, 1)).collect();
        let normals: Vec<Vec<f64>> = team.iter().map(|p| part(p, 2)).collect();
        params[i] = theta.values()[i].clone();
        grads[i].clone_from(&mine.grad);
        self.team.sum_ties(&mut grads);
        let mut e = Evaluation::zero(theta);
        e.losses.clone_from(&losses);
        e.grads[i].clone_from(&grads[i]);
        if !mine.normal.is_empty() {
            e.normal = theta.zeros().iter().map(|_| Vec::new()).collect();
            e.normal[i].clone_from(&mine.normal);
        }
        for &j in self.linked.iter().filter(|&&j| j != i) {
            theta.set_robot_values(j, &params[j]);
            e.grads[j].clone_from(&grads[j]);
            if share_normal {
                e.normal[j].clone_from(&normals[j]);
            }
        }
        e.forward_status = mine.forward_status;
        e.forward_iterations = mine.forward_iterations;
        e.forward_residual = mine.forward_residual;
        e.backward_status = mine.backward_status;
        e.backward_residual = mine.backward_residual;
        e.backward_rounds = mine.backward_rounds;
        e.forward_seconds = mine.forward_seconds;
        e.backward_seconds = mine.backward_seconds;
        e.traffic = sent;
        let record = IterationRecord {
            iter,
            total: losses.iter().sum(),
            losses,
            params,
            grads,
            forward_seconds: mine.forward_seconds,
            backward_seconds: mine.backward_seconds,
            forward_iterations: mine.forward_iterations,
            messages: team.iter().map(|p| p[1] as u64).sum(),
            bytes: team.iter().map(|p| p[2] as u64).sum(),
            forward_status: mine.forward_status,
            backward_status: mine.backward_status,
        };
        Ok((e, record))
    }

    /// Robot i's loss, gradient (and Gauss–Newton matrix) at θ, demonstration by
    /// demonstration.
    fn evaluate(&mut self, theta: &Theta, ep: &mut Endpoint) -> Result<RobotEval, NetError> {
        let (i, s) = (self.i, self.s);
        let r = theta.len(i);
        let local = s.mode == GradientMode::Local;
        let mut ev = RobotEval {
            loss: 0.0,
            grad: vec![0.0; r],
            normal: if local { vec![0.0; r * r] } else { Vec::new() },
            forward_status: Status::Converged,
            forward_iterations: 0,
            forward_residual: 0.0,
            backward_status: Status::Converged,
            backward_residual: 0.0,
            backward_rounds: 0,
            forward_seconds: 0.0,
            backward_seconds: 0.0,
        };
        for d in 0..self.games.len() {
            for (p, &v) in self.games[d].robots[i]
                .params
                .iter_mut()
                .zip(&theta.values()[i])
            {
                p.value = v;
            }
            self.share_initial_state(d, theta, ep)?;
            let (z, broke) = self.forward(d, ep, &mut ev)?;
            let dl = self.loss(d, &z[i], &mut ev);
            if broke {
                // Not silently dropped: a failed solve's point is no equilibrium, so this
                // demonstration's loss is unknown and the evaluation fails (every robot
                // knows: the status is the team's).
                ev.loss = f64::NAN;
            }
            self.backward(d, theta, dl, ep, &mut ev)?;
        }
        Ok(ev)
    }

    /// Writes robot i's learned initial state of demonstration d into its game and tells
    /// the neighbours (whose terms may read it), if initial states are learned.
    fn share_initial_state(
        &mut self,
        d: usize,
        theta: &Theta,
        ep: &mut Endpoint,
    ) -> Result<(), NetError> {
        if self.initial.is_empty() {
            return Ok(());
        }
        let i = self.i;
        self.initial.apply_robot(theta, d, i, &mut self.games[d]);
        let x0 = self.games[d].robots[i].x0.clone();
        let nbrs = ep.neighbours().to_vec();
        for (j, x) in nbrs.into_iter().zip(ep.exchange(Kind::Setup, &x0)?) {
            self.games[d].robots[j].x0 = x;
        }
        Ok(())
    }

    /// Demonstration d's forward solve (robot i's part) from its warm start, and once more
    /// from a cold start if that broke (as the centralized learner does); robot i's own
    /// KKT rows at the result. Returns robot i's copy of the unknowns (its own and its
    /// neighbours' states) and whether the solve broke (diverged or singular).
    fn forward(
        &mut self,
        d: usize,
        ep: &mut Endpoint,
        ev: &mut RobotEval,
    ) -> Result<(Vec<Vec<f64>>, bool), NetError> {
        let broke = |s: Status| matches!(s, Status::Diverged | Status::Singular);
        let t0 = Instant::now();
        let warm = self.warm[d].take();
        let had_warm = warm.is_some();
        let mut out = self.solve_once(d, warm, ep)?;
        if broke(out.status) && had_warm {
            let cold = self.solve_once(d, None, ep)?;
            if broke(cold.status) {
                // Robot i's rows again at the kept (warm) result.
                let (game, layout) = (&self.games[d], &self.layout);
                evaluate_robot(
                    game,
                    layout,
                    self.i,
                    &out.z,
                    Order::Full,
                    &mut self.scratch,
                    &mut self.kkt,
                );
            } else {
                out = cold;
            }
        }
        ev.forward_seconds += t0.elapsed().as_secs_f64();
        ev.forward_iterations += out.iterations;
        ev.forward_residual = if out.residual.is_nan() {
            f64::NAN
        } else {
            ev.forward_residual.max(out.residual)
        };
        if out.status != Status::Converged {
            ev.forward_status = out.status;
        }
        let failed = broke(out.status);
        // A failed solve's point is no start for the next one.
        self.warm[d] = (out.residual.is_finite() && !failed).then(|| out.z[self.i].clone());
        Ok((out.z, failed))
    }

    /// One forward solve of demonstration d (robot i's part) from `warm` (or cold), one
    /// exchange of states at its end, robot i's KKT rows there and the team's residual.
    fn solve_once(
        &mut self,
        d: usize,
        warm: Option<Vec<f64>>,
        ep: &mut Endpoint,
    ) -> Result<Attempt, NetError> {
        let (i, game, layout) = (self.i, &self.games[d], &self.layout);
        let zi = warm.unwrap_or_else(|| robot_cold_start(game, layout, i));
        let solver = self.s.forward.active();
        let sol = solver.agent(game, layout, zi, ep).ok_or_else(|| {
            NetError::Transport(format!(
                "the {} forward solver is centralized: robots learning as separate agents \
                 need best-response or gradient-play",
                solver.kind().name()
            ))
        })??;
        let mut z = own_copy(game.robots.len(), i, sol.z);
        share_states(ep, layout, &mut z)?;
        evaluate_robot(
            game,
            layout,
            i,
            &z,
            Order::Full,
            &mut self.scratch,
            &mut self.kkt,
        );
        let residual = ep.max(crate::forward::inf_norm(&self.kkt.residual))?;
        let status = if residual.is_finite() {
            sol.status
        } else {
            Status::Diverged
        };
        Ok(Attempt {
            z,
            status,
            iterations: sol.iterations,
            residual,
        })
    }

    /// Adds demonstration d's loss of robot i to `ev` and returns `∂L_i/∂z_i`.
    fn loss(&self, d: usize, zi: &[f64], ev: &mut RobotEval) -> Vec<f64> {
        super::loss::robot_loss_gradient(
            &self.targets[d],
            zi,
            &self.weights[d],
            self.layout.size(self.i),
            &mut ev.loss,
        )
    }

    /// Robot i's part of demonstration d's backward solve and its gradient contribution.
    fn backward(
        &mut self,
        d: usize,
        theta: &Theta,
        dl: Vec<f64>,
        ep: &mut Endpoint,
        ev: &mut RobotEval,
    ) -> Result<(), NetError> {
        let (i, layout) = (self.i, &self.layout);
        let size = layout.size(i);
        let t1 = Instant::now();
        let game = &self.games[d];
        let cols = &self.columns[d];
        // (column, Θ index) of robot i's own columns.
        let own_cols: Vec<(usize, usize)> = cols
            .iter()
            .enumerate()
            .filter(|(_, &(j, _, _))| j == i)
            .map(|(col, &(_, k, _))| (col, k))
            .collect();
        match self.s.mode {
            GradientMode::Full => {
                let out = crate::backward::agent(
                    &self.s.backward,
                    Side::Transposed,
                    &self.kkt,
                    dl,
                    1,
                    layout,
                    &mut self.backward[d],
                    ep,
                )?;
                for &(col, k) in &own_cols {
                    if let Some(rows) = cols[col].2.rows_of(&self.kkt, game, i) {
                        ev.grad[k] -= rows.iter().zip(&out.x).map(|(a, b)| a * b).sum::<f64>();
                    }
                }
                if !self.initial.is_empty() {
                    // The neighbours' rows that read robot i's x^0: their share of its
                    // gradient, by one exchange.
                    let mine = neighbour_shares(cols, &self.kkt, game, i, &out.x);
                    let nbrs = ep.neighbours().to_vec();
                    for (l, theirs) in nbrs.into_iter().zip(ep.exchange(Kind::Learn, &mine)?) {
                        for (k, v) in shares_for(cols, game, l, i).into_iter().zip(theirs) {
                            if let Some(g) = ev.grad.get_mut(k) {
                                *g += v;
                            }
                        }
                    }
                }
                fold_backward(ev, out.status, out.rounds, out.residual);
            }
            GradientMode::Local => {
                let c = cols.len();
                if c == 0 {
                    ev.backward_seconds += t1.elapsed().as_secs_f64();
                    return Ok(());
                }
                let mut rhs = vec![0.0; size * c];
                for (col, &(_, _, column)) in cols.iter().enumerate() {
                    if let Some(ck) = column.rows_of(&self.kkt, game, i) {
                        rhs[col * size..(col + 1) * size]
                            .iter_mut()
                            .zip(ck)
                            .for_each(|(a, b)| *a = -b);
                    }
                }
                let out = crate::backward::agent(
                    &self.s.backward,
                    Side::Forward,
                    &self.kkt,
                    rhs,
                    c,
                    layout,
                    &mut self.backward[d],
                    ep,
                )?;
                let y = &out.x;
                for &(col, k) in &own_cols {
                    let yc = &y[col * size..(col + 1) * size];
                    ev.grad[k] += dl.iter().zip(yc).map(|(a, b)| a * b).sum::<f64>();
                }
                let r = theta.len(i);
                for &(ca, ka) in &own_cols {
                    let ya = &y[ca * size..(ca + 1) * size];
                    for &(cb, kb) in &own_cols {
                        let yb = &y[cb * size..(cb + 1) * size];
                        let v: f64 = self.weights[d]
                            .iter()
                            .zip(ya.iter().zip(yb))
                            .map(|(w, (a, b))| w * a * b)
                            .sum();
                        ev.normal[ka * r + kb] += v;
                    }
                }
                fold_backward(ev, out.status, out.rounds, out.residual);
            }
        }
        ev.backward_seconds += t1.elapsed().as_secs_f64();
        Ok(())
    }
}

/// Robot i's shares `−w_iᵀ ∂K_i/∂x_j^0` of its neighbours' initial-state gradients, in
/// the order of the columns (what [`shares_for`] reads back at the neighbour).
fn neighbour_shares(
    cols: &[(usize, usize, Column)],
    kkt: &RobotKkt,
    game: &Game,
    i: usize,
    w: &[f64],
) -> Vec<f64> {
    cols.iter()
        .filter_map(|&(j, _, column)| match column {
            Column::Initial(..) if j != i => column.rows_of(kkt, game, i),
            _ => None,
        })
        .map(|rows| -rows.iter().zip(w).map(|(a, b)| a * b).sum::<f64>())
        .collect()
}

/// For each entry robot l's [`neighbour_shares`] holds, the Θ index of robot i's entry it
/// belongs to (`usize::MAX`: another robot's, which the caller skips).
fn shares_for(cols: &[(usize, usize, Column)], game: &Game, l: usize, i: usize) -> Vec<usize> {
    let nbrs = game.graph.neighbours(l);
    cols.iter()
        .filter(|&&(j, _, column)| {
            matches!(column, Column::Initial(..)) && j != l && nbrs.contains(&j)
        })
        .map(|&(j, k, _)| if j == i { k } else { usize::MAX })
        .collect()
}

fn fold_backward(ev: &mut RobotEval, status: Status, rounds: usize, residual: f64) {
    ev.backward_rounds += rounds;
    ev.backward_residual = if residual.is_nan() {
        f64::NAN
    } else {
        ev.backward_residual.max(residual)
    };
    if status != Status::Converged {
        ev.backward_status = status;
    }
}

/// What an endpoint sent between two snapshots of its traffic.
fn sent_since(now: &Traffic, before: &Traffic) -> Traffic {
    Traffic {
        messages: now.messages - before.messages,
        bytes: now.bytes - before.bytes,
        consensus_messages: now.consensus_messages - before.consensus_messages,
        rounds: now.rounds - before.rounds,
    }
}

/// Checks what a robot's learning needs before any message is sent.
pub fn check_task(task: &RobotTask<'_>, robot: usize) -> Result<(), GameError> {
    if task.demos.is_empty() {
        return Err(GameError::Invalid(format!(
            "robot {robot} has no demonstration rows"
        )));
    }
    for (d, tr) in task.demos.iter().enumerate() {
        if tr.states.len() != task.game.horizon + 1 || tr.controls.len() != task.game.horizon {
            return Err(GameError::Invalid(format!(
                "demonstration {d}: robot {robot}'s rows do not span the horizon {}",
                task.game.horizon
            )));
        }
    }
    Ok(())
}

/// Learns with one [`learn_agent`] per robot in this process (robot 0's on the calling
/// thread, with the observer), from every robot's rows of `demos` and the initial values
/// `init`; `warm[d]` (if any) starts demonstration d's first forward solve. Returns robot
/// 0's outcome: the team's result and the number of rejected evaluations.
pub fn learn_in_process(
    game: &Game,
    demos: &[crate::demo::Demo],
    init: &[Vec<f64>],
    warm: &[Option<Vec<Vec<f64>>>],
    s: &LearnSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<RobotLearned, GameError> {
    let task = |i: usize| RobotTask {
        game,
        demos: demos.iter().map(|d| d.robots[i].clone()).collect(),
        init: init
            .get(i)
            .cloned()
            .unwrap_or_else(|| game.robots[i].params.iter().map(|p| p.value).collect()),
        warm: (0..demos.len())
            .map(|d| warm.get(d).and_then(|w| w.as_ref()).map(|z| z[i].clone()))
            .collect(),
    };
    for i in 0..game.robots.len() {
        check_task(&task(i), i)?;
    }
    let mut team = Theta::from_game(game)
        .tied(&s.ties)
        .map_err(GameError::Invalid)?;
    team.set_values(init);
    team.check_tied_values().map_err(GameError::Invalid)?;
    let exec = s.forward.execution();
    let run = crate::runtime::run_in_process_led(
        &game.graph,
        exec,
        |ep| learn_agent(task(0), s, ep, observer),
        |i, ep| learn_agent(task(i), s, ep, &mut |_| true),
    );
    if let Some(e) = crate::runtime::first_error(&run.results) {
        return Err(GameError::Invalid(format!(
            "learning as robot agents failed: {e}"
        )));
    }
    let outcomes: Vec<RobotLearned> = run.results.into_iter().filter_map(Result::ok).collect();
    let team: Vec<Vec<Vec<f64>>> = if outcomes.iter().any(|o| !o.initial_states.is_empty()) {
        (0..demos.len())
            .map(|d| {
                outcomes
                    .iter()
                    .map(|o| o.initial_states[d].clone())
                    .collect()
            })
            .collect()
    } else {
        Vec::new()
    };
    let mut lead = outcomes
        .into_iter()
        .next()
        .ok_or_else(|| GameError::Invalid("a game without robots".into()))?;
    lead.team_initial_states = team;
    Ok(lead)
}
