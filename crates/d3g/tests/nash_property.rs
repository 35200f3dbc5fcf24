//! The `newton` solution of a nonlinear game is an open-loop Nash equilibrium: no robot can
//! lower its own cost by changing its controls while its neighbours keep their trajectories.
//!
//! Each robot's best response is recomputed independently of the library's KKT code: its
//! states are rolled out with `DynModel::step_f64`, its cost is summed from
//! `DynTerm::feature_f64` here, and the cost is minimised by BFGS on central-difference
//! gradients with an Armijo line search, from the equilibrium controls and from perturbed
//! controls.

use d3g::cost::{Agent, Collision, Control, Coupling, Goal, Obstacle, ObstacleTerm, TermContext};
use d3g::forward::{solve, ForwardSettings, Solution, SolverKind, Status, Sweep};
use d3g::model::builtin;
use d3g::{Game, Graph, GraphKind, Robot};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// Largest relative cost improvement a best response may find over the equilibrium.
const REL_IMPROVEMENT: f64 = 1e-6;
/// Largest allowed difference of best-response (solver) and newton states.
const STATE_AGREE: f64 = 1e-6;

/// Four unicycles on two pairs of opposing lanes 0.35 m apart: robots 0 and 1 (and 2 and
/// 3) drive head-on past each other, inside each other's collision support, and past two
/// obstacles; collision barriers between all pairs (complete graph). Starts at rest.
fn lanes_game() -> Game {
    let lane = 0.35;
    let starts: [[f64; 2]; 4] = [[0.0, 0.0], [1.6, lane], [0.0, 1.3], [1.5, 1.3 + lane]];
    let goals: [[f64; 2]; 4] = [
        [1.6, 0.1],
        [0.0, lane + 0.05],
        [1.5, 1.2],
        [0.0, 1.35 + lane],
    ];
    let mut robots = Vec::new();
    for i in 0..4 {
        let heading = (goals[i][1] - starts[i][1]).atan2(goals[i][0] - starts[i][0]);
        let x0 = vec![starts[i][0], starts[i][1], heading, 0.0];
        let mut r = Robot::new(builtin("unicycle").unwrap(), x0, goals[i]);
        r.add_term(Arc::new(Goal), 0.5, Some(8.0));
        r.add_term(Arc::new(Control::default()), 0.3, None);
        let c = r.add_term(
            Arc::new(Collision {
                from_footprint: true,
            }),
            0.01,
            None,
        );
        let ci = r.terms[c].params[0];
        r.params[ci].value = 0.3; // margin: support radius 0.3 + 2·0.141 = 0.583 m
        let o = r.add_term(Arc::new(ObstacleTerm), 0.01, None);
        let oi = r.terms[o].params[0];
        r.params[oi].value = 0.4;
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon: 30,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Complete, 4, &pos).unwrap(),
        robots,
        obstacles: vec![
            Obstacle {
                center: [0.8, 0.85],
                radius: 0.15,
            },
            Obstacle {
                center: [1.0, -0.45],
                radius: 0.1,
            },
        ],
    }
}

