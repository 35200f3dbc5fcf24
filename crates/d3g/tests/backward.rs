//! The distributed backward solvers as per-robot agents: threads against sequential, a
//! robot's agent against a KKT system in which everyone else's rows are poisoned, the
//! singular flag reaching every robot, and the traffic counted from the messages.

mod common;

use d3g::backward::{
    self, BackwardKind, BackwardReport, BackwardSettings, BackwardWorkspace, RobotBackward,
    RobotWorkspace, Side,
};
use d3g::forward::{self, ForwardSettings, Status};
use d3g::kkt::{Kkt, Order, RobotKkt};
use d3g::runtime::{run_in_process, Execution, TeamRun};
use d3g::Game;

const DISTRIBUTED: [BackwardKind; 3] = [
    BackwardKind::BlockJacobi,
    BackwardKind::NetworkFlow,
    BackwardKind::NetworkFlowPlain,
];

const SIDES: [Side; 2] = [Side::Forward, Side::Transposed];

/// The KKT blocks at the game's equilibrium, and right-hand sides for both sides (`c`
/// columns for `A`, one for `Aᵀ`).
struct Case {
    game: Game,
    kkt: Kkt,
    rhs: Vec<Vec<f64>>,
    g: Vec<Vec<f64>>,
    c: usize,
}

impl Case {
    fn new(game: Game) -> Self {
        let sol = forward::solve(&game, &ForwardSettings::default().with_tol(1e-12), None).unwrap();
        assert_eq!(sol.status, Status::Converged);
        let layout = game.layout();
        let mut kkt = Kkt::default();
        kkt.evaluate(&game, &layout, &sol.z, Order::Full);
        let c = 2;
        let m = game.robots.len();
        let rhs = (0..m)
            .map(|i| {
                (0..layout.size(i) * c)
                    .map(|k| ((k * 7 + i) % 5) as f64 - 2.0)
                    .collect()
            })
            .collect();
        let g = (0..m)
            .map(|i| {
                (0..layout.size(i))
                    .map(|k| ((k * 3 + i) % 4) as f64 - 1.5)
                    .collect()
            })
            .collect();
        Case {
            game,
            kkt,
            rhs,
            g,
            c,
        }
    }

    fn rhs(&self, side: Side) -> (Vec<Vec<f64>>, usize) {
        match side {
            Side::Forward => (self.rhs.clone(), self.c),
            Side::Transposed => (self.g.clone(), 1),
        }
    }

    fn solve(&self, side: Side, s: &BackwardSettings) -> (Vec<Vec<f64>>, BackwardReport) {
        let (rhs, c) = self.rhs(side);
        backward::solve(
            &self.game,
            &self.kkt,
            side,
            rhs,
            c,
            s,
            &mut BackwardWorkspace::default(),
        )
        .unwrap()
    }

    /// Every robot's agent, robot i given `own(i)` as its KKT rows.
    fn agents<'a>(
        &'a self,
        side: Side,
        s: &BackwardSettings,
        own: impl Fn(usize) -> &'a RobotKkt + Sync,
    ) -> TeamRun<Result<RobotBackward, d3g::runtime::NetError>> {
        let (rhs, c) = self.rhs(side);
        let layout = self.game.layout();
        run_in_process(&self.game.graph, s.execution, |i, ep| {
            let mut ws = RobotWorkspace::default();
            backward::agent(s, side, own(i), rhs[i].clone(), c, &layout, &mut ws, ep)
        })
    }
}

/// A path of three robots of different sizes: double integrators around a planar
/// quadrotor (6 states instead of 4), so that the blocks robots send are not square.
fn mixed_game() -> Game {
    use d3g::cost::{Control, Formation, Goal};
    use std::sync::Arc;
    let mut game = common::lq_game(3, 2);
    let mut r = d3g::Robot::new(
        d3g::model::builtin("planar_quadrotor").unwrap(),
        vec![0.8, 0.1, 0.0, 0.0, 0.0, 0.0],
        [0.8, 3.0],
    );
    r.slot = [0.8, 0.0];
    r.add_term(Arc::new(Goal), 1.0, Some(5.0));
    r.add_term(Arc::new(Control::default()), 0.1, None);
    r.add_term(Arc::new(Formation), 0.5, None);
    game.robots[1] = r;
    game
}

