//! From fit files to the two recipes of a compensation (CAD frame, mm):
//!
//! - the **compensation recipe**: every fitted effect with its compensation factor `f_e`
//!   (`--factor NAME=F` over the file's `factor` over 1), less the dropped effects;
//! - the **forward recipe**: every fitted effect at factor 1 — the fitted model of what the
//!   print does, used to predict the compensated print. Dropped effects stay in it (the print
//!   still warps that way).
//!
//! Several fit files compose (fits of several regions of one part): their effects are
//! superposed. A `null` amplitude (a face the scan did not see) is set to zero in both
//! recipes, and a `null` break-point parameter leaves its whole effect out
//! ([`Recipe::from_fit_known`]); both are listed in [`Plan::uncompensated`] with the reason
//! the fit gave.

use std::path::{Path, PathBuf};

use indexmap::IndexMap;

use super::CompensationError;
use crate::model::effects::effect_by_name;
use crate::model::fitfile::FitFile;
use crate::model::recipe::{Recipe, RecipeItem};

/// What the user asked for on top of the fit files.
#[derive(Clone, Debug, Default)]
pub struct PlanOptions {
    /// Compensation factor by effect name; overrides the fit file's `factor`.
    pub factors: IndexMap<String, f64>,
    /// Effects to leave uncompensated.
    pub drop: Vec<String>,
}

/// Where a factor came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FactorSource {
    Default,
    FitFile,
    Option,
}

/// One fitted effect instance and what the compensation does with it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PlannedEffect {
    pub effect: String,
    /// The fit file it came from and its index in that file's `effects`.
    pub source: PathBuf,
    pub index: usize,
    pub factor: f64,
    pub factor_from: FactorSource,
    /// False when dropped.
    pub compensated: bool,
    /// The parameter values used (nulls as 0).
    pub params: IndexMap<String, f64>,
}

/// Something left uncompensated, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Uncompensated {
    pub effect: String,
    pub source: PathBuf,
    /// The parameter, or None for the whole effect.
    pub param: Option<String>,
    pub reason: String,
}

/// The recipes of one compensation.
#[derive(Clone, Debug)]
pub struct Plan {
    pub compensation: Recipe,
    pub forward: Recipe,
    pub effects: Vec<PlannedEffect>,
    pub uncompensated: Vec<Uncompensated>,
}

/// Builds the recipes from fit files (path, parsed file), in order.
pub fn plan(fits: &[(PathBuf, FitFile)], opts: &PlanOptions) -> Result<Plan, CompensationError> {
    check_names(fits, opts)?;
    let mut out = Plan {
        compensation: Recipe::default(),
        forward: Recipe::default(),
        effects: Vec::new(),
        uncompensated: Vec::new(),
    };
    for (path, fit) in fits {
        check_views_trade(path, fit, opts)?;
        for (index, record) in fit.effects.iter().enumerate() {
            let fit_error = |message: String| CompensationError::Fit {
                path: path.clone(),
                index,
                effect: record.effect.clone(),
                message,
            };
            let single = FitFile::new(vec![record.clone()]);
            let (recipe, omissions) =
                Recipe::from_fit_known(&single).map_err(|e| fit_error(e.to_string()))?;
            for o in omissions {
                out.uncompensated.push(Uncompensated {
                    effect: o.effect,
                    source: path.clone(),
                    param: (o.param != "*").then_some(o.param),
                    reason: o.reason,
                });
            }
            let Some(item) = recipe.items.into_iter().next() else {
                continue;
            };
            let (factor, factor_from) = match (opts.factors.get(&record.effect), record.factor) {
                (Some(f), _) => (*f, FactorSource::Option),
                (None, Some(f)) => {
                    check_factor(f).map_err(|m| fit_error(format!("factor {m}")))?;
                    (f, FactorSource::FitFile)
                }
                (None, None) => (1.0, FactorSource::Default),
            };
            let dropped = opts.drop.contains(&record.effect);
            let params = item
                .instance
                .effect()
                .params()
                .iter()
                .zip(item.instance.params())
                .map(|(s, v)| (s.name.to_string(), *v))
                .collect();
            out.effects.push(PlannedEffect {
                effect: record.effect.clone(),
                source: path.clone(),
                index,
                factor,
                factor_from,
                compensated: !dropped,
                params,
            });
            if dropped {
                out.uncompensated.push(Uncompensated {
                    effect: record.effect.clone(),
                    source: path.clone(),
                    param: None,
                    reason: "dropped on request".into(),
                });
            } else {
                out.compensation.items.push(RecipeItem {
                    instance: item.instance.clone(),
                    factor,
                });
            }
            out.forward.items.push(RecipeItem {
                instance: item.instance,
                factor: 1.0,
            });
        }
    }
    Ok(out)
}

