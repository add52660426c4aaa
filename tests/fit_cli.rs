//! `warpfit fit` end to end through the binary: the fit file of a sample scan in the
//! INTERFACE.md layout (checked against the sample's truth with the tolerances of issue 3),
//! process factors stored in it, and bad scans — empty, all outliers, another part, inches,
//! too few points, an unknown effect — that exit non-zero with one line on stderr naming the
//! problem, no panic and no output file.

mod common;

use common::warpfit;

use std::path::{Path, PathBuf};
use std::process::Output;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use warpfit::geometry::Point3;
use warpfit::model::fitfile::FitFile;

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// `warpfit fit` of `scan` against `cad` into `out` (`--quiet`) with `extra` options.
fn fit(cad: &Path, scan: &Path, effects: &str, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "fit",
        "--cad",
        path_str(cad),
        "--scan",
        path_str(scan),
        "--effects",
        effects,
        "-o",
        path_str(out),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    warpfit(&args)
}

fn as_f64(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

/// A 3×3 rotation in the layout's `[[r11,r12,r13],…]` that is orthonormal.
fn check_rotation(r: &Value) {
    let rows = r.as_array().expect("rotation is a list of rows");
    assert_eq!(rows.len(), 3, "rotation: {r}");
    let m: Vec<Vec<f64>> = rows
        .iter()
        .map(|row| {
            let row = row.as_array().expect("a rotation row is a list");
            assert_eq!(row.len(), 3, "rotation: {r}");
            row.iter().map(|v| as_f64(v, "rotation entry")).collect()
        })
        .collect();
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((dot - want).abs() < 1e-9, "rotation not orthonormal: {r}");
        }
    }
}

#[test]
fn fit_of_the_bar_sample_writes_the_interface_layout_with_factors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bar-curl.fit.json");
    let r = fit(
        &scans().join("bar-curl.stl"),
        &scans().join("bar-curl.ply"),
        "curling",
        &out,
        &["--factors", "material=PolyPor,binder_entry_pct=15"],
    );
    assert!(
        r.status.success(),
        "exit {:?}: {}",
        r.status.code(),
        String::from_utf8_lossy(&r.stderr)
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();

    // INTERFACE.md "The fit file"
    assert_eq!(v["schema"], "warpfit.fit/1");
    check_rotation(&v["registration"]["rotation"]);
    let t = v["registration"]["translation"].as_array().unwrap();
    assert_eq!(t.len(), 3);
    t.iter().for_each(|x| {
        as_f64(x, "translation");
    });
    let effects = v["effects"].as_array().unwrap();
    assert_eq!(effects.len(), 1);
    let e = &effects[0];
    assert_eq!(e["effect"], "curling");
    assert_eq!(e["region"]["min"], serde_json::json!([0.0, 0.0, 0.0]));
    assert_eq!(e["region"]["max"], serde_json::json!([95.0, 20.0, 8.0]));
    for p in ["d", "h1", "h2"] {
        as_f64(&e["params"][p], p);
        assert!(
            as_f64(&e["std_error"][p], p) > 0.0,
            "std_error.{p}: {}",
            e["std_error"]
        );
    }
    let res = &v["residual"];
    let rms = as_f64(&res["rms"], "rms");
    let n_points = res["n_points"].as_u64().unwrap();
    let n_inliers = res["n_inliers"].as_u64().unwrap();
    // the sample's noise is σ = 0.015 mm; its point count is in the truth file
    assert!(rms > 0.01 && rms < 0.02, "residual rms {rms}");
    assert_eq!(n_points, 338_868);
    assert!(
        n_inliers <= n_points && n_inliers as f64 > 0.95 * n_points as f64,
        "{n_inliers} of {n_points}"
    );
    let views = v["views"].as_array().unwrap();
    assert_eq!(views.len(), 1);
    assert_eq!(views[0]["registration"], v["registration"]);

    // --factors: numbers stay numbers
    assert_eq!(
        v["factors"],
        serde_json::json!({"material": "PolyPor", "binder_entry_pct": 15.0})
    );

    // the numbers against the sample's truth (issue 3 tolerances)
    let (fitted, truth) = bar_fit_against_truth(&out, &scans().join("bar-curl.truth.json"));
    for (p, tol) in [("d", 0.3), ("h1", 0.005), ("h2", 0.005)] {
        let f = fitted.effects[0].params[p].unwrap();
        let t = truth.effects[0].params[p].unwrap();
        assert!((f - t).abs() <= tol, "{p}: fitted {f}, truth {t}");
    }
}

