//! The `freeform` stage: a smooth general displacement fitted to what the paper's effects
//! leave (issue 13). CAD frame, mm.
//!
//! The net is the [`crate::model::effects::Freeform`] lattice on the part's cuboid (cubic,
//! control points about 15 mm apart). It is fitted *after* the effects and poses, to the
//! residual field of [`crate::fit::lack_of_fit`], by penalised weighted least squares:
//!
//! `min_c Σ_i w_i (r_i − a_iᵀ c)² + λ cᵀ R c`,  `a_iᵀ c = n_i · Σ_j B_j(x̂_i) c_j`,
//!
//! with Huber weights `w_i` at `1.345 max(σ_f, s)` (σ_f the scanner noise of the point's face, s the
//! residual's robust scale: a residual that is mostly structure is not an outlier),
//! the smoothness penalty `R` of [`penalty`] and λ chosen by generalised cross-validation
//! ([`gcv`]). **It does not swallow the effects or the pose**: every direction the fit
//! already owns — each effect parameter's `n · ∂u/∂θ` and the 6 rigid directions of each
//! view — is in the fit as a linearised nuisance step, solved jointly with the net
//! ([`normal_equations::profile`]), so what the effects can still describe goes to them; and
//! the net's prediction is constrained to be orthogonal to the effect directions and the
//! part's 6 rigid directions over its nominal surface where the scan saw it, by area
//! ([`Surface::seen`], [`normal_equations::constrain`], a null-space solve), so the split between effects and net is a property of the field on the part,
//! not of where and how densely the views sampled it nor of the fit's robust weights. What
//! the effects can describe stays theirs; the net takes only the rest.

pub mod gcv;
pub mod normal_equations;
pub mod penalty;
pub mod trade;

use nalgebra::{DMatrix, DVector};

use crate::error::ModelError;
use crate::fit::lack_of_fit::noise::face_of;
use crate::fit::lack_of_fit::{Assessment, ResidualPoint};
use crate::geometry::ffd::{DisplacementField, Ffd};
use crate::geometry::mesh::TriMesh;
use crate::geometry::refine::{refined_within, RefineError};
use crate::geometry::{Cuboid, Point3, Vector3};
use crate::model::effects::{EffectInstance, Frame, Freeform, DEFAULT_MARGIN};
pub use gcv::GcvError;
use normal_equations::{accumulate, constrain, profile, Nuisance};

/// The fitted net and how it was chosen.
#[derive(Clone, Debug)]
pub struct FreeformFit {
    /// The `freeform` effect instance (its net).
    pub instance: EffectInstance,
    /// The smoothness weight chosen by GCV, its effective degrees of freedom and score.
    pub lambda: f64,
    pub edf: f64,
    pub gcv: f64,
    /// Residual points used.
    pub points: usize,
    /// Weighted RMS of the residual before and after the net, mm.
    pub rms_before: f64,
    pub rms_after: f64,
    /// Largest control-point displacement, mm.
    pub max_displacement: f64,
    /// With two or more views: the net's directions their separate poses mimic ([`trade`]).
    pub trade: Option<trade::Trade>,
}

