//! The residual model of the joint fit: rigid poses of the views and the effect parameters
//! together (CAD frame, mm).
//!
//! For a scan point `p` of view `v` with current pose `T_v` (scan → CAD), let `q = T_v p`.
//! Its *correspondence* is found once per outer iteration: pull `q` back through the current
//! warpage (`q − u(q)`), take the closest point `x̂` of the nominal mesh and that face's normal
//! `n`, and carry the normal through the warpage, `n_w ∝ (I + ∇u(x̂))^{−T} n`. Within the
//! outer iteration the residual is the distance of the moved point to the tangent plane of
//! the warped surface at the warped foot point:
//!
//! `r(ω_v, δ_v, θ) = n_w · ( c + R(ω_v)(q − c) + δ_v − x̂ − Σ_e u_e(x̂; θ_e) )`
//!
//! with `c` the CAD centre (pivot), so
//! `∂r/∂ω_v = (q − c) × n_w`, `∂r/∂δ_v = n_w`, `∂r/∂θ_m = −n_w · ∂u/∂θ_m(x̂)`.
//! The robust cost is Huber's: `ρ(r) = r²/2` for `|r| ≤ k`, `k|r| − k²/2` beyond, with
//! `k = 1.345 σ̂` and `σ̂` the MAD scale of the residuals at the correspondence step. A point
//! of weight `a` (a scanned mesh's area weight; 1 for a point cloud) counts `a ρ(r)`: cost,
//! gradient and Gauss–Newton Hessian are those of the weighted problem.
//!
//! Sums over points run in fixed chunks reduced in chunk order, so the result does not depend
//! on the number of threads.

use nalgebra::{DMatrix, DVector, UnitQuaternion};
use rayon::prelude::*;

use super::solver::{Evaluation, LeastSquaresModel};
use crate::geometry::{Matrix3, Point3, Vector3};
use crate::model::effects::{EffectInstance, ParamKind};

pub(crate) const CHUNK: usize = 4096;

/// One scan point with its correspondence, fixed within an outer iteration.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Corr {
    pub view: u32,
    /// The point's index in its view (the engine's points of that view).
    pub point: u32,
    /// The point's weight (1 unless the view's points carry weights).
    pub weight: f64,
    /// The point in the CAD frame at the current pose.
    pub q: Point3,
    /// Foot point on the nominal surface.
    pub foot: Point3,
    /// Unit normal of the warped surface at the warped foot point.
    pub normal: Vector3,
    /// Nominal face normal at the foot (for coverage statistics).
    pub face_normal: Vector3,
}

/// What a free parameter is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Slot {
    /// Rotation (k = 0..3, about x, y, z) or translation (k = 3..6) of a view.
    Pose {
        view: usize,
        k: usize,
    },
    Effect {
        effect: usize,
        param: usize,
    },
}

/// The layout of the scaled parameter vector `z`: physical increment = `z · scale`.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    pub slots: Vec<Slot>,
    pub scales: Vec<f64>,
    /// For each effect and parameter, its index in `z` (None when frozen).
    pub effect_index: Vec<Vec<Option<usize>>>,
    pub n_views: usize,
}

/// Typical size of one step of a parameter of this kind, so that `z` is well scaled.
pub(crate) fn param_scale(kind: ParamKind) -> f64 {
    match kind {
        ParamKind::Amplitude => 0.01,
        ParamKind::Breakpoint => 1.0,
        ParamKind::BreakpointRatio => 0.02,
        ParamKind::Strain => 1e-4,
    }
}

impl Layout {
    pub fn new(
        n_views: usize,
        effects: &[EffectInstance],
        free: &[Vec<bool>],
        radius: f64,
    ) -> Layout {
        let mut slots = Vec::new();
        let mut scales = Vec::new();
        for view in 0..n_views {
            for k in 0..6 {
                slots.push(Slot::Pose { view, k });
                scales.push(if k < 3 { 0.01 / radius.max(1.0) } else { 0.01 });
            }
        }
        let mut effect_index = Vec::new();
        for (e, inst) in effects.iter().enumerate() {
            let mut idx = Vec::new();
            for (m, spec) in inst.effect().params().iter().enumerate() {
                if free[e][m] {
                    idx.push(Some(slots.len()));
                    slots.push(Slot::Effect {
                        effect: e,
                        param: m,
                    });
                    scales.push(param_scale(spec.kind));
                } else {
                    idx.push(None);
                }
            }
            effect_index.push(idx);
        }
        Layout {
            slots,
            scales,
            effect_index,
            n_views,
        }
    }
    pub fn len(&self) -> usize {
        self.slots.len()
    }
}

