//! Imperfect demonstrations: an observation model (positions only, missing samples,
//! noise weights), initial-state components learned per demonstration and learnable goal
//! positions. Their gradients against central finite differences of the forward solve and
//! loss, recovery on synthetic data, the distributed twin, and the errors for bad keys.

mod common;

use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::cost::GoalPoint;
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::{ForwardSettings, SolverKind, Status};
use d3g::learn::{GradientMode, LearnSettings, Learner, OptimizerKind};
use d3g::observe::Observation;
use d3g::Game;
use std::sync::Arc;

fn tight_forward() -> ForwardSettings {
    ForwardSettings::default().with_tol(1e-12)
}

fn positions_only(noise: f64, missing: f64) -> Observation {
    Observation {
        states: Some(vec!["px".into(), "py".into()]),
        controls: false,
        noise: if noise > 0.0 {
            vec![("px".into(), noise), ("py".into(), noise)]
        } else {
            Vec::new()
        },
        missing,
        seed: 5,
        ..Default::default()
    }
}

fn demos(g: &Game, count: usize, perturbation: f64, seed: u64) -> Vec<Demo> {
    generate(
        g,
        &DemoSpec {
            count,
            perturbation,
            noise: 0.0,
            seed,
        },
        &tight_forward(),
    )
    .unwrap()
}

/// Robot i's values: its parameters off the truth (×1.1, ×1.2 cyclically), its learned
/// entries (initial states) as the learner guessed them.
fn off_truth(learner: &Learner) -> Vec<Vec<f64>> {
    let game = learner.game();
    let mut v = learner.theta().values().to_vec();
    for (i, r) in game.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            v[i][k] = p.value * (1.0 + 0.1 * (k % 3) as f64);
        }
    }
    v
}

/// Analytic gradient (both modes, the direct and block-Jacobi backward solvers) against
/// central differences of the loss through the forward solve on every learnable entry of
/// robot `i` listed by `entries`: `|a − b| ≤ 1e-6 · max(|b|, 1e-3)`.
fn check_entries(game: &Game, demos: &[Demo], base: LearnSettings, entries: &[(usize, usize)]) {
    let mut fd = Learner::new(
        game,
        demos.to_vec(),
        LearnSettings {
            forward: tight_forward(),
            ..base.clone()
        },
    )
    .unwrap();
    let theta = off_truth(&fd);
    let mut fd_full = Vec::new();
    let mut fd_local = Vec::new();
    for &(i, k) in entries {
        // h = 1e-4: the central difference's truncation error (∝ h²) stays near 1e-7,
        // while with 1e-5 the solves' rounding (∝ 1/h) alone reached 1e-6 on goal's
        // terminal weight (it moved 1.5e-7 → 1.1e-6 when the joint LU's column order changed,
        // the analytic gradient the same to 11 digits).
        let h = 1e-4 * theta[i][k].abs().max(1.0);
        let (mut tp, mut tm) = (theta.clone(), theta.clone());
        tp[i][k] += h;
        tm[i][k] -= h;
        let (lp, sp) = fd.loss(&tp).unwrap();
        let (lm, sm) = fd.loss(&tm).unwrap();
        assert_eq!((sp, sm), (Status::Converged, Status::Converged));
        fd_full.push((lp.iter().sum::<f64>() - lm.iter().sum::<f64>()) / (2.0 * h));
        fd_local.push((lp[i] - lm[i]) / (2.0 * h));
    }
    for kind in [BackwardKind::Direct, BackwardKind::BlockJacobi] {
        for mode in [GradientMode::Full, GradientMode::Local] {
            let s = LearnSettings {
                mode,
                forward: tight_forward(),
                backward: BackwardSettings {
                    tol: 1e-11,
                    max_rounds: 400_000,
                    ..BackwardSettings::for_solver(kind)
                },
                ..base.clone()
            };
            let mut l = Learner::new(game, demos.to_vec(), s).unwrap();
            let e = l.evaluate(&theta).unwrap();
            assert_eq!(e.backward_status, Status::Converged, "{kind} {mode}");
            let fd = if mode == GradientMode::Full {
                &fd_full
            } else {
                &fd_local
            };
            for (n, &(i, k)) in entries.iter().enumerate() {
                let (a, b) = (e.grads[i][k], fd[n]);
                let err = (a - b).abs() / b.abs().max(1e-3);
                assert!(
                    err <= 1e-6,
                    "{kind} {mode}: robot {i} entry {k}: analytic {a:.10e} vs FD {b:.10e} \
                     (rel {err:.2e} > 1e-6)"
                );
            }
        }
    }
}