/// Reads the fit and the truth file of a tensile-bar scan and checks the registration
/// within 0.02 mm at every corner of the bar (issue 3), allowing the bar's 180° turn.
fn bar_fit_against_truth(fit: &Path, truth: &Path) -> (FitFile, FitFile) {
    let fitted = FitFile::read(fit).unwrap();
    let truth = FitFile::read(truth).unwrap();
    let bbox = warpfit::model::parts::reference_part("tensile-bar")
        .unwrap()
        .bounding_box();
    let (err, _) = common::corner_error(
        &bbox,
        &fitted.registration.to_isometry().unwrap(),
        &truth.registration.to_isometry().unwrap(),
    );
    assert!(err <= 0.02, "corner error {err} mm");
    (fitted, truth)
}

/// A bad input: exit ≠ 0, exactly one line on stderr containing every one of `expect`
/// (case-insensitive), no panic, nothing written into `out_dir`.
fn assert_fails(case: &str, r: &Output, out_dir: &Path, expect: &[&str]) {
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "{case}: exit 0; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{case}: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{case}: not one line: {stderr}");
    let lower = lines[0].to_lowercase();
    for e in expect {
        assert!(
            lower.contains(&e.to_lowercase()),
            "{case}: the message should mention '{e}': {}",
            lines[0]
        );
    }
    let left: Vec<_> = std::fs::read_dir(out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{case}: output left behind: {left:?}");
}

/// The bad scans, against the bar's CAD. Every message names the scan file.
#[test]
fn bad_scans_fail_in_one_line_without_output() {
    const SEED: u64 = 404;
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("fit.json");
    let cad = scans().join("bar-curl.stl");
    let bar = warpfit::io::read_scan(&scans().join("bar-curl.ply")).unwrap();

    // an empty file
    let empty = dir.path().join("empty.ply");
    std::fs::write(&empty, b"").unwrap();
    let r = fit(&cad, &empty, "curling", &out, &[]);
    assert_fails("empty scan", &r, &out_dir, &["empty.ply", "empty"]);

    // only random points in and around the part's box: nothing lies on its surface
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let noise: Vec<Point3> = (0..20_000)
        .map(|_| {
            Point3::new(
                rng.random_range(0.0..95.0),
                rng.random_range(0.0..20.0),
                rng.random_range(0.0..8.0),
            )
        })
        .collect();
    let random = dir.path().join("random.ply");
    warpfit::io::write_ply(&random, &noise, true).unwrap();
    let r = fit(&cad, &random, "curling", &out, &[]);
    assert_fails(
        &format!("all outliers (seed {SEED})"),
        &r,
        &out_dir,
        &["random.ply"],
    );

    // the cube's scan against the bar's CAD
    let cube = scans().join("cube-pincushion.ply");
    let r = fit(&cad, &cube, "curling", &out, &[]);
    assert_fails(
        "wrong part",
        &r,
        &out_dir,
        &["cube-pincushion.ply", "not of this part"],
    );

    // the bar's scan in inches
    let inch: Vec<Point3> = bar.iter().map(|p| Point3::from(p.coords / 25.4)).collect();
    let inches = dir.path().join("bar-inches.ply");
    warpfit::io::write_ply(&inches, &inch, true).unwrap();
    let r = fit(&cad, &inches, "curling", &out, &[]);
    assert_fails("inches", &r, &out_dir, &["bar-inches.ply", "inches"]);

    // 50 points
    let few = dir.path().join("few.ply");
    warpfit::io::write_ply(&few, &bar[..50], true).unwrap();
    let r = fit(&cad, &few, "curling", &out, &[]);
    assert_fails("50 points", &r, &out_dir, &["few.ply", "50 points"]);

    // an unknown effect name, with a good scan
    let r = fit(
        &cad,
        &scans().join("bar-curl.ply"),
        "curling,warp",
        &out,
        &[],
    );
    assert_fails("unknown effect", &r, &out_dir, &["warp"]);
}

