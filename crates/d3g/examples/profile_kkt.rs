use d3g::forward::{solve, ForwardSettings};
use d3g::kkt::{Kkt, Order};
use std::time::Instant;
fn main() {
    let sc = d3g::scenario::builtin("lq-formation").unwrap().unwrap();
    let game = sc.game;
    let layout = game.layout();
    let sol = solve(&game, &ForwardSettings::default(), None).unwrap();
    let mut kkt = Kkt::default();
    for order in [Order::Residual, Order::Full] {
        let t = Instant::now();
        for _ in 0..100 {
            kkt.evaluate(&game, &layout, &sol.z, order);
        }
        println!("{order:?}: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    }
    let (rows, cols) = kkt.pattern(&game, &layout);
    for sn in [false, true] {
        let t = Instant::now();
        let mut lu = d3g::linalg::SparseLu::with_variant(layout.total, &rows, &cols, sn).unwrap();
        println!(
            "supernodal {sn}: symbolic: {:.3} ms (n = {}, entries = {})",
            t.elapsed().as_secs_f64() * 1e3,
            layout.total,
            rows.len()
        );
        let mut vals = Vec::new();
        kkt.values(&mut vals);
        let t = Instant::now();
        for _ in 0..100 {
            lu.factor(&vals).unwrap();
        }
        println!("  numeric LU: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
        let mut b = vec![1.0; layout.total];
        let t = Instant::now();
        for _ in 0..100 {
            lu.solve_in_place(&mut b).unwrap();
        }
        println!("  solve: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    }
    let t = Instant::now();
    for _ in 0..20 {
        solve(&game, &ForwardSettings::default(), Some(&sol.z)).unwrap();
    }
    println!("warm solve: {:.3} ms", t.elapsed().as_secs_f64() * 50.0);
}
