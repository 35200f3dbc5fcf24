//! Driving the team with a game: every robot a receding-horizon controller that re-plans
//! from what it measures with its neighbours, a plant that moves the robots, and the
//! policy for a lost robot (the others go on and keep clear of where it stopped).
//! `docs/driving.md` describes the loop, the plant and the records.
//!
//! [`drive`] runs the whole loop in this process: at each control step every live robot
//! measures its state, the live robots re-plan together ([`controller::replan_agent`],
//! one fiber per robot, or centralised newton as the reference), each applies its plan's next control, and the plant integrates. The
//! step-0 plan is also played open loop against the same noise, so that the value of
//! re-planning shows in the records.

pub mod controller;
pub mod footprint;
pub mod plant;
mod report;
pub mod scene;
mod setup;

pub use controller::{replan_agent, shifted_start, Plan, Replan, Replanner};
pub use plant::{actuator_limits, Plant, PlantOptions};
pub use report::{DriveMetrics, Lost, MotionMetrics, RobotMetrics, SolveTimes};
pub use setup::{drive_game, Scene};

use crate::forward::{self, BestResponseSettings, ForwardSettings, ForwardWorkspace, Status};
use crate::game::Game;
use crate::runtime::{run_in_process, Execution};
use crate::trajectory::Trajectory;
use std::collections::HashMap;
use std::time::Instant;

/// The horizon a re-plan looks ahead.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HorizonRule {
    /// `H` steps at every control step.
    Fixed(usize),
    /// The steps left to the scenario's horizon `T` (at least 1): the open-loop game's own
    /// remainder, whose equilibrium is the tail of the step-0 plan.
    Shrinking,
}

impl std::str::FromStr for HorizonRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "shrinking" {
            return Ok(HorizonRule::Shrinking);
        }
        match s.parse::<usize>() {
            Ok(h) if h >= 1 => Ok(HorizonRule::Fixed(h)),
            _ => Err(format!(
                "--horizon must be a number of steps ≥ 1 or `shrinking`, got `{s}`"
            )),
        }
    }
}

/// A robot stopped at a control step (`--kill I@STEP`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kill {
    /// The robot.
    pub robot: usize,
    /// The control step it stops at.
    pub step: usize,
}

impl std::str::FromStr for Kill {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("--kill takes ROBOT@STEP (e.g. 2@20), got `{s}`");
        let (r, k) = s.split_once('@').ok_or_else(bad)?;
        Ok(Kill {
            robot: r.trim().parse().map_err(|_| bad())?,
            step: k.trim().parse().map_err(|_| bad())?,
        })
    }
}

/// Everything a drive needs besides the game.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveOptions {
    /// How the robots re-plan.
    pub replanner: Replanner,
    /// How far they look ahead.
    pub horizon: HorizonRule,
    /// Control steps to run; `None`: the scenario's `T` with a shrinking horizon, else
    /// until every live robot is within `goal_tolerance` of its goal or `2 T` steps.
    pub steps: Option<usize>,
    /// Re-plan every this many steps, playing the plan's next controls in between (≥ 1).
    pub replan_every: usize,
    /// Wall-clock budget of one robot's re-plan (ms); a re-plan over it is a miss.
    pub budget_ms: Option<f64>,
    /// Stopping tolerance of the re-plan solves (`‖K‖∞`).
    pub tol: f64,
    /// Round limit of a best-response re-plan (newton: iteration limit).
    pub max_rounds: usize,
    /// Order of the best-response responses within a round.
    pub sweep: forward::Sweep,
    /// A robot within this distance of its goal has reached it (m).
    pub goal_tolerance: f64,
    /// The plant.
    pub plant: PlantOptions,
    /// Robots stopped on purpose, and when.
    pub kills: Vec<Kill>,
    /// A robot that comes within `goal_tolerance` of its goal stops there (the plant holds
    /// it, as a robot that has arrived switches its motors off) and the others keep clear
    /// of it as of a lost one (held in the scene, see [`scene::scene`]). Off: robots keep re-planning to the end.
    pub park: bool,
}