/// A wrong part whose footprint is within the scale check's 15 % of the CAD's: the trapezoid
/// box (100 × 20 × 10 mm) scanned, fitted against the tensile bar (95 × 20 × 8 mm), and the
/// other way round. Only about half the points lie on the surface after the fit.
#[test]
fn a_similar_but_wrong_part_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("fit.json");
    let r = fit(
        &scans().join("bar-curl.stl"),
        &scans().join("box-trapezoid.ply"),
        "curling",
        &out,
        &["--no-plots"],
    );
    assert_fails("box scan on the bar", &r, &out_dir, &["box-trapezoid.ply"]);
    let r = fit(
        &scans().join("box-trapezoid.stl"),
        &scans().join("bar-curl.ply"),
        "trapezoid",
        &out,
        &["--no-plots"],
    );
    assert_fails("bar scan on the box", &r, &out_dir, &["bar-curl.ply"]);
}

/// The commands of a reported failure, as the service's load test ran them: a fresh
/// simulated top-only scan of the curled, shrunk bar at scanner density (10⁶ points), fitted
/// with curling and shrinkage. `h1` and `sz` are undetermined from the top; before the fit
/// re-acquired its points with wide gates after freezing one, `sz` drifted to 5.8 % on the
/// subsample, its freeze dropped the top face 0.4 mm out of the gate and the fit ended with
/// "only 38.4 % lie on the part".
#[test]
fn a_fresh_top_only_scan_at_scanner_density_fits_with_h1_and_sz_null() {
    let dir = tempfile::tempdir().unwrap();
    let (scan, truth_out, out) = (
        dir.path().join("s1.ply"),
        dir.path().join("t1.json"),
        dir.path().join("f1.json"),
    );
    let cad = scans().join("bar-curl-shrink.stl");
    let r = warpfit(&[
        "simulate",
        "--cad",
        path_str(&cad),
        "--recipe",
        path_str(&scans().join("bar-curl-shrink.truth.json")),
        "--spacing",
        "0.143",
        "--seed",
        "1",
        "--turn-deg",
        "37",
        "--offset",
        "120,30,0",
        "-o",
        path_str(&scan),
        "--truth",
        path_str(&truth_out),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let r = fit(&cad, &scan, "curling,shrinkage", &out, &["--no-plots"]);
    assert!(
        r.status.success(),
        "exit {:?}: {}",
        r.status.code(),
        String::from_utf8_lossy(&r.stderr)
    );
    // the registration's z rests on sz = mean(sx, sy) from the top (GUIDE.md, Results): 0.007 mm here
    let (fitted, truth) = bar_fit_against_truth(&out, &truth_out);
    for (e, p, tol) in [
        (0, "d", 0.3),
        (0, "h2", 0.005),
        (1, "sx", 0.0002),
        (1, "sy", 0.0002),
    ] {
        let f = fitted.effects[e].params[p].unwrap_or(f64::NAN);
        let t = truth.effects[e].params[p].unwrap();
        assert!((f - t).abs() <= tol, "{p}: fitted {f}, truth {t}");
    }
    for (e, p) in [(0, "h1"), (1, "sz")] {
        assert_eq!(fitted.effects[e].params[p], None, "{p} must be null");
        assert!(
            fitted.effects[e].reasons[p].contains("down skin"),
            "{p}: {}",
            fitted.effects[e].reasons[p]
        );
    }
}
