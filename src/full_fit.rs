//! The fit with its model check: the joint fit of the paper's effects
//! ([`crate::fitting::fit`]), then the lack-of-fit stage ([`crate::lack_of_fit`]) and, when
//! `freeform` is among the effects, the free-form stage ([`crate::freeform`]). The CLI and
//! the service call this. CAD frame, mm.

use crate::distance::MeshDistance;
use crate::effects::FREEFORM;
use crate::fitting::edges::SharpEdges;
use crate::fitting::{self, Fit, FitError, FitOptions, FittedEffect, View};
use crate::freeform::{fit_freeform, FreeformFit};
use crate::lack_of_fit::{after_field, assess, Assessment, FittedScan};
use crate::recipe::Recipe;

/// A fit, its lack of fit and its free-form net.
#[derive(Clone, Debug)]
pub struct FullFit {
    /// The fit; with `freeform`, its net is the last of `fit.effects`.
    pub fit: Fit,
    /// None when the scan is too small for a noise estimate (the reason in `check_error`).
    pub assessment: Option<Assessment>,
    pub freeform: Option<FreeformFit>,
    pub check_error: Option<String>,
}

impl FullFit {
    pub fn lack_of_fit(&self) -> Option<&crate::lack_of_fit::LackOfFit> {
        self.assessment.as_ref().map(|a| &a.lack_of_fit)
    }
}

/// Fits `effect_names` (which may include `freeform`) to the views, then checks the fit.
pub fn fit_all(
    cad: &crate::mesh::TriMesh,
    views: &[View],
    effect_names: &[String],
    opts: &FitOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<FullFit, FitError> {
    let want_freeform = effect_names.iter().any(|n| n == FREEFORM);
    let names: Vec<String> = effect_names
        .iter()
        .filter(|n| *n != FREEFORM)
        .cloned()
        .collect();
    let mut fit = fitting::fit(cad, views, &names, opts, progress)?;
    let target = MeshDistance::new(cad).map_err(|e| FitError::Mesh(e.to_string()))?;
    let edges = SharpEdges::new(cad);
    let bounds = cad.bounding_box();
    let scan = FittedScan {
        target: &target,
        edges: &edges,
        bounds,
        views: fit
            .views
            .iter()
            .zip(views)
            .map(|(vf, v)| (vf.scan_to_cad, v.points.as_slice()))
            .collect(),
        fit_sigma: fit.sigma,
    };
    let model = Recipe::new(fit.effects.iter().map(|e| e.instance.clone()).collect());
    let mut assessment = match assess(&scan, &model) {
        Ok(a) => a,
        Err(e) => {
            return Ok(FullFit {
                fit,
                assessment: None,
                freeform: None,
                check_error: Some(e.to_string()),
            })
        }
    };
    let mut freeform = None;
    let mut check_error = None;
    if want_freeform {
        let effects: Vec<_> = fit.effects.iter().map(|e| e.instance.clone()).collect();
        match fit_freeform(&assessment, &bounds, &effects, views.len(), bounds.center()) {
            Ok(ff) => {
                let (after, _) = after_field(&assessment, &ff.instance);
                assessment.lack_of_fit.after_freeform = Some(after);
                fit.effects.push(FittedEffect {
                    instance: ff.instance.clone(),
                    std_error: vec![],
                    null_reason: vec![],
                });
                freeform = Some(ff);
            }
            Err(e) => check_error = Some(e.to_string()),
        }
    }
    Ok(FullFit {
        fit,
        assessment: Some(assessment),
        freeform,
        check_error,
    })
}

impl FullFit {
    /// The fit file of INTERFACE.md ([`crate::report::fit_file`]) with `lack_of_fit` and,
    /// with a net, `freeform` (how its smoothness was chosen).
    pub fn fit_file(
        &self,
        cad_name: &str,
        factors: indexmap::IndexMap<String, serde_json::Value>,
    ) -> crate::fitfile::FitFile {
        let mut file = crate::report::fit_file(&self.fit, cad_name, factors);
        if let Some(lof) = self.lack_of_fit() {
            file.extra
                .insert("lack_of_fit".into(), serde_json::json!(lof));
        } else if let Some(e) = &self.check_error {
            file.extra.insert(
                "lack_of_fit".into(),
                serde_json::json!({ "significant": null, "reason": e }),
            );
        }
        if let Some(ff) = &self.freeform {
            let net = ff.instance.ffd();
            let b = net.bases();
            file.extra.insert(
                "freeform".into(),
                serde_json::json!({
                    "method": "cubic B-spline net on the part's cuboid, fitted after the effects to their residual with every effect parameter's and each view's 6 rigid directions projected out; smoothness penalty on second differences of the control displacements, weight by generalised cross-validation (GCV)",
                    "criterion": "GCV",
                    "orders": [b[0].order(), b[1].order(), b[2].order()],
                    "counts": net.counts(),
                    "spacing_mm": std::array::from_fn::<f64, 3, _>(|a| {
                        let e = net.cuboid().extent()[a];
                        e / (net.counts()[a] as f64 - 1.0).max(1.0)
                    }),
                    "lambda": ff.lambda,
                    "edf": ff.edf,
                    "gcv": ff.gcv,
                    "points": ff.points,
                    "rms_before_mm": ff.rms_before,
                    "rms_after_mm": ff.rms_after,
                    "max_displacement_mm": ff.max_displacement,
                }),
            );
        }
        file
    }

    /// The terminal summary ([`crate::report::summary`]) with the lack-of-fit sentence.
    pub fn summary(&self, output: &std::path::Path) -> String {
        let mut s = crate::report::summary(&self.fit, output);
        if let Some(ff) = &self.freeform {
            s.push_str(&format!(
                "freeform: net of {} control points (GCV: λ = {:.3e}, {:.0} effective dof), largest displacement {:.4} mm; residual {:.4} → {:.4} mm\n",
                ff.instance.ffd().control_point_count(),
                ff.lambda,
                ff.edf,
                ff.max_displacement,
                ff.rms_before,
                ff.rms_after
            ));
        }
        match (self.lack_of_fit(), &self.check_error) {
            (Some(lof), _) => s.push_str(&format!("{}\n", lof.sentence())),
            (None, Some(e)) => s.push_str(&format!("lack of fit: not assessed ({e})\n")),
            _ => {}
        }
        s
    }
}
