//! What a fit reports, shared by `warpfit fit` and `warpfit serve` so that both write the
//! same fit file to the last digit: the fit file of INTERFACE.md with the project's extras
//! ([`fit_file`]), the human summary ([`summary`]) and the process factors a fit carries
//! ([`parse_factors`]). Units mm; registrations map the scan frame into the CAD frame,
//! `p_cad = R · p_scan + t`.

use std::path::Path;

use indexmap::IndexMap;

use crate::fit::fitting::bodies::{BodiesFit, BodyFit};
use crate::fit::fitting::{Fit, MeshFit};
use crate::model::fitfile::{
    BodyRecord, EffectRecord, FitFile, Registration, ResidualSummary, ViewRecord,
};

/// Why a process-factor list cannot be read; `what` names where it came from (`--factors`).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FactorsError {
    #[error("{what} is not a JSON object: {message}")]
    NotJson { what: String, message: String },
    #[error("{what}: '{item}' is not KEY=VALUE")]
    NotKeyValue { what: String, item: String },
}

/// Parses `k=v,k=v` (numbers stay numbers) or a JSON object; `what` names the source in
/// errors.
pub fn parse_factors(
    text: &str,
    what: &str,
) -> Result<IndexMap<String, serde_json::Value>, FactorsError> {
    let t = text.trim();
    if t.starts_with('{') {
        return serde_json::from_str(t).map_err(|e| FactorsError::NotJson {
            what: what.to_string(),
            message: e.to_string(),
        });
    }
    let mut out = IndexMap::new();
    for part in t.split(',').filter(|s| !s.trim().is_empty()) {
        let (k, v) = part
            .split_once('=')
            .ok_or_else(|| FactorsError::NotKeyValue {
                what: what.to_string(),
                item: part.to_string(),
            })?;
        let v = v.trim();
        let value = match v.parse::<f64>() {
            Ok(x) if x.is_finite() => serde_json::json!(x),
            _ => serde_json::json!(v),
        };
        out.insert(k.trim().to_string(), value);
    }
    Ok(out)
}

/// The fit file of INTERFACE.md with the project's extras.
pub fn fit_file(
    fit: &Fit,
    cad_name: &str,
    factors: IndexMap<String, serde_json::Value>,
) -> FitFile {
    let effects = fit
        .effects
        .iter()
        .map(|fe| {
            let mut rec = EffectRecord::from_instance(&fe.instance);
            rec.name = fe.region_name.clone();
            rec.body = fe.body;
            for (m, spec) in fe.instance.effect().params().iter().enumerate() {
                if let Some(reason) = &fe.null_reason[m] {
                    rec.params.insert(spec.name.to_string(), None);
                    rec.std_error.insert(spec.name.to_string(), None);
                    rec.reasons.insert(spec.name.to_string(), reason.clone());
                } else {
                    rec.std_error.insert(spec.name.to_string(), fe.std_error[m]);
                }
            }
            rec
        })
        .collect();
    let mut file = FitFile::new(effects);
    file.registration = Registration::from_isometry(&fit.views[0].scan_to_cad);
    file.views = fit
        .views
        .iter()
        .map(|v| ViewRecord {
            scan: v.name.clone(),
            registration: Registration::from_isometry(&v.scan_to_cad),
            n_points: Some(v.n_points),
            n_inliers: Some(v.n_inliers),
            rms: Some(v.rms),
        })
        .collect();
    file.residual = Some(ResidualSummary {
        rms: fit.rms,
        n_points: fit.n_points,
        n_inliers: fit.n_inliers,
        rms_before: Some(fit.rms_rigid),
    });
    file.factors = factors;
    let corr: Vec<Vec<f64>> = (0..fit.correlation.nrows())
        .map(|i| {
            (0..fit.correlation.ncols())
                .map(|j| fit.correlation[(i, j)])
                .collect()
        })
        .collect();
    file.extra.insert("cad".into(), serde_json::json!(cad_name));
    file.extra.insert(
        "solver".into(),
        serde_json::json!({
            "method": "joint robust fit: argmin trust region (Steihaug) on the Gauss-Newton model of a Huber cost, correspondences re-computed per outer iteration",
            "termination": fit.termination,
            "outer_iterations": fit.outer_iterations,
            "sigma_mm": fit.sigma,
        }),
    );
    file.extra.insert(
        "correlation".into(),
        serde_json::json!({ "params": fit.param_names, "matrix": corr }),
    );
    file.extra.insert(
        "coverage".into(),
        serde_json::json!(fit
            .views
            .iter()
            .map(|v| serde_json::json!({
                "scan": v.name,
                "upside_down": v.upside_down,
                "inliers_by_face": {"-X": v.face_coverage[0], "+X": v.face_coverage[1], "-Y": v.face_coverage[2],
                                    "+Y": v.face_coverage[3], "-Z": v.face_coverage[4], "+Z": v.face_coverage[5]},
            }))
            .collect::<Vec<_>>()),
    );
    if let Some(input) = input_record(fit) {
        file.extra.insert("input".into(), input);
    }
    for (key, value) in fit.check.file_entries() {
        file.extra.insert(key, value);
    }
    // poses that explained the scan equally well, and how one was chosen
    if let Some(tie) = &fit.tie {
        file.extra.insert("pose_tie".into(), serde_json::json!(tie));
    }
    file.extra.insert(
        "warpfit_version".into(),
        serde_json::json!(env!("CARGO_PKG_VERSION")),
    );
    file
}

