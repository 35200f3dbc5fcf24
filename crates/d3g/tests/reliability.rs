//! Reliability of the library around the maths: failed learning steps are taken back,
//! sizes are checked before allocating, infeasible starts are named.

use d3g::forward::{solve, ForwardSettings, Status};
use d3g::learn::driver::{run_counted, LoopSettings, Objective, MAX_HALVINGS};
use d3g::learn::{Evaluation, GradientDescent, Rejection, StepRule, Theta};
use d3g::scenario::builtin;
use d3g::GameError;

/// L(θ) = Σ (θ − 1)² over the learnable parameters; the "forward solve" diverges where
/// some learnable θ exceeds `limit`.
struct Bowl {
    limit: f64,
    evaluations: Vec<Vec<Vec<f64>>>,
}

impl Objective for Bowl {
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        self.evaluations.push(theta.values().to_vec());
        let mut e = Evaluation::zero(theta);
        for &(i, k) in theta.columns() {
            let v = theta.values()[i][k];
            e.losses[i] += (v - 1.0).powi(2);
            e.grads[i][k] = 2.0 * (v - 1.0);
            if v > self.limit {
                e.forward_status = Status::Diverged;
                e.losses[i] = f64::NAN;
            }
        }
        Ok(e)
    }
}

fn theta_at(v: f64) -> Theta {
    let game = builtin("lq-formation").unwrap().unwrap().game;
    let mut theta = Theta::from_game(&game);
    let mut values = theta.values().to_vec();
    for &(i, k) in theta.columns() {
        values[i][k] = v;
    }
    theta.set_values(&values);
    theta
}

fn settings(lr: f64, iters: usize) -> LoopSettings {
    with_rule(lr, iters, StepRule::Safe)
}

fn with_rule(lr: f64, iters: usize, step_rule: StepRule) -> LoopSettings {
    LoopSettings {
        lr,
        max_iters: iters,
        loss_tol: 0.0,
        param_tol: 0.0,
        loss_stall: 0.0,
        step_rule,
    }
}

#[test]
fn a_step_that_breaks_the_solver_is_halved_back() {
    // Plain rule. From θ = 0.5 with lr 3: θ − 3·2(θ − 1) = 3.5 > limit 2 → rejected;
    // halved: 2.0 ok (its loss 1 per parameter, above 0.25 at 0.5, is taken).
    let mut obj = Bowl {
        limit: 2.0,
        evaluations: Vec::new(),
    };
    let (res, rejected) = run_counted(
        &mut obj,
        theta_at(0.5),
        &mut GradientDescent,
        &with_rule(3.0, 1, StepRule::Plain),
        &mut |_| true,
    )
    .unwrap();
    assert_eq!(rejected, 1);
    assert_eq!(res.rejections, vec![Rejection::SolverFailure]);
    assert_eq!(res.history.len(), 2);
    assert!(res.history.iter().all(|r| r.total.is_finite()));
    assert_ne!(res.history[0].total, res.history[1].total);
    assert!(res.params.iter().flatten().all(|v| *v <= 2.0));
}

#[test]
fn the_safe_rule_also_halves_a_step_that_raises_the_loss() {
    // As above, under the safe rule: 3.5 breaks the solve; 2.0 raises the loss from 0.25
    // to 1 per parameter (refused); 1.25 lowers it to 0.0625 (taken).
    let mut obj = Bowl {
        limit: 2.0,
        evaluations: Vec::new(),
    };
    let (res, rejected) = run_counted(
        &mut obj,
        theta_at(0.5),
        &mut GradientDescent,
        &settings(3.0, 1),
        &mut |_| true,
    )
    .unwrap();
    assert_eq!(rejected, 2);
    assert_eq!(
        res.rejections,
        vec![Rejection::SolverFailure, Rejection::LossIncrease]
    );
    assert_eq!(res.stop, d3g::learn::StopReason::MaxIterations);
    assert!(res.history[1].total < res.history[0].total);
    assert!(res
        .params
        .iter()
        .flatten()
        .zip(theta_at(1.25).values().iter().flatten())
        .all(|(a, b)| a == b));
}

