//! The fit on the sample scans of `shared/scans` (copies in `scans/`), made by an
//! implementation independent of this project, against their truth files.

mod common;

use warpfit::fitfile::FitFile;
use warpfit::fitting::{fit, FitOptions, View};
use warpfit::progress::NoProgress;
use warpfit::recipe::Recipe;

fn scans() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

/// Fits a sample case and checks parameters and registrations; `skip` names parameters not
/// to compare.
fn check_case(case: &str, skip: &[&str]) {
    let dir = scans();
    let truth_path = dir.join(format!("{case}.truth.json"));
    let truth = FitFile::read(&truth_path).unwrap();
    let recipe = Recipe::from_fit(&truth, &truth_path).unwrap();
    let cad = warpfit::io::read_mesh(&dir.join(format!("{case}.stl")))
        .unwrap()
        .mesh;
    let views: Vec<View> = truth
        .views
        .iter()
        .map(|v| View {
            name: v.scan.clone(),
            points: warpfit::io::read_scan(&dir.join(&v.scan)).unwrap(),
            initial: None,
        })
        .collect();
    let names: Vec<String> = truth.effects.iter().map(|e| e.effect.clone()).collect();
    let unobservable: Vec<String> = truth
        .extra
        .get("unobservable")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_default();
    let f = fit(&cad, &views, &names, &FitOptions::default(), &NoProgress).unwrap();
    let bbox = cad.bounding_box();
    let mut reg = String::new();
    let mut reg_ok = true;
    let mut turned = false;
    for (i, (vf, tv)) in f.views.iter().zip(&truth.views).enumerate() {
        let (e, t) = common::corner_error(
            &bbox,
            &vf.scan_to_cad,
            &tv.registration.to_isometry().unwrap(),
        );
        reg.push_str(&format!(
            "view {}: corner error {e:.4} mm{}\n",
            tv.scan,
            if t { " (turned 180°)" } else { "" }
        ));
        reg_ok &= e <= 0.02;
        if i == 0 {
            turned = t;
        }
    }
    let report = common::check_params(&f, &recipe, &unobservable, skip, turned);
    match report {
        Ok(r) if reg_ok => eprintln!("{case}:\n{r}{reg}"),
        Ok(r) | Err(r) => panic!("{case}:\n{r}{reg}"),
    }
}

#[test]
fn bar_curl_all_round() {
    check_case("bar-curl", &[]);
}

#[test]
fn bar_curl_shrink_top_only_reports_h1_and_sz_null() {
    check_case("bar-curl-shrink", &[]);
}

#[test]
fn box_trapezoid_all_round() {
    check_case("box-trapezoid", &[]);
}

#[test]
fn frame_blocked_shrinkage_all_round() {
    check_case("frame-blocked", &[]);
}

#[test]
fn slab_curling_and_trapezoid_two_views() {
    check_case("slab-curl-trap", &[]);
}

/// The sample cube's scan shows the −X and −Y faces flat although its truth file gives them
/// the same depth as +X and +Y (checked by mapping the scan with the true registration: the
/// middle of those faces lies at 0.0002 mm, of +X/+Y at −0.2875 mm). The fit reports what the
/// scan shows; only the faces on which the scan and the truth file agree are compared.
#[test]
fn cube_pincushion_top_only_reports_the_down_skin_null() {
    check_case(
        "cube-pincushion",
        &["pincushion.t_xneg", "pincushion.t_yneg"],
    );
}
