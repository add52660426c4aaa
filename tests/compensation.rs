//! Compensation, end to end: the sample cases' truth recipes compensate their CAD, the
//! compensated mesh is "printed" through the same warpage (the forward recipe) and the print
//! is compared with the nominal CAD by brute-force point-to-triangle distance; and the
//! `warpfit compensate` command.

use std::path::{Path, PathBuf};
use std::process::Command;

use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Point3, Vector3};
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;
use warpfit::produce::compensation::{compensate, CompensateOptions, Method};

const CASES: [&str; 6] = [
    "bar-curl",
    "bar-curl-shrink",
    "box-trapezoid",
    "frame-blocked",
    "cube-pincushion",
    "slab-curl-trap",
];

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn load(case: &str) -> (TriMesh, Recipe) {
    let cad = warpfit::io::read_mesh(&scans().join(format!("{case}.stl")))
        .unwrap()
        .mesh;
    let path = scans().join(format!("{case}.truth.json"));
    let truth = FitFile::read(&path).unwrap();
    (cad, Recipe::from_fit(&truth, &path).unwrap())
}

/// Closest point of triangle `abc` to `p` (Ericson, Real-Time Collision Detection §5.1.5).
fn closest_on_triangle(p: &Point3, a: &Point3, b: &Point3, c: &Point3) -> Point3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Distance from `p` to the mesh, by brute force over every triangle.
fn distance_to(mesh: &TriMesh, p: &Point3) -> f64 {
    (0..mesh.triangles().len())
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            (p - closest_on_triangle(p, &a, &b, &c)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Area-weighted RMS and the max of the distance of the print of `mesh` (each surface point
/// `q` printed at `F(q)`) to the nominal `cad`: sub-triangle centroids at about
/// `spacing` mm, plus every vertex for the max.
fn printed_deviation(mesh: &TriMesh, forward: &Recipe, cad: &TriMesh, spacing: f64) -> (f64, f64) {
    let (mut sum_sq, mut weight, mut max) = (0.0, 0.0, 0.0f64);
    for t in 0..mesh.triangles().len() {
        let [a, b, c] = mesh.triangle(t);
        let area = mesh.area(t);
        let n = ((2.0 * area).sqrt() / spacing).ceil().max(1.0) as usize;
        let w = area / (n * n) as f64;
        let inv = 1.0 / n as f64;
        let mut sample = |w1: f64, w2: f64| {
            let q = a + (b - a) * w1 + (c - a) * w2;
            let d = distance_to(cad, &forward.map(&q));
            sum_sq += w * d * d;
            weight += w;
            max = max.max(d);
        };
        for i in 0..n {
            for j in 0..n - i {
                sample((j as f64 + 1.0 / 3.0) * inv, (i as f64 + 1.0 / 3.0) * inv);
                if j + 1 < n - i {
                    sample((j as f64 + 2.0 / 3.0) * inv, (i as f64 + 2.0 / 3.0) * inv);
                }
            }
        }
    }
    for v in mesh.vertices() {
        max = max.max(distance_to(cad, &forward.map(v)));
    }
    ((sum_sq / weight).sqrt(), max)
}

#[test]
fn the_simulated_print_of_every_sample_case_comes_out_nominal() {
    for case in CASES {
        let (cad, truth) = load(case);
        let (before_rms, before_max) = printed_deviation(&cad, &truth, &cad, 1.0);
        for (method, rms_limit, max_limit) in
            [(Method::Invert, 0.05, 0.10), (Method::Negate, 0.08, 0.16)]
        {
            let opts = CompensateOptions {
                method,
                ..Default::default()
            };
            let c = compensate(&cad, &truth, &opts).unwrap();
            let (rms, max) = printed_deviation(&c.mesh, &truth, &cad, 1.0);
            let (r_rms, r_max) = (rms / before_rms, max / before_max);
            println!(
                "{case:16} {method}: {} → {} triangles, print RMS {rms:.5} / {before_rms:.5} mm = {:.2} %, max {max:.5} / {before_max:.5} mm = {:.2} %",
                c.stats.input_triangles,
                c.stats.output_triangles,
                100.0 * r_rms,
                100.0 * r_max
            );
            assert!(r_rms <= rms_limit, "{case} {method}: RMS ratio {r_rms}");
            // GUIDE.md: "every sample case prints at 1–4 % of the uncompensated RMS"
            assert!(
                (0.009..=0.04).contains(&r_rms),
                "{case} {method}: RMS ratio {r_rms}, GUIDE.md says 1–4 %"
            );
            assert!(r_max <= max_limit, "{case} {method}: max ratio {r_max}");
            assert!(
                c.mesh.is_closed(),
                "{case} {method}: {} open edges",
                c.mesh.open_edge_count()
            );
            assert_eq!(c.stats.output_triangles, c.mesh.triangles().len());
            assert!(
                c.stats.output_triangles > cad.triangles().len(),
                "{case}: not refined"
            );
            if method == Method::Invert {
                // the forward model takes every compensated vertex back to its nominal
                let worst = c
                    .nominal
                    .vertices()
                    .iter()
                    .zip(c.mesh.vertices())
                    .map(|(x, y)| (truth.map(y) - x).norm())
                    .fold(0.0, f64::max);
                assert!(worst < 1e-8, "{case}: vertex returns within {worst} mm");
            }
        }
    }
}

#[test]
fn fresh_random_recipes_come_out_nominal_too() {
    use rand::{Rng, SeedableRng};
    use warpfit::geometry::Cuboid;
    use warpfit::model::effects::{effect_by_name, EffectInstance};
    let seed = 2024;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let sets: [&[&str]; 4] = [
        &["curling", "shrinkage"],
        &["trapezoid", "pincushion"],
        &["blocked_shrinkage", "curling"],
        &["curling", "trapezoid", "pincushion", "shrinkage"],
    ];
    for (case, names) in sets.iter().enumerate() {
        let size = [
            rng.random_range(60.0..130.0),
            rng.random_range(15.0..40.0),
            rng.random_range(6.0..14.0),
        ];
        let region = Cuboid::new([0.0; 3], size).unwrap();
        let cad = warpfit::model::parts::reference_part("tensile-bar")
            .unwrap()
            .map_vertices(|p| {
                Point3::new(
                    p.x / 95.0 * size[0],
                    p.y / 20.0 * size[1],
                    p.z / 8.0 * size[2],
                )
            })
            .unwrap();
        let mut items = Vec::new();
        for name in names.iter() {
            let effect = effect_by_name(name).unwrap();
            // the catalogue's plausible instance, amplitudes scaled by 0.5…1.5
            let mut theta = effect.example(&region);
            for (v, spec) in theta.iter_mut().zip(effect.params()) {
                if matches!(
                    spec.kind,
                    warpfit::model::effects::ParamKind::Amplitude
                        | warpfit::model::effects::ParamKind::Strain
                ) {
                    *v *= rng.random_range(0.5..1.5);
                }
            }
            items.push(EffectInstance::new(effect, region, theta).unwrap());
        }
        let truth = Recipe::new(items);
        let (before_rms, before_max) = printed_deviation(&cad, &truth, &cad, 1.0);
        for (method, rms_limit, max_limit) in
            [(Method::Invert, 0.05, 0.10), (Method::Negate, 0.08, 0.16)]
        {
            let opts = CompensateOptions {
                method,
                ..Default::default()
            };
            let c = compensate(&cad, &truth, &opts).unwrap();
            let (rms, max) = printed_deviation(&c.mesh, &truth, &cad, 1.0);
            let (r_rms, r_max) = (rms / before_rms, max / before_max);
            println!(
                "seed {seed} case {case} {names:?} {method}: {} triangles, RMS {:.2} %, max {:.2} %",
                c.stats.output_triangles,
                100.0 * r_rms,
                100.0 * r_max
            );
            assert!(c.mesh.is_closed(), "seed {seed} case {case}");
            assert!(
                r_rms <= rms_limit,
                "seed {seed} case {case} {method}: RMS ratio {r_rms}"
            );
            assert!(
                r_max <= max_limit,
                "seed {seed} case {case} {method}: max ratio {r_max}"
            );
        }
    }
}

#[test]
fn a_curled_bar_keeps_large_triangles_in_its_flat_middle() {
    let (cad, truth) = load("bar-curl");
    let d = truth.items[0].instance.params()[0];
    let c = compensate(&cad, &truth, &CompensateOptions::default()).unwrap();
    let n = &c.nominal;
    // top and bottom faces: triangles by the position of their centroid
    let mut middle_max = 0.0f64;
    let mut end_min = f64::INFINITY;
    for t in 0..n.triangles().len() {
        if n.normal(t).z.abs() < 0.5 {
            continue;
        }
        let [a, b, cc] = n.triangle(t);
        let x = (a.x + b.x + cc.x) / 3.0;
        if x >= d && x <= 95.0 - d {
            middle_max = middle_max.max(n.area(t));
        }
        if x.min(95.0 - x) <= d / 2.0 {
            end_min = end_min.min(n.area(t));
        }
    }
    println!(
        "bar-curl: {} triangles; largest in the flat middle {middle_max:.1} mm², smallest at the ends {end_min:.2} mm²",
        c.stats.output_triangles
    );
    assert!(
        middle_max >= 100.0,
        "largest middle triangle {middle_max} mm²"
    );
    assert!(end_min <= middle_max / 8.0, "{end_min} vs {middle_max}");
}

#[test]
fn factor_zero_and_an_empty_recipe_give_back_the_cad() {
    let (cad, mut truth) = load("slab-curl-trap");
    for it in &mut truth.items {
        it.factor = 0.0;
    }
    let c = compensate(&cad, &truth, &CompensateOptions::default()).unwrap();
    assert_eq!(c.mesh, cad);
    let c = compensate(&cad, &Recipe::default(), &CompensateOptions::default()).unwrap();
    assert_eq!(c.mesh, cad);
}

#[test]
fn a_factor_scales_the_pre_deformation() {
    // with f = 2 the forward model overshoots: F(y) − x = −(f − 1) u at first order
    let (cad, truth) = load("bar-curl");
    let mut scaled = truth.clone();
    scaled.items[0].factor = 2.0;
    let c = compensate(&cad, &scaled, &CompensateOptions::default()).unwrap();
    for (x, y) in c.nominal.vertices().iter().zip(c.mesh.vertices()) {
        let u = truth.displacement(x);
        let miss: Vector3 = truth.map(y) - x;
        assert!(
            (miss + u).norm() <= 0.05 * u.norm() + 1e-9,
            "{x}: {miss} vs {u}"
        );
    }
}

// ---- the command ----

fn warpfit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn the_command_writes_a_closed_refined_stl_a_report_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bar.comp.stl");
    let cad = scans().join("bar-curl-shrink.stl");
    let fit = scans().join("bar-curl-shrink.truth.json");
    let o = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&fit),
        "-o",
        s(&out),
        "--factor",
        "curling=1.0",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mesh = warpfit::io::read_mesh(&out).unwrap().mesh;
    assert!(mesh.is_closed());
    assert!(mesh.triangles().len() > 12);
    assert!(
        stdout.contains(&format!("12 → {} triangles", mesh.triangles().len())),
        "{stdout}"
    );
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("bar.comp.report.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(report["triangles"]["input"], 12);
    assert_eq!(report["triangles"]["output"], mesh.triangles().len());
    assert_eq!(report["method"], "invert");
    let before = report["predicted"]["before"]["surface"]["rms"]
        .as_f64()
        .unwrap();
    let after = report["predicted"]["after"]["surface"]["rms"]
        .as_f64()
        .unwrap();
    assert!(after < 0.05 * before, "{before} → {after}");
    let png = std::fs::read(dir.path().join("bar.comp.deviation.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // nothing but the three outputs (no temporary files left behind)
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "bar.comp.deviation.png",
            "bar.comp.report.json",
            "bar.comp.stl"
        ]
    );
}

#[test]
fn several_fits_compose_like_one_recipe() {
    // the curling and the shrinkage of one truth file, given as two fits, superpose to the
    // same compensation, byte for byte
    let dir = tempfile::tempdir().unwrap();
    let cad = scans().join("bar-curl-shrink.stl");
    let truth = scans().join("bar-curl-shrink.truth.json");
    let whole = FitFile::read(&truth).unwrap();
    let mut paths = Vec::new();
    for (i, e) in whole.effects.iter().enumerate() {
        let p = dir.path().join(format!("part{i}.json"));
        FitFile::new(vec![e.clone()]).write(&p).unwrap();
        paths.push(p);
    }
    let one = dir.path().join("one.stl");
    let two = dir.path().join("two.stl");
    let o = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&truth),
        "-o",
        s(&one),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&paths[0]),
        "--fit",
        s(&paths[1]),
        "-o",
        s(&two),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&one).unwrap(), std::fs::read(&two).unwrap());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("two.report.json")).unwrap())
            .unwrap();
    let sources: Vec<&str> = report["effects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["source"].as_str().unwrap())
        .collect();
    assert_eq!(sources, [s(&paths[0]), s(&paths[1])]);
}