#[test]
fn blocks_between_robots_of_different_sizes() {
    let case = Case::new(mixed_game());
    let layout = case.game.layout();
    assert_ne!(layout.size(0), layout.size(1));
    let direct = BackwardSettings::for_solver(BackwardKind::Direct);
    for side in SIDES {
        let (reference, _) = case.solve(side, &direct);
        let scale = reference
            .iter()
            .flatten()
            .fold(1.0f64, |m, v| m.max(v.abs()));
        for kind in [BackwardKind::BlockJacobi, BackwardKind::NetworkFlow] {
            let s = BackwardSettings {
                tol: 1e-11,
                max_rounds: 400_000,
                ..BackwardSettings::for_solver(kind)
            };
            let (x, r) = case.solve(side, &s);
            assert_eq!(r.status, Status::Converged, "{kind} {side:?}: {r:?}");
            let err = x
                .iter()
                .flatten()
                .zip(reference.iter().flatten())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
                / scale;
            assert!(err <= 1e-8, "{kind} {side:?}: {err:.2e} from direct");
        }
    }
}

/// Settings that run long enough to exercise checks and consensus, short enough for a test.
fn settings(kind: BackwardKind) -> BackwardSettings {
    BackwardSettings {
        max_rounds: if kind == BackwardKind::BlockJacobi {
            200
        } else {
            300
        },
        check_every: 7,
        ..BackwardSettings::for_solver(kind)
    }
}

fn bits(x: &[Vec<f64>]) -> Vec<Vec<u64>> {
    x.iter()
        .map(|xi| xi.iter().map(|v| v.to_bits()).collect())
        .collect()
}

fn same_report(a: &BackwardReport, b: &BackwardReport) -> bool {
    (a.status, a.rounds, a.residual.to_bits(), &a.traffic)
        == (b.status, b.rounds, b.residual.to_bits(), &b.traffic)
        && a.contraction.map(f64::to_bits) == b.contraction.map(f64::to_bits)
        && a.delta.map(f64::to_bits) == b.delta.map(f64::to_bits)
}

#[test]
fn agents_on_three_threads_equal_sequential_bit_for_bit() {
    // Path of 4 (diameter 3): consensus takes 3 rounds, robots have 1 or 2 neighbours.
    let case = Case::new(common::lq_game(4, 6));
    for kind in DISTRIBUTED {
        for side in SIDES {
            for eps_y in [None, Some(1e-6)] {
                if eps_y.is_some() && kind == BackwardKind::BlockJacobi {
                    continue;
                }
                let s = BackwardSettings {
                    eps_y,
                    ..settings(kind)
                };
                let (xs, rs) = case.solve(side, &s);
                let par = BackwardSettings {
                    execution: Execution::Threads(3),
                    ..s.clone()
                };
                let (xp, rp) = case.solve(side, &par);
                assert!(rs.rounds > 0, "{kind} {side:?}");
                assert_eq!(bits(&xs), bits(&xp), "{kind} {side:?} {eps_y:?}");
                assert!(same_report(&rs, &rp), "{kind} {side:?}: {rs:?} vs {rp:?}");
            }
        }
    }
}

#[test]
fn a_robots_agent_reads_only_its_own_rows() {
    for game in [common::lq_game(3, 5), mixed_game()] {
        reads_only_its_own_rows(&Case::new(game));
    }
}

fn reads_only_its_own_rows(case: &Case) {
    // Robot i's copy of the KKT system: its own rows, everyone else's values NaN.
    let poisoned: Vec<Kkt> = (0..case.kkt.robots.len())
        .map(|i| {
            let mut kkt = Kkt::default();
            kkt.robots = case
                .kkt
                .robots
                .iter()
                .enumerate()
                .map(|(j, rk)| {
                    let mut rk = rk.clone();
                    if j != i {
                        rk.residual.iter_mut().for_each(|v| *v = f64::NAN);
                        rk.cost = f64::NAN;
                        rk.c.iter_mut().for_each(|v| *v = f64::NAN);
                        rk.a_own.vals.iter_mut().for_each(|v| *v = f64::NAN);
                        for t in &mut rk.a_nbr {
                            t.vals.iter_mut().for_each(|v| *v = f64::NAN);
                        }
                    }
                    rk
                })
                .collect();
            kkt
        })
        .collect();
    for kind in DISTRIBUTED {
        for side in SIDES {
            let s = settings(kind);
            let (x, report) = case.solve(side, &s);
            let run = case.agents(side, &s, |i| &poisoned[i].robots[i]);
            assert_eq!(run.total_traffic(), report.traffic, "{kind} {side:?}");
            for (i, r) in run.results.into_iter().enumerate() {
                let r = r.unwrap();
                assert_eq!(
                    r.x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    x[i].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "{kind} {side:?}: robot {i}"
                );
                assert_eq!(
                    (r.status, r.rounds, r.residual.to_bits()),
                    (report.status, report.rounds, report.residual.to_bits()),
                    "{kind} {side:?}: robot {i}"
                );
                assert!(r.residual.is_finite());
            }
        }
    }
}

