//! The distributed solvers as per-robot agents: each agent reads only its own robot's
//! parameters. Checked by giving every agent a copy of the game in which every other
//! robot's parameters are NaN (what it cannot know); the result must be bit-identical to
//! the ordinary run.

mod common;

use d3g::forward::{solve, ForwardSettings, SolverKind, Sweep};
use d3g::game::Game;
use d3g::runtime::{first_error, run_in_process, Execution};

/// Robot i's view: its own parameters, NaN for everyone else's.
fn poisoned_for(game: &Game, i: usize) -> Game {
    let mut g = game.clone();
    for (j, r) in g.robots.iter_mut().enumerate() {
        if j != i {
            r.params.iter_mut().for_each(|p| p.value = f64::NAN);
        }
    }
    g
}

fn bits(z: &[Vec<f64>]) -> Vec<u64> {
    z.iter().flatten().map(|v| v.to_bits()).collect()
}

/// Solves with agents that see poisoned copies and compares with the ordinary solve.
fn check_own_memory_only(game: &Game, settings: &ForwardSettings) {
    let reference = solve(game, settings, None).unwrap();
    assert!(
        reference.status.is_converged(),
        "{}: {}",
        settings.solver,
        reference.status
    );
    let layout = game.layout();
    let start = d3g::forward::cold_start(game);
    let views: Vec<Game> = (0..game.robots.len())
        .map(|i| poisoned_for(game, i))
        .collect();
    let run = run_in_process(&game.graph, Execution::Threads(2), |i, ep| {
        settings
            .active()
            .agent(&views[i], &layout, start[i].clone(), ep)
            .expect("a distributed solver")
    });
    assert!(first_error(&run.results).is_none());
    let z: Vec<Vec<f64>> = run.results.into_iter().map(|r| r.unwrap().z).collect();
    assert_eq!(
        bits(&z),
        bits(&reference.z),
        "{}: an agent read another robot's parameters",
        settings.solver
    );
}

#[test]
fn best_response_agents_read_only_their_own_parameters() {
    let game = common::unicycle_game(15);
    check_own_memory_only(
        &game,
        &ForwardSettings::for_solver(SolverKind::BestResponse),
    );
    let colored = ForwardSettings::for_solver(SolverKind::BestResponse).with_sweep(Sweep::Colored);
    check_own_memory_only(&common::lq_game(5, 10), &colored);
}

#[test]
fn gradient_play_agents_read_only_their_own_parameters() {
    let game = common::lq_game(4, 10);
    check_own_memory_only(
        &game,
        &ForwardSettings::for_solver(SolverKind::GradientPlay),
    );
}

/// The learner as one agent per robot (own θ_i, own demo rows, own optimizer, stop rules
/// by consensus) against the centralized learner over the same distributed solvers: the
/// same parameters and losses, bit for bit, at every iteration.
fn learner_agents_equal_the_central_learner(
    mode: d3g::learn::GradientMode,
    optimizer: d3g::learn::OptimizerKind,
    backward: d3g::backward::BackwardKind,
) {
    agents_match_central(mode, optimizer, backward, 0.05);
}

/// [`learner_agents_equal_the_central_learner`] with learning rate `lr`; returns the
/// central learner's rejected steps (the agents' are the same, checked).
fn agents_match_central(
    mode: d3g::learn::GradientMode,
    optimizer: d3g::learn::OptimizerKind,
    backward: d3g::backward::BackwardKind,
    lr: f64,
) -> Vec<d3g::learn::Rejection> {
    use d3g::backward::BackwardSettings;
    use d3g::demo::{generate, DemoSpec};
    use d3g::learn::{agent::learn_in_process, LearnSettings, Learner};
    let truth = common::lq_game(3, 12);
    let spec = DemoSpec {
        count: 2,
        perturbation: 0.2,
        noise: 0.01,
        seed: 5,
    };
    let demos = generate(&truth, &spec, &ForwardSettings::default()).unwrap();
    let init: Vec<Vec<f64>> = truth
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| if p.learnable { 1.4 * p.value } else { p.value })
                .collect()
        })
        .collect();
    let s = LearnSettings {
        forward: ForwardSettings::for_solver(SolverKind::BestResponse),
        backward: BackwardSettings::for_solver(backward),
        mode,
        optimizer,
        lr,
        max_iters: 6,
        ..Default::default()
    };
    let mut central = Learner::new(&truth, demos.clone(), s.clone()).unwrap();
    let want = central.run(&init, &mut |_| true).unwrap();
    let mut seen = 0;
    let got = learn_in_process(&truth, &demos, &init, &[], &s, &mut |_| {
        seen += 1;
        true
    })
    .unwrap()
    .result;
    assert_eq!(seen, got.history.len(), "the observer sees every record");
    assert_eq!(want.stop, got.stop);
    assert_eq!(want.history.len(), got.history.len());
    for (a, b) in want.history.iter().zip(&got.history) {
        assert_eq!(a.total.to_bits(), b.total.to_bits(), "iteration {}", a.iter);
        assert_eq!(bits(&a.params), bits(&b.params), "iteration {}", a.iter);
        assert_eq!(a.forward_iterations, b.forward_iterations);
    }
    assert_eq!(bits(&want.params), bits(&got.params));
    assert_eq!(want.rejections, got.rejections);
    want.rejections
}

#[test]
fn learner_agents_equal_the_central_learner_through_refused_steps() {
    // gd with a step too long for this game: the safe rule refuses loss increases and
    // halves (its remembered scale included); every robot decides alike.
    let refused = agents_match_central(
        d3g::learn::GradientMode::Full,
        d3g::learn::OptimizerKind::Gd,
        d3g::backward::BackwardKind::BlockJacobi,
        LR_TOO_LONG,
    );
    assert!(!refused.is_empty(), "no step was refused");
}

/// A gd learning rate at which the safe rule refuses steps of the game above.
const LR_TOO_LONG: f64 = 0.5;

#[test]
fn learner_agents_equal_the_central_learner_local_gauss_newton() {
    learner_agents_equal_the_central_learner(
        d3g::learn::GradientMode::Local,
        d3g::learn::OptimizerKind::GaussNewton,
        d3g::backward::BackwardKind::BlockJacobi,
    );
}

#[test]
fn learner_agents_equal_the_central_learner_full_adam() {
    learner_agents_equal_the_central_learner(
        d3g::learn::GradientMode::Full,
        d3g::learn::OptimizerKind::Adam,
        d3g::backward::BackwardKind::BlockJacobi,
    );
}
