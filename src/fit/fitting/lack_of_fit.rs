//! Stage 6 of the fit: the model check. Does the fitted model leave spatially structured
//! deviation beyond the scanner's noise? The work is [`crate::fit::lack_of_fit`]; this stage
//! hands it the views at their fitted poses and the fitted effects (CAD frame, mm).

use super::engine::Engine;
use crate::fit::freeform::FreeformFit;
use crate::fit::lack_of_fit::{assess, Assessment, FittedScan, LackOfFit, LackOfFitError};
use crate::geometry::Cuboid;
use crate::model::effects::EffectInstance;
use crate::model::recipe::Recipe;

/// What the model check found: the lack of fit of the paper's effects and, when `freeform`
/// was asked for, the net fitted to what they leave.
#[derive(Clone, Debug, Default)]
pub struct ModelCheck {
    /// The assessment of the effects alone (before any net); None when the scan is too
    /// small for a noise estimate (the reason in `reason`).
    pub assessment: Option<Assessment>,
    /// Why the lack of fit, or the net, could not be computed.
    pub reason: Option<String>,
    /// The `freeform` net (also the last of the fit's effects).
    pub freeform: Option<FreeformFit>,
    /// With a net: the effects as fitted alone, before it (how far the net moved them).
    pub effects_alone: Vec<EffectInstance>,
}

impl ModelCheck {
    pub fn lack_of_fit(&self) -> Option<&LackOfFit> {
        self.assessment.as_ref().map(|a| &a.lack_of_fit)
    }

    /// The fit file's keys: `lack_of_fit` (INTERFACE.md; `significant: null` with the
    /// reason when it could not be assessed) and, with a net, `freeform`.
    pub fn file_entries(&self) -> Vec<(String, serde_json::Value)> {
        let mut out = Vec::new();
        match (self.lack_of_fit(), &self.reason) {
            (Some(lof), _) => out.push(("lack_of_fit".into(), serde_json::json!(lof))),
            (None, Some(e)) => out.push((
                "lack_of_fit".into(),
                serde_json::json!({ "significant": null, "reason": e }),
            )),
            (None, None) => {}
        }
        if let Some(ff) = &self.freeform {
            let mut rec = ff.record();
            let alone: serde_json::Map<String, serde_json::Value> = self
                .effects_alone
                .iter()
                .map(|e| {
                    let params: serde_json::Map<String, serde_json::Value> = e
                        .effect()
                        .params()
                        .iter()
                        .zip(e.params())
                        .map(|(spec, v)| (spec.name.to_string(), serde_json::json!(v)))
                        .collect();
                    (e.effect().name().to_string(), params.into())
                })
                .collect();
            rec["effects_alone"] = alone.into();
            out.push(("freeform".into(), rec));
        }
        out
    }

    /// The terminal summary's lines: the net, and the lack-of-fit sentence.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        if let Some(ff) = &self.freeform {
            s.push_str(&ff.sentence());
            s.push('\n');
        }
        match (self.lack_of_fit(), &self.reason) {
            (Some(lof), _) => s.push_str(&format!("{}\n", lof.sentence())),
            (None, Some(e)) => s.push_str(&format!("lack of fit: not assessed ({e})\n")),
            (None, None) => {}
        }
        s
    }
}

/// The assessment of the engine's present model (every effect instance, nets included) on
/// the views' points at the engine's poses; `sigma` sets the gate, as in the fit, or
/// `min_gate` (mm) where that is wider.
pub(super) fn assess_engine(
    eng: &Engine,
    bounds: &Cuboid,
    sigma: f64,
    min_gate: f64,
) -> Result<Assessment, LackOfFitError> {
    let scan = FittedScan {
        target: eng.target,
        edges: eng.edges,
        bounds: *bounds,
        views: eng
            .poses
            .iter()
            .zip(&eng.views)
            .map(|(pose, pts)| (*pose, pts.as_slice()))
            .collect(),
        fit_sigma: sigma,
        min_gate,
    };
    let model = Recipe::new(eng.effects.clone());
    assess(&scan, &model)
}

/// The stage: the assessment of the fitted effects, or the reason there is none.
pub(super) fn check(eng: &Engine, bounds: &Cuboid, sigma: f64) -> ModelCheck {
    match assess_engine(eng, bounds, sigma, 0.0) {
        Ok(a) => ModelCheck {
            assessment: Some(a),
            ..ModelCheck::default()
        },
        Err(e) => ModelCheck {
            reason: Some(e.to_string()),
            ..ModelCheck::default()
        },
    }
}
