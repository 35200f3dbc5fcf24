//! The learning stage: demonstrations → learned parameters, the fit equilibria at them and
//! the learn.json record.

use super::report::{
    fmt_value, param_records, stop_name, DemoFailureRecord, DemoSource, InitialStateRecord,
    LearnRecord, LossRecord, RejectedBy, SettingsRecord, StatusRecord, TimingRecord,
};
use super::strategy::{fit_solutions, Fit};
use super::PipelineError;
use crate::demo::Demo;
use crate::forward::Status;
use crate::learn::{
    InitialStates, IterationRecord, LearnResult, LearnSettings, Learner, StopReason,
};
use crate::scenario::Scenario;
use crate::trajectory::Trajectory;
use std::time::Instant;

/// At most this many demonstrations get a fit equilibrium (the fit figure draws them).
pub const FIT_DEMOS: usize = 4;

/// What learning produced.
pub struct Learned {
    /// The settings used.
    pub settings: LearnSettings,
    /// The demonstrations learned from.
    pub demos: Vec<Demo>,
    /// Learned parameters, history and stop reason.
    pub result: LearnResult,
    /// Equilibria at the learned parameters from the first [`FIT_DEMOS`] demonstrations'
    /// initial states.
    pub fits: Vec<Fit>,
    /// The initial guess's equilibrium from the first demonstration's start (empty if it
    /// did not converge: learning moved away from it anyway).
    pub initial: Vec<Trajectory>,
    /// The learn.json record (`files` empty: the writer fills it).
    pub record: LearnRecord,
}

impl Learned {
    /// The forward solve failed or did not converge at the last iteration.
    pub fn forward_failed(&self) -> bool {
        self.result.stop == StopReason::SolverFailure || !self.last().forward_status.is_converged()
    }

    /// The backward solve did not converge at the last iteration.
    pub fn backward_failed(&self) -> bool {
        !self.last().backward_status.is_converged()
    }

    /// Rejected evaluations (failed steps taken back).
    pub fn rejected(&self) -> usize {
        self.record.status.rejected_iterations
    }

    /// Iterations whose backward solve did not converge.
    pub fn backward_misses(&self) -> usize {
        self.record.status.backward_not_converged_iterations
    }

    /// The status of the first fit solve that did not converge.
    pub fn fit_failure(&self) -> Option<Status> {
        self.fits
            .iter()
            .map(|f| f.status)
            .find(|s| !s.is_converged())
    }

    /// Every solve converged at the end.
    pub fn converged(&self) -> bool {
        !self.forward_failed() && !self.backward_failed() && self.fit_failure().is_none()
    }

    /// What the demonstrations were, in words (for summaries and learned.toml's header).
    pub fn demo_text(&self) -> String {
        let n = self.demos.len();
        let src = &self.record.demos;
        match (&src.file, &src.generated) {
            (_, Some(g)) => format!(
                "{n} demonstration(s) generated from the true parameters (noise {}, seed {}, \
                 perturbation {})",
                g.noise, g.seed, g.perturbation
            ),
            (Some(f), None) => format!("{n} demonstration(s) in {f}"),
            (None, None) => format!("{n} demonstration(s)"),
        }
    }

    /// learned.toml: scenario `sc`'s own text with every robot's learned values written in
    /// as its true values, under a header that says where they came from.
    pub fn learned_toml(&self, sc: &Scenario) -> String {
        let mut header = format!(
            "# Learned by d3g from {}.\n\
             #\n\
             # This is the scenario {} with every robot's learned values written in as its\n\
             # own true values: learned dynamics parameters in robots[i].dynamics, learned term\n\
             # fields in the robot's own [[robots.objective]] entry for that term (which replaces\n\
             # the global [[objective]] entry for this robot). Solve it with `d3g solve FILE`.\n#\n",
            self.demo_text().replacen(" (", "\n# (", 1),
            self.record.origin
        );
        header.push_str("# robot  parameter                     init         learned\n");
        for p in &self.record.parameters {
            header.push_str(&format!(
                "# {:>5}  {:<24}  {:>12}  {:>14}\n",
                p.robot,
                p.name,
                fmt_value(p.init),
                fmt_value(p.learned)
            ));
        }
        header.push('\n');
        crate::scenario::rewrite(sc, &self.result.params, &header)
    }

    /// The last record of the history (at the learned parameters).
    pub fn last(&self) -> &IterationRecord {
        self.result
            .history
            .last()
            .expect("a learning result has at least one record")
    }
}

