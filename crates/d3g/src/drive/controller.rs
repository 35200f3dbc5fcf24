//! One robot's receding-horizon controller: at a control step it takes its measured
//! state, tells its neighbours (one round of messages), re-solves the game over the
//! horizon from the measured states, warm-started from its last plan shifted by the
//! steps it has played since, and returns the new plan or the reason it has none. The
//! same function runs in process (one fiber per robot) and in a robot process (over any
//! [`Link`](crate::runtime::Link)); it knows only its own data, the scene every robot reads
//! and what its neighbours send.

use crate::forward::{BestResponseSettings, ForwardSolver, RobotSolution, Status};
use crate::game::{Game, Layout};
use crate::runtime::{Endpoint, Kind, NetError};
use std::fmt;
use std::str::FromStr;

/// How the robots re-plan at a control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Replanner {
    /// Distributed best-response rounds with the neighbours until the team's equilibrium
    /// conditions hold (the default).
    #[default]
    BestResponse,
    /// One round: every robot re-solves its own problem against its neighbours' last plans
    /// (shifted), without iterating to the team's equilibrium. The cheapest.
    Local,
    /// Centralised newton on the whole team's game: the reference (in process only).
    Newton,
}

impl Replanner {
    /// Every replanner, in CLI order.
    pub const ALL: [Replanner; 3] = [Replanner::BestResponse, Replanner::Local, Replanner::Newton];

    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Replanner::BestResponse => "best-response",
            Replanner::Local => "local",
            Replanner::Newton => "newton",
        }
    }
}

impl fmt::Display for Replanner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Replanner {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Replanner::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!("unknown replanner `{s}`; expected best-response, local or newton")
            })
    }
}

/// A robot's plan: made at a control step, over its horizon from the state measured then.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The control step it was made at.
    pub made_at: usize,
    /// Its horizon (steps).
    pub horizon: usize,
    /// The robot's unknowns `z_i` in that horizon's layout.
    pub z: Vec<f64>,
    /// States `x^0..x^H` (`x^0` the measured state).
    pub states: Vec<Vec<f64>>,
    /// Controls `u^0..u^{H-1}`.
    pub controls: Vec<Vec<f64>>,
}

impl Plan {
    /// Robot `i`'s plan from its unknowns in `game` (whose `x0` is the measured state).
    pub fn from_unknowns(game: &Game, i: usize, z: Vec<f64>, made_at: usize) -> Plan {
        let layout = game.layout();
        let tr = crate::trajectory::Trajectory::from_unknowns(game, &layout, i, &z);
        Plan {
            made_at,
            horizon: game.horizon,
            z,
            states: tr.states,
            controls: tr.controls,
        }
    }

    /// The control this plan applies at control step `step` (`None` past its end).
    pub fn control_at(&self, step: usize) -> Option<&[f64]> {
        step.checked_sub(self.made_at)
            .and_then(|k| self.controls.get(k))
            .map(Vec::as_slice)
    }
}

/// Robot `i`'s warm start in `game` (horizon `H`, `x0` the measured state): its last plan
/// advanced by `advance` steps — controls and co-states shifted, the last ones held past
/// the plan's end — and its states rolled out from the measured state under those
/// controls, so that the start obeys the dynamics. Without a plan: the cold start.
pub fn shifted_start(
    game: &Game,
    layout: &Layout,
    i: usize,
    plan: Option<&Plan>,
    advance: usize,
) -> Vec<f64> {
    let Some(plan) = plan else {
        return crate::forward::robot_cold_start(game, layout, i);
    };
    let (n, m, h) = (layout.n[i], layout.m[i], game.horizon);
    let old = Layout {
        horizon: plan.horizon,
        n: vec![n; i + 1],
        m: vec![m; i + 1],
        offset: vec![0; i + 1],
        total: plan.z.len(),
    };
    let mut z = vec![0.0; layout.size(i)];
    let last = plan.horizon.saturating_sub(1);
    for t in 0..h {
        let s = (t + advance).min(last);
        let u = &plan.z[old.u(i, s)..old.u(i, s) + m];
        z[layout.u(i, t)..layout.u(i, t) + m].copy_from_slice(u);
        let l = &plan.z[old.lambda(i, s + 1)..old.lambda(i, s + 1) + n];
        z[layout.lambda(i, t + 1)..layout.lambda(i, t + 1) + n].copy_from_slice(l);
    }
    let r = &game.robots[i];
    let p: Vec<f64> = r.model_params.iter().map(|&k| r.params[k].value).collect();
    let mut x = r.x0.clone();
    let mut next = vec![0.0; n];
    for t in 0..h {
        let u = z[layout.u(i, t)..layout.u(i, t) + m].to_vec();
        r.model.step_f64(&x, &u, &p, game.dt, &mut next);
        z[layout.x(i, t + 1)..layout.x(i, t + 1) + n].copy_from_slice(&next);
        std::mem::swap(&mut x, &mut next);
    }
    z
}

/// What one robot's re-plan gave.
#[derive(Debug, Clone)]
pub struct Replan {
    /// The robot's new unknowns (its warm start if the solve failed).
    pub z: Vec<f64>,
    /// The team's outcome of the solve.
    pub status: Status,
    /// Rounds of the solve.
    pub rounds: usize,
}

/// Robot `ep.robot()`'s re-plan in `scene` (the live team's game over the horizon, its
/// own `x0` its measured state): one round telling the neighbours its measured state
/// (their copies of the scene get it as that robot's `x0`), then the distributed solve
/// from `warm`. `Local` runs one round of responses, `BestResponse` rounds until the
/// team's conditions hold or the round limit.
pub fn replan_agent(
    scene: &Game,
    replanner: Replanner,
    settings: &BestResponseSettings,
    warm: Vec<f64>,
    ep: &mut Endpoint,
) -> Result<Replan, NetError> {
    let i = ep.robot();
    let mut local = scene.clone();
    let measured = ep.exchange(Kind::Setup, &scene.robots[i].x0)?;
    for (&j, x0) in ep.neighbours().iter().zip(measured) {
        if x0.len() == local.robots[j].x0.len() {
            local.robots[j].x0 = x0;
        }
    }
    let settings = match replanner {
        Replanner::Local => BestResponseSettings {
            max_iters: 1,
            inner_iters: settings.inner_iters.max(10),
            ..settings.clone()
        },
        _ => settings.clone(),
    };
    let layout = local.layout();
    let RobotSolution {
        z,
        status,
        iterations,
        ..
    } = settings
        .agent(&local, &layout, warm, ep)
        .expect("best-response runs as agents")?;
    // A single round stops at its round limit by design: that is its result.
    let status = match (replanner, status) {
        (Replanner::Local, Status::MaxIterations) => Status::Converged,
        (_, s) => s,
    };
    Ok(Replan {
        z,
        status,
        rounds: iterations,
    })
}
