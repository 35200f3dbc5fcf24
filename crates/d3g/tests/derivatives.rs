//! Automatic derivatives of the built-in models, the built-in cost terms and the assembled
//! KKT system against central finite differences.
//!
//! Error measure everywhere: `|ad − fd| / max(1, |fd|)` (relative for large entries, absolute
//! below 1), compared with the tolerance stated in each assertion. Finite differences are
//! central with step `H`; their own error is `O(H²·f''') + O(ε_mach·|f|/H)`, about 1e-9 for
//! the magnitudes used here, so the tolerances leave a margin of ~100 while still catching
//! any wrong derivative (a wrong term is off by O(1)·|entry|).

use d3g::cost::{
    Agent, Collision, Control, Coupling, DynTerm, Formation, FormationDistance, Goal, Obstacle,
    ObstacleTerm, PayloadBalance, PayloadHeight, Speed, TermContext, VelocityConsensus, Waypoint,
};
use d3g::kkt::{Kkt, Order};
use d3g::model::{builtin, DynModel, BUILTIN_MODELS};
use d3g::scalar::{gradient, jacobian, second_derivatives, Dual64, HyperDual64, LocalDerivatives};
use d3g::{Game, Graph, GraphKind, Robot};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// Central finite-difference step.
const H: f64 = 1e-6;
/// Tolerance for first derivatives (FD of f64 values).
const TOL_GRAD: f64 = 1e-6;
/// Tolerance for second derivatives (FD of AD first derivatives).
const TOL_HESS: f64 = 1e-6;

/// Largest `|a − b| / max(1, |b|)` and where it occurs.
fn max_err(a: &[f64], b: &[f64]) -> (f64, usize) {
    assert_eq!(a.len(), b.len(), "length mismatch");
    let mut worst = (0.0, 0);
    for (k, (&x, &y)) in a.iter().zip(b).enumerate() {
        let e = (x - y).abs() / y.abs().max(1.0);
        // NaN must fail: it becomes the worst error.
        if e.is_nan() || e > worst.0 {
            worst = (e, k);
        }
    }
    worst
}

/// Central FD gradient of a scalar function.
fn fd_grad(at: &[f64], f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut v = at.to_vec();
    (0..at.len())
        .map(|k| {
            v[k] = at[k] + H;
            let fp = f(&v);
            v[k] = at[k] - H;
            let fm = f(&v);
            v[k] = at[k];
            (fp - fm) / (2.0 * H)
        })
        .collect()
}

/// Central FD Jacobian of a vector function, column-major `k × n`.
fn fd_jac(at: &[f64], k: usize, f: impl Fn(&[f64]) -> Vec<f64>) -> Vec<f64> {
    let mut v = at.to_vec();
    let mut jac = vec![0.0; k * at.len()];
    for b in 0..at.len() {
        v[b] = at[b] + H;
        let fp = f(&v);
        v[b] = at[b] - H;
        let fm = f(&v);
        v[b] = at[b];
        for r in 0..k {
            jac[b * k + r] = (fp[r] - fm[r]) / (2.0 * H);
        }
    }
    jac
}

// ---------------------------------------------------------------------------------------
// Models
// ---------------------------------------------------------------------------------------

/// A random non-degenerate point `(x, u, p)` of a model: speeds and turn rates well inside
/// their smooth saturations (so tanh is not flat), positive masses and inertias.
fn model_point(
    name: &str,
    model: &dyn DynModel,
    rng: &mut StdRng,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut p = model.default_params();
    for v in &mut p {
        *v *= rng.gen_range(0.7..1.3);
    }
    let (x, u) = match name {
        "double_integrator" => (
            (0..4).map(|_| rng.gen_range(-2.0..2.0)).collect(),
            (0..2).map(|_| rng.gen_range(-1.0..1.0)).collect(),
        ),
        "unicycle" | "burger" | "waffle" => {
            let (v_max, w_max) = match name {
                "unicycle" => (1.0, 2.0),
                "burger" => (0.22, 2.84),
                _ => (0.26, 1.82),
            };
            (
                vec![
                    rng.gen_range(-2.0..2.0),
                    rng.gen_range(-2.0..2.0),
                    rng.gen_range(-3.0..3.0),
                    rng.gen_range(-0.6..0.6) * v_max,
                ],
                vec![rng.gen_range(-1.0..1.0), rng.gen_range(-0.6..0.6) * w_max],
            )
        }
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
        other => panic!("no test point for model `{other}`"),
    };
    (x, u, p)
}

