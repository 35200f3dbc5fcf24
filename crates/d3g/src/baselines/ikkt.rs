//! `ikkt`: Inverse KKT (Englert, Vien, Toussaint 2017) for the open-loop Nash game.
//!
//! Put the demonstrated states and controls into the unknowns
//! `z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T})` (x and u from demonstration d, the co-states λ
//! unknown). Robot i's KKT rows `K_i^d(λ_i^d; θ_i)` then read only its own demonstrated
//! trajectory and its neighbours' demonstrated states, and IKKT solves, **per robot**,
//!
//! ```text
//!     min_{θ_i ∈ [lower, upper], λ_i^1..λ_i^D}   Σ_d ||K_i^d(λ_i^d; θ_i)||²
//! ```
//!
//! with no forward solve. `K_i` is affine in λ_i (the λ columns of `A_ii`: the dynamics
//! Jacobians and −I), and affine in every cost weight (costs are `w·φ`, so the weight's
//! column of `C_i = ∂K_i/∂θ_i` is `∇φ`, independent of the weight).
//!
//! **Normalisation.** θ = 0 (with λ = 0) makes every residual row of the costs vanish, so
//! the problem is ill-posed unless the scale is pinned. We pin it by keeping every
//! *non-learnable* parameter at its scenario value (in the identifiable scenarios the
//! control weight is fixed); the fixed terms enter the constant part `K_0` of the residual.
//! With only weights learnable the problem is then a plain linear least-squares problem
//!
//! ```text
//!     [∂K/∂λ | ∂K/∂θ] [Δλ; Δθ] = −K(λ = 0, θ_start)
//! ```
//!
//! solved exactly in one step ([`IkktMethod::Linear`]; the starting values of the learnable
//! weights do not matter).
//!
//! **Solver.** Dense QR with faer, exploiting the structure: for every demonstration the
//! co-state block `A^d = ∂K^d/∂λ^d` (`T(2n+m) × Tn`, always of full column rank because of
//! its −I rows) is factorised `A^d = Q^d R^d`, λ^d is eliminated by projecting onto the
//! orthogonal complement of `range(A^d)` (`P^d = I − Q^d Q^dᵀ`), and the small stacked
//! problem `min ||[P^d B^d]_d Δθ + [P^d K^d]_d||` over the learnable parameters is solved by
//! a truncated SVD (minimum-norm if some parameters are not identifiable; the rank is
//! reported). Then `Δλ^d` is the least-squares solution of `A^d Δλ^d = −(K^d + B^d Δθ)`.
//! Bounds: an active set on the linearised problem (parameters whose step leaves the box are
//! clamped to the bound and the rest re-solved).
//!
//! **Nonlinear parameters** (dynamics parameters such as `dynamics.accel_gain`, term
//! parameters such as `collision.radius` or `formation_distance.distance`) make `K` depend
//! nonlinearly on θ (and bilinearly on (λ, θ_dyn)). Then the same linearised step is the
//! Gauss–Newton step of the joint (λ, θ) problem, with `∂K/∂λ` and `∂K/∂θ` exact from
//! [`Kkt`](crate::kkt) evaluations with [`Order::Full`]; it is globalised by
//! Levenberg–Marquardt damping on θ (Marquardt-scaled) and accepted when it decreases the
//! true residual ([`IkktMethod::GaussNewton`]). Starting values: the game's current values of
//! the learnable parameters, λ = 0.

use super::{check_inputs, demo_loss, DemoLoss};
use crate::demo::Demo;
use crate::error::GameError;
use crate::forward::{ForwardSettings, Status};
use crate::game::{Game, Layout};
use crate::kkt::{evaluate_robot, Order, RobotKkt, Scratch};
use crate::learn::LossWeights;
use faer::linalg::solvers::SolveLstsq;
use faer::Mat;
use std::fmt;
use std::time::Instant;

