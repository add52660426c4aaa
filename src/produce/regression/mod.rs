//! # Influence factors: effect parameters against process factors (paper §3, issue 5)
//!
//! A study ([`study`]) holds, per print, its process setting — material `m` (categorical),
//! binder entry `b` (%), orientation `o` (° from lying flat) and scale `s` (part size relative
//! to the paper's) — and the fitted effect parameters with their standard errors (units of
//! EFFECTS.md: mm for heights and depths). Each (effect, parameter) gets its own model.
//!
//! ## The model
//!
//! `μ(m, b, o, s) = A_m · F_b(b) · F_o(o) · F_s(s)`
//!
//! - `A_m` is the parameter at the base setting `(b₀, o₀, s₀)` for material `m`. The base is
//!   the most frequent level of each factor in the study (for a one-factor-at-a-time study,
//!   its centre point: PolyPor/PolyDens at 15 %, 0°, scale 1 for the sample).
//! - `F_b`, `F_o` are curves through `K` knots at studied levels, with `F(x₀) = 1`
//!   ([`curve`]): piecewise linear, a natural cubic spline or a monotone cubic Hermite
//!   (PCHIP) between the knots (all linear in the knot values, the PCHIP for slope weights
//!   frozen by iteration; all continued linearly beyond the end knots). They represent what §3 reports: non-monotone responses (curling
//!   rising with binder entry to 20 %, flat to 25 %, falling beyond; the trapezoid peaking near
//!   45°), abrupt ones (5° of tilt cutting curling by 30 %) and sign changes (a knot value may
//!   be negative: the pincushion depth at high binder entry).
//! - `F_s(s) = exp(Σ_{d=1}^{D} α_d ln^d(s/s₀))`: a power law (`D = 1`), or one with curvature
//!   in log–log (`D = 2`) for responses that grow less than proportionally with size.
//!
//! Why a product: the paper states factor effects as ratios ("PolyDens curls up to 8× more",
//! "5° cuts curling by about 30 %"), and a one-factor-at-a-time study measures each factor
//! only around the base; a product of main effects is the natural way to combine them and
//! predicts combinations no one printed. Interactions with the material are available (a
//! material may have its own curve per factor); factor × factor interactions are not
//! modelled — such a study cannot estimate them — but every setting where two or more factors
//! differ from the base is predicted leave-one-out and reported (`mixed_settings_check` in
//! MODEL.json), which tests the product assumption.
//!
//! ## Weights and the variance model
//!
//! A row `y_i` has variance `v_i = se_i² + κ² (μ_i² + (φ A_m)²)`: the fit's standard error
//! plus a relative print-to-print scatter `κ` (which also absorbs lack of fit), floored at
//! `φ = 10 %` of the material's base value — near a zero crossing the scatter of a print does
//! not vanish with the value, and neither does the model's lack of fit. `κ` is estimated so
//! that the Pearson χ² equals its degrees of freedom, `Σ (y_i − μ̂_i)²/v_i = n − p_eff`
//! (Paule–Mandel), and is 0 when the reported errors already explain the scatter. Without `κ` the weights would trust
//! the fits' (optimistic) standard errors and the intervals would be too narrow. Fitting
//! alternates weighted least squares and the `κ` update until `κ` settles.
//!
//! ## Fitting
//!
//! Weighted nonlinear least squares over `θ = (A_m, knot values, α_d)` by Levenberg–Marquardt
//! with the analytic Jacobian, on the replicate means of each setting (weights `Σ 1/v_i`:
//! the same minimiser as the rows). A weak Gaussian prior on the curvature of each curve
//! (σ = [`model::CURVATURE_PRIOR_SD`] per range) keeps a knot without data (in a
//! cross-validation fold) identified — it is interpolated from the other knots, by the curve's
//! own shape — and is negligible
//! otherwise; `p_eff = tr(H⁻¹ H_data)` counts the parameters the data determine.
//!
//! ## Complexity
//!
//! The knots of each curve (`K = 2` … the number of studied levels, evenly spaced in rank)
//! and its shape (piecewise linear or, from 3 knots, a natural cubic spline or a PCHIP),
//! the size degree `D` (0, 1, 2) and the per-material flags are chosen by leave-one-setting-out
//! cross-validation (all replicates of a setting left out together): the weighted PRESS
//! `Σ_s W_s (ȳ_s − μ̂_{−s})²`, with the weights of a flexible reference fit shared by all
//! candidates, minimised by a coordinate search (each choice in turn, until a sweep changes
//! nothing; ties to the simpler model). MODEL.json reports the choice, the best candidates
//! and the CV errors.
//!
//! ## Prediction
//!
//! `μ̂ ± t₀.₉₅,ν √(gᵀ C g + (κ² + ρ²) (μ̂² + (φ A_m)²))`: `g = ∂μ/∂θ`, `C = H⁻¹` the
//! coefficient covariance, the second term the residual variance of a new print — its
//! print-to-print scatter `κ` and the typical relative standard error `ρ` of the study's fits
//! (the median of `se_i / q_i`) — and `ν = n − p_eff` (Student t). This is a 90 % interval for
//! the parameter a fit of a new print at that setting would give. An unknown material is an error; a factor outside the range studied
//! for that material is predicted but flagged, never silently.