#[test]
fn model_jacobians_and_hessians_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(20240611);
    let dt = 0.1;
    for &name in BUILTIN_MODELS {
        let model = builtin(name).expect("built-in model");
        let (n, m, r) = (
            model.state_names().len(),
            model.control_names().len(),
            model.param_names().len(),
        );
        assert_eq!(
            model.default_params().len(),
            r,
            "{name}: default_params length"
        );
        let (mut worst_j, mut worst_h, mut worst_g) = (0.0f64, 0.0f64, 0.0f64);
        for trial in 0..6 {
            let (x, u, p) = model_point(name, model.as_ref(), &mut rng);
            let at: Vec<f64> = x.iter().chain(&u).chain(&p).copied().collect();
            let nv = at.len();
            let split = |v: &[f64]| -> Vec<f64> {
                let mut out = vec![0.0; n];
                model.step_f64(&v[..n], &v[n..n + m], &v[n + m..], dt, &mut out);
                out
            };
            // Jacobian of f w.r.t. (x, u, p).
            let (val, jac) = jacobian(&at, n, &mut Vec::new(), &mut Vec::new(), |v, o| {
                model.step_dual(&v[..n], &v[n..n + m], &v[n + m..], dt, o)
            });
            let f = split(&at);
            let (e, _) = max_err(&val, &f);
            assert!(
                e <= 1e-14,
                "{name}: dual value differs from step_f64 by {e:e} > 1e-14"
            );
            let fd = fd_jac(&at, n, split);
            let (e, k) = max_err(&jac, &fd);
            worst_j = worst_j.max(e);
            assert!(
                e <= TOL_GRAD,
                "{name} trial {trial}: Jacobian entry (row {}, var {}) AD {} vs FD {}: \
                 error {e:e} > tol {TOL_GRAD:e}",
                k % n,
                k / n,
                jac[k],
                fd[k]
            );
            // Hessian of λᵀ f w.r.t. (x, u, p) against FD of the AD gradient.
            let lam: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let lam_f_hyper = |v: &[HyperDual64]| {
                let mut o = vec![HyperDual64::from(0.0); n];
                model.step_hyper(&v[..n], &v[n..n + m], &v[n + m..], dt, &mut o);
                o.iter()
                    .zip(&lam)
                    .fold(HyperDual64::from(0.0), |a, (&fi, &l)| a + fi * l)
            };
            let lam_f_dual = |v: &[Dual64]| {
                let mut o = vec![Dual64::from(0.0); n];
                model.step_dual(&v[..n], &v[n..n + m], &v[n + m..], dt, &mut o);
                o.iter()
                    .zip(&lam)
                    .fold(Dual64::from(0.0), |a, (&fi, &l)| a + fi * l)
            };
            let mut d = LocalDerivatives::default();
            second_derivatives(&at, nv, &mut Vec::new(), &mut d, lam_f_hyper);
            // Gradient of λᵀf equals Jᵀλ.
            let jt_lam: Vec<f64> = (0..nv)
                .map(|b| (0..n).map(|k| jac[b * n + k] * lam[k]).sum())
                .collect();
            let (e, _) = max_err(&d.grad, &jt_lam);
            worst_g = worst_g.max(e);
            assert!(
                e <= 1e-12,
                "{name}: hyper-dual gradient of λᵀf differs from Jᵀλ: {e:e} > 1e-12"
            );
            let grad_of = |v: &[f64]| gradient(v, nv, &mut Vec::new(), lam_f_dual).1;
            let g0 = grad_of(&at);
            let fd_h = fd_jac(&at, nv, grad_of);
            let (e, k) = max_err(&d.hess, &fd_h);
            worst_h = worst_h.max(e);
            assert!(
                e <= TOL_HESS,
                "{name} trial {trial}: Hessian of λᵀf entry ({}, {}) AD {} vs FD {}: \
                 error {e:e} > tol {TOL_HESS:e}",
                k / nv,
                k % nv,
                d.hess[k],
                fd_h[k]
            );
            let (e, _) = max_err(&g0, &d.grad);
            assert!(
                e <= 1e-12,
                "{name}: dual and hyper-dual gradients differ by {e:e} > 1e-12"
            );
        }
        println!(
            "{name}: max error Jacobian {worst_j:.2e}, Hessian(λᵀf) {worst_h:.2e}, \
             ∇(λᵀf) vs Jᵀλ {worst_g:.2e}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Cost terms
// ---------------------------------------------------------------------------------------

/// Whether a case must have an active barrier (positive value) or an inactive one (zero).
#[derive(Clone, Copy, PartialEq, Debug)]
enum Expect {
    Smooth,
    Active,
    Inactive,
}

struct TermCase {
    label: String,
    term: Arc<dyn DynTerm>,
    params: Vec<f64>,
    me_model: Arc<dyn DynModel>,
    me_x: Vec<f64>,
    me_u: Vec<f64>,
    /// Neighbours the term sees: none (own), one (pairwise) or several (group).
    others: Vec<(Arc<dyn DynModel>, Vec<f64>)>,
    t: usize,
    terminal: bool,
    slot: [f64; 2],
    other_slot: [f64; 2],
    goal: [f64; 2],
    obstacles: Vec<Obstacle>,
    expect: Expect,
}

impl TermCase {
    fn ctx(&self) -> TermContext<'_> {
        TermContext {
            t: self.t,
            horizon: 10,
            terminal: self.terminal,
            dt: 0.1,
            goal: self.goal,
            slot: self.slot,
            other_slot: self.other_slot,
            radius: self.me_model.footprint().radius(),
            other_radius: match self.others.as_slice() {
                [(m, _)] => m.footprint().radius(),
                _ => 0.0,
            },
            obstacles: &self.obstacles,
        }
    }
}

/// Sizes of the variable vector `[x_i | u_i | x_j | params]` of a case.
struct Shape {
    n: usize,
    mu: usize,
    nj: usize,
}

fn eval_term<D: Copy>(
    case: &TermCase,
    s: &Shape,
    v: &[D],
    kin: impl Fn(&dyn DynModel, &[D]) -> d3g::model::Kinematics<D>,
    feat: impl Fn(&TermContext, &Agent<D>, &[Agent<D>], &[D]) -> D,
) -> D {
    let ctx = case.ctx();
    let xi = &v[..s.n];
    let ui = &v[s.n..s.n + s.mu];
    let me = Agent {
        x: xi,
        u: ui,
        kin: kin(case.me_model.as_ref(), xi),
    };
    let p = &v[s.n + s.mu + s.nj..];
    let mut off = s.n + s.mu;
    let others: Vec<Agent<D>> = case
        .others
        .iter()
        .map(|(mj, x)| {
            let xj = &v[off..off + x.len()];
            off += x.len();
            Agent {
                x: xj,
                u: &[],
                kin: kin(mj.as_ref(), xj),
            }
        })
        .collect();
    feat(&ctx, &me, &others, p)
}

fn check_term_case(case: &TermCase) -> (f64, f64) {
    let term = case.term.as_ref();
    assert!(
        term.active(&case.ctx()),
        "{}: term must be active at this step",
        case.label
    );
    let s = Shape {
        n: case.me_x.len(),
        mu: case.me_u.len(),
        nj: case.others.iter().map(|(_, x)| x.len()).sum(),
    };
    let at: Vec<f64> = case
        .me_x
        .iter()
        .chain(&case.me_u)
        .chain(case.others.iter().flat_map(|(_, x)| x.iter()))
        .chain(&case.params)
        .copied()
        .collect();
    let nv = at.len();
    let f64_val = |v: &[f64]| {
        eval_term(
            case,
            &s,
            v,
            |m, x| m.kin_f64(x),
            |c, me, o, p| term.feature_f64(c, me, o, p),
        )
    };
    let dual_val = |v: &[Dual64]| {
        eval_term(
            case,
            &s,
            v,
            |m, x| m.kin_dual(x),
            |c, me, o, p| term.feature_dual(c, me, o, p),
        )
    };
    let hyper_val = |v: &[HyperDual64]| {
        eval_term(
            case,
            &s,
            v,
            |m, x| m.kin_hyper(x),
            |c, me, o, p| term.feature_hyper(c, me, o, p),
        )
    };
    let value = f64_val(&at);
    assert!(
        value.is_finite(),
        "{}: feature must be finite, got {value}",
        case.label
    );
    let mut d = LocalDerivatives::default();
    second_derivatives(&at, nv, &mut Vec::new(), &mut d, hyper_val);
    assert!(
        (d.value - value).abs() <= 1e-14 * value.abs().max(1.0),
        "{}: hyper-dual value {} differs from f64 value {value}",
        case.label,
        d.value
    );
    let fd_g = fd_grad(&at, f64_val);
    let (eg, kg) = max_err(&d.grad, &fd_g);
    assert!(
        eg <= TOL_GRAD,
        "{}: gradient entry {kg} AD {} vs FD {}: error {eg:e} > tol {TOL_GRAD:e}",
        case.label,
        d.grad[kg],
        fd_g[kg]
    );
    let grad_of = |v: &[f64]| gradient(v, nv, &mut Vec::new(), dual_val).1;
    let (_, g_dual) = gradient(&at, nv, &mut Vec::new(), dual_val);
    let (e, _) = max_err(&g_dual, &d.grad);
    assert!(
        e <= 1e-12,
        "{}: dual and hyper-dual gradients differ by {e:e} > 1e-12",
        case.label
    );
    let fd_h = fd_jac(&at, nv, grad_of);
    let (eh, kh) = max_err(&d.hess, &fd_h);
    assert!(
        eh <= TOL_HESS,
        "{}: Hessian entry ({}, {}) AD {} vs FD {}: error {eh:e} > tol {TOL_HESS:e}",
        case.label,
        kh / nv,
        kh % nv,
        d.hess[kh],
        fd_h[kh]
    );
    let grad_norm = d.grad.iter().map(|g| g.abs()).fold(0.0, f64::max);
    let hess_norm = d.hess.iter().map(|g| g.abs()).fold(0.0, f64::max);
    match case.expect {
        Expect::Smooth => assert!(
            grad_norm > 1e-3 || hess_norm > 1e-3,
            "{}: degenerate test point (zero derivatives)",
            case.label
        ),
        Expect::Active => assert!(
            value > 1e-3 && grad_norm > 1e-3 && hess_norm > 1e-3,
            "{}: barrier must be active here (value {value}, |∇| {grad_norm}, |∇²| {hess_norm})",
            case.label
        ),
        Expect::Inactive => assert!(
            value == 0.0 && grad_norm == 0.0 && hess_norm == 0.0,
            "{}: barrier must be exactly zero outside its support (value {value}, \
             |∇| {grad_norm}, |∇²| {hess_norm})",
            case.label
        ),
    }
    (eg, eh)
}

/// A unicycle-family state at `pos` with a random heading and a speed inside the limits.
fn uni_state(pos: [f64; 2], v_max: f64, rng: &mut StdRng) -> Vec<f64> {
    vec![
        pos[0],
        pos[1],
        rng.gen_range(-3.0..3.0),
        rng.gen_range(-0.6..0.6) * v_max,
    ]
}

fn di_state(pos: [f64; 2], rng: &mut StdRng) -> Vec<f64> {
    vec![
        pos[0],
        pos[1],
        rng.gen_range(-1.0..1.0),
        rng.gen_range(-1.0..1.0),
    ]
}

fn polar(c: [f64; 2], r: f64, a: f64) -> [f64; 2] {
    [c[0] + r * a.cos(), c[1] + r * a.sin()]
}

/// A pairwise test point: label, my model and state, the neighbour's model and state.
type PairCase<'a> = (
    &'a str,
    &'a Arc<dyn DynModel>,
    Vec<f64>,
    &'a Arc<dyn DynModel>,
    Vec<f64>,
);

