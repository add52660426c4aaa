//! Response curves of one process factor through knots, normalised to 1 at the base level:
//! piecewise linear, a natural cubic spline, or a monotone cubic Hermite (PCHIP).
//!
//! With knots `t_0 < … < t_{K−1}` and cardinal functions `H_k` (`H_k(t_j) = δ_kj`), a curve is
//! `F(x) = Σ_k V_k H_k(x)`, `V_k` the value at knot `k`. Two shapes ([`CurveShape`]):
//!
//! - **linear**: `H_k` is the hat function (linear between neighbouring knots);
//! - **spline**: `H_k` is the natural cubic spline through `δ_k`: C², cubic between knots, with
//!   `F'' = 0` at the end knots. Its second derivatives at the knots are `M = G V` (the
//!   spline's tridiagonal system, solved once per curve for the unit vectors), so the curve is
//!   still linear in the knot values. It is the interpolant of least `∫F''²` through the
//!   knot values: the smooth counterpart of the curvature prior (below), not a shape chosen
//!   for any one response;
//! - **PCHIP**: the piecewise cubic Hermite through the knot values with the slopes `d_k` of
//!   Fritsch–Carlson in the form of Fritsch–Butland (scipy's `PchipInterpolator`): at an
//!   interior knot the weighted harmonic mean `(w₁ + w₂)/(w₁/δ_{k−1} + w₂/δ_k)` of the
//!   adjacent secants `δ` (`w₁ = 2h_k + h_{k−1}`, `w₂ = h_k + 2h_{k−1}`) when they have the
//!   same sign, else 0; at an end the 3-point one-sided `((2h₀ + h₁)δ₀ − h₀δ₁)/(h₀ + h₁)`, 0
//!   when its sign is not `δ₀`'s, `3δ₀` when the secants change sign and it is steeper. It is
//!   local (a knot value moves the curve over its two neighbouring segments only) and
//!   shape-preserving: monotone knot values give a monotone curve, an extremum sits at a
//!   knot, nothing rings. Its slopes depend nonlinearly on `V`, but the harmonic mean is the
//!   convex combination `p δ_{k−1} + q δ_k`, `p ∝ w₁/δ_{k−1}`, `q ∝ w₂/δ_k`, and each end
//!   formula is a fixed combination of `δ₀, δ₁`; with these weights **frozen** at given knot
//!   values ([`pchip_slope_weights`]; per material when the curve is) the slopes are
//!   `d = S V` and the curve is linear in `V` again, equal to the PCHIP at the frozen values.
//!   The regression keeps its linear form by iteration ([`super::selection::fit_frozen`]):
//!   the piecewise-linear fit gives the first knot values, the weights are frozen there,
//!   the PCHIP refitted, refrozen, until no weight moves by 1e-9 (at most 5 fits); each
//!   cross-validation fold refreezes at its own fit, so the left-out setting does not shape
//!   the curve that predicts it. The model file stores the frozen weights.
//!
//! All three continue linearly beyond the end knots with their end slope (so the spline stays
//! C² there): a cubic is never extrapolated. Which shape a factor gets, like its number of
//! knots, is chosen by cross-validation ([`super::selection`]; the spline and the PCHIP only
//! with a knot at every studied level, so that they change the curve between the levels and
//! not the values fitted at them); that is also the guard against a spline ringing between
//! levels where the response turns sharply (an overshoot there predicts the left-out level
//! badly).
//!
//! The normalisation `F(x₀) = 1` at the base level `x₀` is imposed by eliminating the knot
//! `e` that carries the largest weight at `x₀`: `V_e = (1 − Σ_{k≠e} V_k H_k(x₀)) / H_e(x₀)`.
//! The curve is then affine in the `K − 1` free knot values `v`: `F(x) = φ₀(x) + Σ_j v_j φ_j(x)`
//! with `φ₀ = H_e / H_e(x₀)` and `φ_k = H_k − H_k(x₀) φ₀`. Knot values may be of any sign, so
//! a curve can cross zero.
//!
//! The curvature prior of [`super::model`] takes affine rows `D` in `v` with `Σ D²` the
//! curve's dimensionless roughness, `R = t_{K−1} − t_0`:
//!
//! - linear: `D_j = R · (slope_j − slope_{j−1})` at each interior knot (change of slope per
//!   range);
//! - spline: `Σ D² = R² h̄ ∫_{t_0}^{t_{K−1}} F''² dx`, `h̄ = R/(K − 1)` the mean knot spacing
//!   (a bend of slope `Δ` spread over `h̄` then costs `(R Δ)²`, as the linear curve's kink
//!   does). `∫F''² = Σ_j h_j/3 (M_j² + M_j M_{j+1} + M_{j+1}²)` gives two rows per segment.
//!   Because the spline is the least-`∫F''²` interpolant, a knot without data (a
//!   cross-validation fold) takes the value of the spline through the other knots, so
//!   cross-validation tests the spline's shape between levels, as it tests the line's;
//! - PCHIP: the spline's roughness `R² h̄ ∫F''²` reused, of the PCHIP's own `F''` for its frozen
//!   weights (linear on each segment, discontinuous at the knots: two rows for every
//!   segment). The line's kinks would fill a knot without data as the line does, and the
//!   spline's as the spline does, so cross-validation could not tell the PCHIP from either.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// The interpolant between knots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurveShape {
    /// Piecewise linear (model files written before the spline have this).
    #[default]
    Linear,
    /// Natural cubic spline.
    Spline,
    /// Monotone piecewise cubic Hermite (PCHIP), slopes frozen from fitted knot values.
    Pchip,
}

impl CurveShape {
    /// How [`super::model`]'s form text names it.
    pub fn describe(self) -> &'static str {
        match self {
            CurveShape::Linear => "piecewise linear",
            CurveShape::Spline => "natural cubic spline",
            CurveShape::Pchip => "monotone cubic Hermite (PCHIP)",
        }
    }
}

