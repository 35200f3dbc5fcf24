//! The three forward solvers against an independent reference on an LQ game.
//!
//! The reference is one dense LU solve of the game's KKT system, assembled here by hand from
//! the double integrator's exact discretisation `A_d = [[I, dt I], [0, I]]`,
//! `B_d = [[dt²/2 I], [dt I]]` and the quadratic cost matrices of the `goal`, `control` and
//! `formation` terms (formulas in `crates/d3g/src/cost/builtin.rs`, `docs/cost-terms.md`).

use d3g::cost::{Control, Formation, Goal};
use d3g::forward::{solve, ForwardSettings, SolverKind, Status};
use d3g::model::builtin;
use d3g::{Game, GameError, Graph, GraphKind, Robot};
use nalgebra::{DMatrix, DVector};
use std::sync::Arc;

/// Agreement required between every solver and the dense reference (states and controls).
const AGREE: f64 = 1e-8;

struct Weights {
    goal: f64,
    goal_terminal: f64,
    control: f64,
    formation: f64,
    formation_terminal: f64,
}

const W: Weights = Weights {
    goal: 0.4,
    goal_terminal: 6.0,
    control: 0.5,
    formation: 0.8,
    formation_terminal: 3.0,
};

/// `m` double integrators on a path graph 0-1-…-(m-1), starting on a line with velocities,
/// asked to reach goals while keeping formation slots that disagree with the goals.
fn lq_game(m: usize, horizon: usize, with_control: impl Fn(usize) -> bool) -> Game {
    let mut robots = Vec::new();
    for i in 0..m {
        let fi = i as f64;
        let x0 = vec![
            fi,
            0.1 * fi * fi,
            0.2 - 0.1 * fi,
            0.3 * (-1.0f64).powi(i as i32),
        ];
        let mut r = Robot::new(
            builtin("double_integrator").unwrap(),
            x0,
            [0.5 * fi + 0.3, 2.0 - 0.2 * fi],
        );
        r.slot = [0.8 * fi, 0.25 * (fi - 1.5).abs()];
        r.add_term(Arc::new(Goal), W.goal, Some(W.goal_terminal));
        if with_control(i) {
            r.add_term(Arc::new(Control::default()), W.control, None);
        }
        r.add_term(Arc::new(Formation), W.formation, Some(W.formation_terminal));
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Path, m, &pos).unwrap(),
        robots,
        obstacles: Vec::new(),
    }
}

/// Reference equilibrium: states `x_i^{0..T}` and controls `u_i^{0..T-1}` of every robot.
struct Reference {
    x: Vec<Vec<[f64; 4]>>,
    u: Vec<Vec<[f64; 2]>>,
}