fn term_cases(rng: &mut StdRng) -> Vec<TermCase> {
    let uni = builtin("unicycle").unwrap();
    let burger = builtin("burger").unwrap();
    let waffle = builtin("waffle").unwrap();
    let di = builtin("double_integrator").unwrap();
    let quad = builtin("planar_quadrotor").unwrap();
    let mut cases = Vec::new();
    let base = |label: &str,
                term: Arc<dyn DynTerm>,
                params: Vec<f64>,
                me_model: &Arc<dyn DynModel>,
                me_x: Vec<f64>,
                me_u: Vec<f64>,
                other: Option<(Arc<dyn DynModel>, Vec<f64>)>,
                expect: Expect,
                rng: &mut StdRng| {
        TermCase {
            label: label.to_string(),
            term,
            params,
            me_model: me_model.clone(),
            me_x,
            me_u,
            others: other.into_iter().collect(),
            t: 3,
            terminal: false,
            slot: [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)],
            other_slot: [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)],
            goal: [rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0)],
            obstacles: Vec::new(),
            expect,
        }
    };
    for rep in 0..3 {
        let p = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let q = polar(p, rng.gen_range(0.5..1.5), rng.gen_range(-3.0..3.0));
        // Own terms, on unicycle, double integrator and quadrotor states.
        let x_u = uni_state(p, 1.0, rng);
        let x_d = di_state(p, rng);
        let x_q = vec![p[0], p[1], 0.3, -0.4, 0.2, 0.1];
        for (mname, model, x) in [("unicycle", &uni, &x_u), ("double_integrator", &di, &x_d)] {
            let l = |t: &str| format!("{t} on {mname} #{rep}");
            cases.push(base(
                &l("goal"),
                Arc::new(Goal),
                vec![],
                model,
                x.clone(),
                vec![],
                None,
                Expect::Smooth,
                rng,
            ));
            let mut c = base(
                &l("goal terminal"),
                Arc::new(Goal),
                vec![],
                model,
                x.clone(),
                vec![],
                None,
                Expect::Smooth,
                rng,
            );
            c.t = 10;
            c.terminal = true;
            cases.push(c);
            let u = vec![rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
            cases.push(base(
                &l("control"),
                Arc::new(Control::default()),
                vec![],
                model,
                x.clone(),
                u.clone(),
                None,
                Expect::Smooth,
                rng,
            ));
            cases.push(base(
                &l("control with reference"),
                Arc::new(Control {
                    reference: vec![0.3, -0.2],
                }),
                vec![],
                model,
                x.clone(),
                u,
                None,
                Expect::Smooth,
                rng,
            ));
            cases.push(base(
                &l("speed"),
                Arc::new(Speed),
                vec![rng.gen_range(0.1..0.5)],
                model,
                x.clone(),
                vec![],
                None,
                Expect::Smooth,
                rng,
            ));
            let wp = Waypoint {
                points: vec![(3, [0.5, -0.2]), (3, [-0.3, 0.4]), (7, [1.0, 1.0])],
            };
            cases.push(base(
                &l("waypoint"),
                Arc::new(wp),
                vec![],
                model,
                x.clone(),
                vec![],
                None,
                Expect::Smooth,
                rng,
            ));
        }
        cases.push(base(
            &format!("control (hover reference) on planar_quadrotor #{rep}"),
            Arc::new(Control {
                reference: vec![4.9, 4.9],
            }),
            vec![],
            &quad,
            x_q.clone(),
            vec![5.5, 4.0],
            None,
            Expect::Smooth,
            rng,
        ));
        cases.push(base(
            &format!("speed on planar_quadrotor #{rep}"),
            Arc::new(Speed),
            vec![0.2],
            &quad,
            x_q.clone(),
            vec![],
            None,
            Expect::Smooth,
            rng,
        ));
        // Smooth pairwise terms, mixed models.
        let pairs: [PairCase; 3] = [
            (
                "unicycle–burger",
                &uni,
                uni_state(p, 1.0, rng),
                &burger,
                uni_state(q, 0.22, rng),
            ),
            (
                "double_integrator–waffle",
                &di,
                di_state(p, rng),
                &waffle,
                uni_state(q, 0.26, rng),
            ),
            (
                "waffle–double_integrator",
                &waffle,
                uni_state(p, 0.26, rng),
                &di,
                di_state(q, rng),
            ),
        ];
        for (pname, mi, xi, mj, xj) in pairs {
            let l = |t: &str| format!("{t} {pname} #{rep}");
            let other = || Some((mj.clone(), xj.clone()));
            cases.push(base(
                &l("formation"),
                Arc::new(Formation),
                vec![rng.gen_range(0.5..2.0)],
                mi,
                xi.clone(),
                vec![],
                other(),
                Expect::Smooth,
                rng,
            ));
            cases.push(base(
                &l("formation_distance"),
                Arc::new(FormationDistance),
                vec![rng.gen_range(0.3..1.2)],
                mi,
                xi.clone(),
                vec![],
                other(),
                Expect::Smooth,
                rng,
            ));
            cases.push(base(
                &l("velocity_consensus"),
                Arc::new(VelocityConsensus),
                vec![],
                mi,
                xi.clone(),
                vec![],
                other(),
                Expect::Smooth,
                rng,
            ));
        }
        // Payload (group terms): robot i with two neighbours at about 1.2 m, so that
        // ρ_i ≈ 0.7 and the payload hangs at h ≈ 0.7 under a 1 m tether.
        let group = |rng: &mut StdRng| -> Vec<(Arc<dyn DynModel>, Vec<f64>)> {
            let a = rng.gen_range(-3.0..3.0);
            vec![
                (burger.clone(), uni_state(polar(p, 1.2, a), 0.22, rng)),
                (
                    waffle.clone(),
                    uni_state(polar(p, 1.2, a + 1.05), 0.26, rng),
                ),
            ]
        };
        for (params, expect) in [
            (vec![1.0, 0.5, 0.4], Expect::Active),
            (vec![1.0, 0.5, 0.1], Expect::Inactive),
        ] {
            let mut c = base(
                &format!("payload_height {params:?} burger + 2 #{rep}"),
                Arc::new(PayloadHeight),
                params,
                &burger,
                uni_state(p, 0.22, rng),
                vec![],
                None,
                expect,
                rng,
            );
            c.others = group(rng);
            cases.push(c);
        }
        let mut c = base(
            &format!("payload_balance burger + 2 #{rep}"),
            Arc::new(PayloadBalance),
            vec![rng.gen_range(0.4..0.9)],
            &burger,
            uni_state(p, 0.22, rng),
            vec![],
            None,
            Expect::Smooth,
            rng,
        );
        c.others = group(rng);
        cases.push(c);
        // Collision: distance inside / outside the support radius R.
        for (d, expect) in [
            (0.3, Expect::Active),
            (0.15, Expect::Active),
            (0.8, Expect::Inactive),
        ] {
            let q = polar(p, d, rng.gen_range(-3.0..3.0));
            let l = format!("collision R=0.5 at d={d} unicycle–waffle #{rep}");
            cases.push(base(
                &l,
                Arc::new(Collision {
                    from_footprint: false,
                }),
                vec![0.5],
                &uni,
                uni_state(p, 1.0, rng),
                vec![],
                Some((waffle.clone(), uni_state(q, 0.26, rng))),
                expect,
                rng,
            ));
        }
        // from_footprint: R = margin + r_i + r_j = 0.1 + 0.1126 + 0.2077 ≈ 0.42.
        for (d, expect) in [(0.35, Expect::Active), (0.5, Expect::Inactive)] {
            let q = polar(p, d, rng.gen_range(-3.0..3.0));
            let l = format!("collision from_footprint margin 0.1 at d={d} burger–waffle #{rep}");
            cases.push(base(
                &l,
                Arc::new(Collision {
                    from_footprint: true,
                }),
                vec![0.1],
                &burger,
                uni_state(p, 0.22, rng),
                vec![],
                Some((waffle.clone(), uni_state(q, 0.26, rng))),
                expect,
                rng,
            ));
        }
        let q = polar(p, 0.3, rng.gen_range(-3.0..3.0));
        cases.push(base(
            &format!("collision R=0.5 at d=0.3 double_integrator–double_integrator #{rep}"),
            Arc::new(Collision::default()),
            vec![0.5],
            &di,
            di_state(p, rng),
            vec![],
            Some((di.clone(), di_state(q, rng))),
            Expect::Active,
            rng,
        ));
        // Obstacles: clearance to the rim minus the footprint radius inside / outside R = 0.5.
        let r_uni = uni.footprint().radius();
        let ob_near = |clear: f64, rng: &mut StdRng| {
            let a: f64 = rng.gen_range(-3.0..3.0);
            let r = 0.3;
            Obstacle {
                center: polar(p, clear + r + r_uni, a),
                radius: r,
            }
        };
        let far = Obstacle {
            center: [p[0] + 5.0, p[1] - 4.0],
            radius: 0.4,
        };
        for (clears, expect) in [
            (vec![0.2], Expect::Active),
            (vec![0.1, 0.35], Expect::Active),
            (vec![0.2, 0.7], Expect::Active),
            (vec![0.6], Expect::Inactive),
        ] {
            let mut c = base(
                &format!("obstacle R=0.5 clearances {clears:?} on unicycle #{rep}"),
                Arc::new(ObstacleTerm),
                vec![0.5],
                &uni,
                uni_state(p, 1.0, rng),
                vec![],
                None,
                expect,
                rng,
            );
            c.obstacles = clears.iter().map(|&cl| ob_near(cl, rng)).collect();
            c.obstacles.push(far);
            cases.push(c);
        }
        let mut c = base(
            &format!("obstacle terminal on unicycle #{rep}"),
            Arc::new(ObstacleTerm),
            vec![0.4],
            &uni,
            uni_state(p, 1.0, rng),
            vec![],
            None,
            Expect::Active,
            rng,
        );
        c.t = 10;
        c.terminal = true;
        c.obstacles = vec![ob_near(0.25, rng)];
        cases.push(c);
    }
    cases
}

