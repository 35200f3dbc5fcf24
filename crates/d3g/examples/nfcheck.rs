#[path = "../tests/common/mod.rs"]
mod common;
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::demo::{generate, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::learn::{GradientMode, LearnSettings, Learner};

fn main() {
    let m: usize = std::env::args()
        .nth(1)
        .unwrap_or("2".into())
        .parse()
        .unwrap();
    let t: usize = std::env::args()
        .nth(2)
        .unwrap_or("3".into())
        .parse()
        .unwrap();
    let rounds: usize = std::env::args()
        .nth(3)
        .unwrap_or("20000".into())
        .parse()
        .unwrap();
    let truth = if m == 0 {
        common::small_lq()
    } else {
        common::lq_game(m, t)
    };
    let demos = generate(
        &truth,
        &DemoSpec {
            count: 1,
            perturbation: 0.1,
            noise: 0.01,
            seed: 1,
        },
        &ForwardSettings::default(),
    )
    .unwrap();
    let theta: Vec<Vec<f64>> = truth
        .thetas()
        .iter()
        .map(|th| th.iter().map(|v| v * 1.3).collect())
        .collect();
    for kind in [
        BackwardKind::NetworkFlow,
        BackwardKind::NetworkFlowPlain,
        BackwardKind::Direct,
    ] {
        let mut s = LearnSettings {
            mode: GradientMode::Full,
            ..Default::default()
        };
        s.backward = BackwardSettings::for_solver(kind);
        s.backward.max_rounds = rounds;
        s.backward.tol = 1e-10;
        s.backward.delta = std::env::args().nth(4).map(|v| v.parse().unwrap());
        let mut l = Learner::new(&truth, demos.clone(), s).unwrap();
        let e = l.evaluate(&theta).unwrap();
        println!(
            "{kind}: status {} rounds {} res {:.2e} t {:.3}s grads {:?}",
            e.backward_status,
            e.backward_rounds,
            e.backward_residual,
            e.backward_seconds,
            &e.grads[0]
        );
    }
}