/// Learns scenario `sc`'s parameters from `demos`, starting from its `init` values, with
/// the first forward solves warm-started from the demonstrations themselves (noisy, λ = 0:
/// near the equilibrium when the initial guess is, and never worse than a cold start).
/// `origin` and `source` only go into the record. The observer sees every iteration's
/// record and may return `false` to stop.
pub fn learn(
    sc: &Scenario,
    origin: &str,
    demos: Vec<Demo>,
    source: DemoSource,
    settings: &LearnSettings,
    observer: &mut dyn FnMut(&IterationRecord) -> bool,
) -> Result<Learned, PipelineError> {
    let game = &sc.game;
    let demos = as_learned(game, settings, demos);
    let mut learner =
        Learner::new(game, demos.clone(), settings.clone()).map_err(PipelineError::Setup)?;
    let layout = game.layout();
    let warm: Vec<_> = demos.iter().map(|d| Some(d.warm_start(&layout))).collect();
    let t0 = Instant::now();
    let (result, rejected, initial_states) = if runs_as_agents(settings) {
        // Every robot its own learner (the same agents a robot process runs).
        crate::learn::agent::learn_in_process(game, &demos, &sc.init, &warm, settings, observer)
            .map(|lead| (lead.result, lead.rejected, lead.team_initial_states))
    } else {
        for (d, w) in warm.into_iter().enumerate() {
            learner.warm_start(d, w.expect("set above"));
        }
        learner
            .run(&sc.init, observer)
            .map(|r| (r, learner.rejected(), learner.initial_states().to_vec()))
    }
    .map_err(PipelineError::Learning)?;

    let seconds = t0.elapsed().as_secs_f64();
    let failed_demos = learner
        .demo_failures()
        .iter()
        .map(|f| DemoFailureRecord {
            demo: f.demo,
            evaluations: f.evaluations,
            first_evaluation: f.first_evaluation,
            reason: f.reason.clone(),
        })
        .collect();
    let outcome = LoopOutcome {
        result,
        rejected,
        failed_demos,
        seconds,
        initial_states,
    };
    finish(sc, origin, demos, source, settings, outcome)
}

/// What a learning loop gave: in this process ([`learn`]) or from robot processes (the
/// CLI's `--transport zenoh` gathers it from every robot's files).
pub struct LoopOutcome {
    /// Learned parameters, history and stop reason.
    pub result: LearnResult,
    /// Evaluations rejected (failed steps taken back).
    pub rejected: usize,
    /// Demonstrations whose solves failed.
    pub failed_demos: Vec<DemoFailureRecord>,
    /// Seconds of the learning loop.
    pub seconds: f64,
    /// The learned initial states `[d][i]` (`learning.unknown_x0`; empty if none).
    pub initial_states: Vec<Vec<Vec<f64>>>,
}

/// The rest of the learning stage after the loop: the fit equilibria at the learned
/// parameters (solved in this process with `settings.forward`), the initial guess's
/// equilibrium and the learn.json record.
pub fn finish(
    sc: &Scenario,
    origin: &str,
    demos: Vec<Demo>,
    source: DemoSource,
    settings: &LearnSettings,
    outcome: LoopOutcome,
) -> Result<Learned, PipelineError> {
    let LoopOutcome {
        result,
        rejected,
        failed_demos,
        seconds,
        initial_states,
    } = outcome;
    let game = &sc.game;
    if result.history.is_empty() {
        return Err(PipelineError::NoIterations);
    }
    // The fit equilibria start from the learned initial states.
    let guesses = demos.clone();
    let mut demos = demos;
    for (demo, x0s) in demos.iter_mut().zip(&initial_states) {
        for (tr, x0) in demo.robots.iter_mut().zip(x0s) {
            if let Some(first) = tr.states.first_mut() {
                first.clone_from(x0);
            }
        }
    }
    let t1 = Instant::now();
    let fits = fit_solutions(game, &demos, &result.params, FIT_DEMOS, &settings.forward)
        .map_err(PipelineError::Fit)?;
    let initial = fit_solutions(game, &demos, &sc.init, 1, &settings.forward)
        .ok()
        .and_then(|mut f| f.pop())
        .filter(|f| f.status.is_converged())
        .map(|f| f.motion)
        .unwrap_or_default();
    let fit_seconds = t1.elapsed().as_secs_f64();
    let mut record = record(
        sc,
        origin,
        source,
        demos.len(),
        settings,
        &result,
        &fits,
        [seconds, fit_seconds],
        (rejected, failed_demos),
    );
    record.initial_states = initial_state_records(game, settings, &guesses, &initial_states);
    Ok(Learned {
        settings: settings.clone(),
        demos,
        result,
        fits,
        initial,
        record,
    })
}

