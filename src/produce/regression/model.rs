//! The fitted model of one effect parameter against the process factors, as stored in
//! MODEL.json: how it is fitted ([`fit_param`]: complexity by cross-validation, final fit,
//! diagnostics) and its predictions with intervals. The formulas are in the module doc of
//! [`super`]; the pieces are [`super::design`] (the model's structure), [`super::solver`]
//! (the weighted fit), [`super::selection`] (the complexity) and [`super::diagnostics`].

use indexmap::IndexMap;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::curve::{CurveShape, KnotCurve};
use super::design::{param_base, ParamData};
use super::diagnostics::{cross_validate, measurement_sd_relative, replicate_sd_relative, row_fit};
use super::selection::{fit_frozen, select, structure_for};
use super::solver::fit_with_kappa;
use super::stats::student_t_quantile;
use super::study::{Setting, FACTOR_NAMES};

pub use super::design::{
    Structure, CURVATURE_PRIOR_SD, MAX_KNOTS, MAX_SIZE_DEGREE, RELATIVE_FLOOR, SHAPE_PRIOR_SD,
};
pub use super::diagnostics::{Diagnostics, MixedCheck};
pub use super::selection::{Candidate, Complexity, SelectionRecord};
pub use super::solver::Stop;

/// Per-material studied range of each factor, `[lo, hi]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FactorRanges {
    pub binder_entry_pct: [f64; 2],
    pub orientation_deg: [f64; 2],
    pub scale: [f64; 2],
}

impl FactorRanges {
    fn get(&self, f: usize) -> [f64; 2] {
        match f {
            0 => self.binder_entry_pct,
            1 => self.orientation_deg,
            _ => self.scale,
        }
    }
}

/// Fitted coefficients in readable form.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Coefficients {
    /// `A_m`: the value at the base setting, with its standard error.
    pub base_value: IndexMap<String, [f64; 2]>,
    /// Knot positions and values of the binder curve per group (`all` when shared).
    pub binder_curve: IndexMap<String, Vec<[f64; 2]>>,
    pub orientation_curve: IndexMap<String, Vec<[f64; 2]>>,
    /// `α_1, …, α_D` of `F_s = exp(Σ α_d ln^d(s/s₀))` per group.
    pub size_exponents: IndexMap<String, Vec<f64>>,
}

/// The fitted model of one effect parameter, as stored in MODEL.json.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ParamModel {
    pub effect: String,
    pub param: String,
    pub unit: String,
    pub form: String,
    pub complexity: Complexity,
    pub structure: Structure,
    pub coefficients: Coefficients,
    pub theta: Vec<f64>,
    pub covariance: Vec<Vec<f64>>,
    pub kappa: f64,
    /// `ρ`: the typical relative standard error of a fit in the study (median of
    /// `se_i / q_i`, `q_i = √(μ_i² + (φ A_m)²)`) — the measurement error of a new print's fit.
    pub measurement_sd_relative: f64,
    /// The 95 % quantile of Student's t with `diagnostics.dof` degrees of freedom.
    pub t90: f64,
    pub ranges: IndexMap<String, FactorRanges>,
    pub diagnostics: Diagnostics,
    pub selection: SelectionRecord,
    pub mixed_settings_check: Vec<MixedCheck>,
}

/// A factor outside the studied range.
#[derive(Clone, Debug, PartialEq)]
pub struct Extrapolation {
    pub factor: &'static str,
    pub value: f64,
    pub range: [f64; 2],
}

/// A prediction with its 90 % prediction interval.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
    /// Standard error of the predicted mean (from the coefficient covariance).
    pub std_error_mean: f64,
    pub extrapolated: Vec<Extrapolation>,
}

/// A material the model was not fitted on.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown material '{material}' for {effect}.{param} (the model knows {known})")]
pub struct UnknownMaterial {
    pub material: String,
    pub effect: String,
    pub param: String,
    pub known: String,
}

impl ParamModel {
    /// The material's index.
    fn material_index(&self, material: &str) -> Result<usize, UnknownMaterial> {
        self.structure
            .materials
            .iter()
            .position(|m| m == material)
            .ok_or_else(|| UnknownMaterial {
                material: material.to_string(),
                effect: self.effect.clone(),
                param: self.param.clone(),
                known: self.structure.materials.join(", "),
            })
    }

