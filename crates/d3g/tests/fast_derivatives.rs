//! The fast derivative paths against the all-AD (hyper-dual) reference path.
//!
//! `Kkt::evaluate` uses the models' closed-form step derivatives and the term structure
//! (position-only slots without AD of the kinematics); `Kkt::evaluate_ad` differentiates
//! everything by hyper-dual numbers as before. Both must agree entry by entry on every
//! built-in model and term, for every `Order`, to 1e-10 in `|a − b| / max(1, |b|)` (they
//! differ only by rounding, ~1e-15 here).

use d3g::cost::{
    Collision, Control, Formation, FormationDistance, Goal, GoalPoint, Obstacle, ObstacleTerm,
    PayloadBalance, PayloadHeight, Speed, VelocityConsensus, Waypoint,
};
use d3g::kkt::{Kkt, Order, Triplets};
use d3g::model::{builtin, StepDerivatives, BUILTIN_MODELS};
use d3g::scalar::{jacobian, second_derivatives, HyperDual64, LocalDerivatives};
use d3g::scenario::TERM_NAMES;
use d3g::{Game, Graph, GraphKind, Robot};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// Agreement required between the fast and the AD path.
const TOL: f64 = 1e-10;

fn err(a: f64, b: f64) -> f64 {
    let e = (a - b).abs() / b.abs().max(1.0);
    if e.is_nan() {
        f64::INFINITY
    } else {
        e
    }
}

fn assert_close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    for (k, (&x, &y)) in a.iter().zip(b).enumerate() {
        let e = err(x, y);
        assert!(e <= TOL, "{what}[{k}]: fast {x} vs AD {y}: {e:e} > {TOL:e}");
    }
}

/// A point well inside every model's saturations, with non-default parameters.
fn model_point(name: &str, rng: &mut StdRng) -> (Vec<f64>, Vec<f64>) {
    match name {
        "planar_quadrotor" => (
            vec![
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-0.6..0.6),
                rng.gen_range(-1.0..1.0),
            ],
            vec![rng.gen_range(2.0..8.0), rng.gen_range(2.0..8.0)],
        ),
        "double_integrator" => (
            (0..4).map(|_| rng.gen_range(-2.0..2.0)).collect(),
            (0..2).map(|_| rng.gen_range(-1.0..1.0)).collect(),
        ),
        _ => (
            vec![
                rng.gen_range(-2.0..2.0),
                rng.gen_range(-2.0..2.0),
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-0.2..0.2),
            ],
            vec![rng.gen_range(-1.0..1.0), rng.gen_range(-1.5..1.5)],
        ),
    }
}

#[test]
fn closed_form_step_derivatives_match_ad_for_every_builtin_model() {
    let mut rng = StdRng::seed_from_u64(11);
    for name in BUILTIN_MODELS {
        let model = builtin(name).unwrap();
        let (n, m) = (model.state_names().len(), model.control_names().len());
        for _ in 0..20 {
            let (x, u) = model_point(name, &mut rng);
            let p: Vec<f64> = model
                .default_params()
                .iter()
                .map(|v| v * rng.gen_range(0.7..1.3))
                .collect();
            let lam: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let dt = 0.1;
            let mut fast = StepDerivatives::default();
            assert!(
                model.step_derivatives(&x, &u, &p, dt, Some(&lam), &mut fast),
                "{name}: built-in models have closed forms"
            );
            let at: Vec<f64> = x.iter().chain(&u).chain(&p).copied().collect();
            let (_, jac) = jacobian(&at, n, &mut Vec::new(), &mut Vec::new(), |v, o| {
                model.step_dual(&v[..n], &v[n..n + m], &v[n + m..], dt, o)
            });
            assert_close(&fast.jac, &jac, &format!("{name} ∂f/∂(x,u,p)"));
            let mut ad = LocalDerivatives::default();
            let mut out = vec![HyperDual64::from(0.0); n];
            second_derivatives(&at, n + m, &mut Vec::new(), &mut ad, |v| {
                let mut o = out.clone();
                model.step_hyper(&v[..n], &v[n..n + m], &v[n + m..], dt, &mut o);
                o.iter()
                    .zip(&lam)
                    .fold(HyperDual64::from(0.0), |acc, (&f, &l)| acc + f * l)
            });
            out.clear();
            assert_close(&fast.hess, &ad.hess, &format!("{name} λᵀ∇²f"));
        }
    }
}

