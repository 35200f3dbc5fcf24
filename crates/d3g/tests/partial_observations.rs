//! Learning from demonstrations that observe only part of the motion: positions only (no
//! velocities, no controls), with samples missing, and noise. Unobserved entries are NaN;
//! the loss runs over the observed entries only.

mod common;

use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, Learner, OptimizerKind};

/// Keeps positions only (state components 0 and 1 of the double integrator) at t ≥ 1 and
/// drops `missing` of the time steps of every robot entirely (a fixed pseudo-random choice);
/// controls are not observed.
fn positions_only(demos: &[Demo], missing: f64) -> Vec<Demo> {
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    demos
        .iter()
        .map(|d| {
            let mut d = d.clone();
            for tr in &mut d.robots {
                for x in tr.states.iter_mut().skip(1) {
                    let gone = next() < missing;
                    for (k, v) in x.iter_mut().enumerate() {
                        if gone || k >= 2 {
                            *v = f64::NAN;
                        }
                    }
                }
                for u in &mut tr.controls {
                    u.iter_mut().for_each(|v| *v = f64::NAN);
                }
            }
            d
        })
        .collect()
}

/// Learns from positions-only demonstrations (20 % of the samples missing) with noise σ and
/// returns the largest relative error of the learnable parameters.
fn positions_only_error(sigma: f64) -> f64 {
    let truth = common::lq_game(3, 20);
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 3,
            perturbation: 0.3,
            noise: sigma,
            seed: 11,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let partial = positions_only(&demos, 0.2);
    assert!(partial.iter().all(|d| !d.is_complete()));
    let observed: usize = partial
        .iter()
        .flat_map(|d| &d.robots)
        .flat_map(|tr| tr.states.iter().skip(1))
        .flatten()
        .filter(|v| !v.is_nan())
        .count();
    let all: usize = partial
        .iter()
        .flat_map(|d| &d.robots)
        .map(|tr| tr.states.len() - 1)
        .sum::<usize>()
        * 2;
    let share = observed as f64 / all as f64;
    assert!(
        (0.7..0.9).contains(&share),
        "observed {share:.2} of the positions"
    );
    let init: Vec<Vec<f64>> = truth
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| if p.learnable { 1.5 * p.value } else { p.value })
                .collect()
        })
        .collect();
    let settings = LearnSettings {
        mode: GradientMode::Local,
        optimizer: OptimizerKind::GaussNewton,
        lr: 0.5,
        max_iters: 60,
        ..Default::default()
    };
    let mut learner = Learner::new(&truth, partial.clone(), settings).unwrap();
    let layout = truth.layout();
    for (d, demo) in partial.iter().enumerate() {
        let w = demo.warm_start(&layout);
        assert!(
            w.iter().flatten().all(|v| v.is_finite()),
            "warm start filled in"
        );
        learner.warm_start(d, w);
    }
    let res = learner.run(&init, &mut |_| true).unwrap();
    let last = res.history.last().unwrap();
    assert!(last.total.is_finite() && last.forward_status.is_converged());
    let mut worst: f64 = 0.0;
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate().filter(|(_, p)| p.learnable) {
            worst = worst.max((res.params[i][k] - p.value).abs() / p.value.abs());
        }
    }
    worst
}

#[test]
fn positions_only_with_missing_samples_recover_the_parameters_exactly_without_noise() {
    let err = positions_only_error(0.0);
    assert!(err <= 1e-6, "largest relative error {err:.2e} > 1e-6");
}

#[test]
fn positions_only_with_missing_samples_and_noise_recover_the_parameters() {
    // Noise 0.002 on 80 % of the positions (no velocities, no controls): within 3 %.
    let err = positions_only_error(0.002);
    assert!(err <= 0.03, "largest relative error {err:.2e} > 3e-2");
}

#[test]
fn an_unknown_initial_state_or_an_infinity_is_refused() {
    let truth = common::lq_game(2, 5);
    let spec = DemoSpec {
        count: 1,
        perturbation: 0.0,
        noise: 0.0,
        seed: 0,
    };
    let demos = generate(&truth, &spec, &ForwardSettings::default()).unwrap();
    let mut bad = demos[0].clone();
    bad.robots[1].states[0][2] = f64::NAN;
    let e = bad.check(&truth).unwrap_err();
    assert!(
        e.contains("robot 1, t = 0") && e.contains("initial state"),
        "{e}"
    );
    let mut inf = demos[0].clone();
    inf.robots[0].controls[3][1] = f64::INFINITY;
    let e = inf.check(&truth).unwrap_err();
    assert!(
        e.contains("robot 0, t = 3") && e.contains("infinite"),
        "{e}"
    );
    let mut ok = demos[0].clone();
    ok.robots[0].states[4][3] = f64::NAN;
    assert!(ok.check(&truth).is_ok());
}
