//! Uncertainty (CAD frame, mm): `Cov = σ̂² (JᵀWJ)⁻¹` with `σ̂² = Σ wᵢ rᵢ² / (N − p)` over the
//! inliers (Huber weights `w`, `N` inliers, `p` free parameters) at the solution; from it the
//! standard errors of the free effect parameters and their correlation matrix.

use nalgebra::{DMatrix, DVector};

use super::engine::{CorrSet, Engine};
use super::model::{JointModel, Layout};
use super::solver;
use super::FitError;
use crate::model::effects::EffectInstance;

/// `σ̂² (JᵀWJ)⁻¹` in scaled units at the current state, and `JᵀWJ` itself.
pub(super) fn covariance(
    eng: &Engine,
    cs: &CorrSet,
    layout: &Layout,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FitError> {
    let m = JointModel {
        corr: &cs.corr,
        layout,
        effects: &eng.effects,
        pivot: eng.pivot,
        huber: eng.huber_k * cs.sigma,
    };
    let ev = solver::LeastSquaresModel::evaluate(&m, &DVector::zeros(layout.len()))
        .ok_or_else(|| FitError::Solver("the solution is outside the valid ranges".into()))?;
    // weighted residual variance
    let (sw, n) = (ev.weighted_ss, cs.corr.len());
    let p = layout.len();
    let s2 = sw / (n.saturating_sub(p)).max(1) as f64;
    let mut a = ev.hessian.clone();
    let tr = a.trace().abs().max(1e-300) / p as f64;
    for i in 0..p {
        a[(i, i)] += 1e-13 * tr;
    }
    let inv = a
        .clone()
        .cholesky()
        .map(|c| c.inverse())
        .or_else(|| a.try_inverse())
        .ok_or_else(|| FitError::Solver("the normal matrix is singular".into()))?;
    Ok((inv * s2, ev.hessian))
}

/// Standard errors (physical units, `None` for frozen parameters) and the correlation of the
/// free effect parameters.
#[derive(Clone, Debug)]
pub(super) struct Uncertainty {
    /// Per effect and parameter.
    pub(super) std_errors: Vec<Vec<Option<f64>>>,
    /// `effect.param` of the free parameters, in the order of `correlation`.
    pub(super) param_names: Vec<String>,
    pub(super) correlation: DMatrix<f64>,
}

/// [`Uncertainty`] of `effects` from the covariance `cov` of the scaled parameters of
/// `layout`.
pub(super) fn uncertainty(
    effects: &[EffectInstance],
    layout: &Layout,
    cov: &DMatrix<f64>,
) -> Uncertainty {
    let mut param_names = Vec::new();
    let mut idx = Vec::new();
    let mut std_errors = Vec::new();
    for (e, inst) in effects.iter().enumerate() {
        let mut se = Vec::new();
        for (m, spec) in inst.effect().params().iter().enumerate() {
            match layout.effect_index[e][m] {
                Some(i) => {
                    se.push(Some(cov[(i, i)].sqrt() * layout.scales[i]));
                    param_names.push(format!("{}.{}", inst.effect().name(), spec.name));
                    idx.push(i);
                }
                None => se.push(None),
            }
        }
        std_errors.push(se);
    }
    let k = idx.len();
    let correlation = DMatrix::from_fn(k, k, |a, b| {
        let (i, j) = (idx[a], idx[b]);
        cov[(i, j)] / (cov[(i, i)] * cov[(j, j)]).sqrt()
    });
    Uncertainty {
        std_errors,
        param_names,
        correlation,
    }
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::Isometry3;

    /// Standard errors and correlation from a given covariance, against the definitions:
    /// frozen parameters have none, the rest `√Cov_ii · scale`, correlation `Cov_ij / √(…)`.
    #[test]
    fn standard_errors_and_correlation_from_the_covariance() {
        let c = bar();
        let effects = vec![
            instance("curling", &c, &[25.0, 0.4, 0.25]),
            instance("shrinkage", &c, &[0.003, 0.004, 0.005]),
        ];
        let free = vec![vec![true, false, true], vec![false, true, false]];
        let layout = Layout::new(1, &effects, &free, 50.0);
        let n = layout.len();
        assert_eq!(n, 9);
        let a = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
        let cov = &a * a.transpose() + DMatrix::identity(n, n);
        let u = uncertainty(&effects, &layout, &cov);
        assert_eq!(
            u.param_names,
            vec!["curling.d", "curling.h2", "shrinkage.sy"]
        );
        assert_eq!(u.std_errors[0][1], None);
        assert_eq!(u.std_errors[1][0], None);
        let se_d = u.std_errors[0][0].unwrap();
        assert!((se_d - cov[(6, 6)].sqrt() * layout.scales[6]).abs() < 1e-15);
        let se_sy = u.std_errors[1][1].unwrap();
        assert!((se_sy - cov[(8, 8)].sqrt() * 1e-4).abs() < 1e-15);
        assert_eq!(u.correlation.nrows(), 3);
        for i in 0..3 {
            assert!((u.correlation[(i, i)] - 1.0).abs() < 1e-12);
        }
        let r = cov[(6, 8)] / (cov[(6, 6)] * cov[(8, 8)]).sqrt();
        assert!((u.correlation[(0, 2)] - r).abs() < 1e-12);
        assert_eq!(u.correlation[(0, 2)], u.correlation[(2, 0)]);
    }

    /// The reported standard error of a height against the scatter of its estimates over
    /// noisy scans with different seeds (Monte Carlo).
    #[test]
    fn standard_error_matches_the_scatter_over_seeds() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let noise = 0.02;
        let mut est = Vec::new();
        let mut se = Vec::new();
        for seed in 0..12 {
            let pts = face_points(
                &c,
                &[0, 1, 2, 3, 4, 5],
                1.0,
                &[instance("curling", &c, &truth)],
                noise,
                100 + seed,
            );
            let mut eng = engine(
                &c,
                vec![instance("curling", &c, &truth)],
                pts,
                Isometry3::identity(),
            );
            eng.run(6, 1e-6).unwrap();
            let cs = eng.correspondences(0.2);
            let layout = eng.layout();
            let (cov, _) = covariance(&eng, &cs, &layout).unwrap();
            let u = uncertainty(&eng.effects, &layout, &cov);
            est.push(eng.effects[0].params()[2]);
            se.push(u.std_errors[0][2].unwrap());
        }
        let n = est.len() as f64;
        let mean = est.iter().sum::<f64>() / n;
        let scatter = (est.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = se.iter().sum::<f64>() / n;
        let ratio = scatter / reported;
        assert!(
            (0.55..1.6).contains(&ratio),
            "scatter {scatter:.3e} vs reported {reported:.3e} (ratio {ratio:.2})"
        );
        assert!((mean - truth[2]).abs() < 4.0 * reported, "{mean}");
    }
}