/// Every learned initial-state entry of the learner's Θ.
fn initial_entries(game: &Game, demos: &[Demo], s: &LearnSettings) -> Vec<(usize, usize)> {
    let l = Learner::new(game, demos.to_vec(), s.clone()).unwrap();
    l.theta()
        .columns()
        .iter()
        .copied()
        .filter(|&(i, k)| k >= game.robots[i].params.len())
        .collect()
}

#[test]
fn initial_state_gradients_of_a_unicycle_game_match_finite_differences() {
    let g = common::unicycle_game(10);
    let d = demos(&g, 2, 0.1, 3);
    let s = LearnSettings {
        observe: positions_only(0.0, 0.2),
        unknown_x0: vec!["v".into(), "heading".into()],
        ..Default::default()
    };
    let entries = initial_entries(&g, &d, &s);
    // 3 robots × 2 demonstrations × (v, heading).
    assert_eq!(entries.len(), 12);
    check_entries(&g, &d, s, &entries);
}

#[test]
fn initial_state_gradients_of_an_lq_game_match_finite_differences() {
    let g = common::lq_game(3, 8);
    let d = demos(&g, 2, 0.2, 4);
    let s = LearnSettings {
        observe: positions_only(0.0, 0.0),
        unknown_x0: vec!["vx".into(), "vy".into(), "px".into()],
        ..Default::default()
    };
    let entries = initial_entries(&g, &d, &s);
    assert_eq!(entries.len(), 3 * 2 * 3);
    check_entries(&g, &d, s, &entries);
}

/// `game` with a `goal_point` term (weight 1, its goal at the robot's goal) whose
/// coordinates are learnable.
fn with_goal_points(mut g: Game) -> (Game, Vec<(usize, usize)>) {
    let mut entries = Vec::new();
    for (i, r) in g.robots.iter_mut().enumerate() {
        let ti = r.add_term(Arc::new(GoalPoint), 1.0, Some(3.0));
        let goal = r.goal;
        for (c, &k) in r.terms[ti].params.clone().iter().enumerate() {
            r.params[k].value = goal[c] + 0.2;
            r.params[k].learnable = true;
            entries.push((i, k));
        }
    }
    (g, entries)
}

#[test]
fn goal_gradients_match_finite_differences() {
    for g in [common::lq_game(3, 8), common::unicycle_game(10)] {
        let (g, entries) = with_goal_points(g);
        let d = demos(&g, 2, 0.1, 6);
        check_entries(&g, &d, LearnSettings::default(), &entries);
    }
}

/// Two unicycles swapping sides with a collision barrier, moving at the start (v = 1).
fn two_unicycles() -> Game {
    let mut g = common::unicycle_game(20);
    g.robots.truncate(2);
    g.robots[0].x0 = vec![0.0, 0.0, 0.2, 1.0];
    g.robots[1].x0 = vec![2.0, 0.1, 2.9, 1.0];
    for r in &mut g.robots {
        let k = r.param_index("dynamics.accel_gain").unwrap();
        r.params[k].learnable = false;
    }
    g.obstacles.clear();
    let pos: Vec<[f64; 2]> = g.robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    g.graph = d3g::Graph::build(&d3g::GraphKind::Complete, 2, &pos).unwrap();
    g
}

/// Every robot's parameters, the learnable ones times `factor`.
fn learnable_times(truth: &Game, factor: f64) -> Vec<Vec<f64>> {
    truth
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| {
                    if p.learnable {
                        factor * p.value
                    } else {
                        p.value
                    }
                })
                .collect()
        })
        .collect()
}

/// Noise σ on the observed positions.
const SIGMA: f64 = 0.002;

