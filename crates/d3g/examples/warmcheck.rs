use d3g::forward::{solve, ForwardSettings};
use std::time::Instant;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let sc = d3g::scenario::parse(&text, &path).unwrap();
    let mut game = sc.game;
    let t = Instant::now();
    let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
    println!(
        "cold: {} {} its {:.3}s",
        sol.status,
        sol.iterations,
        t.elapsed().as_secs_f64()
    );
    for f in [1.001, 1.01, 1.05] {
        let th: Vec<Vec<f64>> = game
            .thetas()
            .iter()
            .map(|v| v.iter().map(|x| x * f).collect())
            .collect();
        let mut g2 = game.clone();
        g2.set_thetas(&th);
        let t = Instant::now();
        let s2 = solve(&g2, &ForwardSettings::default(), Some(&sol.z)).unwrap();
        println!(
            "warm x{f}: {} {} its {:.3}s",
            s2.status,
            s2.iterations,
            t.elapsed().as_secs_f64()
        );
    }
    let layout = game.layout();
    let mut kkt = d3g::kkt::Kkt::default();
    for order in [d3g::kkt::Order::Residual, d3g::kkt::Order::Full] {
        let t = Instant::now();
        for _ in 0..20 {
            kkt.evaluate(&game, &layout, &sol.z, order);
        }
        println!("{order:?}: {:.3} ms", t.elapsed().as_secs_f64() * 50.0);
    }
    let (rows, cols) = kkt.pattern(&game, &layout);
    let mut lu = d3g::linalg::SparseLu::new(layout.total, &rows, &cols).unwrap();
    let mut vals = Vec::new();
    kkt.values(&mut vals);
    let t = Instant::now();
    for _ in 0..20 {
        lu.factor(&vals).unwrap();
    }
    println!(
        "LU: {:.3} ms (n {}, entries {})",
        t.elapsed().as_secs_f64() * 50.0,
        layout.total,
        rows.len()
    );
    let _ = &mut game;
}
