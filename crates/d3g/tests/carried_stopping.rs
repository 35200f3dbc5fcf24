//! best-response's stopping rule and failure flags carried on the states messages (the
//! Jacobi default) against a max-consensus after every round: the same unknowns bit for
//! bit, the same status and rounds, and fewer messages — on games where the robots meet
//! (collision barriers, so the damping of collided responses can happen), from cold and
//! from warm starts, with the round limit hit, and on a path whose diameter makes the
//! decisions late.

mod common;

use d3g::forward::{solve, ForwardSettings, Solution, SolverKind};
use d3g::game::Game;

fn solve_with(game: &Game, consensus: bool, max_iters: usize) -> Solution {
    let mut s = ForwardSettings::for_solver(SolverKind::BestResponse).with_max_iters(max_iters);
    s.best_response.consensus_every_round = consensus;
    solve(game, &s, None).expect("solve")
}

fn bits(z: &[Vec<f64>]) -> Vec<u64> {
    z.iter().flatten().map(|v| v.to_bits()).collect()
}

fn same(game: &Game, max_iters: usize, what: &str) -> (Solution, Solution) {
    let every = solve_with(game, true, max_iters);
    let carried = solve_with(game, false, max_iters);
    assert_eq!(carried.status, every.status, "{what}");
    assert_eq!(carried.iterations, every.iterations, "{what}");
    assert!(
        bits(&carried.z) == bits(&every.z),
        "{what}: unknowns differ"
    );
    assert!(
        carried.traffic.consensus_messages < every.traffic.consensus_messages,
        "{what}: {} vs {} consensus messages",
        carried.traffic.consensus_messages,
        every.traffic.consensus_messages
    );
    (every, carried)
}

fn builtin(name: &str) -> Game {
    d3g::scenario::builtin(name)
        .expect("built-in")
        .expect("parses")
        .game
}

#[test]
fn carried_stopping_rule_gives_the_consensus_result_bit_for_bit() {
    // A path of 4 (diameter 3) and a unicycle pair that meet.
    let (every, carried) = same(&common::lq_game(4, 10), 2000, "lq path");
    assert!(every.status.is_converged());
    assert!(carried.traffic.messages < every.traffic.messages);
    same(&common::unicycle_game(20), 2000, "unicycles");
    for name in ["lq-formation", "formation-gap", "swap", "unicycle-crossing"] {
        let (every, _) = same(&builtin(name), 2000, name);
        assert!(every.iterations > 0, "{name}");
    }
}

#[test]
fn carried_stopping_rule_at_the_round_limit() {
    for name in ["swap", "formation-gap"] {
        let (every, carried) = same(&builtin(name), 3, name);
        assert_eq!(every.iterations, 3, "{name}");
        assert_eq!(carried.status, every.status, "{name}");
    }
}

#[test]
fn the_team_solution_is_assembled_from_the_robots_own_rows_bit_for_bit() {
    // The robots report their own rows' ‖K_i‖∞ and cost at the returned point (their
    // decided round's evaluation); the team's residual and costs must be what evaluating
    // every robot's rows there gives — Jacobi carried, with a consensus after every round,
    // colored, at a round limit, and where collided responses get damped (unicycles).
    use d3g::forward::Sweep;
    use d3g::kkt::{Kkt, Order};
    let games = [
        ("lq path", common::lq_game(4, 10)),
        ("unicycles", common::unicycle_game(20)),
        ("formation-gap", builtin("formation-gap")),
        ("swap", builtin("swap")),
    ];
    for (name, game) in &games {
        let layout = game.layout();
        for (sweep, consensus) in [
            (Sweep::Jacobi, false),
            (Sweep::Jacobi, true),
            (Sweep::Colored, true),
        ] {
            for max_iters in [3, 2000] {
                let mut s =
                    ForwardSettings::for_solver(SolverKind::BestResponse).with_max_iters(max_iters);
                s.best_response.sweep = sweep;
                s.best_response.consensus_every_round = consensus;
                let sol = solve(game, &s, None).expect("solve");
                let what = format!("{name}, {sweep:?}, consensus {consensus}, {max_iters}");
                let mut kkt = Kkt::default();
                kkt.evaluate(game, &layout, &sol.z, Order::Residual);
                assert_eq!(
                    sol.residual.to_bits(),
                    kkt.residual_inf().to_bits(),
                    "{what}: residual {} vs {}",
                    sol.residual,
                    kkt.residual_inf()
                );
                let bits = |c: &[f64]| c.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&sol.costs), bits(&kkt.costs()), "{what}: costs");
            }
        }
    }
}
