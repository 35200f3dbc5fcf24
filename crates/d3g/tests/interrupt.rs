//! A requested stop (`d3g::interrupt`) ends the newton solver and the learning loop early.
//!
//! The flag is process-global, so everything is one test in its own binary: no other test
//! runs beside it to see the flag set.

use d3g::forward::{self, ForwardSettings, SolverKind, Status};
use d3g::interrupt;
use d3g::learn::StopReason;
use d3g::pipeline::{self, DemoOptions, DemoSource, LearnOptions};
use std::time::{Duration, Instant};

#[test]
fn a_requested_stop_ends_newton_and_learning_early() {
    let sc = d3g::scenario::builtin("lq-formation").unwrap().unwrap();
    let newton = ForwardSettings::for_solver(SolverKind::Newton);
    interrupt::clear();

    // Requested before the solve: newton stops at its first iteration.
    interrupt::request();
    let sol = forward::solve(&sc.game, &newton, None).unwrap();
    assert_eq!(sol.status, Status::Interrupted);
    assert_eq!(sol.status.name(), "interrupted");
    assert!(!sol.status.is_converged());
    assert_eq!(sol.iterations, 0);
    interrupt::clear();
    assert!(forward::solve(&sc.game, &newton, None)
        .unwrap()
        .status
        .is_converged());

    // Requested from another thread during a solve that would not end by itself (a
    // tolerance no iterate meets, and no iteration limit to speak of): newton, its
    // stall recovery included, returns soon after.
    // (`swap`: a cold solve that takes many iterations; lq-formation now reaches its
    // rounding floor within the 300 ms.)
    let swap = d3g::scenario::builtin("swap").unwrap().unwrap();
    let endless = newton
        .clone()
        .with_tol(1e-300)
        .with_max_iters(usize::MAX / 2);
    let (sol, late) = std::thread::scope(|s| {
        let asked = s.spawn(|| {
            std::thread::sleep(Duration::from_millis(50));
            interrupt::request();
            Instant::now()
        });
        let sol = forward::solve(&swap.game, &endless, None).unwrap();
        let done = Instant::now();
        (sol, done - asked.join().unwrap())
    });
    interrupt::clear();
    assert_eq!(sol.status, Status::Interrupted);
    assert!(
        late < Duration::from_secs(2),
        "stopped {late:?} after the request"
    );

    // The learning loop: a request during iteration 2 ends it there, the iteration
    // recorded, with StopReason::Interrupted.
    let demos = pipeline::generate_demos(
        &sc,
        &DemoOptions {
            count: Some(1),
            ..Default::default()
        }
        .spec(&sc),
    )
    .unwrap();
    let settings = LearnOptions {
        iters: Some(50),
        ..Default::default()
    }
    .settings(&sc);
    let learned = pipeline::learn(
        &sc,
        "builtin:lq-formation",
        demos,
        DemoSource::default(),
        &settings,
        &mut |rec| {
            if rec.iter == 2 {
                interrupt::request();
            }
            true
        },
    )
    .unwrap();
    interrupt::clear();
    assert_eq!(learned.result.stop, StopReason::Interrupted);
    assert_eq!(learned.result.history.len(), 3);
    assert_eq!(learned.record.stop, "interrupted");
}
