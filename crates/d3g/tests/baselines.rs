//! The baselines against D3G on small games: `ikkt` recovers the true parameters from
//! noise-free demonstrations (exactly for weights, by Gauss–Newton for a dynamics
//! parameter), `gt-irl` (dense and sparse backward) and D3G learn the same parameters, and
//! the dense and sparse centralized gradients agree.

mod common;

use d3g::baselines::{
    central_gradient_solve, gt_irl, ikkt, CentralForward, CentralGradientSettings, GtIrl,
    GtIrlSettings, IkktMethod, IkktSettings,
};
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::{self, ForwardSettings, Status};
use d3g::learn::{GradientMode, LearnSettings, Learner, OptimizerKind};
use d3g::Game;
use std::time::Instant;

fn tight_forward() -> ForwardSettings {
    ForwardSettings::default().with_tol(1e-12)
}

/// Noise-free demonstrations from perturbed initial states, solved to ||K||∞ ≤ 1e-12.
fn demos(truth: &Game, count: usize, seed: u64) -> Vec<Demo> {
    generate(
        truth,
        &DemoSpec {
            count,
            perturbation: 0.2,
            noise: 0.0,
            seed,
        },
        &tight_forward(),
    )
    .unwrap()
}

/// Learnable parameters scaled by `factor`, the rest at the truth.
fn init_off(truth: &Game, factor: f64) -> Vec<Vec<f64>> {
    truth
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| {
                    if p.learnable {
                        p.value * factor
                    } else {
                        p.value
                    }
                })
                .collect()
        })
        .collect()
}

/// Largest relative error of the learnable parameters against the truth.
fn max_rel_error(truth: &Game, params: &[Vec<f64>]) -> (f64, String) {
    let mut worst = (0.0, String::new());
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            if p.learnable {
                let e = (params[i][k] - p.value).abs() / p.value.abs();
                if e >= worst.0 {
                    worst = (e, format!("robot {i} {}", p.name));
                }
            }
        }
    }
    worst
}

