//! Tied parameters (one unknown shared by several robots, and by several games): the tied
//! gradient against central finite differences of the forward solve, recovery of a shared
//! parameter from two games learned together, the robots' agents against the centralized
//! learner, and the scenario's refusals.

mod common;

use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::{ForwardSettings, SolverKind, Status};
use d3g::learn::agent::learn_in_process;
use d3g::learn::joint::shared_ties;
use d3g::learn::{
    GradientMode, JointLearner, JointPart, LearnSettings, Learner, OptimizerKind, Tie,
};
use d3g::Game;

fn tight() -> ForwardSettings {
    ForwardSettings::default().with_tol(1e-12)
}

fn demos(g: &Game, count: usize, noise: f64, seed: u64) -> Vec<Demo> {
    let spec = DemoSpec {
        count,
        perturbation: 0.1,
        noise,
        seed,
    };
    generate(g, &spec, &tight()).unwrap()
}

/// A learner without ties with tight forward solves: the losses the references are
/// differences of.
fn fd_learner(g: &Game, d: Vec<Demo>) -> Learner {
    let s = LearnSettings {
        forward: tight(),
        ..Default::default()
    };
    Learner::new(g, d, s).unwrap()
}

/// Every copy of `tie` set to `v`.
fn set_tie(theta: &mut [Vec<f64>], tie: &Tie, v: f64) {
    for &(i, k) in &tie.copies {
        theta[i][k] = v;
    }
}

/// Relative error with the floor of `tests/gradients.rs` (|FD| ≥ 1e-3).
fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-3)
}

/// Central differences of a loss function of the shared value `v` of `tie`.
fn central(theta: &[Vec<f64>], tie: &Tie, f: &mut dyn FnMut(&[Vec<f64>]) -> f64) -> f64 {
    let v = theta[tie.copies[0].0][tie.copies[0].1];
    let h = 1e-5 * v.abs().max(1.0);
    let (mut tp, mut tm) = (theta.to_vec(), theta.to_vec());
    set_tie(&mut tp, tie, v + h);
    set_tie(&mut tm, tie, v - h);
    (f(&tp) - f(&tm)) / (2.0 * h)
}

/// The tied gradient's reference by central differences of `losses` (per-robot losses
/// through the forward solve): full mode d(Σ L)/dv of the shared value v; local mode Σ
/// over the copies (i, k) of ∂L_i/∂θ_i[k] with only that copy moved.
fn tied_fd(
    theta: &[Vec<f64>],
    tie: &Tie,
    mode: GradientMode,
    losses: &mut dyn FnMut(&[Vec<f64>]) -> Vec<f64>,
) -> f64 {
    match mode {
        GradientMode::Full => central(theta, tie, &mut |t| losses(t).iter().sum()),
        GradientMode::Local => tie
            .copies
            .iter()
            .map(|&(i, k)| {
                let one = Tie {
                    name: tie.name.clone(),
                    copies: vec![(i, k)],
                };
                central(theta, &one, &mut |t| losses(t)[i])
            })
            .sum(),
    }
}

/// Every copy of `tie` carries the reference `fd` to 1e-6 relative.
fn assert_tied(grads: &[Vec<f64>], tie: &Tie, fd: f64, what: &str) {
    for &(i, k) in &tie.copies {
        let a = grads[i][k];
        assert!(
            rel(a, fd) <= 1e-6,
            "{what} {}: robot {i}'s copy {a:.10e} vs FD {fd:.10e} (rel {:.2e})",
            tie.name,
            rel(a, fd)
        );
    }
}

/// Learnable values 20–30 % off the truth, every tie's copies at the first copy's value.
fn start(g: &Game, ties: &[Tie]) -> Vec<Vec<f64>> {
    let mut t: Vec<Vec<f64>> = g
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    if p.learnable {
                        p.value * (1.2 + 0.05 * (k % 3) as f64)
                    } else {
                        p.value
                    }
                })
                .collect()
        })
        .collect();
    for tie in ties {
        let (i, k) = tie.copies[0];
        let v = t[i][k];
        set_tie(&mut t, tie, v);
    }
    t
}