/// The state components the models declare as their position and velocity are them
/// exactly (what lets the assembly differentiate position- and velocity-only terms with
/// respect to those two alone).
#[test]
fn declared_position_and_velocity_components_are_the_kinematics() {
    let mut rng = StdRng::seed_from_u64(5);
    for name in BUILTIN_MODELS {
        let model = builtin(name).unwrap();
        for _ in 0..20 {
            let (x, _) = model_point(name, &mut rng);
            let kin = model.kin_f64(&x);
            if let Some([a, b]) = model.position_indices() {
                assert_eq!(kin.pos, [x[a], x[b]], "{name}: position components");
            }
            if let Some([a, b]) = model.velocity_indices() {
                assert_eq!(kin.vel, [x[a], x[b]], "{name}: velocity components");
            }
        }
    }
    let declared = |n: &&str| builtin(n).unwrap().velocity_indices().is_some();
    assert!(
        BUILTIN_MODELS.iter().any(declared),
        "some model declares its velocity"
    );
}

/// Every built-in term (both collision variants, control with a reference) on `models`
/// (one robot each), complete graph, horizon 5, two obstacles, non-default parameters.
fn all_terms_game(models: &[&str]) -> (Game, Vec<&'static str>) {
    let mut robots = Vec::new();
    let mut names = Vec::new();
    for (i, name) in models.iter().enumerate() {
        let model = builtin(name).unwrap();
        let mut x0 = vec![0.0; model.state_names().len()];
        x0[0] = 0.1 + 0.35 * i as f64;
        x0[1] = 0.9 + 0.1 * (i % 2) as f64;
        let mut r = Robot::new(model, x0, [1.0 - 0.3 * i as f64, 1.1]);
        r.slot = [0.3 * i as f64, -0.1 * i as f64];
        let mut add = |r: &mut Robot, t: Arc<dyn d3g::cost::DynTerm>, w: f64, tw: Option<f64>| {
            names.push(d3g::cost::DynTerm::name(t.as_ref()).to_string());
            let k = r.add_term(t, w, tw);
            for (j, &p) in r.terms[k].params.clone().iter().enumerate() {
                r.params[p].value *= 1.0 + 0.1 * (j + 1) as f64;
            }
        };
        add(&mut r, Arc::new(Goal), 0.7, Some(4.0));
        add(&mut r, Arc::new(GoalPoint), 0.4, Some(2.0));
        add(
            &mut r,
            Arc::new(Control {
                reference: vec![0.3, -0.2],
            }),
            0.3,
            None,
        );
        add(&mut r, Arc::new(Speed), 0.2, Some(0.1));
        add(&mut r, Arc::new(Formation), 0.15, Some(0.5));
        add(&mut r, Arc::new(FormationDistance), 0.3, Some(0.6));
        add(&mut r, Arc::new(VelocityConsensus), 0.25, Some(0.1));
        add(
            &mut r,
            Arc::new(Collision {
                from_footprint: i % 2 == 1,
            }),
            0.05,
            Some(0.08),
        );
        add(&mut r, Arc::new(ObstacleTerm), 0.04, None);
        add(
            &mut r,
            Arc::new(Waypoint {
                points: vec![(2, [0.5, 0.6]), (5, [0.7, 0.9])],
            }),
            0.5,
            Some(0.2),
        );
        add(&mut r, Arc::new(PayloadBalance), 0.2, Some(0.3));
        add(&mut r, Arc::new(PayloadHeight), 0.01, Some(0.02));
        // Tether 0.9 m, clearance 0.3 m, support 0.6 m: the height barrier is always active.
        let h = r.terms.len() - 1;
        for (k, v) in [0.9, 0.3, 0.6].into_iter().enumerate() {
            let pk = r.terms[h].params[k];
            r.params[pk].value = v;
        }
        let mp = r.model_params.clone();
        for (j, p) in mp.into_iter().enumerate() {
            r.params[p].value *= 0.9 + 0.15 * j as f64;
        }
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    let game = Game {
        horizon: 5,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Complete, models.len(), &pos).unwrap(),
        robots,
        obstacles: vec![
            Obstacle {
                center: [0.6, 0.55],
                radius: 0.1,
            },
            Obstacle {
                center: [1.4, 0.2],
                radius: 0.15,
            },
        ],
    };
    let mut seen: Vec<&'static str> = TERM_NAMES
        .iter()
        .copied()
        .filter(|t| names.iter().any(|n| n == t))
        .collect();
    seen.dedup();
    (game, seen)
}

