//! Uncertainty (CAD frame, mm): `Cov = σ̂² (JᵀWJ)⁻¹` with `σ̂² = Σ wᵢ rᵢ² / (N − p)` over the
//! inliers (Huber weights `w`, `N` inliers, `p` free parameters) at the solution; from it the
//! standard errors of the free effect parameters and their correlation matrix.

use nalgebra::{DMatrix, DVector};

use super::engine::{CorrSet, Engine};
use super::model::{JointModel, Layout};
use super::solver;
use super::FitError;
use crate::effects::EffectInstance;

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
