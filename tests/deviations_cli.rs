//! The deviation cloud (`warpfit fit --deviations`) and the compensation preview
//! (`warpfit compensate --preview`) read back with the tests' own PLY reader
//! (`tests/common/ply.rs`, not warpfit's), on a bar simulated with the sample's curl:
//!
//! - the header is binary little-endian and names the `scalar_` properties; the cloud holds
//!   every point the fit used (the fit file's `n_points`, `n_inliers` of them inliers);
//! - `scalar_deviation` is the signed distance of the file's own point to the nominal CAD
//!   (brute force over its triangles) to 1e-5 mm, `scalar_residual`'s RMS over the inliers
//!   is the simulated noise's, the normals are the nominal faces';
//! - the same bytes with 1 and 2 threads; `--deviations-max` keeps an even stride of them;
//! - a folder that does not exist, a target the rename cannot replace, and
//!   `--deviations-max 0` fail with one line naming the problem and leave no file;
//! - the preview has the compensated STL's vertices, and `scalar_predisplacement` is
//!   `(compensated − nominal)·n` of the nominal face under each vertex.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::ply::{parse, Ply};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn run(args: &[&str], threads: &str) -> Output {
    Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .env("RAYON_NUM_THREADS", threads)
        .output()
        .expect("the warpfit binary runs")
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The sample bar's CAD and a scan of it curled by the sample's truth (seeded).
fn scene(dir: &Path) -> (PathBuf, PathBuf) {
    let cad = repo().join("scans/bar-curl.stl");
    let scan = dir.join("scan.ply");
    let recipe = repo().join("scans/bar-curl.truth.json");
    ok(&run(
        &[
            "simulate",
            "--cad",
            s(&cad),
            "--recipe",
            s(&recipe),
            "-o",
            s(&scan),
            "--spacing",
            "0.7",
            "--max-edge",
            "1.0",
            "--seed",
            "22",
        ],
        "2",
    ));
    (cad, scan)
}

fn fit_args<'a>(cad: &'a Path, scan: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "fit",
        "--cad",
        s(cad),
        "--scan",
        s(scan),
        "--effects",
        "curling",
        "-o",
        s(out),
        "--no-plots",
        "--quiet",
    ]
}

/// The triangles of a binary STL, as f64 corners.
fn stl_triangles(bytes: &[u8]) -> Vec<[[f64; 3]; 3]> {
    let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as usize;
    assert_eq!(bytes.len(), 84 + 50 * n, "a binary STL");
    (0..n)
        .map(|t| {
            let at = |k: usize| {
                let o = 84 + 50 * t + 12 + 4 * k;
                f64::from(f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()))
            };
            [0, 1, 2].map(|c| [at(3 * c), at(3 * c + 1), at(3 * c + 2)])
        })
        .collect()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The closest point of triangle `t` to `p` (Ericson, "Real-Time Collision Detection" 5.1.5).
fn closest_on(p: [f64; 3], [a, b, c]: [[f64; 3]; 3]) -> [f64; 3] {
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let at = |v: f64, w: f64| {
        [
            a[0] + v * ab[0] + w * ac[0],
            a[1] + v * ab[1] + w * ac[1],
            a[2] + v * ab[2] + w * ac[2],
        ]
    };
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return at(d1 / (d1 - d3), 0.0);
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return at(0.0, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [
            b[0] + w * (c[0] - b[0]),
            b[1] + w * (c[1] - b[1]),
            b[2] + w * (c[2] - b[2]),
        ];
    }
    let denom = 1.0 / (va + vb + vc);
    at(vb * denom, vc * denom)
}

/// Signed distance to a convex closed mesh: the distance to its nearest triangle, negative
/// inside every face's half-space.
fn signed_distance(p: [f64; 3], tris: &[[[f64; 3]; 3]]) -> f64 {
    let d = tris
        .iter()
        .map(|t| {
            let q = closest_on(p, *t);
            dot(sub(p, q), sub(p, q)).sqrt()
        })
        .fold(f64::INFINITY, f64::min);
    let outside = tris.iter().any(|t| {
        let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
        dot(sub(p, t[0]), n) > 0.0
    });
    if outside {
        d
    } else {
        -d
    }
}

fn vertex_rows(ply: &Ply) -> Vec<Vec<f64>> {
    ply.element("vertex").rows.clone()
}

fn one_line_naming(o: &Output, what: &str) {
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(what), "{err}");
}

