//! The diagnostics of a parameter's fitted model: the leave-one-setting-out errors of the
//! chosen model (and the check of the settings where two or more factors differ from the
//! base), the fit of the rows (`R²`, residual RMS), the replicates' pure error and the
//! typical relative standard error of the study's fits.

use serde::{Deserialize, Serialize};

use super::design::{ParamData, PointBasis, Structure, RELATIVE_FLOOR};
use super::selection::loso_frozen;
use super::solver::{levenberg_marquardt, FullFit, Stop, Weighted};
use crate::stats::median;

/// Leave-one-setting-out prediction of a setting where two or more factors differ from the
/// base: a check of the multiplicative (no factor × factor interaction) assumption.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MixedCheck {
    pub material: String,
    pub binder_entry_pct: f64,
    pub orientation_deg: f64,
    pub scale: f64,
    pub mean: f64,
    #[serde(with = "super::undefined")]
    pub cv_prediction: f64,
    /// `(mean − prediction) / σ`, σ from the replicate weights.
    #[serde(with = "super::undefined")]
    pub standardized: f64,
}

/// Fit diagnostics.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Diagnostics {
    pub rows: usize,
    pub settings: usize,
    pub parameters: usize,
    /// `tr(H⁻¹ H_data)`: the parameters the data determine (the prior's share removed).
    pub effective_parameters: f64,
    /// `rows − effective_parameters`: the Student-t degrees of freedom.
    pub dof: f64,
    /// Extra relative scatter `κ` (print to print and lack of fit) beyond the fits' errors.
    pub kappa: f64,
    /// RMS of the row residuals `y − μ̂`, in the parameter's unit.
    pub residual_rms: f64,
    /// `1 − Σ w r² / Σ w (y − ȳ_w)²` with the final weights.
    #[serde(with = "super::undefined")]
    pub r2_weighted: f64,
    /// `1 − Σ r² / Σ (y − ȳ)²`.
    #[serde(with = "super::undefined")]
    pub r2: f64,
    /// Pooled relative standard deviation of the replicates (pure error), if any.
    pub replicate_sd_relative: Option<f64>,
    /// RMS and median of the leave-one-setting-out errors of the setting means, relative to
    /// `max(|mean|, 0.1 |A_m|)`.
    #[serde(with = "super::undefined")]
    pub cv_error_rms_relative: f64,
    #[serde(with = "super::undefined")]
    pub cv_error_median_relative: f64,
    pub cv_folds: usize,
    pub stop: Stop,
    pub iterations: usize,
}

/// The leave-one-setting-out check of the chosen model.
pub(super) struct CrossValidation {
    /// RMS and median of the errors of the setting means, relative to
    /// `max(|mean|, φ |A_m|)`.
    pub rms_relative: f64,
    pub median_relative: f64,
    /// The settings that could be left out (not the only one of their material).
    pub folds: usize,
    pub mixed: Vec<MixedCheck>,
}

/// Leave-one-setting-out predictions of the model `st` fitted as `fit`, with the weights
/// `wd` of the selection; `base` is the parameter's base setting.
pub(super) fn cross_validate(
    st: &Structure,
    data: &ParamData,
    pts: &[PointBasis],
    wd: &Weighted,
    fit: &FullFit,
    base: [f64; 3],
) -> CrossValidation {
    let prior = st.prior();
    let full_fixed = levenberg_marquardt(st, &prior, pts, wd, None, &fit.theta, 200);
    let preds = loso_frozen(st, data, wd, &full_fixed.theta);
    let amp = |m: usize| fit.theta[m].abs();
    let mut rel = Vec::new();
    let mut mixed = Vec::new();
    for (s, p) in preds.iter().enumerate() {
        let Some(p) = p else { continue };
        let sd = &data.settings[s];
        let mean = sd.mean();
        rel.push(
            (mean - p).abs()
                / mean
                    .abs()
                    .max(RELATIVE_FLOOR * amp(sd.material))
                    .max(1e-300),
        );
        let off_base = (0..3).filter(|f| sd.x[*f] != base[*f]).count();
        if off_base >= 2 {
            mixed.push(MixedCheck {
                material: data.materials[sd.material].clone(),
                binder_entry_pct: sd.x[0],
                orientation_deg: sd.x[1],
                scale: sd.x[2],
                mean: wd.ybar[s],
                cv_prediction: *p,
                standardized: (wd.ybar[s] - p) * wd.w[s].sqrt(),
            });
        }
    }
    CrossValidation {
        rms_relative: (rel.iter().map(|r| r * r).sum::<f64>() / rel.len().max(1) as f64).sqrt(),
        median_relative: median(&rel).unwrap_or(f64::NAN),
        folds: preds.iter().filter(|p| p.is_some()).count(),
        mixed,
    }
}

