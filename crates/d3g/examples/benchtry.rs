use d3g::forward::SolverKind;
fn main() {
    for m in [3, 6, 12, 24, 48] {
        for s in SolverKind::ALL {
            let r = d3g::bench::forward_solve(
                "unicycle",
                m,
                50,
                s,
                if s == SolverKind::GradientPlay {
                    5000
                } else {
                    2000
                },
                1,
            );
            println!(
                "{} m={} {:.4}s it {} {} res {:.1e}",
                r.solver, m, r.time.median, r.iterations, r.status, r.residual
            );
        }
    }
}
