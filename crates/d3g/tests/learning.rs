//! Algorithm 1 end to end: recovery from noise-free demonstrations, and the noise floor.

mod common;

use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, Learner, OptimizerKind};
use d3g::Game;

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

/// Adam with the safe step rule, running every iteration (no parameter-change or
/// loss-stagnation stop: the tests below count the records).
fn settings(mode: GradientMode, iters: usize) -> LearnSettings {
    LearnSettings {
        mode,
        optimizer: OptimizerKind::Adam,
        lr: 0.1,
        max_iters: iters,
        param_tol: 0.0,
        loss_stall: 0.0,
        ..Default::default()
    }
}

/// Noise-free demonstrations, init 50% off: loss drops ≥ 1e6× and Θ* is recovered to 1e-3.
fn recovers(mode: GradientMode) {
    // Identifiable: the control weight is fixed, so the scale of the weights is pinned.
    let truth = common::lq_game(3, 20);
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 2,
            perturbation: 0.2,
            noise: 0.0,
            seed: 3,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let mut learner = Learner::new(&truth, demos, settings(mode, 500)).unwrap();
    let res = learner.run(&init_off(&truth, 1.5), &mut |_| true).unwrap();
    let first = res.history[0].total;
    let last = res.history.last().unwrap().total;
    assert!(
        first / last >= 1e6,
        "{mode}: loss dropped only {:.2e}× ({first:.3e} → {last:.3e}; stopped {:?} after {} iterations)",
        first / last,
        res.stop,
        res.history.len() - 1
    );
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            let err = (res.params[i][k] - p.value).abs() / p.value.abs();
            assert!(
                err <= 1e-3,
                "{mode}: robot {i} {} learned {} vs true {} (rel {err:.2e} > 1e-3; stopped {:?} after {} iterations)",
                p.name,
                res.params[i][k],
                p.value,
                res.stop,
                res.history.len() - 1
            );
        }
    }
    // The history records every iteration's losses, parameters and timings.
    assert_eq!(res.history.len(), 501);
    assert!(res
        .history
        .iter()
        .all(|h| h.losses.len() == 3 && h.params.len() == 3 && h.forward_seconds > 0.0));
}

#[test]
fn full_gradient_recovers_true_parameters_from_noise_free_demonstrations() {
    recovers(GradientMode::Full);
}

#[test]
fn local_gradient_recovers_true_parameters_from_noise_free_demonstrations() {
    recovers(GradientMode::Local);
}

/// With noise σ the learned loss sits at the noise floor: no worse than the loss of the true
/// parameters (+1%), and within 30% of σ²·(number of compared entries).
#[test]
fn noisy_demonstrations_reach_the_noise_floor() {
    let truth = common::lq_game(3, 20);
    let sigma = 0.02;
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 2,
            perturbation: 0.2,
            noise: sigma,
            seed: 5,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let layout = truth.layout();
    let entries: usize = (0..3).map(|i| layout.xi_size(i)).sum::<usize>() * demos.len();
    let floor = sigma * sigma * entries as f64;
    for mode in [GradientMode::Full, GradientMode::Local] {
        let mut learner = Learner::new(&truth, demos.clone(), settings(mode, 300)).unwrap();
        let (at_truth, _) = learner.loss(&truth.thetas()).unwrap();
        let at_truth: f64 = at_truth.iter().sum();
        let res = learner.run(&init_off(&truth, 1.5), &mut |_| true).unwrap();
        let first = res.history[0].total;
        let last = res.history.last().unwrap().total;
        assert!(
            last <= 1.01 * at_truth,
            "{mode}: learned loss {last:.4e} above the true parameters' {at_truth:.4e} (stopped {:?} after {} iterations)",
            res.stop,
            res.history.len() - 1
        );
        assert!(
            (last - floor).abs() <= 0.3 * floor,
            "{mode}: learned loss {last:.4e} not within 30% of the noise floor {floor:.4e}"
        );
        assert!(
            first > 10.0 * last,
            "{mode}: loss barely moved ({first:.3e} → {last:.3e})"
        );
    }
}

#[test]
fn observer_can_stop_learning() {
    let truth = common::lq_game(2, 10);
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise: 0.0,
            seed: 0,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let mut learner = Learner::new(&truth, demos, settings(GradientMode::Full, 100)).unwrap();
    let res = learner
        .run(&init_off(&truth, 1.5), &mut |r| r.iter < 3)
        .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::Interrupted);
    assert_eq!(res.history.len(), 4);
}