#[test]
fn a_loop_that_cannot_go_on_stops_with_the_last_good_parameters() {
    // Every step from θ = 1.9 with lr 1e300 jumps far past the limit; halving 4 times
    // does not bring it back: stop at θ = 1.9.
    let mut obj = Bowl {
        limit: 2.0,
        evaluations: Vec::new(),
    };
    let (res, rejected) = run_counted(
        &mut obj,
        theta_at(0.5),
        &mut GradientDescent,
        &settings(1e300, 10),
        &mut |_| true,
    )
    .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::SolverFailure);
    assert_eq!(rejected, MAX_HALVINGS + 1);
    assert_eq!(res.history.len(), 1, "no record of a failed evaluation");
    let theta0 = theta_at(0.5);
    assert_eq!(res.params, theta0.values().to_vec());
}

#[test]
fn huge_horizons_are_refused_with_the_estimate() {
    for horizon in [1_000_000_000usize, i64::MAX as usize, usize::MAX] {
        let mut game = builtin("lq-formation").unwrap().unwrap().game;
        game.horizon = horizon;
        let err = solve(&game, &ForwardSettings::default(), None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("horizon = {horizon}")) && err.contains("memory limit"),
            "{err}"
        );
    }
}

#[test]
fn robots_at_one_point_with_a_collision_term_are_named() {
    let sc = builtin("swap").unwrap().unwrap();
    let mut game = sc.game.clone();
    let has_collision = game.robots[0]
        .terms
        .iter()
        .any(|t| t.term.name() == "collision");
    assert!(has_collision, "swap has a collision term");
    let j = game.graph.neighbours(0)[0];
    game.robots[j].x0 = game.robots[0].x0.clone();
    let err = solve(&game, &ForwardSettings::default(), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("robots 0 and {j} start")) && err.contains("collision radius"),
        "{err}"
    );
}

#[test]
fn a_start_inside_an_obstacle_is_named() {
    let sc = builtin("formation-gap").unwrap().unwrap();
    let mut game = sc.game.clone();
    let i = (0..game.robots.len())
        .find(|&i| {
            game.robots[i]
                .terms
                .iter()
                .any(|t| t.term.name() == "obstacle")
        })
        .expect("formation-gap has an obstacle term");
    let c = game.obstacles[2].center;
    game.robots[i].x0[0] = c[0];
    game.robots[i].x0[1] = c[1] + 0.01;
    let err = solve(&game, &ForwardSettings::default(), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("robot {i} starts inside obstacle 2")) && err.contains("0.0100 m"),
        "{err}"
    );
}

#[test]
fn a_non_finite_roll_out_is_named() {
    let mut game = builtin("lq-formation").unwrap().unwrap().game;
    game.robots[1].x0[2] = 1e308;
    let err = solve(&game, &ForwardSettings::default(), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("robot 1") && err.contains("not finite"),
        "{err}"
    );
}

#[test]
fn an_empty_robot_list_is_called_so() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenarios/lq-formation.toml"
    ))
    .unwrap();
    let (head, tail) = text.split_at(text.find("[[robots]]").unwrap());
    let learning = &tail[tail.find("[learning]").unwrap()..];
    // At the top level: "an empty list".
    let top = head.replacen("horizon = 50", "robots = []\nhorizon = 50", 1) + learning;
    let err = d3g::scenario::parse(&top, "s.toml")
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("robots") && err.contains("empty list"),
        "{err}"
    );
    // Below the last [[objective]] header it belongs to that entry: say so.
    let below = format!("{head}robots = []\n\n{learning}");
    let err = d3g::scenario::parse(&below, "s.toml")
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("found `objective[2].robots`"), "{err}");
}

/// lq-formation with every cost weight multiplied by `factor`.
fn scaled_lq(factor: f64) -> d3g::Game {
    let mut game = builtin("lq-formation").unwrap().unwrap().game;
    for r in &mut game.robots {
        let mut idx: Vec<usize> = r
            .terms
            .iter()
            .flat_map(|t| [t.weight, t.terminal_weight])
            .collect();
        idx.sort_unstable();
        idx.dedup();
        for k in idx {
            let p = &mut r.params[k];
            p.value *= factor;
            p.upper = p.upper.max(p.value);
        }
    }
    game
}

