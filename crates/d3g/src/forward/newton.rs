//! `newton`: Newton's method on the joint KKT system, sparse LU with the symbolic
//! factorisation reused, backtracking line search on ||K||₂. Stops with
//! [`Status::Interrupted`] at the next iteration once [`interrupt::request`] is called.

use super::best_response::inf_norm;
use super::{finish, finish_evaluated, require_at_least_one, require_positive};
use super::{BestResponseSettings, Sweep};
use super::{ForwardSolver, ForwardWorkspace, Solution, SolverKind, Status};
use crate::error::GameError;
use crate::game::{Game, Layout};
use crate::interrupt;
use crate::kkt::{regularise, Kkt, Order};
use crate::linalg::SparseLu;
use crate::runtime::Traffic;

/// Backtracking line search on `½||K||²`: accepts the first `α = 2^{-k}` with
/// `||K(z + αΔz)||² ≤ (1 − 1e-4·α)·||K(z)||²`.
pub(crate) const MAX_BACKTRACKS: usize = 30;

/// Smallest step length of the plain-Newton attempt after each solved proximal
/// subproblem: an attempt that needs a shorter step is stuck at the stationary point of
/// `||K||²` the continuation is getting out of, and more halvings only spend iterations.
const FINISH_MIN_ALPHA: f64 = 1.0 / 16.0;

/// A step that shrinks `||K||₂` at least this much (full Newton step or chord step) lets
/// the next step reuse its factors (a chord step), which must shrink it as much again.
const CHORD_CONTRACTION: f64 = 0.3;

/// A trial point is evaluated in full (see [`Work::full_at_end`]) when this step's
/// contraction again would take `‖K‖∞` below this fraction of `tol`. Measured (callgrind,
/// grid and quad6 iterations) over 0.1, 0.3, 1, 3 and 10: a wrong guess costs the full
/// evaluation's extra (about 1.3× a residual evaluation), a right one saves the backward's.
const FULL_AT_END_MARGIN: f64 = 0.3;

/// Newton iterations that polish a converged best-response warm-up: from its point
/// (`‖K‖∞ ≤ 1e-6`) Newton converges in a few steps or not at all, and a polish that fails
/// must leave the proximal continuation its budget.
const POLISH_ITERS: usize = 30;

/// Plain Newton (phase 1, from a cold or a warm start) is stalled when `‖K‖₂` fell by less than
/// [`CREEP_DECREASE`] over the last [`CREEP_WINDOW`] iterations: at a stationary point of
/// `‖K‖²` that is not a root the line search accepts ever shorter steps for tens of
/// iterations before it fails (the 6-Burger swap: 120 iterations at `‖K‖₂ ≈ 24.3`), and
/// the warm-up that follows a stall starts from phase 1's start, not from where it stopped.
const CREEP_WINDOW: usize = 5;
const CREEP_DECREASE: f64 = 0.01;
/// Phase 1 is also stalled when each of the last two iterations shrank `‖K‖₂` by less than
/// this: it has stopped (quad6 without `inertia`: three iterations at 6.6377e-2 after
/// falling 1 % per iteration), and three more would not get it anywhere the creep rule
/// lets it go.
const FLAT_DECREASE: f64 = 1e-3;

/// Rounds of the warm-up's second try, with the other sweep (see [`warm_up`]).
const FALLBACK_ROUNDS: usize = 300;

/// The arclength continuation ([`Work::continuation`]): Newton iterations each direction of
/// the path may spend, the corrections per predicted point, and how far `s` may fall
/// (`‖K‖` grow to `(1 − s)·‖K(z₀)‖`) before a direction is given up as leading away.
const ARC_BUDGET: usize = 10;
const ARC_CORRECTIONS: usize = 4;
const ARC_LOWEST_S: f64 = -1.5;
/// A corrected point is on the path when `‖H‖∞` is below this fraction of `‖K(z₀)‖∞`.
const ARC_ON_PATH: f64 = 1e-2;
/// The first predictor step's length along the path.
const ARC_FIRST_STEP: f64 = 8.0;

/// `newton`'s settings.
#[derive(Debug, Clone, PartialEq)]
pub struct NewtonSettings {
    /// Stop when `||K||∞ ≤ tol`.
    pub tol: f64,
    /// Newton iteration limit (all phases together).
    pub max_iters: usize,
    /// Declare divergence when `||K||∞` exceeds this.
    pub divergence: f64,
    /// The best-response run from the start when plain Newton stalls (its converged point
    /// is then polished by Newton); its traffic is counted in the solution's.
    pub warm_up: BestResponseSettings,
}