#[test]
fn the_deviation_cloud_holds_every_point_with_its_distances() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = scene(dir.path());
    let tris = stl_triangles(&std::fs::read(&cad).unwrap());
    // the sign rule of `signed_distance` needs a convex CAD: every corner behind every face
    for t in &tris {
        let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
        assert!(tris.iter().flatten().all(|c| dot(sub(*c, t[0]), n) < 1e-6));
    }
    let fit = dir.path().join("fit.json");
    let dev = dir.path().join("dev.ply");
    let mut args = fit_args(&cad, &scan, &fit);
    args.extend(["--deviations", s(&dev)]);
    ok(&run(&args, "1"));
    let bytes = std::fs::read(&dev).unwrap();
    let ply = parse(&bytes);
    assert_eq!(ply.format, "binary_little_endian");
    for p in [
        "scalar_deviation",
        "scalar_residual",
        "scalar_inlier",
        "scalar_view",
    ] {
        assert!(
            ply.header.contains(&format!("property float {p}\n")),
            "{}",
            ply.header
        );
    }
    let v = ply.element("vertex");
    let names: Vec<&str> = v.properties.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "x",
            "y",
            "z",
            "nx",
            "ny",
            "nz",
            "scalar_deviation",
            "scalar_residual",
            "scalar_inlier",
            "scalar_view",
            "red",
            "green",
            "blue"
        ]
    );
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&fit).unwrap()).unwrap();
    let n_points = file["residual"]["n_points"].as_u64().unwrap() as usize;
    let n_inliers = file["residual"]["n_inliers"].as_u64().unwrap() as usize;
    assert_eq!(v.count, n_points);
    let inlier = v.column("scalar_inlier");
    assert!(inlier.iter().all(|&f| f == 0.0 || f == 1.0));
    assert_eq!(inlier.iter().filter(|&&f| f == 1.0).count(), n_inliers);
    assert!(v.column("scalar_view").iter().all(|&k| k == 0.0));

    // the deviation against the nominal, recomputed from the file's coordinates
    let (x, y, z) = (v.column("x"), v.column("y"), v.column("z"));
    let (nx, ny, nz) = (v.column("nx"), v.column("ny"), v.column("nz"));
    let deviation = v.column("scalar_deviation");
    let mut worst: f64 = 0.0;
    for i in 0..v.count {
        let want = signed_distance([x[i], y[i], z[i]], &tris);
        worst = worst.max((deviation[i] - want).abs());
        let n = [nx[i], ny[i], nz[i]];
        assert!((dot(n, n).sqrt() - 1.0).abs() < 1e-6, "normal {i}: {n:?}");
    }
    println!("largest |scalar_deviation − signed distance|: {worst:.2e} mm over {n_points} points");
    assert!(worst < 1e-5, "{worst}");
    // on the top face, away from its edges, the nominal normal is +Z
    let top: Vec<usize> = (0..v.count)
        .filter(|&i| z[i] > 7.5 && (5.0..90.0).contains(&x[i]) && (2.0..18.0).contains(&y[i]))
        .collect();
    assert!(top.len() > 1000, "{}", top.len());
    assert!(top.iter().all(|&i| nz[i] == 1.0), "top normals");

    // the residual is the scanner's noise (σ = 0.015 mm along the ray)
    let residual = v.column("scalar_residual");
    let sq: f64 = (0..v.count)
        .filter(|&i| inlier[i] == 1.0)
        .map(|i| residual[i] * residual[i])
        .sum();
    let rms = (sq / n_inliers as f64).sqrt();
    println!("RMS of scalar_residual over the {n_inliers} inliers: {rms:.4} mm (noise σ 0.015 mm)");
    assert!(rms > 0.5 * 0.015 && rms < 1.5 * 0.015, "{rms}");
    let rms_file = file["residual"]["rms"].as_f64().unwrap();
    assert!(
        (rms - rms_file).abs() < 0.1 * rms_file,
        "{rms} vs {rms_file}"
    );
    // the colours follow the deviation: the most outward point is reddish, the most inward bluish
    let (red, blue) = (v.column("red"), v.column("blue"));
    let hi = (0..v.count)
        .max_by(|&a, &b| deviation[a].total_cmp(&deviation[b]))
        .unwrap();
    let lo = (0..v.count)
        .min_by(|&a, &b| deviation[a].total_cmp(&deviation[b]))
        .unwrap();
    assert!(red[hi] > blue[hi] && blue[lo] > red[lo]);

    // two threads: the same bytes
    let dev2 = dir.path().join("dev2.ply");
    let fit2 = dir.path().join("fit2.json");
    let mut args = fit_args(&cad, &scan, &fit2);
    args.extend(["--deviations", s(&dev2)]);
    ok(&run(&args, "2"));
    assert!(
        std::fs::read(&dev2).unwrap() == bytes,
        "1 and 2 threads differ"
    );

    // thinned: an even stride of the full cloud's rows
    let thin = dir.path().join("thin.ply");
    let fit3 = dir.path().join("fit3.json");
    let mut args = fit_args(&cad, &scan, &fit3);
    args.extend(["--deviations", s(&thin), "--deviations-max", "1000"]);
    ok(&run(&args, "2"));
    let thin = parse(&std::fs::read(&thin).unwrap());
    let rows = vertex_rows(&thin);
    let step = n_points.div_ceil(1000);
    let every: Vec<Vec<f64>> = v.rows.iter().step_by(step).cloned().collect();
    assert!(rows.len() <= 1000 && rows.len() > 900, "{}", rows.len());
    // the colour's clip is that of the kept points: compare the values, not the colours
    for (a, b) in rows.iter().zip(&every) {
        assert_eq!(a[..10], b[..10]);
    }
    assert_eq!(rows.len(), every.len());
}