    /// The prediction at a setting: `μ̂ ± t₀.₉₅ √(gᵀCg + (κ² + ρ²)(μ̂² + (φA_m)²))` (module
    /// doc of [`super`]),
    /// with every factor outside the material's studied range listed.
    pub fn predict(&self, s: &Setting) -> Result<Prediction, UnknownMaterial> {
        let m = self.material_index(&s.material)?;
        let x = s.factors();
        let pb = self.structure.basis(m, x);
        let mut g = vec![0.0; self.theta.len()];
        let mu = self.structure.eval(&self.theta, &pb, Some(&mut g));
        let mut var_mean = 0.0;
        for (a, row) in self.covariance.iter().enumerate() {
            for (b, c) in row.iter().enumerate() {
                var_mean += g[a] * c * g[b];
            }
        }
        let var_mean = var_mean.max(0.0);
        let q2 = mu * mu + (RELATIVE_FLOOR * self.theta[m]).powi(2);
        let rho = self.measurement_sd_relative;
        let half = self.t90 * (var_mean + (self.kappa * self.kappa + rho * rho) * q2).sqrt();
        let mut extrapolated = Vec::new();
        if let Some(r) = self.ranges.get(&s.material) {
            for (f, name) in FACTOR_NAMES.iter().enumerate() {
                let range = r.get(f);
                // a factor the study held fixed is "studied" only at that level
                let tol = 1e-9 * range[1].abs().max(1.0);
                if x[f] < range[0] - tol || x[f] > range[1] + tol {
                    extrapolated.push(Extrapolation {
                        factor: name,
                        value: x[f],
                        range,
                    });
                }
            }
        }
        Ok(Prediction {
            value: mu,
            lo: mu - half,
            hi: mu + half,
            std_error_mean: var_mean.sqrt(),
            extrapolated,
        })
    }

    /// Checks a model read from a file: sizes and curves consistent.
    pub fn validate(&self) -> Result<(), String> {
        let st = &self.structure;
        if st.materials.is_empty() {
            return Err("no materials".into());
        }
        let curves = [
            (&st.binder, st.per_material_binder),
            (&st.orientation, st.per_material_orientation),
        ];
        for (c, per) in curves {
            let Some(c) = c else { continue };
            KnotCurve::new(c.knots.clone(), c.base)?;
            let groups = st.groups(per);
            let frozen_ok = match c.shape {
                CurveShape::Pchip => {
                    c.frozen.len() == groups
                        && c.frozen.iter().all(|w| {
                            w.len() == c.n_knots() && w.iter().flatten().all(|x| x.is_finite())
                        })
                }
                _ => c.frozen.is_empty(),
            };
            if !frozen_ok {
                return Err(format!(
                    "the {} curve's frozen slope weights do not match it ({groups} group(s) of {} knots)",
                    c.shape.describe(),
                    c.n_knots()
                ));
            }
        }
        if !st.size_base.is_finite() || st.size_base <= 0.0 || st.size_degree > MAX_SIZE_DEGREE {
            return Err("bad size law".into());
        }
        let p = st.n_params();
        if self.theta.len() != p
            || self.covariance.len() != p
            || self.covariance.iter().any(|r| r.len() != p)
        {
            return Err(format!(
                "theta/covariance sizes do not match the structure ({p} coefficients)"
            ));
        }
        if !self
            .theta
            .iter()
            .chain(self.covariance.iter().flatten())
            .all(|v| v.is_finite())
        {
            return Err("non-finite coefficient".into());
        }
        if let Some(m) = st.materials.iter().find(|m| !self.ranges.contains_key(*m)) {
            return Err(format!("no studied ranges for material '{m}'"));
        }
        if !(self.kappa >= 0.0
            && self.kappa.is_finite()
            && self.measurement_sd_relative >= 0.0
            && self.measurement_sd_relative.is_finite()
            && self.t90 > 0.0
            && self.t90.is_finite())
        {
            return Err("bad variance model (kappa, t90)".into());
        }
        Ok(())
    }
}

/// Errors of the fit of one parameter.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{effect}.{param}: {message}")]
pub struct FitError {
    pub effect: String,
    pub param: String,
    pub message: String,
}

/// Fits one parameter: reference fit, coordinate search over the complexity by
/// leave-one-setting-out CV, final fit, diagnostics.
pub(crate) fn fit_param(
    data: &ParamData,
    base: [f64; 3],
    unit: &str,
) -> Result<ParamModel, FitError> {
    let err = |m: String| FitError {
        effect: data.effect.clone(),
        param: data.param.clone(),
        message: m,
    };
    if data.settings.len() < 2 {
        return Err(err(format!(
            "{} setting(s) in the study; a regression needs at least 2",
            data.settings.len()
        )));
    }
    let levels: [Vec<f64>; 3] = std::array::from_fn(|f| data.levels(f));
    let base = param_base(&levels, base);
    let selection = select(data, base, &levels).map_err(err)?;

    // final fit of the chosen complexity with its own variance model
    let chosen = selection.chosen;
    let st = structure_for(data, base, &levels, &chosen)
        .ok_or_else(|| err("cannot build the chosen model".into()))?;
    let (st, fit) = fit_frozen(
        &st,
        |st, _| fit_with_kappa(st, data, &st.points(data)),
        |f| &f.theta,
    )
    .ok_or_else(|| err("the chosen model's fit is singular".into()))?;
    let pts = st.points(data);
    let n_rows = data.n_rows();
    let dof = (n_rows as f64 - fit.p_eff).max(1.0);
    let t90 = student_t_quantile(0.95, dof);

    // CV diagnostics of the chosen model (same weights as the selection)
    let cv = cross_validate(&st, data, &pts, &selection.weights, &fit, base);
    let rows = row_fit(data, &fit);
    let covariance: Vec<Vec<f64>> = (0..fit.covariance.nrows())
        .map(|i| fit.covariance.row(i).iter().copied().collect())
        .collect();
    Ok(ParamModel {
        effect: data.effect.clone(),
        param: data.param.clone(),
        unit: unit.to_string(),
        form: form_text(&st),
        complexity: chosen,
        structure: st.clone(),
        coefficients: coefficients_of(&st, &fit.theta, &fit.covariance),
        theta: fit.theta.clone(),
        covariance,
        kappa: fit.kappa,
        measurement_sd_relative: measurement_sd_relative(data, &fit),
        t90,
        ranges: ranges_of(data),
        diagnostics: Diagnostics {
            rows: n_rows,
            settings: data.settings.len(),
            parameters: st.n_params(),
            effective_parameters: fit.p_eff,
            dof,
            kappa: fit.kappa,
            residual_rms: rows.residual_rms,
            r2_weighted: rows.r2_weighted,
            r2: rows.r2,
            replicate_sd_relative: replicate_sd_relative(data, &fit.theta),
            cv_error_rms_relative: cv.rms_relative,
            cv_error_median_relative: cv.median_relative,
            cv_folds: cv.folds,
            stop: fit.stop,
            iterations: fit.iterations,
        },
        selection: selection.record(cv.folds),
        mixed_settings_check: cv.mixed,
    })
}

