//! The KKT system of the open-loop Nash equilibrium.
//!
//! Robot i's rows are `K_i = ∇_{z_i} H_i` with `H_i = J_i + Σ_t (λ^{t+1})ᵀ(f(x^t, u^t) − x^{t+1})`,
//! ordered like `z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T})`. Hence `A_ii = ∇²_{z_i} H_i` is
//! symmetric, `A_ij` (j a neighbour) holds `∂²c_i/∂(x_i,u_i)∂x_j` at equal time steps, and
//! `C_i = ∂K_i/∂θ_i`. Robot i evaluates its blocks from its own and its neighbours' data only.

use std::cell::Cell;

use crate::cost::{Agent, Coupling, DynTerm, TermContext};
use crate::game::{Game, Layout, Robot, TermInstance};
use crate::model::{DynModel, Kinematics, StepDerivatives};
use crate::scalar::{
    gradient, jacobian, second_derivatives_cols, Dual64, HyperDual64, LocalDerivatives, Scalar,
};

/// Sparse entries `(row, col, value)`, duplicates summed. The emission order is fixed for a
/// game, so the pattern (and a symbolic factorisation) can be reused.
#[derive(Debug, Clone, Default)]
pub struct Triplets {
    /// Row indices.
    pub rows: Vec<u32>,
    /// Column indices.
    pub cols: Vec<u32>,
    /// Values.
    pub vals: Vec<f64>,
}

impl Triplets {
    fn clear(&mut self) {
        self.rows.clear();
        self.cols.clear();
        self.vals.clear();
    }
    #[inline]
    fn push(&mut self, r: usize, c: usize, v: f64) {
        self.rows.push(r as u32);
        self.cols.push(c as u32);
        self.vals.push(v);
    }
    /// `out += M y`.
    pub fn mul_add(&self, y: &[f64], out: &mut [f64]) {
        for k in 0..self.vals.len() {
            out[self.rows[k] as usize] += self.vals[k] * y[self.cols[k] as usize];
        }
    }
    /// `out += Mᵀ y`.
    pub fn mul_t_add(&self, y: &[f64], out: &mut [f64]) {
        for k in 0..self.vals.len() {
            out[self.cols[k] as usize] += self.vals[k] * y[self.rows[k] as usize];
        }
    }
    /// Number of stored entries.
    pub fn len(&self) -> usize {
        self.vals.len()
    }
    /// Whether no entry is stored.
    pub fn is_empty(&self) -> bool {
        self.vals.is_empty()
    }
}

/// What to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Residual and cost only (first derivatives).
    Residual,
    /// Residual, cost, `A_ii`, `A_ij` and `C_i` (second derivatives).
    Full,
    /// As `Full` without `C` (forward solves need only `A`): the parameter columns of the
    /// local second derivatives are skipped.
    Jacobian,
    /// As `Jacobian`, but without the dynamics curvature `λᵀ∇²f` in `A` (same pattern,
    /// those values zero): the Gauss–Newton matrix of iLQR.
    GaussNewton,
}

/// Robot i's part of the KKT system at a point.
#[derive(Debug, Clone, Default)]
pub struct RobotKkt {
    /// `K_i`.
    pub residual: Vec<f64>,
    /// `J_i` (running plus terminal cost).
    pub cost: f64,
    /// `A_ii` (local indices); its first `size_i` entries are the diagonal `(k, k)`.
    pub a_own: Triplets,
    /// `A_ij` for each neighbour j, in the graph's neighbour order (local row, neighbour col).
    pub a_nbr: Vec<Triplets>,
    /// `C_i`, `size_i × r_i`, column-major.
    pub c: Vec<f64>,
    /// Number of parameters r_i.
    pub n_params: usize,
    /// `∂K_i/∂x_i^0`, `size_i × n_i`, column-major (`Order::Full` only): how robot i's
    /// rows move with its own initial state (the first dynamics constraint and the t = 0
    /// stage terms), the columns of a learnable initial state.
    pub x0_own: Vec<f64>,
    /// `∂K_i/∂x_j^0` for each neighbour j (graph order), `size_i × n_j`, column-major
    /// (`Order::Full` only; non-zero only for terms that couple u_i^0 with x_j^0).
    pub x0_nbr: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, Copy)]
enum Target {
    /// Component k of an initial state: robot i's own (`slot` 0) or its neighbour's in
    /// graph slot `slot − 1`. Not an unknown: its derivatives go to `x0_own`/`x0_nbr`.
    Initial(usize, usize),
    Own(usize),
    Neighbour(usize, usize),
    Param(usize),
}

/// Dispatch from a concrete AD scalar to the object-safe model and term methods.
pub(crate) trait Ad: Scalar {
    fn kin(m: &dyn DynModel, x: &[Self]) -> Kinematics<Self>;
    fn step(m: &dyn DynModel, x: &[Self], u: &[Self], p: &[Self], dt: f64, out: &mut [Self]);
    fn feature(
        t: &dyn DynTerm,
        c: &TermContext,
        me: &Agent<Self>,
        others: &[Agent<Self>],
        p: &[Self],
    ) -> Self;
    /// The term's affine residuals (`None` for the hyper-dual type: not needed).
    fn residuals(
        t: &dyn DynTerm,
        c: &TermContext,
        me: &Agent<Self>,
        others: &[Agent<Self>],
        p: &[Self],
        out: &mut [Self],
    ) -> Option<usize>;
}

macro_rules! impl_ad {
    ($t:ty, $kin:ident, $step:ident, $feat:ident, $res:ident) => {
        impl Ad for $t {
            fn kin(m: &dyn DynModel, x: &[Self]) -> Kinematics<Self> {
                m.$kin(x)
            }
            fn step(
                m: &dyn DynModel,
                x: &[Self],
                u: &[Self],
                p: &[Self],
                dt: f64,
                out: &mut [Self],
            ) {
                m.$step(x, u, p, dt, out)
            }
            fn feature(
                t: &dyn DynTerm,
                c: &TermContext,
                me: &Agent<Self>,
                others: &[Agent<Self>],
                p: &[Self],
            ) -> Self {
                t.$feat(c, me, others, p)
            }
            fn residuals(
                t: &dyn DynTerm,
                c: &TermContext,
                me: &Agent<Self>,
                others: &[Agent<Self>],
                p: &[Self],
                out: &mut [Self],
            ) -> Option<usize> {
                $res!(t, c, me, others, p, out)
            }
        }
    };
}
macro_rules! residuals_f64 {
    ($t:ident, $c:ident, $me:ident, $o:ident, $p:ident, $out:ident) => {
        $t.affine_residuals_f64($c, $me, $o, $p, $out)
    };
}
macro_rules! residuals_dual {
    ($t:ident, $c:ident, $me:ident, $o:ident, $p:ident, $out:ident) => {
        $t.affine_residuals_dual($c, $me, $o, $p, $out)
    };
}
macro_rules! no_residuals {
    ($t:ident, $c:ident, $me:ident, $o:ident, $p:ident, $out:ident) => {{
        let _ = ($t, $c, $me, $o, $p, $out);
        None
    }};
}
impl_ad!(f64, kin_f64, step_f64, feature_f64, residuals_f64);
impl_ad!(Dual64, kin_dual, step_dual, feature_dual, residuals_dual);
impl_ad!(
    HyperDual64,
    kin_hyper,
    step_hyper,
    feature_hyper,
    no_residuals
);