/// Robot i's cost J_i with its own states rolled out from `u` (stacked u^0..u^{T-1}) and
/// the other robots' states fixed to `others[j]` (x_j^0..x_j^T).
fn best_response_cost(game: &Game, i: usize, u: &[f64], others: &[Vec<Vec<f64>>]) -> f64 {
    let robot = &game.robots[i];
    let (n, m) = (robot.n(), robot.m());
    let p: Vec<f64> = robot
        .model_params
        .iter()
        .map(|&k| robot.params[k].value)
        .collect();
    let mut xs = vec![robot.x0.clone()];
    for t in 0..game.horizon {
        let mut next = vec![0.0; n];
        robot
            .model
            .step_f64(&xs[t], &u[t * m..(t + 1) * m], &p, game.dt, &mut next);
        xs.push(next);
    }
    let mut total = 0.0;
    for (t, x) in xs.iter().enumerate() {
        let terminal = t == game.horizon;
        let ut: &[f64] = if terminal {
            &[]
        } else {
            &u[t * m..(t + 1) * m]
        };
        for inst in &robot.terms {
            let term = inst.term.as_ref();
            if terminal && !term.has_terminal() {
                continue;
            }
            let w = robot.params[if terminal {
                inst.terminal_weight
            } else {
                inst.weight
            }]
            .value;
            let tp: Vec<f64> = inst.params.iter().map(|&k| robot.params[k].value).collect();
            let me = Agent {
                x,
                u: if term.uses_control() { ut } else { &[] },
                kin: robot.model.kin_f64(x),
            };
            let ctx = |other: Option<&Robot>| TermContext {
                t,
                horizon: game.horizon,
                terminal,
                dt: game.dt,
                goal: robot.goal,
                slot: robot.slot,
                other_slot: other.map_or([0.0; 2], |o| o.slot),
                radius: robot.model.footprint().radius(),
                other_radius: other.map_or(0.0, |o| o.model.footprint().radius()),
                obstacles: &game.obstacles,
            };
            match term.coupling() {
                Coupling::Own => {
                    let c = ctx(None);
                    if term.active(&c) {
                        total += w * term.feature_f64(&c, &me, &[], &tp);
                    }
                }
                Coupling::Neighbours => {
                    for &j in game.graph.neighbours(i) {
                        let rj = &game.robots[j];
                        let c = ctx(Some(rj));
                        if term.active(&c) {
                            let xj = &others[j][t];
                            let o = Agent {
                                x: xj,
                                u: &[],
                                kin: rj.model.kin_f64(xj),
                            };
                            total += w * term.feature_f64(&c, &me, std::slice::from_ref(&o), &tp);
                        }
                    }
                }
                Coupling::Group => {
                    let c = ctx(None);
                    if term.active(&c) {
                        let nb: Vec<Agent<f64>> = game
                            .graph
                            .neighbours(i)
                            .iter()
                            .map(|&j| Agent {
                                x: &others[j][t],
                                u: &[],
                                kin: game.robots[j].model.kin_f64(&others[j][t]),
                            })
                            .collect();
                        total += w * term.feature_f64(&c, &me, &nb, &tp);
                    }
                }
            }
        }
    }
    total
}

