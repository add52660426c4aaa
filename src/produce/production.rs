//! Production recipes (issue 12, `warpfit recipe`): the effect parameters of each region of
//! a production part, predicted by the influence-factor model (`warpfit regress`) at the
//! print's settings, written as a fit file that `compensate` reads. CAD frame, mm.
//!
//! For each region and each of its effects:
//!
//! - **scale** is the region's longest side over the longest side of the effect's reference
//!   part ([`Effect::reference_part`]: 95 mm tensile bar for curling, 100 mm trapezoid box,
//!   60 mm frame for blocked shrinkage, 50 mm cube for pincushion), unless the settings give
//!   `scale`;
//! - every parameter the model has is its prediction at (material, binder entry,
//!   orientation, scale), with the 90 % prediction interval (`interval_90`); a parameter it
//!   lacks takes, in turn, the prediction of the parameter that stands for it
//!   ([`Effect::stand_in`], e.g. one side face's pincushion depth for all four), the
//!   catalogue's example for the region if it is a break-point parameter (proportional to
//!   the region, as on the reference parts), or 0 if it is a height (left uncompensated,
//!   and said); `source` says which;
//! - a value outside the parameter's valid range on this region (a curl wider than half the
//!   region) is brought inside it and the reason recorded; an effect whose parameters cannot
//!   be made valid, or that the model does not know at all, is left out with a warning;
//! - `factor` is the calibration's compensation factor for the effect (`warpfit calibrate`),
//!   when one is given;
//! - `extrapolated` is true, with a warning, when a setting lies outside the studied range.

use indexmap::IndexMap;
use serde_json::json;

use crate::geometry::mesh::TriMesh;
use crate::model::effects::{validate_params, Effect, ParamKind};
use crate::model::fitfile::FitFile;
use crate::model::regions::{propose, Regions, RegionsError, ResolvedRegion};
use crate::produce::calibrate::Calibration;
use crate::produce::regression::table::format_sig;
use crate::produce::regression::{ModelFile, Setting, UnknownMaterial};

/// Errors of a production recipe.
#[derive(Debug, thiserror::Error)]
pub enum ProductionError {
    #[error("settings '{text}': {message}")]
    Settings { text: String, message: String },
    #[error(transparent)]
    Regions(#[from] RegionsError),
    #[error(transparent)]
    Material(#[from] UnknownMaterial),
    #[error("no region's effect is in the model: nothing to predict (the model has {0})")]
    Empty(String),
}

/// The print's settings: the study's factors; `scale` overrides the size rule.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub material: String,
    pub binder_entry_pct: f64,
    pub orientation_deg: f64,
    pub scale: Option<f64>,
}

impl Settings {
    /// Parses `material=…,binder_entry_pct=…,orientation_deg=…[,scale=…]`.
    pub fn parse(text: &str) -> Result<Settings, ProductionError> {
        let bad = |message: String| ProductionError::Settings {
            text: text.to_string(),
            message,
        };
        let mut map: IndexMap<&str, &str> = IndexMap::new();
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| bad(format!("'{part}' is not NAME=VALUE")))?;
            if map.insert(k.trim(), v.trim()).is_some() {
                return Err(bad(format!("'{}' is given twice", k.trim())));
            }
        }
        const KNOWN: [&str; 4] = ["material", "binder_entry_pct", "orientation_deg", "scale"];
        if let Some(k) = map.keys().find(|k| !KNOWN.contains(k)) {
            return Err(bad(format!(
                "unknown factor '{k}' (known: {})",
                KNOWN.join(", ")
            )));
        }
        let num = |k: &str| -> Result<Option<f64>, ProductionError> {
            match map.get(k) {
                None => Ok(None),
                Some(v) => match v.parse::<f64>() {
                    Ok(x) if x.is_finite() => Ok(Some(x)),
                    _ => Err(bad(format!("{k} = '{v}' is not a finite number"))),
                },
            }
        };
        let need = |k: &str| -> Result<f64, ProductionError> {
            num(k)?.ok_or_else(|| bad(format!("{k} is missing")))
        };
        let material = map
            .get("material")
            .filter(|m| !m.is_empty())
            .ok_or_else(|| bad("material is missing".into()))?
            .to_string();
        let scale = num("scale")?;
        if let Some(s) = scale {
            if s <= 0.0 {
                return Err(bad(format!("scale = {s} must be positive")));
            }
        }
        Ok(Settings {
            material,
            binder_entry_pct: need("binder_entry_pct")?,
            orientation_deg: need("orientation_deg")?,
            scale,
        })
    }
}

/// A production recipe: the fit file to compensate with, and what to tell the user.
#[derive(Clone, Debug)]
pub struct ProductionRecipe {
    /// A `warpfit.fit/1` file whose effects carry their region's name and body.
    pub fit: FitFile,
    /// The regions it was made for (the proposal, with `--regions auto`).
    pub regions: Regions,
    pub extrapolated: bool,
    /// One line each: extrapolated settings, clamped or left-out parameters and effects.
    pub warnings: Vec<String>,
}