#[test]
fn cost_term_gradients_and_hessians_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(77);
    let cases = term_cases(&mut rng);
    let mut names: Vec<String> = Vec::new();
    let (mut worst_g, mut worst_h) = (0.0f64, 0.0f64);
    for case in &cases {
        let (eg, eh) = check_term_case(case);
        worst_g = worst_g.max(eg);
        worst_h = worst_h.max(eh);
        let n = case.term.name().to_string();
        if !names.contains(&n) {
            names.push(n);
        }
    }
    println!(
        "{} term cases: max gradient error {worst_g:.2e}, max Hessian error {worst_h:.2e}",
        cases.len()
    );
    for required in [
        "goal",
        "control",
        "speed",
        "formation",
        "formation_distance",
        "velocity_consensus",
        "collision",
        "obstacle",
        "waypoint",
    ] {
        assert!(
            names.iter().any(|n| n == required),
            "no test case for term `{required}`"
        );
    }
}

/// The documented formulas (docs/cost-terms.md), written out independently.
mod formulas {
    pub const EPS: f64 = 1e-3;
    pub fn snorm(a: [f64; 2]) -> f64 {
        (a[0] * a[0] + a[1] * a[1] + EPS * EPS).sqrt() - EPS
    }
    pub fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
        [a[0] - b[0], a[1] - b[1]]
    }
    pub fn sq(a: [f64; 2]) -> f64 {
        a[0] * a[0] + a[1] * a[1]
    }
    pub fn barrier(d: f64, r: f64) -> f64 {
        if d <= 0.0 {
            f64::INFINITY
        } else {
            (1.0 / d - 1.0 / r).max(0.0).powi(3)
        }
    }
    /// Unicycle (v_max = 1) position, velocity vector and speed.
    pub fn uni_kin(x: &[f64]) -> ([f64; 2], [f64; 2], f64) {
        let s = x[3].tanh();
        ([x[0], x[1]], [s * x[2].cos(), s * x[2].sin()], s)
    }
}