impl Default for DriveOptions {
    fn default() -> Self {
        DriveOptions {
            replanner: Replanner::BestResponse,
            horizon: HorizonRule::Shrinking,
            steps: None,
            replan_every: 1,
            budget_ms: None,
            tol: 1e-8,
            max_rounds: 200,
            sweep: forward::Sweep::Colored,
            park: true,
            goal_tolerance: 0.05,
            plant: PlantOptions::default(),
            kills: Vec::new(),
        }
    }
}

impl DriveOptions {
    /// Refuses options that cannot drive `game`, naming the flag.
    pub fn validate(&self, game: &Game) -> Result<(), String> {
        self.plant.validate()?;
        let t = game.horizon;
        if let HorizonRule::Fixed(h) = self.horizon {
            if h > t {
                return Err(format!(
                    "--horizon {h} is longer than the scenario's horizon of {t} steps"
                ));
            }
        }
        if let Some(s) = self.steps {
            if s == 0 {
                return Err("--steps must be at least 1".into());
            }
            if self.horizon == HorizonRule::Shrinking && s > t {
                return Err(format!(
                    "--steps {s} with a shrinking horizon goes past the scenario's {t} steps; \
                     give --horizon H for a longer drive"
                ));
            }
        }
        if self.replan_every == 0 {
            return Err("--replan-every must be at least 1".into());
        }
        if let Some(b) = self.budget_ms {
            if !(b.is_finite() && b > 0.0) {
                return Err(format!("--budget-ms must be a positive number, got {b}"));
            }
        }
        if !(self.tol.is_finite() && self.tol > 0.0) || self.max_rounds == 0 {
            return Err("the re-plan tolerance must be positive and the round limit ≥ 1".into());
        }
        if !(self.goal_tolerance.is_finite() && self.goal_tolerance > 0.0) {
            return Err(format!(
                "--goal-tolerance must be a positive distance, got {}",
                self.goal_tolerance
            ));
        }
        let limit = self.step_limit(game);
        for k in &self.kills {
            if k.robot >= game.robots.len() {
                return Err(format!(
                    "--kill {}@{}: the scenario has robots 0..{}",
                    k.robot,
                    k.step,
                    game.robots.len() - 1
                ));
            }
            if k.step >= limit {
                return Err(format!(
                    "--kill {}@{}: the drive has {limit} steps (0..{})",
                    k.robot,
                    k.step,
                    limit - 1
                ));
            }
        }
        Ok(())
    }

    /// The most control steps the drive runs.
    pub fn step_limit(&self, game: &Game) -> usize {
        match (self.steps, self.horizon) {
            (Some(s), _) => s,
            (None, HorizonRule::Shrinking) => game.horizon,
            (None, HorizonRule::Fixed(_)) => 2 * game.horizon,
        }
    }

    fn horizon_at(&self, game: &Game, step: usize) -> usize {
        match self.horizon {
            HorizonRule::Fixed(h) => h,
            HorizonRule::Shrinking => game.horizon.saturating_sub(step).max(1),
        }
    }
}

/// What a robot did at one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// The robot.
    pub robot: usize,
    /// The control step.
    pub step: usize,
    /// Its measured state at the step.
    pub measured: Vec<f64>,
    /// Its true state at the step.
    pub state: Vec<f64>,
    /// The control the plant applied (after its limits).
    pub control: Vec<f64>,
    /// Its re-plan's compute time (ms); 0 when it did not re-plan.
    pub solve_ms: f64,
    /// Rounds (best-response) or iterations (newton) of the re-plan.
    pub rounds: usize,
    /// What happened: `planned`, `played` (between re-plans), `miss: REASON`, `lost`,
    /// `parked` (arrived).
    pub status: String,
}