#[test]
fn exact_lq_games_with_large_weights_converge() {
    // Reference: the unscaled game. Multiplying every cost by one factor leaves the Nash
    // equilibrium (each robot's minimiser) unchanged, so the trajectories must agree.
    let reference = solve(&scaled_lq(1.0), &ForwardSettings::default(), None).unwrap();
    let ref_game = scaled_lq(1.0);
    let ref_traj = d3g::trajectory::from_unknowns(&ref_game, &reference.z);
    for factor in [1e6, 1e12] {
        let game = scaled_lq(factor);
        let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
        assert!(
            // Converged (not max_iterations) within 3 iterations: the exact LQ step, then
            // the rounding floor once a step no longer halves ‖K‖ (docs/maths.md §5).
            sol.status.is_converged() && sol.iterations <= 3,
            "weights ×{factor}: {} after {} iterations, ||K|| = {:e}",
            sol.status,
            sol.iterations,
            sol.residual
        );
        let traj = d3g::trajectory::from_unknowns(&game, &sol.z);
        let mut err = 0.0f64;
        for (a, b) in traj.iter().zip(&ref_traj) {
            let pairs = a.states.iter().chain(&a.controls).flatten();
            let refs = b.states.iter().chain(&b.controls).flatten();
            for (x, y) in pairs.zip(refs) {
                err = err.max((x - y).abs());
            }
        }
        // Tolerance 1e-8 (states of order 1): the rounding left by weights ×1e12 is 1e-14
        // relative to the KKT entries.
        assert!(
            err <= 1e-8,
            "weights ×{factor}: trajectories differ by {err:e}"
        );
    }
}

/// A loss that does not depend on θ, with a gradient that does not vanish: the parameters
/// keep moving and the loss stays flat.
struct Flat;

impl Objective for Flat {
    fn evaluate_at(&mut self, theta: &Theta) -> Result<Evaluation, GameError> {
        let mut e = Evaluation::zero(theta);
        for &(i, k) in theta.columns() {
            e.losses[i] = 1.0;
            e.grads[i][k] = 1e-3;
        }
        Ok(e)
    }
}

#[test]
fn a_converging_run_stops_by_the_default_parameter_change_rule() {
    // gd with lr 0.25 on (θ − 1)²: θ − 1 halves every step (contraction ρ = 0.5), so the
    // rest of the path after a step of c is c; the rule stops once 2c ≤ 1e-6.
    let mut obj = Bowl {
        limit: f64::INFINITY,
        evaluations: Vec::new(),
    };
    let s = LoopSettings {
        param_tol: d3g::learn::DEFAULT_PARAM_TOL,
        loss_stall: d3g::learn::DEFAULT_LOSS_STALL,
        ..settings(0.25, 200)
    };
    let (res, rejected) = run_counted(
        &mut obj,
        theta_at(0.5),
        &mut GradientDescent,
        &s,
        &mut |_| true,
    )
    .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::ParameterChange);
    assert_eq!(rejected, 0);
    // 0.5 · 2^-n ≤ 1e-6 / 2 from n = 20 on (steps of 0.5 · 2^-n, relative to θ ≈ 1).
    assert!(res.history.len() <= 23, "{} records", res.history.len());
    assert!(res
        .params
        .iter()
        .flatten()
        .zip(theta_at(0.5).values().iter().flatten())
        .all(|(&learned, &start)| start != 0.5 || (learned - 1.0).abs() <= 1e-6));
}

#[test]
fn a_flat_loss_stops_by_the_loss_stagnation_rule() {
    let s = LoopSettings {
        loss_stall: d3g::learn::DEFAULT_LOSS_STALL,
        ..settings(1.0, 200)
    };
    let (res, _) = run_counted(
        &mut Flat,
        theta_at(0.5),
        &mut GradientDescent,
        &s,
        &mut |_| true,
    )
    .unwrap();
    assert_eq!(res.stop, d3g::learn::StopReason::LossStagnation);
    assert_eq!(res.history.len(), d3g::learn::driver::STALL_WINDOW + 1);
}

#[test]
fn the_parameter_change_rule_waits_for_a_slow_contraction() {
    use d3g::learn::driver::settled;
    // First step: the step itself.
    assert!(settled(5e-7, None, 1e-6));
    // ρ = 0.5: the rest is 2c.
    assert!(settled(4e-7, Some(8e-7), 1e-6));
    assert!(!settled(6e-7, Some(1.2e-6), 1e-6));
    // ρ = 0.99: small steps, but 100 of them still to come.
    assert!(!settled(5e-7, Some(5.05e-7), 1e-6));
    // Not contracting, or NaN: never.
    assert!(!settled(5e-7, Some(5e-7), 1e-6));
    assert!(!settled(f64::NAN, Some(1.0), 1e-6));
    // Tolerance 0: only a step that moves nothing.
    assert!(settled(0.0, Some(1e-3), 0.0));
    assert!(!settled(1e-300, None, 0.0));
}