/// A random point: positions in a 0.8 m box, pairwise ≥ 0.2 m apart and ≥ 0.1 m from the
/// obstacles' rims (barriers active but finite), states inside the saturations, random
/// controls and co-states.
fn random_z(game: &Game, rng: &mut StdRng) -> Vec<Vec<f64>> {
    let layout = game.layout();
    let m = game.robots.len();
    let mut z: Vec<Vec<f64>> = (0..m).map(|i| vec![0.0; layout.size(i)]).collect();
    for t in 1..=game.horizon {
        let pos = loop {
            let pos: Vec<[f64; 2]> = (0..m)
                .map(|_| [rng.gen_range(0.1..0.9), rng.gen_range(0.2..1.0)])
                .collect();
            let pair_ok = (0..m).all(|a| {
                (a + 1..m).all(|b| (pos[a][0] - pos[b][0]).hypot(pos[a][1] - pos[b][1]) >= 0.2)
            });
            let obst_ok = (0..m).all(|a| {
                game.obstacles.iter().all(|o| {
                    (pos[a][0] - o.center[0]).hypot(pos[a][1] - o.center[1])
                        - o.radius
                        - game.robots[a].radius()
                        >= 0.1
                })
            });
            if pair_ok && obst_ok {
                break pos;
            }
        };
        for (i, zi) in z.iter_mut().enumerate() {
            let name = game.robots[i].model.name().to_string();
            let (mut x, _) = model_point(&name, rng);
            x[0] = pos[i][0];
            x[1] = pos[i][1];
            let o = layout.x(i, t);
            zi[o..o + x.len()].copy_from_slice(&x);
        }
    }
    for (i, zi) in z.iter_mut().enumerate() {
        let name = game.robots[i].model.name().to_string();
        for t in 0..game.horizon {
            let (_, u) = model_point(&name, rng);
            let o = layout.u(i, t);
            zi[o..o + u.len()].copy_from_slice(&u);
        }
        for v in &mut zi[layout.lambda(i, 1)..] {
            *v = rng.gen_range(-1.0..1.0);
        }
    }
    z
}

fn assert_same_triplets(a: &Triplets, b: &Triplets, what: &str) {
    assert_eq!(a.rows, b.rows, "{what}: pattern rows differ");
    assert_eq!(a.cols, b.cols, "{what}: pattern cols differ");
    assert_close(&a.vals, &b.vals, what);
}

