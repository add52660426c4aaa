//! The design of one parameter's model: its structure (curves, size law, the layout of the
//! coefficient vector `θ`), the basis values of a setting, `μ(θ)` with its gradient — a row
//! of the design (Jacobian) matrix — and the prior rows; and the study data of one parameter
//! grouped by setting. The formulas are in the module doc of [`super`].

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::curve::{CurveShape, KnotCurve};
use crate::stats::median;

/// Prior standard deviation of a curve's curvature `D_j` (change of slope per range, or the
/// spline's roughness; see [`super::curve`]). Weak: a kink of 5 costs 0.03 in χ², but a knot
/// without data is interpolated from the others (linearly, or by the spline through them)
/// instead of being undetermined.
pub const CURVATURE_PRIOR_SD: f64 = 30.0;
/// Prior standard deviation of shape parameters (knot values about 1, size exponents about
/// 0): only a numerical safeguard.
pub const SHAPE_PRIOR_SD: f64 = 1000.0;
/// Largest number of knots tried per factor curve.
pub const MAX_KNOTS: usize = 12;
/// Largest degree in `ln(s/s₀)` of the size law.
pub const MAX_SIZE_DEGREE: usize = 2;
/// Relative error floor: errors are relative to `max(|value|, FLOOR · |A_m|)`, `A_m` the
/// material's value at the base setting, so that values near zero do not blow up.
pub const RELATIVE_FLOOR: f64 = 0.1;

/// The model structure: curves, size law and the layout of the coefficient vector `θ`:
/// `[A_m for each material] [binder knot values per group] [orientation knot values per
/// group] [size coefficients α_1…α_D per group]`, a group being one material when that
/// factor's shape is per material, else all materials together.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Structure {
    pub materials: Vec<String>,
    pub binder: Option<KnotCurve>,
    pub orientation: Option<KnotCurve>,
    /// The base scale `s₀` of the size law.
    pub size_base: f64,
    pub size_degree: usize,
    pub per_material_binder: bool,
    pub per_material_orientation: bool,
    pub per_material_size: bool,
}

/// Precomputed basis values of one setting.
#[derive(Clone, Debug)]
pub(crate) struct PointBasis {
    material: usize,
    b0: f64,
    b: Vec<f64>,
    o0: f64,
    o: Vec<f64>,
    /// `ln(s/s₀)`.
    ell: f64,
}

/// Where each block of `θ` starts, and its length per group.
#[derive(Clone, Copy, Debug)]
pub(super) struct Offsets {
    pub binder: usize,
    pub n_binder: usize,
    pub orientation: usize,
    pub n_orientation: usize,
    pub size: usize,
    pub total: usize,
}

impl Structure {
    pub(super) fn groups(&self, per_material: bool) -> usize {
        if per_material {
            self.materials.len()
        } else {
            1
        }
    }

    pub(super) fn offsets(&self) -> Offsets {
        let m = self.materials.len();
        let nb = self.binder.as_ref().map_or(0, KnotCurve::n_free);
        let no = self.orientation.as_ref().map_or(0, KnotCurve::n_free);
        let binder = m;
        let orientation = binder + nb * self.groups(self.per_material_binder);
        let size = orientation + no * self.groups(self.per_material_orientation);
        let total = size + self.size_degree * self.groups(self.per_material_size);
        Offsets {
            binder,
            n_binder: nb,
            orientation,
            n_orientation: no,
            size,
            total,
        }
    }

    /// Length of `θ`.
    pub fn n_params(&self) -> usize {
        self.offsets().total
    }

    /// The basis values of every setting of `data`, in order.
    pub(crate) fn points(&self, data: &ParamData) -> Vec<PointBasis> {
        data.settings
            .iter()
            .map(|s| self.basis(s.material, s.x))
            .collect()
    }

    pub(crate) fn basis(&self, material: usize, x: [f64; 3]) -> PointBasis {
        // a PCHIP curve has its slope weights frozen per group
        let curve_basis = |curve: &Option<KnotCurve>, per_material: bool, x: f64| match curve {
            Some(c) => {
                let c = c.for_group(if per_material { material } else { 0 });
                let mut phi = vec![0.0; c.n_free()];
                (c.basis(x, &mut phi), phi)
            }
            None => (1.0, vec![]),
        };
        let (b0, b) = curve_basis(&self.binder, self.per_material_binder, x[0]);
        let (o0, o) = curve_basis(&self.orientation, self.per_material_orientation, x[1]);
        PointBasis {
            material,
            b0,
            b,
            o0,
            o,
            ell: (x[2] / self.size_base).ln(),
        }
    }

