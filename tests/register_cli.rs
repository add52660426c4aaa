//! `warpfit register`, `fit` and `compensate` through the binary on what real scans bring: a
//! scan turned by a random rotation (handheld), an open reference mesh (a scanned master
//! part without its down skin), and scans in the wrong units. Bad inputs exit non-zero with
//! one line on stderr naming the file, no panic and no output file.

mod common;

use common::warpfit;

use std::path::{Path, PathBuf};
use std::process::Output;

use nalgebra::{Translation3, UnitQuaternion};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Isometry3, Point3, Vector3};
use warpfit::model::fitfile::FitFile;

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

fn assert_fails(case: &str, r: &Output, out_dir: &Path, expect: &[&str]) {
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "{case}: exit 0; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{case}: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{case}: not one line: {stderr}");
    for e in expect {
        assert!(
            lines[0].contains(e),
            "{case}: should mention '{e}': {}",
            lines[0]
        );
    }
    let left: Vec<_> = std::fs::read_dir(out_dir).unwrap().collect();
    assert!(left.is_empty(), "{case}: output left behind");
}

/// A fixed "handheld" pose: turned about a skew axis by 131°, far from the table's frame.
fn handheld() -> Isometry3 {
    Isometry3::from_parts(
        Translation3::new(212.0, -48.0, 333.0),
        UnitQuaternion::from_scaled_axis(
            Vector3::new(0.3, -0.8, 0.52).normalize() * 131f64.to_radians(),
        ),
    )
}

/// The bar's sample scan moved by a rigid motion registers to the same place as the
/// original: `scan_to_cad` of the moved scan is the truth composed with the motion's inverse,
/// within 0.1 mm at the corners (the rigid ICP leans the curled bar either way).
#[test]
fn register_finds_a_handheld_pose() {
    let dir = tempfile::tempdir().unwrap();
    let moved = dir.path().join("moved.ply");
    let out = dir.path().join("reg.json");
    let pts = warpfit::io::read_scan(&scans().join("bar-curl.ply")).unwrap();
    let m = handheld();
    let moved_pts: Vec<Point3> = pts.iter().map(|p| m * p).collect();
    warpfit::io::write_ply(&moved, &moved_pts, true).unwrap();
    let cad = scans().join("bar-curl.stl");
    let r = warpfit(&[
        "register",
        "--cad",
        s(&cad),
        "--scan",
        s(&moved),
        "-o",
        s(&out),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let got = FitFile::read(&out)
        .unwrap()
        .registration
        .to_isometry()
        .unwrap();
    let truth = FitFile::read(&scans().join("bar-curl.truth.json"))
        .unwrap()
        .registration
        .to_isometry()
        .unwrap()
        * m.inverse();
    let bbox = warpfit::model::parts::reference_part("tensile-bar")
        .unwrap()
        .bounding_box();
    let (e, _) = common::corner_error(&bbox, &got, &truth);
    assert!(e <= 0.1, "corner error {e} mm");
}

/// The bar's CAD without its two bottom triangles: an open reference, as a master part
/// scanned from above is. `register` and `distance` work on it with the top-only sample scan;
/// `fit` and `compensate` say that they need a closed CAD.
#[test]
fn an_open_reference_registers_but_fit_and_compensate_refuse_it() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let cad = warpfit::io::read_mesh(&scans().join("bar-curl-shrink.stl"))
        .unwrap()
        .mesh;
    let z0 = cad.bounding_box().min[2];
    let kept: Vec<[u32; 3]> = cad
        .triangles()
        .iter()
        .copied()
        .filter(|t| {
            !t.iter()
                .all(|&v| (cad.vertices()[v as usize].z - z0).abs() < 1e-9)
        })
        .collect();
    assert!(kept.len() < cad.triangles().len());
    let open = TriMesh::new(cad.vertices().to_vec(), kept).unwrap();
    assert!(!open.is_closed());
    let open_path = dir.path().join("open.stl");
    warpfit::io::write_stl(&open_path, &open).unwrap();
    let scan = scans().join("bar-curl-shrink.ply");

    let reg = dir.path().join("reg.json");
    let r = warpfit(&[
        "register",
        "--cad",
        s(&open_path),
        "--scan",
        s(&scan),
        "-o",
        s(&reg),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let f = FitFile::read(&reg).unwrap();
    assert!(f.views[0].rms.unwrap() < 0.2, "rms {:?}", f.views[0].rms);

    let dist = dir.path().join("d.csv");
    let r = warpfit(&[
        "distance",
        "--mesh",
        s(&open_path),
        "--points",
        s(&scan),
        "-o",
        s(&dist),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    let out = out_dir.join("fit.json");
    let r = warpfit(&[
        "fit",
        "--cad",
        s(&open_path),
        "--scan",
        s(&scan),
        "--effects",
        "curling",
        "-o",
        s(&out),
        "-q",
    ]);
    assert_fails(
        "fit on an open CAD",
        &r,
        &out_dir,
        &["open.stl", "open mesh", "closed CAD"],
    );
    let out = out_dir.join("comp.stl");
    let r = warpfit(&[
        "compensate",
        "--cad",
        s(&open_path),
        "--fit",
        s(&scans().join("bar-curl.truth.json")),
        "-o",
        s(&out),
    ]);
    assert_fails(
        "compensate an open CAD",
        &r,
        &out_dir,
        &["open.stl", "open mesh", "closed CAD"],
    );
}

/// The bar's scan in metres, and scaled 25.4× up: errors that name `--scan-units`.
#[test]
fn scans_in_other_units_name_the_option() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let cad = scans().join("bar-curl.stl");
    let pts = warpfit::io::read_scan(&scans().join("bar-curl.ply")).unwrap();
    for (name, factor, words) in [
        ("metres.ply", 1e-3, vec!["metres", "--scan-units"]),
        ("big.ply", 25.4, vec!["--scan-units", "--cad-units"]),
    ] {
        let path = dir.path().join(name);
        let scaled: Vec<Point3> = pts
            .iter()
            .map(|p| Point3::from(p.coords * factor))
            .collect();
        warpfit::io::write_ply(&path, &scaled, true).unwrap();
        let out = out_dir.join("reg.json");
        let r = warpfit(&[
            "register",
            "--cad",
            s(&cad),
            "--scan",
            s(&path),
            "-o",
            s(&out),
        ]);
        let mut expect = vec![name];
        expect.extend(words);
        assert_fails(name, &r, &out_dir, &expect);
    }
}
