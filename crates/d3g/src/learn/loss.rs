//! The imitation loss `L_i = Σ_d Σ_t ||x_i^t − x_i^{t,d}||²_{W_x} + ||u_i^t − u_i^{t,d}||²_{W_u}`
//! (paper eq. 3) and its gradient with respect to the unknowns.

use crate::demo::Demo;
use crate::game::Layout;

/// Weights of the loss `L_i = Σ_d Σ_t ||x_i^t − x_i^{t,d}||²_{W_x} + ||u_i^t − u_i^{t,d}||²_{W_u}`.
#[derive(Debug, Clone, PartialEq)]
pub struct LossWeights {
    /// Weight of every state component.
    pub state: f64,
    /// Weight of every control component.
    pub control: f64,
    /// Optional per-component state weights (multiplying `state`), by component index.
    pub state_components: Vec<f64>,
    /// Optional per-component control weights (multiplying `control`).
    pub control_components: Vec<f64>,
    /// Optional per-robot component weights (multiplying the above; empty: none), e.g.
    /// `1/σ²` of an [observation model](crate::observe::Observation)'s noise.
    pub robots: Vec<ComponentWeights>,
}

/// One robot's loss weight per state and per control component (by index in its model).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ComponentWeights {
    /// Per state component.
    pub state: Vec<f64>,
    /// Per control component.
    pub control: Vec<f64>,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            state: 1.0,
            control: 1.0,
            state_components: Vec::new(),
            control_components: Vec::new(),
            robots: Vec::new(),
        }
    }
}

impl LossWeights {
    /// Per robot, the weight of every entry of `ξ_i = (x^{1..T}, u^{0..T-1})`.
    pub fn entries(&self, layout: &Layout) -> Vec<Vec<f64>> {
        (0..layout.n.len())
            .map(|i| {
                (0..layout.xi_size(i))
                    .map(|k| entry_weight(layout, i, k, self))
                    .collect()
            })
            .collect()
    }
}

/// Adds demonstration `demo`'s losses to `losses` and returns `∂L/∂z_i` per robot (zero on
/// the co-state rows and on entries the demonstration did not observe, NaN in it). `weights` are [`LossWeights::entries`].
pub(crate) fn loss_gradient(
    layout: &Layout,
    demo: &Demo,
    z: &[Vec<f64>],
    weights: &[Vec<f64>],
    losses: &mut [f64],
) -> Vec<Vec<f64>> {
    (0..z.len())
        .map(|i| {
            robot_loss_gradient(
                &demo.xi(layout, i),
                &z[i],
                &weights[i],
                layout.size(i),
                &mut losses[i],
            )
        })
        .collect()
}

/// One robot's part of [`loss_gradient`]: adds `Σ_k w_k (z_k − target_k)²` over the
/// observed entries (a NaN target has no loss) to `loss` and returns `∂L_i/∂z_i` (length
/// `size`).
pub(crate) fn robot_loss_gradient(
    target: &[f64],
    zi: &[f64],
    weights: &[f64],
    size: usize,
    loss: &mut f64,
) -> Vec<f64> {
    let mut g = vec![0.0; size];
    for (k, &tv) in target.iter().enumerate() {
        if tv.is_nan() {
            continue;
        }
        let wk = weights[k];
        let e = zi[k] - tv;
        *loss += wk * e * e;
        g[k] = 2.0 * wk * e;
    }
    g
}

/// `weights` (per robot, per ξ entry) with zero where `demo` did not observe the entry
/// (NaN): what its loss and its Gauss–Newton matrix weigh.
pub(crate) fn observed_weights(
    layout: &Layout,
    demo: &Demo,
    weights: &[Vec<f64>],
) -> Vec<Vec<f64>> {
    if demo.is_complete() {
        return weights.to_vec();
    }
    (0..weights.len())
        .map(|i| observed(&demo.xi(layout, i), &weights[i]))
        .collect()
}

/// One robot's weights with zero where its target is NaN.
pub(crate) fn observed(target: &[f64], weights: &[f64]) -> Vec<f64> {
    target
        .iter()
        .zip(weights)
        .map(|(t, &w)| if t.is_nan() { 0.0 } else { w })
        .collect()
}

/// Loss weight of entry `k` of robot i's `ξ_i = (x^{1..T}, u^{0..T-1})`.
fn entry_weight(layout: &Layout, i: usize, k: usize, w: &LossWeights) -> f64 {
    let (n, mu) = (layout.n[i], layout.m[i]);
    let nx = layout.horizon * n;
    let own = w.robots.get(i);
    let of = |v: Option<&Vec<f64>>, c: usize| v.and_then(|v| v.get(c)).copied().unwrap_or(1.0);
    if k < nx {
        let c = k % n;
        w.state * of(Some(&w.state_components), c) * of(own.map(|o| &o.state), c)
    } else {
        let c = (k - nx) % mu;
        w.control * of(Some(&w.control_components), c) * of(own.map(|o| &o.control), c)
    }
}
