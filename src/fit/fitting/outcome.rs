//! The outcome of the fit (CAD frame, mm): per view its registration and residual
//! statistics, per effect the fitted instance with standard errors and null reasons, the
//! correlation of the free parameters, and residual samples for plots.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::condition::{ConditionedView, LeftOut};
use super::engine::{CorrSet, Engine};
use super::model::{self, apply};
use super::observe::ViewStat;
pub use super::solver::Termination;
use super::spec::EffectSpec;
use super::FitError;
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::io::surface::MeshSampling;
use crate::model::effects::EffectInstance;

/// A fitted effect: the instance at the fitted values, and per parameter its standard error
/// and, where the scan cannot determine it, the reason.
#[derive(Clone, Debug)]
pub struct FittedEffect {
    pub instance: EffectInstance,
    pub std_error: Vec<Option<f64>>,
    pub null_reason: Vec<Option<String>>,
    /// The name of the region the effect acts on (regions file), if any.
    pub region_name: Option<String>,
    /// The body of that region, where the regions file names one.
    pub body: Option<usize>,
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
    /// How the part was cut out of a cluster it shared with what touched it, if it was.
    pub touching: Option<crate::scan::segment::TouchingRecord>,
    /// A scanned mesh's view: what its points were and how many measured vertices the fit's
    /// inliers hold (what the standard errors count).
    pub mesh: Option<MeshFit>,
}

/// A view that was a scanned mesh ([`crate::io::surface`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshFit {
    pub sampling: MeshSampling,
    /// Measured vertices among the inliers: those that are inlier points and those that
    /// inlier samples interpolate.
    pub measurements: usize,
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
    /// RMS of the deviations from the nominal surface after a plain robust ICP (the poses of
    /// a rigid refinement with the effects at zero), of the same points as `rms`: the final
    /// inliers, within the final gate and away from sharp edges. `rms_rigid / rms` is what
    /// fitting the warpage gained.
    pub rms_rigid: f64,
    pub rms: f64,
    /// Robust residual scale σ̂ (mm).
    pub sigma: f64,
    pub n_points: usize,
    pub n_inliers: usize,
    /// A subsample of residuals for plots.
    pub samples: Vec<ResidualSample>,
    /// Every point of the fit (or an even stride of them) with its deviation and residual,
    /// when [`super::FitOptions::cloud`] asked for it; else empty.
    pub cloud: Vec<super::cloud::CloudPoint>,
    /// The model check: lack of fit, and the `freeform` net when asked for.
    pub check: super::lack_of_fit::ModelCheck,
    /// The poses that explained the scan equally well and how the fit chose among them
    /// (None: no tie).
    pub tie: Option<super::tie::PoseTie>,
}

/// Share of a view's points (%) that must lie on the fitted surface for the fit to count.
pub const MIN_INLIER_PCT: f64 = 80.0;

/// Per view: [`ViewFit`] from the residual statistics at the final poses (and, for a scanned
/// mesh's view, its `measurements` among the inliers), and over all views the inliers, their
/// weight and their weighted sum of squares. A view with fewer than [`MIN_INLIER_PCT`] % of
/// its points on the fitted surface fails the fit.
pub(super) fn view_fits(
    eng: &Engine,
    views: &[ConditionedView],
    stats: &[ViewStat],
    measurements: &[usize],
) -> Result<(Vec<ViewFit>, usize, f64, f64), FitError> {
    let mut views_out = Vec::new();
    let (mut n_in_total, mut weight, mut sum_sq) = (0, 0.0, 0.0);
    for (v, view) in views.iter().enumerate() {
        let ViewStat {
            n: n_in,
            weight: w,
            sum_sq: ss,
            faces: cov_faces,
        } = stats[v];
        n_in_total += n_in;
        weight += w;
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
        let mesh = (view.weights.as_ref())
            .and_then(|w| w.mesh)
            .map(|sampling| MeshFit {
                sampling,
                measurements: measurements.get(v).copied().unwrap_or(n_in),
            });
        views_out.push(ViewFit {
            name: view.name.clone(),
            scan_to_cad: eng.poses[v],
            upside_down: up.z < 0.0,
            n_points: view.points.len(),
            n_inliers: n_in,
            rms: rms(ss, w),
            face_coverage: cov_faces,
            left_out: view.left_out.clone(),
            touching: view.touching.clone(),
            mesh,
        });
    }
    Ok((views_out, n_in_total, weight, sum_sq))
}