/// How well the fit explains the rows.
pub(super) struct RowFit {
    /// RMS of `y − μ̂` (the parameter's unit).
    pub residual_rms: f64,
    pub r2_weighted: f64,
    pub r2: f64,
}

/// `R²` (plain and with the final weights) and the residual RMS over the rows.
pub(super) fn row_fit(data: &ParamData, fit: &FullFit) -> RowFit {
    let n_rows = data.n_rows();
    let mut ss_res = 0.0;
    let mut wss_res = 0.0;
    let mut sum_y = 0.0;
    let mut sum_wy = 0.0;
    let mut sum_w = 0.0;
    for ((s, m), q2) in data.settings.iter().zip(&fit.mu).zip(&fit.scale2) {
        for (y, se) in s.values.iter().zip(&s.std_errors) {
            let w = 1.0 / (se * se + fit.kappa * fit.kappa * q2);
            ss_res += (y - m).powi(2);
            wss_res += w * (y - m).powi(2);
            sum_y += y;
            sum_wy += w * y;
            sum_w += w;
        }
    }
    let ybar = sum_y / n_rows as f64;
    let ybar_w = sum_wy / sum_w;
    let mut ss_tot = 0.0;
    let mut wss_tot = 0.0;
    for ((s, _), q2) in data.settings.iter().zip(&fit.mu).zip(&fit.scale2) {
        for (y, se) in s.values.iter().zip(&s.std_errors) {
            let w = 1.0 / (se * se + fit.kappa * fit.kappa * q2);
            ss_tot += (y - ybar).powi(2);
            wss_tot += w * (y - ybar_w).powi(2);
        }
    }
    RowFit {
        residual_rms: (ss_res / n_rows as f64).sqrt(),
        r2_weighted: if wss_tot > 0.0 {
            1.0 - wss_res / wss_tot
        } else {
            f64::NAN
        },
        r2: if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            f64::NAN
        },
    }
}

/// Pooled relative standard deviation of the replicates (pure error), over the settings
/// with two or more replicates whose mean is not near zero; `None` without any.
pub(super) fn replicate_sd_relative(data: &ParamData, theta: &[f64]) -> Option<f64> {
    let mut rep_num = 0.0;
    let mut rep_den = 0.0;
    for s in &data.settings {
        let n = s.values.len();
        let mean = s.mean();
        if n >= 2 && mean.abs() > RELATIVE_FLOOR * theta[s.material].abs() {
            rep_num += s
                .values
                .iter()
                .map(|y| ((y - mean) / mean).powi(2))
                .sum::<f64>();
            rep_den += (n - 1) as f64;
        }
    }
    (rep_den > 0.0).then(|| (rep_num / rep_den).sqrt())
}

/// `ρ`: the median of `se_i / q_i`, `q_i = √(μ_i² + (φ A_m)²)` — the typical relative
/// standard error of a fit in the study (0 without any).
pub(super) fn measurement_sd_relative(data: &ParamData, fit: &FullFit) -> f64 {
    let rel_se: Vec<f64> = data
        .settings
        .iter()
        .zip(&fit.scale2)
        .flat_map(|(s, q2)| s.std_errors.iter().map(move |se| se / q2.sqrt()))
        .filter(|r| r.is_finite())
        .collect();
    median(&rel_se).unwrap_or(0.0)
}
