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
    let par_settings =
        ForwardSettings::for_solver(SolverKind::BestResponse).with_execution(Execution::Threads(2));
    let par = solve(&game, &par_settings, None).unwrap();
    assert_eq!(seq.status, Status::Converged);
    assert_eq!(
        seq.z, par.z,
        "synchronous rounds make threads bit-identical to sequential"
    );
    assert_eq!(seq.traffic, par.traffic);
    // Complete graph on 3 robots (diameter 1): 6 state messages per round plus the initial
    // exchange and the one round computed past the decided one (the stopping rule rides
    // on the states messages); no consensus messages (no collided responses here).
    let rounds = seq.iterations as u64;
    assert_eq!(
        seq.traffic.messages - seq.traffic.consensus_messages,
        6 * (rounds + 2)
    );
    assert_eq!(seq.traffic.consensus_messages, 0);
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

#[test]
fn newton_on_threads_equals_sequential_bit_for_bit() {
    // newton's KKT evaluations split the robots over the threads.
    let game = common::unicycle_game(15);
    let seq = solve(&game, &ForwardSettings::default(), None).unwrap();
    assert_eq!(seq.status, Status::Converged);
    for threads in [2, 3, 5] {
        let s = ForwardSettings::default().with_execution(Execution::Threads(threads));
        let par = solve(&game, &s, None).unwrap();
        assert_eq!(seq.z, par.z, "{threads} threads");
        assert_eq!(
            (seq.iterations, seq.residual, &seq.costs),
            (par.iterations, par.residual, &par.costs)
        );
    }
}

#[test]
fn direct_backward_in_groups_of_columns_on_threads_equals_sequential_bit_for_bit() {
    // From 8 columns on, `direct` solves and checks two fixed groups of columns (on two
    // threads when it has them): the same numbers on any number of threads, and each
    // column the solution of its own system.
    use d3g::backward::{self, BackwardSettings, BackwardWorkspace, Side};
    use d3g::kkt::{Kkt, Order};
    let game = common::lq_game(3, 6);
    let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
    let layout = game.layout();
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    let c = 11;
    let rhs: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            (0..layout.size(i) * c)
                .map(|k| (((k + 7 * i) * 7919) % 1013) as f64 / 1013.0 - 0.5)
                .collect()
        })
        .collect();
    for side in [Side::Forward, Side::Transposed] {
        let run = |threads: usize, rhs: Vec<Vec<f64>>, c: usize| {
            let s = BackwardSettings {
                execution: Execution::with_threads(threads),
                ..BackwardSettings::default()
            };
            let mut ws = BackwardWorkspace::default();
            backward::solve(&game, &kkt, side, rhs, c, &s, &mut ws).unwrap()
        };
        let (seq, report) = run(1, rhs.clone(), c);
        assert_eq!(report.status, Status::Converged);
        assert!(report.residual <= 1e-12, "{side:?}: {}", report.residual);
        for threads in [2, 3] {
            let (par, par_report) = run(threads, rhs.clone(), c);
            assert_eq!(seq, par, "{side:?}, {threads} threads");
            assert_eq!(report.residual.to_bits(), par_report.residual.to_bits());
        }
        // Column by column (one right-hand side each, no groups): the same solutions to
        // 1e-9 relative.
        for col in [0, 5, 6, 10] {
            let one: Vec<Vec<f64>> = (0..3)
                .map(|i| {
                    let s = layout.size(i);
                    rhs[i][col * s..(col + 1) * s].to_vec()
                })
                .collect();
            let (x, _) = run(1, one, 1);
            for i in 0..3 {
                let s = layout.size(i);
                let grouped = &seq[i][col * s..(col + 1) * s];
                let scale = x[i].iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for (a, b) in grouped.iter().zip(&x[i]) {
                    assert!(
                        (a - b).abs() <= 1e-9 * scale,
                        "{side:?} column {col}: {a} vs {b}"
                    );
                }
            }
        }
    }
}

#[test]
fn backward_solve_refuses_check_every_zero_instead_of_dividing_by_it() {
    use d3g::backward::{self, BackwardKind, BackwardSettings, BackwardWorkspace, Side};
    use d3g::kkt::{Kkt, Order};
    let game = common::lq_game(3, 6);
    let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
    let layout = game.layout();
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    let g: Vec<Vec<f64>> = (0..3).map(|i| vec![1.0; layout.size(i)]).collect();
    for kind in [BackwardKind::BlockJacobi, BackwardKind::NetworkFlowPlain] {
        let s = BackwardSettings {
            check_every: 0,
            ..BackwardSettings::for_solver(kind)
        };
        let r = backward::solve(
            &game,
            &kkt,
            Side::Transposed,
            g.clone(),
            1,
            &s,
            &mut BackwardWorkspace::default(),
        );
        assert!(
            matches!(r, Err(d3g::error::GameError::Invalid(_))),
            "{kind}"
        );
    }
}

#[test]
fn newton_counts_the_traffic_of_its_best_response_warm_up() {
    // On formation-gap plain Newton stalls from the cold start, so newton runs its
    // best-response warm-up (from the same start) before polishing.
    let game = d3g::scenario::builtin("formation-gap")
        .expect("built-in")
        .expect("parses")
        .game;
    let s = ForwardSettings::for_solver(SolverKind::Newton);
    let newton = solve(&game, &s, None).unwrap();
    assert_eq!(newton.status, Status::Converged);
    let warm_up = ForwardSettings {
        best_response: s.newton.warm_up.clone(),
        ..ForwardSettings::for_solver(SolverKind::BestResponse)
    };
    let br = solve(&game, &warm_up, None).unwrap();
    assert!(br.traffic.messages > 0);
    assert_eq!(newton.traffic, br.traffic);
    // Where Newton converges directly, nothing is sent.
    let lq = solve(&common::lq_game(3, 6), &s, None).unwrap();
    assert_eq!(lq.traffic, Default::default());
}