#[test]
fn ikkt_recovers_lq_weights_exactly_by_one_least_squares_solve() {
    let truth = common::lq_game(3, 15);
    let d = demos(&truth, 2, 3);
    // The starting values of the weights do not matter for the linear problem.
    let mut start = truth.clone();
    start.set_thetas(&init_off(&truth, 1.7));
    let res = ikkt(
        &start,
        &d,
        &IkktSettings {
            loss: Some(tight_forward()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(res.status, Status::Converged);
    for (i, r) in res.robots.iter().enumerate() {
        assert_eq!(r.method, IkktMethod::Linear, "robot {i}");
        assert_eq!(r.iterations, 1, "robot {i}: one least-squares solve");
        assert_eq!(
            (r.rank, r.learnable),
            (3, 3),
            "robot {i}: all weights identifiable"
        );
        assert!(
            r.residual <= 1e-8,
            "robot {i}: KKT residual {:.2e} > 1e-8",
            r.residual
        );
    }
    let (err, which) = max_rel_error(&truth, &res.params);
    assert!(err <= 1e-6, "ikkt: {which} relative error {err:.2e} > 1e-6");
    let loss = res.loss.expect("loss evaluated");
    assert_eq!(loss.status, Status::Converged);
    assert!(
        loss.total <= 1e-12,
        "D3G loss of the IKKT parameters {:.2e} > 1e-12",
        loss.total
    );
    println!(
        "ikkt lq(3,15): rel err {err:.2e}, residual {:.2e}, {:.2} ms, loss {:.2e}",
        res.residual,
        res.seconds * 1e3,
        loss.total
    );
}

#[test]
fn ikkt_gauss_newton_recovers_the_unicycle_dynamics_gain() {
    let truth = common::unicycle_game(10);
    let d = demos(&truth, 2, 11);
    let mut start = truth.clone();
    start.set_thetas(&init_off(&truth, 1.3));
    let t0 = Instant::now();
    let res = ikkt(&start, &d, &IkktSettings::default()).unwrap();
    for (i, r) in res.robots.iter().enumerate() {
        assert_eq!(r.method, IkktMethod::GaussNewton, "robot {i}");
        assert_eq!(r.status, Status::Converged, "robot {i}: {r:?}");
        println!(
            "robot {i}: {} iterations, residual {:.2e} → {:.2e}, rank {}/{}",
            r.iterations, r.initial_residual, r.residual, r.rank, r.learnable
        );
    }
    let (err, which) = max_rel_error(&truth, &res.params);
    assert!(
        err <= 1e-4,
        "ikkt gauss-newton: {which} relative error {err:.2e} > 1e-4"
    );
    println!(
        "ikkt unicycle(10): rel err {err:.2e}, residual {:.2e}, {:.1} ms",
        res.residual,
        t0.elapsed().as_secs_f64() * 1e3
    );
}

/// With noisy demonstrations the residual cannot vanish: IKKT must stop at a stationary
/// point (status converged, residual below the start), not run into its iteration limit.
#[test]
fn ikkt_stops_at_a_stationary_point_on_noisy_demonstrations() {
    for (name, truth) in [
        ("lq", common::lq_game(3, 15)),
        ("unicycle", common::unicycle_game(10)),
    ] {
        let d = generate(
            &truth,
            &DemoSpec {
                count: 2,
                perturbation: 0.2,
                noise: 0.01,
                seed: 5,
            },
            &tight_forward(),
        )
        .unwrap();
        let settings = IkktSettings::default();
        let res = ikkt(&truth, &d, &settings).unwrap();
        for (i, r) in res.robots.iter().enumerate() {
            assert_eq!(r.status, Status::Converged, "{name} robot {i}: {r:?}");
            assert!(r.iterations < settings.max_iters, "{name} robot {i}");
            assert!(
                r.residual > 0.0 && r.residual < r.initial_residual,
                "{name} robot {i}: residual {:.3e} (start {:.3e})",
                r.residual,
                r.initial_residual
            );
        }
    }
}

fn gt_settings(dense: bool, forward: CentralForward, iters: usize) -> GtIrlSettings {
    GtIrlSettings {
        forward,
        dense,
        optimizer: OptimizerKind::Adam,
        lr: 0.1,
        max_iters: iters,
        ..Default::default()
    }
}

fn newton_forward() -> CentralForward {
    CentralForward::Newton {
        tol: 1e-9,
        max_iters: 100,
    }
}

#[test]
fn central_gradient_forward_reaches_the_newton_equilibrium() {
    let g = common::lq_game(3, 15);
    let t0 = Instant::now();
    let sol = central_gradient_solve(
        &g,
        &CentralGradientSettings {
            tol: 1e-10,
            ..Default::default()
        },
        None,
    )
    .unwrap();
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(
        sol.status,
        Status::Converged,
        "{} iterations",
        sol.iterations
    );
    let newton = forward::solve(&g, &tight_forward(), None).unwrap();
    let diff = sol
        .z
        .iter()
        .flatten()
        .zip(newton.z.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!(
        "central gradient: {} iterations, κ = {:.3e}, residual {:.2e}, {:.1} ms, |z − z_newton|∞ = {diff:.2e}",
        sol.iterations,
        sol.step.unwrap(),
        sol.residual,
        secs * 1e3
    );
    assert!(sol.residual <= 1e-10, "residual {:.2e}", sol.residual);
    assert!(diff <= 1e-8, "|z − z_newton|∞ = {diff:.2e} > 1e-8");
}

#[test]
fn dense_and_sparse_gt_irl_gradients_agree_with_each_other_and_with_d3g() {
    let truth = common::lq_game(3, 15);
    let d = demos(&truth, 2, 3);
    let theta = init_off(&truth, 1.5);
    let mut dense = GtIrl::new(&truth, &d, &gt_settings(true, newton_forward(), 1)).unwrap();
    let mut sparse = GtIrl::new(&truth, &d, &gt_settings(false, newton_forward(), 1)).unwrap();
    let ed = dense.evaluate(&theta).unwrap();
    let es = sparse.evaluate(&theta).unwrap();
    assert_eq!(
        (ed.backward_status, es.backward_status),
        (Status::Converged, Status::Converged)
    );
    assert!(ed.backward_residual <= 1e-10 && es.backward_residual <= 1e-10);
    let mut d3g = Learner::new(
        &truth,
        d.clone(),
        LearnSettings {
            mode: GradientMode::Full,
            ..Default::default()
        },
    )
    .unwrap();
    let el = d3g.evaluate(&theta).unwrap();
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            let (a, b, c) = (ed.grads[i][k], es.grads[i][k], el.grads[i][k]);
            let scale = a.abs().max(1e-12);
            assert!(
                (a - b).abs() <= 1e-10 * scale,
                "robot {i} {}: dense {a:.15e} vs sparse {b:.15e} (rel > 1e-10)",
                p.name
            );
            assert!(
                (a - c).abs() <= 1e-8 * scale.max(1e-6),
                "robot {i} {}: gt-irl {a:.12e} vs D3G full {c:.12e} (rel > 1e-8)",
                p.name
            );
        }
    }
}

#[test]
fn gt_irl_dense_and_sparse_and_d3g_learn_the_same_parameters() {
    let truth = common::lq_game(3, 15);
    let d = demos(&truth, 2, 3);
    let init = init_off(&truth, 1.5);
    let iters = 500;

    let t0 = Instant::now();
    let mut learner = Learner::new(
        &truth,
        d.clone(),
        LearnSettings {
            mode: GradientMode::Full,
            optimizer: OptimizerKind::Adam,
            lr: 0.1,
            max_iters: iters,
            ..Default::default()
        },
    )
    .unwrap();
    let d3g = learner.run(&init, &mut |_| true).unwrap();
    let t_d3g = t0.elapsed().as_secs_f64();
    let (err, which) = max_rel_error(&truth, &d3g.params);
    assert!(err <= 1e-3, "d3g: {which} relative error {err:.2e} > 1e-3");

    for dense in [true, false] {
        let t0 = Instant::now();
        let res = gt_irl(
            &truth,
            &init,
            &d,
            &gt_settings(dense, newton_forward(), iters),
            &mut |_| true,
        )
        .unwrap();
        let secs = t0.elapsed().as_secs_f64();
        let name = if dense { "dense" } else { "sparse" };
        assert_eq!(
            res.history.len(),
            iters + 1,
            "{name}: stopped {:?}",
            res.stop
        );
        let (err, which) = max_rel_error(&truth, &res.params);
        assert!(
            err <= 1e-3,
            "gt-irl {name}: {which} relative error {err:.2e} > 1e-3"
        );
        // Same gradients and same update rule: the same parameters as D3G.
        for (i, (a, b)) in res.params.iter().zip(&d3g.params).enumerate() {
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                let rel = (x - y).abs() / y.abs();
                assert!(
                    rel <= 1e-3,
                    "gt-irl {name} vs d3g: robot {i} param {k}: {x} vs {y} (rel {rel:.2e} > 1e-3)"
                );
            }
        }
        let fwd: f64 = res.history.iter().map(|h| h.forward_seconds).sum();
        let bwd: f64 = res.history.iter().map(|h| h.backward_seconds).sum();
        println!(
            "gt-irl {name}: rel err {err:.2e}, loss {:.2e}, {secs:.2} s (forward {fwd:.2} s, backward {bwd:.2} s); d3g {t_d3g:.2} s",
            res.history.last().unwrap().total
        );
    }
}

#[test]
fn gt_irl_with_the_centralized_gradient_forward_descends() {
    let truth = common::lq_game(3, 15);
    let d = demos(&truth, 2, 3);
    let init = init_off(&truth, 1.5);
    let settings = gt_settings(
        false,
        CentralForward::Gradient(CentralGradientSettings {
            tol: 1e-9,
            ..Default::default()
        }),
        20,
    );
    let t0 = Instant::now();
    let res = gt_irl(&truth, &init, &d, &settings, &mut |_| true).unwrap();
    let first = res.history[0].total;
    let last = res.history.last().unwrap().total;
    let fwd_iters: usize = res.history.iter().map(|h| h.forward_iterations).sum();
    println!(
        "gt-irl gradient forward: {first:.3e} → {last:.3e} in 20 iterations, {fwd_iters} forward iterations, {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(res
        .history
        .iter()
        .all(|h| h.forward_status == Status::Converged));
    assert!(last < 0.5 * first, "loss {first:.3e} → {last:.3e}");
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let truth = common::lq_game(2, 10);
    let mut d = demos(&truth, 1, 0);
    d[0].robots[1].states.pop();
    let err = ikkt(&truth, &d, &IkktSettings::default()).unwrap_err();
    assert!(
        err.to_string()
            .contains("demonstration 0: robot 1 has 10 time steps, expected 11"),
        "{err}"
    );
    let init = truth.thetas();
    let err = gt_irl(&truth, &init, &d, &GtIrlSettings::default(), &mut |_| true).unwrap_err();
    assert!(
        err.to_string().contains("robot 1 has 10 time steps"),
        "{err}"
    );
    assert!(ikkt(&truth, &[], &IkktSettings::default()).is_err());
    let d = demos(&truth, 1, 0);
    let err = gt_irl(
        &truth,
        &init[..1],
        &d,
        &GtIrlSettings::default(),
        &mut |_| true,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("parameters given for 1 robots"),
        "{err}"
    );
    let err = GtIrl::new(
        &truth,
        &d,
        &GtIrlSettings {
            dense_limit: 10,
            ..Default::default()
        },
    )
    .err()
    .expect("refused");
    assert!(err.to_string().contains("dense gt-irl backward"), "{err}");
}

#[test]
fn gt_irl_runs_in_the_learners_loop_and_refuses_gauss_newton() {
    let truth = common::lq_game(2, 10);
    let d = demos(&truth, 1, 0);
    let init = init_off(&truth, 1.5);
    let res = gt_irl(
        &truth,
        &init,
        &d,
        &gt_settings(false, newton_forward(), 50),
        &mut |r| r.iter < 2,
    )
    .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::Interrupted);
    assert_eq!(res.history.len(), 3);
    assert_eq!(res.history[0].params, init);
    assert!(res.history[0].forward_iterations > 0);
    assert!(res.history[2].total < res.history[0].total);
    let err = GtIrl::new(
        &truth,
        &d,
        &GtIrlSettings {
            optimizer: OptimizerKind::GaussNewton,
            ..Default::default()
        },
    )
    .err()
    .expect("refused");
    assert!(err.to_string().contains("gauss-newton"), "{err}");
}
