//! The KKT system of the open-loop Nash equilibrium.
//!
//! Robot i's rows are `K_i = ∇_{z_i} H_i` with `H_i = J_i + Σ_t (λ^{t+1})ᵀ(f(x^t, u^t) − x^{t+1})`,
//! ordered like `z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T})`. Hence `A_ii = ∇²_{z_i} H_i` is
//! symmetric, `A_ij` (j a neighbour) holds `∂²c_i/∂(x_i,u_i)∂x_j` at equal time steps, and
//! `C_i = ∂K_i/∂θ_i`. Robot i evaluates its blocks from its own and its neighbours' data only.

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
}

macro_rules! impl_ad {
    ($t:ty, $kin:ident, $step:ident, $feat:ident) => {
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
        }
    };
}
impl_ad!(f64, kin_f64, step_f64, feature_f64);
impl_ad!(Dual64, kin_dual, step_dual, feature_dual);
impl_ad!(HyperDual64, kin_hyper, step_hyper, feature_hyper);

/// Largest state that term evaluations keep on the stack (larger ones use the heap).
const MAX_STATE: usize = 12;
/// States up to this size (every built-in model's) use arrays of this size instead.
const SMALL_STATE: usize = 6;

/// One agent's part of a term's variable vector `[me | u_i | partners… | w | params]`:
/// its whole state, or (position-only terms) just the two position components, the rest
/// held at `base`.
#[derive(Clone, Copy)]
struct Slot<'a> {
    model: &'a dyn DynModel,
    /// The agent's state at this step.
    base: &'a [f64],
    /// `Some([a, b])`: only `x[a], x[b]` are variables.
    pos: Option<[usize; 2]>,
    /// With `pos`: the kinematics at `base` (velocity and speed are constants of a
    /// position-only evaluation, so they are computed once, in `f64`).
    kin0: Option<Kinematics<f64>>,
}

impl<'a> Slot<'a> {
    fn new(model: &'a dyn DynModel, base: &'a [f64], reduce: bool) -> Self {
        let pos = if reduce {
            model.position_indices()
        } else {
            None
        };
        Slot {
            model,
            base,
            pos,
            kin0: pos.map(|_| model.kin_f64(base)),
        }
    }

    /// The kinematics of the state `x` built by [`Slot::fill`]: the model's, or for a
    /// position-only slot the positions of `x` with the constant rest (no AD of the
    /// model's trigonometry for a term that reads only positions).
    fn kin<D: Ad>(&self, x: &[D]) -> Kinematics<D> {
        match (self.pos, &self.kin0) {
            (Some([a, b]), Some(k)) => Kinematics {
                pos: [x[a], x[b]],
                vel: [D::from(k.vel[0]), D::from(k.vel[1])],
                speed: D::from(k.speed),
            },
            _ => D::kin(self.model, x),
        }
    }

    fn vars(&self) -> usize {
        if self.pos.is_some() {
            2
        } else {
            self.base.len()
        }
    }

    /// The agent's state as AD scalars from its variables.
    fn fill<'b, D: Ad>(&self, vars: &[D], buf: &'b mut [D]) -> &'b [D] {
        let n = self.base.len();
        match self.pos {
            None => buf[..n].copy_from_slice(&vars[..n]),
            Some([a, b]) => {
                for (d, &x) in buf.iter_mut().zip(self.base) {
                    *d = D::from(x);
                }
                buf[a] = vars[0];
                buf[b] = vars[1];
            }
        }
        &buf[..n]
    }

    /// This agent's entries of `at` (values) and their targets.
    fn push(&self, at: &mut Vec<f64>, targets: &mut Vec<Target>, target: impl Fn(usize) -> Target) {
        match self.pos {
            None => {
                at.extend_from_slice(self.base);
                targets.extend((0..self.base.len()).map(target));
            }
            Some(ab) => {
                for k in ab {
                    at.push(self.base[k]);
                    targets.push(target(k));
                }
            }
        }
    }
}