#[test]
fn fast_kkt_matches_the_hyper_dual_path_on_every_builtin_term_and_model() {
    let mut rng = StdRng::seed_from_u64(2024);
    let mut covered_models = Vec::new();
    for models in [
        &["unicycle", "burger", "waffle"][..],
        &["double_integrator", "planar_quadrotor", "double_integrator"][..],
    ] {
        let (game, terms) = all_terms_game(models);
        game.validate().unwrap();
        assert_eq!(terms, TERM_NAMES, "every built-in term is in the game");
        covered_models.extend(models.iter().map(|s| s.to_string()));
        let layout = game.layout();
        for trial in 0..3 {
            let z = random_z(&game, &mut rng);
            for order in [
                Order::Residual,
                Order::Jacobian,
                Order::GaussNewton,
                Order::Full,
            ] {
                let (mut fast, mut ad) = (Kkt::default(), Kkt::default());
                fast.evaluate(&game, &layout, &z, order);
                ad.evaluate_ad(&game, &layout, &z, order);
                for i in 0..game.robots.len() {
                    let what = format!("{models:?} trial {trial} {order:?} robot {i}");
                    let (f, a) = (&fast.robots[i], &ad.robots[i]);
                    assert!(
                        a.cost.is_finite() && a.residual.iter().all(|v| v.is_finite()),
                        "{what}: finite"
                    );
                    assert!(
                        err(f.cost, a.cost) <= TOL,
                        "{what}: cost {} vs {}",
                        f.cost,
                        a.cost
                    );
                    assert_close(&f.residual, &a.residual, &format!("{what} K_i"));
                    assert_same_triplets(&f.a_own, &a.a_own, &format!("{what} A_ii"));
                    assert_eq!(f.a_nbr.len(), a.a_nbr.len());
                    for (s, (fb, ab)) in f.a_nbr.iter().zip(&a.a_nbr).enumerate() {
                        assert_same_triplets(fb, ab, &format!("{what} A_ij[{s}]"));
                    }
                    assert_close(&f.c, &a.c, &format!("{what} C_i"));
                }
            }
        }
    }
    for name in BUILTIN_MODELS {
        assert!(
            covered_models.iter().any(|m| m == name),
            "model {name} not covered"
        );
    }
}

/// The affine residuals the Gauss–Newton path uses: wherever a built-in term returns them,
/// `Σ r_k²` is its feature (to 1e-12) and every `r_k` has zero second derivatives with
/// respect to every pair of what the term reads (positions, velocities, speeds, controls,
/// parameters of both agents), by hyper-dual numbers. The terms that are sums of affine
/// squares must return them (else the fast path would silently not be taken).
#[test]
fn affine_residuals_square_to_the_feature_and_have_no_curvature() {
    use d3g::cost::{Agent, CostTerm, TermContext};
    use d3g::model::Kinematics;
    fn check<T: CostTerm>(term: &T, expect: bool, rng: &mut StdRng) {
        let obstacles = [Obstacle {
            center: [0.6, 0.55],
            radius: 0.1,
        }];
        // Variables: me (pos 2, vel 2, speed, u 2), other (pos 2, vel 2, speed), params 3.
        let nv = 7 + 5 + 3;
        for trial in 0..10 {
            let at: Vec<f64> = (0..nv).map(|_| rng.gen_range(-1.5..1.5)).collect();
            let ctx = TermContext {
                t: 2,
                horizon: 5,
                terminal: false,
                dt: 0.1,
                goal: [0.4, -0.7],
                slot: [0.3, 0.1],
                other_slot: [-0.2, 0.5],
                radius: 0.1,
                other_radius: 0.12,
                obstacles: &obstacles,
            };
            let eval = |v: &[HyperDual64], q: usize| -> (HyperDual64, Option<HyperDual64>) {
                let kin = |o: usize| Kinematics {
                    pos: [v[o], v[o + 1]],
                    vel: [v[o + 2], v[o + 3]],
                    speed: v[o + 4],
                };
                let x: Vec<HyperDual64> = v[..5].to_vec();
                let me = Agent {
                    x: &x,
                    u: &v[5..7],
                    kin: kin(0),
                };
                let xo: Vec<HyperDual64> = v[7..12].to_vec();
                let other = Agent {
                    x: &xo,
                    u: &[],
                    kin: kin(7),
                };
                let others = [other];
                let p = &v[12..12 + term.param_names().len()];
                let phi = term.feature(&ctx, &me, &others, p);
                let mut r = [HyperDual64::from(0.0); 8];
                let k = term.affine_residuals(&ctx, &me, &others, p, &mut r);
                (
                    phi,
                    k.map(|k| {
                        if q < k {
                            r[q]
                        } else {
                            HyperDual64::from(f64::NAN)
                        }
                    }),
                )
            };
            let base: Vec<HyperDual64> = at.iter().map(|&v| HyperDual64::from(v)).collect();
            let (phi, first) = eval(&base, 0);
            assert_eq!(
                first.is_some(),
                expect,
                "{}: residuals offered",
                term.name()
            );
            if !expect {
                continue;
            }
            // Σ r² against the feature.
            let mut sum = 0.0;
            let mut q = 0;
            while let (_, Some(r)) = eval(&base, q) {
                if r.re.is_nan() {
                    break;
                }
                sum += r.re * r.re;
                q += 1;
            }
            assert!(
                (sum - phi.re).abs() <= 1e-12 * phi.re.abs().max(1.0),
                "{} trial {trial}: Σr² = {sum} vs φ = {}",
                term.name(),
                phi.re
            );
            for k in 0..q {
                for a in 0..nv {
                    for b in a..nv {
                        let mut v = base.clone();
                        v[a].eps1 = 1.0;
                        v[b].eps2 = 1.0;
                        let r = eval(&v, k).1.unwrap();
                        assert!(
                            r.eps1eps2 == 0.0,
                            "{}: ∂²r_{k}/∂v{a}∂v{b} = {}",
                            term.name(),
                            r.eps1eps2
                        );
                    }
                }
            }
        }
    }
    let mut rng = StdRng::seed_from_u64(7);
    check(&Goal, true, &mut rng);
    check(
        &Control {
            reference: vec![0.3, -0.2],
        },
        true,
        &mut rng,
    );
    check(&Formation, true, &mut rng);
    check(&VelocityConsensus, true, &mut rng);
    check(
        &Waypoint {
            points: vec![(2, [0.5, 0.6]), (2, [0.1, 0.2]), (4, [0.7, 0.9])],
        },
        true,
        &mut rng,
    );
    // Not sums of affine squares: they keep the hyper-dual path.
    check(&Speed, false, &mut rng);
    check(&FormationDistance, false, &mut rng);
    check(
        &Collision {
            from_footprint: false,
        },
        false,
        &mut rng,
    );
    check(&ObstacleTerm, false, &mut rng);
    check(&PayloadBalance, false, &mut rng);
    check(&PayloadHeight, false, &mut rng);
}