/// Every named effect exists and is in some fit; every factor is valid.
fn check_names(fits: &[(PathBuf, FitFile)], opts: &PlanOptions) -> Result<(), CompensationError> {
    let fitted: Vec<&str> = {
        let mut v: Vec<&str> = fits
            .iter()
            .flat_map(|(_, f)| f.effects.iter().map(|e| e.effect.as_str()))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let check = |what: &str, name: &str| -> Result<(), CompensationError> {
        effect_by_name(name).map_err(|e| CompensationError::Option(format!("{what}: {e}")))?;
        if !fitted.contains(&name) {
            return Err(CompensationError::Option(format!(
                "{what}: no fit contains the effect '{name}' (fitted: {})",
                fitted.join(", ")
            )));
        }
        Ok(())
    };
    for (name, f) in &opts.factors {
        check(&format!("factor {name}={f}"), name)?;
        check_factor(*f)
            .map_err(|m| CompensationError::Option(format!("factor {name}={f}: {m}")))?;
    }
    for name in &opts.drop {
        check(&format!("drop {name}"), name)?;
    }
    Ok(())
}

fn check_factor(f: f64) -> Result<(), String> {
    if f.is_finite() && f >= 0.0 {
        Ok(())
    } else {
        Err(format!(
            "{f} must be a finite, non-negative number (1 = compensate as fitted)"
        ))
    }
}

/// Parses `NAME=F,NAME=F,…` (effect names of EFFECTS.md). A name given twice is an error.
pub fn parse_factor_list(text: &str) -> Result<IndexMap<String, f64>, CompensationError> {
    let mut out = IndexMap::new();
    for (i, part) in text.split(',').enumerate() {
        let part = part.trim();
        if part.is_empty() {
            continue;
        }
        let bad = |m: &str| {
            CompensationError::Option(format!(
                "factor list '{text}', entry {}: '{part}' {m}",
                i + 1
            ))
        };
        let (name, value) = part
            .split_once('=')
            .ok_or_else(|| bad("is not NAME=FACTOR"))?;
        let name = name.trim();
        let f: f64 = value
            .trim()
            .parse()
            .map_err(|_| bad("has a factor that is not a number"))?;
        effect_by_name(name).map_err(|e| bad(&format!("names no effect ({e})")))?;
        check_factor(f).map_err(|m| bad(&m))?;
        if out.insert(name.to_string(), f).is_some() {
            return Err(bad("repeats an effect"));
        }
    }
    Ok(out)
}

/// Reads fit files (or recipes) for [`plan`]; errors name the file.
pub fn read_fits(
    paths: &[impl AsRef<Path>],
) -> Result<Vec<(PathBuf, FitFile)>, crate::error::IoError> {
    paths
        .iter()
        .map(|p| Ok((p.as_ref().to_path_buf(), FitFile::read(p.as_ref())?)))
        .collect()
}

/// A fit whose views traded with its net (`freeform.views_trade.determined: false`,
/// INTERFACE.md) is not compensated with that net: refused unless `--drop freeform`. Fit
/// files without the record (one view, no net, or older) pass.
fn check_views_trade(
    path: &Path,
    fit: &FitFile,
    opts: &PlanOptions,
) -> Result<(), CompensationError> {
    let Some(trade) = fit.extra.get("freeform").and_then(|f| f.get("views_trade")) else {
        return Ok(());
    };
    let undetermined = trade.get("determined") == Some(&serde_json::Value::Bool(false));
    if !undetermined
        || opts
            .drop
            .iter()
            .any(|d| d == crate::model::effects::FREEFORM)
    {
        return Ok(());
    }
    Err(CompensationError::ViewsTrade {
        path: path.to_path_buf(),
        reason: trade
            .get("reason")
            .and_then(|r| r.as_str())
            .unwrap_or("its views traded with its net")
            .to_string(),
    })
}