/// Settings of [`ikkt`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkktSettings {
    /// Iteration limit of the Gauss–Newton / Levenberg–Marquardt fallback.
    pub max_iters: usize,
    /// The fallback stops when a step changes no learnable parameter by more than this,
    /// relative to `max(1, |θ_k|)`.
    pub step_tol: f64,
    /// Largest step of the fallback: no learnable parameter moves by more than this,
    /// relative to `max(1, |θ_k|)`, in one iteration (the step is shortened).
    pub max_step: f64,
    /// The fallback stops when the robot's residual norm `(Σ_d ||K_i^d||²)^{1/2}` is at most
    /// this.
    pub residual_tol: f64,
    /// Singular values of the reduced θ problem below `rank_tol · σ_max` are treated as zero
    /// (parameter directions the demonstrations do not determine).
    pub rank_tol: f64,
    /// If set, evaluate the D3G loss (paper eq. 3) of the result with forward solves using
    /// these settings ([`IkktResult::loss`]); its time is not part of
    /// [`IkktResult::seconds`].
    pub loss: Option<ForwardSettings>,
    /// Weights of that loss.
    pub weights: LossWeights,
}

impl Default for IkktSettings {
    fn default() -> Self {
        IkktSettings {
            max_iters: 100,
            step_tol: 1e-12,
            max_step: 0.5,
            residual_tol: 1e-14,
            rank_tol: 1e-10,
            loss: None,
            weights: LossWeights::default(),
        }
    }
}

impl IkktSettings {
    fn validate(&self) -> Result<(), GameError> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if self.max_iters == 0 {
            return Err(GameError::Invalid(
                "ikkt max_iters must be at least 1".into(),
            ));
        }
        if !(ok(self.step_tol) && ok(self.residual_tol) && ok(self.rank_tol))
            || self.max_step.is_nan()
            || self.max_step <= 0.0
        {
            return Err(GameError::Invalid(
                "ikkt tolerances must be finite and non-negative, max_step positive".into(),
            ));
        }
        if let Some(f) = &self.loss {
            f.validate()?;
        }
        Ok(())
    }
}

/// How a robot's IKKT problem was solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IkktMethod {
    /// All learnable parameters are cost weights: one linear least-squares solve.
    Linear,
    /// Some learnable parameter enters nonlinearly: Gauss–Newton with Levenberg–Marquardt
    /// damping and box projection.
    GaussNewton,
}

impl fmt::Display for IkktMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IkktMethod::Linear => "linear",
            IkktMethod::GaussNewton => "gauss-newton",
        })
    }
}

/// One robot's IKKT outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct IkktRobotReport {
    /// Linear least squares or the iterative fallback.
    pub method: IkktMethod,
    /// `Converged`; `MaxIterations` or `Stalled` (LM damping exhausted) for the fallback;
    /// `Singular` if a factorisation failed or produced non-finite values.
    pub status: Status,
    /// Least-squares solves (steps tried; 1 for `Linear`).
    pub iterations: usize,
    /// `(Σ_d ||K_i^d||²)^{1/2}` at the start (λ = 0, starting θ_i).
    pub initial_residual: f64,
    /// `(Σ_d ||K_i^d||²)^{1/2}` at the returned θ_i and co-states.
    pub residual: f64,
    /// `max_d ||K_i^d||∞` at the returned point.
    pub residual_inf: f64,
    /// Number of learnable parameters of the robot.
    pub learnable: usize,
    /// Numerical rank of the reduced θ problem at the returned point (`< learnable` means
    /// some parameter combination is not determined by the demonstrations).
    pub rank: usize,
    /// Wall time of this robot's problem (s).
    pub seconds: f64,
    /// Co-states `λ_i^{1..T}` per demonstration (layout order, `T·n_i` each).
    pub costates: Vec<Vec<f64>>,
}

/// Result of [`ikkt`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkktResult {
    /// Per-robot parameters θ_i (all parameters; non-learnable ones unchanged).
    pub params: Vec<Vec<f64>>,
    /// Per-robot reports.
    pub robots: Vec<IkktRobotReport>,
    /// `(Σ_i Σ_d ||K_i^d||²)^{1/2}` at the result.
    pub residual: f64,
    /// Worst status over the robots (`Converged` if all converged).
    pub status: Status,
    /// Total wall time of the per-robot problems (s), without the loss evaluation.
    pub seconds: f64,
    /// The D3G loss of the result, if [`IkktSettings::loss`] asked for it.
    pub loss: Option<DemoLoss>,
}