/// Largest state that term evaluations keep on the stack (larger ones use the heap).
const MAX_STATE: usize = 12;
/// States up to this size (every built-in model's) use arrays of this size instead.
const SMALL_STATE: usize = 6;
/// Most residuals of an affine sum-of-squares term the Gauss–Newton path evaluates (more
/// take the hyper-dual path).
const MAX_RESIDUALS: usize = 8;

/// Which kinematic quantity a reduced slot's two variables are.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Reduced {
    Position,
    Velocity,
}

/// One agent's part of a term's variable vector `[me | u_i | partners… | w | params]`:
/// its whole state, or (position- or velocity-only terms) just the two state components
/// that are its position (velocity), the rest held at `base`.
#[derive(Clone, Copy)]
struct Slot<'a> {
    model: &'a dyn DynModel,
    /// The agent's state at this step.
    base: &'a [f64],
    /// `Some(([a, b], what))`: only `x[a], x[b]` are variables, and they are `what`.
    pos: Option<([usize; 2], Reduced)>,
    /// With `pos`: the kinematics at `base` (the other quantities are constants of a
    /// reduced evaluation, so they are computed once, in `f64`).
    kin0: Option<Kinematics<f64>>,
}

impl<'a> Slot<'a> {
    /// `kin0` gives the kinematics at `base` (asked for only by a reduced slot).
    fn new(
        model: &'a dyn DynModel,
        base: &'a [f64],
        reduce: Option<Reduced>,
        kin0: impl FnOnce() -> Kinematics<f64>,
    ) -> Self {
        let pos = match reduce {
            Some(Reduced::Position) => model.position_indices().map(|ab| (ab, Reduced::Position)),
            Some(Reduced::Velocity) => model.velocity_indices().map(|ab| (ab, Reduced::Velocity)),
            None => None,
        };
        Slot {
            model,
            base,
            pos,
            kin0: pos.map(|_| kin0()),
        }
    }

    /// Whether only two components of the state are variables.
    fn reduced(&self) -> bool {
        self.pos.is_some()
    }

    fn vars(&self) -> usize {
        if self.pos.is_some() {
            2
        } else {
            self.base.len()
        }
    }

    /// The agent's state and kinematics from its variables: the whole state (copied into
    /// `buf`) with the model's kinematics, or for a reduced slot no state (a position- or
    /// velocity-only term reads none) and the two variables with the constant rest (no AD
    /// of the model's trigonometry).
    fn parts<'b, D: Ad>(&self, vars: &'b [D], buf: &'b mut [D]) -> (&'b [D], Kinematics<D>) {
        let c = |v: f64| D::from(v);
        match (self.pos, &self.kin0) {
            (Some((_, Reduced::Position)), Some(k)) => (
                &[],
                Kinematics {
                    pos: [vars[0], vars[1]],
                    vel: [c(k.vel[0]), c(k.vel[1])],
                    speed: c(k.speed),
                },
            ),
            (Some((_, Reduced::Velocity)), Some(k)) => (
                &[],
                Kinematics {
                    pos: [c(k.pos[0]), c(k.pos[1])],
                    vel: [vars[0], vars[1]],
                    speed: c(k.speed),
                },
            ),
            _ => {
                let n = self.base.len();
                buf[..n].copy_from_slice(&vars[..n]);
                let x = &buf[..n];
                (x, D::kin(self.model, x))
            }
        }
    }

    /// This agent's entries of `at` (values) and their targets.
    fn push(&self, at: &mut Vec<f64>, targets: &mut Vec<Target>, target: impl Fn(usize) -> Target) {
        match self.pos {
            None => {
                at.extend_from_slice(self.base);
                targets.extend((0..self.base.len()).map(target));
            }
            Some((ab, _)) => {
                for k in ab {
                    at.push(self.base[k]);
                    targets.push(target(k));
                }
            }
        }
    }
}

/// Calls `f(me, others, w, params)` with the term's agents built from the variables `v`
/// (`[me | u_i | partners… | w | params]`).
fn with_agents<D: Ad, R>(
    me: &Slot,
    mu: usize,
    partners: &[Slot],
    v: &[D],
    f: impl FnOnce(&Agent<D>, &[Agent<D>], D, &[D]) -> R,
) -> R {
    let largest = partners
        .iter()
        .map(|s| s.base.len())
        .fold(me.base.len(), usize::max);
    let reduced = me.reduced() && partners.iter().all(Slot::reduced);
    if partners.len() <= 1 && reduced {
        // No state buffers at all: reduced slots pass no state.
        small_agents::<D, R, 0>(me, mu, partners, v, f)
    } else if partners.len() <= 1 && largest <= SMALL_STATE {
        small_agents::<D, R, SMALL_STATE>(me, mu, partners, v, f)
    } else if partners.len() <= 1 && largest <= MAX_STATE {
        small_agents::<D, R, MAX_STATE>(me, mu, partners, v, f)
    } else {
        let n_me = me.vars();
        let ui = &v[n_me..n_me + mu];
        let mut off = n_me + mu;
        let mut a = vec![D::from(0.0); me.base.len()];
        let (xi, kin) = me.parts(&v[..n_me], &mut a);
        let me_agent = Agent { x: xi, u: ui, kin };
        let mut states: Vec<Vec<D>> = partners
            .iter()
            .map(|s| vec![D::from(0.0); s.base.len()])
            .collect();
        let others: Vec<Agent<D>> = partners
            .iter()
            .zip(&mut states)
            .map(|(s, b)| {
                let (x, kin) = s.parts(&v[off..off + s.vars()], b);
                off += s.vars();
                Agent { x, u: &[], kin }
            })
            .collect();
        f(&me_agent, &others, v[off], &v[off + 1..])
    }
}

/// [`with_agents`] with robot i's and at most one partner's states in stack arrays of `N`
/// (no allocation; `N` small so that the zeroing is cheap; 0 when both are reduced).
fn small_agents<D: Ad, R, const N: usize>(
    me: &Slot,
    mu: usize,
    partners: &[Slot],
    v: &[D],
    f: impl FnOnce(&Agent<D>, &[Agent<D>], D, &[D]) -> R,
) -> R {
    let n_me = me.vars();
    let ui = &v[n_me..n_me + mu];
    let start = n_me + mu;
    let mut a = [D::from(0.0); N];
    let (xi, kin) = me.parts(&v[..n_me], &mut a);
    let me_agent = Agent { x: xi, u: ui, kin };
    match partners {
        [] => f(&me_agent, &[], v[start], &v[start + 1..]),
        [s] => {
            let nj = s.vars();
            let mut b = [D::from(0.0); N];
            let (xj, kin) = s.parts(&v[start..start + nj], &mut b);
            let other = Agent { x: xj, u: &[], kin };
            f(&me_agent, &[other], v[start + nj], &v[start + nj + 1..])
        }
        _ => unreachable!("small evaluations have at most one partner"),
    }
}

fn lagrange_dynamics<D: Ad>(
    m: &dyn DynModel,
    n: usize,
    nu: usize,
    dt: f64,
    lam: &[f64],
    v: &[D],
    out: &mut [D],
) -> D {
    D::step(m, &v[..n], &v[n..n + nu], &v[n + nu..], dt, out);
    out.iter()
        .zip(lam)
        .fold(D::from(0.0), |acc, (&f, &l)| acc + f * l)
}