/// Full mode: the tied gradient at every copy is d(Σ L)/dv of the shared value v; local
/// mode: Σ over the copies (i, k) of ∂L_i/∂θ_i[k] with only that copy moved. Relative
/// error ≤ 1e-6 against central differences of the forward solve and the loss.
#[test]
fn tied_gradient_matches_central_differences_within_one_game() {
    let g = common::unicycle_game(10);
    let ties = vec![
        Tie::by_name(&g, "collision.weight", "collision.weight", &[0, 1, 2]).unwrap(),
        Tie::by_name(&g, "goal.weight", "goal.weight", &[0, 2]).unwrap(),
    ];
    let d = demos(&g, 2, 0.05, 7);
    let theta = start(&g, &ties);
    let mut plain = fd_learner(&g, d.clone());
    let mut loss = |t: &[Vec<f64>]| {
        let (l, s) = plain.loss(t).unwrap();
        assert_eq!(s, Status::Converged);
        l
    };
    for mode in [GradientMode::Full, GradientMode::Local] {
        let s = LearnSettings {
            forward: tight(),
            mode,
            ties: ties.clone(),
            ..Default::default()
        };
        let e = Learner::new(&g, d.clone(), s)
            .unwrap()
            .evaluate(&theta)
            .unwrap();
        for tie in &ties {
            let fd = tied_fd(&theta, tie, mode, &mut loss);
            assert_tied(&e.grads, tie, fd, &mode.to_string());
        }
    }
}

/// Two games (3 unicycles on a complete graph, 4 double integrators on a path) sharing
/// `goal.weight`: the joint tied gradient against central differences of the summed
/// losses of both games (full) and of the copies' own losses (local), ≤ 1e-6 relative.
#[test]
fn tied_gradient_across_two_games_matches_central_differences() {
    let a = common::unicycle_game(10);
    let b = common::lq_game(4, 10);
    let (da, db) = (demos(&a, 2, 0.05, 3), demos(&b, 2, 0.05, 4));
    let parts = vec![
        JointPart {
            name: "a".into(),
            game: a.clone(),
            demos: da.clone(),
            ties: Vec::new(),
        },
        JointPart {
            name: "b".into(),
            game: b.clone(),
            demos: db.clone(),
            ties: Vec::new(),
        },
    ];
    let ties = shared_ties(&parts, &["goal.weight".to_string()]).unwrap();
    assert_eq!(ties.len(), 1);
    assert_eq!(ties[0].copies.len(), 7, "every robot of both games");
    let stacked: Vec<Vec<f64>> = start(&a, &[]).into_iter().chain(start(&b, &[])).collect();
    let mut theta = stacked;
    let v = 1.3;
    set_tie(&mut theta, &ties[0], v);
    let mut la = fd_learner(&a, da);
    let mut lb = fd_learner(&b, db);
    let mut losses = |t: &[Vec<f64>]| -> Vec<f64> {
        let (x, sx) = la.loss(&t[..3]).unwrap();
        let (y, sy) = lb.loss(&t[3..]).unwrap();
        assert_eq!((sx, sy), (Status::Converged, Status::Converged));
        x.into_iter().chain(y).collect()
    };
    for mode in [GradientMode::Full, GradientMode::Local] {
        let s = LearnSettings {
            forward: tight(),
            mode,
            ..Default::default()
        };
        let mut joint = JointLearner::new(parts.clone(), &ties, s).unwrap();
        let e = joint.evaluate(&theta).unwrap();
        let fd = tied_fd(&theta, &ties[0], mode, &mut losses);
        assert_tied(&e.grads, &ties[0], fd, &format!("{mode}, two games"));
    }
}

/// Double integrators (on a path graph, or `complete`) whose goal weight (true value 1.0
/// for every robot of both games) is the learned shared parameter; the formation weight
/// stays at its true value.
fn shared_goal_game(m: usize, complete: bool) -> Game {
    let mut g = common::lq_game(m, 10);
    if complete {
        let pos: Vec<[f64; 2]> = g.robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
        g.graph = d3g::Graph::build(&d3g::GraphKind::Complete, m, &pos).unwrap();
    }
    for r in &mut g.robots {
        for p in &mut r.params {
            p.learnable = p.name == "goal.weight";
            if p.learnable {
                p.value = 1.0;
            }
        }
    }
    g
}

fn gauss_newton(iters: usize) -> LearnSettings {
    LearnSettings {
        forward: tight(),
        mode: GradientMode::Local,
        optimizer: OptimizerKind::GaussNewton,
        lr: 0.3,
        max_iters: iters,
        ..Default::default()
    }
}