pub mod curve;
pub mod design;
pub mod diagnostics;
pub mod model;
pub mod selection;
pub mod solver;
#[cfg(test)]
mod solver_compare;
pub mod stats;
pub mod study;
pub mod synth;
pub mod table;
#[cfg(test)]
mod tests;
mod undefined;

use std::path::{Path, PathBuf};

use indexmap::IndexMap;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use model::{
    Complexity, Diagnostics, Extrapolation, FitError, ParamModel, Prediction, UnknownMaterial,
};
pub use study::{Setting, Study, StudyRow};

use crate::error::IoError;

/// Schema tag of MODEL.json.
pub const MODEL_SCHEMA: &str = "warpfit.model/1";

/// Errors of regression and prediction.
#[derive(Debug, thiserror::Error)]
pub enum RegressionError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Fit(#[from] FitError),
    #[error("{path}: line {line}: {source}")]
    Prediction {
        path: PathBuf,
        line: u64,
        #[source]
        source: Box<UnknownMaterial>,
    },
    #[error("{path}: line {line}: {message}")]
    Extrapolation {
        path: PathBuf,
        line: u64,
        message: String,
    },
}

/// Where the study came from.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StudySource {
    pub path: String,
    pub hash: String,
    pub rows: usize,
    pub prints: Option<usize>,
}

/// The base setting (the study's most frequent level of each factor).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Base {
    pub binder_entry_pct: f64,
    pub orientation_deg: f64,
    pub scale: f64,
}

/// MODEL.json: what was fitted, on which study, with which diagnostics.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelFile {
    pub schema: String,
    pub study: StudySource,
    pub base: Base,
    pub materials: Vec<String>,
    /// A one-paragraph statement of the method (the module doc has the formulas).
    pub method: String,
    pub models: Vec<ParamModel>,
}

const METHOD: &str = "Per (effect, param): value = A[material] · F_b(binder) · F_o(orientation) · F_s(scale); \
F_b, F_o piecewise linear, natural cubic splines or monotone cubic Hermite (PCHIP, slopes frozen from the fitted knot values) through knots at studied levels, 1 at the base; F_s = exp(Σ α_d ln^d(scale/base)). \
Weighted least squares (Levenberg–Marquardt) with row variance std_error² + κ²·(value² + (0.1·A)²), κ by Paule–Mandel. \
Knots and shape of each curve, size degree and per-material curves chosen by leave-one-setting-out cross-validation. \
90 % prediction interval: value ± t(0.95, n − p_eff) · sqrt(gᵀCg + (κ² + ρ²)·(value² + (0.1·A)²)), ρ the typical relative std_error.";

impl ModelFile {
    /// Reads and checks a model file; errors name the file and the model.
    pub fn read(path: &Path) -> Result<ModelFile, IoError> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
        let m: ModelFile = serde_json::from_str(&text).map_err(|e| {
            IoError::format(
                path,
                format!(
                    "not a warpfit model file: {e} (line {}, column {})",
                    e.line(),
                    e.column()
                ),
            )
        })?;
        if m.schema != MODEL_SCHEMA {
            return Err(IoError::format(
                path,
                format!("schema '{}' is not {MODEL_SCHEMA}", m.schema),
            ));
        }
        for pm in &m.models {
            pm.validate().map_err(|msg| {
                IoError::format(path, format!("model {}.{}: {msg}", pm.effect, pm.param))
            })?;
        }
        Ok(m)
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| IoError::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// The effects in model order.
    pub fn effects(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for m in &self.models {
            if !out.contains(&m.effect) {
                out.push(m.effect.clone());
            }
        }
        out
    }
}