/// The fitted effects with their standard errors and null reasons.
pub(super) fn fitted_effects(
    effects: &[EffectInstance],
    specs: &[EffectSpec],
    std_errors: Vec<Vec<Option<f64>>>,
    reasons: Vec<Vec<Option<String>>>,
) -> Vec<FittedEffect> {
    effects
        .iter()
        .zip(specs)
        .zip(std_errors)
        .zip(reasons)
        .map(|(((inst, spec), std_error), null_reason)| FittedEffect {
            instance: inst.clone(),
            std_error,
            null_reason,
            region_name: spec.region.clone(),
            body: spec.body,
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
pub(super) fn rms(sum_sq: f64, weight: f64) -> f64 {
    if weight > 0.0 {
        (sum_sq / weight).sqrt()
    } else {
        f64::NAN
    }
}

/// RMS (mm) of the distances to the nominal surface of the points of `cs` moved from the
/// final poses to `rigid_poses`, the poses of a plain robust ICP: the same points as the
/// fitted RMS, so that the two compare. Chunks summed in order (any thread count, one
/// result).
pub(super) fn rms_rigid(eng: &Engine, rigid_poses: &[Isometry3], cs: &CorrSet) -> f64 {
    // final CAD frame → scan frame → CAD frame of the rigid registration
    let back: Vec<Isometry3> = rigid_poses
        .iter()
        .zip(&eng.poses)
        .map(|(rigid, fitted)| rigid * fitted.inverse())
        .collect();
    let sums: Vec<f64> = cs
        .corr
        .par_chunks(model::CHUNK)
        .map(|chunk| {
            chunk
                .iter()
                .map(|c| {
                    let q = back[c.view as usize] * c.q;
                    c.weight * (q - eng.target.closest(&q).point).norm_squared()
                })
                .sum()
        })
        .collect();
    rms(sums.iter().sum(), cs.corr.iter().map(|c| c.weight).sum())
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::Vector3;

    /// The rigid RMS is taken on the fit's own correspondences, moved to the rigid poses:
    /// with the rigid pose 0.1 mm higher than the fitted one, the top face's points lie
    /// 0.1 mm off and the long sides' stay on (brute force over the points).
    #[test]
    fn rms_rigid_on_the_same_points() {
        let c = bar();
        let pts = face_points(&c, &[2, 3, 5], 0.5, &[], 0.0, 7);
        let eng = engine(
            &c,
            vec![instance("shrinkage", &c, &[0.0; 3])],
            pts,
            Isometry3::identity(),
        );
        let cs = eng.correspondences(0.2);
        assert!(rms_rigid(&eng, &eng.poses, &cs) < 1e-12);
        let up = [Isometry3::translation(0.0, 0.0, 0.1)];
        let top = cs.corr.iter().filter(|k| k.face_normal.z > 0.5).count();
        let expected = (0.01 * top as f64 / cs.corr.len() as f64).sqrt();
        let got = rms_rigid(&eng, &up, &cs);
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
        assert!(rms(0.0, 0.0).is_nan());
        assert_eq!(rms(8.0, 2.0), 2.0);
    }

    /// A view with fewer than 80 % of its points on the part fails the fit, naming it; the
    /// others get their RMS, face coverage, pose and what was left out.
    #[test]
    fn view_fits_from_their_statistics() {
        let c = bar();
        let flipped = Isometry3::rotation(Vector3::new(std::f64::consts::PI, 0.0, 0.0));
        let mut eng = engine(&c, vec![], vec![], Isometry3::identity());
        eng.poses = vec![Isometry3::identity(), flipped];
        let view = |name: &str, n: usize| ConditionedView {
            name: name.into(),
            points: vec![Point3::origin(); n],
            weights: None,
            initial: None,
            left_out: vec![LeftOut {
                count: 3,
                reason: "test".into(),
            }],
            table_normal: None,
            touching: None,
        };
        let views = vec![view("a.ply", 100), view("b.ply", 100)];
        let stat = |n: usize, sum_sq: f64| ViewStat {
            n,
            weight: n as f64,
            sum_sq,
            faces: [0, 0, 0, 0, 0, n],
        };
        let (fits, n, w, ss) =
            view_fits(&eng, &views, &[stat(90, 0.036), stat(81, 0.81)], &[]).unwrap();
        assert_eq!((n, w, ss), (171, 171.0, 0.036 + 0.81));
        assert!(fits.iter().all(|f| f.mesh.is_none()));
        assert!((fits[0].rms - 0.02).abs() < 1e-12);
        assert!(!fits[0].upside_down && fits[1].upside_down);
        assert_eq!(fits[1].face_coverage[5], 81);
        assert_eq!(fits[1].left_out[0].count, 3);
        let e = view_fits(&eng, &views, &[stat(90, 0.036), stat(79, 0.1)], &[]).unwrap_err();
        assert!(e.to_string().contains("view b.ply: only 79 of 100"), "{e}");
    }
}
