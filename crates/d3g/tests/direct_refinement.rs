//! The `direct` backward solve with factors of another matrix in its workspace (newton's
//! last step, lent by the learner): iterative refinement must give what a fresh
//! factorisation gives, and factors too far from the matrix must be replaced, not used.

mod common;

use d3g::backward::{self, BackwardKind, BackwardSettings, BackwardWorkspace, Side};
use d3g::forward::{self, ForwardSettings, Status};
use d3g::kkt::{Kkt, Order};
use d3g::linalg::SparseLu;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Agreement with the fresh factorisation's solution, relative to the largest entry.
const TOL: f64 = 1e-10;

fn max_rel_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let scale = b.iter().flatten().fold(1e-300f64, |m, v| m.max(v.abs()));
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// The 12-step unicycle game, its equilibrium (newton, converged) and the KKT blocks
/// there: the system these tests solve.
fn system() -> (d3g::Game, forward::Solution, Kkt) {
    let game = common::unicycle_game(12);
    let layout = game.layout();
    let sol = forward::solve(&game, &ForwardSettings::default(), None).unwrap();
    assert_eq!(sol.status, Status::Converged);
    let mut kkt = Kkt::default();
    kkt.evaluate(&game, &layout, &sol.z, Order::Full);
    (game, sol, kkt)
}

/// `c` right-hand sides per robot, uniform in [−1, 1].
fn random_rhs(layout: &d3g::Layout, c: usize, rng: &mut StdRng) -> Vec<Vec<f64>> {
    (0..layout.n.len())
        .map(|i| {
            (0..layout.size(i) * c)
                .map(|_| rng.gen_range(-1.0..1.0))
                .collect()
        })
        .collect()
}

/// `A X = B` for the `c` columns `b` with the default `direct` settings and the
/// workspace `ws` (a new one: a fresh factorisation).
fn solve_forward(
    (game, kkt): (&d3g::Game, &Kkt),
    b: &[Vec<f64>],
    c: usize,
    settings: &BackwardSettings,
    ws: &mut BackwardWorkspace,
) -> (Vec<Vec<f64>>, backward::BackwardReport) {
    backward::solve(game, kkt, Side::Forward, b.to_vec(), c, settings, ws).unwrap()
}

/// A solve that converged with a residual as small as the fresh factorisation's own
/// (rounding level) and the fresh solution to [`TOL`].
fn assert_as_fresh(
    label: &str,
    (x, rep): (&[Vec<f64>], &backward::BackwardReport),
    (x_ref, rep_ref): (&[Vec<f64>], &backward::BackwardReport),
) {
    assert_eq!(rep.status, Status::Converged, "{label}");
    assert!(
        rep.residual <= 10.0 * rep_ref.residual.max(1e-14),
        "{label}: residual {:e} vs fresh {:e}",
        rep.residual,
        rep_ref.residual
    );
    let d = max_rel_diff(x, x_ref);
    assert!(d <= TOL, "{label}: differs from the fresh solve by {d:e}");
}

/// The joint LU factored at `z` moved by up to `delta` in every entry (the factors a
/// learner's `direct` finds at hand: those of a nearby point).
fn factors_near(game: &d3g::Game, z: &[Vec<f64>], delta: f64, rng: &mut StdRng) -> SparseLu {
    let layout = game.layout();
    let moved: Vec<Vec<f64>> = z
        .iter()
        .map(|zi| {
            zi.iter()
                .map(|v| v + delta * rng.gen_range(-1.0..1.0))
                .collect()
        })
        .collect();
    let mut other = Kkt::default();
    other.evaluate(game, &layout, &moved, Order::Jacobian);
    let (rows, cols) = other.pattern(game, &layout);
    let mut lu = SparseLu::joint(layout.total, &rows, &cols, &layout.stage_order()).unwrap();
    let mut vals = Vec::new();
    other.values(&mut vals);
    lu.factor(&vals).unwrap();
    lu
}

