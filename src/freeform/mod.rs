//! The `freeform` stage: a smooth general displacement fitted to what the paper's effects
//! leave (issue 13). CAD frame, mm.
//!
//! The net is the [`crate::effects::Freeform`] lattice on the part's cuboid (cubic,
//! control points about 15 mm apart). It is fitted *after* the effects and poses, to the
//! residual field of [`crate::lack_of_fit`], by penalised weighted least squares:
//!
//! `min_c Σ_i w_i (r_i − a_iᵀ c)² + λ cᵀ R c`,  `a_iᵀ c = n_i · Σ_j B_j(x̂_i) c_j`,
//!
//! with Huber weights `w_i` at `1.345 max(σ_f, s)` (σ_f the scanner noise of the point's face, s the
//! residual's robust scale: a residual that is mostly structure is not an outlier),
//! the smoothness penalty `R` of [`penalty`] and λ chosen by generalised cross-validation
//! ([`gcv`]). **It does not swallow the effects or the pose**: every direction the fit
//! already owns — each effect parameter's `n · ∂u/∂θ` and the 6 rigid directions of each
//! view — is excluded from the net: its predicted residual is constrained to be W-orthogonal
//! to all of them at the scanned points ([`normal_equations::constrain`], a null-space
//! solve), so refitting the effects with the net in place moves their parameters by nothing
//! (to first order). What the effects can describe stays theirs; the net takes only the rest.

pub mod gcv;
pub mod normal_equations;
pub mod penalty;

use nalgebra::DVector;

use crate::effects::{EffectInstance, Frame, Freeform, DEFAULT_MARGIN};
use crate::error::ModelError;
use crate::ffd::{DisplacementField, Ffd};
use crate::geometry::{Cuboid, Point3, Vector3};
use crate::lack_of_fit::noise::face_of;
use crate::lack_of_fit::Assessment;
pub use gcv::GcvError;
use normal_equations::{accumulate, constrain, Nuisance};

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
    let (z, k, b) = constrain(&ne);
    let ext = region.extent();
    let counts = net.counts();
    let h: [f64; 3] = std::array::from_fn(|i| ext[i] / (counts[i] as f64 - 1.0).max(1.0));
    let length = ext.iter().copied().fold(0.0, f64::max);
    let r = penalty::penalty(counts, h, length);
    let rz = z.transpose() * &r * &z;
    let rz = (&rz + rz.transpose()) * 0.5;
    let mut sol = gcv::solve(&k, &b, ne.rr, &rz, ne.n)?;
    sol.coefficients = &z * &sol.coefficients;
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
        serde_json::json!({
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
        })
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

/// The median of `|v|` (0 for no values).
fn median_abs(v: impl Iterator<Item = f64>) -> f64 {
    let mut a: Vec<f64> = v.map(f64::abs).filter(|x| x.is_finite()).collect();
    if a.is_empty() {
        return 0.0;
    }
    let k = a.len() / 2;
    *a.select_nth_unstable_by(k, f64::total_cmp).1
}