/// Learns the goal weight of games `a` and `b` from noisy demonstrations (seed `seed`):
/// alone (each game with the weight tied over its own robots) and together (one unknown
/// across both games); returns (joint, a alone, b alone) and checks that every copy ends
/// equal and the joint loss dropped.
fn joint_and_alone(a: &Game, b: &Game, seed: u64) -> (f64, f64, f64) {
    let (da, db) = (demos(a, 2, 0.03, seed), demos(b, 2, 0.03, seed + 100));
    let alone = |g: &Game, d: &[Demo]| {
        let tie = Tie::all_learning(g, "goal.weight");
        let s = LearnSettings {
            ties: vec![tie.clone()],
            ..gauss_newton(30)
        };
        let init = start(g, std::slice::from_ref(&tie));
        let mut l = Learner::new(g, d.to_vec(), s).unwrap();
        let r = l.run(&init, &mut |_| true).unwrap();
        let (i, k) = tie.copies[0];
        for &(j, kk) in &tie.copies {
            assert_eq!(r.params[j][kk].to_bits(), r.params[i][k].to_bits());
        }
        r.params[i][k]
    };
    let (va, vb) = (alone(a, &da), alone(b, &db));
    let parts = vec![
        JointPart {
            name: "pair".into(),
            game: a.clone(),
            demos: da,
            ties: Vec::new(),
        },
        JointPart {
            name: "five".into(),
            game: b.clone(),
            demos: db,
            ties: Vec::new(),
        },
    ];
    let ties = shared_ties(&parts, &["goal.weight".to_string()]).unwrap();
    let mut joint = JointLearner::new(parts, &ties, gauss_newton(30)).unwrap();
    let mut init: Vec<Vec<f64>> = start(a, &[]).into_iter().chain(start(b, &[])).collect();
    set_tie(&mut init, &ties[0], 1.25);
    let r = joint.run(&init, &mut |_| true).unwrap();
    assert_eq!(joint.split(&r.params).len(), 2);
    let (i, k) = ties[0].copies[0];
    let v = r.params[i][k];
    for &(j, kk) in &ties[0].copies {
        assert_eq!(
            r.params[j][kk].to_bits(),
            v.to_bits(),
            "the copies stay equal"
        );
    }
    assert!(r.history.last().unwrap().total < r.history[0].total / 10.0);
    (v, va, vb)
}

/// Two games of different sizes and graphs (2 robots on a path, 5 on a complete graph), noisy
/// demonstrations (σ = 0.03) generated with the same true goal weight 1.0, over 6 noise
/// seeds: learned together, every run's shared value is within 2 % of the truth, and the
/// RMS error over the seeds is no larger than either game's learned alone.
#[test]
fn two_games_learned_together_recover_the_shared_parameter() {
    let (a, b) = (shared_goal_game(2, false), shared_goal_game(5, true));
    let mut sq = [0.0; 3];
    for seed in 0..6 {
        let (v, va, vb) = joint_and_alone(&a, &b, 20 + seed);
        eprintln!("seed {seed}: shared goal.weight joint {v:.6}, alone {va:.6} / {vb:.6}");
        assert!((v - 1.0).abs() <= 0.02, "joint {v}");
        for (s, x) in sq.iter_mut().zip([v, va, vb]) {
            *s += (x - 1.0).powi(2) / 6.0;
        }
    }
    let rms = sq.map(f64::sqrt);
    eprintln!(
        "RMS error: joint {:.2e}, alone {:.2e} / {:.2e}",
        rms[0], rms[1], rms[2]
    );
    assert!(
        rms[0] <= rms[1].min(rms[2]),
        "joint RMS {:.2e} not below both games alone ({:.2e}, {:.2e})",
        rms[0],
        rms[1],
        rms[2]
    );
}

fn bits(z: &[Vec<f64>]) -> Vec<u64> {
    z.iter().flatten().map(|v| v.to_bits()).collect()
}