impl Default for NewtonSettings {
    fn default() -> Self {
        NewtonSettings {
            tol: 1e-9,
            max_iters: 300,
            divergence: 1e12,
            // Coloured (Gauss–Seidel) rounds: where plain Newton stalls, robots usually
            // jam, and Jacobi responses to a jam oscillate (docs/performance.md).
            warm_up: BestResponseSettings {
                tol: 1e-6,
                max_iters: 600,
                sweep: Sweep::Colored,
                ..Default::default()
            },
        }
    }
}

impl ForwardSolver for NewtonSettings {
    fn kind(&self) -> SolverKind {
        SolverKind::Newton
    }

    fn validate(&self) -> Result<(), GameError> {
        require_positive(self.tol, "newton tol")?;
        require_at_least_one(self.max_iters, "newton max_iters")?;
        require_positive(self.divergence, "newton divergence")?;
        self.warm_up.validate()
    }

    fn tol(&self) -> f64 {
        self.tol
    }

    fn max_iters(&self) -> usize {
        self.max_iters
    }

    fn run(
        &self,
        game: &Game,
        layout: &Layout,
        z: Vec<Vec<f64>>,
        ws: &mut ForwardWorkspace,
    ) -> Solution {
        solve(game, layout, self, z, ws)
    }
}

/// The symbolic LU of the joint pattern: `(size, entries, LU)` of the last solve.
type LuCache = Option<(usize, usize, SparseLu)>;

fn solve(
    game: &Game,
    layout: &Layout,
    s: &NewtonSettings,
    z: Vec<Vec<f64>>,
    ws: &mut ForwardWorkspace,
) -> Solution {
    let start = z.clone();
    let mut w = Work::new(ws.lu.take(), std::mem::take(&mut ws.kkt));
    w.full_at_end = ws.full_at_end;
    w.start_full = ws.full_at_end && ws.converged_at_start;
    let threads = s.warm_up.execution.threads();
    w.kkt.set_threads(threads);
    w.trial.set_threads(threads);
    // Phase 1: plain Newton with a line search on ||K||, stalled when ||K|| creeps.
    w.stall_on_creep = true;
    let (mut z, mut status) = w.newton(game, layout, z, None, s.tol, s.max_iters, s.divergence);
    w.stall_on_creep = false;
    // Whether `w.kkt` holds the evaluation at `z` (then the solution's residual and costs
    // are read from it rather than evaluated again).
    let mut kkt_at_z = true;
    let mut traffic = Traffic::default();
    // Phase 2 (if stalled): best-response rounds from the start (each robot improves its
    // own cost by iLQR, or Newton on its own rows near the solution), then Newton to polish.
    // Skipped once a stop is requested (phase 3 then returns `Interrupted` at once).
    if status == Status::Stalled && !interrupt::requested() {
        let br = warm_up(game, layout, &s.warm_up, &start, &mut traffic);
        if br.status == Status::Converged {
            let budget = POLISH_ITERS.min(s.max_iters.saturating_sub(w.iters)).max(1);
            let (next, st) = w.newton(game, layout, br.z, None, s.tol, budget, s.divergence);
            kkt_at_z = st == Status::Converged;
            if st == Status::Converged {
                z = next;
                status = st;
            }
        }
    }
    // Phase 3 (if still stalled): arclength continuation from where plain Newton stalled.
    if status == Status::Stalled && !interrupt::requested() {
        let (next, st) = w.continuation(game, layout, s, &z);
        if st == Status::Converged {
            z = next;
            status = st;
            kkt_at_z = true;
        }
    }
    // Phase 4 (if still stalled): proximal-point continuation.
    if status == Status::Stalled {
        (z, status) = w.proximal(game, layout, s, z);
        kkt_at_z = false;
    }
    if status == Status::Stalled && w.iters >= s.max_iters {
        status = Status::MaxIterations;
    }
    let iters = w.iters;
    ws.lu = w.take_cache(layout);
    ws.final_full = kkt_at_z && w.kkt_full && status == Status::Converged;
    ws.converged_at_start = w.converged_at_start && status == Status::Converged;
    let sol = if kkt_at_z {
        finish_evaluated(&w.kkt, SolverKind::Newton, status, iters, traffic, z)
    } else {
        finish(game, layout, SolverKind::Newton, status, iters, traffic, z)
    };
    ws.kkt = [w.kkt, w.trial];
    sol
}