/// `input`: what each view lost before the fit (table, other objects, …) and, for a scanned
/// mesh, what its points were (`mesh`, one record per such view); `None` for point clouds
/// that lost nothing.
fn input_record(fit: &Fit) -> Option<serde_json::Value> {
    let meshes: Vec<serde_json::Value> = (fit.views.iter())
        .filter_map(|v| v.mesh.as_ref().map(|m| mesh_record(&v.name, m)))
        .collect();
    let quiet = |v: &crate::fit::fitting::ViewFit| v.left_out.is_empty() && v.touching.is_none();
    if meshes.is_empty() && fit.views.iter().all(quiet) {
        return None;
    }
    let left_out: Vec<serde_json::Value> = fit
        .views
        .iter()
        .flat_map(|v| {
            v.left_out.iter().map(
                move |l| serde_json::json!({"scan": v.name, "reason": l.reason, "points": l.count}),
            )
        })
        .collect();
    let lost: usize = fit
        .views
        .iter()
        .flat_map(|v| &v.left_out)
        .map(|l| l.count)
        .sum();
    let mut input = serde_json::json!({"points": fit.n_points + lost, "kept": fit.n_points, "left_out": left_out});
    if !meshes.is_empty() {
        input["mesh"] = serde_json::json!(meshes);
    }
    // a part cut out of a cluster it shared with what touched it: how
    let touching: Vec<serde_json::Value> = (fit.views.iter())
        .filter_map(|v| {
            let mut t = serde_json::to_value(v.touching.as_ref()?).ok()?;
            t.as_object_mut()?
                .insert("scan".into(), serde_json::json!(v.name));
            Some(t)
        })
        .collect();
    if !touching.is_empty() {
        input["touching"] = serde_json::json!(touching);
    }
    Some(input)
}

/// One scanned mesh's view in `input.mesh` (INTERFACE.md).
fn mesh_record(scan: &str, m: &MeshFit) -> serde_json::Value {
    let s = &m.sampling;
    let interior_why = (s.interior_samples > 0).then(|| {
        format!(
            "{} triangles have an edge longer than {:.4} mm (1/50 of the mesh's bounding-box diagonal): too coarse for the effects, their interiors are sampled ({} samples, which interpolate their corners and add no measurements)",
            s.coarse_triangles, s.coarse_edge_mm, s.interior_samples
        )
    });
    serde_json::json!({
        "scan": scan,
        "vertices": s.vertices,
        "triangles": s.triangles,
        "area_mm2": s.area_mm2,
        "weighting": "area",
        "method": crate::io::surface::METHOD,
        "vertex_points": s.vertex_points,
        "vertices_left_out": s.vertices_left_out,
        "coarse_edge_mm": s.coarse_edge_mm,
        "coarse_triangles": s.coarse_triangles,
        "interior_samples": s.interior_samples,
        "interior_why": interior_why,
        "measurements": m.measurements,
    })
}

/// The human summary: parameter ± standard error, RMS before and after.
pub fn summary(fit: &Fit, output: &Path) -> String {
    let mut s = String::new();
    for v in &fit.views {
        s.push_str(&format!(
            "view {}: {} points, {} inliers, rms {:.4} mm{}\n",
            v.name,
            v.n_points,
            v.n_inliers,
            v.rms,
            if v.upside_down { " (upside down)" } else { "" }
        ));
        if let Some(m) = &v.mesh {
            s.push_str(&format!(
                "  a scanned mesh: {} vertices weighted by area, {} samples inside {} coarse triangles; the standard errors count its {} measured vertices among the inliers\n",
                m.sampling.vertex_points,
                m.sampling.interior_samples,
                m.sampling.coarse_triangles,
                m.measurements
            ));
        }
    }
    for fe in &fit.effects {
        s.push_str(&format!("{}:\n", fe.instance.effect().name()));
        for (m, spec) in fe.instance.effect().params().iter().enumerate() {
            match (&fe.null_reason[m], fe.std_error[m]) {
                (Some(reason), _) => s.push_str(&format!("  {:<7} null — {}\n", spec.name, reason)),
                (None, Some(se)) => s.push_str(&format!(
                    "  {:<7} {:>12.6} ± {:.6} {}\n",
                    spec.name,
                    fe.instance.params()[m],
                    se,
                    spec.unit
                )),
                (None, None) => s.push_str(&format!(
                    "  {:<7} {:>12.6} (fixed) {}\n",
                    spec.name,
                    fe.instance.params()[m],
                    spec.unit
                )),
            }
        }
    }
    s.push_str(&fit.check.summary());
    if let Some(tie) = &fit.tie {
        s.push_str(&tie.summary());
        s.push('\n');
    }
    s.push_str(&format!(
        "rms against the nominal after rigid registration {:.4} mm; against the fitted warpage {:.4} mm ({} of {} points inliers; stopped: {:?})\nwrote {}\n",
        fit.rms_rigid,
        fit.rms,
        fit.n_inliers,
        fit.n_points,
        fit.termination,
        output.display()
    ));
    s
}