/// Per material, the studied range `[lo, hi]` of each factor.
fn ranges_of(data: &ParamData) -> IndexMap<String, FactorRanges> {
    let mut ranges = IndexMap::new();
    for (m, name) in data.materials.iter().enumerate() {
        let r = |f: usize| -> [f64; 2] {
            let v: Vec<f64> = data
                .settings
                .iter()
                .filter(|s| s.material == m)
                .map(|s| s.x[f])
                .collect();
            [
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ]
        };
        ranges.insert(
            name.clone(),
            FactorRanges {
                binder_entry_pct: r(0),
                orientation_deg: r(1),
                scale: r(2),
            },
        );
    }
    ranges
}

fn coefficients_of(st: &Structure, theta: &[f64], cov: &DMatrix<f64>) -> Coefficients {
    let off = st.offsets();
    let group_name = |per: bool, g: usize| -> String {
        if per {
            st.materials[g].clone()
        } else {
            "all".into()
        }
    };
    let mut base_value = IndexMap::new();
    for (m, name) in st.materials.iter().enumerate() {
        base_value.insert(name.clone(), [theta[m], cov[(m, m)].max(0.0).sqrt()]);
    }
    let curve = |c: &Option<KnotCurve>, start: usize, n: usize, per: bool| {
        let mut out = IndexMap::new();
        if let Some(c) = c {
            for g in 0..st.groups(per) {
                let v = &theta[start + g * n..start + (g + 1) * n];
                let kv = c.knot_values(v);
                out.insert(
                    group_name(per, g),
                    c.knots.iter().zip(kv).map(|(t, v)| [*t, v]).collect(),
                );
            }
        }
        out
    };
    let mut size_exponents = IndexMap::new();
    if st.size_degree > 0 {
        for g in 0..st.groups(st.per_material_size) {
            let o = off.size + g * st.size_degree;
            size_exponents.insert(
                group_name(st.per_material_size, g),
                theta[o..o + st.size_degree].to_vec(),
            );
        }
    }
    Coefficients {
        base_value,
        binder_curve: curve(&st.binder, off.binder, off.n_binder, st.per_material_binder),
        orientation_curve: curve(
            &st.orientation,
            off.orientation,
            off.n_orientation,
            st.per_material_orientation,
        ),
        size_exponents,
    }
}

fn form_text(st: &Structure) -> String {
    let b = match &st.binder {
        Some(c) => format!(
            " · F_b{}(binder_entry_pct) [{}, {} knots, F_b({}) = 1]",
            if st.per_material_binder {
                "[material]"
            } else {
                ""
            },
            c.shape.describe(),
            c.n_knots(),
            c.base
        ),
        None => String::new(),
    };
    let o = match &st.orientation {
        Some(c) => format!(
            " · F_o{}(orientation_deg) [{}, {} knots, F_o({}) = 1]",
            if st.per_material_orientation {
                "[material]"
            } else {
                ""
            },
            c.shape.describe(),
            c.n_knots(),
            c.base
        ),
        None => String::new(),
    };
    let s = match st.size_degree {
        0 => String::new(),
        1 => format!(
            " · (scale/{})^α{}",
            st.size_base,
            if st.per_material_size {
                "[material]"
            } else {
                ""
            }
        ),
        d => format!(
            " · exp(Σ_{{d≤{d}}} α_d{} ln^d(scale/{}))",
            if st.per_material_size {
                "[material]"
            } else {
                ""
            },
            st.size_base
        ),
    };
    format!("value = A[material]{b}{o}{s}")
}
