//! The readers through the CLI: units scale at read time (a scan in inches or metres
//! registers exactly like the same scan in mm), a scanned mesh is a scan, a height grid is
//! read only with its pitches, an E57 of several scans gives views, and odd-but-readable
//! files warn on stderr.

mod common;

use common::warpfit;

use std::path::{Path, PathBuf};
use std::process::Output;

use warpfit::geometry::Point3;

fn ok(args: &[&str]) -> Output {
    let out = warpfit(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn registration(path: &Path) -> Vec<f64> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let r = &v["registration"];
    let mut out: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| r["rotation"][i][j].as_f64().unwrap())
        .collect();
    out.extend((0..3).map(|k| r["translation"][k].as_f64().unwrap()));
    out
}

#[test]
fn a_scan_in_inches_and_a_cad_in_metres_register_as_in_mm() {
    let dir = tempfile::tempdir().unwrap();
    let cad = scans().join("bar-curl.stl");
    let scan = scans().join("bar-curl.ply");
    let points = warpfit::io::read_scan(&scan).unwrap();
    let inches: Vec<Point3> = points
        .iter()
        .map(|p| Point3::from(p.coords / 25.4))
        .collect();
    let scan_in = dir.path().join("bar-in.xyz");
    let text: String = inches
        .iter()
        .map(|p| format!("{:?} {:?} {:?}\n", p.x, p.y, p.z))
        .collect();
    std::fs::write(&scan_in, text).unwrap();
    let mesh = warpfit::io::read_mesh(&cad).unwrap().mesh;
    let metres = mesh
        .map_vertices(|p| Point3::from(p.coords / 1000.0))
        .unwrap();
    let cad_m = dir.path().join("bar-m.stl");
    warpfit::io::write_stl(&cad_m, &metres).unwrap();

    let mm = dir.path().join("mm.json");
    ok(&[
        "register",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan),
        "-o",
        s(&mm),
    ]);
    let scaled = dir.path().join("scaled.json");
    ok(&[
        "register",
        "--cad",
        s(&cad_m),
        "--cad-units",
        "m",
        "--scan",
        s(&scan_in),
        "--scan-units",
        "in",
        "-o",
        s(&scaled),
    ]);
    let (a, b) = (registration(&mm), registration(&scaled));
    for k in 0..12 {
        // the CAD went through f32 in metres: ~1e-5 mm of rounding
        assert!(
            (a[k] - b[k]).abs() < 1e-3,
            "entry {k}: {} vs {}",
            a[k],
            b[k]
        );
    }
    // without the option the inch scan is 25.4× too small: the library's check says so
    // (the wording lives with the registration), and no file is written
    let none = dir.path().join("none.json");
    let out = warpfit(&[
        "register",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan_in),
        "-o",
        s(&none),
    ]);
    assert!(!out.status.success());
    assert!(!none.exists());
    // and info reports the scan in mm when told its unit
    let info: serde_json::Value =
        serde_json::from_slice(&ok(&["info", "--json", "--scan-units", "in", s(&scan_in)]).stdout)
            .unwrap();
    assert_eq!(info["units"], "in");
    let direct: serde_json::Value =
        serde_json::from_slice(&ok(&["info", "--json", s(&scan)]).stdout).unwrap();
    for a in 0..3 {
        let (x, y) = (
            info["max"][a].as_f64().unwrap(),
            direct["max"][a].as_f64().unwrap(),
        );
        assert!((x - y).abs() < 1e-9 * (1.0 + y.abs()), "{x} {y}");
    }
    let e = warpfit(&["info", "--scan-units", "ft", s(&scan)]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("mm, m, in"));
}

#[test]
fn a_scanned_mesh_registers_and_distances_follow_the_units() {
    let dir = tempfile::tempdir().unwrap();
    let cad = scans().join("bar-curl.stl");
    let out = dir.path().join("reg.json");
    ok(&[
        "register",
        "--cad",
        s(&cad),
        "--scan",
        s(&cad),
        "-o",
        s(&out),
    ]);
    // the box's scanned mesh is the box: the identity, or a half turn that maps the box onto
    // itself (INTERFACE.md: each of the equivalent registrations of a symmetric part is
    // right; the mesh's samples are as symmetric as the box)
    let r = registration(&out);
    let signs = [r[0].signum(), r[4].signum(), r[8].signum()];
    let centre = [47.5, 10.0, 4.0];
    for i in 0..3 {
        for j in 0..3 {
            let want = if i == j { signs[i] } else { 0.0 };
            assert!((r[3 * i + j] - want).abs() < 1e-6, "rotation {i}{j}: {r:?}");
        }
        let t = centre[i] - signs[i] * centre[i];
        assert!((r[9 + i] - t).abs() < 1e-6, "translation {i}: {r:?}");
    }
    assert_eq!(signs.iter().product::<f64>(), 1.0, "{r:?}");
    // distance: points 1 mm above the top face, given in metres, against the CAD in mm
    let pts = dir.path().join("p.xyz");
    std::fs::write(&pts, "0.0475 0.010 0.009\n0.010 0.005 0.009\n").unwrap();
    let csv = dir.path().join("d.csv");
    ok(&[
        "distance",
        "--mesh",
        s(&cad),
        "--points",
        s(&pts),
        "--scan-units",
        "m",
        "-o",
        s(&csv),
    ]);
    let text = std::fs::read_to_string(&csv).unwrap();
    for row in text.lines().skip(1) {
        let d: f64 = row.split(',').next().unwrap().parse().unwrap();
        assert!((d - 1.0).abs() < 1e-9, "{row}");
    }
}

