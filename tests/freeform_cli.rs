//! Lack of fit and `freeform` through the command line (issue 13): a bar curled and twisted
//! by a recipe whose second entry is a `freeform` net, simulated, fitted with
//! `--effects curling,freeform` and compensated with and without `--drop freeform`.
//! Checked: the lack-of-fit sentence and the plot, `lack_of_fit` and `freeform` in the fit
//! file, the net in its effects, the correction share in the report and on the terminal.

mod common;

use common::warpfit;

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;
use warpfit::geometry::ffd::Ffd;
use warpfit::geometry::Vector3;
use warpfit::model::effects::{effect_by_name, EffectInstance, Frame, Freeform, DEFAULT_MARGIN};
use warpfit::model::fitfile::{EffectRecord, FitFile};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The recipe: the sample bar's curl and a net that turns the cross-section by up to
/// ±0.015 rad at the ends (the long edges move by 0.15 mm): a twist, outside the family.
fn recipe(dir: &Path) -> (PathBuf, PathBuf) {
    let cad_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scans/bar-curl.stl");
    let cad = warpfit::io::read_mesh(&cad_path).unwrap().mesh;
    let bbox = cad.bounding_box();
    let c = bbox.center();
    let ext = bbox.extent();
    let half = [0.5 * ext[0], 0.5 * ext[1], 0.5 * ext[2]];
    let curl = EffectInstance::new(
        effect_by_name("curling").unwrap(),
        bbox,
        vec![25.0, 0.3, 0.2],
    )
    .unwrap();
    let lattice = EffectInstance::new(&Freeform, bbox, vec![]).unwrap();
    let net = lattice.ffd();
    let twist: Vec<Vector3> = net
        .identity_control_points()
        .iter()
        .map(|p| {
            let phi = (0.15 / half[1]) * (p.x - c.x) / half[0];
            Vector3::new(0.0, -phi * (p.z - c.z), phi * (p.y - c.y))
        })
        .collect();
    let ffd = Ffd::new(bbox, net.bases().clone(), twist).unwrap();
    let twisted =
        EffectInstance::with_net(&Freeform, bbox, Frame::Cad, DEFAULT_MARGIN, ffd).unwrap();
    let file = FitFile::new(vec![
        EffectRecord::from_instance(&curl),
        EffectRecord::from_instance(&twisted),
    ]);
    let path = dir.join("twisted.recipe.json");
    file.write(&path).unwrap();
    (cad_path, path)
}

/// The CAD and a scan of it simulated through the twisted recipe with `seed`.
fn twisted_scan(dir: &Path, seed: &str) -> (PathBuf, PathBuf) {
    let (cad, recipe) = recipe(dir);
    let scan = dir.join("twisted.ply");
    let r = warpfit(&[
        "simulate",
        "--cad",
        s(&cad),
        "--recipe",
        s(&recipe),
        "-o",
        s(&scan),
        "--spacing",
        "0.5",
        "--max-edge",
        "1.0",
        "--seed",
        seed,
    ]);
    assert!(r.status.success(), "{}", text(&r));
    (cad, scan)
}

#[test]
fn freeform_is_fitted_reported_and_compensated_or_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = twisted_scan(dir.path(), "13");

    // fit with freeform
    let fit = dir.path().join("fit.json");
    let r = warpfit(&[
        "fit",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan),
        "--effects",
        "curling,freeform",
        "-o",
        s(&fit),
    ]);
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    assert!(
        out.contains("lack of fit: the effects leave") && out.contains("with freeform"),
        "{out}"
    );
    assert!(
        out.contains("freeform: net of 144 control points (GCV"),
        "{out}"
    );
    let png = dir.path().join("fit.lack_of_fit.png");
    assert!(
        png.is_file() && out.contains("fit.lack_of_fit.png"),
        "{out}"
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&fit).unwrap()).unwrap();
    let lof = &v["lack_of_fit"];
    assert_eq!(lof["significant"], Value::Bool(true), "{lof}");
    assert!(lof["noise_mm"].as_f64().unwrap() < 0.03, "{lof}");
    // one view from above: the net takes most of the structure, not yet all of it
    let before = lof["structured_rms_mm"].as_f64().unwrap();
    let after = lof["after_freeform"]["structured_rms_mm"].as_f64().unwrap();
    assert!(after < 0.25 * before, "{lof}");
    assert_eq!(v["freeform"]["criterion"], "GCV");
    let effects = v["effects"].as_array().unwrap();
    assert_eq!(effects.len(), 2);
    assert_eq!(effects[1]["effect"], "freeform");
    assert_eq!(effects[1]["net"]["orders"], serde_json::json!([4, 4, 4]));
    let h2 = effects[0]["params"]["h2"].as_f64().unwrap();
    assert!((h2 - 0.2).abs() < 0.01, "h2 {h2}");

    // compensate the sum: the report says how much comes from freeform
    let comp = dir.path().join("comp.stl");
    let r = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&fit),
        "-o",
        s(&comp),
    ]);
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    let rep: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("comp.report.json")).unwrap(),
    )
    .unwrap();
    let shares = rep["correction_share"].as_array().unwrap();
    assert_eq!(shares.len(), 2, "{rep}");
    let ff = shares[1]["share"].as_f64().unwrap();
    let sum: f64 = shares.iter().map(|x| x["share"].as_f64().unwrap()).sum();
    assert!((sum - 1.0).abs() < 1e-9, "{shares:?}");
    // one view from above: the net also moves the unseen down skin, so its share is large
    // (0.998 measured; open, see issue 13)
    assert!(ff > 0.05 && ff <= 1.0 + 1e-9, "freeform share {ff}");
    assert!(
        out.contains(&format!("{:.1} % comes from freeform", 100.0 * ff)),
        "{out}"
    );

    // --drop freeform: the net is left out of the correction
    let dropped = dir.path().join("dropped.stl");
    let r = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&fit),
        "-o",
        s(&dropped),
        "--drop",
        "freeform",
    ]);
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    assert!(!out.contains("comes from freeform"), "{out}");
    let rep: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("dropped.report.json")).unwrap(),
    )
    .unwrap();
    let shares = rep["correction_share"].as_array().unwrap();
    assert!(
        shares.iter().all(|x| x["effect"] != "freeform"),
        "{shares:?}"
    );
}

/// A plain fit of the same scan (no freeform): the lack of fit is reported, and suggested.
#[test]
fn a_plain_fit_says_the_model_leaves_something_out() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = twisted_scan(dir.path(), "14");
    let fit = dir.path().join("plain.json");
    let r = warpfit(&[
        "fit",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan),
        "--effects",
        "curling",
        "-o",
        s(&fit),
        "--no-plots",
    ]);
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    assert!(out.contains("add freeform to --effects"), "{out}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&fit).unwrap()).unwrap();
    assert_eq!(v["lack_of_fit"]["significant"], Value::Bool(true));
    assert!(v.get("freeform").is_none());
}
