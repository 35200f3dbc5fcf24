//! Learning cost weights from demonstrations with the library alone (no CLI): the loop
//! `d3g learn` runs, on a built-in scenario.
//!
//! Loads the built-in scenario (default `lq-formation`, or the name given as the first
//! argument), generates its noisy demonstrations from the true parameters, learns every
//! robot's learnable parameters from the scenario's initial guess (paper Algorithm 1) and
//! prints the loss and robot 0's true and learned values.
//! Run with `cargo run --release -p d3g --example learn_weights [scenario]`.

use d3g::backward::BackwardSettings;
use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{LearnSettings, Learner};

fn main() {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "lq-formation".into());
    let sc = d3g::scenario::builtin(&name)
        .expect("a built-in scenario name (see `d3g scenarios`)")
        .expect("built-in scenarios parse");
    let l = &sc.learning;
    let demos = generate(
        &sc.game,
        &DemoSpec {
            count: l.demos,
            noise: l.noise,
            seed: l.seed,
            perturbation: l.perturbation,
        },
        &ForwardSettings::for_solver(l.cold_solver),
    )
    .expect("demonstrations");
    let settings = LearnSettings {
        forward: ForwardSettings::for_solver(l.solver),
        backward: BackwardSettings::default(),
        mode: l.grad,
        optimizer: l.optimizer,
        lr: l.lr,
        max_iters: l.iters,
        ..Default::default()
    };
    let mut learner = Learner::new(&sc.game, demos, settings).expect("a learnable game");
    let t = std::time::Instant::now();
    let res = learner
        .run(&sc.init, &mut |rec| {
            if rec.iter % 20 == 0 {
                println!("iteration {:>4}: loss {:.3e}", rec.iter, rec.total);
            }
            true // keep going
        })
        .expect("learning");
    let first = res.history[0].total;
    let last = res.history.last().map_or(first, |r| r.total);
    println!(
        "{name}: stop {:?} after {} iterations in {:.2} s; loss {first:.3e} -> {last:.3e}",
        res.stop,
        res.history.len().saturating_sub(1),
        t.elapsed().as_secs_f64()
    );
    let robot = &sc.game.robots[0];
    for (k, p) in robot.params.iter().enumerate() {
        if p.learnable {
            println!(
                "robot 0 {}: true {} init {} learned {:.6}",
                p.name, p.value, sc.init[0][k], res.params[0][k]
            );
        }
    }
}