#[test]
fn grids_need_their_pitches_and_e57_scans_can_be_views() {
    let dir = tempfile::tempdir().unwrap();
    let row: Vec<String> = (0..20).map(|c| format!("{}", 100 + c)).collect();
    let grid = dir.path().join("profile.csv");
    std::fs::write(&grid, format!("{0}\n{0}\n{0}\n", row.join(","))).unwrap();
    let e = warpfit(&["info", s(&grid)]);
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(!e.status.success());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("height grid of 3×20") && err.contains("--grid-pitch"),
        "{err}"
    );
    let out = ok(&["info", "--json", "--grid-pitch", "0.5,2,0.01", s(&grid)]);
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["points"], 60);
    assert_eq!(info["grid"]["columns"], 20);
    for (a, want) in [9.5, 4.0, 119.0 * 0.01].iter().enumerate() {
        assert_eq!(info["max"][a].as_f64().unwrap(), *want, "{info}");
    }

    use e57::{E57Writer, Record, RecordValue};
    let path = dir.path().join("two.e57");
    let mut w = E57Writer::from_file(&path, "readers-cli-test").unwrap();
    for (k, n) in [(0, 30usize), (1, 12)] {
        let proto = vec![
            Record::CARTESIAN_X_F64,
            Record::CARTESIAN_Y_F64,
            Record::CARTESIAN_Z_F64,
        ];
        let mut pc = w.add_pointcloud(&format!("guid-{k}"), proto).unwrap();
        pc.set_name(Some(format!("station-{k}")));
        for i in 0..n {
            let v = |x: f64| RecordValue::Double(x);
            pc.add_point(vec![v(0.001 * i as f64), v(k as f64), v(0.0)])
                .unwrap();
        }
        pc.finalize().unwrap();
    }
    w.finalize().unwrap();
    drop(w);
    let out = ok(&["info", "--json", s(&path)]);
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["points"], 42);
    let views = info["views"].as_array().unwrap();
    assert_eq!(views.len(), 2);
    assert!(views[1]["name"].as_str().unwrap().ends_with("#station-1"));
    assert_eq!(views[1]["points"], 12);
    let read = warpfit::io::read_scan_with(
        &path,
        &warpfit::io::ScanOptions {
            e57: warpfit::io::E57Mode::Views,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(read.views[1].points[0], Point3::new(0.0, 1000.0, 0.0));
}

#[test]
fn odd_but_readable_files_warn_on_stderr() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/formats");
    let stl = corpus.join("stl/numpystl_stl_binary_HalfDonut.stl");
    let out = ok(&["info", "--json", s(&stl)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("warning: ") && err.contains("1 trailing bytes"),
        "{err}"
    );
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["triangles"], 288);
    // as a scan, a CAD-like mesh (every triangle longer than 1/50 of the diagonal) is its
    // interior samples
    let sampling = &info["scan_sampling"];
    assert_eq!(sampling["coarse_triangles"], 288);
    assert_eq!(sampling["vertex_points"], 0);
    assert!(
        sampling["interior_samples"].as_u64().unwrap() > 10_000,
        "{sampling}"
    );
    assert_eq!(sampling["points"], sampling["interior_samples"]);
}

/// `fit --e57 views`: the two views of the slab sample, written as the two scans of one E57
/// file (metres, no poses), are fitted as two views with their own registrations, and the
/// curling comes out as the truth file planted it.
#[test]
fn an_e57_of_two_scans_fits_as_two_views() {
    use e57::{E57Writer, Record, RecordValue};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("slab.e57");
    let mut w = E57Writer::from_file(&path, "readers-cli-views").unwrap();
    for side in ["top", "bottom"] {
        let points =
            warpfit::io::read_scan(&scans().join(format!("slab-curl-trap.{side}.ply"))).unwrap();
        let proto = vec![
            Record::CARTESIAN_X_F64,
            Record::CARTESIAN_Y_F64,
            Record::CARTESIAN_Z_F64,
        ];
        let mut pc = w.add_pointcloud(side, proto).unwrap();
        pc.set_name(Some(side.to_string()));
        for p in points {
            let v = |x: f64| RecordValue::Double(x / 1000.0);
            pc.add_point(vec![v(p.x), v(p.y), v(p.z)]).unwrap();
        }
        pc.finalize().unwrap();
    }
    w.finalize().unwrap();
    drop(w);
    let fit = dir.path().join("fit.json");
    ok(&[
        "fit",
        "--cad",
        s(&scans().join("slab-curl-trap.stl")),
        "--scan",
        s(&path),
        "--e57",
        "views",
        "--effects",
        "curling,trapezoid",
        "-o",
        s(&fit),
        "--no-plots",
        "-q",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&fit).unwrap()).unwrap();
    let views = v["views"].as_array().unwrap();
    assert_eq!(views.len(), 2, "{v}");
    assert!(views[0]["scan"].as_str().unwrap().ends_with("#top"));
    assert!(views[1]["scan"].as_str().unwrap().ends_with("#bottom"));
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scans().join("slab-curl-trap.truth.json")).unwrap())
            .unwrap();
    let curl = |f: &serde_json::Value, k: &str| {
        f["effects"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["effect"] == "curling")
            .unwrap()["params"][k]
            .as_f64()
            .unwrap()
    };
    for k in ["h1", "h2"] {
        let (got, want) = (curl(&v, k), curl(&truth, k));
        assert!((got - want).abs() < 0.02, "{k}: {got} vs {want}");
    }
}