#[test]
fn refined_solves_with_nearby_factors_equal_fresh_ones() {
    let (game, sol, kkt) = system();
    let layout = game.layout();
    let settings = BackwardSettings::for_solver(BackwardKind::Direct);
    let mut rng = StdRng::seed_from_u64(3);
    // Refinement is always tried up to 2 right-hand sides (more only with factors of a
    // nearby matrix: see below).
    let c = 2;
    let rhs = random_rhs(&layout, c, &mut rng);
    let rhs1: Vec<Vec<f64>> = rhs.iter().map(|r| r[..r.len() / c].to_vec()).collect();
    for (side, b, cols) in [(Side::Forward, &rhs, c), (Side::Transposed, &rhs1, 1)] {
        let fresh = || {
            let mut ws = BackwardWorkspace::default();
            backward::solve(&game, &kkt, side, b.clone(), cols, &settings, &mut ws).unwrap()
        };
        let (x_ref, rep_ref) = fresh();
        assert_eq!(rep_ref.status, Status::Converged);
        // Factors of A at a perturbed point: near (as newton's last step) and far.
        for delta in [1e-7, 1e-4, 0.3] {
            let lu = factors_near(&game, &sol.z, delta, &mut rng);
            let mut ws = BackwardWorkspace::default();
            ws.global = Some(lu);
            let (x, rep) =
                backward::solve(&game, &kkt, side, b.clone(), cols, &settings, &mut ws).unwrap();
            let factored = ws.global.as_ref().unwrap().factorizations();
            // Near factors are refined (no new factorisation); far ones are replaced.
            if delta <= 1e-4 {
                assert_eq!(factored, 1, "{side:?} δ = {delta}: refined, not refactored");
            } else {
                assert_eq!(factored, 2, "{side:?} δ = {delta}: refactored");
            }
            assert_as_fresh(
                &format!("{side:?} δ = {delta}"),
                (&x, &rep),
                (&x_ref, &rep_ref),
            );
        }
    }
}

/// With more right-hand sides (the `local` gradient's one per parameter) refinement is
/// tried only when the matrix moved little from the factored one (`1e-5` of its largest
/// entry): factors of the matrix itself are refined, those of a matrix at a point moved
/// by 1e-2 are replaced by a fresh factorisation; both give the fresh solution.
#[test]
fn many_right_hand_sides_are_refined_only_with_factors_of_a_nearby_matrix() {
    let (game, sol, kkt) = system();
    let layout = game.layout();
    let settings = BackwardSettings::for_solver(BackwardKind::Direct);
    let mut rng = StdRng::seed_from_u64(5);
    let c = 9;
    let b = random_rhs(&layout, c, &mut rng);
    let (x_ref, rep_ref) = solve_forward(
        (&game, &kkt),
        &b,
        c,
        &settings,
        &mut BackwardWorkspace::default(),
    );
    assert_eq!(rep_ref.status, Status::Converged);
    for (delta, factorizations) in [(0.0, 1), (1e-2, 2)] {
        let lu = factors_near(&game, &sol.z, delta, &mut rng);
        let mut ws = BackwardWorkspace::default();
        ws.global = Some(lu);
        let (x, rep) = solve_forward((&game, &kkt), &b, c, &settings, &mut ws);
        assert_eq!(
            ws.global.as_ref().unwrap().factorizations(),
            factorizations,
            "δ = {delta}: refined (1) or factored anew (2)"
        );
        assert_as_fresh(&format!("δ = {delta}"), (&x, &rep), (&x_ref, &rep_ref));
    }
}

/// Factors of another pattern of the same size in the workspace (an identity's) are
/// replaced by the system's own, not compared or refined with: the fresh solution.
#[test]
fn factors_of_another_pattern_are_replaced() {
    let (game, _, kkt) = system();
    let layout = game.layout();
    let settings = BackwardSettings::for_solver(BackwardKind::Direct);
    let mut rng = StdRng::seed_from_u64(7);
    for c in [1, 9] {
        let b = random_rhs(&layout, c, &mut rng);
        let fresh = solve_forward(
            (&game, &kkt),
            &b,
            c,
            &settings,
            &mut BackwardWorkspace::default(),
        );
        let n = layout.total;
        let diagonal: Vec<usize> = (0..n).collect();
        let mut identity = SparseLu::joint(n, &diagonal, &diagonal, &diagonal).unwrap();
        identity.factor(&vec![1.0; n]).unwrap();
        let mut ws = BackwardWorkspace::default();
        ws.global = Some(identity);
        let (x, rep) =
            backward::solve(&game, &kkt, Side::Forward, b, c, &settings, &mut ws).unwrap();
        assert_ne!(
            ws.global.as_ref().unwrap().entries(),
            n,
            "{c} columns: replaced"
        );
        assert_as_fresh(&format!("{c} columns"), (&x, &rep), (&fresh.0, &fresh.1));
    }
}

