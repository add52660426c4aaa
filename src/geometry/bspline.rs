//! Univariate B-spline bases in the paper's convention (EFFECTS.md, "Conventions").
//!
//! * **Order** `k` = degree + 1 (order 2 = linear, order 3 = quadratic).
//! * A basis on `[a, b]` is given by its *inner* break-points `a < τ1 < … < τm < b`;
//!   the clamped knot vector is `a` (k times), `τ1 … τm`, `b` (k times), and there are
//!   `n = k + m` basis functions.
//!
//! Coordinates are millimetres along one axis of an effect's definition cuboid.
//!
//! The evaluation is the triangular scheme of Piegl & Tiller (*The NURBS Book*, A2.2),
//! written once over a small [`Scalar`] trait so that the same code gives, exactly,
//!
//! * the values (`f64`),
//! * the derivatives with respect to `x` (a [`Dual`] with `x' = 1`), and
//! * the derivatives with respect to the break-point positions (a [`Dual`] whose knots carry
//!   `dt/dθ`), which the fit of `d`, `b`, `d1`, … needs.
//!
//! For the FFD's hot path the same scheme is also run once per knot span on polynomials in
//! `x − t_s` (its divisors do not depend on `x`), so that evaluating a point is a Horner
//! step per function without divisions; the two agree to rounding (~1e-16).

use std::ops::{Add, Div, Mul, Sub};

use crate::error::ModelError;

/// The largest order the fixed-size scratch buffers hold. The paper uses orders 2 and 3.
pub const MAX_ORDER: usize = 6;

/// A number the basis recursion can run on: `f64`, or a [`Dual`] for exact derivatives.
pub trait Scalar:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    fn constant(v: f64) -> Self;
}

impl Scalar for f64 {
    #[inline(always)]
    fn constant(v: f64) -> Self {
        v
    }
}

/// A forward-mode dual number `re + eps·ε` with `ε² = 0`: `eps` carries one derivative.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual {
    pub re: f64,
    pub eps: f64,
}

impl Dual {
    pub fn new(re: f64, eps: f64) -> Self {
        Dual { re, eps }
    }
}

impl Add for Dual {
    type Output = Dual;
    #[inline(always)]
    fn add(self, o: Dual) -> Dual {
        Dual::new(self.re + o.re, self.eps + o.eps)
    }
}
impl Sub for Dual {
    type Output = Dual;
    #[inline(always)]
    fn sub(self, o: Dual) -> Dual {
        Dual::new(self.re - o.re, self.eps - o.eps)
    }
}
impl Mul for Dual {
    type Output = Dual;
    #[inline(always)]
    fn mul(self, o: Dual) -> Dual {
        Dual::new(self.re * o.re, self.re * o.eps + self.eps * o.re)
    }
}
impl Div for Dual {
    type Output = Dual;
    #[inline(always)]
    fn div(self, o: Dual) -> Dual {
        let inv = 1.0 / o.re;
        Dual::new(
            self.re * inv,
            (self.eps * o.re - self.re * o.eps) * inv * inv,
        )
    }
}
impl Scalar for Dual {
    #[inline(always)]
    fn constant(v: f64) -> Self {
        Dual::new(v, 0.0)
    }
}

/// The non-zero basis functions at one abscissa: `values[r]` is `N_{first + r}(x)`,
/// for `r < order`.
#[derive(Clone, Copy, Debug)]
pub struct NonZero<T> {
    pub first: usize,
    pub values: [T; MAX_ORDER],
}

/// A clamped B-spline basis on `[a, b]`.
#[derive(Clone, Debug, PartialEq)]
pub struct BSplineBasis {
    order: usize,
    knots: Vec<f64>,
    /// Per knot span `s = k−1 … n−1`: the `k` non-zero functions there as polynomials in
    /// the local coordinate `x − t_s`, `N_{s−k+1+r}(x) = Σ_m c[r·k + m] (x − t_s)^m`,
    /// stored `k·k` per span (derived from `knots`; the fast path of [`Self::eval_fixed`]).
    span_polys: Vec<f64>,
}