/// Learns the two unicycles' goal and collision weights from positions-only
/// demonstrations (20 % of the samples missing, noise [`SIGMA`]) with `unknown_x0`
/// learned; returns the largest relative parameter error, the largest x0 error of the
/// learned components, and that of the first guesses.
fn recovery(unknown_x0: &[&str]) -> (f64, f64, f64) {
    let truth = two_unicycles();
    let clean = demos(&truth, 3, 0.2, 9);
    let observe = positions_only(SIGMA, 0.2);
    let mut noisy = clean.clone();
    observe.mask(&truth, &mut noisy);
    observe.add_noise(&truth, &mut noisy);
    let init = learnable_times(&truth, 1.6);
    let s = LearnSettings {
        mode: GradientMode::Local,
        optimizer: OptimizerKind::GaussNewton,
        lr: 0.5,
        max_iters: 40,
        observe,
        unknown_x0: unknown_x0.iter().map(|s| s.to_string()).collect(),
        ..Default::default()
    };
    let mut learner = Learner::new(&truth, noisy, s).unwrap();
    let guesses: Vec<Demo> = learner.demos().to_vec();
    let res = learner.run(&init, &mut |_| true).unwrap();
    assert!(res.history.last().unwrap().forward_status.is_converged());
    let mut worst: f64 = 0.0;
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate().filter(|(_, p)| p.learnable) {
            worst = worst.max((res.params[i][k] - p.value).abs() / p.value.abs());
        }
    }
    let x0_err = |x0: &dyn Fn(usize, usize) -> Vec<f64>| {
        let mut e: f64 = 0.0;
        for (d, demo) in clean.iter().enumerate() {
            for (i, tr) in demo.robots.iter().enumerate() {
                for k in 2..4 {
                    let mut diff = x0(d, i)[k] - tr.states[0][k];
                    if k == 2 {
                        diff = diff.sin().atan2(diff.cos());
                    }
                    e = e.max(diff.abs());
                }
            }
        }
        e
    };
    let learned = learner.initial_states().to_vec();
    let learned_err = if learned.is_empty() {
        f64::NAN
    } else {
        x0_err(&|d, i| learned[d][i].clone())
    };
    let guess_err = x0_err(&|d, i| guesses[d].robots[i].states[0].clone());
    (worst, learned_err, guess_err)
}

#[test]
fn positions_only_noisy_demonstrations_with_unknown_speeds_and_headings_recover_the_weights() {
    let (err, x0_err, guess_err) = recovery(&["v", "heading"]);
    // σ = 0.002 m on 80 % of the positions: weights within 10 % (8 % here; with the true
    // x0 known the same data give 3 %), v and heading of x0 within 0.05 (m/s, rad), from
    // first guesses (fitted to the first noisy positions) that are further off.
    eprintln!("weights {err:.3e}, x0 {x0_err:.3e}, guess {guess_err:.3e}");
    assert!(
        err <= 0.10,
        "largest relative weight error {err:.3e} > 1e-1"
    );
    assert!(x0_err <= 0.05, "largest x0 error {x0_err:.3e} > 5e-2");
    assert!(
        guess_err > 2.0 * x0_err,
        "the first guesses (error {guess_err:.3e}) were already as good"
    );
}

#[test]
fn leaving_the_initial_speeds_and_headings_at_their_guesses_does_not_recover_the_weights() {
    // The same data with the guessed x0 held fixed: the method needs the x0 learning.
    let truth = two_unicycles();
    let mut d = demos(&truth, 3, 0.2, 9);
    let observe = positions_only(SIGMA, 0.2);
    observe.mask(&truth, &mut d);
    observe.add_noise(&truth, &mut d);
    let guess = Learner::new(
        &truth,
        d.clone(),
        LearnSettings {
            unknown_x0: vec!["v".into(), "heading".into()],
            ..Default::default()
        },
    )
    .unwrap()
    .demos()
    .to_vec();
    let init = learnable_times(&truth, 1.6);
    let s = LearnSettings {
        mode: GradientMode::Local,
        optimizer: OptimizerKind::GaussNewton,
        lr: 0.5,
        max_iters: 40,
        observe,
        ..Default::default()
    };
    let mut learner = Learner::new(&truth, guess, s).unwrap();
    let res = learner.run(&init, &mut |_| true).unwrap();
    let mut worst: f64 = 0.0;
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate().filter(|(_, p)| p.learnable) {
            worst = worst.max((res.params[i][k] - p.value).abs() / p.value.abs());
        }
    }
    eprintln!("fixed guesses: weights {worst:.3e}");
    assert!(
        worst > 0.2,
        "fixed x0 guesses recovered the weights ({worst:.3e})"
    );
}