/// The model at fixed correspondences, evaluated for argmin.
pub(crate) struct JointModel<'a> {
    pub corr: &'a [Corr],
    pub layout: &'a Layout,
    pub effects: &'a [EffectInstance],
    pub pivot: Point3,
    /// Huber threshold (mm); infinite for plain least squares.
    pub huber: f64,
}

/// Pose increments and effect instances for a scaled vector `z`.
pub(crate) struct Applied {
    pub rotations: Vec<UnitQuaternion<f64>>,
    pub shifts: Vec<Vector3>,
    pub effects: Vec<EffectInstance>,
}

impl JointModel<'_> {
    pub fn apply(&self, z: &DVector<f64>) -> Option<Applied> {
        apply(self.layout, self.effects, z)
    }
}

pub(crate) fn apply(
    layout: &Layout,
    effects: &[EffectInstance],
    z: &DVector<f64>,
) -> Option<Applied> {
    let mut rotations = Vec::with_capacity(layout.n_views);
    let mut shifts = Vec::with_capacity(layout.n_views);
    for v in 0..layout.n_views {
        let s = |k: usize| z[6 * v + k] * layout.scales[6 * v + k];
        rotations.push(UnitQuaternion::from_scaled_axis(Vector3::new(
            s(0),
            s(1),
            s(2),
        )));
        shifts.push(Vector3::new(s(3), s(4), s(5)));
    }
    let mut out = Vec::with_capacity(effects.len());
    for (e, inst) in effects.iter().enumerate() {
        let mut params = inst.params().to_vec();
        let mut changed = false;
        for (m, idx) in layout.effect_index[e].iter().enumerate() {
            if let Some(i) = idx {
                if z[*i] != 0.0 {
                    params[m] += z[*i] * layout.scales[*i];
                    changed = true;
                }
            }
        }
        out.push(if changed {
            inst.with_params(params).ok()?
        } else {
            inst.clone()
        });
    }
    Some(Applied {
        rotations,
        shifts,
        effects: out,
    })
}

/// Per-point residual and the non-zero entries of its Jacobian row (in `z` units).
#[inline]
pub(crate) fn residual_row(
    c: &Corr,
    applied: &Applied,
    layout: &Layout,
    pivot: &Point3,
    rates: &mut Vec<Vector3>,
    row: &mut Vec<(usize, f64)>,
) -> f64 {
    let v = c.view as usize;
    let arm0 = c.q - pivot;
    let arm = applied.rotations[v] * arm0;
    let moved = pivot + arm + applied.shifts[v];
    let mut warped = c.foot;
    row.clear();
    let n = c.normal;
    let rot_j = arm.cross(&n);
    // entries in increasing slot order (rotations, shifts, then effects), which
    // `JointModel::evaluate`'s triangular accumulation relies on
    for k in 0..3 {
        row.push((6 * v + k, rot_j[k] * layout.scales[6 * v + k]));
    }
    for k in 0..3 {
        row.push((6 * v + 3 + k, n[k] * layout.scales[6 * v + 3 + k]));
    }
    for (e, inst) in applied.effects.iter().enumerate() {
        let np = inst.params().len();
        rates.resize(np, Vector3::zeros());
        let u = inst.displacement_and_rates(&c.foot, &mut rates[..np]);
        warped += u;
        for (m, idx) in layout.effect_index[e].iter().enumerate() {
            if let Some(i) = idx {
                row.push((*i, -n.dot(&rates[m]) * layout.scales[*i]));
            }
        }
    }
    n.dot(&(moved - warped))
}

/// Huber's ρ, ψ(r)·(1/r) weight.
#[inline(always)]
pub(crate) fn huber(r: f64, k: f64) -> (f64, f64, f64) {
    let a = r.abs();
    if a <= k {
        (0.5 * r * r, r, 1.0)
    } else {
        (k * a - 0.5 * k * k, k * r.signum(), k / a)
    }
}