/// The residual order evaluates radial terms straight from the two states and affine
/// sums of squares from stack arrays, without a general term call's set-up: the same
/// operations as the Jacobian order's radial and Gauss–Newton paths, so the same bits
/// (checked where the barriers are active: the robots are 0.35 m apart). Not
/// `velocity_consensus`: its two orders already differed by 2 ulp before the shortcut.
#[test]
fn radial_and_affine_terms_give_the_same_bits_in_the_residual_and_jacobian_orders() {
    let mut rng = StdRng::seed_from_u64(7);
    for models in [
        &["unicycle", "burger", "waffle"][..],
        &["double_integrator", "planar_quadrotor", "double_integrator"][..],
    ] {
        let (mut game, _) = all_terms_game(models);
        for r in &mut game.robots {
            r.terms.retain(|t| {
                matches!(
                    t.term.name(),
                    "collision"
                        | "formation_distance"
                        | "goal"
                        | "control"
                        | "formation"
                        | "waypoint"
                )
            });
        }
        let layout = game.layout();
        let z = random_z(&game, &mut rng);
        let (mut residual, mut jacobian) = (Kkt::default(), Kkt::default());
        residual.evaluate(&game, &layout, &z, Order::Residual);
        jacobian.evaluate(&game, &layout, &z, Order::Jacobian);
        for (i, (a, b)) in residual.robots.iter().zip(&jacobian.robots).enumerate() {
            assert!(a.cost > 0.0, "{models:?} robot {i}: the terms are active");
            assert_eq!(
                a.cost.to_bits(),
                b.cost.to_bits(),
                "{models:?} robot {i} cost"
            );
            for (k, (x, y)) in a.residual.iter().zip(&b.residual).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "{models:?} robot {i} row {k}");
            }
        }
    }
}