/// Runs IKKT on `demos`. The learnable parameters' current values in `game` are the
/// starting point of the iterative fallback (irrelevant for the linear case); non-learnable
/// parameters are fixed (the normalisation). The robots' problems are independent (each
/// reads only its own and its neighbours' demonstrated data) and are solved in sequence.
pub fn ikkt(game: &Game, demos: &[Demo], settings: &IkktSettings) -> Result<IkktResult, GameError> {
    check_inputs(game, demos)?;
    if let Some(d) = demos.iter().position(|d| !d.is_complete()) {
        return Err(GameError::Invalid(format!(
            "demonstration {d} has unobserved entries (NaN): IKKT needs every state and              control observed (D3G and GT-IRL learn from partial demonstrations)"
        )));
    }
    settings.validate()?;
    let start = Instant::now();
    let layout = game.layout();
    let mut games: Vec<Game> = demos.iter().map(|d| d.game_for(game)).collect();
    let mut zs: Vec<Vec<Vec<f64>>> = demos.iter().map(|d| d.warm_start(&layout)).collect();
    let mut params = game.thetas();
    let mut robots = Vec::with_capacity(game.robots.len());
    for i in 0..game.robots.len() {
        let mut p = RobotProblem::new(i, game);
        let report = p.solve(&mut games, &mut zs, &layout, settings, &mut params[i]);
        robots.push(report);
    }
    let residual = robots
        .iter()
        .map(|r| r.residual * r.residual)
        .sum::<f64>()
        .sqrt();
    let status = robots
        .iter()
        .map(|r| r.status)
        .find(|s| *s != Status::Converged)
        .unwrap_or(Status::Converged);
    let seconds = start.elapsed().as_secs_f64();
    let loss = match &settings.loss {
        Some(fwd) => Some(demo_loss(game, &params, demos, fwd, &settings.weights)?),
        None => None,
    };
    Ok(IkktResult {
        params,
        robots,
        residual,
        status,
        seconds,
        loss,
    })
}

/// One demonstration's linearisation of robot i's residual: `K + A Δλ + B Δθ`, with `A`
/// QR-factorised and the projections onto `range(A)⊥` precomputed.
struct DemoBlock {
    /// `∂K/∂λ_i`, `s × Tn`.
    a: Mat<f64>,
    /// `∂K/∂θ_free`, `s × r`.
    b: Mat<f64>,
    /// `K`, `s × 1`.
    k: Mat<f64>,
    /// `P B`.
    pb: Mat<f64>,
    /// `P K`.
    pk: Mat<f64>,
    /// Thin QR of `A` (for the λ solves).
    qr: faer::linalg::solvers::Qr<f64>,
}

impl DemoBlock {
    fn new(a: Mat<f64>, b: Mat<f64>, k: Mat<f64>) -> Self {
        let qr = a.qr();
        let q = qr.compute_thin_Q();
        let pb = &b - &q * (q.transpose() * &b);
        let pk = &k - &q * (q.transpose() * &k);
        DemoBlock {
            a,
            b,
            k,
            pb,
            pk,
            qr,
        }
    }
    fn sq_norm(&self) -> f64 {
        self.k.squared_norm_l2()
    }
}

/// Robot i's IKKT problem over all demonstrations.
struct RobotProblem {
    i: usize,
    /// Indices of the learnable parameters in θ_i.
    free: Vec<usize>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    method: IkktMethod,
    scratch: Scratch,
    out: RobotKkt,
}

impl RobotProblem {
    fn new(i: usize, game: &Game) -> Self {
        let robot = &game.robots[i];
        let free: Vec<usize> = (0..robot.params.len())
            .filter(|&k| robot.params[k].learnable)
            .collect();
        // A parameter enters K_i linearly iff it is only a term's (terminal) weight.
        let nonlinear = |k: usize| {
            robot.model_params.contains(&k) || robot.terms.iter().any(|t| t.params.contains(&k))
        };
        let method = if free.iter().any(|&k| nonlinear(k)) {
            IkktMethod::GaussNewton
        } else {
            IkktMethod::Linear
        };
        RobotProblem {
            i,
            lower: free.iter().map(|&k| robot.params[k].lower).collect(),
            upper: free.iter().map(|&k| robot.params[k].upper).collect(),
            free,
            method,
            scratch: Scratch::default(),
            out: RobotKkt::default(),
        }
    }