    /// `μ(θ)` at a point; with `grad`, also `∂μ/∂θ` (zeroed first).
    pub(crate) fn eval(&self, theta: &[f64], pb: &PointBasis, grad: Option<&mut [f64]>) -> f64 {
        let off = self.offsets();
        let m = pb.material;
        let gb = if self.per_material_binder { m } else { 0 };
        let go = if self.per_material_orientation { m } else { 0 };
        let gs = if self.per_material_size { m } else { 0 };
        let ob = off.binder + gb * off.n_binder;
        let oo = off.orientation + go * off.n_orientation;
        let os = off.size + gs * self.size_degree;
        let a = theta[m];
        let fb = pb.b0
            + pb.b
                .iter()
                .zip(&theta[ob..ob + off.n_binder])
                .map(|(p, v)| p * v)
                .sum::<f64>();
        let fo = pb.o0
            + pb.o
                .iter()
                .zip(&theta[oo..oo + off.n_orientation])
                .map(|(p, v)| p * v)
                .sum::<f64>();
        let mut log_fs = 0.0;
        let mut pow = 1.0;
        for d in 0..self.size_degree {
            pow *= pb.ell;
            log_fs += theta[os + d] * pow;
        }
        let fs = log_fs.exp();
        let mu = a * fb * fo * fs;
        if let Some(g) = grad {
            g.iter_mut().for_each(|x| *x = 0.0);
            g[m] = fb * fo * fs;
            for (k, p) in pb.b.iter().enumerate() {
                g[ob + k] = a * fo * fs * p;
            }
            for (k, p) in pb.o.iter().enumerate() {
                g[oo + k] = a * fb * fs * p;
            }
            let mut pow = 1.0;
            for d in 0..self.size_degree {
                pow *= pb.ell;
                g[os + d] = mu * pow;
            }
        }
        mu
    }

    /// The prior as affine residual rows `c + P θ` (dense `P`).
    pub(super) fn prior(&self) -> (DVector<f64>, DMatrix<f64>) {
        let off = self.offsets();
        let p = off.total;
        let mut rows: Vec<(f64, Vec<(usize, f64)>)> = Vec::new();
        let mut curve_rows = |curve: &Option<KnotCurve>, start: usize, n: usize, groups: usize| {
            if let Some(c) = curve {
                for g in 0..groups {
                    let curv = c.for_group(g).curvature_rows();
                    let o = start + g * n;
                    for (c0, a) in &curv {
                        rows.push((
                            c0 / CURVATURE_PRIOR_SD,
                            a.iter()
                                .enumerate()
                                .map(|(i, v)| (o + i, v / CURVATURE_PRIOR_SD))
                                .collect(),
                        ));
                    }
                    for i in 0..n {
                        rows.push((-1.0 / SHAPE_PRIOR_SD, vec![(o + i, 1.0 / SHAPE_PRIOR_SD)]));
                    }
                }
            }
        };
        curve_rows(
            &self.binder,
            off.binder,
            off.n_binder,
            self.groups(self.per_material_binder),
        );
        curve_rows(
            &self.orientation,
            off.orientation,
            off.n_orientation,
            self.groups(self.per_material_orientation),
        );
        for i in off.size..off.total {
            rows.push((0.0, vec![(i, 1.0 / SHAPE_PRIOR_SD)]));
        }
        let mut c = DVector::zeros(rows.len());
        let mut pm = DMatrix::zeros(rows.len(), p);
        for (r, (c0, entries)) in rows.iter().enumerate() {
            c[r] = *c0;
            for (i, v) in entries {
                pm[(r, *i)] += v;
            }
        }
        (c, pm)
    }

    /// Whether a curve is a PCHIP (whose slope weights are frozen from fitted values).
    pub(super) fn has_pchip(&self) -> bool {
        [&self.binder, &self.orientation]
            .into_iter()
            .flatten()
            .any(|c| c.shape == CurveShape::Pchip)
    }

    /// This structure with every PCHIP curve turned piecewise linear (the start of
    /// [`Structure::frozen_at`]'s iteration).
    pub(super) fn linearised(&self) -> Structure {
        let lin = |c: &Option<KnotCurve>| {
            c.as_ref().map(|c| match c.shape {
                CurveShape::Pchip => KnotCurve {
                    shape: CurveShape::Linear,
                    frozen: Vec::new(),
                    ..c.clone()
                },
                _ => c.clone(),
            })
        };
        Structure {
            binder: lin(&self.binder),
            orientation: lin(&self.orientation),
            ..self.clone()
        }
    }

    /// This structure with the slope weights of every PCHIP curve frozen at the knot values
    /// of `theta` (a fit of a structure with the same layout), per group; and the largest
    /// change of a weight.
    pub(super) fn frozen_at(&self, theta: &[f64]) -> (Structure, f64) {
        let off = self.offsets();
        let mut change: f64 = 0.0;
        let mut freeze = |c: &Option<KnotCurve>, start: usize, n: usize, groups: usize| {
            c.as_ref().map(|c| {
                if c.shape != CurveShape::Pchip {
                    return c.clone();
                }
                let values: Vec<Vec<f64>> = (0..groups)
                    .map(|g| {
                        c.for_group(g)
                            .knot_values(&theta[start + g * n..start + (g + 1) * n])
                    })
                    .collect();
                let new = c.frozen_at(&values);
                if new.frozen.len() != c.frozen.len() {
                    change = f64::INFINITY;
                }
                for (a, b) in new.frozen.iter().flatten().zip(c.frozen.iter().flatten()) {
                    change = change.max((a[0] - b[0]).abs()).max((a[1] - b[1]).abs());
                }
                new
            })
        };
        let binder = freeze(
            &self.binder,
            off.binder,
            off.n_binder,
            self.groups(self.per_material_binder),
        );
        let orientation = freeze(
            &self.orientation,
            off.orientation,
            off.n_orientation,
            self.groups(self.per_material_orientation),
        );
        let st = Structure {
            binder,
            orientation,
            ..self.clone()
        };
        (st, change)
    }