/// Robots' agents (best-response + block-Jacobi, each robot its own copy, tie sums by
/// flooding) against the centralized learner with the same ties: bit for bit at every
/// iteration, and every tie's copies bit-identical in every record. The formation weight
/// is tied over robots 1 and 3, which are not neighbours on the path.
fn agents_equal_central(mode: GradientMode, optimizer: OptimizerKind) {
    let g = common::lq_game(4, 10);
    let ties = vec![
        Tie::all_learning(&g, "goal.weight"),
        Tie::by_name(&g, "formation.weight", "formation.weight", &[1, 3]).unwrap(),
    ];
    let d = demos(&g, 2, 0.01, 5);
    let init = start(&g, &ties);
    let s = LearnSettings {
        forward: ForwardSettings::for_solver(SolverKind::BestResponse),
        backward: BackwardSettings::for_solver(BackwardKind::BlockJacobi),
        mode,
        optimizer,
        lr: 0.05,
        max_iters: 5,
        ties: ties.clone(),
        ..Default::default()
    };
    let want = Learner::new(&g, d.clone(), s.clone())
        .unwrap()
        .run(&init, &mut |_| true)
        .unwrap();
    let got = learn_in_process(&g, &d, &init, &[], &s, &mut |_| true)
        .unwrap()
        .result;
    assert_eq!(want.history.len(), got.history.len());
    for (a, b) in want.history.iter().zip(&got.history) {
        assert_eq!(a.total.to_bits(), b.total.to_bits(), "iteration {}", a.iter);
        assert_eq!(bits(&a.params), bits(&b.params), "iteration {}", a.iter);
        assert_eq!(bits(&a.grads), bits(&b.grads), "iteration {}", a.iter);
        for tie in &ties {
            let (i, k) = tie.copies[0];
            for &(j, kk) in &tie.copies {
                assert_eq!(b.params[j][kk].to_bits(), b.params[i][k].to_bits());
            }
        }
    }
    assert_ne!(bits(&want.params), bits(&init), "learning moved");
}

#[test]
fn agents_with_ties_equal_the_central_learner_local_gauss_newton() {
    agents_equal_central(GradientMode::Local, OptimizerKind::GaussNewton);
}

#[test]
fn agents_with_ties_equal_the_central_learner_full_adam() {
    agents_equal_central(GradientMode::Full, OptimizerKind::Adam);
}

/// A tie is one unknown: Adam and gradient descent give every copy the same step, so a
/// tied run equals the run in which the copies start equal and receive the summed
/// gradient; and tying changes the learned values (it is not ignored).
#[test]
fn tied_copies_move_as_one() {
    let g = common::lq_game(3, 10);
    let tie = Tie::all_learning(&g, "goal.weight");
    let d = demos(&g, 2, 0.01, 9);
    let init = start(&g, std::slice::from_ref(&tie));
    for optimizer in [OptimizerKind::Gd, OptimizerKind::Adam] {
        let s = LearnSettings {
            forward: tight(),
            optimizer,
            lr: 0.02,
            max_iters: 4,
            ..Default::default()
        };
        let tied = LearnSettings {
            ties: vec![tie.clone()],
            ..s.clone()
        };
        let a = Learner::new(&g, d.clone(), tied)
            .unwrap()
            .run(&init, &mut |_| true)
            .unwrap();
        let b = Learner::new(&g, d.clone(), s)
            .unwrap()
            .run(&init, &mut |_| true)
            .unwrap();
        for &(i, k) in &tie.copies {
            assert_eq!(
                a.params[i][k].to_bits(),
                a.params[0][tie.copies[0].1].to_bits()
            );
        }
        assert_ne!(
            bits(&a.params),
            bits(&b.params),
            "{optimizer}: the tie changed nothing"
        );
    }
}

/// The library refuses a tie over a fixed parameter or with differing initial values.
#[test]
fn learner_refuses_bad_ties() {
    let g = common::lq_game(3, 10);
    let d = demos(&g, 1, 0.0, 1);
    let k = g.robots[0].param_index("control.weight").unwrap();
    let s = LearnSettings {
        ties: vec![Tie {
            name: "c".into(),
            copies: vec![(0, k), (1, k)],
        }],
        ..Default::default()
    };
    let err = Learner::new(&g, d.clone(), s).err().unwrap().to_string();
    assert!(err.contains("`control.weight` is not learnable"), "{err}");
    let tie = Tie::all_learning(&g, "goal.weight");
    let s = LearnSettings {
        ties: vec![tie],
        ..Default::default()
    };
    let init = g.thetas(); // true goal weights 1.0, 1.1, 1.2
    let err = Learner::new(&g, d, s)
        .unwrap()
        .run(&init, &mut |_| true)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("same initial value"), "{err}");
}

