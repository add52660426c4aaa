//! The fit on the sample scans of `scans/` (made by an implementation independent of this
//! project), against their truth files.

mod common;

use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;

fn scans() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

/// A figure GUIDE.md's table of sample results states: a fitted parameter
/// (`effect.param`, in the fit's frame) or `corner` (the largest corner error of the first
/// view, mm), and how far the fit may come out from it (about one standard error: a shift
/// that large is a real change, and the table would then be stale).
type Figure = (&'static str, f64, f64);

/// Fits a sample case and checks parameters and registrations against the truth, and the
/// figures GUIDE.md gives for it.
fn check_case(case: &str, readme: &[Figure]) {
    check_case_with(case, readme, &FitOptions::default())
}

/// [`check_case`] with these fit options.
fn check_case_with(case: &str, readme: &[Figure], opts: &FitOptions) {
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
            weights: None,
            initial: None,
        })
        .collect();
    let names: Vec<String> = truth.effects.iter().map(|e| e.effect.clone()).collect();
    let unobservable: Vec<String> = truth
        .extra
        .get("unobservable")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_default();
    let f = fit(&cad, &views, &names, opts, &NoProgress).unwrap();
    let bbox = cad.bounding_box();
    // a square footprint (the cube) may be registered turned by any quarter turn: when its
    // effects are as symmetric as the part, the scan cannot say which
    let e = bbox.extent();
    let square = (e[0] - e[1]).abs() < 1e-6 * e[0].max(e[1]);
    let mut reg = String::new();
    let mut reg_ok = true;
    let mut quarter_turns = 0;
    for (i, (vf, tv)) in f.views.iter().zip(&truth.views).enumerate() {
        let truth_pose = tv.registration.to_isometry().unwrap();
        let (e, k) = if square {
            common::corner_error_square(&bbox, &vf.scan_to_cad, &truth_pose)
        } else {
            let (e, t) = common::corner_error(&bbox, &vf.scan_to_cad, &truth_pose);
            (e, if t { 2 } else { 0 })
        };
        reg.push_str(&format!(
            "view {}: corner error {e:.4} mm{}\n",
            tv.scan,
            if k > 0 {
                format!(" (turned {}°)", 90 * k)
            } else {
                String::new()
            }
        ));
        reg_ok &= e <= 0.02;
        if i == 0 {
            quarter_turns = k;
        }
    }
    let report = common::check_params_turned(&f, &recipe, &unobservable, &[], quarter_turns);
    let mut first_corner = f64::NAN;
    if let (Some(vf), Some(tv)) = (f.views.first(), truth.views.first()) {
        let truth_pose = tv.registration.to_isometry().unwrap();
        first_corner = if square {
            common::corner_error_square(&bbox, &vf.scan_to_cad, &truth_pose).0
        } else {
            common::corner_error(&bbox, &vf.scan_to_cad, &truth_pose).0
        };
    }
    for &(what, stated, tol) in readme {
        let got = if what == "corner" {
            first_corner
        } else {
            let (effect, param) = what.split_once('.').unwrap();
            f.effects
                .iter()
                .find(|fe| fe.instance.effect().name() == effect)
                .and_then(|fe| {
                    let specs = fe.instance.effect().params();
                    let m = specs.iter().position(|s| s.name == param)?;
                    fe.null_reason[m].is_none().then(|| fe.instance.params()[m])
                })
                .unwrap_or(f64::NAN)
        };
        let ok = (got - stated).abs() <= tol;
        reg_ok &= ok;
        reg.push_str(&format!(
            "GUIDE.md: {what} {stated} ± {tol}: fitted {got}{}\n",
            if ok { "" } else { "   <-- FAIL" }
        ));
    }
    match report {
        Ok(r) if reg_ok => eprintln!("{case}:\n{r}{reg}"),
        Ok(r) | Err(r) => panic!("{case}:\n{r}{reg}"),
    }
}

#[test]
fn bar_curl_all_round() {
    check_case(
        "bar-curl",
        &[
            ("curling.d", 27.5003, 0.0125),
            ("curling.h1", 0.41900, 0.00015),
            ("curling.h2", 0.24397, 0.00014),
            ("corner", 0.0002, 0.0003),
        ],
    );
}

#[test]
fn bar_curl_shrink_top_only_reports_h1_and_sz_null() {
    check_case("bar-curl-shrink", &[("corner", 0.007, 0.002)]);
}

#[test]
fn box_trapezoid_all_round() {
    check_case(
        "box-trapezoid",
        &[
            ("trapezoid.b", 0.43144, 0.00033),
            ("trapezoid.h", 6.582, 0.006),
        ],
    );
}

#[test]
fn frame_blocked_shrinkage_all_round() {
    check_case(
        "frame-blocked",
        &[
            ("blocked_shrinkage.h", 0.28747, 0.00008),
            ("blocked_shrinkage.d1", 7.481, 0.015),
            ("blocked_shrinkage.d2", 15.793, 0.019),
            ("blocked_shrinkage.lambda", 0.389, 0.0019),
        ],
    );
}

#[test]
fn slab_curling_and_trapezoid_two_views() {
    check_case("slab-curl-trap", &[]);
}

/// From the top, the cube's side faces are seen and their pincushion depths are compared
/// like the others; its down skin (`t_zneg`) is not seen and must be `null`. Every face of
/// a cube may be the one on the table and the faces sink by different depths, so the fit
/// needs to be told which lay there (`--rest -z`: as printed; without it, it stops,
/// tests/ties.rs).
#[test]
fn cube_pincushion_top_only_reports_the_down_skin_null() {
    let opts = FitOptions {
        rest: vec![Some(warpfit::fit::fitting::Face::ZNeg)],
        ..FitOptions::default()
    };
    check_case_with("cube-pincushion", &[], &opts);
}