/// The demonstrations as the learner sees them: masked by `settings.observe`, the
/// learned initial-state components at their first guesses (what the records and
/// figures show).
pub fn as_learned(
    game: &crate::game::Game,
    settings: &LearnSettings,
    demos: Vec<Demo>,
) -> Vec<Demo> {
    let mut demos = demos;
    settings.observe.mask(game, &mut demos);
    if let Ok(initial) = InitialStates::resolve(game, &settings.unknown_x0, demos.len()) {
        initial.guess(game, &mut demos);
    }
    demos
}

/// The learn.json records of the learned initial states: per demonstration and robot,
/// the learned components' names, first guesses and learned values.
fn initial_state_records(
    game: &crate::game::Game,
    settings: &LearnSettings,
    guesses: &[Demo],
    learned: &[Vec<Vec<f64>>],
) -> Vec<InitialStateRecord> {
    let Ok(initial) = InitialStates::resolve(game, &settings.unknown_x0, guesses.len()) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (d, (demo, x0s)) in guesses.iter().zip(learned).enumerate() {
        for (i, (tr, x0)) in demo.robots.iter().zip(x0s).enumerate() {
            let comps = &initial.components[i];
            if comps.is_empty() {
                continue;
            }
            let names = game.robots[i].model.state_names();
            out.push(InitialStateRecord {
                demo: d,
                robot: i,
                names: comps.iter().map(|&k| names[k].to_string()).collect(),
                guess: comps.iter().map(|&k| tr.states[0][k]).collect(),
                learned: comps.iter().map(|&k| x0[k]).collect(),
            });
        }
    }
    out
}

/// Whether learning runs as one learner agent per robot: when both the forward and the
/// backward solver are distributed (else the centralized learner drives them; the two
/// agree bit for bit, see `tests/agents.rs`).
pub fn runs_as_agents(settings: &LearnSettings) -> bool {
    settings.forward.solver.is_distributed() && settings.backward.solver.is_distributed()
}

/// The learn.json record of a learning run; `seconds` = [learning loop, fit solves].
#[allow(clippy::too_many_arguments)]
fn record(
    sc: &Scenario,
    origin: &str,
    source: DemoSource,
    demo_count: usize,
    settings: &LearnSettings,
    res: &LearnResult,
    fits: &[Fit],
    [seconds, fit_seconds]: [f64; 2],
    (rejected, failed_demos): (usize, Vec<DemoFailureRecord>),
) -> LearnRecord {
    let h = &res.history;
    let (first, last) = (&h[0], &h[h.len() - 1]);
    let parameters = param_records(&sc.game, &sc.init, &res.params, h);
    let count = |bad: fn(&IterationRecord) -> bool| h.iter().filter(|r| bad(r)).count();
    LearnRecord {
        scenario: sc.name.clone(),
        origin: origin.to_string(),
        demos: source,
        demo_count,
        settings: SettingsRecord {
            grad: settings.mode.to_string(),
            optimizer: settings.optimizer.to_string(),
            lr: settings.lr,
            iters: settings.max_iters,
            backward: settings.backward.solver.name().to_string(),
            solver: settings.forward.solver.name().to_string(),
            loss_tol: settings.loss_tol,
            param_tol: settings.param_tol,
            loss_stall: settings.loss_stall,
            step_rule: settings.step_rule.to_string(),
            forward_max_iters: settings.forward.max_iters(),
            backward_max_rounds: settings.backward.max_rounds,
        },
        stop: stop_name(res.stop),
        iterations: h.len() - 1,
        loss: LossRecord {
            initial: first.total,
            last: last.total,
            drop: first.total / last.total,
            initial_per_robot: first.losses.clone(),
            final_per_robot: last.losses.clone(),
        },
        max_relative_error: parameters
            .iter()
            .map(|p| p.relative_error)
            .fold(0.0_f64, f64::max),
        parameters,
        timing: TimingRecord {
            seconds,
            forward_seconds: h.iter().map(|r| r.forward_seconds).sum(),
            backward_seconds: h.iter().map(|r| r.backward_seconds).sum(),
            per_iteration_ms: 1e3 * seconds / h.len() as f64,
            fit_seconds,
        },
        messages: h.iter().map(|r| r.messages).sum(),
        bytes: h.iter().map(|r| r.bytes).sum(),
        status: StatusRecord {
            forward: last.forward_status.name().to_string(),
            backward: last.backward_status.name().to_string(),
            forward_not_converged_iterations: count(|r| !r.forward_status.is_converged()),
            backward_not_converged_iterations: count(|r| !r.backward_status.is_converged()),
            rejected_iterations: rejected,
            rejected_by: RejectedBy::count(&res.rejections),
            failed_demos,
            fit: fits.iter().map(|f| f.status.name().to_string()).collect(),
        },
        files: Vec::new(),
        initial_states: Vec::new(),
    }
}