fn fd_gradient(f: &impl Fn(&[f64]) -> f64, u: &[f64]) -> Vec<f64> {
    let h = 1e-6;
    let mut v = u.to_vec();
    (0..u.len())
        .map(|k| {
            v[k] = u[k] + h;
            let fp = f(&v);
            v[k] = u[k] - h;
            let fm = f(&v);
            v[k] = u[k];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `max(a, b)`, with NaN counting as infinitely large (so that it fails every tolerance).
fn nan_max(a: f64, b: f64) -> f64 {
    if b.is_nan() {
        f64::INFINITY
    } else {
        a.max(b)
    }
}

fn inf_norm(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, x| nan_max(m, x.abs()))
}

/// BFGS with central-difference gradients and Armijo backtracking; stops when the gradient
/// is below `gtol`, when no step decreases the cost, or when three successive steps lower
/// it by less than 1e-15 relative (the level of the finite-difference noise). Returns the minimiser, its cost and the
/// iterations used.
fn bfgs(
    f: impl Fn(&[f64]) -> f64,
    start: &[f64],
    gtol: f64,
    max_iters: usize,
) -> (Vec<f64>, f64, usize) {
    let nv = start.len();
    let mut x = start.to_vec();
    let mut fx = f(&x);
    assert!(fx.is_finite(), "BFGS start must have a finite cost");
    let mut g = fd_gradient(&f, &x);
    let mut hinv = vec![0.0; nv * nv];
    for k in 0..nv {
        hinv[k * nv + k] = 1.0;
    }
    let mut first = true;
    let mut stagnant = 0;
    for it in 0..max_iters {
        if inf_norm(&g) <= gtol {
            return (x, fx, it);
        }
        let d: Vec<f64> = (0..nv)
            .map(|r| -dot(&hinv[r * nv..(r + 1) * nv], &g))
            .collect();
        let slope = dot(&g, &d);
        let (d, slope) = if slope < 0.0 {
            (d, slope)
        } else {
            (g.iter().map(|v| -v).collect(), -dot(&g, &g))
        };
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..60 {
            let xn: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + alpha * b).collect();
            let fxn = f(&xn);
            if fxn.is_finite() && fxn <= fx + 1e-4 * alpha * slope {
                accepted = Some((xn, fxn));
                break;
            }
            alpha *= 0.5;
        }
        let Some((xn, fxn)) = accepted else {
            return (x, fx, it);
        };
        let gn = fd_gradient(&f, &xn);
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-14 {
            if first {
                // Scale the initial inverse Hessian by sᵀy / yᵀy.
                let scale = sy / dot(&y, &y);
                hinv.iter_mut().for_each(|v| *v *= scale);
                first = false;
            }
            let hy: Vec<f64> = (0..nv)
                .map(|r| dot(&hinv[r * nv..(r + 1) * nv], &y))
                .collect();
            let yhy = dot(&y, &hy);
            let rho = 1.0 / sy;
            for r in 0..nv {
                for c in 0..nv {
                    hinv[r * nv + c] += -rho * (hy[r] * s[c] + s[r] * hy[c])
                        + (rho * rho * yhy + rho) * s[r] * s[c];
                }
            }
        }
        stagnant = if fx - fxn <= 1e-15 * fx.abs() {
            stagnant + 1
        } else {
            0
        };
        x = xn;
        fx = fxn;
        g = gn;
        if stagnant >= 3 {
            return (x, fx, it + 1);
        }
    }
    (x, fx, max_iters)
}

fn newton_solution(game: &Game) -> Solution {
    let sol =
        solve(game, &ForwardSettings::for_solver(SolverKind::Newton), None).expect("valid game");
    println!(
        "newton: status {}, {} iterations, residual {:.2e}, costs {:?}",
        sol.status, sol.iterations, sol.residual, sol.costs
    );
    sol
}

/// Minimum pairwise distance and minimum obstacle clearance along the solution.
fn clearances(game: &Game, sol: &Solution) -> (f64, f64) {
    let xs: Vec<Vec<Vec<f64>>> = (0..game.robots.len())
        .map(|i| sol.states(game, i))
        .collect();
    let (mut pair, mut obst) = (f64::INFINITY, f64::INFINITY);
    for t in 0..=game.horizon {
        for a in 0..xs.len() {
            for b in a + 1..xs.len() {
                pair = pair.min((xs[a][t][0] - xs[b][t][0]).hypot(xs[a][t][1] - xs[b][t][1]));
            }
            for o in &game.obstacles {
                let d = (xs[a][t][0] - o.center[0]).hypot(xs[a][t][1] - o.center[1])
                    - o.radius
                    - game.robots[a].radius();
                obst = obst.min(d);
            }
        }
    }
    (pair, obst)
}

#[test]
fn newton_equilibrium_is_a_nash_equilibrium() {
    let game = lanes_game();
    let sol = newton_solution(&game);
    assert_eq!(sol.status, Status::Converged, "newton: {}", sol.status);
    assert!(
        sol.residual <= 1e-9,
        "newton residual {:e} > 1e-9",
        sol.residual
    );
    // Newton and chord steps (cheap steps with the last factors) together.
    assert!(
        sol.iterations <= 12,
        "newton took {} > 12 iterations",
        sol.iterations
    );
    let (pair, obst) = clearances(&game, &sol);
    println!("min pairwise distance {pair:.3} m, min obstacle clearance {obst:.3} m");
    // The barriers shape the equilibrium: some pair comes within the collision support
    // (0.3 + 2·0.141 m) and some robot within the obstacle support (0.4 m).
    assert!(
        pair < 0.583 && obst < 0.4,
        "barriers inactive at the equilibrium: {pair}, {obst}"
    );

    let m = game.robots.len();
    let states: Vec<Vec<Vec<f64>>> = (0..m).map(|i| sol.states(&game, i)).collect();
    let mut rng = StdRng::seed_from_u64(99);
    for i in 0..m {
        let u_eq: Vec<f64> = sol.controls(&game, i).into_iter().flatten().collect();
        let cost = |u: &[f64]| best_response_cost(&game, i, u, &states);
        let j_eq = cost(&u_eq);
        // Own cost bookkeeping agrees with the library's J_i.
        assert!(
            (j_eq - sol.costs[i]).abs() <= 1e-9 * j_eq.abs().max(1.0),
            "robot {i}: J_i recomputed {j_eq} vs solution {}",
            sol.costs[i]
        );
        // First-order optimality by finite differences of the rolled-out cost.
        let g = fd_gradient(&cost, &u_eq);
        let gmax = inf_norm(&g);
        assert!(
            gmax <= 1e-6,
            "robot {i}: |dJ_i/du_i|∞ = {gmax:e} > 1e-6 at the equilibrium"
        );
        // Best response from the equilibrium and from perturbed starts.
        for (label, scale) in [
            ("equilibrium", 0.0),
            ("perturbed 0.2", 0.2),
            ("perturbed 0.5", 0.5),
        ] {
            let start: Vec<f64> = u_eq
                .iter()
                .map(|u| u + scale * rng.gen_range(-1.0..1.0))
                .collect();
            let (u_br, j_br, iters) = bfgs(cost, &start, 1e-8, 2000);
            let improvement = (j_eq - j_br) / j_eq.abs();
            let du = u_br
                .iter()
                .zip(&u_eq)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, nan_max);
            println!(
                "robot {i} from {label}: start J {:.6}, best response J {j_br:.9} vs J_eq {j_eq:.9} \
                 (relative improvement {improvement:.2e}) after {iters} BFGS iterations, max |Δu| {du:.2e}",
                cost(&start)
            );
            assert!(
                improvement <= REL_IMPROVEMENT,
                "robot {i} from {label}: best response improves J_i by {improvement:e} > {REL_IMPROVEMENT:e} relative"
            );
            assert!(
                du <= 1e-5,
                "robot {i} from {label}: best response controls differ by {du:e} > 1e-5"
            );
            if scale > 0.0 {
                // The optimiser has teeth: from a perturbed start it finds the improvement.
                let gain = (cost(&start) - j_br) / j_br.abs();
                assert!(gain > 1e-3, "robot {i} from {label}: perturbed start only {gain:e} worse (degenerate check)");
            }
        }
    }
}

