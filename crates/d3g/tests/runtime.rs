//! The per-robot runtime: distributed solvers as agents over the in-process transport.

mod common;

use d3g::forward::{solve, ForwardSettings, SolverKind, Status};
use d3g::runtime::Execution;

#[test]
fn best_response_on_threads_equals_sequential_and_counts_messages() {
    let game = common::unicycle_game(15);
    let seq = solve(
        &game,
        &ForwardSettings::for_solver(SolverKind::BestResponse),
        None,
    )
    .unwrap();
    let par_settings = ForwardSettings {
        execution: Execution::Threads(2),
        ..ForwardSettings::for_solver(SolverKind::BestResponse)
    };
    let par = solve(&game, &par_settings, None).unwrap();
    assert_eq!(seq.status, Status::Converged);
    assert_eq!(
        seq.z, par.z,
        "synchronous rounds make threads bit-identical to sequential"
    );
    assert_eq!(seq.traffic, par.traffic);
    // Complete graph on 3 robots (diameter 1): 6 state messages per round plus the initial
    // exchange, and max-consensus rounds of 6 messages each (residual, collision check).
    let rounds = seq.iterations as u64;
    assert_eq!(
        seq.traffic.messages - seq.traffic.consensus_messages,
        6 * (rounds + 1)
    );
    assert_eq!(seq.traffic.consensus_messages % 6, 0);
    assert!(seq.traffic.consensus_messages >= 6 * (rounds + 1));
    let newton = solve(&game, &ForwardSettings::default(), None).unwrap();
    assert_eq!(
        newton.status,
        Status::Converged,
        "newton: {} res {:.2e}",
        newton.status,
        newton.residual
    );
    let diff = seq
        .z
        .iter()
        .flatten()
        .zip(newton.z.iter().flatten())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(diff < 1e-6, "best-response vs newton: {diff:.2e}");
}

#[test]
fn block_jacobi_on_threads_equals_sequential() {
    use d3g::backward::{self, BackwardKind, BackwardSettings, BackwardWorkspace, Side};
    use d3g::kkt::{Kkt, Order};
    let game = common::lq_game(4, 10);
    let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
    let layout = game.layout();
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    let g: Vec<Vec<f64>> = (0..4)
        .map(|i| (0..layout.size(i)).map(|k| (k % 3) as f64).collect())
        .collect();
    let run = |execution| {
        let s = BackwardSettings {
            execution,
            ..BackwardSettings::for_solver(BackwardKind::BlockJacobi)
        };
        backward::solve(
            &game,
            &kkt,
            Side::Transposed,
            g.clone(),
            1,
            &s,
            &mut BackwardWorkspace::default(),
        )
        .unwrap()
    };
    let (xs, rs) = run(Execution::Sequential);
    let (xp, rp) = run(Execution::Threads(2));
    assert_eq!(rs.status, Status::Converged);
    assert_eq!(xs, xp);
    assert_eq!(rs.traffic, rp.traffic);
    // Path graph of 4: 6 directed edges, one block message per edge per round.
    assert!(rs.traffic.messages >= 6 * rs.rounds as u64);
}