#[test]
fn demonstrations_of_the_wrong_shape_are_refused() {
    let truth = common::lq_game(2, 10);
    let mut demos = generate(
        &truth,
        &DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise: 0.0,
            seed: 0,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    demos[0].robots[1].states.pop();
    let err = Learner::new(&truth, demos.clone(), LearnSettings::default())
        .err()
        .expect("refused");
    assert!(
        err.to_string()
            .contains("robot 1 has 10 time steps, expected 11"),
        "{err}"
    );
    // NaN is an unobserved entry; an infinity is an error.
    demos[0].robots[1]
        .states
        .push(vec![f64::INFINITY, 0.0, 0.0, 0.0]);
    let err = Learner::new(&truth, demos, LearnSettings::default())
        .err()
        .expect("refused");
    assert!(
        err.to_string().contains("t = 10: state `px` is infinite"),
        "{err}"
    );
}

#[test]
fn parameter_change_stop_ends_on_a_record_at_the_returned_parameters() {
    let truth = common::lq_game(2, 10);
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 1,
            perturbation: 0.0,
            noise: 0.0,
            seed: 0,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    // Adam's first step changes no parameter by more than lr = 0.1 (relative): below 1.
    let mut s = settings(GradientMode::Full, 100);
    s.param_tol = 1.0;
    let mut learner = Learner::new(&truth, demos, s).unwrap();
    let init = init_off(&truth, 1.5);
    let mut seen = 0;
    let res = learner
        .run(&init, &mut |_| {
            seen += 1;
            true
        })
        .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::ParameterChange);
    assert_eq!(res.history.len(), 2);
    assert_eq!(seen, 1, "the extra record is not shown to the observer");
    assert_eq!(res.history[1].iter, 1);
    assert_eq!(res.params, res.history[1].params);
    assert_ne!(res.params, init);
}

/// A parameter that cancels out of its robot's equilibrium conditions is named, not
/// silently left at its initial value. On quad6's ring, robots 1–4 have one neighbour at
/// slot offset +1 and one at −1, so the `scale` parts of their two formation residuals
/// cancel in the gradient with respect to their own positions: the equilibrium, hence the
/// loss, does not depend on their `formation.scale` (checked here by solving with it
/// moved), and its gradient is exactly 0 in every iteration. Robots 0 and 5 (neighbours 1
/// and 5 slots away) and every other parameter are not flagged.
#[test]
fn a_parameter_the_equilibrium_does_not_depend_on_is_flagged() {
    use d3g::pipeline::{self, DemoOptions, DemoSource, LearnOptions};
    let text = include_str!("../../../bench/quad6.toml");
    let sc = d3g::scenario::parse(text, "bench/quad6.toml").unwrap();
    let scale = |game: &Game, i: usize| game.robots[i].param_index("formation.scale").unwrap();

    // How far the equilibrium moves when robot i's scale is moved by 50 %.
    let settings = ForwardSettings::default();
    let base = d3g::forward::solve(&sc.game, &settings, None).unwrap();
    assert!(base.status.is_converged());
    let move_scale = |i: usize| {
        let mut moved = sc.game.clone();
        let k = scale(&moved, i);
        moved.robots[i].params[k].value *= 1.5;
        let other = d3g::forward::solve(&moved, &settings, None).unwrap();
        assert!(other.status.is_converged());
        base.z
            .iter()
            .flatten()
            .zip(other.z.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0_f64, f64::max)
    };
    // Robot 2's: not at all, to the solver's tolerance; robot 0's: visibly.
    let diff = move_scale(2);
    assert!(
        diff <= 1e-8,
        "robot 2's scale moved the equilibrium by {diff:.2e}"
    );
    let diff = move_scale(0);
    assert!(
        diff >= 1e-2,
        "robot 0's scale moved the equilibrium by only {diff:.2e}"
    );

    let demos = pipeline::generate_demos(&sc, &DemoOptions::default().spec(&sc)).unwrap();
    let settings = LearnOptions {
        iters: Some(5),
        ..Default::default()
    }
    .settings(&sc);
    let learned = pipeline::learn(
        &sc,
        "bench/quad6.toml",
        demos,
        DemoSource::default(),
        &settings,
        &mut |_| true,
    )
    .unwrap();
    let flagged: Vec<(usize, &str)> = learned
        .record
        .parameters
        .iter()
        .filter(|p| p.zero_gradient)
        .map(|p| (p.robot, p.name.as_str()))
        .collect();
    let expected: Vec<(usize, &str)> = (1..=4).map(|i| (i, "formation.scale")).collect();
    assert_eq!(flagged, expected);
    for p in learned.record.parameters.iter().filter(|p| p.zero_gradient) {
        assert_eq!(p.learned, p.init, "robot {} {} moved", p.robot, p.name);
    }
}
