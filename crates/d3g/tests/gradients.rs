//! Diff-KKT gradients against central finite differences of the forward solve, and the
//! distributed backward solvers against `direct`.

mod common;

use d3g::backward::{self, BackwardKind, BackwardSettings, BackwardWorkspace, Side};
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::{self, ForwardSettings, Status};
use d3g::kkt::{Kkt, Order};
use d3g::learn::{GradientMode, LearnSettings, Learner};
use d3g::Game;

fn all_learnable(mut g: Game) -> Game {
    for r in &mut g.robots {
        for p in &mut r.params {
            p.learnable = true;
        }
    }
    g
}

/// Forward solves to the rounding level (`tol` below what rounding leaves, so newton stops
/// where its steps no longer halve ||K||): finite differences of the loss need solutions
/// far more accurate than a learning run's 1e-9, and chord steps stop just below `tol`.
fn tight_forward() -> ForwardSettings {
    ForwardSettings::default().with_tol(1e-15)
}

fn demos(g: &Game) -> Vec<Demo> {
    generate(
        g,
        &DemoSpec {
            count: 2,
            perturbation: 0.1,
            noise: 0.05,
            seed: 7,
        },
        &tight_forward(),
    )
    .unwrap()
}

fn off_truth(g: &Game) -> Vec<Vec<f64>> {
    g.thetas()
        .iter()
        .map(|th| {
            th.iter()
                .enumerate()
                .map(|(k, v)| v * (1.0 + 0.1 * (k % 3) as f64))
                .collect()
        })
        .collect()
}

/// Compares the analytic gradient (every backward solver, both modes) with central FD of
/// the loss through the forward solve: relative error ≤ 1e-6 (abs floor 1e-9).
fn check_gradients(truth: &Game, solvers: &[BackwardKind]) {
    let truth = all_learnable(truth.clone());
    let d = demos(&truth);
    let theta = off_truth(&truth);
    let mut fd_learner = Learner::new(
        &truth,
        d.clone(),
        LearnSettings {
            forward: tight_forward(),
            ..Default::default()
        },
    )
    .unwrap();
    let mut fd_full = Vec::new();
    let mut fd_local = Vec::new();
    for (i, th) in theta.iter().enumerate() {
        let mut full = Vec::new();
        let mut local = Vec::new();
        for k in 0..th.len() {
            let h = 1e-5 * th[k].abs().max(1.0);
            let mut tp = theta.clone();
            tp[i][k] += h;
            let mut tm = theta.clone();
            tm[i][k] -= h;
            let (lp, sp) = fd_learner.loss(&tp).unwrap();
            let (lm, sm) = fd_learner.loss(&tm).unwrap();
            assert_eq!((sp, sm), (Status::Converged, Status::Converged));
            full.push((lp.iter().sum::<f64>() - lm.iter().sum::<f64>()) / (2.0 * h));
            local.push((lp[i] - lm[i]) / (2.0 * h));
        }
        fd_full.push(full);
        fd_local.push(local);
    }
    for &kind in solvers {
        for mode in [GradientMode::Full, GradientMode::Local] {
            let mut s = LearnSettings {
                mode,
                forward: tight_forward(),
                ..Default::default()
            };
            s.backward = BackwardSettings {
                tol: 1e-11,
                max_rounds: 4_000_000,
                ..BackwardSettings::for_solver(kind)
            };
            let mut l = Learner::new(&truth, d.clone(), s).unwrap();
            let e = l.evaluate(&theta).unwrap();
            assert_eq!(
                e.backward_status,
                Status::Converged,
                "{kind} {mode}: backward did not converge (residual {:.2e})",
                e.backward_residual
            );
            let fd = if mode == GradientMode::Full {
                &fd_full
            } else {
                &fd_local
            };
            for (i, r) in truth.robots.iter().enumerate() {
                for (k, p) in r.params.iter().enumerate() {
                    let (a, b) = (e.grads[i][k], fd[i][k]);
                    let err = (a - b).abs() / b.abs().max(1e-3);
                    assert!(err <= 1e-6, "{kind} {mode}: robot {i} {}: analytic {a:.10e} vs FD {b:.10e} (rel {err:.2e} > 1e-6)", p.name);
                }
            }
        }
    }
}

#[test]
fn lq_gradients_match_finite_differences() {
    check_gradients(
        &common::lq_game(3, 10),
        &[BackwardKind::Direct, BackwardKind::BlockJacobi],
    );
}

#[test]
fn nonlinear_gradients_including_dynamics_parameter_match_finite_differences() {
    let g = common::unicycle_game(10);
    // The scenario must exercise the barriers and the dynamics parameter.
    assert!(g.robots[0].param_index("dynamics.accel_gain").is_some());
    check_gradients(&g, &[BackwardKind::Direct, BackwardKind::BlockJacobi]);
}