/// A curve `F` through knots with `F(base) = 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KnotCurve {
    /// Knot positions, strictly increasing (at least two).
    pub knots: Vec<f64>,
    /// The base level where `F = 1`.
    pub base: f64,
    #[serde(default)]
    pub shape: CurveShape,
    /// PCHIP only: the frozen slope weights per group (one per material when the curve is
    /// per material, else one), each one `[a, b]` per knot ([`pchip_slope_weights`]).
    /// Empty until frozen: then the weights of equal-sign secants.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frozen: Vec<Vec<[f64; 2]>>,
}

impl KnotCurve {
    /// A piecewise-linear curve through `knots` (strictly increasing, finite, at least two)
    /// normalised at `base`. `base` must lie within the knots.
    pub fn new(knots: Vec<f64>, base: f64) -> Result<Self, String> {
        Self::with_shape(knots, base, CurveShape::Linear)
    }

    /// As [`KnotCurve::new`], with the given shape (a spline through two knots is a line).
    pub fn with_shape(knots: Vec<f64>, base: f64, shape: CurveShape) -> Result<Self, String> {
        if knots.len() < 2 {
            return Err(format!(
                "a curve needs at least 2 knots, got {}",
                knots.len()
            ));
        }
        if !knots.iter().all(|t| t.is_finite()) || !base.is_finite() {
            return Err("knots and base must be finite".into());
        }
        if knots.windows(2).any(|w| w[1] <= w[0]) {
            return Err(format!("knots must be strictly increasing: {knots:?}"));
        }
        let (lo, hi) = (knots[0], knots[knots.len() - 1]);
        if base < lo || base > hi {
            return Err(format!(
                "base level {base} is outside the knots [{lo}, {hi}]"
            ));
        }
        Ok(KnotCurve {
            knots,
            base,
            shape,
            frozen: Vec::new(),
        })
    }

    /// Number of knots `K`.
    pub fn n_knots(&self) -> usize {
        self.knots.len()
    }

    /// Number of free knot values `K − 1`.
    pub fn n_free(&self) -> usize {
        self.knots.len() - 1
    }

    /// Segment `j` with `t_j ≤ x < t_{j+1}`, clamped to the end segments.
    fn segment(&self, x: f64) -> usize {
        let k = self.knots.len();
        match self.knots.partition_point(|t| *t <= x) {
            0 => 0,
            n => (n - 1).min(k - 2),
        }
    }