    /// A starting point: amplitudes from the data, flat curves, no size dependence.
    pub(super) fn initial_theta(&self, data: &ParamData) -> Vec<f64> {
        let off = self.offsets();
        let mut theta = vec![0.0; off.total];
        for (m, t) in theta.iter_mut().enumerate().take(self.materials.len()) {
            let vals: Vec<f64> = data
                .settings
                .iter()
                .filter(|s| s.material == m)
                .map(|s| s.mean())
                .collect();
            // the median of the material's settings is robust to the odd extreme level
            *t = median(&vals).unwrap_or(1.0);
            if *t == 0.0 {
                *t = 1e-9;
            }
        }
        for (i, t) in theta.iter_mut().enumerate() {
            if i >= off.binder && i < off.size {
                *t = 1.0;
            }
        }
        theta
    }
}

/// The replicates of one setting of one parameter.
#[derive(Clone, Debug)]
pub(crate) struct SettingData {
    pub material: usize,
    pub x: [f64; 3],
    pub values: Vec<f64>,
    pub std_errors: Vec<f64>,
}

impl SettingData {
    pub(super) fn mean(&self) -> f64 {
        self.values.iter().sum::<f64>() / self.values.len() as f64
    }
}

/// The study rows of one (effect, parameter), grouped by setting.
#[derive(Clone, Debug)]
pub(crate) struct ParamData {
    pub effect: String,
    pub param: String,
    pub materials: Vec<String>,
    pub settings: Vec<SettingData>,
}

impl ParamData {
    pub fn n_rows(&self) -> usize {
        self.settings.iter().map(|s| s.values.len()).sum()
    }

    pub(super) fn levels(&self, f: usize) -> Vec<f64> {
        let mut v: Vec<f64> = self.settings.iter().map(|s| s.x[f]).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    }

    /// Settings per material.
    pub(super) fn material_counts(&self) -> Vec<usize> {
        let mut c = vec![0; self.materials.len()];
        for s in &self.settings {
            c[s.material] += 1;
        }
        c
    }
}

/// The base used for one parameter: the global base, or the nearest studied level when the
/// parameter's data do not reach it.
pub(super) fn param_base(levels: &[Vec<f64>; 3], base: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|f| {
        let l = &levels[f];
        if l.is_empty() {
            return base[f];
        }
        if base[f] >= l[0] && base[f] <= l[l.len() - 1] {
            base[f]
        } else {
            *l.iter()
                .min_by(|a, b| (*a - base[f]).abs().total_cmp(&(*b - base[f]).abs()))
                .unwrap_or(&base[f])
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn structure(per_material: bool, degree: usize) -> Structure {
        Structure {
            materials: vec!["A".into(), "B".into()],
            binder: Some(KnotCurve::new(vec![10.0, 15.0, 20.0, 35.0], 15.0).unwrap()),
            // the spline's basis is dense: the gradient must hold for it too
            orientation: Some(
                KnotCurve::with_shape(
                    vec![0.0, 5.0, 45.0, 90.0],
                    0.0,
                    if per_material {
                        CurveShape::Spline
                    } else {
                        CurveShape::Linear
                    },
                )
                .unwrap(),
            ),
            size_base: 1.0,
            size_degree: degree,
            per_material_binder: per_material,
            per_material_orientation: false,
            per_material_size: per_material,
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let seed = 31;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (per, deg) in [(false, 1), (true, 2), (true, 0)] {
            let st = structure(per, deg);
            let p = st.n_params();
            for _ in 0..20 {
                let theta: Vec<f64> = (0..p).map(|_| rng.random_range(-1.5..1.5)).collect();
                let x = [
                    rng.random_range(8.0..37.0),
                    rng.random_range(0.0..90.0),
                    rng.random_range(0.5..4.0),
                ];
                let pb = st.basis(rng.random_range(0..2), x);
                let mut g = vec![0.0; p];
                st.eval(&theta, &pb, Some(&mut g));
                for k in 0..p {
                    let h = 1e-6;
                    let mut tp = theta.clone();
                    tp[k] += h;
                    let mut tm = theta.clone();
                    tm[k] -= h;
                    let fd = (st.eval(&tp, &pb, None) - st.eval(&tm, &pb, None)) / (2.0 * h);
                    assert!(
                        (fd - g[k]).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "seed {seed}, θ_{k}: analytic {} vs difference {fd}",
                        g[k]
                    );
                }
            }
        }
    }
}