#[test]
fn term_values_match_documented_formulas() {
    use formulas::*;
    let mut rng = StdRng::seed_from_u64(5);
    let uni = builtin("unicycle").unwrap();
    let waffle = builtin("waffle").unwrap();
    let r_uni = 0.5 * 0.2f64.hypot(0.2);
    let r_waffle = 0.5 * 0.281f64.hypot(0.306);
    assert!((uni.footprint().radius() - r_uni).abs() < 1e-15);
    assert!((waffle.footprint().radius() - r_waffle).abs() < 1e-15);
    let mut checked = 0;
    for _ in 0..20 {
        let xi = vec![
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-0.8..0.8),
        ];
        let a: f64 = rng.gen_range(-3.0..3.0);
        let dist = rng.gen_range(0.05..0.9);
        let xj = vec![
            xi[0] + dist * a.cos(),
            xi[1] + dist * a.sin(),
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-0.2..0.2),
        ];
        let u = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let goal = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let slot = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let other_slot = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let ob_a: f64 = rng.gen_range(-3.0..3.0);
        let obstacles = [
            Obstacle {
                center: polar([xi[0], xi[1]], 0.2 + r_uni + rng.gen_range(0.02..0.6), ob_a),
                radius: 0.2,
            },
            Obstacle {
                center: [xi[0] - 0.5, xi[1] + 0.4],
                radius: 0.1,
            },
        ];
        let ctx = TermContext {
            t: 4,
            horizon: 10,
            terminal: false,
            dt: 0.1,
            goal,
            slot,
            other_slot,
            radius: r_uni,
            other_radius: r_waffle,
            obstacles: &obstacles,
        };
        let (pi, vi, si) = uni_kin(&xi);
        let s_j = 0.26 * (xj[3] / 0.26).tanh();
        let (pj, vj) = ([xj[0], xj[1]], [s_j * xj[2].cos(), s_j * xj[2].sin()]);
        let me = Agent {
            x: &xi,
            u: &u,
            kin: uni.kin_f64(&xi),
        };
        let other = Agent {
            x: &xj,
            u: &[],
            kin: waffle.kin_f64(&xj),
        };
        let (v_ref, d_ref, rad, margin) = (0.3, 0.6, 0.5, 0.1);
        let wp_q = [[0.5, -0.2], [-0.3, 0.4]];
        let cases: Vec<(&str, f64, f64)> = vec![
            (
                "goal",
                Goal.feature_f64(&ctx, &me, &[], &[]),
                sq(sub(pi, goal)),
            ),
            (
                "control",
                Control {
                    reference: vec![0.2],
                }
                .feature_f64(&ctx, &me, &[], &[]),
                (u[0] - 0.2).powi(2) + u[1].powi(2),
            ),
            (
                "speed",
                Speed.feature_f64(&ctx, &me, &[], &[v_ref]),
                (si - v_ref).powi(2),
            ),
            (
                "formation",
                Formation.feature_f64(&ctx, &me, std::slice::from_ref(&other), &[1.5]),
                sq(sub(
                    sub(pi, pj),
                    [
                        1.5 * (slot[0] - other_slot[0]),
                        1.5 * (slot[1] - other_slot[1]),
                    ],
                )),
            ),
            (
                "formation_distance",
                FormationDistance.feature_f64(&ctx, &me, std::slice::from_ref(&other), &[d_ref]),
                (snorm(sub(pi, pj)) - d_ref).powi(2),
            ),
            (
                "velocity_consensus",
                VelocityConsensus.feature_f64(&ctx, &me, std::slice::from_ref(&other), &[]),
                sq(sub(vi, vj)),
            ),
            (
                "collision",
                Collision {
                    from_footprint: false,
                }
                .feature_f64(&ctx, &me, std::slice::from_ref(&other), &[rad]),
                barrier(snorm(sub(pi, pj)), rad),
            ),
            (
                "collision from_footprint",
                Collision {
                    from_footprint: true,
                }
                .feature_f64(&ctx, &me, std::slice::from_ref(&other), &[margin]),
                barrier(snorm(sub(pi, pj)), margin + r_uni + r_waffle),
            ),
            (
                "obstacle",
                ObstacleTerm.feature_f64(&ctx, &me, &[], &[rad]),
                obstacles
                    .iter()
                    .map(|o| barrier(snorm(sub(pi, o.center)) - o.radius - r_uni, rad))
                    .sum(),
            ),
            (
                "waypoint",
                Waypoint {
                    points: vec![(4, wp_q[0]), (4, wp_q[1]), (6, [9.0, 9.0])],
                }
                .feature_f64(&ctx, &me, &[], &[]),
                sq(sub(pi, wp_q[0])) + sq(sub(pi, wp_q[1])),
            ),
        ];
        for (name, got, want) in cases {
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "{name}: feature {got} differs from the documented formula {want} (tol 1e-12 rel.)"
            );
            checked += 1;
        }
    }
    println!("{checked} term values match the documented formulas");
}