/// Newton's best-response warm-up: rounds with the settings' sweep and, where they break
/// (diverged, singular), with the other sweep ([`FALLBACK_ROUNDS`] rounds). Coloured
/// rounds get robots out of a jam where Jacobi rounds oscillate (the diametral swap), but
/// on other games they diverge where Jacobi rounds converge (unicycle-crossing at some
/// parameters): neither sweep is enough alone. Rounds that only ran out of their budget
/// were still converging, more slowly than the other sweep would (Gauss–Seidel against
/// Jacobi), so they get no second try. The traffic of both is added to `traffic`.
fn warm_up(
    game: &Game,
    layout: &Layout,
    settings: &BestResponseSettings,
    start: &[Vec<f64>],
    traffic: &mut Traffic,
) -> Solution {
    let first = super::best_response::solve(game, layout, settings, start.to_vec());
    traffic.add(&first.traffic);
    let broke = matches!(first.status, Status::Diverged | Status::Singular);
    if !broke || interrupt::requested() {
        return first;
    }
    let other = BestResponseSettings {
        sweep: match settings.sweep {
            Sweep::Jacobi => Sweep::Colored,
            Sweep::Colored => Sweep::Jacobi,
        },
        max_iters: FALLBACK_ROUNDS.min(settings.max_iters),
        ..settings.clone()
    };
    let second = super::best_response::solve(game, layout, &other, start.to_vec());
    traffic.add(&second.traffic);
    second
}

struct Work {
    /// The KKT system at the current point: its residual always, `A` after a step's
    /// Jacobian evaluation.
    kkt: Kkt,
    trial: Kkt,
    /// The LU of the joint pattern, analysed at the first step (or taken from the cache).
    lu: Option<SparseLu>,
    /// The previous solve's LU, reused if the pattern matches.
    cached: LuCache,
    /// Entries of the pattern (known after the first Jacobian evaluation).
    nnz: usize,
    vals: Vec<f64>,
    iters: usize,
    /// Smallest step length the line search tries (0: all `MAX_BACKTRACKS` halvings).
    min_alpha: f64,
    /// Stop as stalled when `‖K‖₂` creeps (see [`CREEP_WINDOW`]): phase 1 only.
    stall_on_creep: bool,
    /// Evaluate a trial expected to end the solve with `Order::Full` (see
    /// [`super::ForwardWorkspace::full_at_end`]).
    full_at_end: bool,
    /// Whether `kkt` holds an `Order::Full` evaluation (at the current point).
    kkt_full: bool,
    /// Evaluate a plain solve's start with `Order::Full` when it has factors to try (see
    /// [`super::ForwardWorkspace::converged_at_start`]).
    start_full: bool,
    /// Whether the last plain solve converged at its start, without a step.
    converged_at_start: bool,
    /// The last step phase 1 took (`α Δz`, flattened): where it was heading when it
    /// stalled, which orients the continuation ([`Work::follow_path`]).
    last_step: Vec<f64>,
}

impl Work {
    /// With the previous solve's LU and KKT buffers (reused: no reallocation).
    fn new(cached: LuCache, [kkt, trial]: [Kkt; 2]) -> Work {
        Work {
            kkt,
            trial,
            lu: None,
            cached,
            nnz: 0,
            vals: Vec::new(),
            iters: 0,
            min_alpha: 0.0,
            stall_on_creep: false,
            full_at_end: false,
            kkt_full: false,
            start_full: false,
            converged_at_start: false,
            last_step: Vec::new(),
        }
    }

    /// The LU for the pattern of `self.kkt` (evaluated with a Jacobian): the cached
    /// symbolic analysis when size and entry count match, else a new one. `None` if the
    /// pattern cannot be analysed.
    fn lu(&mut self, game: &Game, layout: &Layout) -> Option<&mut SparseLu> {
        if self.lu.is_none() {
            self.nnz = self
                .kkt
                .robots
                .iter()
                .map(|r| r.a_own.len() + r.a_nbr.iter().map(|t| t.len()).sum::<usize>())
                .sum();
            self.lu = match self.cached.take() {
                Some((n, e, lu)) if n == layout.total && e == self.nnz => Some(lu),
                _ => {
                    let (rows, cols) = self.kkt.pattern(game, layout);
                    Some(SparseLu::joint(layout.total, &rows, &cols, &layout.stage_order()).ok()?)
                }
            };
        }
        self.lu.as_mut()
    }

    /// Factors a chord step can use: this solve's LU once it has one, else the previous
    /// solve's if it is factored and of this size (a different pattern of the same size
    /// only gives a poor step, which the chord test rejects).
    fn reusable_factors(&self, layout: &Layout) -> Option<&SparseLu> {
        match (&self.lu, &self.cached) {
            (Some(lu), _) => lu.is_factored().then_some(lu),
            (None, Some((n, _, lu))) => (*n == layout.total && lu.is_factored()).then_some(lu),
            (None, None) => None,
        }
    }

    /// What the next solve of the same game reuses.
    fn take_cache(&mut self, layout: &Layout) -> LuCache {
        match self.lu.take() {
            Some(lu) => Some((layout.total, self.nnz, lu)),
            None => self.cached.take(),
        }
    }