    /// Evaluates robot i's rows for every demonstration at θ_free = `theta`, co-states
    /// `lambdas`; returns the blocks and `Σ_d ||K^d||²`.
    fn assemble(
        &mut self,
        games: &mut [Game],
        zs: &mut [Vec<Vec<f64>>],
        layout: &Layout,
        theta: &[f64],
        lambdas: &[Vec<f64>],
    ) -> (Vec<DemoBlock>, f64) {
        let i = self.i;
        let s = layout.size(i);
        let l0 = layout.lambda(i, 1);
        let p = s - l0;
        let r = self.free.len();
        let mut blocks = Vec::with_capacity(games.len());
        let mut merit = 0.0;
        for d in 0..games.len() {
            for (&k, &v) in self.free.iter().zip(theta) {
                games[d].robots[i].params[k].value = v;
            }
            zs[d][i][l0..].copy_from_slice(&lambdas[d]);
            evaluate_robot(
                &games[d],
                layout,
                i,
                &zs[d],
                Order::Full,
                &mut self.scratch,
                &mut self.out,
            );
            let t = &self.out.a_own;
            let mut a = Mat::<f64>::zeros(s, p);
            for e in 0..t.len() {
                let c = t.cols[e] as usize;
                if c >= l0 {
                    a[(t.rows[e] as usize, c - l0)] += t.vals[e];
                }
            }
            let c = &self.out.c;
            let b = Mat::<f64>::from_fn(s, r, |row, j| c[self.free[j] * s + row]);
            let res = &self.out.residual;
            let k = Mat::<f64>::from_fn(s, 1, |row, _| res[row]);
            let block = DemoBlock::new(a, b, k);
            merit += block.sq_norm();
            blocks.push(block);
        }
        (blocks, merit)
    }

    /// The (damped, box-constrained) linearised step: `Δθ_free` and `Δλ^d`, or `None` if a
    /// solve failed.
    fn step(
        &self,
        blocks: &[DemoBlock],
        theta: &[f64],
        mu: f64,
        rank_tol: f64,
        max_step: f64,
    ) -> Option<(Vec<f64>, Vec<Vec<f64>>, f64)> {
        let r = self.free.len();
        let mut delta = vec![0.0; r];
        let mut clamped = vec![false; r];
        if r > 0 {
            let rows: usize = blocks.iter().map(|b| b.pb.nrows()).sum();
            // Marquardt scaling: damp each parameter relative to its column's curvature.
            let diag: Vec<f64> = (0..r)
                .map(|j| {
                    blocks
                        .iter()
                        .map(|b| b.pb.col(j).squared_norm_l2())
                        .sum::<f64>()
                        .max(1e-300)
                })
                .collect();
            // Active set: clamp parameters whose step leaves the box, re-solve the rest.
            for _ in 0..=r {
                let cols: Vec<usize> = (0..r).filter(|&j| !clamped[j]).collect();
                if cols.is_empty() {
                    break;
                }
                let damped = if mu > 0.0 { cols.len() } else { 0 };
                let mut m = Mat::<f64>::zeros(rows + damped, cols.len());
                let mut rhs = Mat::<f64>::zeros(rows + damped, 1);
                let mut o = 0;
                for b in blocks {
                    for row in 0..b.pb.nrows() {
                        let mut v = -b.pk[(row, 0)];
                        for j in 0..r {
                            if clamped[j] {
                                v -= b.pb[(row, j)] * delta[j];
                            }
                        }
                        rhs[(o + row, 0)] = v;
                        for (c, &j) in cols.iter().enumerate() {
                            m[(o + row, c)] = b.pb[(row, j)];
                        }
                    }
                    o += b.pb.nrows();
                }
                if mu > 0.0 {
                    for (c, &j) in cols.iter().enumerate() {
                        m[(rows + c, c)] = (mu * diag[j]).sqrt();
                    }
                }
                let (x, _) = truncated_lstsq(&m, &rhs, rank_tol)?;
                let mut violated = false;
                for (c, &j) in cols.iter().enumerate() {
                    let new = theta[j] + x[c];
                    if new < self.lower[j] || new > self.upper[j] {
                        clamped[j] = true;
                        delta[j] = new.clamp(self.lower[j], self.upper[j]) - theta[j];
                        violated = true;
                    } else {
                        delta[j] = x[c];
                    }
                }
                if !violated {
                    break;
                }
            }
            // Cap the step (the box is convex, so a shortened step stays feasible).
            let size = delta
                .iter()
                .zip(theta)
                .map(|(d, t)| d.abs() / t.abs().max(1.0))
                .fold(0.0, f64::max);
            if size > max_step {
                let s = max_step / size;
                delta.iter_mut().for_each(|d| *d *= s);
            }
        }
        let mut dl = Vec::with_capacity(blocks.len());
        // The linear model's merit Σ_d ||K^d + A^d Δλ^d + B^d Δθ||² (its λ part is optimal:
        // the residual is P^d (K^d + B^d Δθ)).
        let mut predicted = 0.0;
        for b in blocks {
            let kb = Mat::<f64>::from_fn(b.k.nrows(), 1, |row, _| {
                b.k[(row, 0)] + (0..r).map(|j| b.b[(row, j)] * delta[j]).sum::<f64>()
            });
            let mut rhs = -&kb;
            b.qr.solve_lstsq_in_place(&mut rhs);
            let x: Vec<f64> = (0..b.a.ncols()).map(|k| rhs[(k, 0)]).collect();
            if x.iter().any(|v| !v.is_finite()) {
                return None;
            }
            let xm = Mat::<f64>::from_fn(x.len(), 1, |k, _| x[k]);
            predicted += (&kb + &b.a * &xm).squared_norm_l2();
            dl.push(x);
        }
        if delta.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some((delta, dl, predicted))
    }

