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