/// Assembles the LQ game's KKT system by hand and solves it with one dense LU.
///
/// Unknowns of robot i, time-major: for t = 0..T-1 the block `(u^t, x^{t+1}, λ^{t+1})`
/// (2 + 4 + 4 entries). With `P = [I 0]` selecting the position and `d_ij = s_i − s_j`:
///
/// - `u^t`:   `2 w_c u^t + B_dᵀ λ^{t+1} = 0`
/// - `x^t`:   `2 w_g Pᵀ(P x_i^t − g_i) + 2 w_f Σ_j Pᵀ(P x_i^t − P x_j^t − d_ij) + A_dᵀ λ^{t+1} − λ^t = 0`
///   for t = 1..T-1, and at t = T the terminal weights and no `A_dᵀ λ^{T+1}`
/// - `λ^{t+1}`: `A_d x^t + B_d u^t − x^{t+1} = 0` (x^0 moves to the right-hand side)
fn dense_reference(game: &Game, wf_nbrs: &[Vec<usize>]) -> Reference {
    let m = game.robots.len();
    let tt = game.horizon;
    let dt = game.dt;
    let blk = 10;
    let per = tt * blk;
    let nz = m * per;
    let iu = |i: usize, t: usize| i * per + t * blk; // u_i^t, t = 0..T-1
    let ix = |i: usize, t: usize| i * per + (t - 1) * blk + 2; // x_i^t, t = 1..T
    let il = |i: usize, t: usize| i * per + (t - 1) * blk + 6; // λ_i^t, t = 1..T
    let ad = DMatrix::<f64>::from_row_slice(
        4,
        4,
        &[
            1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ],
    );
    let h = 0.5 * dt * dt;
    let bd = DMatrix::<f64>::from_row_slice(4, 2, &[h, 0.0, 0.0, h, dt, 0.0, 0.0, dt]);
    let mut a = DMatrix::<f64>::zeros(nz, nz);
    let mut b = DVector::<f64>::zeros(nz);
    for i in 0..m {
        let r = &game.robots[i];
        let x0 = DVector::from_column_slice(&r.x0);
        for t in 0..tt {
            // u rows
            for k in 0..2 {
                a[(iu(i, t) + k, iu(i, t) + k)] += 2.0 * W.control;
                for q in 0..4 {
                    a[(iu(i, t) + k, il(i, t + 1) + q)] += bd[(q, k)];
                }
            }
            // λ^{t+1} rows: A_d x^t + B_d u^t − x^{t+1} = 0
            for q in 0..4 {
                let row = il(i, t + 1) + q;
                for k in 0..2 {
                    a[(row, iu(i, t) + k)] += bd[(q, k)];
                }
                a[(row, ix(i, t + 1) + q)] -= 1.0;
                if t == 0 {
                    b[row] -= (&ad * &x0)[q];
                } else {
                    for p in 0..4 {
                        a[(row, ix(i, t) + p)] += ad[(q, p)];
                    }
                }
            }
        }
        // x rows, t = 1..T
        for t in 1..=tt {
            let terminal = t == tt;
            let (wg, wf) = if terminal {
                (W.goal_terminal, W.formation_terminal)
            } else {
                (W.goal, W.formation)
            };
            for q in 0..4 {
                let row = ix(i, t) + q;
                if q < 2 {
                    // goal: 2 w_g (p − g)
                    a[(row, ix(i, t) + q)] += 2.0 * wg;
                    b[row] += 2.0 * wg * r.goal[q];
                    // formation: 2 w_f Σ_j (p_i − p_j − (s_i − s_j))
                    for &j in &wf_nbrs[i] {
                        a[(row, ix(i, t) + q)] += 2.0 * wf;
                        a[(row, ix(j, t) + q)] -= 2.0 * wf;
                        b[row] += 2.0 * wf * (r.slot[q] - game.robots[j].slot[q]);
                    }
                }
                if !terminal {
                    for p in 0..4 {
                        a[(row, il(i, t + 1) + p)] += ad[(p, q)];
                    }
                }
                a[(row, il(i, t) + q)] -= 1.0;
            }
        }
    }
    let sol = a
        .clone()
        .lu()
        .solve(&b)
        .expect("hand-assembled LQ KKT matrix is singular");
    let res = (&a * &sol - &b).amax();
    assert!(
        res <= 1e-10 * b.amax().max(1.0),
        "dense LU residual {res:e} too large"
    );
    let x = (0..m)
        .map(|i| {
            let mut xs = vec![[
                game.robots[i].x0[0],
                game.robots[i].x0[1],
                game.robots[i].x0[2],
                game.robots[i].x0[3],
            ]];
            for t in 1..=tt {
                let o = ix(i, t);
                xs.push([sol[o], sol[o + 1], sol[o + 2], sol[o + 3]]);
            }
            xs
        })
        .collect();
    let u = (0..m)
        .map(|i| {
            (0..tt)
                .map(|t| [sol[iu(i, t)], sol[iu(i, t) + 1]])
                .collect()
        })
        .collect();
    Reference { x, u }
}

/// `max(a, b)`, with NaN counting as infinitely large (so that it fails every tolerance).
fn nan_max(a: f64, b: f64) -> f64 {
    if b.is_nan() {
        f64::INFINITY
    } else {
        a.max(b)
    }
}

/// Max abs difference of states and controls between a solution and the reference.
fn max_diff(game: &Game, sol: &d3g::forward::Solution, reference: &Reference) -> f64 {
    let mut e: f64 = 0.0;
    for i in 0..game.robots.len() {
        for (xs, xr) in sol.states(game, i).iter().zip(&reference.x[i]) {
            for (a, b) in xs.iter().zip(xr) {
                e = nan_max(e, (a - b).abs());
            }
        }
        for (us, ur) in sol.controls(game, i).iter().zip(&reference.u[i]) {
            for (a, b) in us.iter().zip(ur) {
                e = nan_max(e, (a - b).abs());
            }
        }
        assert_eq!(sol.states(game, i).len(), game.horizon + 1);
        assert_eq!(sol.controls(game, i).len(), game.horizon);
    }
    e
}

fn neighbours(game: &Game) -> Vec<Vec<usize>> {
    (0..game.robots.len())
        .map(|i| game.graph.neighbours(i).to_vec())
        .collect()
}