#[test]
fn the_command_says_what_a_top_only_fit_leaves_uncompensated() {
    let dir = tempfile::tempdir().unwrap();
    let cad = scans().join("bar-curl-shrink.stl");
    let mut fit = FitFile::read(&scans().join("bar-curl-shrink.truth.json")).unwrap();
    fit.effects[0].params.insert("h1".into(), None);
    fit.effects[0]
        .reasons
        .insert("h1".into(), "the down skin was not scanned".into());
    let fit_path = dir.path().join("top.fit.json");
    fit.write(&fit_path).unwrap();
    let out = dir.path().join("out.stl");
    let o = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&fit_path),
        "-o",
        s(&out),
        "--method",
        "negate",
        "--drop",
        "shrinkage",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("curling.h1") && stdout.contains("the down skin was not scanned"),
        "{stdout}"
    );
    assert!(
        stdout.contains("shrinkage") && stdout.contains("dropped"),
        "{stdout}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("out.report.json")).unwrap())
            .unwrap();
    assert_eq!(report["method"], "negate");
    assert_eq!(report["uncompensated"].as_array().unwrap().len(), 2);
}

#[test]
fn bad_input_is_one_line_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.stl");
    let cad = scans().join("bar-curl.stl");
    let fit = scans().join("bar-curl.truth.json");
    let not_json = dir.path().join("broken.json");
    std::fs::write(&not_json, "{\"effects\": [").unwrap();
    for (args, needle) in [
        (vec!["--factor", "curling=abc"], "not a number"),
        (
            vec!["--factor", "trapezoid=2"],
            "no fit contains the effect 'trapezoid'",
        ),
        (vec!["--drop", "warp"], "unknown effect 'warp'"),
        (vec!["--tolerance", "-1"], "tolerance"),
        (vec!["--method", "mirror"], "mirror"),
    ] {
        let mut a = vec![
            "compensate",
            "--cad",
            s(&cad),
            "--fit",
            s(&fit),
            "-o",
            s(&out),
        ];
        a.extend(args.iter());
        let o = warpfit(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists());
    }
    let o = warpfit(&[
        "compensate",
        "--cad",
        s(&cad),
        "--fit",
        s(&not_json),
        "-o",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("broken.json") && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}
