#[path = "../tests/common/mod.rs"]
mod common;
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, Learner};

fn main() {
    let which = std::env::args().nth(1).unwrap_or("lq".into());
    let truth = if which == "lq" {
        common::lq_game(3, 15)
    } else {
        common::unicycle_game(15)
    };
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 2,
            perturbation: 0.1,
            noise: 0.01,
            seed: 1,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let mut theta = truth.thetas();
    for th in theta.iter_mut() {
        for v in th.iter_mut() {
            *v *= 1.3;
        }
    }
    for mode in [GradientMode::Full, GradientMode::Local] {
        for kind in BackwardKind::ALL {
            let mut s = LearnSettings {
                mode,
                ..Default::default()
            };
            s.backward = BackwardSettings::for_solver(kind);
            s.backward.max_rounds = 20_000;
            let mut l = Learner::new(&truth, demos.clone(), s).unwrap();
            let e = l.evaluate(&theta).unwrap();
            println!(
                "{mode} {kind}: status {} rounds {} res {:.2e} t {:.3}s grads {:?}",
                e.backward_status,
                e.backward_rounds,
                e.backward_residual,
                e.backward_seconds,
                &e.grads[0]
            );
        }
    }
    // FD of total loss / own loss
    let mut l = Learner::new(&truth, demos.clone(), LearnSettings::default()).unwrap();
    let h = 1e-6;
    for (i, r) in truth.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            if !p.learnable {
                continue;
            }
            let mut tp = theta.clone();
            tp[i][k] += h;
            let mut tm = theta.clone();
            tm[i][k] -= h;
            let (lp, _) = l.loss(&tp).unwrap();
            let (lm, _) = l.loss(&tm).unwrap();
            let full = (lp.iter().sum::<f64>() - lm.iter().sum::<f64>()) / (2.0 * h);
            let local = (lp[i] - lm[i]) / (2.0 * h);
            if i == 0 {
                println!(
                    "FD robot {i} {}: full {full:.10e} local {local:.10e}",
                    p.name
                );
            }
        }
    }
}