#[test]
fn bad_deviation_targets_fail_in_one_line_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let (cad, scan) = scene(dir.path());
    let fit = dir.path().join("fit.json");
    // a folder that does not exist: refused before the fit
    let missing = dir.path().join("no-such-folder").join("dev.ply");
    let mut args = fit_args(&cad, &scan, &fit);
    args.extend(["--deviations", s(&missing)]);
    let o = run(&args, "2");
    one_line_naming(&o, s(&missing));
    assert!(!fit.exists() && !missing.parent().unwrap().exists());
    // a target the rename cannot replace (a folder of that name): the write fails, no
    // temporary file stays behind
    let taken = dir.path().join("taken.ply");
    std::fs::create_dir(&taken).unwrap();
    let mut args = fit_args(&cad, &scan, &fit);
    args.extend(["--deviations", s(&taken)]);
    let o = run(&args, "2");
    one_line_naming(&o, s(&taken));
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".warpfit-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    assert!(taken.is_dir() && std::fs::read_dir(&taken).unwrap().next().is_none());
    // no point kept is no cloud
    let zero = dir.path().join("d.ply");
    let mut args = fit_args(&cad, &scan, &fit);
    args.extend(["--deviations", s(&zero), "--deviations-max", "0"]);
    let o = run(&args, "2");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--deviations-max") && err.contains("at least 1"),
        "{err}"
    );
    assert!(!zero.exists());
}

#[test]
fn the_preview_carries_the_predisplacement_of_every_vertex() {
    let dir = tempfile::tempdir().unwrap();
    let cad = repo().join("scans/bar-curl.stl");
    let out = dir.path().join("comp.stl");
    let preview = dir.path().join("preview.ply");
    ok(&run(
        &[
            "compensate",
            "--cad",
            s(&cad),
            "--fit",
            s(&repo().join("scans/bar-curl.truth.json")),
            "-o",
            s(&out),
            "--preview",
            s(&preview),
        ],
        "2",
    ));
    let ply = parse(&std::fs::read(&preview).unwrap());
    assert!(
        ply.header
            .contains("property float scalar_predisplacement\n"),
        "{}",
        ply.header
    );
    let v = ply.element("vertex");
    let (x, y, z) = (v.column("x"), v.column("y"), v.column("z"));
    // the vertices are the compensated STL's, one for one
    let stl = stl_triangles(&std::fs::read(&out).unwrap());
    let key = |p: [f64; 3]| p.map(|c| (c as f32).to_bits());
    let unique: std::collections::BTreeSet<[u32; 3]> =
        stl.iter().flatten().map(|p| key(*p)).collect();
    let ours: std::collections::BTreeSet<[u32; 3]> =
        (0..v.count).map(|i| key([x[i], y[i], z[i]])).collect();
    assert_eq!(v.count, unique.len());
    assert_eq!(ours, unique);
    let faces = ply.element("face");
    assert_eq!(faces.count, stl.len());
    assert!(faces.lists.iter().all(|l| l[0].len() == 3));

    // the nominal lies on the box [0, 95] × [0, 20] × [0, 8]: where the nominal normal is a
    // face's, the nominal vertex lies in that face's plane and (y − x)·n is y's height
    // above the plane
    let bbox = ([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]);
    let (nx, ny, nz) = (v.column("nx"), v.column("ny"), v.column("nz"));
    let pre = v.column("scalar_predisplacement");
    let (mut checked, mut largest, mut worst) = (0, 0.0f64, 0.0f64);
    for i in 0..v.count {
        let n = [nx[i], ny[i], nz[i]];
        let p = [x[i], y[i], z[i]];
        let Some(a) = (0..3).find(|&a| n[a].abs() == 1.0) else {
            continue;
        };
        let plane = if n[a] > 0.0 { bbox.1[a] } else { bbox.0[a] };
        let want = (p[a] - plane) * n[a];
        worst = worst.max((pre[i] - want).abs());
        largest = largest.max(pre[i].abs());
        checked += 1;
    }
    println!("predisplacement: {checked} of {} vertices checked, worst {worst:.2e} mm, largest {largest:.3} mm", v.count);
    assert!(checked > v.count / 2, "{checked} of {}", v.count);
    assert!(worst < 1e-5, "{worst}");
    // the curl is pre-deformed: tenths of a millimetre at the ends
    assert!(largest > 0.1, "{largest}");
}
