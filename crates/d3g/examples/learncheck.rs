#[path = "../tests/common/mod.rs"]
mod common;
use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, Learner, OptimizerKind};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt: OptimizerKind = args
        .get(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(OptimizerKind::Adam);
    let mode: GradientMode = args
        .get(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(GradientMode::Full);
    let lr: f64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(0.05);
    let iters: usize = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(200);
    let noise: f64 = args.get(5).map(|s| s.parse().unwrap()).unwrap_or(0.0);
    let which = args.get(6).cloned().unwrap_or("lq".into());
    let truth = if which == "lq" {
        common::lq_game(3, 20)
    } else {
        common::unicycle_game(20)
    };
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 2,
            perturbation: 0.2,
            noise,
            seed: 3,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let init: Vec<Vec<f64>> = truth
        .robots
        .iter()
        .map(|r| {
            r.params
                .iter()
                .map(|p| if p.learnable { p.value * 1.5 } else { p.value })
                .collect()
        })
        .collect();
    let s = LearnSettings {
        mode,
        optimizer: opt,
        lr,
        max_iters: iters,
        ..Default::default()
    };
    let mut l = Learner::new(&truth, demos, s).unwrap();
    let t = std::time::Instant::now();
    let res = l
        .run(&init, &mut |r| {
            if r.iter % 20 == 0 {
                println!(
                    "{} {:.3e} fw {:.4} bw {:.4}",
                    r.iter, r.total, r.forward_seconds, r.backward_seconds
                );
            }
            true
        })
        .unwrap();
    println!(
        "stop {:?} after {} records in {:.2}s",
        res.stop,
        res.history.len(),
        t.elapsed().as_secs_f64()
    );
    let first = res.history[0].total;
    let last = res.history.last().unwrap().total;
    println!("loss {first:.3e} -> {last:.3e} drop {:.2e}", first / last);
    let mut worst: f64 = 0.0;
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            if p.learnable {
                let e = (res.params[i][k] - p.value).abs() / p.value.abs();
                worst = worst.max(e);
                if i == 0 {
                    println!(
                        "  {} true {} learned {:.6}",
                        p.name, p.value, res.params[i][k]
                    );
                }
            }
        }
    }
    println!("worst rel param error {worst:.2e}");
}