#[test]
fn the_observation_masks_hides_and_weighs_as_declared() {
    let truth = two_unicycles();
    let mut d = demos(&truth, 2, 0.2, 9);
    let obs = Observation {
        until: vec![20, 12],
        ..positions_only(0.05, 0.2)
    };
    obs.check(&truth).unwrap();
    obs.mask(&truth, &mut d);
    let once = d.clone();
    obs.mask(&truth, &mut d);
    assert_eq!(
        format!("{once:?}"),
        format!("{d:?}"),
        "masking twice changes nothing"
    );
    let (mut seen, mut samples) = (0, 0);
    for demo in &d {
        for (i, tr) in demo.robots.iter().enumerate() {
            assert!(
                tr.states[0].iter().all(|v| v.is_finite()),
                "x0 is not masked"
            );
            assert!(tr.controls.iter().flatten().all(|v| v.is_nan()));
            for (t, x) in tr.states.iter().enumerate().skip(1) {
                assert!(x[2].is_nan() && x[3].is_nan(), "heading and v hidden");
                assert_eq!(x[0].is_nan(), x[1].is_nan(), "a sample goes whole");
                if i == 1 && t > 12 {
                    assert!(x[0].is_nan(), "robot 1 is observed up to step 12");
                } else {
                    samples += 1;
                    seen += usize::from(!x[0].is_nan());
                }
            }
        }
    }
    let share = seen as f64 / samples as f64;
    assert!(
        (0.7..0.9).contains(&share),
        "{share:.2} of the samples kept"
    );
    let w = obs.weights(&truth, &Default::default());
    let want = [400.0, 400.0, 1.0, 1.0];
    for (a, b) in w.robots[0].state.iter().zip(want) {
        assert!((a - b).abs() <= 1e-9 * b, "weights {:?}", w.robots[0].state);
    }
}

#[test]
fn learning_as_robot_agents_matches_the_centralized_learner_with_unknown_initial_states() {
    agents_match_central(&two_unicycles(), &[], &[OptimizerKind::Adam]);
}

/// Initial states learned together with a parameter tied over both robots: the agents
/// still equal the centralized learner (the tie sums only parameter entries; every
/// robot's initial-state entries stay its own), with Adam and with the linked robots'
/// joint Gauss–Newton step.
#[test]
fn agents_match_the_centralized_learner_with_unknown_initial_states_and_a_tie() {
    let truth = two_unicycles();
    let tie = d3g::learn::Tie::all_learning(&truth, "goal.weight");
    assert_eq!(tie.copies.len(), 2, "both robots learn the goal weight");
    agents_match_central(
        &truth,
        &[tie],
        &[OptimizerKind::Adam, OptimizerKind::GaussNewton],
    );
}