/// `max |Δx|` over every robot's states of two solutions of `game` (NaN wins).
fn max_state_difference(game: &Game, a: &Solution, b: &Solution) -> f64 {
    let mut e: f64 = 0.0;
    for i in 0..game.robots.len() {
        for (x, y) in a.states(game, i).iter().zip(b.states(game, i)) {
            for (p, q) in x.iter().zip(&y) {
                e = nan_max(e, (p - q).abs());
            }
        }
    }
    e
}

#[test]
fn best_response_solver_agrees_with_newton() {
    best_response_agrees_with_newton(Sweep::Jacobi);
}

/// The colored sweep (robots respond one colour class after the other, each evaluating its
/// rows only before its response and after the round) reaches the same equilibrium.
#[test]
fn colored_best_response_agrees_with_newton() {
    best_response_agrees_with_newton(Sweep::Colored);
}

fn best_response_agrees_with_newton(sweep: Sweep) {
    let game = lanes_game();
    let newton = newton_solution(&game);
    assert_eq!(newton.status, Status::Converged);
    let mut s = ForwardSettings::for_solver(SolverKind::BestResponse).with_sweep(sweep);
    s.best_response.tol = 1e-10;
    let br = solve(&game, &s, None).unwrap();
    println!(
        "best-response ({sweep:?}): status {}, {} rounds, residual {:.2e}",
        br.status, br.iterations, br.residual
    );
    assert_eq!(
        br.status,
        Status::Converged,
        "best-response: {} after {} rounds",
        br.status,
        br.iterations
    );
    let e = max_state_difference(&game, &newton, &br);
    println!("best-response vs newton: max |Δx| = {e:.2e}");
    assert!(
        e <= STATE_AGREE,
        "best-response and newton states differ by {e:e} > {STATE_AGREE:e}"
    );
}