impl BSplineBasis {
    /// A basis of `order` on `[a, b]` with the given inner break-points (strictly increasing,
    /// strictly inside `(a, b)`).
    pub fn new(order: usize, a: f64, b: f64, inner: &[f64]) -> Result<Self, ModelError> {
        if !(2..=MAX_ORDER).contains(&order) {
            return Err(ModelError::Basis(format!(
                "order {order} is outside 2..={MAX_ORDER}"
            )));
        }
        if !(a.is_finite() && b.is_finite() && a < b) {
            return Err(ModelError::Basis(format!(
                "interval [{a}, {b}] is empty or not finite"
            )));
        }
        let mut prev = a;
        for (i, &t) in inner.iter().enumerate() {
            if !(t.is_finite() && t > prev && t < b) {
                return Err(ModelError::Basis(format!(
                    "inner break-point {i} = {t} is not strictly between {prev} and {b}"
                )));
            }
            prev = t;
        }
        let mut knots = Vec::with_capacity(2 * order + inner.len());
        knots.extend(std::iter::repeat_n(a, order));
        knots.extend_from_slice(inner);
        knots.extend(std::iter::repeat_n(b, order));
        let span_polys = (order - 1..knots.len() - order)
            .flat_map(|s| span_polynomials::<f64>(order, s, &knots))
            .collect();
        Ok(BSplineBasis {
            order,
            knots,
            span_polys,
        })
    }

    pub fn order(&self) -> usize {
        self.order
    }
    /// Number of basis functions, `n = k + m`.
    pub fn len(&self) -> usize {
        self.knots.len() - self.order
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }
    pub fn start(&self) -> f64 {
        self.knots[0]
    }
    pub fn end(&self) -> f64 {
        self.knots[self.knots.len() - 1]
    }

    /// Greville abscissae `ξ_i = (t_{i+1} + … + t_{i+k−1}) / (k−1)`: the control-point
    /// positions of the identity map, `Σ ξ_i N_i(x) = x`.
    pub fn greville(&self) -> Vec<f64> {
        let k = self.order;
        (0..self.len())
            .map(|i| self.knots[i + 1..i + k].iter().sum::<f64>() / (k - 1) as f64)
            .collect()
    }