#[test]
fn waypoint_is_inactive_away_from_its_time_steps() {
    let wp = Waypoint {
        points: vec![(3, [0.5, -0.2]), (7, [1.0, 1.0])],
    };
    let obstacles = [];
    let ctx = |t| TermContext {
        t,
        horizon: 10,
        terminal: t == 10,
        dt: 0.1,
        goal: [0.0; 2],
        slot: [0.0; 2],
        other_slot: [0.0; 2],
        radius: 0.1,
        other_radius: 0.0,
        obstacles: &obstacles,
    };
    let active: Vec<usize> = (0..=10)
        .filter(|&t| DynTerm::active(&wp, &ctx(t)))
        .collect();
    assert_eq!(
        active,
        vec![3, 7],
        "waypoint must be active exactly at its time steps"
    );
}

// ---------------------------------------------------------------------------------------
// The assembled KKT system
// ---------------------------------------------------------------------------------------

/// Offsets of the unknowns within z_i, written out from docs/maths.md §1:
/// `z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T})`.
struct MyLayout {
    tt: usize,
    n: usize,
    m: usize,
}
impl MyLayout {
    fn x(&self, t: usize) -> usize {
        (t - 1) * self.n
    }
    fn u(&self, t: usize) -> usize {
        self.tt * self.n + t * self.m
    }
    fn lam(&self, t: usize) -> usize {
        self.tt * (self.n + self.m) + (t - 1) * self.n
    }
    fn size(&self) -> usize {
        self.tt * (2 * self.n + self.m)
    }
}

fn my_layout(game: &Game, i: usize) -> MyLayout {
    MyLayout {
        tt: game.horizon,
        n: game.robots[i].n(),
        m: game.robots[i].m(),
    }
}

fn my_state<'a>(game: &'a Game, i: usize, zi: &'a [f64], t: usize) -> &'a [f64] {
    let l = my_layout(game, i);
    if t == 0 {
        &game.robots[i].x0
    } else {
        &zi[l.x(t)..l.x(t) + l.n]
    }
}

/// Robot i's total cost J_i, computed directly from the terms' f64 features.
fn my_cost(game: &Game, i: usize, z: &[Vec<f64>]) -> f64 {
    let robot = &game.robots[i];
    let l = my_layout(game, i);
    let mut total = 0.0;
    for t in 0..=game.horizon {
        let terminal = t == game.horizon;
        let x = my_state(game, i, &z[i], t);
        let u: &[f64] = if terminal {
            &[]
        } else {
            &z[i][l.u(t)..l.u(t) + l.m]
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
            let p: Vec<f64> = inst.params.iter().map(|&k| robot.params[k].value).collect();
            let me = Agent {
                x,
                u: if term.uses_control() { u } else { &[] },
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
                        total += w * term.feature_f64(&c, &me, &[], &p);
                    }
                }
                Coupling::Neighbours => {
                    for &j in game.graph.neighbours(i) {
                        let rj = &game.robots[j];
                        let c = ctx(Some(rj));
                        if !term.active(&c) {
                            continue;
                        }
                        let xj = my_state(game, j, &z[j], t);
                        let other = Agent {
                            x: xj,
                            u: &[],
                            kin: rj.model.kin_f64(xj),
                        };
                        total += w * term.feature_f64(&c, &me, std::slice::from_ref(&other), &p);
                    }
                }
                Coupling::Group => {
                    let c = ctx(None);
                    if term.active(&c) {
                        let others: Vec<Agent<f64>> = game
                            .graph
                            .neighbours(i)
                            .iter()
                            .map(|&j| {
                                let xj = my_state(game, j, &z[j], t);
                                Agent {
                                    x: xj,
                                    u: &[],
                                    kin: game.robots[j].model.kin_f64(xj),
                                }
                            })
                            .collect();
                        total += w * term.feature_f64(&c, &me, &others, &p);
                    }
                }
            }
        }
    }
    total
}

