//! `warpfit simulate` end to end: the file it writes, the truth beside it, reproducibility
//! and failures that leave no output behind.

use std::path::{Path, PathBuf};
use std::process::Command;

use warpfit::geometry::{Point3, Vector3};
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn simulate(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .arg("simulate")
        .arg("--cad")
        .arg(scans().join("bar-curl.stl"))
        .arg("--recipe")
        .arg(scans().join("bar-curl.truth.json"))
        .arg("-o")
        .arg(out)
        .args(if extra.contains(&"--spacing") {
            &[][..]
        } else {
            &["--spacing", "1.5"][..]
        })
        .args(if extra.contains(&"--max-edge") {
            &[][..]
        } else {
            &["--max-edge", "1.0"][..]
        })
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn a_posed_scan_and_its_truth_map_back_onto_the_warped_part() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bar.ply");
    let truth = dir.path().join("bar.truth.json");
    let r = simulate(
        &out,
        &[
            "--seed",
            "9",
            "--noise",
            "0",
            "--outliers",
            "0",
            "--turn-deg",
            "-25",
            "--tilt-deg",
            "1.5,-1",
            "--offset",
            "-150,40,2",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let points = warpfit::io::read_scan(&out).unwrap();
    assert!(points.len() > 10_000, "{}", points.len());
    let fit = FitFile::read(&truth).unwrap();
    assert_eq!(fit.views.len(), 1);
    assert_eq!(fit.views[0].n_points, Some(points.len()));
    let recipe = Recipe::from_fit(&fit, &truth).unwrap();
    let scan_to_cad = fit.registration.to_isometry().unwrap();
    // the turn of the part: CAD X seen in the scanner frame
    let x_scan = scan_to_cad.rotation.inverse() * Vector3::x();
    assert!((x_scan.y.atan2(x_scan.x).to_degrees() + 25.0).abs() < 0.2);
    // noise-free points (PLY holds float32) land on the nominal bar after the inverse warp
    let opts = warpfit::geometry::ffd::InverseOptions::default();
    let mut worst: f64 = 0.0;
    for p in &points {
        let q: Point3 =
            warpfit::geometry::ffd::DisplacementField::inverse(&recipe, &(scan_to_cad * p), &opts)
                .unwrap();
        let c = [47.5, 10.0, 4.0];
        let h = [47.5, 10.0, 4.0];
        let d: Vec<f64> = (0..3).map(|a| (q[a] - c[a]).abs() - h[a]).collect();
        let dist = d.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt()
            + d[0].max(d[1]).max(d[2]).min(0.0);
        worst = worst.max(dist.abs());
    }
    // float32 coordinates of ~200 mm carry ~1e-5 mm
    assert!(
        worst < 5e-5,
        "worst distance to the nominal bar {worst:e} mm"
    );
}

#[test]
fn the_same_seed_writes_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a.ply"),
        dir.path().join("b.ply"),
        dir.path().join("c.ply"),
    );
    assert!(simulate(&a, &["--seed", "4"]).status.success());
    assert!(simulate(&b, &["--seed", "4"]).status.success());
    assert!(simulate(&c, &["--seed", "5"]).status.success());
    let (a, b, c) = (
        std::fs::read(a).unwrap(),
        std::fs::read(b).unwrap(),
        std::fs::read(c).unwrap(),
    );
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn bad_options_fail_in_one_line_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.ply");
    for extra in [
        &["--noise", "-1"][..],
        &["--outliers", "1.5"],
        &["--spacing", "0"],
        &["--offset", "1,2"],
        &["--tilt-deg", "1,2,3"],
        &["--max-edge", "0.0001"],
    ] {
        let r = simulate(&out, extra);
        assert_eq!(r.status.code(), Some(1), "{extra:?}");
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{extra:?}: {err}");
        assert!(err.starts_with("warpfit: error: "), "{err}");
        assert!(!out.exists(), "{extra:?} left {}", out.display());
    }
    let r = Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(["simulate", "--cad", "missing.stl", "--recipe"])
        .arg(scans().join("bar-curl.truth.json"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("missing.stl"));
    assert!(!out.exists());
}