    /// The spline's second derivatives at the knots per unit knot value: `M = G V`, `G` as
    /// `K × K` (rows 0 and `K − 1` zero: the natural ends).
    fn second_derivative_map(&self) -> DMatrix<f64> {
        let k = self.knots.len();
        let mut g = DMatrix::zeros(k, k);
        if k < 3 {
            return g;
        }
        let h: Vec<f64> = self.knots.windows(2).map(|w| w[1] - w[0]).collect();
        let n = k - 2;
        // h_{j−1} M_{j−1} + 2 (h_{j−1} + h_j) M_j + h_j M_{j+1} = 6 (d_j − d_{j−1})
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, k);
        for i in 0..n {
            let j = i + 1;
            a[(i, i)] = 2.0 * (h[j - 1] + h[j]);
            if i > 0 {
                a[(i, i - 1)] = h[j - 1];
            }
            if i + 1 < n {
                a[(i, i + 1)] = h[j];
            }
            b[(i, j - 1)] = 6.0 / h[j - 1];
            b[(i, j)] = -6.0 / h[j - 1] - 6.0 / h[j];
            b[(i, j + 1)] = 6.0 / h[j];
        }
        // diagonally dominant: LU never fails
        let inner = a.lu().solve(&b).unwrap_or_else(|| DMatrix::zeros(n, k));
        g.view_mut((1, 0), (n, k)).copy_from(&inner);
        g
    }

    /// The PCHIP's slopes at the knots per unit knot value for its frozen weights: `d = S V`,
    /// `S` as `K × K` (weights of the first group; those of the line `V = t` when not frozen).
    fn slope_map(&self) -> DMatrix<f64> {
        let k = self.knots.len();
        let unfrozen;
        let weights = match self.frozen.first() {
            Some(w) if w.len() == k => w,
            _ => {
                unfrozen = pchip_slope_weights(&self.knots, &self.knots);
                &unfrozen
            }
        };
        let h: Vec<f64> = self.knots.windows(2).map(|w| w[1] - w[0]).collect();
        let mut s = DMatrix::zeros(k, k);
        for (kk, [a, b]) in weights.iter().enumerate() {
            let secants = match kk {
                0 => [Some(0), Some(1)],
                _ if kk == k - 1 => [Some(k - 2), k.checked_sub(3)],
                _ => [Some(kk - 1), Some(kk)],
            };
            for (i, c) in secants.iter().zip([a, b]) {
                // δ_i = (V_{i+1} − V_i) / h_i
                if let Some(i) = i.filter(|i| *i + 1 < k) {
                    s[(kk, i + 1)] += c / h[i];
                    s[(kk, i)] -= c / h[i];
                }
            }
        }
        s
    }

    /// `H_k(x)` of the PCHIP: the cubic Hermite of each segment with slopes `S V`, the end
    /// slope's line beyond the end knots.
    fn hermite_weights(&self, x: f64) -> Vec<f64> {
        let k = self.knots.len();
        let s = self.slope_map();
        let mut w = vec![0.0; k];
        let line = |end: usize, w: &mut Vec<f64>| {
            let dx = x - self.knots[end];
            for (kk, wk) in w.iter_mut().enumerate() {
                *wk = dx * s[(end, kk)];
            }
            w[end] += 1.0;
        };
        if x < self.knots[0] {
            line(0, &mut w);
            return w;
        }
        if x > self.knots[k - 1] {
            line(k - 1, &mut w);
            return w;
        }
        let j = self.segment(x);
        let h = self.knots[j + 1] - self.knots[j];
        let u = (x - self.knots[j]) / h;
        let (h10, h11) = (u * (1.0 - u).powi(2), u * u * (u - 1.0));
        for (kk, wk) in w.iter_mut().enumerate() {
            *wk = h * (h10 * s[(j, kk)] + h11 * s[(j + 1, kk)]);
        }
        w[j] += (1.0 + 2.0 * u) * (1.0 - u).powi(2);
        w[j + 1] += u * u * (3.0 - 2.0 * u);
        w
    }

    /// `F''` of the PCHIP per unit knot value at both ends of segment `j` (from inside it).
    fn hermite_second_derivatives(&self, s: &DMatrix<f64>, j: usize) -> (Vec<f64>, Vec<f64>) {
        let k = self.knots.len();
        let h = self.knots[j + 1] - self.knots[j];
        let mut lo = vec![0.0; k];
        let mut hi = vec![0.0; k];
        for kk in 0..k {
            lo[kk] = (-4.0 * s[(j, kk)] - 2.0 * s[(j + 1, kk)]) / h;
            hi[kk] = (2.0 * s[(j, kk)] + 4.0 * s[(j + 1, kk)]) / h;
        }
        let c = 6.0 / (h * h);
        lo[j] -= c;
        lo[j + 1] += c;
        hi[j] += c;
        hi[j + 1] -= c;
        (lo, hi)
    }

    /// This curve with only group `g`'s frozen PCHIP weights (itself when it has at most
    /// one group).
    pub fn for_group(&self, g: usize) -> KnotCurve {
        let mut c = self.clone();
        if self.frozen.len() > 1 {
            c.frozen = vec![self.frozen[g.min(self.frozen.len() - 1)].clone()];
        }
        c
    }

    /// This curve with the PCHIP weights frozen at the knot values `values` of each group
    /// (all knots, not the free values).
    pub fn frozen_at(&self, values: &[Vec<f64>]) -> KnotCurve {
        KnotCurve {
            frozen: values
                .iter()
                .map(|v| pchip_slope_weights(&self.knots, v))
                .collect(),
            ..self.clone()
        }
    }

    /// The cardinal weights `H_k(x)` of every knot.
    pub fn weights(&self, x: f64) -> Vec<f64> {
        let k = self.knots.len();
        let j = self.segment(x);
        let (t0, t1) = (self.knots[j], self.knots[j + 1]);
        let h = t1 - t0;
        let mut w = vec![0.0; k];
        let g = match self.shape {
            CurveShape::Pchip => return self.hermite_weights(x),
            CurveShape::Spline if k >= 3 => self.second_derivative_map(),
            _ => {
                let u = (x - t0) / h;
                w[j] = 1.0 - u;
                w[j + 1] = u;
                return w;
            }
        };
        if x < self.knots[0] {
            // F(t_0) + F'(t_0) (x − t_0), F'(t_0) = d_0 − h_0 M_1 / 6
            let dx = x - t0;
            for (kk, wk) in w.iter_mut().enumerate() {
                *wk = -dx * h * g[(1, kk)] / 6.0;
            }
            w[0] += 1.0 - dx / h;
            w[1] += dx / h;
        } else if x > self.knots[k - 1] {
            // F(t_{K−1}) + F'(t_{K−1}) (x − t_{K−1}), F' = d_{K−2} + h M_{K−2} / 6
            let dx = x - t1;
            for (kk, wk) in w.iter_mut().enumerate() {
                *wk = dx * h * g[(k - 2, kk)] / 6.0;
            }
            w[k - 1] += 1.0 + dx / h;
            w[k - 2] -= dx / h;
        } else {
            let u = (x - t0) / h;
            let (c0, c1) = (
                h * h / 6.0 * ((1.0 - u).powi(3) - (1.0 - u)),
                h * h / 6.0 * (u.powi(3) - u),
            );
            for (kk, wk) in w.iter_mut().enumerate() {
                *wk = c0 * g[(j, kk)] + c1 * g[(j + 1, kk)];
            }
            w[j] += 1.0 - u;
            w[j + 1] += u;
        }
        w
    }

    /// The eliminated knot `e` and the base's weights.
    fn eliminated(&self) -> (usize, Vec<f64>) {
        let h0 = self.weights(self.base);
        let mut e = 0;
        for (k, w) in h0.iter().enumerate() {
            if w.abs() > h0[e].abs() {
                e = k;
            }
        }
        (e, h0)
    }

    /// Free index of knot `k` (`k ≠ e`).
    fn free_index(k: usize, e: usize) -> usize {
        if k < e {
            k
        } else {
            k - 1
        }
    }

    /// `φ₀(x)`, and `φ_j(x)` written to `phi` (length [`KnotCurve::n_free`]).
    pub fn basis(&self, x: f64, phi: &mut [f64]) -> f64 {
        let (e, h0) = self.eliminated();
        let h = self.weights(x);
        let phi0 = h[e] / h0[e];
        for (k, (hk, h0k)) in h.iter().zip(&h0).enumerate() {
            if k != e {
                phi[Self::free_index(k, e)] = hk - h0k * phi0;
            }
        }
        phi0
    }

    /// `F(x)` for free knot values `v`.
    pub fn eval(&self, v: &[f64], x: f64) -> f64 {
        let mut phi = vec![0.0; self.n_free()];
        let phi0 = self.basis(x, &mut phi);
        phi0 + phi.iter().zip(v).map(|(p, v)| p * v).sum::<f64>()
    }

    /// The knot values `V` as an affine map of the free values: `V = V0 + M v`; returns
    /// `(V0, M)` with `M` as rows (one per knot).
    pub fn knot_value_map(&self) -> (Vec<f64>, Vec<Vec<f64>>) {
        let k = self.n_knots();
        let nf = self.n_free();
        let (e, h0) = self.eliminated();
        let mut v0 = vec![0.0; k];
        let mut m = vec![vec![0.0; nf]; k];
        for (kk, row) in m.iter_mut().enumerate() {
            if kk == e {
                v0[kk] = 1.0 / h0[e];
                for (other, w) in h0.iter().enumerate() {
                    if other != e {
                        row[Self::free_index(other, e)] = -w / h0[e];
                    }
                }
            } else {
                row[Self::free_index(kk, e)] = 1.0;
            }
        }
        (v0, m)
    }

    /// All knot values for free values `v`.
    pub fn knot_values(&self, v: &[f64]) -> Vec<f64> {
        let (v0, m) = self.knot_value_map();
        v0.iter()
            .zip(&m)
            .map(|(c, row)| c + row.iter().zip(v).map(|(a, b)| a * b).sum::<f64>())
            .collect()
    }

    /// Rows `(c, a)` of `D = c + a · v` from the weights `w` of the knot values `V`.
    fn affine_row(&self, w: &[f64]) -> (f64, Vec<f64>) {
        let (v0, m) = self.knot_value_map();
        let mut c = 0.0;
        let mut a = vec![0.0; self.n_free()];
        for (kk, wk) in w.iter().enumerate() {
            c += wk * v0[kk];
            for (ai, mi) in a.iter_mut().zip(&m[kk]) {
                *ai += wk * mi;
            }
        }
        (c, a)
    }

    /// The roughness rows `D` of the curvature prior (module doc) as affine maps of the free
    /// values: rows `(c, a)` with `D = c + a · v`.
    pub fn curvature_rows(&self) -> Vec<(f64, Vec<f64>)> {
        let k = self.n_knots();
        let range = self.knots[k - 1] - self.knots[0];
        let mut rows = Vec::new();
        if self.shape == CurveShape::Pchip && k >= 3 {
            let s = self.slope_map();
            let scale = range * (range / (k - 1) as f64).sqrt();
            for j in 0..k - 1 {
                let h = self.knots[j + 1] - self.knots[j];
                let (lo, hi) = self.hermite_second_derivatives(&s, j);
                // F'' is linear on the segment: h/3 (lo² + lo hi + hi²), as for the spline
                let a = (h / 3.0).sqrt() * scale;
                let first: Vec<f64> = lo.iter().zip(&hi).map(|(l, u)| a * (l + 0.5 * u)).collect();
                rows.push(self.affine_row(&first));
                let b = 0.5 * h.sqrt() * scale;
                let second: Vec<f64> = hi.iter().map(|u| b * u).collect();
                rows.push(self.affine_row(&second));
            }
            return rows;
        }
        if self.shape == CurveShape::Spline && k >= 3 {
            let g = self.second_derivative_map();
            let scale = range * (range / (k - 1) as f64).sqrt();
            for j in 0..k - 1 {
                let h = self.knots[j + 1] - self.knots[j];
                // h/3 (M_j² + M_j M_{j+1} + M_{j+1}²) = h/3 (M_j + M_{j+1}/2)² + h/4 M_{j+1}²
                let a = (h / 3.0).sqrt() * scale;
                let first: Vec<f64> = (0..k)
                    .map(|kk| a * (g[(j, kk)] + 0.5 * g[(j + 1, kk)]))
                    .collect();
                rows.push(self.affine_row(&first));
                if j + 1 < k - 1 {
                    let b = 0.5 * h.sqrt() * scale;
                    let second: Vec<f64> = (0..k).map(|kk| b * g[(j + 1, kk)]).collect();
                    rows.push(self.affine_row(&second));
                }
            }
            return rows;
        }
        for j in 1..k.saturating_sub(1) {
            let h_lo = self.knots[j] - self.knots[j - 1];
            let h_hi = self.knots[j + 1] - self.knots[j];
            // D = R (V_{j+1} − V_j)/h_hi − R (V_j − V_{j−1})/h_lo
            let mut w = vec![0.0; k];
            w[j - 1] = range / h_lo;
            w[j] = -range / h_hi - range / h_lo;
            w[j + 1] = range / h_hi;
            rows.push(self.affine_row(&w));
        }
        rows
    }

    /// `F''` at the knots for free values `v` (zero for the linear shape; the spline's `M`;
    /// for the PCHIP, whose `F''` jumps at the knots, the limit from the right, at the last
    /// knot from the left).
    pub fn second_derivatives(&self, v: &[f64]) -> Vec<f64> {
        let k = self.n_knots();
        let g = match self.shape {
            CurveShape::Linear => return vec![0.0; k],
            CurveShape::Pchip => {
                let s = self.slope_map();
                let mut g = DMatrix::zeros(k, k);
                for j in 0..k - 1 {
                    let (lo, hi) = self.hermite_second_derivatives(&s, j);
                    for kk in 0..k {
                        g[(j, kk)] = lo[kk];
                        if j + 2 == k {
                            g[(j + 1, kk)] = hi[kk];
                        }
                    }
                }
                g
            }
            CurveShape::Spline => self.second_derivative_map(),
        };
        let kv = DVector::from_vec(self.knot_values(v));
        (g * kv).iter().copied().collect()
    }
}