/// One agent's kinematics at a step: `(t, kinematics)`, or nothing yet.
type KinCache = Cell<Option<(usize, Kinematics<f64>)>>;

/// Reusable buffers for one robot's evaluation.
#[derive(Default)]
pub struct Scratch {
    at: Vec<f64>,
    targets: Vec<Target>,
    dual: Vec<Dual64>,
    dual_out: Vec<Dual64>,
    hyper: Vec<HyperDual64>,
    hyper_out: Vec<HyperDual64>,
    f64_out: Vec<f64>,
    local: LocalDerivatives,
    step: StepDerivatives,
    /// A Gauss–Newton term's `∂r/∂v`, column-major (residuals × variables).
    gn_jac: Vec<f64>,
}

/// State x_j^t of robot j from its unknowns (t = 0 gives x_j^0).
pub fn state<'a>(game: &'a Game, layout: &Layout, j: usize, zj: &'a [f64], t: usize) -> &'a [f64] {
    if t == 0 {
        &game.robots[j].x0
    } else {
        let o = layout.x(j, t);
        &zj[o..o + layout.n[j]]
    }
}

/// A term's context at step t; `radius` is robot i's footprint radius and `other` the
/// partner with its radius (radii are passed in: computing a footprint costs a `hypot`,
/// and an evaluation builds a context per term and step).
fn context<'a>(
    game: &'a Game,
    robot: &Robot,
    radius: f64,
    t: usize,
    other: Option<(&Robot, f64)>,
) -> TermContext<'a> {
    TermContext {
        t,
        horizon: game.horizon,
        terminal: t == game.horizon,
        dt: game.dt,
        goal: robot.goal,
        slot: robot.slot,
        other_slot: other.map_or([0.0; 2], |(o, _)| o.slot),
        radius,
        other_radius: other.map_or(0.0, |(_, r)| r),
        obstacles: &game.obstacles,
    }
}

/// Evaluates robot i's KKT rows (and, for [`Order::Full`], its blocks) at the unknowns `z`
/// (one vector per robot; only robot i's and its neighbours' are read).
pub fn evaluate_robot(
    game: &Game,
    layout: &Layout,
    i: usize,
    z: &[Vec<f64>],
    order: Order,
    scratch: &mut Scratch,
    out: &mut RobotKkt,
) {
    evaluate_robot_with(game, layout, i, z, order, false, scratch, out)
}

/// [`evaluate_robot`] with every derivative by automatic differentiation (hyper-dual
/// numbers, no closed forms): the reference the faster paths are tested against.
pub fn evaluate_robot_ad(
    game: &Game,
    layout: &Layout,
    i: usize,
    z: &[Vec<f64>],
    order: Order,
    scratch: &mut Scratch,
    out: &mut RobotKkt,
) {
    evaluate_robot_with(game, layout, i, z, order, true, scratch, out)
}

#[allow(clippy::too_many_arguments)]
fn evaluate_robot_with(
    game: &Game,
    layout: &Layout,
    i: usize,
    z: &[Vec<f64>],
    order: Order,
    ad_only: bool,
    scratch: &mut Scratch,
    out: &mut RobotKkt,
) {
    let robot = &game.robots[i];
    let nbrs = game.graph.neighbours(i);
    let theta = robot.theta();
    let radii: Vec<f64> = std::iter::once(i)
        .chain(nbrs.iter().copied())
        .map(|j| game.robots[j].radius())
        .collect();
    let kin_cache: Vec<KinCache> = vec![Cell::new(None); radii.len()];
    let not_radial: Vec<Cell<bool>> = vec![Cell::new(false); robot.terms.len()];
    let ev = Eval {
        radii: &radii,
        kin_cache: &kin_cache,
        not_radial: &not_radial,
        game,
        layout,
        i,
        robot,
        z,
        order,
        theta: &theta,
        size: layout.size(i),
        ad_only,
    };
    ev.reset(nbrs.len(), out);
    let groups = neighbour_groups(robot, nbrs);
    for t in 0..=game.horizon {
        ev.cost_terms(t, &groups, scratch, out);
        if t == game.horizon {
            break;
        }
        ev.dynamics(t, scratch, out);
    }
}

/// Per term, the neighbour lists `(slot in nbrs, robot)` its evaluations see (the same at
/// every step): none, each neighbour in turn, or all at once.
fn neighbour_groups(robot: &Robot, nbrs: &[usize]) -> Vec<Vec<Vec<(usize, usize)>>> {
    robot
        .terms
        .iter()
        .map(|term| match term.term.coupling() {
            Coupling::Own => vec![Vec::new()],
            Coupling::Neighbours => nbrs.iter().copied().enumerate().map(|p| vec![p]).collect(),
            Coupling::Group => vec![nbrs.iter().copied().enumerate().collect()],
        })
        .collect()
}

/// One evaluation of a cost term: the term, its context, robot i's slot, the number of
/// its controls among the variables and the partners' slots.
struct TermCall<'a> {
    tr: &'a dyn DynTerm,
    ctx: TermContext<'a>,
    me: Slot<'a>,
    mu: usize,
    partners: Partners<'a>,
}