/// A whole drive: the executed motion, every step's record, the step-0 plan played open
/// loop, and the metrics of both.
#[derive(Debug, Clone)]
pub struct DriveRun {
    /// True states (`steps + 1`) and applied controls (`steps`) per robot.
    pub executed: Vec<Trajectory>,
    /// One record per robot and step, step by step.
    pub records: Vec<StepRecord>,
    /// The step-0 plan (the open-loop equilibrium from the start).
    pub plan: Vec<Trajectory>,
    /// That plan's controls played in the same plant (same noise, mismatch and losses).
    pub open_loop: Vec<Trajectory>,
    /// Metrics of the executed motion, with those of the open-loop play.
    pub metrics: DriveMetrics,
}

/// A drive that could not start.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveError(pub String);

impl std::fmt::Display for DriveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DriveError {}

/// What the team's re-plan at one step gave each live robot.
struct TeamReplan {
    /// Per robot (full-team index): `Ok(plan)` or `Err(reason)`, with its solve ms and rounds.
    outcome: HashMap<usize, (Result<Plan, String>, f64, usize)>,
    messages: u64,
    rounds: usize,
}

/// Drives `game` (its parameters are the ones the robots use) in the built-in plant.
pub fn drive(game: &Game, options: &DriveOptions) -> Result<DriveRun, DriveError> {
    game.validate().map_err(|e| DriveError(e.to_string()))?;
    options.validate(game).map_err(DriveError)?;
    let m = game.robots.len();
    let limit = options.step_limit(game);
    let mut plant = Plant::new(game, &options.plant);
    let mut plans: Vec<Option<Plan>> = vec![None; m];
    let mut alive = vec![true; m];
    let mut lost = Vec::new();
    let mut parked: Vec<usize> = Vec::new();
    let mut records = Vec::new();
    let mut states: Vec<Vec<Vec<f64>>> = vec![Vec::new(); m];
    let mut controls: Vec<Vec<Vec<f64>>> = vec![Vec::new(); m];
    let mut messages = Vec::new();
    let mut rounds = Vec::new();
    let mut workspaces = HashMap::new();
    let mut first_plan: Option<Vec<Plan>> = None;
    let mut steps_run = 0;
    let mut ended_early = false;
    for step in 0..limit {
        let measured = plant.measure();
        stop_robots(
            game,
            options,
            step,
            &mut plant,
            &mut alive,
            &mut lost,
            &mut parked,
        );
        for i in 0..m {
            states[i].push(plant.states()[i].clone());
        }
        let open_ended = options.steps.is_none() && options.horizon != HorizonRule::Shrinking;
        if open_ended && step > 0 && all_at_goal(game, &plant, &alive, options) {
            ended_early = true;
            break;
        }
        let replan_now = step % options.replan_every == 0;
        let team = if replan_now {
            let last_seen = last_known(&measured, &plant, &alive);
            let t = replan(
                game,
                options,
                step,
                &last_seen,
                &alive,
                &plans,
                &mut workspaces,
            )?;
            messages.push(t.messages);
            rounds.push(t.rounds);
            Some(t)
        } else {
            None
        };
        let (applied, notes) = this_step(game, step, team.as_ref(), &alive, &parked, &mut plans);
        if step == 0 {
            first_plan = plans.iter().cloned().collect();
        }
        let applied = plant.step(&applied);
        for (i, (status, solve_ms, rnds)) in notes.into_iter().enumerate() {
            controls[i].push(applied[i].clone());
            records.push(StepRecord {
                robot: i,
                step,
                measured: measured[i].clone(),
                state: states[i][step].clone(),
                control: applied[i].clone(),
                solve_ms,
                rounds: rnds,
                status,
            });
        }
        steps_run = step + 1;
    }
    // A drive that stopped early recorded its last state already.
    if !ended_early {
        for (i, s) in states.iter_mut().enumerate() {
            s.push(plant.states()[i].clone());
        }
    }
    let executed: Vec<Trajectory> = states
        .into_iter()
        .zip(controls)
        .map(|(states, controls)| Trajectory { states, controls })
        .collect();
    let first_plan = first_plan.ok_or_else(|| {
        DriveError("the initial plan could not be solved (see the step-0 records)".into())
    })?;
    let plan: Vec<Trajectory> = first_plan
        .iter()
        .map(|p| Trajectory {
            states: p.states.clone(),
            controls: p.controls.clone(),
        })
        .collect();
    let open_loop = play_open_loop(game, options, &plan, steps_run);
    let metrics = report::metrics(
        game, options, &executed, &open_loop, &records, &lost, &messages, &rounds,
    );
    Ok(DriveRun {
        executed,
        records,
        plan,
        open_loop,
        metrics,
    })
}