/// `np.sign`: −1, 0 or 1.
fn sign(x: f64) -> i8 {
    (x > 0.0) as i8 - (x < 0.0) as i8
}

/// The end slope of the PCHIP as weights `[a, b]` of the end secant `m0` (over `h0`) and the
/// next `m1` (over `h1`): the 3-point one-sided formula `((2h0 + h1) m0 − h0 m1)/(h0 + h1)`,
/// zero when its sign is not that of `m0`, `3 m0` when the secants change sign and it is
/// steeper than that (scipy's `PchipInterpolator`).
fn pchip_end_weights(h0: f64, h1: f64, m0: f64, m1: f64) -> [f64; 2] {
    let (a, b) = ((2.0 * h0 + h1) / (h0 + h1), -h0 / (h0 + h1));
    let d = a * m0 + b * m1;
    if sign(d) != sign(m0) {
        [0.0, 0.0]
    } else if sign(m0) != sign(m1) && d.abs() > 3.0 * m0.abs() {
        [3.0, 0.0]
    } else {
        [a, b]
    }
}

/// The PCHIP's slopes at `knots` for knot values `v`, as the weights `[a, b]` per knot of
/// the two secants it combines (module doc): at an interior knot `d_k = a δ_{k−1} + b δ_k`,
/// at the first `d_0 = a δ_0 + b δ_1`, at the last `d = a δ_{K−2} + b δ_{K−3}`. With these
/// weights the slopes are those of Fritsch–Butland at `v`; frozen, they are linear in `V`.
pub fn pchip_slope_weights(knots: &[f64], v: &[f64]) -> Vec<[f64; 2]> {
    let k = knots.len();
    if k < 3 {
        return vec![[1.0, 0.0]; k];
    }
    let h: Vec<f64> = knots.windows(2).map(|w| w[1] - w[0]).collect();
    let m: Vec<f64> = (0..k - 1).map(|i| (v[i + 1] - v[i]) / h[i]).collect();
    let mut out = vec![[0.0; 2]; k];
    out[0] = pchip_end_weights(h[0], h[1], m[0], m[1]);
    out[k - 1] = pchip_end_weights(h[k - 2], h[k - 3], m[k - 2], m[k - 3]);
    for j in 1..k - 1 {
        let (a, b) = (m[j - 1], m[j]);
        if a * b > 0.0 {
            // the weighted harmonic mean (w1 + w2)/(w1/a + w2/b) = p a + q b with
            // p ∝ w1/a, q ∝ w2/b, p + q = 1
            let (p, q) = ((2.0 * h[j] + h[j - 1]) / a, (h[j] + 2.0 * h[j - 1]) / b);
            out[j] = [p / (p + q), q / (p + q)];
        }
    }
    out
}