    /// Clamps `x` into `[a, b]` (EFFECTS.md: outside the cuboid the field is that of the
    /// nearest point of the cuboid).
    #[inline(always)]
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.start(), self.end())
    }

    /// Knot span `s` with `t_s ≤ x < t_{s+1}` (the last non-empty span for `x = b`); `x` must
    /// already be clamped.
    #[inline(always)]
    pub fn span(&self, x: f64) -> usize {
        let k = self.order;
        let n = self.len();
        // s = k − 1 + #{inner break-points ≤ x} (all of them at x = b, the last span).
        // Few knots: counting without branches beats a scan whose exit the branch
        // predictor cannot guess for scattered points.
        k - 1
            + self.knots[k..n]
                .iter()
                .map(|t| usize::from(x >= *t))
                .sum::<usize>()
    }

    /// The `order` non-zero basis values at `x` (clamped into `[a, b]`).
    #[inline(always)]
    pub fn eval(&self, x: f64) -> NonZero<f64> {
        let x = self.clamp(x);
        let s = self.span(x);
        let values = basis_funs(self.order, s, x, |i| self.knots[i]);
        NonZero {
            first: s + 1 - self.order,
            values,
        }
    }

    /// [`BSplineBasis::eval`] for an order `K` known at compile time, from the per-span
    /// polynomial coefficients (Horner, no divisions, loops unrolled) — the FFD's hot path.
    /// Agrees with `eval` to rounding (~1e-16). Returns the index of the first non-zero
    /// function and the `K` values. `K` must be [`BSplineBasis::order`].
    #[inline(always)]
    pub(crate) fn eval_fixed<const K: usize>(&self, x: f64) -> (usize, [f64; K]) {
        debug_assert_eq!(K, self.order);
        let x = self.clamp(x);
        let s = self.span(x);
        let first = s + 1 - K;
        let u = x - self.knots[s];
        let mut out = [0.0; K];
        // Horner on the span's polynomials: no divisions, unlike the triangular scheme
        let c = &self.span_polys[first * K * K..(first + 1) * K * K];
        for (r, o) in out.iter_mut().enumerate() {
            let row = &c[r * K..(r + 1) * K];
            let mut v = row[K - 1];
            for m in (0..K - 1).rev() {
                v = v * u + row[m];
            }
            *o = v;
        }
        (first, out)
    }

    /// [`BSplineBasis::eval_with_derivative`] for an order `K` known at compile time: the
    /// span polynomials and their derivatives by Horner's scheme. Returns the first non-zero
    /// function, the `K` values and the `K` derivatives `dN/dx` (0 outside `[a, b]`).
    #[inline(always)]
    pub(crate) fn eval_fixed_with_derivative<const K: usize>(
        &self,
        x: f64,
    ) -> (usize, [f64; K], [f64; K]) {
        debug_assert_eq!(K, self.order);
        let inside = x >= self.start() && x <= self.end();
        let xc = self.clamp(x);
        let s = self.span(xc);
        let first = s + 1 - K;
        let u = xc - self.knots[s];
        let mut values = [0.0; K];
        let mut ders = [0.0; K];
        let c = &self.span_polys[first * K * K..(first + 1) * K * K];
        for r in 0..K {
            let row = &c[r * K..(r + 1) * K];
            let mut v = row[K - 1];
            let mut d = 0.0;
            for m in (0..K - 1).rev() {
                d = d * u + v;
                v = v * u + row[m];
            }
            values[r] = v;
            ders[r] = if inside { d } else { 0.0 };
        }
        (first, values, ders)
    }

    /// `d/dθ` of the span polynomials' coefficients (layout of `span_polys`) for knots that
    /// move with a parameter θ at `knot_rates[i] = dt_i/dθ`: the triangular scheme on
    /// polynomials run on dual numbers. Computed once per instance for
    /// [`Self::eval_fixed_knot_derivative`].
    pub fn span_polynomial_rates(&self, knot_rates: &[f64]) -> Vec<f64> {
        debug_assert_eq!(knot_rates.len(), self.knots.len());
        let t: Vec<Dual> = self
            .knots
            .iter()
            .zip(knot_rates)
            .map(|(k, r)| Dual::new(*k, *r))
            .collect();
        (self.order - 1..t.len() - self.order)
            .flat_map(|s| span_polynomials(self.order, s, &t))
            .map(|d| d.eps)
            .collect()
    }

    /// [`BSplineBasis::eval_knot_derivative`] for an order `K` known at compile time:
    /// `N_r(x) = Σ_m c_rm (x − t_s)^m` on the span, so
    /// `dN_r/dθ = Σ_m ċ_rm u^m − ṫ_s Σ_m m c_rm u^{m−1}` with `u = x − t_s` (Horner for both).
    /// `poly_rates` comes from [`Self::span_polynomial_rates`] of the same `knot_rates`.
    #[inline(always)]
    pub(crate) fn eval_fixed_knot_derivative<const K: usize>(
        &self,
        x: f64,
        knot_rates: &[f64],
        poly_rates: &[f64],
    ) -> [f64; K] {
        debug_assert_eq!(K, self.order);
        let xc = self.clamp(x);
        let s = self.span(xc);
        let first = s + 1 - K;
        let u = xc - self.knots[s];
        let ts_rate = knot_rates[s];
        let c = &self.span_polys[first * K * K..(first + 1) * K * K];
        let dc = &poly_rates[first * K * K..(first + 1) * K * K];
        let mut out = [0.0; K];
        for r in 0..K {
            let (row, drow) = (&c[r * K..(r + 1) * K], &dc[r * K..(r + 1) * K]);
            let mut v = row[K - 1];
            let mut d = 0.0;
            let mut w = drow[K - 1];
            for m in (0..K - 1).rev() {
                d = d * u + v;
                v = v * u + row[m];
                w = w * u + drow[m];
            }
            out[r] = w - ts_rate * d;
        }
        out
    }

    /// Values and first derivatives `dN/dx` at `x`. Outside `[a, b]` the derivative is 0,
    /// because the field is constant along the clamped direction there.
    pub fn eval_with_derivative(&self, x: f64) -> (NonZero<f64>, [f64; MAX_ORDER]) {
        let inside = x >= self.start() && x <= self.end();
        let xc = self.clamp(x);
        let s = self.span(xc);
        let vals = basis_funs(self.order, s, Dual::new(xc, 1.0), |i| {
            Dual::constant(self.knots[i])
        });
        let mut values = [0.0; MAX_ORDER];
        let mut ders = [0.0; MAX_ORDER];
        for r in 0..self.order {
            values[r] = vals[r].re;
            ders[r] = if inside { vals[r].eps } else { 0.0 };
        }
        (
            NonZero {
                first: s + 1 - self.order,
                values,
            },
            ders,
        )
    }

    /// Values and derivatives with respect to one parameter θ on which the knots depend:
    /// `knot_rates[i] = dt_i/dθ` (length = number of knots). The span is that of the current
    /// knots; the derivative is the one-sided derivative of the basis within it.
    pub fn eval_knot_derivative(
        &self,
        x: f64,
        knot_rates: &[f64],
    ) -> (NonZero<f64>, [f64; MAX_ORDER]) {
        debug_assert_eq!(knot_rates.len(), self.knots.len());
        let xc = self.clamp(x);
        let s = self.span(xc);
        let vals = basis_funs(self.order, s, Dual::constant(xc), |i| {
            Dual::new(self.knots[i], knot_rates[i])
        });
        let mut values = [0.0; MAX_ORDER];
        let mut ders = [0.0; MAX_ORDER];
        for r in 0..self.order {
            values[r] = vals[r].re;
            ders[r] = vals[r].eps;
        }
        (
            NonZero {
                first: s + 1 - self.order,
                values,
            },
            ders,
        )
    }

    /// All `n` basis values at `x` by the plain Cox–de Boor recursion. Slow; the oracle for
    /// [`BSplineBasis::eval`] in tests and the naive baseline in benchmarks.
    pub fn eval_all_naive(&self, x: f64) -> Vec<f64> {
        let x = self.clamp(x);
        let t = &self.knots;
        let n = self.len();
        let k = self.order;
        // order-1 (piecewise constant) functions over all knot intervals
        let m = t.len() - 1;
        let last = n - 1; // the span that holds x = b
        let mut b: Vec<f64> = (0..m)
            .map(|i| {
                let inside = if x >= t[n] {
                    i == last
                } else {
                    t[i] <= x && x < t[i + 1]
                };
                if inside {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        for ord in 2..=k {
            let mut next = vec![0.0; m + 1 - ord];
            for (i, v) in next.iter_mut().enumerate() {
                let mut acc = 0.0;
                let d1 = t[i + ord - 1] - t[i];
                if d1 > 0.0 {
                    acc += (x - t[i]) / d1 * b[i];
                }
                let d2 = t[i + ord] - t[i + 1];
                if d2 > 0.0 {
                    acc += (t[i + ord] - x) / d2 * b[i + 1];
                }
                *v = acc;
            }
            b = next;
        }
        b.truncate(n);
        b
    }
}

/// The triangular scheme (NURBS Book A2.2) for the `order` non-zero functions on span `s`.
#[inline(always)]
fn basis_funs<T: Scalar>(
    order: usize,
    s: usize,
    x: T,
    knot: impl Fn(usize) -> T,
) -> [T; MAX_ORDER] {
    let zero = T::constant(0.0);
    let mut n = [zero; MAX_ORDER];
    let mut left = [zero; MAX_ORDER];
    let mut right = [zero; MAX_ORDER];
    n[0] = T::constant(1.0);
    for j in 1..order {
        left[j] = x - knot(s + 1 - j);
        right[j] = knot(s + j) - x;
        let mut saved = zero;
        for r in 0..j {
            let temp = n[r] / (right[r + 1] + left[j - r]);
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
    n
}

/// The coefficients (in `u = x − t_s`, `order²` of them, row `r` for `N_{s−k+1+r}`) of the
/// non-zero functions on the non-empty span `s`: the triangular scheme of [`basis_funs`] run
/// on polynomials. Its divisors `t_{s+r+1} − t_{s+r+1−j}` do not depend on `x`.
fn span_polynomials<T: Scalar>(order: usize, s: usize, t: &[T]) -> Vec<T> {
    type Poly<T> = [T; MAX_ORDER];
    let zero = T::constant(0.0);
    // (α + β u) · p
    let times = |p: &Poly<T>, alpha: T, beta: T| -> Poly<T> {
        let mut q = [zero; MAX_ORDER];
        for m in 0..MAX_ORDER {
            q[m] = alpha * p[m] + if m > 0 { beta * p[m - 1] } else { zero };
        }
        q
    };
    let (one, minus_one) = (T::constant(1.0), T::constant(-1.0));
    let ts = t[s];
    let mut n = [[zero; MAX_ORDER]; MAX_ORDER];
    n[0][0] = one;
    for j in 1..order {
        let mut saved = [zero; MAX_ORDER];
        for r in 0..j {
            let denom = t[s + r + 1] - t[s + r + 1 - j];
            let temp: Poly<T> = std::array::from_fn(|m| n[r][m] / denom);
            // right[r+1] = t_{s+r+1} − x = (t_{s+r+1} − t_s) − u
            let right = times(&temp, t[s + r + 1] - ts, minus_one);
            n[r] = std::array::from_fn(|m| saved[m] + right[m]);
            // left[j−r] = x − t_{s+1−j+r} = u + (t_s − t_{s+1−j+r})
            saved = times(&temp, ts - t[s + 1 - j + r], one);
        }
        n[j] = saved;
    }
    (0..order).flat_map(|r| n[r][..order].to_vec()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn bases() -> Vec<BSplineBasis> {
        vec![
            BSplineBasis::new(2, 0.0, 10.0, &[]).unwrap(),
            BSplineBasis::new(3, 0.0, 95.0, &[27.5, 67.5]).unwrap(),
            BSplineBasis::new(3, -3.0, 8.0, &[-1.0, 0.5, 2.0, 2.5, 4.0, 6.0, 7.0, 7.5]).unwrap(),
            BSplineBasis::new(4, 0.0, 1.0, &[0.3, 0.31]).unwrap(),
            BSplineBasis::new(2, 0.0, 100.0, &[6.5, 93.5]).unwrap(),
        ]
    }

    #[test]
    fn counts_follow_order_plus_inner_breakpoints() {
        let b = BSplineBasis::new(3, 0.0, 60.0, &[1., 2., 3., 4., 56., 57., 58., 59.]).unwrap();
        assert_eq!(b.len(), 11);
        assert_eq!(BSplineBasis::new(2, 0.0, 1.0, &[]).unwrap().len(), 2);
    }

    #[test]
    fn triangular_scheme_matches_cox_de_boor_and_sums_to_one() {
        let seed = 11;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for basis in bases() {
            for _ in 0..500 {
                let x = rng.random_range(basis.start()..=basis.end());
                let nz = basis.eval(x);
                let all = basis.eval_all_naive(x);
                let mut dense = vec![0.0; basis.len()];
                for r in 0..basis.order() {
                    dense[nz.first + r] = nz.values[r];
                }
                for (i, (a, b)) in dense.iter().zip(&all).enumerate() {
                    assert!((a - b).abs() < 1e-13, "seed {seed} x={x} i={i}: {a} vs {b}");
                }
                let sum: f64 = all.iter().sum();
                assert!(
                    (sum - 1.0).abs() < 1e-13,
                    "seed {seed}: partition of unity {sum}"
                );
            }
            // the end point belongs to the last span
            let all = basis.eval_all_naive(basis.end());
            assert!((all[basis.len() - 1] - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn span_polynomials_match_the_triangular_scheme() {
        fn check<const K: usize>(basis: &BSplineBasis, x: f64, seed: u64) {
            let (first, v) = basis.eval_fixed::<K>(x);
            let nz = basis.eval(x);
            assert_eq!(first, nz.first, "seed {seed} x={x}");
            for (r, (a, b)) in v.iter().zip(&nz.values).enumerate() {
                assert!((a - b).abs() < 1e-14, "seed {seed} x={x} r={r}: {a} vs {b}");
            }
            // knot derivatives for an arbitrary motion of the inner knots
            let n_knots = basis.knots().len();
            let rates: Vec<f64> = (0..n_knots)
                .map(|i| {
                    if i < K || i >= n_knots - K {
                        0.0
                    } else {
                        ((i * 7 + 3) % 5) as f64 * 0.4 - 0.9
                    }
                })
                .collect();
            let poly_rates = basis.span_polynomial_rates(&rates);
            let fast = basis.eval_fixed_knot_derivative::<K>(x, &rates, &poly_rates);
            let (_, slow) = basis.eval_knot_derivative(x, &rates);
            for r in 0..K {
                assert!(
                    (fast[r] - slow[r]).abs() < 1e-11 * (1.0 + slow[r].abs()),
                    "seed {seed} x={x} r={r}: dN/dθ {} vs {}",
                    fast[r],
                    slow[r]
                );
            }
            // values and x-derivatives together, against the dual-number scheme
            let (first_d, vd, dd) = basis.eval_fixed_with_derivative::<K>(x);
            let (nzd, ders) = basis.eval_with_derivative(x);
            assert_eq!(first_d, nzd.first, "seed {seed} x={x}");
            for r in 0..K {
                assert!(
                    (vd[r] - nzd.values[r]).abs() < 1e-14,
                    "seed {seed} x={x} r={r}"
                );
                assert!(
                    (dd[r] - ders[r]).abs() < 1e-12 * (1.0 + ders[r].abs()),
                    "seed {seed} x={x} r={r}: dN/dx {} vs {}",
                    dd[r],
                    ders[r]
                );
            }
        }
        let seed = 14;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for basis in bases() {
            let (a, b) = (basis.start(), basis.end());
            for i in 0..2000 {
                // inside, on the knots, and clamped from outside
                let x = match i % 4 {
                    0 => basis.knots()[rng.random_range(0..basis.knots().len())],
                    1 => rng.random_range(a - 5.0..b + 5.0),
                    _ => rng.random_range(a..=b),
                };
                match basis.order() {
                    2 => check::<2>(&basis, x, seed),
                    3 => check::<3>(&basis, x, seed),
                    4 => check::<4>(&basis, x, seed),
                    k => panic!("no test for order {k}"),
                }
            }
        }
    }

    #[test]
    fn greville_abscissae_reproduce_the_identity() {
        for basis in bases() {
            let g = basis.greville();
            for i in 0..=200 {
                let x = basis.start() + (basis.end() - basis.start()) * i as f64 / 200.0;
                let nz = basis.eval(x);
                let y: f64 = (0..basis.order())
                    .map(|r| g[nz.first + r] * nz.values[r])
                    .sum();
                assert!((y - x).abs() < 1e-12, "{x} -> {y}");
            }
        }
    }

    #[test]
    fn x_derivative_matches_finite_differences() {
        let seed = 12;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for basis in bases() {
            for _ in 0..300 {
                let x = rng.random_range(basis.start() + 1e-3..basis.end() - 1e-3);
                let (nz, d) = basis.eval_with_derivative(x);
                let h = 1e-6;
                let ap = basis.eval_all_naive(x + h);
                let am = basis.eval_all_naive(x - h);
                for (r, &dr) in d.iter().enumerate().take(basis.order()) {
                    let i = nz.first + r;
                    let fd = (ap[i] - am[i]) / (2.0 * h);
                    // the first derivative of an order-2 basis jumps at knots: skip those
                    if basis.knots().iter().any(|t| (t - x).abs() < 2.0 * h) {
                        continue;
                    }
                    assert!(
                        (fd - dr).abs() < 1e-6 * (1.0 + fd.abs()),
                        "seed {seed} x={x}: {fd} vs {dr}"
                    );
                }
            }
        }
        // outside the interval the (clamped) basis is constant
        let b = &bases()[1];
        let (_, d) = b.eval_with_derivative(-1.0);
        assert!(d.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn knot_derivative_matches_finite_differences() {
        let seed = 13;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // curling-like basis: inner break-points d and L − d, θ = d
        let l = 95.0;
        let make = |d: f64| BSplineBasis::new(3, 0.0, l, &[d, l - d]).unwrap();
        for _ in 0..300 {
            let d = rng.random_range(5.0..40.0);
            let x = rng.random_range(0.0..l);
            let basis = make(d);
            let mut rates = vec![0.0; basis.knots().len()];
            rates[3] = 1.0;
            rates[4] = -1.0;
            let (nz, der) = basis.eval_knot_derivative(x, &rates);
            let h = 1e-6;
            let ap = make(d + h).eval_all_naive(x);
            let am = make(d - h).eval_all_naive(x);
            for (r, &dr) in der.iter().enumerate().take(3) {
                let i = nz.first + r;
                let fd = (ap[i] - am[i]) / (2.0 * h);
                if (x - d).abs() < 1e-4 || (x - (l - d)).abs() < 1e-4 {
                    continue;
                }
                assert!(
                    (fd - dr).abs() < 1e-6,
                    "seed {seed} d={d} x={x} i={i}: {fd} vs {dr}"
                );
            }
        }
    }

    #[test]
    fn invalid_breakpoints_are_rejected() {
        assert!(BSplineBasis::new(3, 0.0, 10.0, &[5.0, 5.0]).is_err());
        assert!(BSplineBasis::new(3, 0.0, 10.0, &[0.0]).is_err());
        assert!(BSplineBasis::new(3, 0.0, 10.0, &[f64::NAN]).is_err());
        assert!(BSplineBasis::new(1, 0.0, 10.0, &[]).is_err());
        assert!(BSplineBasis::new(2, 1.0, 1.0, &[]).is_err());
    }
}
