//! The outcome of the fit (CAD frame, mm): per view its registration and residual
//! statistics, per effect the fitted instance with standard errors and null reasons, the
//! correlation of the free parameters, and residual samples for plots.

use nalgebra::{DMatrix, DVector};

use super::condition::{ConditionedView, LeftOut};
use super::engine::{CorrSet, Engine};
use super::model::{self, apply};
use super::observe::ViewStat;
pub use super::solver::Termination;
use super::FitError;
use crate::effects::EffectInstance;
use crate::geometry::{Isometry3, Point3, Vector3};

/// A fitted effect: the instance at the fitted values, and per parameter its standard error
/// and, where the scan cannot determine it, the reason.
#[derive(Clone, Debug)]
pub struct FittedEffect {
    pub instance: EffectInstance,
    pub std_error: Vec<Option<f64>>,
    pub null_reason: Vec<Option<String>>,
}

/// Per-view registration and statistics.
#[derive(Clone, Debug)]
pub struct ViewFit {
    pub name: String,
    pub scan_to_cad: Isometry3,
    pub upside_down: bool,
    pub n_points: usize,
    pub n_inliers: usize,
    pub rms: f64,
    /// Inliers whose nominal face normal points along −X, +X, −Y, +Y, −Z, +Z.
    pub face_coverage: [usize; 6],
    /// Points of the view the fit left out before it began (input conditioning).
    pub left_out: Vec<LeftOut>,
}

/// A residual of one point, for plots (CAD frame, mm).
#[derive(Clone, Copy, Debug)]
pub struct ResidualSample {
    /// Foot point on the nominal surface.
    pub foot: Point3,
    pub face_normal: Vector3,
    /// Signed deviation from the nominal surface (rigid registration only).
    pub deviation: f64,
    /// Signed residual against the fitted, warped surface.
    pub residual: f64,
}

/// The outcome of [`fit`].
#[derive(Clone, Debug)]
pub struct Fit {
    pub views: Vec<ViewFit>,
    pub effects: Vec<FittedEffect>,
    /// Names (`effect.param`) of the free effect parameters, in the order of `correlation`.
    pub param_names: Vec<String>,
    pub correlation: DMatrix<f64>,
    pub termination: Termination,
    pub outer_iterations: usize,
    /// RMS of the inliers' deviations from the nominal surface after a plain robust ICP.
    pub rms_rigid: f64,
    pub rms: f64,
    /// Robust residual scale σ̂ (mm).
    pub sigma: f64,
    pub n_points: usize,
    pub n_inliers: usize,
    /// A subsample of residuals for plots.
    pub samples: Vec<ResidualSample>,
}

/// Share of a view's points (%) that must lie on the fitted surface for the fit to count.
pub const MIN_INLIER_PCT: f64 = 80.0;

/// Per view: [`ViewFit`] from the residual statistics at the final poses, and the inliers and
/// their sum of squares over all views. A view with fewer than [`MIN_INLIER_PCT`] % of its
/// points on the fitted surface fails the fit.
pub(super) fn view_fits(
    eng: &Engine,
    views: &[ConditionedView],
    stats: &[ViewStat],
) -> Result<(Vec<ViewFit>, usize, f64), FitError> {
    let mut views_out = Vec::new();
    let (mut n_in_total, mut sum_sq) = (0, 0.0);
    for (v, view) in views.iter().enumerate() {
        let ViewStat {
            n: n_in,
            sum_sq: ss,
            faces: cov_faces,
        } = stats[v];
        n_in_total += n_in;
        sum_sq += ss;
        let pct = 100.0 * n_in as f64 / view.points.len().max(1) as f64;
        // good fits keep 97–99.5 % of the points (outliers and sharp-edge points aside); a
        // part of a similar footprint but another shape keeps about half
        if pct < MIN_INLIER_PCT {
            return Err(FitError::PoorFit {
                view: view.name.clone(),
                inliers: n_in,
                points: view.points.len(),
                pct,
            });
        }
        let up = eng.poses[v].rotation * Vector3::z();
        views_out.push(ViewFit {
            name: view.name.clone(),
            scan_to_cad: eng.poses[v],
            upside_down: up.z < 0.0,
            n_points: view.points.len(),
            n_inliers: n_in,
            rms: if n_in > 0 {
                (ss / n_in as f64).sqrt()
            } else {
                f64::NAN
            },
            face_coverage: cov_faces,
            left_out: view.left_out.clone(),
        });
    }
    Ok((views_out, n_in_total, sum_sq))
}

/// The fitted effects with their standard errors and null reasons.
pub(super) fn fitted_effects(
    effects: &[EffectInstance],
    std_errors: Vec<Vec<Option<f64>>>,
    reasons: Vec<Vec<Option<String>>>,
) -> Vec<FittedEffect> {
    effects
        .iter()
        .zip(std_errors)
        .zip(reasons)
        .map(|((inst, std_error), null_reason)| FittedEffect {
            instance: inst.clone(),
            std_error,
            null_reason,
        })
        .collect()
}

/// Every `len / max`-th residual of `cs` at the current state, for plots.
pub(super) fn residual_samples(eng: &Engine, cs: &CorrSet, max: usize) -> Vec<ResidualSample> {
    let step = cs.corr.len().div_ceil(max.max(1)).max(1);
    let layout = eng.layout();
    let applied =
        apply(&layout, &eng.effects, &DVector::zeros(layout.len())).expect("zero step is feasible");
    cs.corr
        .iter()
        .step_by(step)
        .map(|c| {
            let mut rates = Vec::new();
            let mut row = Vec::new();
            let r = model::residual_row(c, &applied, &layout, &eng.pivot, &mut rates, &mut row);
            ResidualSample {
                foot: c.foot,
                face_normal: c.face_normal,
                deviation: c.face_normal.dot(&(c.q - c.foot)),
                residual: r,
            }
        })
        .collect()
}

/// `sqrt(sum_sq / n)`, NaN without points (mm).
pub(super) fn rms(sum_sq: f64, n: usize) -> f64 {
    if n > 0 {
        (sum_sq / n as f64).sqrt()
    } else {
        f64::NAN
    }
}