/// `k` knots from the sorted distinct `levels` (at least 2): evenly spaced in rank, always
/// including the lowest and highest level.
pub fn choose_knots(levels: &[f64], k: usize) -> Vec<f64> {
    let l = levels.len();
    if l <= k || k < 2 {
        return levels.to_vec();
    }
    let mut out: Vec<f64> = (0..k)
        .map(|i| {
            let idx = ((i * (l - 1)) as f64 / (k - 1) as f64).round() as usize;
            levels[idx.min(l - 1)]
        })
        .collect();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn curve_is_one_at_base_and_interpolates_its_knot_values() {
        let seed = 11;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for base in [0.0, 5.0, 12.0, 15.0, 37.5, 90.0] {
            let c = KnotCurve::new(vec![0.0, 5.0, 15.0, 30.0, 60.0, 90.0], base).unwrap();
            let v: Vec<f64> = (0..c.n_free())
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            assert!(
                (c.eval(&v, base) - 1.0).abs() < 1e-12,
                "seed {seed}, base {base}"
            );
            let kv = c.knot_values(&v);
            for (t, want) in c.knots.iter().zip(&kv) {
                assert!(
                    (c.eval(&v, *t) - want).abs() < 1e-12,
                    "seed {seed}, base {base}"
                );
            }
            // linear between knots: the midpoint is the mean of the neighbours
            for w in 0..c.n_knots() - 1 {
                let mid = 0.5 * (c.knots[w] + c.knots[w + 1]);
                let want = 0.5 * (kv[w] + kv[w + 1]);
                assert!((c.eval(&v, mid) - want).abs() < 1e-12, "seed {seed}");
            }
            // linear continuation beyond the end knots
            let beyond = 100.0;
            let slope = (kv[5] - kv[4]) / 30.0;
            assert!((c.eval(&v, beyond) - (kv[5] + slope * 10.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn curvature_rows_are_second_differences_of_the_knot_values() {
        let seed = 12;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = KnotCurve::new(vec![10.0, 12.5, 15.0, 20.0, 35.0], 15.0).unwrap();
        let v: Vec<f64> = (0..c.n_free())
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let kv = c.knot_values(&v);
        let rows = c.curvature_rows();
        assert_eq!(rows.len(), 3);
        for (j, (c0, a)) in rows.iter().enumerate() {
            let j = j + 1;
            let brute = 25.0
                * ((kv[j + 1] - kv[j]) / (c.knots[j + 1] - c.knots[j])
                    - (kv[j] - kv[j - 1]) / (c.knots[j] - c.knots[j - 1]));
            let got = c0 + a.iter().zip(&v).map(|(x, y)| x * y).sum::<f64>();
            assert!((got - brute).abs() < 1e-10, "seed {seed}: {got} vs {brute}");
        }
    }

    /// An independent natural cubic spline: the `4 (K − 1)` coefficients of the cubics
    /// `a + b u + c u² + d u³` (`u = x − t_j`) from interpolation, C¹ and C² at the interior
    /// knots and `F'' = 0` at the ends, solved as one dense system.
    fn brute_spline(t: &[f64], y: &[f64]) -> Vec<[f64; 4]> {
        let s = t.len() - 1;
        let n = 4 * s;
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut b = DVector::<f64>::zeros(n);
        let mut r = 0;
        for j in 0..s {
            let h = t[j + 1] - t[j];
            a[(r, 4 * j)] = 1.0;
            b[r] = y[j];
            r += 1;
            for (p, hp) in [1.0, h, h * h, h * h * h].iter().enumerate() {
                a[(r, 4 * j + p)] = *hp;
            }
            b[r] = y[j + 1];
            r += 1;
            if j + 1 < s {
                // F' and F'' continuous at t_{j+1}
                a[(r, 4 * j + 1)] = 1.0;
                a[(r, 4 * j + 2)] = 2.0 * h;
                a[(r, 4 * j + 3)] = 3.0 * h * h;
                a[(r, 4 * j + 5)] = -1.0;
                r += 1;
                a[(r, 4 * j + 2)] = 2.0;
                a[(r, 4 * j + 3)] = 6.0 * h;
                a[(r, 4 * j + 6)] = -2.0;
                r += 1;
            }
        }
        a[(r, 2)] = 2.0;
        r += 1;
        let h = t[s] - t[s - 1];
        a[(r, 4 * (s - 1) + 2)] = 2.0;
        a[(r, 4 * (s - 1) + 3)] = 6.0 * h;
        let x = a.lu().solve(&b).unwrap();
        (0..s)
            .map(|j| [x[4 * j], x[4 * j + 1], x[4 * j + 2], x[4 * j + 3]])
            .collect()
    }

    fn brute_eval(t: &[f64], c: &[[f64; 4]], x: f64) -> f64 {
        let s = c.len();
        if x < t[0] {
            return c[0][0] + c[0][1] * (x - t[0]);
        }
        if x > t[s] {
            let h = t[s] - t[s - 1];
            let [a, b, cc, d] = c[s - 1];
            let (v, slope) = (
                a + b * h + cc * h * h + d * h * h * h,
                b + 2.0 * cc * h + 3.0 * d * h * h,
            );
            return v + slope * (x - t[s]);
        }
        let j = t.windows(2).position(|w| x <= w[1]).unwrap_or(s - 1);
        let u = x - t[j];
        let [a, b, cc, d] = c[j];
        a + u * (b + u * (cc + u * d))
    }

    #[test]
    fn the_spline_is_the_natural_cubic_spline_through_its_knot_values() {
        let seed = 13;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let knots = vec![0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0, 90.0];
        for base in [0.0, 15.0, 37.5, 90.0] {
            let c = KnotCurve::with_shape(knots.clone(), base, CurveShape::Spline).unwrap();
            let v: Vec<f64> = (0..c.n_free())
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            assert!(
                (c.eval(&v, base) - 1.0).abs() < 1e-12,
                "seed {seed}, base {base}"
            );
            let kv = c.knot_values(&v);
            let brute = brute_spline(&knots, &kv);
            for i in 0..400 {
                let x = -20.0 + 130.0 * i as f64 / 399.0;
                let (got, want) = (c.eval(&v, x), brute_eval(&knots, &brute, x));
                assert!(
                    (got - want).abs() < 1e-9,
                    "seed {seed}, base {base}, x {x}: {got} vs {want}"
                );
            }
            let m = c.second_derivatives(&v);
            for (j, mj) in m.iter().enumerate().take(knots.len() - 1) {
                assert!((mj - 2.0 * brute[j][2]).abs() < 1e-9, "seed {seed}");
            }
        }
        // collinear knot values: the spline is that line, beyond the ends too
        let c =
            KnotCurve::with_shape(vec![10.0, 12.5, 20.0, 35.0], 12.5, CurveShape::Spline).unwrap();
        let line = |x: f64| 1.0 + 0.03 * (x - 12.5);
        let v: Vec<f64> = [10.0, 20.0, 35.0].iter().map(|x| line(*x)).collect();
        for x in [0.0, 11.0, 17.0, 30.0, 50.0] {
            assert!((c.eval(&v, x) - line(x)).abs() < 1e-12);
        }
        // with two knots it is the line through them
        let c = KnotCurve::with_shape(vec![0.0, 90.0], 0.0, CurveShape::Spline).unwrap();
        assert!((c.eval(&[0.4], 45.0) - 0.7).abs() < 1e-12);
        assert!(c.curvature_rows().is_empty());
    }

    #[test]
    fn spline_roughness_is_the_integral_and_a_knot_without_data_follows_the_others() {
        let seed = 14;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let knots = vec![10.0, 12.5, 15.0, 20.0, 27.5, 35.0];
        let c = KnotCurve::with_shape(knots.clone(), 15.0, CurveShape::Spline).unwrap();
        let v: Vec<f64> = (0..c.n_free())
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let rough = |v: &[f64]| {
            c.curvature_rows()
                .iter()
                .map(|(c0, a)| (c0 + a.iter().zip(v).map(|(x, y)| x * y).sum::<f64>()).powi(2))
                .sum::<f64>()
        };
        // Σ D² = R² h̄ ∫F''² dx, F'' by central differences, Simpson on each segment
        let d2 = |x: f64| {
            let e = 1e-4;
            (c.eval(&v, x + e) - 2.0 * c.eval(&v, x) + c.eval(&v, x - e)) / (e * e)
        };
        // (F'' is continuous and linear between knots: Simpson is exact for F''²)
        let mut integral = 0.0;
        for w in knots.windows(2) {
            let f = |x: f64| d2(x).powi(2);
            integral += (w[1] - w[0]) / 6.0 * (f(w[0]) + 4.0 * f(0.5 * (w[0] + w[1])) + f(w[1]));
        }
        let (range, hbar) = (25.0, 5.0);
        let want = range * range * hbar * integral;
        assert!(
            (rough(&v) - want).abs() < 1e-4 * want,
            "seed {seed}: {} vs {want}",
            rough(&v)
        );
        // the knot at 20 (free index 2: the base 15 is eliminated) without data: the value
        // of least roughness is that of the spline through the other knots
        let j = 2;
        let mut v0 = v.clone();
        v0[j] = 0.0;
        let (mut num, mut den) = (0.0, 0.0);
        for (c0, a) in c.curvature_rows() {
            num += (c0 + a.iter().zip(&v0).map(|(x, y)| x * y).sum::<f64>()) * a[j];
            den += a[j] * a[j];
        }
        v0[j] = -num / den;
        let others =
            KnotCurve::with_shape(vec![10.0, 12.5, 15.0, 27.5, 35.0], 15.0, CurveShape::Spline)
                .unwrap();
        let vo = [v[0], v[1], v[3], v[4]];
        let (got, want) = (c.eval(&v0, 20.0), others.eval(&vo, 20.0));
        assert!((got - want).abs() < 1e-9, "seed {seed}: {got} vs {want}");
    }

    /// A PCHIP through `(t, y)` with its weights frozen there, `y` 1 at `base`; and the free
    /// values (every knot but the base's).
    fn pchip_through(t: &[f64], y: &[f64], base: f64) -> (KnotCurve, Vec<f64>) {
        let c = KnotCurve::with_shape(t.to_vec(), base, CurveShape::Pchip)
            .unwrap()
            .frozen_at(&[y.to_vec()]);
        let v = t
            .iter()
            .zip(y)
            .filter(|(x, _)| **x != base)
            .map(|(_, y)| *y)
            .collect();
        (c, v)
    }

    #[test]
    fn the_pchip_is_scipys_pchip_interpolator() {
        // expected values from scipy 1.17.1:
        // PchipInterpolator(t, y)(x) and .derivative()(t) (the end slopes)
        // knots, values, base, (x, PchipInterpolator(x)), the end slopes
        type Case<'a> = (&'a [f64], &'a [f64], f64, &'a [(f64, f64)], [f64; 2]);
        let cases: [Case; 3] = [
            (
                // a steep drop, a flat run, a peak, turns: every interior rule
                &[0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0, 90.0],
                &[1.0, 0.62, 0.60, 0.66, 0.9, 0.7, 0.7, 0.3, 0.35],
                0.0,
                &[
                    (1.0, 0.8967504033970276),
                    (3.0, 0.7085768152866242),
                    (5.0, 0.62),
                    (7.5, 0.6107484076433121),
                    (10.0, 0.6045541401273885),
                    (22.0, 0.6158542222222222),
                    (40.0, 0.8448888888888889),
                    (50.0, 0.8481481481481482),
                    (70.0, 0.7),
                    (80.0, 0.5),
                    (87.0, 0.30479999999999996),
                ],
                [-0.10066666666666667, 0.02666666666666666],
            ),
            (
                // the end slope limited to 3 secants where the secants change sign
                &[0.0, 1.0, 3.0, 4.0],
                &[0.0, 1.0, -10.0, -9.0],
                1.0,
                &[(0.25, 0.578125), (0.5, 0.875), (2.0, -4.5), (3.5, -9.875)],
                [3.0, 3.0],
            ),
            (
                // the end slope zeroed where the 3-point formula has the wrong sign
                &[0.0, 1.0, 2.0],
                &[0.0, 1.0, 5.0],
                1.0,
                &[
                    (0.3, 0.1152),
                    (0.5, 0.3),
                    (1.5, 2.5125),
                    (1.9, 4.456899999999999),
                ],
                [0.0, 5.5],
            ),
        ];
        for (t, y, base, want, ends) in cases {
            let (c, v) = pchip_through(t, y, base);
            for (x, want) in want {
                let got = c.eval(&v, *x);
                assert!((got - want).abs() < 1e-12, "{t:?} at {x}: {got} vs {want}");
            }
            // beyond the ends: the line of the end slope
            let k = t.len();
            let lo = c.eval(&v, t[0] - 2.0);
            let hi = c.eval(&v, t[k - 1] + 3.0);
            assert!((lo - (y[0] - 2.0 * ends[0])).abs() < 1e-12, "{t:?}: {lo}");
            assert!(
                (hi - (y[k - 1] + 3.0 * ends[1])).abs() < 1e-12,
                "{t:?}: {hi}"
            );
        }
    }

    #[test]
    fn the_pchip_of_monotone_values_is_monotone_without_overshoot() {
        let seed = 15;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for case in 0..200 {
            let k = rng.random_range(3..10);
            let mut t = vec![rng.random_range(-5.0..5.0)];
            let mut y = vec![rng.random_range(0.1..1.0)];
            let rising = rng.random_bool(0.5);
            for _ in 1..k {
                t.push(t[t.len() - 1] + rng.random_range(0.1..20.0));
                // steps of very different sizes, some flat
                let step = if rng.random_bool(0.2) {
                    0.0
                } else {
                    rng.random_range(0.0..1.0f64).powi(3) * 5.0
                };
                y.push(y[y.len() - 1] + if rising { step } else { -step });
            }
            let b = rng.random_range(0..k);
            let yb = y[b];
            let y: Vec<f64> = y.iter().map(|v| v / yb).collect();
            let (c, v) = pchip_through(&t, &y, t[b]);
            // (dividing by a negative base value turns falling data rising)
            let sign = if rising == (yb > 0.0) { 1.0 } else { -1.0 };
            for j in 0..k - 1 {
                let (lo, hi) = (y[j].min(y[j + 1]), y[j].max(y[j + 1]));
                let mut last = y[j];
                for i in 1..=50 {
                    let x = t[j] + (t[j + 1] - t[j]) * i as f64 / 50.0;
                    let f = c.eval(&v, x);
                    let tol = 1e-12 * (1.0 + hi.abs());
                    assert!(
                        f >= lo - tol && f <= hi + tol,
                        "seed {seed}, case {case}: {f} outside [{lo}, {hi}] at {x}"
                    );
                    assert!(
                        sign * (f - last) >= -tol,
                        "seed {seed}, case {case}: not monotone at {x}"
                    );
                    last = f;
                }
            }
        }
    }

    /// An independent Fritsch–Butland PCHIP at `x` in `[t_0, t_{K−1}]`, straight from the
    /// nonlinear slope formulas, each segment's cubic in powers of `x − t_j`.
    fn brute_pchip(t: &[f64], y: &[f64], x: f64) -> f64 {
        let k = t.len();
        let h: Vec<f64> = (0..k - 1).map(|j| t[j + 1] - t[j]).collect();
        let m: Vec<f64> = (0..k - 1).map(|j| (y[j + 1] - y[j]) / h[j]).collect();
        let end = |h0: f64, h1: f64, m0: f64, m1: f64| {
            let d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1);
            if d.signum() != m0.signum() || m0 == 0.0 {
                0.0
            } else if m0.signum() != m1.signum() && d.abs() > 3.0 * m0.abs() {
                3.0 * m0
            } else {
                d
            }
        };
        let mut d = vec![end(h[0], h[1], m[0], m[1])];
        for j in 1..k - 1 {
            d.push(if m[j - 1] * m[j] > 0.0 {
                let (w1, w2) = (2.0 * h[j] + h[j - 1], h[j] + 2.0 * h[j - 1]);
                (w1 + w2) / (w1 / m[j - 1] + w2 / m[j])
            } else {
                0.0
            });
        }
        d.push(end(h[k - 2], h[k - 3], m[k - 2], m[k - 3]));
        let j = t.windows(2).position(|w| x <= w[1]).unwrap_or(k - 2);
        let u = x - t[j];
        let c2 = (3.0 * m[j] - 2.0 * d[j] - d[j + 1]) / h[j];
        let c3 = (d[j] + d[j + 1] - 2.0 * m[j]) / (h[j] * h[j]);
        y[j] + u * (d[j] + u * (c2 + u * c3))
    }

    #[test]
    fn the_frozen_linearisation_is_the_pchip_at_its_values_and_linear_elsewhere() {
        let seed = 16;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let t = vec![0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0, 90.0];
        let c0 = KnotCurve::with_shape(t.clone(), 15.0, CurveShape::Pchip).unwrap();
        for case in 0..50 {
            let v: Vec<f64> = (0..c0.n_free())
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let kv = c0.knot_values(&v);
            let c = c0.frozen_at(std::slice::from_ref(&kv));
            let w: Vec<f64> = (0..c.n_free())
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let vw: Vec<f64> = v.iter().zip(&w).map(|(a, b)| a + b).collect();
            for i in 0..=180 {
                let x = 0.5 * i as f64;
                let (got, want) = (c.eval(&v, x), brute_pchip(&t, &kv, x));
                assert!(
                    (got - want).abs() < 1e-12,
                    "seed {seed}, case {case}, x {x}: {got} vs {want}"
                );
                // with the weights frozen, F is affine in the free values
                let mid: Vec<f64> = v.iter().zip(&w).map(|(a, b)| a + 0.5 * b).collect();
                let lin = 0.5 * (c.eval(&v, x) + c.eval(&vw, x));
                assert!((c.eval(&mid, x) - lin).abs() < 1e-12, "seed {seed}");
            }
            // the roughness rows: Σ D² = R² h̄ ∫F''², by 2-point Gauss–Legendre per segment
            // (exact: F'' is linear on each), F'' by central differences inside
            let d2 = |x: f64| {
                let e = 1e-4;
                (c.eval(&v, x + e) - 2.0 * c.eval(&v, x) + c.eval(&v, x - e)) / (e * e)
            };
            let g = 0.5 / 3f64.sqrt();
            let integral: f64 = t
                .windows(2)
                .map(|s| {
                    let (a, h) = (s[0], s[1] - s[0]);
                    0.5 * h * (d2(a + (0.5 - g) * h).powi(2) + d2(a + (0.5 + g) * h).powi(2))
                })
                .sum();
            let want = 90.0 * 90.0 * (90.0 / 8.0) * integral;
            let rough: f64 = c
                .curvature_rows()
                .iter()
                .map(|(c0, a)| (c0 + a.iter().zip(&v).map(|(x, y)| x * y).sum::<f64>()).powi(2))
                .sum();
            assert!(
                (rough - want).abs() < 1e-5 * want.max(1e-3),
                "seed {seed}, case {case}: {rough} vs {want}"
            );
        }
    }

    #[test]
    fn pchip_curves_read_and_write_and_old_curves_read_as_linear() {
        let (c, v) = pchip_through(&[0.0, 5.0, 15.0], &[1.0, 0.6, 0.55], 0.0);
        let text = serde_json::to_string(&c).unwrap();
        assert!(text.contains("\"shape\":\"pchip\""), "{text}");
        let back: KnotCurve = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.eval(&v, 3.0), c.eval(&v, 3.0));
        // a curve written before the spline and the PCHIP
        let old: KnotCurve = serde_json::from_str(r#"{"knots": [0, 5], "base": 0}"#).unwrap();
        assert_eq!(old.shape, CurveShape::Linear);
        assert!(old.frozen.is_empty());
        let spline = KnotCurve::with_shape(vec![0.0, 5.0, 9.0], 0.0, CurveShape::Spline).unwrap();
        assert!(!serde_json::to_string(&spline).unwrap().contains("frozen"));
    }

    #[test]
    fn knot_choice_keeps_the_ends() {
        let levels = [0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0, 90.0];
        assert_eq!(choose_knots(&levels, 2), vec![0.0, 90.0]);
        assert_eq!(choose_knots(&levels, 3), vec![0.0, 45.0, 90.0]);
        assert_eq!(choose_knots(&levels, 9), levels.to_vec());
        assert_eq!(choose_knots(&levels, 20), levels.to_vec());
        let k5 = choose_knots(&levels, 5);
        assert_eq!(k5, vec![0.0, 15.0, 45.0, 75.0, 90.0]);
    }

    #[test]
    fn bad_knots_are_refused() {
        assert!(KnotCurve::new(vec![1.0], 1.0).is_err());
        assert!(KnotCurve::new(vec![1.0, 1.0], 1.0).is_err());
        assert!(KnotCurve::new(vec![1.0, 2.0], 3.0).is_err());
        assert!(KnotCurve::new(vec![1.0, f64::NAN], 1.0).is_err());
    }
}
