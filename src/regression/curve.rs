//! Response curves of one process factor: piecewise-linear through knots, normalised to 1 at
//! the base level.
//!
//! With knots `t_0 < … < t_{K−1}` and hat functions `H_k` (linear between neighbouring knots,
//! continued linearly beyond the end knots), a curve is `F(x) = Σ_k V_k H_k(x)`, `V_k` the
//! value at knot `k`. The normalisation `F(x₀) = 1` at the base level `x₀` is imposed by
//! eliminating the knot `e` that carries the largest weight at `x₀`:
//! `V_e = (1 − Σ_{k≠e} V_k H_k(x₀)) / H_e(x₀)`. The curve is then affine in the `K − 1`
//! free knot values `v`: `F(x) = φ₀(x) + Σ_j v_j φ_j(x)` with `φ₀ = H_e / H_e(x₀)` and
//! `φ_k = H_k − H_k(x₀) φ₀`. Knot values may be of any sign, so a curve can cross zero.
//!
//! The curvature of a curve is `D_j = R · (slope_{j} − slope_{j−1})` at each interior knot,
//! `R = t_{K−1} − t_0` (dimensionless: change of slope per range); it is affine in `v` too and
//! feeds the weak curvature prior of [`super::model`].

use serde::{Deserialize, Serialize};

/// A piecewise-linear curve `F` with `F(base) = 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KnotCurve {
    /// Knot positions, strictly increasing (at least two).
    pub knots: Vec<f64>,
    /// The base level where `F = 1`.
    pub base: f64,
}

/// The hat weights at `x`: segment `j` and the weights of knots `j` and `j + 1`.
#[derive(Clone, Copy, Debug)]
struct Hat {
    j: usize,
    w_lo: f64,
    w_hi: f64,
}

impl KnotCurve {
    /// A curve through `knots` (strictly increasing, finite, at least two) normalised at
    /// `base`. `base` must lie within the knots.
    pub fn new(knots: Vec<f64>, base: f64) -> Result<Self, String> {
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
        Ok(KnotCurve { knots, base })
    }

    /// Number of knots `K`.
    pub fn n_knots(&self) -> usize {
        self.knots.len()
    }

    /// Number of free knot values `K − 1`.
    pub fn n_free(&self) -> usize {
        self.knots.len() - 1
    }

    fn hat(&self, x: f64) -> Hat {
        let k = self.knots.len();
        // segment j with t_j ≤ x < t_{j+1}, clamped to the end segments (linear continuation)
        let j = match self.knots.partition_point(|t| *t <= x) {
            0 => 0,
            n => (n - 1).min(k - 2),
        };
        let (t0, t1) = (self.knots[j], self.knots[j + 1]);
        let u = (x - t0) / (t1 - t0);
        Hat {
            j,
            w_lo: 1.0 - u,
            w_hi: u,
        }
    }

    /// The eliminated knot `e` and the base's hat weights.
    fn eliminated(&self) -> (usize, Hat) {
        let h = self.hat(self.base);
        let e = if h.w_lo >= h.w_hi { h.j } else { h.j + 1 };
        (e, h)
    }

    /// Free index of knot `k` (`k ≠ e`).
    fn free_index(k: usize, e: usize) -> usize {
        if k < e {
            k
        } else {
            k - 1
        }
    }

    /// `H_k(x)` from a hat.
    fn hat_weight(h: &Hat, k: usize) -> f64 {
        if k == h.j {
            h.w_lo
        } else if k == h.j + 1 {
            h.w_hi
        } else {
            0.0
        }
    }

    /// `φ₀(x)`, and `φ_j(x)` written to `phi` (length [`KnotCurve::n_free`]).
    pub fn basis(&self, x: f64, phi: &mut [f64]) -> f64 {
        let (e, h0) = self.eliminated();
        let he0 = Self::hat_weight(&h0, e);
        let h = self.hat(x);
        let phi0 = Self::hat_weight(&h, e) / he0;
        phi.iter_mut().for_each(|p| *p = 0.0);
        for k in [h.j, h.j + 1, h0.j, h0.j + 1] {
            if k == e {
                continue;
            }
            let i = Self::free_index(k, e);
            phi[i] = Self::hat_weight(&h, k) - Self::hat_weight(&h0, k) * phi0;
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
        let he0 = Self::hat_weight(&h0, e);
        let mut v0 = vec![0.0; k];
        let mut m = vec![vec![0.0; nf]; k];
        for (kk, row) in m.iter_mut().enumerate() {
            if kk == e {
                v0[kk] = 1.0 / he0;
                for other in [h0.j, h0.j + 1] {
                    if other != e {
                        row[Self::free_index(other, e)] = -Self::hat_weight(&h0, other) / he0;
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

    /// The curvatures `D_j` (module doc) at the `K − 2` interior knots as affine maps of the
    /// free values: rows `(c_j, a_j)` with `D_j = c_j + a_j · v`.
    pub fn curvature_rows(&self) -> Vec<(f64, Vec<f64>)> {
        let k = self.n_knots();
        let range = self.knots[k - 1] - self.knots[0];
        let (v0, m) = self.knot_value_map();
        let mut rows = Vec::new();
        for j in 1..k.saturating_sub(1) {
            let h_lo = self.knots[j] - self.knots[j - 1];
            let h_hi = self.knots[j + 1] - self.knots[j];
            // D = R (V_{j+1} − V_j)/h_hi − R (V_j − V_{j−1})/h_lo
            let coef = [
                (j - 1, range / h_lo),
                (j, -range / h_hi - range / h_lo),
                (j + 1, range / h_hi),
            ];
            let mut c = 0.0;
            let mut a = vec![0.0; self.n_free()];
            for (kk, w) in coef {
                c += w * v0[kk];
                for (ai, mi) in a.iter_mut().zip(&m[kk]) {
                    *ai += w * mi;
                }
            }
            rows.push((c, a));
        }
        rows
    }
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