/// Robot i's Lagrangian `H_i = J_i + Σ_t (λ^{t+1})ᵀ (f(x^t, u^t; θ_dyn) − x^{t+1})`.
fn my_lagrangian(game: &Game, i: usize, z: &[Vec<f64>]) -> f64 {
    let robot = &game.robots[i];
    let l = my_layout(game, i);
    let p: Vec<f64> = robot
        .model_params
        .iter()
        .map(|&k| robot.params[k].value)
        .collect();
    let mut h = my_cost(game, i, z);
    let mut f = vec![0.0; l.n];
    for t in 0..game.horizon {
        let x = my_state(game, i, &z[i], t);
        let u = &z[i][l.u(t)..l.u(t) + l.m];
        robot.model.step_f64(x, u, &p, game.dt, &mut f);
        let xn = &z[i][l.x(t + 1)..l.x(t + 1) + l.n];
        let lam = &z[i][l.lam(t + 1)..l.lam(t + 1) + l.n];
        h += (0..l.n).map(|k| lam[k] * (f[k] - xn[k])).sum::<f64>();
    }
    h
}

/// 3 unicycle-family robots, complete graph, horizon 6, every kind of term the KKT code
/// handles (own, pairwise, control-reading, time-gated, barriers), non-default parameters.
fn kkt_game() -> Game {
    let names = ["unicycle", "burger", "waffle"];
    let mut robots = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let model = builtin(name).unwrap();
        let x0 = vec![
            0.1 + 0.4 * i as f64,
            0.05 + 0.15 * (i % 2) as f64,
            0.4 * i as f64,
            0.05,
        ];
        let mut r = Robot::new(model, x0, [1.0 - 0.3 * i as f64, 1.1]);
        r.slot = [0.3 * i as f64, -0.1 * i as f64];
        r.add_term(Arc::new(Goal), 0.7 + 0.1 * i as f64, Some(4.0));
        r.add_term(Arc::new(Control::default()), 0.3 + 0.05 * i as f64, None);
        let c = r.add_term(
            Arc::new(Collision {
                from_footprint: i == 1,
            }),
            0.05,
            Some(0.08),
        );
        let ci = r.terms[c].params[0];
        r.params[ci].value = if i == 1 { 0.12 } else { 0.45 };
        let o = r.add_term(Arc::new(ObstacleTerm), 0.04, None);
        let oi = r.terms[o].params[0];
        r.params[oi].value = 0.35 + 0.05 * i as f64;
        let f = r.add_term(Arc::new(FormationDistance), 0.3, Some(0.6));
        let fi = r.terms[f].params[0];
        r.params[fi].value = 0.45 + 0.1 * i as f64;
        // Group terms (every robot sees both others): payload balance and height; with a
        // 1 m tether, clearance 0.5 and support 0.6 the height barrier is always active.
        let b = r.add_term(Arc::new(PayloadBalance), 0.2, Some(0.3));
        let bi = r.terms[b].params[0];
        r.params[bi].value = 0.3;
        let h = r.add_term(Arc::new(PayloadHeight), 0.01, Some(0.02));
        for (k, v) in [1.0, 0.5, 0.6].into_iter().enumerate() {
            let pk = r.terms[h].params[k];
            r.params[pk].value = v;
        }
        match i {
            0 => {
                r.add_term(
                    Arc::new(Waypoint {
                        points: vec![(2, [0.5, 0.6]), (4, [0.7, 0.9])],
                    }),
                    0.5,
                    None,
                );
            }
            1 => {
                let s = r.add_term(Arc::new(Speed), 0.2, None);
                let si = r.terms[s].params[0];
                r.params[si].value = 0.15;
            }
            _ => {
                r.add_term(Arc::new(VelocityConsensus), 0.25, Some(0.1));
                r.add_term(Arc::new(Formation), 0.15, None);
            }
        }
        // Non-default dynamics parameter.
        r.params[r.model_params[0]].value = 0.9 + 0.1 * i as f64;
        robots.push(r);
    }
    let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
    Game {
        horizon: 6,
        dt: 0.1,
        graph: Graph::build(&GraphKind::Complete, 3, &pos).unwrap(),
        robots,
        obstacles: vec![
            Obstacle {
                center: [0.6, 0.55],
                radius: 0.12,
            },
            Obstacle {
                center: [1.6, 0.2],
                radius: 0.2,
            },
        ],
    }
}