/// Why the net could not be fitted.
#[derive(Debug, thiserror::Error)]
pub enum FreeformError {
    #[error(transparent)]
    Solve(#[from] GcvError),
    #[error("freeform: {0}")]
    Model(#[from] ModelError),
}

/// Fits the net on `region` to the residual of an assessment. `effects` are the fitted
/// parametric effects and `n_views` the views (their directions are projected out);
/// `pivot` is any point (the rotations' centre). `present`: a net already in the assessed
/// model, whose prediction `n · u(x̂)` is added back to the residual, so that the new net
/// replaces it (fitted to what the effects alone leave), while the weights come from the
/// residual of the whole model.
pub fn fit_freeform(
    a: &Assessment,
    region: &Cuboid,
    effects: &[EffectInstance],
    n_views: usize,
    pivot: Point3,
    present: Option<&EffectInstance>,
    surface: &Surface,
) -> Result<FreeformFit, FreeformError> {
    let lattice = EffectInstance::new(&Freeform, *region, vec![])?;
    let net = lattice.ffd();
    let values: Vec<f64> = a
        .points
        .iter()
        .map(|p| match present {
            Some(old) => p.residual + p.normal.dot(&old.displacement(&p.foot)),
            None => p.residual,
        })
        .collect();
    // Huber's k at the noise of the point's face, or at the residual's robust scale where
    // that is larger: a residual that is mostly structure is not an outlier
    let scale = 1.4826 * median_abs(a.points.iter().map(|p| p.residual)).max(1e-6);
    let weights: Vec<f64> = a
        .points
        .iter()
        .map(|p| {
            let k = 1.345 * a.noise.for_face(face_of(&p.face_normal)).max(scale);
            let r = p.residual.abs();
            if r <= k {
                1.0
            } else {
                k / r
            }
        })
        .collect();
    let parametric: Vec<EffectInstance> = effects.iter().filter(|e| !e.is_net()).cloned().collect();
    let nuisance = Nuisance {
        effects: &parametric,
        n_views,
        pivot,
    };
    let ne = accumulate(net, &a.points, &values, &weights, &nuisance);
    let (kp, bp, rrp) = profile(&ne);
    let seen = surface.seen(a.points.iter());
    let cons = surface.constraint(net, region, &parametric, pivot, &seen);
    let (z, k, b) = constrain(&cons, &kp, &bp);
    let ext = region.extent();
    let counts = net.counts();
    let h: [f64; 3] = std::array::from_fn(|i| ext[i] / (counts[i] as f64 - 1.0).max(1.0));
    let length = ext.iter().copied().fold(0.0, f64::max);
    let r = penalty::penalty(counts, h, length);
    let rz = z.transpose() * &r * &z;
    let rz = (&rz + rz.transpose()) * 0.5;
    // a net that moves its controls by more than NET_BOUND times what it is fitted to is
    // fitting noise in directions the points barely inform (seen: 18 mm on a saddle of
    // 0.12 mm): its λ is raised until it does not
    let bound = NET_BOUND
        * crate::stats::quantile(&values.iter().map(|v| v.abs()).collect::<Vec<_>>(), 0.999)
            .unwrap_or(0.0)
            .max(3.0 * a.noise.sigma);
    let largest = |y: &DVector<f64>| {
        let c = &z * y;
        (0..c.len() / 3)
            .map(|j| (c[3 * j].powi(2) + c[3 * j + 1].powi(2) + c[3 * j + 2].powi(2)).sqrt())
            .fold(0.0, f64::max)
    };
    let mut sol = gcv::solve(&k, &b, rrp, &rz, ne.n, |y| largest(y) <= bound)?;
    sol.coefficients = &z * &sol.coefficients;
    if tracing::enabled!(tracing::Level::DEBUG) {
        debug_split(&ne, &sol.coefficients, 6 * n_views);
    }
    let displacements: Vec<Vector3> = (0..net.control_point_count())
        .map(|j| {
            Vector3::new(
                sol.coefficients[3 * j],
                sol.coefficients[3 * j + 1],
                sol.coefficients[3 * j + 2],
            )
        })
        .collect();
    let max_displacement = displacements.iter().map(|d| d.norm()).fold(0.0, f64::max);
    let ffd = Ffd::new(*region, net.bases().clone(), displacements)?;
    let instance = EffectInstance::with_net(&Freeform, *region, Frame::Cad, DEFAULT_MARGIN, ffd)?;
    let trade = (n_views > 1).then(|| {
        trade::assess(&trade::Input {
            net,
            weights: &weights,
            ne: &ne,
            z: &z,
            nuisance: &nuisance,
            surface,
            seen: &seen,
            coefficients: &sol.coefficients,
        })
    });
    let w = ne.weight.max(1e-300);
    Ok(FreeformFit {
        instance,
        lambda: sol.lambda,
        edf: sol.edf,
        gcv: sol.gcv,
        points: ne.n,
        rms_before: (ne.rr / w).sqrt(),
        rms_after: (sol.rss.max(0.0) / w).sqrt(),
        max_displacement,
        trade,
    })
}

/// The coefficient vector of a net, in the order of the normal equations.
pub fn coefficients(net: &Ffd) -> DVector<f64> {
    DVector::from_iterator(
        3 * net.control_point_count(),
        net.displacements().iter().flat_map(|d| [d.x, d.y, d.z]),
    )
}

impl FreeformFit {
    /// The fit file's top-level `freeform`: the lattice and how its smoothness was chosen.
    pub fn record(&self) -> serde_json::Value {
        let net = self.instance.ffd();
        let b = net.bases();
        let mut rec = serde_json::json!({
            "method": "cubic B-spline net on the part's cuboid, fitted to the effects' residual with every effect parameter's and each view's 6 rigid directions projected out, in rounds with a refit of the effects on every point (the net in place) until no effect parameter moves by a tenth of its tolerance; smoothness penalty on second differences of the control displacements, weight by generalised cross-validation (GCV)",
            "criterion": "GCV",
            "orders": [b[0].order(), b[1].order(), b[2].order()],
            "counts": net.counts(),
            "spacing_mm": std::array::from_fn::<f64, 3, _>(|a| {
                let e = net.cuboid().extent()[a];
                e / (net.counts()[a] as f64 - 1.0).max(1.0)
            }),
            "lambda": self.lambda,
            "edf": self.edf,
            "gcv": self.gcv,
            "points": self.points,
            "rms_before_mm": self.rms_before,
            "rms_after_mm": self.rms_after,
            "max_displacement_mm": self.max_displacement,
        });
        if let Some(t) = &self.trade {
            rec["views_trade"] = t.record();
        }
        rec
    }

    /// The terminal summary's line.
    pub fn sentence(&self) -> String {
        format!(
            "freeform: net of {} control points (GCV: λ = {:.3e}, {:.0} effective dof), largest displacement {:.4} mm; residual {:.4} → {:.4} mm",
            self.instance.ffd().control_point_count(),
            self.lambda,
            self.edf,
            self.max_displacement,
            self.rms_before,
            self.rms_after
        )
    }
}

/// Diagnostics: the joint step of the effect parameters with the net `c` in place,
/// `δ = (GᵀWG)⁺(GᵀWr − Cᵀc)`; `skip`: the rigid columns.
fn debug_split(ne: &normal_equations::NormalEquations, c: &DVector<f64>, skip: usize) {
    let delta: Vec<f64> =
        ne.g.clone()
            .pseudo_inverse(1e-12 * ne.g.amax())
            .map(|p| p * (&ne.gr - ne.c.transpose() * c))
            .map(|v| v.iter().skip(skip).copied().collect())
            .unwrap_or_default();
    tracing::debug!(?delta, "joint step of the effects with the net in place");
}

/// Samples of the part's nominal surface (CAD frame): triangle centroids of the CAD
/// refined to edges of [`SURFACE_EDGE`] mm (every longer edge split at its midpoint, so a
/// sliver of a CAD export gives a strip of samples; the edge doubled until at most
/// [`SURFACE_MAX_SAMPLES`] samples, for a part too large for that), with their nominal
/// normals and areas. The metric in which the net is kept apart from the effects and the pose.
#[derive(Clone, Debug, Default)]
pub struct Surface {
    pub points: Vec<ResidualPoint>,
    pub areas: Vec<f64>,
}

/// Edge length of the surface samples, mm: a few per control-point spacing (10–20 mm).
pub const SURFACE_EDGE: f64 = 2.0;

/// Most surface samples (each ~0.1 kB): the edge is doubled until the samples fit.
pub const SURFACE_MAX_SAMPLES: usize = 2_000_000;

/// The net's controls may move by at most this times the 99.9th percentile of the
/// residual's size (or 3σ of the noise, if larger).
pub const NET_BOUND: f64 = 4.0;

/// A surface sample counts as seen with a scanned point's foot within about this, mm.
pub const SEEN_RADIUS: f64 = 2.0;

impl Surface {
    pub fn of(cad: &TriMesh) -> Result<Surface, RefineError> {
        let (fine, _) = refined_within(cad, SURFACE_EDGE, SURFACE_MAX_SAMPLES)?;
        let mut out = Surface::default();
        for t in 0..fine.triangles().len() {
            let [a, b, c] = fine.triangle(t);
            let x = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let n = fine.normal(t);
            out.points.push(ResidualPoint {
                view: 0,
                q: x,
                foot: x,
                face_normal: n,
                normal: n,
                deviation: 0.0,
                residual: 0.0,
            });
            out.areas.push(fine.area(t));
        }
        Ok(out)
    }

    /// Which samples the scan saw: those with a residual point's foot on the same face
    /// direction within about [`SEEN_RADIUS`] (cells of that size, the 27 around the
    /// sample's). Faces no view saw carry no data, so the net is not kept apart from the
    /// effects there (where it is free, that would trade it against them).
    pub fn seen<'a>(&self, points: impl Iterator<Item = &'a ResidualPoint>) -> Vec<bool> {
        let key = |x: &Point3, n: &Vector3| -> (usize, [i64; 3]) {
            (
                face_of(n),
                std::array::from_fn(|i| (x[i] / SEEN_RADIUS).floor() as i64),
            )
        };
        let cells: std::collections::HashSet<(usize, [i64; 3])> =
            points.map(|p| key(&p.foot, &p.face_normal)).collect();
        self.points
            .iter()
            .map(|s| {
                let (f, c) = key(&s.foot, &s.face_normal);
                (0..27).any(|m| {
                    let d = [m % 3 - 1, (m / 3) % 3 - 1, m / 9 - 1];
                    cells.contains(&(f, std::array::from_fn(|i| c[i] + d[i])))
                })
            })
            .collect()
    }

    /// `Aᵀ S G` over the `seen` samples within `region` (grown by the instance's margin),
    /// `S` their areas, `G` the effects' parameter rates and the 6 rigid directions of one
    /// rigid motion of the whole part. (Each view's own 6 over the samples it saw were
    /// tried: a view that sees little more than one face leaves some of its directions
    /// nearly empty there, and the constraint they make drove the net wild on the faces
    /// seen only at a graze, 0.9 mm on a side face of the S-bend of `tests/freeform.rs`.)
    fn constraint(
        &self,
        net: &Ffd,
        region: &Cuboid,
        effects: &[EffectInstance],
        pivot: Point3,
        seen: &[bool],
    ) -> DMatrix<f64> {
        let inside = region.grown(DEFAULT_MARGIN);
        let areas: Vec<f64> = self
            .points
            .iter()
            .zip(&self.areas)
            .zip(seen)
            .map(|((p, a), s)| {
                if *s && inside.contains(&p.foot) {
                    *a
                } else {
                    0.0
                }
            })
            .collect();
        let zeros = vec![0.0; areas.len()];
        let nuisance = Nuisance {
            effects,
            n_views: 1,
            pivot,
        };
        accumulate(net, &self.points, &zeros, &areas, &nuisance).c
    }
}

/// The median of `|v|` (0 for no values).
fn median_abs(v: impl Iterator<Item = f64>) -> f64 {
    let mut a: Vec<f64> = v.map(f64::abs).filter(|x| x.is_finite()).collect();
    if a.is_empty() {
        return 0.0;
    }
    let k = a.len() / 2;
    *a.select_nth_unstable_by(k, f64::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only the samples on the faces the points lie on, near them, are seen: points on the
    /// top face's half x < 40 see top samples with x < 40 (+ up to two cells), and no sample
    /// of a side face, however close to the top's edge.
    #[test]
    fn seen_samples_are_those_near_points_on_the_same_face() {
        let c = Cuboid {
            min: [0.0, 0.0, 0.0],
            max: [95.0, 20.0, 8.0],
        };
        let s = Surface::of(&TriMesh::cuboid(&c)).unwrap();
        let pts: Vec<ResidualPoint> = (0..400)
            .flat_map(|i| (0..100).map(move |j| (i, j)))
            .map(|(i, j)| {
                let x = Point3::new(0.05 + 0.1 * i as f64, 0.1 + 0.2 * j as f64, 8.0);
                ResidualPoint {
                    view: 0,
                    q: x,
                    foot: x,
                    face_normal: Vector3::z(),
                    normal: Vector3::z(),
                    deviation: 0.0,
                    residual: 0.0,
                }
            })
            .collect();
        let seen = s.seen(pts.iter());
        let mut n_seen = 0;
        for (p, v) in s.points.iter().zip(&seen) {
            let top = p.face_normal.z > 0.5;
            if *v {
                n_seen += 1;
                assert!(top && p.foot.x < 40.0 + 2.0 * SEEN_RADIUS, "{p:?}");
            } else {
                assert!(!top || p.foot.x > 40.0, "{p:?}");
            }
        }
        assert!(n_seen > 0);
    }

    /// The surface samples of a box integrate by area: the box's area, a zero flux of a
    /// constant field (closed surface), and `∫ (n·(0, 0, x − xc))² dA = 2 w L³/12` over the
    /// top and bottom (centroid quadrature of a quadratic on 2 mm triangles: within 10⁻³).
    #[test]
    fn surface_samples_integrate_over_the_part() {
        let c = Cuboid {
            min: [0.0, 0.0, 0.0],
            max: [95.0, 20.0, 8.0],
        };
        let s = Surface::of(&TriMesh::cuboid(&c)).unwrap();
        let area: f64 = s.areas.iter().sum();
        let want = 2.0 * (95.0 * 20.0 + 95.0 * 8.0 + 20.0 * 8.0);
        assert!((area - want).abs() < 1e-9 * want, "{area} vs {want}");
        let flux: Vector3 = s
            .points
            .iter()
            .zip(&s.areas)
            .map(|(p, a)| p.normal * *a)
            .sum();
        assert!(flux.norm() < 1e-9 * want, "{flux}");
        let m2: f64 = s
            .points
            .iter()
            .zip(&s.areas)
            .map(|(p, a)| a * (p.normal.z * (p.foot.x - 47.5)).powi(2))
            .sum();
        let want = 2.0 * 20.0 * 95.0_f64.powi(3) / 12.0;
        assert!((m2 - want).abs() < 1e-3 * want, "{m2} vs {want}");
    }
}
