//! Scalars for automatic differentiation.
//!
//! Models and cost terms are written once, generic over [`Scalar`] (any `num-dual` number
//! that is `Copy`). The library evaluates them with `f64` (values), [`Dual64`] (first
//! derivatives, one direction per evaluation) and [`HyperDual64`] (second derivatives, one
//! pair of directions per evaluation). Evaluating small blocks pair by pair keeps every
//! derivative exact while avoiding one large dynamically sized Hessian.

pub use num_dual::{Dual64, DualNum, HyperDual64};

/// A number type that models and cost terms are generic over.
pub trait Scalar: DualNum<Primitive = f64> + Copy {}
impl<D: DualNum<Primitive = f64> + Copy> Scalar for D {}

/// Value, gradient and selected second derivatives of a scalar function of `n` variables.
#[derive(Debug, Clone, Default)]
pub struct LocalDerivatives {
    /// Function value.
    pub value: f64,
    /// Gradient with respect to the first `rows` variables.
    pub grad: Vec<f64>,
    /// Second derivatives `d²g / dv_a dv_b` for `a < rows`, `b < n`, row-major `rows × n`.
    pub hess: Vec<f64>,
}

/// Gradient of `g` at `at` with respect to its first `rows` variables, by forward-mode AD.
pub fn gradient(
    at: &[f64],
    rows: usize,
    buf: &mut Vec<Dual64>,
    g: impl Fn(&[Dual64]) -> Dual64,
) -> (f64, Vec<f64>) {
    buf.clear();
    buf.extend(at.iter().map(|&v| Dual64::from(v)));
    let mut grad = vec![0.0; rows];
    let mut value = 0.0;
    for a in 0..rows {
        buf[a].eps = 1.0;
        let r = g(buf);
        buf[a].eps = 0.0;
        value = r.re;
        grad[a] = r.eps;
    }
    if rows == 0 {
        value = g(buf).re;
    }
    (value, grad)
}

/// Value, gradient over the first `rows` variables and the second derivatives of those rows
/// against all variables, by hyper-dual numbers (one evaluation per needed pair; symmetric
/// pairs are evaluated once).
pub fn second_derivatives(
    at: &[f64],
    rows: usize,
    buf: &mut Vec<HyperDual64>,
    out: &mut LocalDerivatives,
    g: impl Fn(&[HyperDual64]) -> HyperDual64,
) {
    second_derivatives_cols(at, rows, at.len(), buf, out, g)
}

/// As [`second_derivatives`], but only against the first `cols` variables (the rest are
/// held constant; their `hess` entries stay zero): skips pairs nobody needs, e.g. the
/// parameter columns in a forward solve.
pub fn second_derivatives_cols(
    at: &[f64],
    rows: usize,
    cols: usize,
    buf: &mut Vec<HyperDual64>,
    out: &mut LocalDerivatives,
    g: impl Fn(&[HyperDual64]) -> HyperDual64,
) {
    let n = at.len();
    assert!(
        rows <= cols && cols <= n,
        "second_derivatives: need rows ≤ cols ≤ variables"
    );
    buf.clear();
    buf.extend(at.iter().map(|&v| HyperDual64::from(v)));
    out.grad.clear();
    out.grad.resize(rows, 0.0);
    out.hess.clear();
    out.hess.resize(rows * n, 0.0);
    out.value = 0.0;
    if rows == 0 {
        out.value = g(buf).re;
        return;
    }
    for a in 0..rows {
        for b in a..cols {
            buf[a].eps1 = 1.0;
            buf[b].eps2 = 1.0;
            let r = g(buf);
            buf[a].eps1 = 0.0;
            buf[b].eps2 = 0.0;
            if a == b {
                out.value = r.re;
                out.grad[a] = r.eps1;
            }
            out.hess[a * n + b] = r.eps1eps2;
            if b < rows && b != a {
                out.hess[b * n + a] = r.eps1eps2;
            }
        }
    }
}

/// Jacobian of a vector function `f: R^n -> R^k` at `at`, column by column (`k × n`,
/// column-major), and its value.
pub fn jacobian(
    at: &[f64],
    k: usize,
    buf: &mut Vec<Dual64>,
    out_buf: &mut Vec<Dual64>,
    f: impl Fn(&[Dual64], &mut [Dual64]),
) -> (Vec<f64>, Vec<f64>) {
    let n = at.len();
    buf.clear();
    buf.extend(at.iter().map(|&v| Dual64::from(v)));
    out_buf.clear();
    out_buf.resize(k, Dual64::from(0.0));
    let mut jac = vec![0.0; k * n];
    let mut value = vec![0.0; k];
    if n == 0 {
        f(buf, out_buf);
        value
            .iter_mut()
            .zip(out_buf.iter())
            .for_each(|(v, o)| *v = o.re);
    }
    for b in 0..n {
        buf[b].eps = 1.0;
        f(buf, out_buf);
        buf[b].eps = 0.0;
        for r in 0..k {
            value[r] = out_buf[r].re;
            jac[b * k + r] = out_buf[r].eps;
        }
    }
    (value, jac)
}

/// Smooth approximation of `sqrt(s)` for `s ≥ 0` that is C^∞ at 0: `sqrt(s + eps²) − eps`.
pub fn smooth_sqrt<D: Scalar>(s: D, eps: f64) -> D {
    (s + eps * eps).sqrt() - eps
}

/// Smooth saturation `limit · tanh(v / limit)`: identity near 0, bounded by ±limit, C^∞.
pub fn smooth_saturate<D: Scalar>(v: D, limit: f64) -> D {
    (v / limit).tanh() * limit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_derivatives_of_a_polynomial() {
        // g = x0² x1 + 3 x1 x2, at (1, 2, 3)
        let g = |v: &[HyperDual64]| v[0] * v[0] * v[1] + v[1] * v[2] * 3.0;
        let mut out = LocalDerivatives::default();
        second_derivatives(&[1.0, 2.0, 3.0], 2, &mut Vec::new(), &mut out, g);
        assert_eq!(out.value, 2.0 + 18.0);
        assert_eq!(out.grad, vec![4.0, 1.0 + 9.0]);
        // rows 0,1 against cols 0,1,2
        assert_eq!(out.hess, vec![4.0, 2.0, 0.0, 2.0, 0.0, 3.0]);
    }
}