/// A term call's partners' slots: none, one (a pairwise term: no allocation per call) or
/// a group.
enum Partners<'a> {
    None,
    One([Slot<'a>; 1]),
    Group(Vec<Slot<'a>>),
}

impl<'a> std::ops::Deref for Partners<'a> {
    type Target = [Slot<'a>];

    fn deref(&self) -> &[Slot<'a>] {
        match self {
            Partners::None => &[],
            Partners::One(one) => one,
            Partners::Group(all) => all,
        }
    }
}

impl TermCall<'_> {
    /// `w · feature` at the variables `v`.
    fn value<D: Ad>(&self, v: &[D]) -> D {
        with_agents(&self.me, self.mu, &self.partners, v, |me, others, w, p| {
            w * D::feature(self.tr, &self.ctx, me, others, p)
        })
    }

    /// The term's affine residuals at `v` into `out` (see
    /// [`crate::cost::CostTerm::affine_residuals`]).
    fn residuals<D: Ad>(&self, v: &[D], out: &mut [D]) -> Option<usize> {
        with_agents(&self.me, self.mu, &self.partners, v, |me, others, _, p| {
            D::residuals(self.tr, &self.ctx, me, others, p, out)
        })
    }

    /// Whether every agent's variables are two kinematic components (a reduced slot):
    /// then an affine residual is affine in the variables themselves.
    fn reduced(&self) -> bool {
        self.me.reduced() && self.partners.iter().all(Slot::reduced)
    }
}

/// One robot's evaluation: what every step reads.
struct Eval<'a> {
    game: &'a Game,
    layout: &'a Layout,
    i: usize,
    robot: &'a Robot,
    z: &'a [Vec<f64>],
    order: Order,
    theta: &'a [f64],
    size: usize,
    /// Derivatives by AD only (the reference path), never by the models' closed forms.
    ad_only: bool,
    /// Footprint radii of robot i (first) and of its neighbours in graph order.
    radii: &'a [f64],
    /// The last kinematics computed for robot i (first) and each neighbour, with their
    /// step: the terms of a step share them (a unicycle's costs a `tanh` and a `sin_cos`).
    kin_cache: &'a [KinCache],
    /// Per term of robot i: found not to be radial in this evaluation (so that the
    /// residual order's shortcut for radial terms is not tried again).
    not_radial: &'a [Cell<bool>],
}

impl Eval<'_> {
    /// Empties `out` for this robot and order; with a Jacobian the whole diagonal is put
    /// in the pattern first (the first `size` entries), so that solvers can regularise
    /// `A_ii + μ·D` without changing the symbolic factorisation.
    fn reset(&self, n_nbrs: usize, out: &mut RobotKkt) {
        let (size, r) = (self.size, self.robot.params.len());
        out.residual.clear();
        out.residual.resize(size, 0.0);
        out.cost = 0.0;
        out.n_params = r;
        out.a_own.clear();
        out.a_nbr.resize_with(n_nbrs, Triplets::default);
        out.a_nbr.iter_mut().for_each(Triplets::clear);
        out.c.clear();
        out.x0_own.clear();
        out.x0_nbr.resize_with(n_nbrs, Vec::new);
        out.x0_nbr.iter_mut().for_each(Vec::clear);
        if self.order == Order::Full {
            out.c.resize(size * r, 0.0);
            out.x0_own.resize(size * self.layout.n[self.i], 0.0);
            let nbrs = self.game.graph.neighbours(self.i);
            for (col, &j) in out.x0_nbr.iter_mut().zip(nbrs) {
                col.resize(size * self.layout.n[j], 0.0);
            }
        }
        if self.order != Order::Residual {
            for k in 0..size {
                out.a_own.push(k, k, 0.0);
            }
        }
    }

    /// The kinematics of `agent` (0 = robot i, s + 1 = neighbour slot s) at step t, whose
    /// state is `base`: computed once per step and agent.
    fn kinematics(
        &self,
        agent: usize,
        t: usize,
        model: &dyn DynModel,
        base: &[f64],
    ) -> Kinematics<f64> {
        let cell = &self.kin_cache[agent];
        match cell.get() {
            Some((step, k)) if step == t => k,
            _ => {
                let k = model.kin_f64(base);
                cell.set(Some((t, k)));
                k
            }
        }
    }

    /// The slot of `agent` (as in [`Eval::kinematics`]) at step t.
    fn slot<'b>(
        &'b self,
        agent: usize,
        t: usize,
        model: &'b dyn DynModel,
        base: &'b [f64],
        reduce: Option<Reduced>,
    ) -> Slot<'b> {
        Slot::new(model, base, reduce, || {
            self.kinematics(agent, t, model, base)
        })
    }

    /// Robot i's state at step t (x^0 is fixed).
    fn xi(&self, t: usize) -> &[f64] {
        state(self.game, self.layout, self.i, &self.z[self.i], t)
    }

    /// Robot i's controls at step t (none at the terminal step).
    fn ui(&self, t: usize) -> &[f64] {
        if t == self.game.horizon {
            &[]
        } else {
            let o = self.layout.u(self.i, t);
            &self.z[self.i][o..o + self.layout.m[self.i]]
        }
    }

    /// Where component k of robot i's state at step t goes.
    fn own_x(&self, t: usize, k: usize) -> Target {
        if t == 0 {
            Target::Initial(0, k)
        } else {
            Target::Own(self.layout.x(self.i, t) + k)
        }
    }

    /// The running (or, at t = T, terminal) cost terms at step t.
    fn cost_terms(
        &self,
        t: usize,
        groups: &[Vec<Vec<(usize, usize)>>],
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) {
        let terminal = t == self.game.horizon;
        for (ti, term) in self.robot.terms.iter().enumerate() {
            let tr = term.term.as_ref();
            if terminal && !tr.has_terminal() {
                continue;
            }
            let ctx0 = context(self.game, self.robot, self.radii[0], t, None);
            if !tr.active(&ctx0) {
                continue;
            }
            for group in &groups[ti] {
                self.term_group(t, ti, term, group, &ctx0, scratch, out);
            }
        }
    }

    /// One term's evaluation at step t with one group of neighbours: its variables, then
    /// its value and derivatives scattered into the rows and blocks. (Inlined into its one
    /// caller, the hottest loop of an evaluation: left to itself, the compiler's choice
    /// flipped with unrelated changes elsewhere and cost 15–20 % of a distributed learning
    /// iteration.)
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn term_group(
        &self,
        t: usize,
        ti: usize,
        term: &TermInstance,
        group: &[(usize, usize)],
        ctx0: &TermContext,
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) {
        let (game, layout, i) = (self.game, self.layout, self.i);
        let tr = term.term.as_ref();
        let terminal = t == game.horizon;
        let w_idx = if terminal {
            term.terminal_weight
        } else {
            term.weight
        };
        let mu = if tr.uses_control() && !terminal {
            layout.m[i]
        } else {
            0
        };
        let mi = self.robot.model.as_ref();
        // Position-only (velocity-only) terms are differentiated w.r.t. the positions
        // (velocities) alone, where every model involved declares them.
        let declares = |m: &dyn DynModel, r: Reduced| match r {
            Reduced::Position => m.position_indices().is_some(),
            Reduced::Velocity => m.velocity_indices().is_some(),
        };
        let reduce = [
            (tr.position_only(), Reduced::Position),
            (tr.velocity_only(), Reduced::Velocity),
        ]
        .into_iter()
        .find(|&(claimed, r)| {
            claimed
                && declares(mi, r)
                && group
                    .iter()
                    .all(|&(_, j)| declares(game.robots[j].model.as_ref(), r))
        })
        .map(|(_, r)| r);
        if let (Order::Residual, false, Some(Reduced::Position), 0, [(s, j)]) =
            (self.order, self.ad_only, reduce, mu, group)
        {
            let tried = &self.not_radial[ti];
            if !tried.get() {
                if self.radial_residual(t, term, w_idx, *s, *j, scratch, out) {
                    return;
                }
                tried.set(true);
            }
        }
        let me = self.slot(0, t, mi, self.xi(t), reduce);
        let partner = |&(s, j): &(usize, usize)| {
            let base = state(game, layout, j, &self.z[j], t);
            self.slot(s + 1, t, game.robots[j].model.as_ref(), base, reduce)
        };
        let partners = match group {
            [] => Partners::None,
            [p] => Partners::One([partner(p)]),
            _ => Partners::Group(group.iter().map(partner).collect()),
        };
        let call = TermCall {
            tr,
            ctx: match group {
                [(s, j)] => context(
                    game,
                    self.robot,
                    self.radii[0],
                    t,
                    Some((&game.robots[*j], self.radii[s + 1])),
                ),
                _ => *ctx0,
            },
            me,
            mu,
            partners,
        };
        if self.order == Order::Residual
            && !self.ad_only
            && call.reduced()
            && self.gauss_newton_residual(t, term, w_idx, &call, out)
        {
            return;
        }
        self.term_inputs(t, term, w_idx, &call, group, scratch);
        self.differentiate_term(&call, term.params.len(), scratch, out);
    }

    /// The term's variables `[me | u_i | partners… | w | params]` into `scratch.at` and
    /// where each goes into `scratch.targets`.
    fn term_inputs(
        &self,
        t: usize,
        term: &TermInstance,
        w_idx: usize,
        call: &TermCall,
        group: &[(usize, usize)],
        scratch: &mut Scratch,
    ) {
        let (layout, i, mu) = (self.layout, self.i, call.mu);
        scratch.at.clear();
        scratch.targets.clear();
        call.me
            .push(&mut scratch.at, &mut scratch.targets, |k| self.own_x(t, k));
        scratch.at.extend_from_slice(&self.ui(t)[..mu]);
        scratch
            .targets
            .extend((0..mu).map(|k| Target::Own(layout.u(i, t) + k)));
        for (&(s, j), p) in group.iter().zip(call.partners.iter()) {
            p.push(&mut scratch.at, &mut scratch.targets, |k| {
                if t == 0 {
                    Target::Initial(s + 1, k)
                } else {
                    Target::Neighbour(s, layout.x(j, t) + k)
                }
            });
        }
        scratch.at.push(self.theta[w_idx]);
        scratch.targets.push(Target::Param(w_idx));
        for &p in &term.params {
            scratch.at.push(self.theta[p]);
            scratch.targets.push(Target::Param(p));
        }
    }

    /// The term's value into the cost and its derivatives (first for `Residual`, second
    /// otherwise; the `n_params` term parameters' columns only for `Full`) into `out`.
    fn differentiate_term(
        &self,
        call: &TermCall,
        n_params: usize,
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) {
        let rows = call.me.vars() + call.mu;
        if !self.ad_only
            && call.reduced()
            && (self.gauss_newton_term(call, n_params, scratch, out)
                || self.radial_term(call, n_params, scratch, out))
        {
            return;
        }
        match self.order {
            Order::Residual => {
                let (v, g) = gradient(&scratch.at, rows, &mut scratch.dual, |v| {
                    call.value::<Dual64>(v)
                });
                out.cost += v;
                scatter_grad(&g, &scratch.targets, out);
            }
            Order::Full | Order::Jacobian | Order::GaussNewton => {
                let cols = if self.order == Order::Full {
                    scratch.at.len()
                } else {
                    scratch.at.len() - 1 - n_params
                };
                second_derivatives_cols(
                    &scratch.at,
                    rows,
                    cols,
                    &mut scratch.hyper,
                    &mut scratch.local,
                    |v| call.value::<HyperDual64>(v),
                );
                out.cost += scratch.local.value;
                scatter_full(&scratch.local, &scratch.targets, rows, self.size, out);
            }
        }
    }

    /// A term `w Σ_k r_k²` with affine residuals ([`crate::cost::CostTerm::affine_residuals`])
    /// on reduced slots: `r` in `f64`, `J = ∂r/∂v` by one dual evaluation per variable
    /// column, then the value `w rᵀr`, gradient `2w Jᵀr`, Hessian `2w JᵀJ` (exact: `∇²r = 0`)
    /// and the weight's column `2Jᵀr`. `false` (nothing written) if the term has no such
    /// form here.
    fn gauss_newton_term(
        &self,
        call: &TermCall,
        n_params: usize,
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) -> bool {
        let rows = call.me.vars() + call.mu;
        let nv = scratch.at.len();
        let w_idx = nv - 1 - n_params;
        let w = scratch.at[w_idx];
        let mut r = [0.0; MAX_RESIDUALS];
        let Some(k) = call.residuals::<f64>(&scratch.at, &mut r) else {
            return false;
        };
        // The Jacobian's columns: the rows' variables for a residual, else every variable
        // the order needs (the weight's column is 2Jᵀr, not a column of J).
        let ncols = match self.order {
            Order::Residual => rows,
            Order::Full => nv,
            Order::Jacobian | Order::GaussNewton => w_idx,
        };
        let jac = &mut scratch.gn_jac;
        jac.clear();
        jac.resize(ncols * k, 0.0);
        let dual = &mut scratch.dual;
        dual.clear();
        dual.extend(scratch.at.iter().map(|&v| Dual64::from(v)));
        let mut rd = [Dual64::from(0.0); MAX_RESIDUALS];
        for b in (0..ncols).filter(|&b| b != w_idx) {
            dual[b].eps = 1.0;
            let got = call.residuals::<Dual64>(dual, &mut rd);
            dual[b].eps = 0.0;
            if got != Some(k) {
                return false;
            }
            for (q, d) in rd[..k].iter().enumerate() {
                jac[b * k + q] = d.eps;
            }
        }
        let r = &r[..k];
        let local = &mut scratch.local;
        local.value = w * r.iter().map(|e| e * e).sum::<f64>();
        let jtr = |a: usize| {
            2.0 * jac[a * k..(a + 1) * k]
                .iter()
                .zip(r)
                .map(|(j, e)| j * e)
                .sum::<f64>()
        };
        local.grad.clear();
        local.grad.extend((0..rows).map(|a| w * jtr(a)));
        out.cost += local.value;
        if self.order == Order::Residual {
            scatter_grad(&local.grad, &scratch.targets, out);
            return true;
        }
        local.hess.clear();
        local.hess.resize(rows * nv, 0.0);
        for a in 0..rows {
            let ja = &jac[a * k..(a + 1) * k];
            for b in 0..ncols {
                local.hess[a * nv + b] = if b == w_idx {
                    jtr(a)
                } else {
                    let jb = &jac[b * k..(b + 1) * k];
                    2.0 * w * ja.iter().zip(jb).map(|(x, y)| x * y).sum::<f64>()
                };
            }
        }
        scatter_full(local, &scratch.targets, rows, self.size, out);
        true
    }

    /// A pairwise position term `w φ(s)` of the squared distance `s = |Δp|²`, `Δp = p_i − p_j`
    /// ([`crate::cost::CostTerm::radial`]): `φ, φ', φ''` (and `∂φ'/∂θ` for `Full`) by
    /// hyper-duals in `s` alone, then the chain rule `∇_{p_i} = 2φ'Δp`,
    /// `∇²_{p_i p_i} = 4φ''ΔpΔpᵀ + 2φ'I = −∇²_{p_i p_j}`. `false` (nothing written) if the
    /// term is not radial or the slots are not both positions.
    fn radial_term(
        &self,
        call: &TermCall,
        n_params: usize,
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) -> bool {
        let positions = |s: &Slot| matches!(s.pos, Some((_, Reduced::Position)));
        if call.mu != 0
            || !positions(&call.me)
            || !matches!(call.partners[..], [ref p] if positions(p))
        {
            return false;
        }
        let at = &scratch.at;
        let nv = at.len();
        let w_idx = 4;
        debug_assert_eq!(nv, 5 + n_params);
        let w = at[w_idx];
        let dp = [at[0] - at[2], at[1] - at[3]];
        let s = dp[0] * dp[0] + dp[1] * dp[1];
        let params = &mut scratch.hyper;
        params.clear();
        params.extend(at[w_idx + 1..].iter().map(|&v| HyperDual64::from(v)));
        let hs = HyperDual64::new(s, 1.0, 1.0, 0.0);
        let Some(f) = call.tr.radial_hyper(&call.ctx, hs, params) else {
            return false;
        };
        let (phi, d1, d2) = (f.re, f.eps1, f.eps1eps2);
        // ∂φ'/∂θ_k for the parameter columns (Full only).
        let mut dtheta = [0.0; 4];
        if self.order == Order::Full {
            if n_params > dtheta.len() {
                return false;
            }
            let s1 = HyperDual64::new(s, 1.0, 0.0, 0.0);
            for k in 0..n_params {
                params[k].eps2 = 1.0;
                let g = call.tr.radial_hyper(&call.ctx, s1, params);
                params[k].eps2 = 0.0;
                match g {
                    Some(g) => dtheta[k] = g.eps1eps2,
                    None => return false,
                }
            }
        }
        let local = &mut scratch.local;
        local.value = w * phi;
        local.grad.clear();
        local.grad.extend(dp.iter().map(|&d| w * 2.0 * d1 * d));
        out.cost += local.value;
        if self.order == Order::Residual {
            scatter_grad(&local.grad, &scratch.targets, out);
            return true;
        }
        local.hess.clear();
        local.hess.resize(2 * nv, 0.0);
        for a in 0..2 {
            let row = &mut local.hess[a * nv..(a + 1) * nv];
            for b in 0..2 {
                let delta = if a == b { 2.0 * d1 } else { 0.0 };
                let h = w * (4.0 * d2 * dp[a] * dp[b] + delta);
                row[b] = h;
                row[2 + b] = -h;
            }
            if self.order == Order::Full {
                row[w_idx] = 2.0 * d1 * dp[a];
                for k in 0..n_params {
                    row[w_idx + 1 + k] = w * 2.0 * dtheta[k] * dp[a];
                }
            }
        }
        scatter_full(local, &scratch.targets, 2, self.size, out);
        true
    }

    /// [`Eval::gauss_newton_term`]'s residual order on reduced slots with the variables
    /// and their duals in stack arrays and the rows' targets computed, not listed: the
    /// same operations in the same order (so the same bits) without the heap buffers of a
    /// general term call. `false` (nothing written) if the term has no affine residuals
    /// here or needs more variables than the arrays hold.
    fn gauss_newton_residual(
        &self,
        t: usize,
        term: &TermInstance,
        w_idx: usize,
        call: &TermCall,
        out: &mut RobotKkt,
    ) -> bool {
        const MAX_VARS: usize = 16;
        let mu = call.mu;
        let rows = call.me.vars() + mu;
        let nv = rows + call.partners.iter().map(Slot::vars).sum::<usize>() + 1 + term.params.len();
        if nv > MAX_VARS {
            return false;
        }
        // The variables in `term_inputs`' order: [me | u_i | partners… | w | params].
        let mut at = [0.0; MAX_VARS];
        let mut n = 0;
        let mut put = |v: f64| {
            at[n] = v;
            n += 1;
        };
        let reduced = |slot: &Slot| slot.pos.map(|(ab, _)| ab);
        let Some(ab) = reduced(&call.me) else {
            return false;
        };
        ab.iter().for_each(|&k| put(call.me.base[k]));
        self.ui(t)[..mu].iter().for_each(|&v| put(v));
        for p in call.partners.iter() {
            let Some(cd) = reduced(p) else {
                return false;
            };
            cd.iter().for_each(|&k| put(p.base[k]));
        }
        put(self.theta[w_idx]);
        term.params.iter().for_each(|&p| put(self.theta[p]));
        let at = &at[..nv];
        let w = self.theta[w_idx];
        let mut r = [0.0; MAX_RESIDUALS];
        let Some(k) = call.residuals::<f64>(at, &mut r) else {
            return false;
        };
        let r = &r[..k];
        let mut dual = [Dual64::from(0.0); MAX_VARS];
        dual.iter_mut()
            .zip(at)
            .for_each(|(d, &v)| *d = Dual64::from(v));
        let dual = &mut dual[..nv];
        let mut grad = [0.0; MAX_VARS];
        let mut rd = [Dual64::from(0.0); MAX_RESIDUALS];
        for (b, g) in grad.iter_mut().enumerate().take(rows) {
            dual[b].eps = 1.0;
            let got = call.residuals::<Dual64>(dual, &mut rd);
            dual[b].eps = 0.0;
            if got != Some(k) {
                return false;
            }
            let jtr = 2.0 * rd[..k].iter().zip(r).map(|(j, e)| j.eps * e).sum::<f64>();
            *g = w * jtr;
        }
        out.cost += w * r.iter().map(|e| e * e).sum::<f64>();
        // Robot i's rows: its position components (none at t = 0: x^0 is fixed), then
        // its controls.
        if t > 0 {
            let row = self.layout.x(self.i, t);
            for (&c, g) in ab.iter().zip(&grad) {
                out.residual[row + c] += g;
            }
        }
        if mu > 0 {
            let row = self.layout.u(self.i, t);
            for (c, g) in grad[2..rows].iter().enumerate() {
                out.residual[row + c] += g;
            }
        }
        true
    }

    /// [`Eval::radial_term`]'s residual order straight from the two states: `w φ(s)` into
    /// the cost and `2wφ'(s)Δp` into robot i's position rows, with the same operations in
    /// the same order (so the same bits) but none of a term call's set-up (slots, variable
    /// and target lists), which is most of its cost. Collision terms are about a third of
    /// a grid robot's residual evaluation, the evaluation most of a distributed forward
    /// solve's time (docs/performance.md, twelfth pass). `false` (nothing written) if
    /// the term is not radial.
    #[allow(clippy::too_many_arguments)]
    fn radial_residual(
        &self,
        t: usize,
        term: &TermInstance,
        w_idx: usize,
        s: usize,
        j: usize,
        scratch: &mut Scratch,
        out: &mut RobotKkt,
    ) -> bool {
        let (game, layout) = (self.game, self.layout);
        let other = &game.robots[j];
        let (Some([a, b]), Some([c, d])) = (
            self.robot.model.position_indices(),
            other.model.position_indices(),
        ) else {
            return false;
        };
        let (xi, xj) = (self.xi(t), state(game, layout, j, &self.z[j], t));
        let dp = [xi[a] - xj[c], xi[b] - xj[d]];
        let sq = dp[0] * dp[0] + dp[1] * dp[1];
        let ctx = context(
            game,
            self.robot,
            self.radii[0],
            t,
            Some((other, self.radii[s + 1])),
        );
        let params = &mut scratch.hyper;
        params.clear();
        params.extend(
            term.params
                .iter()
                .map(|&p| HyperDual64::from(self.theta[p])),
        );
        let hs = HyperDual64::new(sq, 1.0, 1.0, 0.0);
        let Some(f) = term.term.radial_hyper(&ctx, hs, params) else {
            return false;
        };
        let w = self.theta[w_idx];
        out.cost += w * f.re;
        if t > 0 {
            // (x^0 is fixed: no rows.)
            let row = layout.x(self.i, t);
            out.residual[row + a] += w * 2.0 * f.eps1 * dp[0];
            out.residual[row + b] += w * 2.0 * f.eps1 * dp[1];
        }
        true
    }

    /// Dynamics at step t: `(λ^{t+1})ᵀ f(x^t, u^t; θ_dyn)` and the constraint rows
    /// `f(x^t, u^t) − x^{t+1}`.
    fn dynamics(&self, t: usize, scratch: &mut Scratch, out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let (n, m) = (layout.n[i], layout.m[i]);
        let zi = &self.z[i];
        let lam = &zi[layout.lambda(i, t + 1)..layout.lambda(i, t + 1) + n];
        scratch.at.clear();
        scratch.targets.clear();
        scratch.at.extend_from_slice(self.xi(t));
        scratch.targets.extend((0..n).map(|k| self.own_x(t, k)));
        scratch.at.extend_from_slice(self.ui(t));
        scratch
            .targets
            .extend((0..m).map(|k| Target::Own(layout.u(i, t) + k)));
        for &p in &self.robot.model_params {
            scratch.at.push(self.theta[p]);
            scratch.targets.push(Target::Param(p));
        }
        let second = self.order != Order::Residual;
        if self.closed_form(lam, second, scratch) {
            self.dynamics_closed_form(t, scratch, out);
        } else if second {
            self.dynamics_second(lam, scratch, out);
            self.constraint_rows(t, scratch, out);
        } else {
            self.dynamics_first(t, lam, scratch, out);
        }
        let xrow = layout.x(i, t + 1);
        for k in 0..n {
            out.residual[xrow + k] -= lam[k];
        }
    }

    /// The model's closed-form step derivatives at the point in `scratch.at` into
    /// `scratch.step` (with the curvature of `λᵀf` when `second`), if it has them and the
    /// evaluation is not the AD reference.
    fn closed_form(&self, lam: &[f64], second: bool, scratch: &mut Scratch) -> bool {
        if self.ad_only {
            return false;
        }
        let (n, m) = (self.layout.n[self.i], self.layout.m[self.i]);
        let at = &scratch.at;
        self.robot.model.step_derivatives(
            &at[..n],
            &at[n..n + m],
            &at[n + m..],
            self.game.dt,
            second.then_some(lam),
            &mut scratch.step,
        )
    }

    /// Dynamics from closed forms: `∂(λᵀf)/∂(x, u) = Jᵀλ` into the x and u rows, the
    /// curvature (second orders; zero for Gauss–Newton) into `A_ii` and `C`, and the
    /// constraint rows from the Jacobian.
    fn dynamics_closed_form(&self, t: usize, scratch: &mut Scratch, out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let (n, m) = (layout.n[i], layout.m[i]);
        let rows = n + m;
        let lam0 = layout.lambda(i, t + 1);
        let lam = &self.z[i][lam0..lam0 + n];
        let jac = &scratch.step.jac;
        let grad = (0..rows).map(|a| {
            let col = &jac[a * n..(a + 1) * n];
            col.iter().zip(lam).map(|(j, l)| j * l).sum::<f64>()
        });
        let local = &mut scratch.local;
        local.grad.clear();
        local.grad.extend(grad);
        if self.order == Order::Residual {
            scatter_grad(&local.grad, &scratch.targets, out);
        } else {
            local.hess.clear();
            if self.order == Order::GaussNewton {
                local.hess.resize(scratch.step.hess.len(), 0.0);
            } else {
                local.hess.extend_from_slice(&scratch.step.hess);
            }
            scatter_full(local, &scratch.targets, rows, self.size, out);
        }
        scratch.f64_out.clear();
        scratch.f64_out.resize(n, 0.0);
        let at = &scratch.at;
        let model = self.robot.model.as_ref();
        model.step_f64(
            &at[..n],
            &at[n..n + m],
            &at[n + m..],
            self.game.dt,
            &mut scratch.f64_out,
        );
        let mut jac = std::mem::take(&mut scratch.step.jac);
        if self.order == Order::Residual {
            self.constraint_residual(t, &scratch.f64_out, out);
        } else {
            self.constraint_entries(t, &scratch.f64_out, &jac, &scratch.targets, out);
        }
        std::mem::swap(&mut jac, &mut scratch.step.jac);
    }

    /// The constraint residual `f − x^{t+1}` into the λ^{t+1} rows.
    fn constraint_residual(&self, t: usize, f: &[f64], out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let n = layout.n[i];
        let (lrow, xrow) = (layout.lambda(i, t + 1), layout.x(i, t + 1));
        let x_next = &self.z[i][xrow..xrow + n];
        for k in 0..n {
            out.residual[lrow + k] += f[k] - x_next[k];
        }
    }

    /// First derivatives of `λᵀf` into the x and u rows, and the constraint residual.
    fn dynamics_first(&self, t: usize, lam: &[f64], scratch: &mut Scratch, out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let (n, m) = (layout.n[i], layout.m[i]);
        let model = self.robot.model.as_ref();
        let dt = self.game.dt;
        scratch.dual_out.clear();
        scratch.dual_out.resize(n, Dual64::from(0.0));
        let buf = std::cell::RefCell::new(std::mem::take(&mut scratch.dual_out));
        let (_, g) = gradient(&scratch.at, n + m, &mut scratch.dual, |v| {
            lagrange_dynamics::<Dual64>(model, n, m, dt, lam, v, &mut buf.borrow_mut())
        });
        scratch.dual_out = buf.into_inner();
        scatter_grad(&g, &scratch.targets, out);
        scratch.f64_out.clear();
        scratch.f64_out.resize(n, 0.0);
        let at = &scratch.at;
        model.step_f64(
            &at[..n],
            &at[n..n + m],
            &at[n + m..],
            dt,
            &mut scratch.f64_out,
        );
        let (lrow, xrow) = (layout.lambda(i, t + 1), layout.x(i, t + 1));
        let x_next = &self.z[i][xrow..xrow + n];
        for k in 0..n {
            out.residual[lrow + k] += scratch.f64_out[k] - x_next[k];
        }
    }

    /// Second derivatives of `λᵀf` (the dynamics curvature in `A_ii`, zero for
    /// Gauss–Newton; parameter columns into `C` for `Full`).
    fn dynamics_second(&self, lam: &[f64], scratch: &mut Scratch, out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let (n, m) = (layout.n[i], layout.m[i]);
        let model = self.robot.model.as_ref();
        let dt = self.game.dt;
        let rows = n + m;
        scratch.hyper_out.clear();
        scratch.hyper_out.resize(n, HyperDual64::from(0.0));
        let hyper_out = std::cell::RefCell::new(std::mem::take(&mut scratch.hyper_out));
        let cols = if self.order == Order::Full {
            scratch.at.len()
        } else {
            rows
        };
        second_derivatives_cols(
            &scratch.at,
            rows,
            cols,
            &mut scratch.hyper,
            &mut scratch.local,
            |v| {
                lagrange_dynamics::<HyperDual64>(
                    model,
                    n,
                    m,
                    dt,
                    lam,
                    v,
                    &mut hyper_out.borrow_mut(),
                )
            },
        );
        scratch.hyper_out = hyper_out.into_inner();
        if self.order == Order::GaussNewton {
            scratch.local.hess.iter_mut().for_each(|h| *h = 0.0);
        }
        scatter_full(&scratch.local, &scratch.targets, rows, self.size, out);
    }

    /// The constraint rows `λ^{t+1}`: residual `f − x^{t+1}`, the symmetric coupling
    /// blocks `∂f/∂(x, u)` and `−I` in `A_ii`, and the dynamics parameters' `C` columns.
    fn constraint_rows(&self, t: usize, scratch: &mut Scratch, out: &mut RobotKkt) {
        let (layout, i) = (self.layout, self.i);
        let (n, m) = (layout.n[i], layout.m[i]);
        let model = self.robot.model.as_ref();
        let dt = self.game.dt;
        let (f, jac) = jacobian(
            &scratch.at,
            n,
            &mut scratch.dual,
            &mut scratch.dual_out,
            |v, o| model.step_dual(&v[..n], &v[n..n + m], &v[n + m..], dt, o),
        );
        self.constraint_entries(t, &f, &jac, &scratch.targets, out);
    }

    /// The constraint rows from `f` and its Jacobian `jac` (`n × variables`,
    /// column-major): residual, the coupling blocks `∂f/∂(x, u)` and `−I`, the `C` columns.
    fn constraint_entries(
        &self,
        t: usize,
        f: &[f64],
        jac: &[f64],
        targets: &[Target],
        out: &mut RobotKkt,
    ) {
        let (layout, i) = (self.layout, self.i);
        let n = layout.n[i];
        let size = self.size;
        let (lrow, xrow) = (layout.lambda(i, t + 1), layout.x(i, t + 1));
        let x_next = &self.z[i][xrow..xrow + n];
        for k in 0..n {
            out.residual[lrow + k] += f[k] - x_next[k];
            for (b, tgt) in targets.iter().enumerate() {
                let d = jac[b * n + k];
                match *tgt {
                    Target::Own(c) => {
                        out.a_own.push(lrow + k, c, d);
                        out.a_own.push(c, lrow + k, d);
                    }
                    Target::Param(p) if !out.c.is_empty() => out.c[p * size + lrow + k] += d,
                    Target::Initial(s, c) => add_initial(out, s, c, size, lrow + k, d),
                    _ => {}
                }
            }
            out.a_own.push(lrow + k, xrow + k, -1.0);
            out.a_own.push(xrow + k, lrow + k, -1.0);
        }
    }
}