/// The fit file and summary of a build job (several bodies, [`crate::fit::fitting::bodies`]),
/// each body's as [`fit_file`] and [`summary`] make them.
impl BodiesFit {
    /// The fit file: with one body, the single-part fit file; with several, the `bodies`
    /// records, every body's effects at the top level in the regions file's order, body 0's
    /// registration and views, and the residual over all bodies.
    pub fn fit_file(
        &self,
        cad_name: &str,
        factors: IndexMap<String, serde_json::Value>,
    ) -> FitFile {
        if let [only] = self.bodies.as_slice() {
            return fit_file(&only.fit, cad_name, factors);
        }
        let files: Vec<FitFile> = self
            .bodies
            .iter()
            .map(|b| fit_file(&b.fit, cad_name, IndexMap::new()))
            .collect();
        let mut placed: Vec<(usize, crate::model::fitfile::EffectRecord)> = self
            .bodies
            .iter()
            .zip(&files)
            .flat_map(|(b, f)| b.order.iter().copied().zip(f.effects.iter().cloned()))
            .collect();
        placed.sort_by_key(|(k, _)| *k);
        let mut file = FitFile::new(placed.into_iter().map(|(_, e)| e).collect());
        file.registration = files[0].registration;
        file.views = files[0].views.clone();
        file.residual = Some(joint_residual(&self.bodies));
        file.factors = factors;
        file.extra.insert("cad".into(), serde_json::json!(cad_name));
        file.bodies = self
            .bodies
            .iter()
            .zip(files)
            .map(|(b, f)| {
                let mut extra = f.extra;
                extra.shift_remove("cad");
                BodyRecord {
                    index: b.index,
                    bounds: b.bounds,
                    registration: f.registration,
                    views: f.views,
                    effects: f.effects,
                    residual: f.residual,
                    extra,
                }
            })
            .collect();
        file
    }

    /// The summary on the terminal: each body's, headed by its index.
    pub fn summary(&self, output: &std::path::Path) -> String {
        if let [only] = self.bodies.as_slice() {
            return summary(&only.fit, output);
        }
        let mut s = String::new();
        for b in &self.bodies {
            s.push_str(&format!(
                "body {} ({:.1} × {:.1} × {:.1} mm):\n",
                b.index,
                b.bounds.extent()[0],
                b.bounds.extent()[1],
                b.bounds.extent()[2]
            ));
            for line in summary(&b.fit, output).lines() {
                if !line.starts_with("wrote ") {
                    s.push_str(&format!("  {line}\n"));
                }
            }
        }
        s.push_str(&format!("wrote {}\n", output.display()));
        s
    }
}

/// The residual over all bodies: points and inliers summed, RMS over all inliers.
fn joint_residual(bodies: &[BodyFit]) -> ResidualSummary {
    let n_inliers: usize = bodies.iter().map(|b| b.fit.n_inliers).sum();
    let mean_sq = |f: &dyn Fn(&Fit) -> f64| {
        let s: f64 = bodies
            .iter()
            .map(|b| f(&b.fit).powi(2) * b.fit.n_inliers as f64)
            .sum();
        (s / n_inliers.max(1) as f64).sqrt()
    };
    ResidualSummary {
        rms: mean_sq(&|f| f.rms),
        n_points: bodies.iter().map(|b| b.fit.n_points).sum(),
        n_inliers,
        rms_before: Some(mean_sq(&|f| f.rms_rigid)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_parse_as_key_values_or_json_and_numbers_stay_numbers() {
        let kv =
            parse_factors("material=PolyPor, binder_entry_pct=15,scale=1", "--factors").unwrap();
        assert_eq!(kv["material"], serde_json::json!("PolyPor"));
        assert_eq!(kv["binder_entry_pct"], serde_json::json!(15.0));
        assert_eq!(kv.get_index(2).map(|(k, _)| k.as_str()), Some("scale"));
        let js = parse_factors(r#" {"material": "PolyPor", "scale": 1.5} "#, "factors").unwrap();
        assert_eq!(js["scale"], serde_json::json!(1.5));
        let e = parse_factors("material", "--factors")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--factors: 'material' is not KEY=VALUE");
        let e = parse_factors("{nope", "factors").unwrap_err().to_string();
        assert!(e.starts_with("factors is not a JSON object: "), "{e}");
    }
}