/// Refinement of many right-hand sides stops at the backward's tolerance (the relative
/// residual the iterative solvers stop at): with `tol = 1e-6` it stops earlier, within
/// that tolerance; with the default (`1e-12`) it gives the fresh solution. Both keep the
/// factors of the nearby matrix.
#[test]
fn many_right_hand_sides_are_refined_to_the_backward_tolerance() {
    let (game, sol, kkt) = system();
    let layout = game.layout();
    let mut rng = StdRng::seed_from_u64(11);
    let c = 9;
    let b = random_rhs(&layout, c, &mut rng);
    let settings = BackwardSettings::for_solver(BackwardKind::Direct);
    let fresh = solve_forward(
        (&game, &kkt),
        &b,
        c,
        &settings,
        &mut BackwardWorkspace::default(),
    );
    let mut residuals = Vec::new();
    for tol in [1e-6, 1e-12] {
        let mut ws = BackwardWorkspace::default();
        // The same nearby factors for both tolerances.
        let near = factors_near(&game, &sol.z, 1e-6, &mut StdRng::seed_from_u64(13));
        ws.global = Some(near);
        let settings = BackwardSettings {
            tol,
            ..BackwardSettings::for_solver(BackwardKind::Direct)
        };
        let (x, rep) = solve_forward((&game, &kkt), &b, c, &settings, &mut ws);
        assert_eq!(rep.status, Status::Converged);
        assert_eq!(
            ws.global.as_ref().unwrap().factorizations(),
            1,
            "tol {tol}: refined"
        );
        assert!(
            rep.residual <= tol.max(1e-13),
            "tol {tol}: residual {:e}",
            rep.residual
        );
        let d = max_rel_diff(&x, &fresh.0);
        residuals.push((rep.residual, d));
    }
    assert!(
        residuals[1].1 <= TOL,
        "tol 1e-12 differs from fresh by {:e}",
        residuals[1].1
    );
    assert!(
        residuals[0].0 > residuals[1].0,
        "tol 1e-6 stopped earlier: {residuals:?}"
    );
}

/// A column already at the tolerance takes no refinement step: solved again with the same
/// matrix and the same columns but for the last four, the first five keep their bits (the
/// last solution is their start) and the four new ones are the fresh solution, from the
/// factors at hand.
#[test]
fn columns_at_the_tolerance_take_no_refinement_step() {
    let (game, _, kkt) = system();
    let layout = game.layout();
    let settings = BackwardSettings::for_solver(BackwardKind::Direct);
    let mut rng = StdRng::seed_from_u64(17);
    let c = 9;
    let b = random_rhs(&layout, c, &mut rng);
    let mut ws = BackwardWorkspace::default();
    let (x, _) = solve_forward((&game, &kkt), &b, c, &settings, &mut ws);
    // The same right-hand sides but for columns 5..9.
    let new = random_rhs(&layout, c, &mut rng);
    let b2: Vec<Vec<f64>> = b
        .iter()
        .zip(&new)
        .enumerate()
        .map(|(i, (old, new))| {
            let s = layout.size(i);
            let mut v = old[..5 * s].to_vec();
            v.extend_from_slice(&new[5 * s..]);
            v
        })
        .collect();
    let (x2, rep) = backward::solve(
        &game,
        &kkt,
        Side::Forward,
        b2.clone(),
        c,
        &settings,
        &mut ws,
    )
    .unwrap();
    assert_eq!(rep.status, Status::Converged);
    assert!(rep.residual <= settings.tol, "residual {:e}", rep.residual);
    assert_eq!(ws.global.as_ref().unwrap().factorizations(), 1, "refined");
    let fresh = backward::solve(
        &game,
        &kkt,
        Side::Forward,
        b2,
        c,
        &settings,
        &mut BackwardWorkspace::default(),
    )
    .unwrap();
    for i in 0..layout.n.len() {
        let s = layout.size(i);
        let changed = (0..5 * s).filter(|&k| x2[i][k] != x[i][k]).count();
        assert_eq!(changed, 0, "robot {i}: entries of the kept columns changed");
    }
    let d = max_rel_diff(&x2, &fresh.0);
    assert!(d <= TOL, "differs from the fresh solve by {d:e}");
}