/// The robots that stop at `step`: those killed at it (lost) and, with parking, those at
/// their goals; the plant holds them from now on.
fn stop_robots(
    game: &Game,
    options: &DriveOptions,
    step: usize,
    plant: &mut Plant,
    alive: &mut [bool],
    lost: &mut Vec<Lost>,
    parked: &mut Vec<usize>,
) {
    for k in options.kills.iter().filter(|k| k.step == step) {
        if alive[k.robot] {
            alive[k.robot] = false;
            plant.hold(k.robot);
            lost.push(Lost {
                robot: k.robot,
                step,
            });
        }
    }
    if options.park && step > 0 {
        for (i, r) in game.robots.iter().enumerate() {
            if alive[i] && at_goal(r, &plant.states()[i], options.goal_tolerance) {
                alive[i] = false;
                plant.hold(i);
                parked.push(i);
            }
        }
    }
}

/// What each robot does at `step`: keeps its new plan if the re-plan gave one, and
/// applies its current plan's control (zero when held or past the plan's end). Returns
/// the controls and each robot's `(status, solve ms, rounds)`.
#[allow(clippy::type_complexity)]
fn this_step(
    game: &Game,
    step: usize,
    team: Option<&TeamReplan>,
    alive: &[bool],
    parked: &[usize],
    plans: &mut [Option<Plan>],
) -> (Vec<Vec<f64>>, Vec<(String, f64, usize)>) {
    let m = game.robots.len();
    let mut applied = Vec::with_capacity(m);
    let mut notes = Vec::with_capacity(m);
    for i in 0..m {
        let note = if parked.contains(&i) {
            ("parked".to_string(), 0.0, 0)
        } else if !alive[i] {
            ("lost".to_string(), 0.0, 0)
        } else if let Some((outcome, ms, r)) = team.and_then(|t| t.outcome.get(&i)) {
            match outcome {
                Ok(plan) => {
                    plans[i] = Some(plan.clone());
                    ("planned".to_string(), *ms, *r)
                }
                Err(reason) => (format!("miss: {reason}"), *ms, *r),
            }
        } else {
            ("played".to_string(), 0.0, 0)
        };
        let u = match (&plans[i], alive[i]) {
            (Some(p), true) => p.control_at(step).map(<[f64]>::to_vec),
            _ => None,
        };
        applied.push(u.unwrap_or_else(|| vec![0.0; game.robots[i].m()]));
        notes.push(note);
    }
    (applied, notes)
}

/// What the team knows of every robot's state: the measurement of a live robot, the
/// state a held one stopped in (the plant holds it; in a real team: its last message).
fn last_known(measured: &[Vec<f64>], plant: &Plant, alive: &[bool]) -> Vec<Vec<f64>> {
    measured
        .iter()
        .enumerate()
        .map(|(i, y)| {
            if alive[i] {
                y.clone()
            } else {
                plant.states()[i].clone()
            }
        })
        .collect()
}

/// Whether every live robot is within the goal tolerance.
fn all_at_goal(game: &Game, plant: &Plant, alive: &[bool], options: &DriveOptions) -> bool {
    game.robots
        .iter()
        .enumerate()
        .all(|(i, r)| !alive[i] || at_goal(r, &plant.states()[i], options.goal_tolerance))
}