    /// Numerical rank of the stacked undamped reduced matrix `[P^d B^d]_d`.
    fn rank(&self, blocks: &[DemoBlock], rank_tol: f64) -> usize {
        let r = self.free.len();
        if r == 0 {
            return 0;
        }
        let rows: usize = blocks.iter().map(|b| b.pb.nrows()).sum();
        let mut m = Mat::<f64>::zeros(rows, r);
        let mut o = 0;
        for b in blocks {
            for row in 0..b.pb.nrows() {
                for j in 0..r {
                    m[(o + row, j)] = b.pb[(row, j)];
                }
            }
            o += b.pb.nrows();
        }
        let rhs = Mat::<f64>::zeros(rows, 1);
        truncated_lstsq(&m, &rhs, rank_tol).map_or(0, |(_, rank)| rank)
    }

    /// Robot i's residual `(Σ_d ||K^d||², max_d ||K^d||∞)` only (first derivatives).
    fn residual(
        &mut self,
        games: &mut [Game],
        zs: &mut [Vec<Vec<f64>>],
        layout: &Layout,
        theta: &[f64],
        lambdas: &[Vec<f64>],
    ) -> (f64, f64) {
        let i = self.i;
        let l0 = layout.lambda(i, 1);
        let (mut sq, mut inf) = (0.0, 0.0_f64);
        for d in 0..games.len() {
            for (&k, &v) in self.free.iter().zip(theta) {
                games[d].robots[i].params[k].value = v;
            }
            zs[d][i][l0..].copy_from_slice(&lambdas[d]);
            evaluate_robot(
                &games[d],
                layout,
                i,
                &zs[d],
                Order::Residual,
                &mut self.scratch,
                &mut self.out,
            );
            for &v in &self.out.residual {
                sq += v * v;
                inf = if v.is_finite() {
                    inf.max(v.abs())
                } else {
                    f64::NAN
                };
            }
        }
        (sq, inf)
    }

