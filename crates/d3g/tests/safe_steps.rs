//! The safe step rule on a game where the paper's plain rule blows up (issue 36): six
//! unicycles on a ring graph cross a 4 m circle through two obstacles with collision and
//! obstacle barriers; demonstrations with σ = 2 mm from the true parameters; the
//! paper's optimizer (`gd`, lr 1e-3, local gradient) with the distributed `block-jacobi`
//! backward, from an initial guess 40–60 % off.

use d3g::learn::StopReason;
use d3g::pipeline::{self, DemoOptions, DemoSource, LearnOptions, Learned};

/// The scenario: robot i starts on a circle of radius 2 m at angle 60°·i (+ a small
/// offset) and heads for the point opposite, turned by 0.1 rad, so that paths cross near
/// the centre, where the two obstacles are.
fn ring_scenario() -> String {
    let mut text = String::from(
        r#"name = "ring6-barriers"
description = "Six unicycles on a ring graph cross a 4 m circle through two obstacles."
horizon = 38
dt = 0.1

[graph]
kind = "ring"

[[obstacles]]
center = [0.3, 0.2]
radius = 0.25

[[obstacles]]
center = [-0.35, -0.25]
radius = 0.2

[[objective]]
term = "goal"
weight = 1.0
terminal_weight = 20.0
learn = true
init = { weight = 0.6, terminal_weight = 28.0 }

[[objective]]
term = "control"
weight = 0.1

[[objective]]
term = "collision"
weight = 0.05
radius = 0.5
learn = true
init = 0.08

[[objective]]
term = "obstacle"
weight = 0.05
radius = 0.3
"#,
    );
    for i in 0..6 {
        let a = std::f64::consts::TAU * i as f64 / 6.0 + 0.05 * (i % 3) as f64;
        let (x, y) = (2.0 * a.cos(), 2.0 * a.sin());
        let (gx, gy) = (-2.0 * (a + 0.1).cos(), -2.0 * (a + 0.1).sin());
        let heading = (gy - y).atan2(gx - x);
        text.push_str(&format!(
            "\n[[robots]]\nmodel = \"unicycle\"\nx0 = [{x:.4}, {y:.4}, {heading:.6}, 0.0]\ngoal = [{gx:.4}, {gy:.4}]\n"
        ));
    }
    text.push_str("\n[learning]\ndemos = 2\nnoise = 0.002\nseed = 1\nperturbation = 0.05\n");
    text
}

/// Learns the ring game with the paper's settings and `step_rule` for `iters` iterations.
fn learn(rule: &str, iters: usize) -> Learned {
    let sc = d3g::scenario::parse(&ring_scenario(), "safe_steps.rs").unwrap();
    let demos = pipeline::generate_demos(&sc, &DemoOptions::default().spec(&sc)).unwrap();
    let options = LearnOptions {
        grad: Some("local".parse().unwrap()),
        optimizer: Some("gd".parse().unwrap()),
        lr: Some(1e-3),
        iters: Some(iters),
        backward: "block-jacobi".parse().unwrap(),
        step_rule: Some(rule.parse().unwrap()),
        ..Default::default()
    };
    let settings = options.settings(&sc);
    pipeline::learn(
        &sc,
        "safe_steps.rs",
        demos,
        DemoSource::default(),
        &settings,
        &mut |_| true,
    )
    .unwrap()
}

/// The largest relative error of the initial guess.
fn initial_error(l: &Learned) -> f64 {
    l.record
        .parameters
        .iter()
        .map(|p| pipeline::report::relative_error(p.init, p.truth))
        .fold(0.0, f64::max)
}

#[test]
fn plain_gd_with_block_jacobi_blows_up_and_the_safe_rule_does_not() {
    // The plain rule takes every step that does not break the solve: by iteration 5 the
    // loss is 1e5 times its start, and it ends (iteration 6) far above it, with the
    // parameters far off. Measured: 28.2 → 1.69e3, max relative error 0.6 → 75.
    let plain = learn("plain", 6);
    let (l0, l1) = (plain.record.loss.initial, plain.record.loss.last);
    assert!(l1 >= 10.0 * l0, "plain: loss {l0:.4e} → {l1:.4e}");
    assert!(
        plain.record.max_relative_error >= 10.0 * initial_error(&plain),
        "plain: max relative error {:.3e} from {:.3e}",
        plain.record.max_relative_error,
        initial_error(&plain)
    );
    assert_eq!(plain.rejected(), 0, "the plain rule took every step");

    // The safe rule refuses the steps that raise the loss (halving them): the loss ends
    // below its start and the parameters no worse than the initial guess. Measured:
    // 28.2 → 12.7 with 5 refused steps; the largest error stays the initial 0.6, that of
    // robot 4's collision weight, whose gradient is exactly 0 throughout (its two ring
    // neighbours never come within the barrier's radius), so no rule can move it; every
    // other collision weight moved towards the truth, and gd at lr 1e-3 barely moves
    // the terminal weights (0.4 off before and after, to 1e-4).
    let safe = learn("safe", 10);
    let (s0, s1) = (safe.record.loss.initial, safe.record.loss.last);
    assert_eq!(s0, l0, "the same initial evaluation");
    assert!(s1 < s0, "safe: loss {s0:.4e} → {s1:.4e}");
    assert!(
        safe.record.max_relative_error <= initial_error(&safe),
        "safe: max relative error {:.6e} above the initial {:.6e}",
        safe.record.max_relative_error,
        initial_error(&safe)
    );
    let by = safe.record.status.rejected_by;
    assert!(safe.rejected() > 0, "no step was refused");
    assert_eq!(by.loss_increase, safe.rejected(), "{by:?}");
    assert_eq!(safe.result.rejections.len(), safe.rejected());
    assert_eq!(safe.record.settings.step_rule, "safe");
    // Every accepted step kept the loss within the slack of the one before.
    for w in safe.result.history.windows(2) {
        assert!(
            w[1].total <= d3g::learn::driver::loss_ceiling(w[0].total, s0),
            "iteration {}: {:.6e} after {:.6e}",
            w[1].iter,
            w[1].total,
            w[0].total
        );
    }
    assert_ne!(safe.result.stop, StopReason::LossIncrease);
    eprintln!(
        "plain: loss {l0:.4e} -> {l1:.4e}, max error {:.4e}; safe: loss {s0:.4e} -> {s1:.4e}, max error {:.6e} (initial {:.6e}), {} rejected, stop {:?}",
        plain.record.max_relative_error,
        safe.record.max_relative_error,
        initial_error(&safe),
        safe.rejected(),
        safe.result.stop
    );
}