    /// Arclength continuation on the Newton homotopy `H(z, s) = K(z) − (1 − s)·K(z₀)` from
    /// `(z₀, s = 0)` to `s ≥ 1`, then plain Newton. Where plain Newton stalls, `z₀` is
    /// (nearly) a minimum of `‖K‖²` that is no root: `A` is nearly singular along some
    /// direction and the path through `z₀` turns there (both ways `‖K‖` grows first). The
    /// path is followed through such turns by predictor steps (along the tangent at `z₀`,
    /// then along secants) and Newton corrections on the plane orthogonal to each, with `s`
    /// free, so `‖K‖` may grow
    /// on the way (quad6 without `inertia`: the team's common sideways mode, docs/
    /// performance.md). Neither direction is known to lead to a root; at `z₀` both start
    /// with `s` falling. First the one that heads back against phase 1's last step
    /// (measured on quad6: the one that reaches `s = 1` from both stall points tried, while
    /// the sign of the Newton step there flips between them; without such a step, the one
    /// against the Newton step), then the other; a direction is given up when `s` falls
    /// below [`ARC_LOWEST_S`], its steps shrink to nothing or it spends [`ARC_BUDGET`]
    /// iterations. Returns `Stalled` when neither reaches `s = 1`.
    fn continuation(
        &mut self,
        game: &Game,
        layout: &Layout,
        st: &NewtonSettings,
        z0: &[Vec<f64>],
    ) -> (Vec<Vec<f64>>, Status) {
        for forward in [true, false] {
            let budget = (self.iters + ARC_BUDGET).min(st.max_iters);
            match self.follow_path(game, layout, z0, forward, budget) {
                Some(z) if !interrupt::requested() => {
                    let budget = st.max_iters.saturating_sub(self.iters).clamp(1, 20);
                    let (z, status) =
                        self.newton(game, layout, z, None, st.tol, budget, st.divergence);
                    if status == Status::Converged {
                        return (z, status);
                    }
                }
                _ => {}
            }
            if interrupt::requested() {
                break;
            }
        }
        (z0.to_vec(), Status::Stalled)
    }

    /// Follows the homotopy path of [`Work::continuation`] from `z₀` in the first direction
    /// (`forward`) or the other; the point where it reaches `s = 1`, or `None`.
    /// The first predictor follows the exact tangent `(−A⁻¹K₀, 1)` at `z₀`, each later one
    /// the secant through the last two points on the path (no factorisation: the
    /// corrections that follow put the point back on the path either way).
    fn follow_path(
        &mut self,
        game: &Game,
        layout: &Layout,
        z0: &[Vec<f64>],
        forward: bool,
        budget: usize,
    ) -> Option<Vec<Vec<f64>>> {
        self.kkt.evaluate(game, layout, z0, Order::Jacobian);
        let k0 = self.kkt.residual();
        let on_path = ARC_ON_PATH * inf_norm(&k0);
        self.iters += 1;
        let mut cols = vec![k0.clone()];
        if !self.factor_solve(game, layout, &mut cols) {
            return None;
        }
        // The tangent ±(−A⁻¹K₀, 1), normalised: first the sign that heads back against
        // phase 1's last step (or, without one, against the Newton step −A⁻¹K₀).
        let w = &cols[0];
        let norm = (dot(w, w) + 1.0).sqrt();
        let along = dot(w, &self.last_step);
        let first = if self.last_step.len() == w.len() && along != 0.0 {
            along.signum()
        } else {
            -1.0
        };
        let sign = if forward { first } else { -first };
        let mut tz: Vec<f64> = w.iter().map(|v| -sign * v / norm).collect();
        let mut ts = sign / norm;
        let (mut z, mut s) = (z0.to_vec(), 0.0f64);
        // Step length along the path (in the unknowns' own units), doubled after a step
        // that needed at most one correction, halved after one that failed.
        let mut h = ARC_FIRST_STEP;
        // (`s < 1` at every pass: a step that reaches 1 returns.)
        while self.iters < budget {
            if interrupt::requested() {
                return None;
            }
            let mut moved = None;
            while moved.is_none() && self.iters < budget && h > 1e-6 {
                // A step that would pass s = 1 is cut to land there, and corrected with s
                // held at 1: plain Newton on K, which finishes from there.
                let lands = ts > 0.0 && s + h * ts >= 1.0;
                let length = if lands { (1.0 - s) / ts } else { h };
                let predicted = (step(layout, &z, &tz, length), s + length * ts);
                match self.correct(
                    game,
                    layout,
                    predicted,
                    (&tz, ts),
                    lands,
                    &k0,
                    on_path,
                    budget,
                ) {
                    Some((zc, sc, corrections)) => {
                        moved = Some((zc, sc, lands));
                        if corrections <= 1 {
                            h *= 2.0;
                        }
                    }
                    None => h *= 0.5,
                }
            }
            let (zc, sc, landed) = moved?;
            if landed {
                return Some(zc);
            }
            // The secant from the last point to this one: the next predictor.
            let dz: Vec<f64> = flatten(&zc)
                .iter()
                .zip(flatten(&z))
                .map(|(a, b)| a - b)
                .collect();
            let ds = sc - s;
            let norm = (dot(&dz, &dz) + ds * ds).sqrt();
            if !norm.is_finite() || norm == 0.0 {
                return None;
            }
            tz = dz.iter().map(|v| v / norm).collect();
            ts = ds / norm;
            if sc >= 1.0 {
                // The corrections carried s past 1 (the path turned within the step): the
                // secant's point at s = 1, corrected with s held there.
                let f = (1.0 - s) / (sc - s);
                let back: Vec<f64> = dz.iter().map(|v| f * v).collect();
                let at_one = step(layout, &z, &back, 1.0);
                if let Some((zl, _, _)) = self.correct(
                    game,
                    layout,
                    (at_one, 1.0),
                    (&tz, ts),
                    true,
                    &k0,
                    on_path,
                    budget,
                ) {
                    return Some(zl);
                }
                return Some(zc);
            }
            (z, s) = (zc, sc);
            if s < ARC_LOWEST_S {
                return None;
            }
        }
        None
    }