    fn solve(
        &mut self,
        games: &mut [Game],
        zs: &mut [Vec<Vec<f64>>],
        layout: &Layout,
        settings: &IkktSettings,
        params: &mut [f64],
    ) -> IkktRobotReport {
        let start = Instant::now();
        let i = self.i;
        let p = layout.horizon * layout.n[i];
        let mut theta: Vec<f64> = self.free.iter().map(|&k| params[k]).collect();
        let mut lambdas = vec![vec![0.0; p]; games.len()];
        let (mut blocks, mut merit) = self.assemble(games, zs, layout, &theta, &lambdas);
        let initial_residual = merit.sqrt();
        let mut residual_inf = k_inf(&blocks);
        let mut status = Status::MaxIterations;
        let mut iterations = 0;
        if !merit.is_finite() {
            status = Status::Diverged;
        } else if self.method == IkktMethod::Linear {
            // K is affine in (λ, θ_free): one exact least-squares solve; its ∂K/∂λ and
            // ∂K/∂θ do not depend on the point, so the blocks (and the rank) stay valid.
            match self.step(&blocks, &theta, 0.0, settings.rank_tol, f64::INFINITY) {
                Some((delta, dl, _)) => {
                    iterations = 1;
                    theta.iter_mut().zip(&delta).for_each(|(t, d)| *t += d);
                    lambdas.iter_mut().zip(&dl).for_each(|(l, d)| {
                        l.iter_mut().zip(d).for_each(|(a, b)| *a += b);
                    });
                    let (sq, inf) = self.residual(games, zs, layout, &theta, &lambdas);
                    merit = sq;
                    residual_inf = inf;
                    status = if sq.is_finite() {
                        Status::Converged
                    } else {
                        Status::Diverged
                    };
                }
                None => status = Status::Singular,
            }
        }
        // Gauss–Newton with Levenberg–Marquardt damping (nonlinear parameters).
        let mut mu = 0.0;
        while status == Status::MaxIterations && iterations < settings.max_iters {
            if merit.sqrt() <= settings.residual_tol {
                status = Status::Converged;
                break;
            }
            let Some((delta, dl, predicted)) =
                self.step(&blocks, &theta, mu, settings.rank_tol, settings.max_step)
            else {
                status = Status::Singular;
                break;
            };
            iterations += 1;
            if merit - predicted <= 1e-12 * merit {
                // The linear model promises nothing beyond round-off: a stationary point of
                // the residual (a non-zero minimum for noisy demonstrations).
                status = Status::Converged;
                break;
            }
            let change = delta
                .iter()
                .zip(&theta)
                .map(|(d, t)| d.abs() / t.abs().max(1.0))
                .fold(0.0, f64::max);
            if change <= settings.step_tol {
                // The linearisation proposes no move: a stationary point of the residual —
                // unless the step is only small because it is heavily damped.
                status = if mu <= 1e-3 {
                    Status::Converged
                } else {
                    Status::Stalled
                };
                break;
            }
            let trial_theta: Vec<f64> = theta.iter().zip(&delta).map(|(t, d)| t + d).collect();
            let trial_lambdas: Vec<Vec<f64>> = lambdas
                .iter()
                .zip(&dl)
                .map(|(l, d)| l.iter().zip(d).map(|(a, b)| a + b).collect())
                .collect();
            let (trial_blocks, trial_merit) =
                self.assemble(games, zs, layout, &trial_theta, &trial_lambdas);
            if trial_merit.is_finite() && trial_merit < merit {
                theta = trial_theta;
                lambdas = trial_lambdas;
                blocks = trial_blocks;
                merit = trial_merit;
                residual_inf = k_inf(&blocks);
                mu = if mu < 1e-12 { 0.0 } else { mu / 10.0 };
            } else {
                mu = if mu == 0.0 { 1e-6 } else { mu * 10.0 };
                if mu > 1e12 {
                    status = Status::Stalled;
                }
            }
        }
        if status == Status::MaxIterations && merit.sqrt() <= settings.residual_tol {
            status = Status::Converged;
        }
        for (&k, &v) in self.free.iter().zip(&theta) {
            params[k] = v;
        }
        IkktRobotReport {
            method: self.method,
            status,
            iterations,
            initial_residual,
            residual: merit.sqrt(),
            residual_inf,
            learnable: self.free.len(),
            rank: self.rank(&blocks, settings.rank_tol),
            seconds: start.elapsed().as_secs_f64(),
            costates: lambdas,
        }
    }
}

/// `||K||∞` over the demonstrations' blocks.
fn k_inf(blocks: &[DemoBlock]) -> f64 {
    blocks
        .iter()
        .flat_map(|b| (0..b.k.nrows()).map(move |r| b.k[(r, 0)].abs()))
        .fold(0.0, f64::max)
}

/// Minimum-norm least-squares solution of `m x = rhs` by a thin SVD, singular values below
/// `tol · σ_max` dropped; also returns the numerical rank. `None` if the SVD fails.
fn truncated_lstsq(m: &Mat<f64>, rhs: &Mat<f64>, tol: f64) -> Option<(Vec<f64>, usize)> {
    let c = m.ncols();
    if c == 0 {
        return Some((Vec::new(), 0));
    }
    if m.nrows() == 0 || !m.is_all_finite() || !rhs.is_all_finite() {
        return None;
    }
    let svd = m.thin_svd().ok()?;
    let (u, s, v) = (svd.U(), svd.S().column_vector(), svd.V());
    let smax = (0..s.nrows()).map(|k| s[k]).fold(0.0, f64::max);
    let mut x = vec![0.0; c];
    let mut rank = 0;
    if smax > 0.0 {
        for k in 0..s.nrows() {
            if s[k] > tol * smax {
                rank += 1;
                let coef = (0..u.nrows()).map(|r| u[(r, k)] * rhs[(r, 0)]).sum::<f64>() / s[k];
                for (j, xj) in x.iter_mut().enumerate() {
                    *xj += coef * v[(j, k)];
                }
            }
        }
    }
    Some((x, rank))
}