fn term_value<D: Ad>(
    term: &dyn DynTerm,
    ctx: &TermContext,
    me: &Slot,
    mu: usize,
    partners: &[Slot],
    v: &[D],
) -> D {
    let n_me = me.vars();
    let ui = &v[n_me..n_me + mu];
    let start = n_me + mu;
    let nvar: usize = partners.iter().map(Slot::vars).sum();
    let w = v[start + nvar];
    let p = &v[start + nvar + 1..];
    let largest = partners
        .iter()
        .map(|s| s.base.len())
        .fold(me.base.len(), usize::max);
    if partners.len() <= 1 && largest <= SMALL_STATE {
        w * small_feature::<D, SMALL_STATE>(term, ctx, me, ui, partners, &v[start..], v)
    } else if partners.len() <= 1 && largest <= MAX_STATE {
        w * small_feature::<D, MAX_STATE>(term, ctx, me, ui, partners, &v[start..], v)
    } else {
        let mut a = vec![D::from(0.0); me.base.len()];
        let xi = me.fill(&v[..n_me], &mut a);
        let me_agent = Agent {
            x: xi,
            u: ui,
            kin: me.kin(xi),
        };
        let mut off = start;
        let states: Vec<Vec<D>> = partners
            .iter()
            .map(|s| {
                let mut b = vec![D::from(0.0); s.base.len()];
                s.fill(&v[off..off + s.vars()], &mut b);
                off += s.vars();
                b
            })
            .collect();
        let others: Vec<Agent<D>> = partners
            .iter()
            .zip(&states)
            .map(|(s, x)| Agent {
                x,
                u: &[],
                kin: s.kin(x),
            })
            .collect();
        w * D::feature(term, ctx, &me_agent, &others, p)
    }
}

/// The feature with robot i's and at most one partner's states in stack arrays of `N`
/// (no allocation; `N` small so that the zeroing is cheap). `rest` starts at the
/// partner's variables.
fn small_feature<D: Ad, const N: usize>(
    term: &dyn DynTerm,
    ctx: &TermContext,
    me: &Slot,
    ui: &[D],
    partners: &[Slot],
    rest: &[D],
    v: &[D],
) -> D {
    let n_me = me.vars();
    let nvar: usize = partners.iter().map(Slot::vars).sum();
    let p = &rest[nvar + 1..];
    let mut a = [D::from(0.0); N];
    let xi = me.fill(&v[..n_me], &mut a);
    let me_agent = Agent {
        x: xi,
        u: ui,
        kin: me.kin(xi),
    };
    match partners {
        [] => D::feature(term, ctx, &me_agent, &[], p),
        [s] => {
            let mut b = [D::from(0.0); N];
            let xj = s.fill(&rest[..s.vars()], &mut b);
            let other = Agent {
                x: xj,
                u: &[],
                kin: s.kin(xj),
            };
            D::feature(term, ctx, &me_agent, &[other], p)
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

fn context<'a>(game: &'a Game, robot: &Robot, t: usize, other: Option<&Robot>) -> TermContext<'a> {
    TermContext {
        t,
        horizon: game.horizon,
        terminal: t == game.horizon,
        dt: game.dt,
        goal: robot.goal,
        slot: robot.slot,
        other_slot: other.map_or([0.0; 2], |o| o.slot),
        radius: robot.radius(),
        other_radius: other.map_or(0.0, Robot::radius),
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
    let ev = Eval {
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
    partners: Vec<Slot<'a>>,
}

impl TermCall<'_> {
    /// `w · feature` at the variables `v`.
    fn value<D: Ad>(&self, v: &[D]) -> D {
        term_value::<D>(self.tr, &self.ctx, &self.me, self.mu, &self.partners, v)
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
            let ctx0 = context(self.game, self.robot, t, None);
            if !tr.active(&ctx0) {
                continue;
            }
            for group in &groups[ti] {
                self.term_group(t, term, group, &ctx0, scratch, out);
            }
        }
    }

    /// One term's evaluation at step t with one group of neighbours: its variables, then
    /// its value and derivatives scattered into the rows and blocks.
    fn term_group(
        &self,
        t: usize,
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
        // Position-only terms are differentiated w.r.t. the positions alone.
        let reduce = tr.position_only()
            && mi.position_indices().is_some()
            && group
                .iter()
                .all(|&(_, j)| game.robots[j].model.position_indices().is_some());
        let slot = |model, base| Slot::new(model, base, reduce);
        let me = slot(mi, self.xi(t));
        let partners: Vec<Slot> = group
            .iter()
            .map(|&(_, j)| {
                slot(
                    game.robots[j].model.as_ref(),
                    state(game, layout, j, &self.z[j], t),
                )
            })
            .collect();
        let call = TermCall {
            tr,
            ctx: match group {
                [(_, j)] => context(game, self.robot, t, Some(&game.robots[*j])),
                _ => *ctx0,
            },
            me,
            mu,
            partners,
        };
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
        for (&(s, j), p) in group.iter().zip(&call.partners) {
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
}

impl Kkt {
    /// Evaluates every robot at `z`.
    pub fn evaluate(&mut self, game: &Game, layout: &Layout, z: &[Vec<f64>], order: Order) {
        let m = game.robots.len();
        self.robots.resize_with(m, RobotKkt::default);
        self.scratch.resize_with(m, Scratch::default);
        for i in 0..m {
            evaluate_robot(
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
