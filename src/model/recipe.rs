//! A recipe: effect instances with one factor each, superposed (EFFECTS.md "Conventions"
//! and §6): `x' = x + Σ_e f_e u_e(x)`. CAD frame, mm.

use crate::error::{IoError, ModelError};
use crate::geometry::ffd::DisplacementField;
use crate::geometry::{Matrix3, Point3, Vector3};
use crate::model::effects::EffectInstance;
use crate::model::fitfile::FitFile;

/// Superposed effect instances, each scaled by its factor.
#[derive(Clone, Debug, Default)]
pub struct Recipe {
    pub items: Vec<RecipeItem>,
}

#[derive(Clone, Debug)]
pub struct RecipeItem {
    pub instance: EffectInstance,
    pub factor: f64,
}

/// What a recipe left out of a fit because the scan could not determine it.
#[derive(Clone, Debug, PartialEq)]
pub struct Omission {
    pub effect: String,
    pub param: String,
    pub reason: String,
}

impl Recipe {
    pub fn new(instances: Vec<EffectInstance>) -> Self {
        Recipe {
            items: instances
                .into_iter()
                .map(|instance| RecipeItem {
                    instance,
                    factor: 1.0,
                })
                .collect(),
        }
    }

    /// The recipe of a fit file; every parameter must be known (a truth file or a complete
    /// fit). Errors name the file.
    pub fn from_fit(fit: &FitFile, path: &std::path::Path) -> Result<Recipe, IoError> {
        let mut items = Vec::new();
        for (i, e) in fit.effects.iter().enumerate() {
            let instance = e.to_instance().map_err(|err| {
                IoError::format(path, format!("effect {i} ({}): {err}", e.effect))
            })?;
            items.push(RecipeItem {
                instance,
                factor: e.factor.unwrap_or(1.0),
            });
        }
        Ok(Recipe { items })
    }

    /// The recipe of a fit with `null` amplitude parameters set to zero (their deviation is
    /// left uncompensated) — the returned omissions say which and why. A `null` break-point
    /// parameter drops the whole effect.
    pub fn from_fit_known(fit: &FitFile) -> Result<(Recipe, Vec<Omission>), ModelError> {
        let mut items = Vec::new();
        let mut omitted = Vec::new();
        for e in &fit.effects {
            let effect = crate::model::effects::effect_by_name(&e.effect)?;
            let nulls = e.null_params();
            let reason = |p: &str| {
                e.reasons
                    .get(p)
                    .cloned()
                    .unwrap_or_else(|| "not determined by the scan".into())
            };
            let breakpoint_null = nulls.iter().any(|p| {
                effect.params().iter().any(|s| {
                    s.name == p
                        && !matches!(
                            s.kind,
                            crate::model::effects::ParamKind::Amplitude
                                | crate::model::effects::ParamKind::Strain
                        )
                })
            });
            if breakpoint_null {
                for p in &nulls {
                    omitted.push(Omission {
                        effect: e.effect.clone(),
                        param: p.clone(),
                        reason: reason(p),
                    });
                }
                omitted.push(Omission {
                    effect: e.effect.clone(),
                    param: "*".into(),
                    reason: "a break-point parameter is unknown, so the whole effect is left out"
                        .into(),
                });
                continue;
            }
            for p in &nulls {
                omitted.push(Omission {
                    effect: e.effect.clone(),
                    param: p.clone(),
                    reason: reason(p),
                });
            }
            let instance = e.to_instance_with(|_| Some(0.0))?;
            items.push(RecipeItem {
                instance,
                factor: e.factor.unwrap_or(1.0),
            });
        }
        Ok((Recipe { items }, omitted))
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The same recipe with every factor multiplied by `s` (e.g. −1 for the negated recipe).
    pub fn scaled(&self, s: f64) -> Recipe {
        Recipe {
            items: self
                .items
                .iter()
                .map(|it| RecipeItem {
                    instance: it.instance.clone(),
                    factor: it.factor * s,
                })
                .collect(),
        }
    }
}

impl DisplacementField for Recipe {
    #[inline]
    fn displacement(&self, p: &Point3) -> Vector3 {
        let mut u = Vector3::zeros();
        for it in &self.items {
            u += it.instance.displacement(p) * it.factor;
        }
        u
    }
    fn displacement_jacobian(&self, p: &Point3) -> Matrix3 {
        let mut j = Matrix3::zeros();
        for it in &self.items {
            j += it.instance.displacement_jacobian(p) * it.factor;
        }
        j
    }
}