/// A learner's next solve: the parameters moved 0.3 % and the solve starts from the last
/// equilibrium. There best-response's chord steps contract far more than they must, so
/// most skip their trial evaluation (trusted steps); it still reaches newton's equilibrium
/// of the moved game.
#[test]
fn warm_best_response_with_trusted_chord_steps_agrees_with_newton() {
    let mut game = lanes_game();
    let before = newton_solution(&game);
    assert_eq!(before.status, Status::Converged);
    for p in game.robots.iter_mut().flat_map(|r| r.params.iter_mut()) {
        p.value *= 1.003;
    }
    let newton = solve(
        &game,
        &ForwardSettings::for_solver(SolverKind::Newton),
        Some(&before.z),
    )
    .unwrap();
    assert_eq!(newton.status, Status::Converged);
    let mut s = ForwardSettings::for_solver(SolverKind::BestResponse);
    s.best_response.tol = 1e-10;
    let br = solve(&game, &s, Some(&before.z)).unwrap();
    assert_eq!(
        br.status,
        Status::Converged,
        "after {} rounds",
        br.iterations
    );
    assert!(br.residual <= 1e-10, "residual {:e}", br.residual);
    let e = max_state_difference(&game, &newton, &br);
    println!(
        "warm best-response: {} rounds; vs newton max |Δx| = {e:.2e}",
        br.iterations
    );
    assert!(e <= STATE_AGREE, "states differ by {e:e} > {STATE_AGREE:e}");
    // The parameters did move the equilibrium (the comparison is not of two starts).
    let moved = max_state_difference(&game, &before, &newton);
    assert!(
        moved > 100.0 * STATE_AGREE,
        "equilibrium moved only {moved:e}"
    );
}

#[test]
fn gradient_play_agrees_with_newton_with_a_smaller_step() {
    let game = lanes_game();
    let newton = newton_solution(&game);
    assert_eq!(newton.status, Status::Converged);
    // The automatic step 1/(1.2 ρ) is estimated at the cold start, where the robots are at
    // rest and no barrier is active yet; the barriers' curvature along the way is larger,
    // so take 0.3 of it.
    let kappa = 0.3 * d3g::forward::estimate_kappa(&game, &d3g::forward::cold_start(&game));
    let mut s = ForwardSettings::for_solver(SolverKind::GradientPlay);
    s.gradient_play.kappa = Some(kappa);
    s.gradient_play.max_iters = 20_000;
    let gp = solve(&game, &s, None).unwrap();
    println!(
        "gradient-play (κ = {kappa:.4}): status {}, {} iterations, residual {:.2e}",
        gp.status, gp.iterations, gp.residual
    );
    assert_eq!(
        gp.status,
        Status::Converged,
        "gradient-play: {} after {} iterations",
        gp.status,
        gp.iterations
    );
    let mut e: f64 = 0.0;
    for i in 0..game.robots.len() {
        for (a, b) in newton.states(&game, i).iter().zip(gp.states(&game, i)) {
            for (p, q) in a.iter().zip(&b) {
                e = nan_max(e, (p - q).abs());
            }
        }
    }
    println!("gradient-play vs newton: max |Δx| = {e:.2e}");
    assert!(
        e <= STATE_AGREE,
        "gradient-play and newton states differ by {e:e} > {STATE_AGREE:e}"
    );
}