/// Whether robot `r` at state `x` is within `tol` of its goal.
fn at_goal(r: &crate::game::Robot, x: &[f64], tol: f64) -> bool {
    let p = r.model.kin_f64(x).pos;
    (p[0] - r.goal[0]).hypot(p[1] - r.goal[1]) <= tol
}

/// The step-0 plan's controls played in a fresh plant with the same seed and losses (zero
/// controls after the plan's end).
fn play_open_loop(
    game: &Game,
    options: &DriveOptions,
    plan: &[Trajectory],
    steps: usize,
) -> Vec<Trajectory> {
    let mut plant = Plant::new(game, &options.plant);
    let m = game.robots.len();
    let mut out: Vec<Trajectory> = vec![Trajectory::default(); m];
    for step in 0..steps {
        let _ = plant.measure();
        for k in options.kills.iter().filter(|k| k.step == step) {
            plant.hold(k.robot);
        }
        let u: Vec<Vec<f64>> = (0..m)
            .map(|i| {
                plan[i]
                    .controls
                    .get(step)
                    .cloned()
                    .unwrap_or_else(|| vec![0.0; game.robots[i].m()])
            })
            .collect();
        for (i, tr) in out.iter_mut().enumerate() {
            tr.states.push(plant.states()[i].clone());
        }
        let applied = plant.step(&u);
        for (tr, a) in out.iter_mut().zip(applied) {
            tr.controls.push(a);
        }
    }
    for (i, tr) in out.iter_mut().enumerate() {
        tr.states.push(plant.states()[i].clone());
    }
    out
}

/// Every live robot's re-plan at `step`, in one scene with the held robots standing still.
#[allow(clippy::too_many_arguments)]
fn replan(
    game: &Game,
    options: &DriveOptions,
    step: usize,
    measured: &[Vec<f64>],
    alive: &[bool],
    plans: &[Option<Plan>],
    workspaces: &mut HashMap<(Vec<bool>, usize), ForwardWorkspace>,
) -> Result<TeamReplan, DriveError> {
    let horizon = options.horizon_at(game, step);
    let mut team = TeamReplan {
        outcome: HashMap::new(),
        messages: 0,
        rounds: 0,
    };
    if alive.iter().all(|a| !a) {
        return Ok(team);
    }
    let held: Vec<bool> = alive.iter().map(|a| !a).collect();
    let sub = scene::scene(game, measured, horizon, step, &held);
    let layout = sub.layout();
    let warm: Vec<Vec<f64>> = (0..game.robots.len())
        .map(|i| {
            let plan = plans[i].as_ref().filter(|_| alive[i]);
            let advance = plan.map_or(0, |p| step - p.made_at);
            shifted_start(&sub, &layout, i, plan, advance)
        })
        .collect();
    let results = if step == 0 && plans.iter().all(Option::is_none) {
        initial_plan(&sub, options)?
    } else {
        match options.replanner {
            Replanner::Newton => {
                let ws = workspaces.entry((held.clone(), horizon)).or_default();
                central(&sub, options, warm, ws)
            }
            _ => distributed(&sub, options, warm, &mut team),
        }
    };
    for (i, (z, status, ms, rnds)) in results.into_iter().enumerate() {
        if held[i] {
            continue;
        }
        let outcome = if !status.is_converged() {
            Err(format!("not converged ({status})"))
        } else if options.budget_ms.is_some_and(|b| ms > b) && step > 0 {
            Err(format!(
                "over budget ({ms:.1} ms > {:.1} ms)",
                options.budget_ms.unwrap_or(0.0)
            ))
        } else {
            Ok(Plan::from_unknowns(&sub, i, z, step))
        };
        team.outcome.insert(i, (outcome, ms, rnds));
    }
    Ok(team)
}

/// One robot's solve: its unknowns, the status, its compute ms and rounds.
type RobotOutcome = (Vec<f64>, Status, f64, usize);