/// A random z: positions in a 0.9 m box (pairwise distances ≥ 0.2 m, obstacle clearance
/// ≥ 0.1 m, so barriers are active but finite), speeds and turn rates inside their limits,
/// random co-states. Returns z and the number of active (collision, obstacle) barriers.
fn random_z(game: &Game, rng: &mut StdRng) -> (Vec<Vec<f64>>, usize, usize) {
    let m = game.robots.len();
    let mut z: Vec<Vec<f64>> = (0..m)
        .map(|i| vec![0.0; my_layout(game, i).size()])
        .collect();
    let (mut coll, mut obst) = (0, 0);
    for t in 1..=game.horizon {
        let pos = loop {
            let pos: Vec<[f64; 2]> = (0..m)
                .map(|_| [rng.gen_range(0.0..0.9), rng.gen_range(0.1..1.0)])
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
        for a in 0..m {
            for b in a + 1..m {
                if (pos[a][0] - pos[b][0]).hypot(pos[a][1] - pos[b][1]) < 0.4 {
                    coll += 1;
                }
            }
            for o in &game.obstacles {
                let d = (pos[a][0] - o.center[0]).hypot(pos[a][1] - o.center[1])
                    - o.radius
                    - game.robots[a].radius();
                if d < 0.35 {
                    obst += 1;
                }
            }
        }
        for (i, zi) in z.iter_mut().enumerate() {
            let l = my_layout(game, i);
            let x = &mut zi[l.x(t)..l.x(t) + l.n];
            x[0] = pos[i][0];
            x[1] = pos[i][1];
            x[2] = rng.gen_range(-3.0..3.0);
            x[3] = rng.gen_range(-0.15..0.15);
        }
    }
    for (i, zi) in z.iter_mut().enumerate() {
        let l = my_layout(game, i);
        for t in 0..game.horizon {
            zi[l.u(t)] = rng.gen_range(-1.0..1.0);
            zi[l.u(t) + 1] = rng.gen_range(-1.0..1.0);
        }
        for v in &mut zi[l.lam(1)..] {
            *v = rng.gen_range(-1.0..1.0);
        }
    }
    (z, coll, obst)
}

#[test]
fn kkt_residual_jacobian_and_parameter_derivatives_match_finite_differences() {
    let game = kkt_game();
    game.validate().unwrap();
    let layout = game.layout();
    let m = game.robots.len();
    for i in 0..m {
        let l = my_layout(&game, i);
        assert_eq!(
            layout.size(i),
            l.size(),
            "layout size of robot {i} differs from docs/maths.md"
        );
        for t in 1..=game.horizon {
            assert_eq!(layout.x(i, t), l.x(t), "layout of x^{t}");
            assert_eq!(layout.lambda(i, t), l.lam(t), "layout of λ^{t}");
            assert_eq!(layout.u(i, t - 1), l.u(t - 1), "layout of u^{}", t - 1);
        }
    }
    let mut rng = StdRng::seed_from_u64(4242);
    let mut kkt = Kkt::default();
    let (mut wk, mut wa, mut wc, mut wj) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for trial in 0..3 {
        let (z, coll, obst) = random_z(&game, &mut rng);
        assert!(
            coll >= 2 && obst >= 2,
            "test point must activate barriers: {coll} collision, {obst} obstacle"
        );
        kkt.evaluate(&game, &layout, &z, Order::Full);

        // (a) K_i = ∇_{z_i} H_i by FD of the independent f64 Lagrangian; J_i matches too.
        for i in 0..m {
            let cost = my_cost(&game, i, &z);
            let ec = (kkt.robots[i].cost - cost).abs() / cost.abs().max(1.0);
            wj = wj.max(ec);
            assert!(
                ec <= 1e-12,
                "trial {trial} robot {i}: J_i {} vs own f64 {cost}: {ec:e} > 1e-12",
                kkt.robots[i].cost
            );
            let mut zz = z.clone();
            let fd: Vec<f64> = (0..z[i].len())
                .map(|k| {
                    zz[i][k] = z[i][k] + H;
                    let hp = my_lagrangian(&game, i, &zz);
                    zz[i][k] = z[i][k] - H;
                    let hm = my_lagrangian(&game, i, &zz);
                    zz[i][k] = z[i][k];
                    (hp - hm) / (2.0 * H)
                })
                .collect();
            let (e, k) = max_err(&kkt.robots[i].residual, &fd);
            wk = wk.max(e);
            assert!(
                e <= TOL_GRAD,
                "trial {trial} robot {i}: K_i[{k}] = {} vs FD ∂H_i/∂z_i = {}: error {e:e} > tol {TOL_GRAD:e}",
                kkt.robots[i].residual[k],
                fd[k]
            );
        }

        // (b) A = ∂K/∂z: assembled from the pattern (duplicates summed) vs FD of K.
        let total = layout.total;
        let (rows, cols) = kkt.pattern(&game, &layout);
        let mut vals = Vec::new();
        kkt.values(&mut vals);
        assert_eq!(
            rows.len(),
            vals.len(),
            "pattern and values differ in length"
        );
        let mut a = vec![0.0; total * total];
        for k in 0..vals.len() {
            a[rows[k] * total + cols[k]] += vals[k];
        }
        let stack = |z: &[Vec<f64>]| -> Vec<f64> { z.iter().flatten().copied().collect() };
        let unstack = |s: &[f64]| -> Vec<Vec<f64>> {
            (0..m)
                .map(|i| s[layout.offset[i]..layout.offset[i] + layout.size(i)].to_vec())
                .collect()
        };
        let z_flat = stack(&z);
        let mut eval = Kkt::default();
        let residual_at = |s: &[f64], eval: &mut Kkt| {
            eval.evaluate(&game, &layout, &unstack(s), Order::Residual);
            eval.residual()
        };
        let mut s = z_flat.clone();
        let mut fd_a = vec![0.0; total * total];
        for c in 0..total {
            s[c] = z_flat[c] + H;
            let kp = residual_at(&s, &mut eval);
            s[c] = z_flat[c] - H;
            let km = residual_at(&s, &mut eval);
            s[c] = z_flat[c];
            for r in 0..total {
                fd_a[r * total + c] = (kp[r] - km[r]) / (2.0 * H);
            }
        }
        let (e, k) = max_err(&a, &fd_a);
        wa = wa.max(e);
        assert!(
            e <= TOL_HESS,
            "trial {trial}: A[{}, {}] = {} vs FD ∂K/∂z = {}: error {e:e} > tol {TOL_HESS:e}",
            k / total,
            k % total,
            a[k],
            fd_a[k]
        );
        // The Full and Residual evaluations agree on K.
        let (e, _) = max_err(&kkt.residual(), &residual_at(&z_flat, &mut eval));
        assert!(
            e <= 1e-12,
            "K from Order::Full and Order::Residual differ by {e:e} > 1e-12"
        );

        // (c) C_i = ∂K_i/∂θ_i by FD over every parameter value.
        for i in 0..m {
            let size = layout.size(i);
            let r = game.robots[i].params.len();
            assert_eq!(kkt.robots[i].n_params, r);
            assert_eq!(kkt.robots[i].c.len(), size * r, "C_i must be size_i × r_i");
            let mut g = game.clone();
            let mut fd_c = vec![0.0; size * r];
            for p in 0..r {
                let v0 = game.robots[i].params[p].value;
                g.robots[i].params[p].value = v0 + H;
                eval.evaluate(&g, &layout, &z, Order::Residual);
                let kp = eval.robots[i].residual.clone();
                g.robots[i].params[p].value = v0 - H;
                eval.evaluate(&g, &layout, &z, Order::Residual);
                let km = eval.robots[i].residual.clone();
                g.robots[i].params[p].value = v0;
                for row in 0..size {
                    fd_c[p * size + row] = (kp[row] - km[row]) / (2.0 * H);
                }
            }
            let (e, k) = max_err(&kkt.robots[i].c, &fd_c);
            wc = wc.max(e);
            assert!(
                e <= TOL_HESS,
                "trial {trial} robot {i}: C_i[row {}, param {} `{}`] = {} vs FD {}: error {e:e} > tol {TOL_HESS:e}",
                k % size,
                k / size,
                game.robots[i].params[k / size].name,
                kkt.robots[i].c[k],
                fd_c[k]
            );
        }
    }
    println!(
        "KKT: max error J_i {wj:.2e}, K_i vs FD(H_i) {wk:.2e}, A vs FD(K) {wa:.2e}, C vs FD(K) {wc:.2e}"
    );
}