    /// Up to [`ARC_CORRECTIONS`] Newton corrections of `H = 0` from the predicted point
    /// `(z_p, s_p)`: on the plane through it orthogonal to the predictor `(tz, ts)`, with
    /// `s` free, or with `s` held (`pinned`: the step that lands at `s = 1`). The corrected
    /// point, its `s` and the corrections it took, with `self.kkt` evaluated there with its
    /// Jacobian; `None` if it did not reach the path.
    #[allow(clippy::too_many_arguments)]
    fn correct(
        &mut self,
        game: &Game,
        layout: &Layout,
        (zp, sp): (Vec<Vec<f64>>, f64),
        (tz, ts): (&[f64], f64),
        pinned: bool,
        k0: &[f64],
        on_path: f64,
        budget: usize,
    ) -> Option<(Vec<Vec<f64>>, f64, usize)> {
        let zp_flat = if pinned { Vec::new() } else { flatten(&zp) };
        let (mut zc, mut sc) = (zp, sp);
        for corrections in 0..=ARC_CORRECTIONS {
            self.trial.evaluate(game, layout, &zc, Order::Jacobian);
            let res: Vec<f64> = self
                .trial
                .residual()
                .iter()
                .zip(k0)
                .map(|(k, q)| k - (1.0 - sc) * q)
                .collect();
            let r = inf_norm(&res);
            if !r.is_finite() {
                return None;
            }
            if r <= on_path {
                std::mem::swap(&mut self.kkt, &mut self.trial);
                return Some((zc, sc, corrections));
            }
            if corrections == ARC_CORRECTIONS || self.iters >= budget {
                return None;
            }
            // A Δz + K₀ Δs = −H and tᵀ(Δz, Δs) = −tᵀ(z − z_p, s − s_p) (or Δs = 0), by
            // two solves with A's factors.
            std::mem::swap(&mut self.kkt, &mut self.trial);
            self.iters += 1;
            let mut cols = vec![res.iter().map(|v| -v).collect()];
            if !pinned {
                cols.push(k0.to_vec());
            }
            if !self.factor_solve(game, layout, &mut cols) {
                return None;
            }
            if pinned {
                zc = step(layout, &zc, &cols[0], 1.0);
                continue;
            }
            let (a, b) = (&cols[0], &cols[1]);
            // tᵀ(z − z_p, s − s_p): how far the iterate is off the plane.
            let g = flatten(&zc)
                .iter()
                .zip(&zp_flat)
                .zip(tz)
                .map(|((c, p), t)| t * (c - p))
                .sum::<f64>()
                + ts * (sc - sp);
            let ds = (-g - dot(tz, a)) / (ts - dot(tz, b));
            let dz: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y * ds).collect();
            zc = step(layout, &zc, &dz, 1.0);
            sc += ds;
        }
        None
    }

    /// Factors `A` (evaluated with its Jacobian in `self.kkt`) and solves it for each
    /// column in place; `false` if singular.
    fn factor_solve(&mut self, game: &Game, layout: &Layout, cols: &mut [Vec<f64>]) -> bool {
        regularised_values(&self.kkt, layout, 0.0, false, &mut self.vals);
        let vals = std::mem::take(&mut self.vals);
        let ok = self.lu(game, layout).is_some_and(|lu| {
            lu.factor(&vals).is_ok() && cols.iter_mut().all(|c| lu.solve_in_place(c).is_ok())
        });
        self.vals = vals;
        ok
    }

    /// Proximal-point continuation from a stalled `z`. Each outer step solves
    /// `K(z) + ρP(z − z̄) = 0` from the anchor `z̄` (P = 1 on x and u rows, 0 on λ rows),
    /// whose merit `||K_ρ||` may let `||K||` rise on the way out of a stationary point of
    /// `||K||²`; ρ shrinks geometrically after each solved subproblem and the last phase is
    /// plain Newton again (ρ = 0), so the final point solves `K = 0` itself.
    fn proximal(
        &mut self,
        game: &Game,
        layout: &Layout,
        s: &NewtonSettings,
        mut z: Vec<Vec<f64>>,
    ) -> (Vec<Vec<f64>>, Status) {
        let mut status = Status::Stalled;
        let mut rho: f64 = 1.0;
        let budget_total = s.max_iters;
        while status == Status::Stalled && self.iters < budget_total {
            // (An interrupted subproblem may return before iterating: stop here, not spin.)
            if interrupt::requested() {
                status = Status::Interrupted;
                break;
            }
            let anchor = z.clone();
            let budget = (budget_total - self.iters).min(20);
            let prox = Some((anchor.as_slice(), rho));
            let (next, st) = self.newton(game, layout, z, prox, 1e-6, budget, s.divergence);
            z = next;
            match st {
                Status::Converged => {
                    rho *= 0.3;
                    // Try to finish with plain Newton from here.
                    let budget = (budget_total.saturating_sub(self.iters)).clamp(1, 15);
                    self.min_alpha = FINISH_MIN_ALPHA;
                    let (next, st) =
                        self.newton(game, layout, z.clone(), None, s.tol, budget, s.divergence);
                    self.min_alpha = 0.0;
                    if st == Status::Converged {
                        z = next;
                        status = st;
                    } else if self.kkt.residual_inf() < 1e-2 {
                        z = next;
                    }
                }
                Status::Singular | Status::Diverged | Status::Interrupted => {
                    status = st;
                    break;
                }
                _ => rho *= 3.0,
            }
            if rho > 1e6 {
                break;
            }
        }
        (z, status)
    }

    /// Newton on `K(z) + ρP(z − z̄) = 0` (`prox = Some((z̄, ρ))`) or `K(z) = 0`, line search on
    /// the norm of that residual. Leaves `self.kkt` evaluated at the returned point (its
    /// residual; `A` only if a step was attempted there or it is the start): the Jacobian is
    /// evaluated only where a step is taken (and at the start), never at a final point
    /// reached by a step. After a full step that shrank `||K||` by [`CHORD_CONTRACTION`]
    /// the next steps try the same factors first ([`Work::chord_step`]).
    #[allow(clippy::too_many_arguments)]
    fn newton(
        &mut self,
        game: &Game,
        layout: &Layout,
        mut z: Vec<Vec<f64>>,
        prox: Option<(&[Vec<f64>], f64)>,
        tol: f64,
        max_iters: usize,
        divergence: f64,
    ) -> (Vec<Vec<f64>>, Status) {
        // Whether the next step tries the factors at hand first (a chord step, see
        // [`Work::chord_step`]): those of this call's last Jacobian after a step that
        // contracted fast, or at the start of a plain solve the previous solve's (a
        // learner's warm start at nearby parameters; lent to its backward, which may have
        // refreshed them at the last equilibrium).
        let mut chord = prox.is_none() && self.reusable_factors(layout).is_some();
        // Without factors to try, the start is evaluated with its Jacobian: a solve that has
        // to iterate steps from there, and one evaluation is cheaper than a residual and then
        // the Jacobian.
        // With factors to try, the start is evaluated for its residual only, or in full
        // when the last solve converged at its start (this one likely does too, and its
        // gradient then needs no second evaluation; if not, the Jacobian is at hand).
        let order = match (chord, self.start_full && prox.is_none()) {
            (true, false) => Order::Residual,
            (true, true) => Order::Full,
            (false, _) => Order::Jacobian,
        };
        self.kkt.evaluate(game, layout, &z, order);
        self.kkt_full = order == Order::Full;
        self.converged_at_start = false;
        let mut jacobian_at_z = order != Order::Residual;
        let mut k = 0;
        let (mut scale, mut prev) = (1.0f64, f64::INFINITY);
        // ‖A‖_max of the last Jacobian evaluated (that of the step to `z`): the trial points
        // are evaluated for their residual only, so `self.kkt` holds no A at the checks.
        let mut a_max = 0.0f64;
        // ‖K‖₂ at each iterate (for the creep test).
        let mut norms = Vec::new();
        loop {
            let res = prox_residual(&self.kkt, layout, &z, prox);
            let r = res.iter().fold(0.0f64, |m, v| {
                if v.is_finite() && m.is_finite() {
                    m.max(v.abs())
                } else {
                    f64::NAN
                }
            });
            // Scaled tolerances (docs/maths.md): divergence is a growth by `divergence` over
            // the start's max(1, ‖K(z_start)‖∞); where `tol` is below what rounding leaves
            // (large weights or states) the rounding floor is enough once a step stops
            // halving ‖K‖, and at a stall or the limit ‖K‖∞ ≤ tol·max(1, ‖K(z_start)‖∞) is.
            if k == 0 && r.is_finite() {
                scale = r.max(1.0);
            }
            if !r.is_finite() || r > divergence * scale {
                return (z, Status::Diverged);
            }
            // At the rounding floor and no longer halving: nothing more to gain.
            if r <= tol || (r > 0.5 * prev && r <= rounding_floor(a_max, &z)) {
                self.converged_at_start = k == 0 && prox.is_none();
                return (z, Status::Converged);
            }
            // A requested stop (Ctrl-C from Python, a signal handler): checked once per
            // iteration, so it takes effect within one factorisation and line search.
            if interrupt::requested() {
                return (z, Status::Interrupted);
            }
            // A trial expected to meet `tol` (this step's contraction again, with a
            // margin) is evaluated in full when a gradient follows: a right guess saves the
            // backward's evaluation, a wrong one costs the difference once.
            let order = if self.full_at_end
                && prox.is_none()
                && prev.is_finite()
                && r * (r / prev) <= FULL_AT_END_MARGIN * tol
            {
                Order::Full
            } else {
                Order::Residual
            };
            prev = r;
            let give_up = |a_max: f64, z: &[Vec<f64>], st| {
                if r <= tol * scale || r <= rounding_floor(a_max, z) {
                    Status::Converged
                } else {
                    st
                }
            };
            if self.stall_on_creep {
                norms.push(squared_norm(&res).sqrt());
                let n = norms.len();
                let flat = n > 2
                    && norms[n - 1] > (1.0 - FLAT_DECREASE) * norms[n - 2]
                    && norms[n - 2] > (1.0 - FLAT_DECREASE) * norms[n - 3];
                if flat
                    || (n > CREEP_WINDOW
                        && norms[n - 1] > (1.0 - CREEP_DECREASE) * norms[n - 1 - CREEP_WINDOW])
                {
                    let st = give_up(a_max, &z, Status::Stalled);
                    return (z, st);
                }
            }
            if k == max_iters {
                let st = give_up(a_max, &z, Status::MaxIterations);
                return (z, st);
            }
            k += 1;
            self.iters += 1;
            if chord {
                if let Some(next) = self.chord_step(game, layout, &z, &res, prox, order) {
                    z = next;
                    continue;
                }
                chord = false;
            }
            // (A full evaluation holds the Jacobian too.)
            if !jacobian_at_z && !self.kkt_full {
                self.kkt.evaluate(game, layout, &z, Order::Jacobian);
                self.kkt_full = false;
            }
            jacobian_at_z = false;
            a_max = jacobian_max(&self.kkt);
            let res = prox_residual(&self.kkt, layout, &z, prox);
            regularised_values(
                &self.kkt,
                layout,
                prox.map_or(0.0, |p| p.1),
                prox.is_some(),
                &mut self.vals,
            );
            let mut dz: Vec<f64> = res.iter().map(|v| -v).collect();
            let vals = std::mem::take(&mut self.vals);
            let solved = self
                .lu(game, layout)
                .is_some_and(|lu| lu.factor(&vals).is_ok() && lu.solve_in_place(&mut dz).is_ok());
            self.vals = vals;
            if !solved {
                return (z, Status::Singular);
            }
            let merit0 = squared_norm(&res);
            let mut alpha = 1.0;
            let mut accepted = false;
            // At the rounding floor a full step that does not decrease ||K|| meets rounding
            // noise, which shorter steps do not get below: one trial, then stop converged.
            let backtracks = if r <= rounding_floor(a_max, &z) {
                1
            } else {
                MAX_BACKTRACKS
            };
            for _ in 0..backtracks {
                if alpha < self.min_alpha {
                    break;
                }
                let trial = step(layout, &z, &dz, alpha);
                let order = if alpha == 1.0 { order } else { Order::Residual };
                self.trial.evaluate(game, layout, &trial, order);
                let merit = squared_norm(&prox_residual(&self.trial, layout, &trial, prox));
                if merit.is_finite() && merit <= (1.0 - 1e-4 * alpha) * merit0 {
                    z = trial;
                    if self.stall_on_creep {
                        self.last_step.clear();
                        self.last_step.extend(dz.iter().map(|d| alpha * d));
                    }
                    std::mem::swap(&mut self.kkt, &mut self.trial);
                    self.kkt_full = order == Order::Full;
                    accepted = true;
                    chord = alpha == 1.0 && merit <= CHORD_CONTRACTION.powi(2) * merit0;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                let st = give_up(a_max, &z, Status::Stalled);
                return (z, st);
            }
        }
    }

    /// A chord step: `Δz = −A₀⁻¹ K(z)` with the factors `A₀` at hand ([`Work::reusable_factors`]:
    /// this call's last Jacobian, or the previous solve's), no Jacobian evaluation and no
    /// factorisation; taken only if it shrinks the residual's norm by [`CHORD_CONTRACTION`];
    /// `None` otherwise (then `z` gets a Newton step). Near a root after a full Newton step
    /// the chord iteration contracts by about `‖z − z₀‖` per step: a warm-started solve
    /// needs one factorisation instead of two or more.
    fn chord_step(
        &mut self,
        game: &Game,
        layout: &Layout,
        z: &[Vec<f64>],
        res: &[f64],
        prox: Option<(&[Vec<f64>], f64)>,
        order: Order,
    ) -> Option<Vec<Vec<f64>>> {
        let mut dz: Vec<f64> = res.iter().map(|v| -v).collect();
        self.reusable_factors(layout)?
            .solve_in_place(&mut dz)
            .ok()?;
        let trial = step(layout, z, &dz, 1.0);
        self.trial.evaluate(game, layout, &trial, order);
        let merit0 = squared_norm(res);
        let merit = squared_norm(&prox_residual(&self.trial, layout, &trial, prox));
        if merit.is_finite() && merit <= CHORD_CONTRACTION.powi(2) * merit0 {
            std::mem::swap(&mut self.kkt, &mut self.trial);
            self.kkt_full = order == Order::Full;
            Some(trial)
        } else {
            None
        }
    }
}