/// Robots' agents against the centralized learner on positions-only demonstrations with
/// unknown speeds and headings: θ and the learned initial states to 1e-9.
fn agents_match_central(truth: &Game, ties: &[d3g::learn::Tie], optimizers: &[OptimizerKind]) {
    let truth = truth.clone();
    let mut d = demos(&truth, 2, 0.2, 9);
    let observe = positions_only(SIGMA, 0.2);
    observe.add_noise(&truth, &mut d);
    let init: Vec<Vec<f64>> = truth
        .thetas()
        .iter()
        .map(|t| t.iter().map(|v| 1.3 * v).collect())
        .collect();
    let runs = [GradientMode::Local, GradientMode::Full]
        .into_iter()
        .flat_map(|m| optimizers.iter().map(move |&o| (m, o)))
        // Gauss–Newton reads the local sensitivities only.
        .filter(|&(m, o)| m == GradientMode::Local || o != OptimizerKind::GaussNewton);
    for (mode, optimizer) in runs {
        let mut s = LearnSettings {
            mode,
            optimizer,
            lr: 0.02,
            max_iters: 3,
            observe: observe.clone(),
            unknown_x0: vec!["v".into(), "heading".into()],
            ties: ties.to_vec(),
            ..Default::default()
        };
        s.forward = ForwardSettings::for_solver(SolverKind::BestResponse).with_tol(1e-10);
        s.backward = BackwardSettings {
            tol: 1e-10,
            ..BackwardSettings::for_solver(BackwardKind::BlockJacobi)
        };
        let mut central = Learner::new(&truth, d.clone(), s.clone()).unwrap();
        let want = central.run(&init, &mut |_| true).unwrap();
        let got =
            d3g::learn::agent::learn_in_process(&truth, &d, &init, &[], &s, &mut |_| true).unwrap();
        for (a, b) in want
            .params
            .iter()
            .flatten()
            .zip(got.result.params.iter().flatten())
        {
            assert!(
                (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                "{mode}: θ {a} vs {b}"
            );
        }
        let (xa, xb) = (central.initial_states(), &got.team_initial_states);
        assert_eq!(xa.len(), xb.len());
        for (a, b) in xa
            .iter()
            .flatten()
            .flatten()
            .zip(xb.iter().flatten().flatten())
        {
            assert!(
                (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                "{mode}: x0 {a} vs {b}"
            );
        }
    }
}

fn scenario_with(learning: &str) -> String {
    format!(
        r#"
name = "t"
horizon = 5
dt = 0.1
[[objective]]
term = "goal"
weight = 1.0
learn = true
[[robots]]
model = "unicycle"
x0 = [0.0, 0.0, 0.0, 0.5]
goal = [1.0, 0.0]
[[robots]]
model = "double_integrator"
x0 = [0.0, 1.0, 0.0, 0.0]
goal = [1.0, 1.0]
[learning]
{learning}
"#
    )
}

#[test]
fn bad_observe_and_unknown_x0_keys_are_refused_with_the_key_and_what_was_expected() {
    let cases: &[(&str, &str, &[&str])] = &[
        (
            r#"observe = { states = ["px", "speed"] }"#,
            "learning.observe.states",
            &["`speed`", "px, py, heading, v, vx, vy"],
        ),
        (
            r#"observe = { colour = 1 }"#,
            "learning.observe.colour",
            &["unknown key", "states, controls, noise"],
        ),
        (
            r#"observe = { noise = { px = -0.1 } }"#,
            "learning.observe.noise.px",
            &["standard deviation > 0"],
        ),
        (
            r#"observe = { noise = { q = 0.1 } }"#,
            "learning.observe.noise.q",
            &["no state or control component", "omega"],
        ),
        (
            r#"observe = { missing = 1.0 }"#,
            "learning.observe.missing",
            &["[0, 1)"],
        ),
        (
            r#"observe = { until = [5] }"#,
            "learning.observe.until",
            &["one last observed step per robot (2)"],
        ),
        (
            r#"observe = { until = [5, 6] }"#,
            "learning.observe.until",
            &["robot 1", "1..=5"],
        ),
        (
            r#"observe = { states = "px" }"#,
            "learning.observe.states",
            &["an array of component names"],
        ),
        (
            r#"unknown_x0 = ["vel"]"#,
            "learning.unknown_x0",
            &["`vel`", "heading, v"],
        ),
        (
            r#"unknown_x0 = ["v", "v"]"#,
            "learning.unknown_x0",
            &["listed twice"],
        ),
    ];
    for (learning, key, words) in cases {
        let err = match d3g::scenario::parse(&scenario_with(learning), "t.toml") {
            Ok(_) => panic!("{learning}: accepted"),
            Err(e) => e,
        };
        assert_eq!(err.key, *key, "{learning}: {err}");
        for w in *words {
            assert!(err.message.contains(w), "{learning}: `{w}` not in: {err}");
        }
    }
    let ok = d3g::scenario::parse(
        &scenario_with(
            r#"observe = { states = ["px", "py"], controls = false, noise = { px = 0.05 }, missing = 0.2, seed = 3 }
unknown_x0 = ["v", "vx"]"#,
        ),
        "t.toml",
    )
    .unwrap();
    assert_eq!(ok.learning.observe.noise, vec![("px".to_string(), 0.05)]);
    let game = &ok.game;
    let e =
        d3g::scenario::parse_observation(r#"{ states = ["q"] }"#, "--observe", game).unwrap_err();
    assert_eq!(
        (e.origin.as_str(), e.key.as_str()),
        ("--observe", "observe.states")
    );
    let e = d3g::scenario::parse_unknown_x0("v,hdg", "--unknown-x0", game).unwrap_err();
    assert!(e.to_string().contains("`hdg`"), "{e}");
}

#[test]
fn an_unobserved_initial_component_that_is_not_learned_is_refused() {
    let g = common::unicycle_game(5);
    let mut d = demos(&g, 1, 0.0, 1);
    d[0].robots[2].states[0][3] = f64::NAN;
    let msg = |s: LearnSettings| match Learner::new(&g, d.clone(), s) {
        Ok(_) => String::new(),
        Err(e) => e.to_string(),
    };
    let e = msg(LearnSettings::default());
    assert!(
        e.contains("robot 2, t = 0") && e.contains("learning.unknown_x0"),
        "{e}"
    );
    // Learned, the component's value in the demonstration is not read.
    let e = msg(LearnSettings {
        unknown_x0: vec!["v".into()],
        ..Default::default()
    });
    assert!(e.is_empty(), "{e}");
}