#[test]
fn network_flow_gradients_match_finite_differences_on_a_small_game() {
    check_gradients(&common::lq_game(2, 3), &[BackwardKind::NetworkFlow]);
    // The nonlinear game (barriers, dynamics parameter) at a short horizon.
    check_gradients(&common::unicycle_game(3), &[BackwardKind::NetworkFlow]);
    // Unpreconditioned, the flow needs ~1e6 rounds even on this 2-robot, 1-step game.
    check_gradients(&common::small_lq(), &[BackwardKind::NetworkFlowPlain]);
}

/// Solves A Y = −C and Aᵀ w = g with every solver and compares with direct.
fn compare_with_direct(game: &Game, kinds: &[BackwardKind], tol: f64) {
    let game = all_learnable(game.clone());
    let sol = forward::solve(&game, &tight_forward(), None).unwrap();
    assert_eq!(sol.status, Status::Converged);
    let layout = game.layout();
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    let c = game.robots.iter().map(|r| r.params.len()).max().unwrap();
    // Sensitivities of each robot's first c parameters (block-diagonal C), and an adjoint rhs.
    let rhs: Vec<Vec<f64>> = kkt
        .robots
        .iter()
        .map(|rk| {
            let mut r: Vec<f64> = rk.c.iter().map(|v| -v).collect();
            r.resize(layout.size(0).max(rk.residual.len()) * c, 0.0);
            r.truncate(rk.residual.len() * c);
            r
        })
        .collect();
    let g: Vec<Vec<f64>> = (0..game.robots.len())
        .map(|i| {
            (0..layout.size(i))
                .map(|k| ((k * 7 + i) % 5) as f64 - 2.0)
                .collect()
        })
        .collect();
    let mut ws = BackwardWorkspace::default();
    let direct = BackwardSettings::for_solver(BackwardKind::Direct);
    let (y_ref, r) =
        backward::solve(&game, &kkt, Side::Forward, rhs.clone(), c, &direct, &mut ws).unwrap();
    assert_eq!(r.status, Status::Converged);
    let (w_ref, _) = backward::solve(
        &game,
        &kkt,
        Side::Transposed,
        g.clone(),
        1,
        &direct,
        &mut ws,
    )
    .unwrap();
    for &kind in kinds {
        let s = BackwardSettings {
            tol: 1e-11,
            max_rounds: 4_000_000,
            ..BackwardSettings::for_solver(kind)
        };
        for (side, b, cols, reference) in [
            (Side::Forward, &rhs, c, &y_ref),
            (Side::Transposed, &g, 1, &w_ref),
        ] {
            let (x, report) = backward::solve(
                &game,
                &kkt,
                side,
                b.clone(),
                cols,
                &s,
                &mut BackwardWorkspace::default(),
            )
            .unwrap();
            assert_eq!(
                report.status,
                Status::Converged,
                "{kind} {side:?}: {report:?}"
            );
            assert!(
                report.rounds > 0,
                "{kind}: an iterative solver reports its rounds"
            );
            let scale = reference
                .iter()
                .flatten()
                .fold(1.0f64, |m, v| m.max(v.abs()));
            let err = x
                .iter()
                .flatten()
                .zip(reference.iter().flatten())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
                / scale;
            assert!(err <= tol, "{kind} {side:?}: max relative difference to direct {err:.2e} > {tol:.0e} after {} rounds", report.rounds);
        }
    }
}

#[test]
fn distributed_backward_solvers_agree_with_direct_on_lq() {
    compare_with_direct(&common::lq_game(3, 10), &[BackwardKind::BlockJacobi], 1e-8);
    compare_with_direct(&common::lq_game(2, 4), &[BackwardKind::NetworkFlow], 1e-8);
    compare_with_direct(&common::small_lq(), &[BackwardKind::NetworkFlowPlain], 1e-8);
}

#[test]
fn distributed_backward_solvers_agree_with_direct_on_nonlinear() {
    compare_with_direct(
        &common::unicycle_game(10),
        &[BackwardKind::BlockJacobi],
        1e-8,
    );
    compare_with_direct(
        &common::unicycle_game(3),
        &[BackwardKind::NetworkFlow],
        1e-8,
    );
}

#[test]
fn a_run_that_hits_its_round_limit_says_so() {
    let game = common::lq_game(3, 10);
    let sol = forward::solve(&game, &tight_forward(), None).unwrap();
    let layout = game.layout();
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    let g: Vec<Vec<f64>> = (0..3).map(|i| vec![1.0; layout.size(i)]).collect();
    let s = BackwardSettings {
        max_rounds: 5,
        ..BackwardSettings::for_solver(BackwardKind::NetworkFlowPlain)
    };
    let (_, report) = backward::solve(
        &game,
        &kkt,
        Side::Transposed,
        g,
        1,
        &s,
        &mut BackwardWorkspace::default(),
    )
    .unwrap();
    assert_eq!(report.status, Status::MaxIterations);
    assert_eq!(report.rounds, 5);
    assert!(
        report.residual > 1e-6,
        "5 rounds cannot have solved it: residual {:.2e}",
        report.residual
    );
}