/// The step-0 plan: solved like `d3g solve` from a cold start (the chosen replanner's
/// kind, with a newton polish if it does not converge, and newton from the cold start if
/// that failed too). Not held to the budget: it is
/// computed before the robots move.
fn initial_plan(sub: &Game, options: &DriveOptions) -> Result<Vec<RobotOutcome>, DriveError> {
    let kind = match options.replanner {
        Replanner::Newton => forward::SolverKind::Newton,
        _ => forward::SolverKind::BestResponse,
    };
    let start = Instant::now();
    let fail = |e: crate::error::GameError| DriveError(format!("the initial plan: {e}"));
    let mut sol = crate::pipeline::cold_solve(sub, kind, forward::Sweep::Colored).map_err(fail)?;
    if !sol.status.is_converged() && kind != forward::SolverKind::Newton {
        // Best-response from a cold start can diverge where newton does not (payload).
        sol =
            crate::pipeline::cold_solve(sub, forward::SolverKind::Newton, forward::Sweep::Colored)
                .map_err(fail)?;
    }
    let ms = start.elapsed().as_secs_f64() * 1e3;
    if !sol.status.is_converged() {
        return Err(DriveError(format!(
            "the initial plan did not converge ({}, residual {:.2e}): the game from its start \
             has no equilibrium the solvers find",
            sol.status, sol.residual
        )));
    }
    let (status, it) = (sol.status, sol.iterations);
    Ok(sol.z.into_iter().map(|z| (z, status, ms, it)).collect())
}

/// Centralised newton from the warm start (every robot gets the solve's wall time).
fn central(
    sub: &Game,
    options: &DriveOptions,
    warm: Vec<Vec<f64>>,
    ws: &mut ForwardWorkspace,
) -> Vec<RobotOutcome> {
    let mut settings = ForwardSettings::for_solver(forward::SolverKind::Newton);
    settings.newton.tol = options.tol;
    settings.newton.max_iters = options.max_rounds;
    let start = Instant::now();
    let sol = forward::solve_with(sub, &settings, Some(&warm), ws);
    let ms = start.elapsed().as_secs_f64() * 1e3;
    match sol {
        Ok(sol) => {
            let (status, it) = (sol.status, sol.iterations);
            sol.z.into_iter().map(|z| (z, status, ms, it)).collect()
        }
        Err(_) => warm
            .into_iter()
            .map(|z| (z, Status::Diverged, ms, 0))
            .collect(),
    }
}

/// The robots' [`replan_agent`]s, one fiber each; each robot's time is its own compute.
fn distributed(
    sub: &Game,
    options: &DriveOptions,
    warm: Vec<Vec<f64>>,
    team: &mut TeamReplan,
) -> Vec<RobotOutcome> {
    let settings = BestResponseSettings {
        tol: options.tol,
        max_iters: options.max_rounds,
        sweep: options.sweep,
        ..BestResponseSettings::default()
    };
    let fallback = warm.clone();
    let slots: Vec<std::sync::Mutex<Vec<f64>>> =
        warm.into_iter().map(std::sync::Mutex::new).collect();
    let run = run_in_process(&sub.graph, Execution::Sequential, |i, ep| {
        let zi = std::mem::take(&mut *slots[i].lock().unwrap_or_else(|e| e.into_inner()));
        let r = replan_agent(sub, options.replanner, &settings, zi, ep)?;
        Ok((r, ep.times().0 * 1e3))
    });
    let traffic = run.total_traffic();
    team.messages += traffic.messages;
    team.rounds = team.rounds.max(traffic.rounds as usize);
    run.results
        .into_iter()
        .zip(fallback)
        .map(|(r, warm)| match r {
            Ok((r, ms)) => (r.z, r.status, ms, r.rounds),
            Err(e) => (
                warm,
                if e == crate::runtime::NetError::Interrupted {
                    Status::Interrupted
                } else {
                    Status::Diverged
                },
                0.0,
                0,
            ),
        })
        .collect()
}