/// Adds `v` to row `row` of the initial-state column (slot `s`, component `k`), if those
/// columns are being computed (`Order::Full`).
fn add_initial(out: &mut RobotKkt, s: usize, k: usize, size: usize, row: usize, v: f64) {
    let col = if s == 0 {
        &mut out.x0_own
    } else {
        &mut out.x0_nbr[s - 1]
    };
    if let Some(e) = col.get_mut(k * size + row) {
        *e += v;
    }
}

fn scatter_grad(g: &[f64], targets: &[Target], out: &mut RobotKkt) {
    for (a, &ga) in g.iter().enumerate() {
        if let Target::Own(r) = targets[a] {
            out.residual[r] += ga;
        }
    }
}

fn scatter_full(
    d: &LocalDerivatives,
    targets: &[Target],
    rows: usize,
    size: usize,
    out: &mut RobotKkt,
) {
    let nv = targets.len();
    for a in 0..rows {
        let Target::Own(r) = targets[a] else { continue };
        out.residual[r] += d.grad[a];
        for (b, tgt) in targets.iter().enumerate() {
            let h = d.hess[a * nv + b];
            match *tgt {
                Target::Own(c) => out.a_own.push(r, c, h),
                Target::Neighbour(s, c) => out.a_nbr[s].push(r, c, h),
                Target::Param(p) if !out.c.is_empty() => out.c[p * size + r] += h,
                Target::Param(_) => {}
                Target::Initial(s, k) => add_initial(out, s, k, size, r, h),
            }
        }
    }
}