fn check_all_solvers(m: usize, horizon: usize) {
    let game = lq_game(m, horizon, |_| true);
    let nbrs = neighbours(&game);
    assert_eq!(nbrs[0], vec![1], "path graph");
    let reference = dense_reference(&game, &nbrs);
    // The reference is a non-trivial trajectory: the robots move by more than a metre.
    let travel = (reference.x[0][horizon][0] - reference.x[0][0][0])
        .hypot(reference.x[0][horizon][1] - reference.x[0][0][1]);
    assert!(
        travel > 0.5,
        "degenerate reference (robot 0 travels {travel} m)"
    );
    for kind in SolverKind::ALL {
        let mut s = ForwardSettings::for_solver(kind);
        match kind {
            SolverKind::Newton => {}
            // Jacobi rounds converge linearly; ask for a residual well below the agreement.
            SolverKind::BestResponse => s.best_response.tol = 1e-11,
            // Stops when the reduced gradient is below tol; the error in u is at most
            // ||∇²J⁻¹||·||g|| ≈ (1 / 2w_c)·√(T m_i m)·tol.
            SolverKind::GradientPlay => {
                s.gradient_play.tol = 1e-11;
                s.gradient_play.max_iters = 100_000;
            }
        }
        let sol = solve(&game, &s, None).expect("valid game");
        let e = max_diff(&game, &sol, &reference);
        println!(
            "LQ m={m} T={horizon} {kind}: status {}, {} iterations, residual {:.2e}, max |Δ| vs dense {e:.2e}",
            sol.status, sol.iterations, sol.residual
        );
        assert_eq!(
            sol.status,
            Status::Converged,
            "{kind} did not converge: {} after {} iterations",
            sol.status,
            sol.iterations
        );
        assert!(
            e <= AGREE,
            "{kind}: max |state/control − dense reference| = {e:e} > {AGREE:e}"
        );
        if kind == SolverKind::Newton {
            assert!(
                sol.residual <= 1e-9,
                "newton residual {:e} > 1e-9",
                sol.residual
            );
            assert!(
                sol.iterations <= 10,
                "newton took {} > 10 iterations on an LQ game",
                sol.iterations
            );
        }
    }
}

#[test]
fn all_solvers_agree_with_dense_kkt_solve_on_lq_game() {
    // Four robots, horizon 20: every solver including gradient play.
    check_all_solvers(4, 20);
}

#[test]
fn newton_and_best_response_agree_with_dense_kkt_solve_on_larger_lq_game() {
    let game = lq_game(6, 30, |_| true);
    let reference = dense_reference(&game, &neighbours(&game));
    for kind in [SolverKind::Newton, SolverKind::BestResponse] {
        let s = ForwardSettings::for_solver(kind).with_tol(if kind == SolverKind::Newton {
            1e-9
        } else {
            1e-11
        });
        let sol = solve(&game, &s, None).unwrap();
        let e = max_diff(&game, &sol, &reference);
        println!(
            "LQ m=6 T=30 {kind}: status {}, {} iterations, max |Δ| {e:.2e}",
            sol.status, sol.iterations
        );
        assert_eq!(sol.status, Status::Converged, "{kind}: {}", sol.status);
        assert!(e <= AGREE, "{kind}: max |Δ| = {e:e} > {AGREE:e}");
        if kind == SolverKind::Newton {
            assert!(
                sol.iterations <= 10 && sol.residual <= 1e-9,
                "newton: {} iterations, residual {:e}",
                sol.iterations,
                sol.residual
            );
        }
    }
}

#[test]
fn a_robot_without_control_cost_is_refused_before_solving() {
    let game = lq_game(4, 10, |i| i != 2);
    for kind in SolverKind::ALL {
        let r = solve(&game, &ForwardSettings::for_solver(kind), None);
        match r {
            Err(GameError::NotStrictlyConvex {
                robot,
                t,
                curvature,
            }) => {
                assert_eq!(robot, 2, "{kind}: wrong robot reported");
                assert!(
                    t < game.horizon,
                    "{kind}: t = {t} outside the running steps"
                );
                assert!(
                    curvature.is_finite() && curvature.abs() <= 1e-12,
                    "{kind}: curvature {curvature} should be ~0"
                );
            }
            Err(e) => panic!("{kind}: expected NotStrictlyConvex, got error {e}"),
            Ok(sol) => panic!(
                "{kind}: expected NotStrictlyConvex, got a solution with status {} and residual {}",
                sol.status, sol.residual
            ),
        }
    }
    // The same game with every control term present is accepted.
    assert!(solve(&lq_game(4, 10, |_| true), &ForwardSettings::default(), None).is_ok());
}
