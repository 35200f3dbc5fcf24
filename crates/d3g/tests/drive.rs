//! The receding-horizon drive: time consistency of the open-loop equilibrium (no noise,
//! shrinking horizon: the executed motion is the step-0 plan), noise and mismatch
//! rejected by re-planning, and a lost robot that the others go around.

use d3g::drive::{drive, DriveOptions, HorizonRule, Kill, PlantOptions, Replanner};
use d3g::scenario;

fn game(name: &str) -> d3g::Game {
    scenario::builtin(name).unwrap().unwrap().game
}

/// Largest difference between the executed states and the step-0 plan's.
fn plan_gap(run: &d3g::drive::DriveRun) -> f64 {
    let mut gap = 0.0f64;
    for (ex, plan) in run.executed.iter().zip(&run.plan) {
        for (a, b) in ex.states.iter().zip(&plan.states) {
            for (x, y) in a.iter().zip(b) {
                gap = gap.max((x - y).abs());
            }
        }
    }
    gap
}

#[test]
fn without_noise_a_shrinking_horizon_executes_the_open_loop_equilibrium() {
    // Open-loop Nash equilibria are time consistent: the tail of the step-0 equilibrium
    // solves the game from any state on it. Tolerance: the solves stop at ‖K‖∞ ≤ 1e-10;
    // the states then agree to about that times the conditioning.
    let g = game("unicycle-crossing");
    for replanner in [Replanner::Newton, Replanner::BestResponse] {
        let opts = DriveOptions {
            replanner,
            horizon: HorizonRule::Shrinking,
            plant: PlantOptions::exact(),
            tol: 1e-10,
            park: false,
            ..DriveOptions::default()
        };
        let run = drive(&g, &opts).unwrap();
        assert_eq!(run.metrics.steps, g.horizon);
        assert_eq!(
            run.metrics.misses, 0,
            "{replanner}: {:?}",
            run.metrics.executed.robots
        );
        let gap = plan_gap(&run);
        assert!(
            gap < 1e-6,
            "{replanner}: executed differs from the plan by {gap:e}"
        );
        // Every later re-plan starts at its solution: few rounds.
        assert!(run.metrics.rounds_per_step < 20.0 || replanner == Replanner::Newton);
    }
}

#[test]
fn re_planning_rejects_noise_and_mismatch_that_the_open_loop_plan_does_not() {
    // 1 cm of process noise per step and a 10 % slower acceleration: the swap's Burgers
    // re-planning over 30 steps reach their goals (5 cm) until the run stops, the step-0
    // plan played open loop does not.
    let g = game("swap");
    let opts = DriveOptions {
        replanner: Replanner::BestResponse,
        horizon: HorizonRule::Fixed(30),
        plant: PlantOptions {
            noise: 0.01,
            mismatch: 0.1,
            seed: 4,
            ..PlantOptions::default()
        },
        ..DriveOptions::default()
    };
    let run = drive(&g, &opts).unwrap();
    let m = &run.metrics;
    let (worst, open) = m.worst_final_errors();
    assert!(m.executed.all_goals_reached, "{:?}", m.executed.robots);
    assert_eq!(m.executed.collisions, 0);
    assert!(worst <= 0.05, "worst final error {worst}");
    assert!(
        open >= 3.0 * worst,
        "open loop {open} vs closed loop {worst}"
    );
}

#[test]
fn a_killed_robot_is_an_obstacle_the_others_go_around() {
    let g = game("swap");
    let opts = DriveOptions {
        replanner: Replanner::BestResponse,
        horizon: HorizonRule::Fixed(30),
        kills: vec![Kill { robot: 2, step: 20 }],
        plant: PlantOptions {
            noise: 0.01,
            seed: 1,
            ..PlantOptions::default()
        },
        ..DriveOptions::default()
    };
    let run = drive(&g, &opts).unwrap();
    let m = &run.metrics;
    assert_eq!(m.lost.len(), 1);
    assert_eq!((m.lost[0].robot, m.lost[0].step), (2, 20));
    // Robot 2 stays where it stopped, in the robots' path (the plan crossed there).
    let held = &run.executed[2].states;
    assert_eq!(held[20], *held.last().unwrap());
    assert!(run
        .records
        .iter()
        .any(|r| r.robot == 2 && r.status == "lost"));
    assert_eq!(
        m.executed.collisions, 0,
        "min clearance {:?}",
        m.executed.min_clearance
    );
    for r in &m.executed.robots {
        if r.robot != 2 {
            assert!(
                r.goal_reached,
                "robot {} ends {} m from its goal",
                r.robot, r.final_goal_error
            );
        }
    }
    assert!(m.executed.all_goals_reached);
}

#[test]
fn bad_options_are_refused_with_the_flag_named() {
    let g = game("swap");
    let bad = |o: DriveOptions| drive(&g, &o).unwrap_err().0;
    assert!(bad(DriveOptions {
        horizon: HorizonRule::Fixed(500),
        ..DriveOptions::default()
    })
    .contains("--horizon"));
    assert!(bad(DriveOptions {
        budget_ms: Some(0.0),
        ..DriveOptions::default()
    })
    .contains("--budget-ms"));
    assert!(bad(DriveOptions {
        kills: vec![Kill {
            robot: 0,
            step: 999
        }],
        ..DriveOptions::default()
    })
    .contains("--kill"));
    assert!(bad(DriveOptions {
        kills: vec![Kill { robot: 9, step: 1 }],
        ..DriveOptions::default()
    })
    .contains("robots 0..5"));
    assert!("0".parse::<HorizonRule>().is_err());
    assert!("2-20".parse::<Kill>().is_err());
}