/// The whole game's KKT system at a point: every robot's part.
#[derive(Default)]
pub struct Kkt {
    /// One entry per robot.
    pub robots: Vec<RobotKkt>,
    scratch: Vec<Scratch>,
    /// Threads [`Kkt::evaluate`] splits the robots over (0 or 1: sequential).
    threads: usize,
}

impl Kkt {
    /// Lets [`Kkt::evaluate`] split the robots over `threads` threads: each robot's rows
    /// are computed by the same code on its own buffers, so the values are the same.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads;
    }

    /// Evaluates every robot at `z`.
    pub fn evaluate(&mut self, game: &Game, layout: &Layout, z: &[Vec<f64>], order: Order) {
        let m = game.robots.len();
        self.robots.resize_with(m, RobotKkt::default);
        self.scratch.resize_with(m, Scratch::default);
        let mut parts: Vec<(&mut Scratch, &mut RobotKkt)> = self
            .scratch
            .iter_mut()
            .zip(self.robots.iter_mut())
            .collect();
        crate::parallel::map_mut(&mut parts, self.threads, |i, (scratch, out)| {
            evaluate_robot(game, layout, i, z, order, scratch, out)
        });
    }

    /// As [`Kkt::evaluate`], every derivative by AD ([`evaluate_robot_ad`]): the
    /// reference for tests of the closed forms.
    pub fn evaluate_ad(&mut self, game: &Game, layout: &Layout, z: &[Vec<f64>], order: Order) {
        let m = game.robots.len();
        self.robots.resize_with(m, RobotKkt::default);
        self.scratch.resize_with(m, Scratch::default);
        for i in 0..m {
            evaluate_robot_ad(
                game,
                layout,
                i,
                z,
                order,
                &mut self.scratch[i],
                &mut self.robots[i],
            );
        }
    }

    /// `max_i ||K_i||∞` (NaN if any entry is not finite).
    pub fn residual_inf(&self) -> f64 {
        let mut r: f64 = 0.0;
        for k in self.robots.iter().flat_map(|rk| rk.residual.iter()) {
            if !k.is_finite() {
                return f64::NAN;
            }
            r = r.max(k.abs());
        }
        r
    }

    /// `||K||₂`.
    pub fn residual_norm(&self) -> f64 {
        self.robots
            .iter()
            .flat_map(|rk| rk.residual.iter())
            .map(|k| k * k)
            .sum::<f64>()
            .sqrt()
    }

    /// Global sparsity pattern of `A` (rows, cols) in value order.
    pub fn pattern(&self, game: &Game, layout: &Layout) -> (Vec<usize>, Vec<usize>) {
        let mut rows = Vec::new();
        let mut cols = Vec::new();
        for (i, rk) in self.robots.iter().enumerate() {
            let oi = layout.offset[i];
            rows.extend(rk.a_own.rows.iter().map(|&r| r as usize + oi));
            cols.extend(rk.a_own.cols.iter().map(|&c| c as usize + oi));
            for (s, &j) in game.graph.neighbours(i).iter().enumerate() {
                let oj = layout.offset[j];
                rows.extend(rk.a_nbr[s].rows.iter().map(|&r| r as usize + oi));
                cols.extend(rk.a_nbr[s].cols.iter().map(|&c| c as usize + oj));
            }
        }
        (rows, cols)
    }

    /// Values of `A` in the order of [`Kkt::pattern`].
    pub fn values(&self, out: &mut Vec<f64>) {
        out.clear();
        for rk in &self.robots {
            out.extend_from_slice(&rk.a_own.vals);
            for t in &rk.a_nbr {
                out.extend_from_slice(&t.vals);
            }
        }
    }

    /// Stacked residual `K`.
    pub fn residual(&self) -> Vec<f64> {
        self.robots
            .iter()
            .flat_map(|rk| rk.residual.iter().copied())
            .collect()
    }

    /// Per-robot costs `J_i`.
    pub fn costs(&self) -> Vec<f64> {
        self.robots.iter().map(|rk| rk.cost).collect()
    }
}

/// Adds the primal-dual regularisation `μ·D` to the diagonal entries of a robot's `A_ii`
/// values (`vals` in pattern order, diagonal first): `+μ` on the x and u rows, `−μ` on the
/// λ rows. `μ = 0` leaves them unchanged.
pub fn regularise(layout: &Layout, i: usize, vals: &mut [f64], mu: f64, primal_only: bool) {
    if mu == 0.0 {
        return;
    }
    let l0 = layout.lambda(i, 1);
    for (k, v) in vals.iter_mut().take(layout.size(i)).enumerate() {
        if k < l0 {
            *v += mu;
        } else if !primal_only {
            *v -= mu;
        }
    }
}