#[test]
fn a_singular_block_anywhere_stops_every_robot() {
    let case = Case::new(common::lq_game(4, 4));
    // NaN values: robot 2's A_22 cannot be factored (the team stops before iterating);
    // zeros: it factors but cannot be solved with (block-jacobi stops in round 1).
    for (value, bj_rounds) in [(f64::NAN, 0), (0.0, 1)] {
        let mut broken = case.kkt.robots[2].clone();
        broken.a_own.vals.iter_mut().for_each(|v| *v = value);
        for kind in [BackwardKind::BlockJacobi, BackwardKind::NetworkFlow] {
            for side in SIDES {
                let s = settings(kind);
                let run = case.agents(
                    side,
                    &s,
                    |i| {
                        if i == 2 {
                            &broken
                        } else {
                            &case.kkt.robots[i]
                        }
                    },
                );
                let rounds = if kind == BackwardKind::BlockJacobi {
                    bj_rounds
                } else {
                    0
                };
                for (i, r) in run.results.into_iter().enumerate() {
                    let r = r.unwrap();
                    assert_eq!(r.status, Status::Singular, "{kind} {side:?} robot {i}");
                    assert_eq!(r.rounds, rounds, "{kind} {side:?} robot {i}");
                    if rounds == 0 {
                        assert!(r.x.iter().all(|v| *v == 0.0));
                        assert!(r.delta.is_none() && r.contraction.is_none());
                    }
                }
            }
        }
    }
}

#[test]
fn traffic_is_what_the_agents_sent() {
    // Path of 4: 6 directed edges, diameter 3 (a consensus is 3 rounds of 6 messages).
    let case = Case::new(common::lq_game(4, 6));
    let layout = case.game.layout();
    let sizes: Vec<u64> = (0..4).map(|i| layout.size(i) as u64).collect();
    // Entries of the off-diagonal KKT blocks, summed over directed edges.
    let entries: u64 = case
        .kkt
        .robots
        .iter()
        .flat_map(|rk| rk.a_nbr.iter().map(|t| t.len() as u64))
        .sum();
    let degree = [1u64, 2, 2, 1];
    for side in SIDES {
        let s = BackwardSettings::for_solver(BackwardKind::BlockJacobi);
        let (_, r) = case.solve(side, &s);
        assert_eq!(r.status, Status::Converged);
        let t = &r.traffic;
        let rounds = r.rounds as u64;
        let (setup, setup_bytes) = match side {
            Side::Forward => (0, 0),
            Side::Transposed => (6, 16 * entries),
        };
        let c = if side == Side::Forward { 2 } else { 1 };
        // Every round: X_i to each neighbour, with the running maxima (flag, update,
        // residual: 3 numbers) of the checks still travelling — the first round and every
        // check_every-th; a check is decided once its maxima have made D = 3 hops, so the
        // team runs D rounds past the decided one, goes back to it and shares its blocks
        // once more; then one consensus (2 values) for the final residual.
        let diameter = 3u64;
        let ce = s.check_every as u64;
        assert!(rounds > 1, "{rounds}");
        assert!(
            rounds == 1 || rounds.is_multiple_of(ce),
            "decided at a check: {rounds}"
        );
        let ran = rounds + diameter;
        let is_check = |k: u64| k == 1 || k.is_multiple_of(ce);
        // Checks open while round k's message is sent: pushed before k, not yet decided.
        let open = |k: u64| (1..k).filter(|&c| is_check(c) && c + diameter >= k).count() as u64;
        assert_eq!(
            t.messages - t.consensus_messages,
            setup + 6 * (ran + 1),
            "{side:?}"
        );
        assert_eq!(t.consensus_messages, 18, "{side:?}");
        let iterate: u64 = (0..4).map(|i| degree[i] * 8 * sizes[i] * c).sum();
        let riding: u64 = (1..=ran).map(|k| 6 * 8 * 3 * open(k)).sum();
        assert_eq!(
            t.bytes,
            setup_bytes + iterate * (ran + 1) + riding + 18 * 8 * 2,
            "{side:?}"
        );
        assert_eq!(t.rounds, u64::from(setup > 0) + ran + 1 + 3, "{side:?}");
    }
    // network-flow: Z_i every round, Y_i at every check and at the end (unless the last
    // round was a check).
    for side in SIDES {
        let s = BackwardSettings {
            max_rounds: 45,
            ..settings(BackwardKind::NetworkFlow)
        };
        let (_, r) = case.solve(side, &s);
        assert_eq!(r.status, Status::MaxIterations);
        let t = &r.traffic;
        let checks = 45 / 7;
        let setup = if side == Side::Forward { 1 } else { 2 };
        assert_eq!(
            t.messages - t.consensus_messages,
            6 * (setup + 45 + checks + 1),
            "{side:?}"
        );
        // Setup (flag, bound, degree), every check, the end.
        assert_eq!(t.consensus_messages, 18 * (1 + checks + 1), "{side:?}");
    }
}