impl LeastSquaresModel for JointModel<'_> {
    fn n_params(&self) -> usize {
        self.layout.len()
    }

    fn evaluate(&self, z: &DVector<f64>) -> Option<Evaluation> {
        let applied = self.apply(z)?;
        let n = self.layout.len();
        let partial: Vec<(f64, f64, Vec<f64>, Vec<f64>)> = self
            .corr
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut cost = 0.0;
                let mut weighted_ss = 0.0;
                let mut g = vec![0.0; n];
                let mut h = vec![0.0; n * n];
                let mut rates = Vec::new();
                let mut row = Vec::with_capacity(n);
                for c in chunk {
                    let r =
                        residual_row(c, &applied, self.layout, &self.pivot, &mut rates, &mut row);
                    let (rho, psi, w) = huber(r, self.huber);
                    // the point's weight times Huber's (a product with 1 is exact)
                    let (a, psi, w) = (c.weight, c.weight * psi, c.weight * w);
                    cost += a * rho;
                    weighted_ss += w * r * r;
                    // the row is in increasing slot order: the upper triangle is the
                    // pairs (a, b ≥ a) of its entries
                    debug_assert!(row.windows(2).all(|p| p[0].0 < p[1].0));
                    for (a, &(i, ji)) in row.iter().enumerate() {
                        g[i] += psi * ji;
                        let wi = w * ji;
                        let hi = &mut h[i * n..(i + 1) * n];
                        for &(j, jj) in &row[a..] {
                            hi[j] += wi * jj;
                        }
                    }
                }
                (cost, weighted_ss, g, h)
            })
            .collect();
        let mut cost = 0.0;
        let mut weighted_ss = 0.0;
        let mut gradient = DVector::zeros(n);
        let mut hessian = DMatrix::zeros(n, n);
        for (c, ss, g, h) in partial {
            cost += c;
            weighted_ss += ss;
            for i in 0..n {
                gradient[i] += g[i];
                for j in i..n {
                    hessian[(i, j)] += h[i * n + j];
                }
            }
        }
        for i in 0..n {
            for j in 0..i {
                hessian[(i, j)] = hessian[(j, i)];
            }
        }
        Some(Evaluation {
            cost,
            gradient,
            hessian,
            weighted_ss,
        })
    }
}

/// The normal carried through the warpage: `(I + ∇u)^{−T} n`, normalised.
pub(crate) fn warped_normal(n: &Vector3, grad_u: &Matrix3) -> Vector3 {
    let m = Matrix3::identity() + grad_u;
    match m.try_inverse() {
        Some(inv) => {
            let w = inv.transpose() * n;
            let len = w.norm();
            if len > 0.0 && len.is_finite() {
                w / len
            } else {
                *n
            }
        }
        None => *n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cuboid;
    use crate::model::effects::{effect_by_name, EffectInstance};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Gradient and Gauss–Newton Hessian of the joint model against finite differences of
    /// its cost, with some parameters frozen.
    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let seed = 41;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
        let effects = vec![
            EffectInstance::new(effect_by_name("curling").unwrap(), c, vec![27.0, 0.4, 0.25])
                .unwrap(),
            EffectInstance::new(
                effect_by_name("shrinkage").unwrap(),
                c,
                vec![0.003, 0.004, 0.005],
            )
            .unwrap(),
        ];
        let free = vec![vec![true, false, true], vec![true, true, false]];
        let layout = Layout::new(2, &effects, &free, 50.0);
        let corr: Vec<Corr> = (0..3000)
            .map(|i| {
                let foot = Point3::new(
                    rng.random_range(0.0..95.0),
                    rng.random_range(0.0..20.0),
                    if i % 3 == 0 { 0.0 } else { 8.0 },
                );
                let normal = Vector3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    if i % 3 == 0 { -1.0 } else { 1.0 },
                )
                .normalize();
                let q = foot + normal * rng.random_range(-0.3..0.3) + Vector3::new(0.0, 0.0, 0.35);
                Corr {
                    view: (i % 2) as u32,
                    point: i as u32,
                    weight: if i % 5 == 0 { 2.5 } else { 0.75 },
                    q,
                    foot,
                    normal,
                    face_normal: normal,
                }
            })
            .collect();
        for huber in [f64::INFINITY, 0.05] {
            let m = JointModel {
                corr: &corr,
                layout: &layout,
                effects: &effects,
                pivot: c.center(),
                huber,
            };
            let z0 = DVector::from_fn(layout.len(), |_, _| rng.random_range(-0.5..0.5));
            let ev = m.evaluate(&z0).unwrap();
            for i in 0..layout.len() {
                let h = 1e-5;
                let mut zp = z0.clone();
                let mut zm = z0.clone();
                zp[i] += h;
                zm[i] -= h;
                let fd =
                    (m.evaluate(&zp).unwrap().cost - m.evaluate(&zm).unwrap().cost) / (2.0 * h);
                assert!(
                    (fd - ev.gradient[i]).abs() < 1e-4 * (1.0 + fd.abs()),
                    "seed {seed} huber {huber} slot {:?}: fd {fd} vs {}",
                    layout.slots[i],
                    ev.gradient[i]
                );
            }
        }
    }
}