fn with_learning(extra: &str) -> String {
    let base = d3g::scenario::builtins()
        .into_iter()
        .find(|(n, _)| *n == "lq-formation")
        .unwrap()
        .1;
    format!("{base}{extra}")
}

fn refusal(extra: &str) -> (String, String) {
    let e = d3g::scenario::parse(&with_learning(extra), "t.toml")
        .err()
        .unwrap();
    (e.key, e.message)
}

#[test]
fn scenario_ties_parse_and_bad_ones_are_refused() {
    let sc = d3g::scenario::parse(
        &with_learning("tie = [\"formation.weight\", { param = \"goal.weight\", robots = [0, 2], name = \"g\" }]\n"),
        "t.toml",
    )
    .unwrap();
    let ties = &sc.learning.ties;
    assert_eq!(ties.len(), 2);
    assert_eq!(ties[0].robots(), vec![0, 1, 2, 3]);
    assert_eq!((ties[1].name.as_str(), ties[1].robots()), ("g", vec![0, 2]));
    let settings = d3g::pipeline::LearnOptions::default().settings(&sc);
    assert_eq!(&settings.ties, ties);

    let (key, msg) = refusal("tie = [\"formation.wieght\"]\n");
    assert_eq!(key, "learning.tie[0]");
    assert!(
        msg.contains("unknown parameter `formation.wieght`") && msg.contains("goal.weight"),
        "{msg}"
    );
    let (key, msg) = refusal("tie = [{ param = \"control.weight\", robots = [0, 1] }]\n");
    assert_eq!(key, "learning.tie[0]");
    assert!(
        msg.contains("robot 0's `control.weight` is not learnable"),
        "{msg}"
    );
    let (key, msg) = refusal("tie = [{ param = \"goal.weight\", robots = [0, 7] }]\n");
    assert_eq!(key, "learning.tie[0].robots[1]");
    assert!(msg.contains("out of range"), "{msg}");
    let (key, msg) = refusal(
        "tie = [\"goal.weight\", { param = \"goal.weight\", robots = [1], name = \"x\" }]\n",
    );
    assert_eq!(key, "learning.tie[1]");
    assert!(msg.contains("also in learning.tie[0]"), "{msg}");
    let (key, msg) = refusal("tie = [\"goal.weight\", \"goal.weight\"]\n");
    assert_eq!(key, "learning.tie[1]");
    assert!(msg.contains("already used"), "{msg}");
    let (key, msg) = refusal("tie = [{ param = \"goal.weight\", robot = [0] }]\n");
    assert_eq!(key, "learning.tie[0].robot");
    assert!(msg.contains("unknown key"), "{msg}");
    let (key, msg) = refusal("tie = [3]\n");
    assert_eq!(key, "learning.tie[0]");
    assert!(msg.contains("expected a parameter name"), "{msg}");
}

/// Differing initial values or bounds of the copies are refused, naming both robots.
#[test]
fn scenario_ties_with_conflicting_init_or_bounds_are_refused() {
    let text = with_learning("tie = [\"formation.weight\"]\n")
        .replacen(
            "slot = [0.8, 0.0]\n",
            "slot = [0.8, 0.0]\n\n[[robots.objective]]\nterm = \"formation\"\nweight = 1.0\nlearn = true\ninit = 2.0\n",
            1,
        );
    let e = d3g::scenario::parse(&text, "t.toml").err().unwrap();
    assert_eq!(e.key, "learning.tie[0]");
    assert!(
        e.message
            .contains("robot 0 starts `formation.weight` at 1.5, robot 1 at 2"),
        "{}",
        e.message
    );
    let text = with_learning("tie = [\"formation.weight\"]\n").replacen(
        "slot = [0.8, 0.0]\n",
        "slot = [0.8, 0.0]\n\n[[robots.objective]]\nterm = \"formation\"\nweight = 1.0\nlearn = true\ninit = 1.5\nlower = 0.1\n",
        1,
    );
    let e = d3g::scenario::parse(&text, "t.toml").err().unwrap();
    assert_eq!(e.key, "learning.tie[0]");
    assert!(e.message.contains("same bounds"), "{}", e.message);
}