/// How a parameter's value was found.
fn source_text(kind: &Source) -> String {
    match kind {
        Source::Model => "model".into(),
        Source::StandIn(p) => format!("model, {p} standing in"),
        Source::Example => {
            "example: the catalogue's value for the region (the model has no study of it)".into()
        }
        Source::Zero => "not in the model: 0, left uncompensated".into(),
    }
}

enum Source {
    Model,
    StandIn(&'static str),
    Example,
    Zero,
}

/// The recipe of `cad` at `settings`, on `regions` (None: the proposal of `warpfit regions`).
pub fn production_recipe(
    model: &ModelFile,
    cad: &TriMesh,
    regions: Option<&Regions>,
    settings: &Settings,
    calibration: Option<&Calibration>,
) -> Result<ProductionRecipe, ProductionError> {
    let regions = match regions {
        Some(r) => r.clone(),
        None => {
            let mut r = propose(cad).regions;
            r.source = Some("the proposed regions".into());
            r
        }
    };
    let resolved = regions.resolve(cad)?;
    let mut effects = Vec::new();
    let mut warnings = Vec::new();
    let mut flagged: Vec<String> = Vec::new();
    for region in &resolved {
        for &effect in &region.effects {
            let known = model.models.iter().any(|m| m.effect == effect.name());
            if !known {
                warnings.push(format!(
                    "region '{}': {}: the model has no study of this effect: left out of the recipe",
                    region.name,
                    effect.name()
                ));
                continue;
            }
            match region_effect(model, region, effect, settings, calibration, &mut flagged)? {
                Ok((record, mut w)) => {
                    warnings.append(&mut w);
                    effects.push(record);
                }
                Err(why) => warnings.push(format!(
                    "region '{}': {}: {why}: left out of the recipe",
                    region.name,
                    effect.name()
                )),
            }
        }
    }
    if effects.is_empty() {
        return Err(ProductionError::Empty(model.effects().join(", ")));
    }
    let extrapolated = !flagged.is_empty();
    if extrapolated {
        warnings.insert(
            0,
            format!(
                "extrapolated: {} — outside the studied range; the values are extrapolated",
                flagged.join("; ")
            ),
        );
    }
    let mut fit = FitFile::new(effects);
    fit.factors
        .insert("material".into(), json!(settings.material));
    fit.factors
        .insert("binder_entry_pct".into(), json!(settings.binder_entry_pct));
    fit.factors
        .insert("orientation_deg".into(), json!(settings.orientation_deg));
    if let Some(s) = settings.scale {
        fit.factors.insert("scale".into(), json!(s));
    }
    fit.extra.insert(
        "recipe".into(),
        json!({
            "model": { "study": model.study.path, "hash": model.study.hash },
            "regions": regions.source_name(),
            "calibration": calibration.is_some(),
            "extrapolated": extrapolated,
            "warnings": warnings,
        }),
    );
    Ok(ProductionRecipe {
        fit,
        regions,
        extrapolated,
        warnings,
    })
}

type RegionEffect = Result<(crate::model::fitfile::EffectRecord, Vec<String>), String>;

/// One effect of one region: predicted, completed, made valid; or why it cannot be.
fn region_effect(
    model: &ModelFile,
    region: &ResolvedRegion,
    effect: &'static dyn Effect,
    settings: &Settings,
    calibration: Option<&Calibration>,
    flagged: &mut Vec<String>,
) -> Result<RegionEffect, ProductionError> {
    let local = region.local_cuboid();
    let longest = local.extent().iter().cloned().fold(0.0, f64::max);
    let scale = match (settings.scale, effect.reference_part()) {
        (Some(s), _) => s,
        (None, Some((_, length))) => longest / length,
        (None, None) => 1.0,
    };
    let setting = Setting {
        material: settings.material.clone(),
        binder_entry_pct: settings.binder_entry_pct,
        orientation_deg: settings.orientation_deg,
        scale,
    };
    let mut p = predict_params(model, region, effect, &setting, flagged)?;
    let reasons = bring_inside(region, effect, &mut p.values, &mut p.warnings);
    if let Err(e) = validate_params(effect, &local, &p.values) {
        return Ok(Err(e.to_string()));
    }
    let inst = match region.instance(effect, p.values) {
        Ok(i) => i,
        Err(e) => return Ok(Err(e.to_string())),
    };
    let mut record = region.record(&inst);
    record.reasons = reasons;
    record.factor = calibration
        .and_then(|c| c.factors.get(effect.name()))
        .map(|f| f.factor);
    record.extra.insert("scale".into(), json!(scale));
    record
        .extra
        .insert("interval_90".into(), json!(p.intervals));
    record.extra.insert("source".into(), json!(p.sources));
    Ok(Ok((record, p.warnings)))
}

/// The parameters of one region's effect at a setting, before they are made valid.
struct Predicted {
    values: Vec<f64>,
    /// The 90 % prediction interval per parameter (null where the model has none).
    intervals: IndexMap<String, serde_json::Value>,
    /// Where each value came from ([`source_text`]).
    sources: IndexMap<String, serde_json::Value>,
    warnings: Vec<String>,
}

/// Each parameter of `effect` on `region` at `setting`: the model's prediction, else its
/// stand-in's, else the catalogue's example (break-points) or 0 (heights). Extrapolated
/// settings join `flagged`, once each.
fn predict_params(
    model: &ModelFile,
    region: &ResolvedRegion,
    effect: &'static dyn Effect,
    setting: &Setting,
    flagged: &mut Vec<String>,
) -> Result<Predicted, UnknownMaterial> {
    let predict =
        |param: &str| -> Result<Option<crate::produce::regression::Prediction>, UnknownMaterial> {
            match model
                .models
                .iter()
                .find(|m| m.effect == effect.name() && m.param == param)
            {
                Some(m) => m.predict(setting).map(Some),
                None => Ok(None),
            }
        };
    let example = effect.example(&region.local_cuboid());
    let mut out = Predicted {
        values: Vec::new(),
        intervals: IndexMap::new(),
        sources: IndexMap::new(),
        warnings: Vec::new(),
    };
    for (i, spec) in effect.params().iter().enumerate() {
        let (pred, source) = match predict(spec.name)? {
            Some(p) => (Some(p), Source::Model),
            None => match effect.stand_in(spec.name) {
                Some(s) => match predict(s)? {
                    Some(p) => (Some(p), Source::StandIn(s)),
                    None => (None, fallback(spec.kind)),
                },
                None => (None, fallback(spec.kind)),
            },
        };
        let v = match (&pred, &source) {
            (Some(p), _) => {
                for x in &p.extrapolated {
                    let msg = format!(
                        "{} = {} (studied {}–{} for {})",
                        x.factor,
                        format_sig(x.value),
                        format_sig(x.range[0]),
                        format_sig(x.range[1]),
                        setting.material
                    );
                    if !flagged.contains(&msg) {
                        flagged.push(msg);
                    }
                }
                out.intervals
                    .insert(spec.name.to_string(), json!([p.lo, p.hi]));
                p.value
            }
            (None, Source::Zero) => {
                out.intervals
                    .insert(spec.name.to_string(), serde_json::Value::Null);
                out.warnings.push(format!(
                    "region '{}': {}.{}: not in the model: taken as 0 (left uncompensated)",
                    region.name,
                    effect.name(),
                    spec.name
                ));
                0.0
            }
            (None, _) => {
                out.intervals
                    .insert(spec.name.to_string(), serde_json::Value::Null);
                example[i]
            }
        };
        out.sources
            .insert(spec.name.to_string(), json!(source_text(&source)));
        out.values.push(v);
    }
    Ok(out)
}

/// Brings every value outside its valid range on `region` inside it, with a warning; the
/// reasons by parameter, for the fit file.
fn bring_inside(
    region: &ResolvedRegion,
    effect: &'static dyn Effect,
    values: &mut [f64],
    warnings: &mut Vec<String>,
) -> IndexMap<String, String> {
    let mut reasons = IndexMap::new();
    for ((spec, range), v) in effect
        .params()
        .iter()
        .zip(effect.ranges(&region.local_cuboid()))
        .zip(values.iter_mut())
    {
        if range.contains(*v) {
            continue;
        }
        let inside = inside_range(range.lo, range.hi, *v);
        let why = format!(
            "predicted {} is outside its valid range {} on this region: set to {}",
            format_sig(*v),
            range.describe(),
            format_sig(inside)
        );
        warnings.push(format!(
            "region '{}': {}.{}: {why}",
            region.name,
            effect.name(),
            spec.name
        ));
        reasons.insert(spec.name.to_string(), why);
        *v = inside;
    }
    reasons
}

/// A value inside the open interval `(lo, hi)` near the end `v` overshot.
fn inside_range(lo: f64, hi: f64, v: f64) -> f64 {
    match (lo.is_finite(), hi.is_finite()) {
        (true, true) if v >= hi => lo + 0.95 * (hi - lo),
        (true, true) => lo + 0.05 * (hi - lo),
        (true, false) => lo + 0.05 * lo.abs().max(1e-3),
        (false, true) => hi - 0.05 * hi.abs().max(1e-3),
        (false, false) => 0.0,
    }
}

fn fallback(kind: ParamKind) -> Source {
    match kind {
        ParamKind::Breakpoint | ParamKind::BreakpointRatio => Source::Example,
        ParamKind::Amplitude | ParamKind::Strain => Source::Zero,
    }
}

#[cfg(test)]
mod tests;