/// What rounding alone leaves in `‖K‖∞` at `z`: `64 ε ‖A‖_max max(1, ‖z‖∞)` (docs/maths.md),
/// with `a_max = ‖A‖_max` of the last Jacobian evaluated.
fn rounding_floor(a_max: f64, z: &[Vec<f64>]) -> f64 {
    let zmax = z.iter().flatten().fold(1.0f64, |m, v| m.max(v.abs()));
    64.0 * f64::EPSILON * a_max * zmax
}

/// `‖A‖_max`: the largest entry of the Jacobian in `kkt` (zero where only the residual was
/// evaluated).
fn jacobian_max(kkt: &Kkt) -> f64 {
    kkt.robots
        .iter()
        .flat_map(|r| {
            r.a_own
                .vals
                .iter()
                .chain(r.a_nbr.iter().flat_map(|t| &t.vals))
        })
        .fold(0.0f64, |m, v| m.max(v.abs()))
}

/// `Σ aᵢbᵢ`.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The unknowns stacked robot after robot.
fn flatten(z: &[Vec<f64>]) -> Vec<f64> {
    z.iter().flatten().copied().collect()
}

/// `Σ v²`, the line-search merit `||K||₂²` of a stacked residual.
fn squared_norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// `K(z) + ρP(z − z̄)` stacked.
fn prox_residual(
    kkt: &Kkt,
    layout: &Layout,
    z: &[Vec<f64>],
    prox: Option<(&[Vec<f64>], f64)>,
) -> Vec<f64> {
    let mut r = kkt.residual();
    if let Some((anchor, rho)) = prox {
        for (i, zi) in z.iter().enumerate() {
            let o = layout.offset[i];
            for k in 0..layout.lambda(i, 1) {
                r[o + k] += rho * (zi[k] - anchor[i][k]);
            }
        }
    }
    r
}

/// Values of `A + μD` in pattern order (see [`regularise`]); with `primal_only` the λ rows
/// are left alone (`A + μP`).
fn regularised_values(kkt: &Kkt, layout: &Layout, mu: f64, primal_only: bool, vals: &mut Vec<f64>) {
    vals.clear();
    for (i, rk) in kkt.robots.iter().enumerate() {
        let start = vals.len();
        vals.extend_from_slice(&rk.a_own.vals);
        regularise(layout, i, &mut vals[start..], mu, primal_only);
        for t in &rk.a_nbr {
            vals.extend_from_slice(&t.vals);
        }
    }
}

/// `z + α Δz` with `Δz` stacked.
pub(crate) fn step(layout: &Layout, z: &[Vec<f64>], dz: &[f64], alpha: f64) -> Vec<Vec<f64>> {
    z.iter()
        .enumerate()
        .map(|(i, zi)| {
            let o = layout.offset[i];
            zi.iter()
                .zip(&dz[o..o + zi.len()])
                .map(|(a, d)| a + alpha * d)
                .collect()
        })
        .collect()
}