/// The most frequent level of each factor over the distinct settings of the study; ties go
/// to the level nearest the median level.
pub fn base_setting(study: &Study) -> Base {
    let mut settings: Vec<(String, [u64; 3])> = Vec::new();
    for r in &study.rows {
        let key = (
            r.setting.material.clone(),
            r.setting.factors().map(f64::to_bits),
        );
        if !settings.contains(&key) {
            settings.push(key);
        }
    }
    let level = |f: usize| -> f64 {
        let mut counts: Vec<(f64, usize)> = Vec::new();
        for (_, x) in &settings {
            let v = f64::from_bits(x[f]);
            match counts.iter_mut().find(|(l, _)| *l == v) {
                Some(c) => c.1 += 1,
                None => counts.push((v, 1)),
            }
        }
        counts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let median = counts.get(counts.len() / 2).map_or(0.0, |c| c.0);
        counts
            .iter()
            .max_by(|a, b| {
                a.1.cmp(&b.1)
                    .then((b.0 - median).abs().total_cmp(&(a.0 - median).abs()))
            })
            .map_or(0.0, |c| c.0)
    };
    Base {
        binder_entry_pct: level(0),
        orientation_deg: level(1),
        scale: level(2),
    }
}

/// Groups the study rows of one (effect, param) by setting.
fn param_data(study: &Study, effect: &str, param: &str) -> design::ParamData {
    let mut materials: Vec<String> = Vec::new();
    let mut settings: Vec<design::SettingData> = Vec::new();
    for r in study
        .rows
        .iter()
        .filter(|r| r.effect == effect && r.param == param)
    {
        let m = match materials.iter().position(|x| *x == r.setting.material) {
            Some(m) => m,
            None => {
                materials.push(r.setting.material.clone());
                materials.len() - 1
            }
        };
        let x = r.setting.factors();
        match settings
            .iter_mut()
            .find(|s| s.material == m && s.x.map(f64::to_bits) == x.map(f64::to_bits))
        {
            Some(s) => {
                s.values.push(r.value);
                s.std_errors.push(r.std_error);
            }
            None => settings.push(design::SettingData {
                material: m,
                x,
                values: vec![r.value],
                std_errors: vec![r.std_error],
            }),
        }
    }
    design::ParamData {
        effect: effect.to_string(),
        param: param.to_string(),
        materials,
        settings,
    }
}

/// Fits every (effect, parameter) of the study (in parallel; the result does not depend on
/// the thread count).
pub fn regress(study: &Study) -> Result<ModelFile, RegressionError> {
    let base = base_setting(study);
    let base_arr = [base.binder_entry_pct, base.orientation_deg, base.scale];
    let params = study.params();
    let results: Vec<Result<ParamModel, FitError>> = params
        .par_iter()
        .map(|(e, p)| {
            let unit = crate::model::effects::effect_by_name(e)
                .ok()
                .and_then(|eff| eff.params().iter().find(|s| s.name == p).map(|s| s.unit))
                .unwrap_or("");
            model::fit_param(&param_data(study, e, p), base_arr, unit)
        })
        .collect();
    let mut models = Vec::with_capacity(results.len());
    for r in results {
        models.push(r?);
    }
    let prints: Vec<&str> = {
        let mut v: Vec<&str> = study
            .rows
            .iter()
            .filter_map(|r| r.print_id.as_deref())
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    Ok(ModelFile {
        schema: MODEL_SCHEMA.into(),
        study: StudySource {
            path: study.source.display().to_string(),
            hash: study.hash.clone(),
            rows: study.rows.len(),
            prints: (!prints.is_empty()).then_some(prints.len()),
        },
        base,
        materials: study.materials(),
        method: METHOD.into(),
        models,
    })
}

/// A one-line summary per parameter (for the terminal).
pub fn summary_lines(model: &ModelFile) -> Vec<String> {
    model
        .models
        .iter()
        .map(|m| {
            let c = &m.complexity;
            let mut per: Vec<&str> = Vec::new();
            if c.per_material_binder {
                per.push("binder");
            }
            if c.per_material_orientation {
                per.push("orientation");
            }
            if c.per_material_size {
                per.push("size");
            }
            format!(
                "{}.{}: knots binder {} ({}) / orientation {} ({}), size degree {}, per material [{}]; R²w {:.3}, κ {:.3}, CV error {:.1} % (median {:.1} %)",
                m.effect,
                m.param,
                c.binder_knots,
                c.binder_shape.describe(),
                c.orientation_knots,
                c.orientation_shape.describe(),
                c.size_degree,
                per.join(", "),
                m.diagnostics.r2_weighted,
                m.diagnostics.kappa,
                100.0 * m.diagnostics.cv_error_rms_relative,
                100.0 * m.diagnostics.cv_error_median_relative
            )
        })
        .collect()
}

/// Index of models by (effect, param).
pub fn model_index(model: &ModelFile) -> IndexMap<(String, String), usize> {
    model
        .models
        .iter()
        .enumerate()
        .map(|(i, m)| ((m.effect.clone(), m.param.clone()), i))
        .collect()
}
