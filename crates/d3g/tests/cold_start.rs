//! Cold starts robot by robot: each robot's start is computed from its own data only (an
//! agent that cannot see the other robots' parameters gets the same start, bit for bit),
//! the models' own starts do what they say (a quadrotor at rest hovers in place; a
//! unicycle drives a straight line that reaches its goal at the end of the horizon) and a
//! straight line through an obstacle falls back to zero controls; newton from the cold start
//! does not creep.

use d3g::forward::{cold_start, model_cold_start, robot_cold_start, robot_model_start};
use d3g::game::Game;
use d3g::scenario;

fn bits(z: &[f64]) -> Vec<u64> {
    z.iter().map(|v| v.to_bits()).collect()
}

/// Robot i's view: its own parameters, NaN for everyone else's.
fn poisoned_for(game: &Game, i: usize) -> Game {
    let mut g = game.clone();
    for (j, r) in g.robots.iter_mut().enumerate() {
        if j != i {
            r.params.iter_mut().for_each(|p| p.value = f64::NAN);
        }
    }
    g
}

#[test]
fn every_robot_computes_its_start_from_its_own_data() {
    for (name, text) in scenario::builtins() {
        let game = scenario::parse(text, name).unwrap().game;
        let layout = game.layout();
        let (zero, model) = (cold_start(&game), model_cold_start(&game));
        for i in 0..game.robots.len() {
            let view = poisoned_for(&game, i);
            assert_eq!(
                bits(&robot_cold_start(&view, &layout, i)),
                bits(&zero[i]),
                "{name}: robot {i}'s zero start"
            );
            assert_eq!(
                bits(&robot_model_start(&view, &layout, i)),
                bits(&model[i]),
                "{name}: robot {i}'s model start"
            );
            assert!(model[i].iter().all(|v| v.is_finite()), "{name}: robot {i}");
        }
    }
}

fn one_robot(model: &str, x0: &str, goal: &str, extra: &str) -> Game {
    let text = format!(
        r#"
name = "one"
horizon = 40
dt = 0.1
[graph]
kind = "complete"
{extra}
[[objective]]
term = "goal"
weight = 1.0
[[objective]]
term = "control"
weight = 0.1
[[robots]]
model = "{model}"
x0 = {x0}
goal = {goal}
"#
    );
    scenario::parse(&text, "one.toml").unwrap().game
}

#[test]
fn a_quadrotor_at_rest_hovers_in_place_on_its_own_mass_and_gravity() {
    let game = one_robot(
        "planar_quadrotor",
        "[1.0, 2.0, 0.0, 0.0, 0.0, 0.0]",
        "[1.0, 7.0]",
        "[dynamics]\nmass = 1.3\ngravity = 10.0",
    );
    let layout = game.layout();
    let z = robot_model_start(&game, &layout, 0);
    for t in 0..game.horizon {
        let u = &z[layout.u(0, t)..layout.u(0, t) + 2];
        assert_eq!(u, &[6.5, 6.5], "t = {t}: m g / 2 per rotor");
        let x = &z[layout.x(0, t + 1)..layout.x(0, t + 1) + 6];
        for (k, (a, b)) in x.iter().zip(&game.robots[0].x0).enumerate() {
            assert!((a - b).abs() < 1e-12, "t = {}: x[{k}] = {a}, x0 {b}", t + 1);
        }
    }
}

#[test]
fn a_unicycle_drives_straight_to_its_goal_by_the_end_of_the_horizon() {
    // 1.2 m in 4 s at most 0.8 m/s: turns from heading 0 towards (0.6, 1.04) first.
    let game = one_robot("unicycle", "[0.0, 0.0, 0.0, 0.0]", "[0.6, 1.04]", "");
    let layout = game.layout();
    let z = robot_model_start(&game, &layout, 0);
    let end = &z[layout.x(0, game.horizon)..layout.x(0, game.horizon) + 2];
    let miss = (end[0] - 0.6).hypot(end[1] - 1.04);
    assert!(miss < 0.05, "ends {miss} m from the goal at {end:?}");
    // Every point lies near the straight line from x0 to the goal (< 0.1 m: it starts to
    // roll, slowly, while it still turns).
    for t in 1..=game.horizon {
        let p = &z[layout.x(0, t)..layout.x(0, t) + 2];
        let off = (p[0] * 1.04 - p[1] * 0.6).abs() / 0.6f64.hypot(1.04);
        assert!(off < 0.1, "t = {t}: {off} m off the line at {p:?}");
    }
}

#[test]
fn a_straight_line_through_an_obstacle_falls_back_to_zero_controls() {
    let obstacle = "[[obstacles]]\ncenter = [1.0, 0.0]\nradius = 0.2\n\
                    [[objective]]\nterm = \"obstacle\"\nweight = 1.0";
    let game = one_robot("unicycle", "[0.0, 0.0, 0.0, 0.0]", "[2.0, 0.0]", obstacle);
    let layout = game.layout();
    assert_eq!(
        bits(&robot_model_start(&game, &layout, 0)),
        bits(&robot_cold_start(&game, &layout, 0))
    );
    let free = one_robot("unicycle", "[0.0, 0.0, 0.0, 0.0]", "[2.0, 0.0]", "");
    assert_ne!(
        bits(&robot_model_start(&free, &layout, 0)),
        bits(&robot_cold_start(&free, &layout, 0)),
        "without the obstacle the robot drives"
    );
}

/// Newton's plain phase stops when `‖K‖` creeps (less than 1 % over 5 iterations) instead
/// of taking ever shorter steps until its line search fails: on the 6-Burger swap from the
/// cold start it crept for 120 iterations at `‖K‖₂ ≈ 24.3` before the best-response
/// warm-up and polish (152 iterations in all); the same warm-up now follows after 15.
#[test]
fn newton_does_not_creep_on_the_cold_swap() {
    use d3g::forward::{solve, ForwardSettings, SolverKind, Status};
    let game = scenario::builtin("swap").unwrap().unwrap().game;
    let s = ForwardSettings::for_solver(SolverKind::Newton);
    let sol = solve(&game, &s, None).unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!(sol.iterations <= 30, "{} newton iterations", sol.iterations);
}

#[test]
fn newton_follows_the_path_out_of_quad6s_common_mode_stall() {
    // bench/quad6.toml without its `inertia` line (the default 0.1): plain Newton stalls at
    // ‖K‖∞ ≈ 4.5e-2 where the whole team's sideways mode is nearly singular, the best-
    // response warm-up does not converge, and the arclength continuation reaches the
    // equilibrium (97 iterations through the proximal phase before it; 33 with a tangent
    // factorised at every step and plain Newton stopped by the creep rule alone; 19 with
    // secant predictors, the flat-residual stop and the path oriented against phase 1's
    // last step). The proximal phase found the same equilibrium: its costs are the
    // reference.
    use d3g::forward::{solve, ForwardSettings, SolverKind, Status};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../bench/quad6.toml");
    let text: String = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("inertia"))
        .map(|l| format!("{l}\n"))
        .collect();
    let game = scenario::parse(&text, "quad6 without inertia")
        .unwrap()
        .game;
    let sol = solve(
        &game,
        &ForwardSettings::for_solver(SolverKind::Newton),
        None,
    )
    .unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!(sol.iterations <= 20, "{} newton iterations", sol.iterations);
    let reference = [
        33.504452, 34.840577, 34.555078, 36.192373, 33.855459, 35.348004,
    ];
    for (i, (c, r)) in sol.costs.iter().zip(reference).enumerate() {
        assert!((c - r).abs() < 1e-5, "robot {i}: cost {c} vs {r}");
    }
}
