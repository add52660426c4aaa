//! A real CAD, not a refined box (issue 21, item 5): CADs made of slivers as exporters write
//! them — a box of fan-triangulated faces, a cylinder of 100:1 strips, a box of 26,352
//! slivers up to 113 mm long like the SolidWorks export of an AM benchmark artefact, and a
//! real CAD export of the corpus — through the commands that refine the CAD: `warp`,
//! `simulate`, `compensate` and `fit`. Every edge is split at a shared midpoint down to the
//! edge asked for (the mesh stays closed), and a CAD that needs more triangles than the limit
//! gets one line, before anything is allocated, and no file.

mod common;

use std::path::{Path, PathBuf};

use common::slivers::{artefact, exported_cylinder, fan_box, longest_edge, worst_aspect};
use common::{ok, warpfit};
use serde_json::Value;
use warpfit::error::ModelError;
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::ffd::{DisplacementField, InverseOptions};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::refine::{refine, split_count, split_to_edge, RefineOptions};
use warpfit::geometry::Point3;
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::recipe::Recipe;
use warpfit::scan::simulate::{simulate_scan, ScanOptions};

fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// The real CAD export of the corpus closest to the artefact: a SolidWorks-style part of
/// 18,808 triangles, 88 × 22 × 101 mm, closed.
fn rear_case() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/formats/stl/numpystl_stl_binary_rear_case.stl")
}

/// Curling over the part's bounding box (a third of its length flat, a curl of 0.5 % and
/// 0.3 % of the length at the two skins) and a shrinkage, as printed parts warp.
fn warpage(cad: &TriMesh) -> Recipe {
    let bbox = cad.bounding_box();
    let l = bbox.max[0] - bbox.min[0];
    let curl = EffectInstance::new(
        effect_by_name("curling").unwrap(),
        bbox,
        vec![0.3 * l, 0.005 * l, 0.003 * l],
    )
    .unwrap();
    let shrink = EffectInstance::new(
        effect_by_name("shrinkage").unwrap(),
        bbox,
        vec![0.004, 0.005, 0.003],
    )
    .unwrap();
    Recipe::new(vec![curl, shrink])
}

/// The recipe as a fit file (`warp --recipe`, `simulate --recipe`, `compensate --fit`).
fn write_recipe(dir: &Path, name: &str, recipe: &Recipe) -> PathBuf {
    let effects: Vec<Value> = recipe
        .items
        .iter()
        .map(|it| {
            let e = it.instance.effect();
            let params: serde_json::Map<String, Value> = e
                .params()
                .iter()
                .zip(it.instance.params())
                .map(|(spec, v)| (spec.name.to_string(), serde_json::json!(v)))
                .collect();
            serde_json::json!({"effect": e.name(), "region": it.instance.region(), "params": params})
        })
        .collect();
    let path = dir.join(format!("{name}.recipe.json"));
    let text = serde_json::json!({"schema": "warpfit.fit/1", "effects": effects}).to_string();
    std::fs::write(&path, text).unwrap();
    path
}

/// Writes `cad` as STL; the path and the mesh as read back (float32 vertices), which is
/// what the commands see.
fn write_cad(dir: &Path, name: &str, cad: &TriMesh) -> (PathBuf, TriMesh) {
    let path = dir.join(format!("{name}.stl"));
    warpfit::io::write_stl(&path, cad).unwrap();
    let read = warpfit::io::read_mesh(&path).unwrap().mesh;
    (path, read)
}

/// Exit status 1, one line naming `names`, and `output` not written.
fn refused_in_one_line(args: &[&str], names: &[&str], output: &Path) -> String {
    let r = warpfit(args);
    let err = String::from_utf8_lossy(&r.stderr).into_owned();
    assert_eq!(r.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    assert!(err.starts_with("warpfit: error: "), "{err}");
    for n in names {
        assert!(err.contains(n), "{args:?}: {err} does not name {n}");
    }
    assert!(!output.exists(), "{args:?} left {}", output.display());
    err
}

#[test]
fn the_test_cads_are_closed_and_slivered_as_exports_are() {
    for (name, cad, aspect, longest) in [
        (
            "fan box",
            fan_box([0.0; 3], [90.0, 69.0, 21.0], 30),
            40.0,
            100.0,
        ),
        (
            "cylinder",
            exported_cylinder([0.0; 3], 10.0, 10.0, 628),
            99.0,
            19.9,
        ),
        ("artefact", artefact(), 1000.0, 94.0),
    ] {
        assert!(
            cad.is_closed(),
            "{name}: {} open edges",
            cad.open_edge_count()
        );
        assert!(cad.signed_volume() > 0.0, "{name}");
        assert!(
            worst_aspect(&cad) >= aspect,
            "{name}: aspect {}",
            worst_aspect(&cad)
        );
        assert!(
            longest_edge(&cad) >= longest,
            "{name}: longest {}",
            longest_edge(&cad)
        );
    }
    // the real export: closed, and triangles over 10,000 times longer than high (GUIDE)
    let rear = warpfit::io::read_mesh(&rear_case()).unwrap().mesh;
    assert!(rear.is_closed());
    assert!(worst_aspect(&rear) > 10_000.0, "{}", worst_aspect(&rear));
    let a = artefact();
    assert_eq!(a.triangles().len(), 26_352);
    let size = a.bounding_box();
    assert_eq!((size.max[0], size.max[1], size.max[2]), (90.0, 69.0, 21.0));
}

/// The refinement of `warp`: every nominal edge at most `h`, every new vertex on the CAD
/// surface, the input's vertices first, closed, as many triangles as counted.
fn check_refinement(name: &str, cad: &TriMesh, h: f64) -> usize {
    let nominal = split_to_edge(cad, h, 20_000_000).unwrap();
    assert_eq!(
        nominal.triangles().len(),
        split_count(cad, h, usize::MAX - 1),
        "{name}"
    );
    assert!(longest_edge(&nominal) <= h, "{name}");
    assert!(nominal.is_closed(), "{name}");
    assert_eq!(
        &nominal.vertices()[..cad.vertices().len()],
        cad.vertices(),
        "{name}"
    );
    assert!(
        (nominal.signed_volume() / cad.signed_volume() - 1.0).abs() < 1e-9,
        "{name}"
    );
    let surface = MeshDistance::new(cad).unwrap();
    let worst = nominal
        .vertices()
        .iter()
        .step_by(97)
        .map(|p| surface.closest(p).signed_distance.abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-9, "{name}: a new vertex {worst} mm off the CAD");
    nominal.triangles().len()
}

#[test]
fn warp_splits_slivers_to_the_edge_and_keeps_the_mesh_closed() {
    let dir = tempfile::tempdir().unwrap();
    let cads = [
        ("fan-box", fan_box([0.0; 3], [90.0, 69.0, 21.0], 30)),
        ("cylinder", exported_cylinder([0.0; 3], 10.0, 10.0, 628)),
        (
            "rear-case",
            warpfit::io::read_mesh(&rear_case()).unwrap().mesh,
        ),
    ];
    for (name, cad) in &cads {
        let (path, cad) = write_cad(dir.path(), name, cad);
        let recipe = warpage(&cad);
        let n = check_refinement(name, &cad, 0.5);
        // what the uniform split into n² per triangle would have needed
        let uniform = cad.triangles().len() as f64 * (longest_edge(&cad) / 0.5).ceil().powi(2);
        assert!((n as f64) < uniform / 10.0, "{name}: {n} against {uniform}");
        let r = write_recipe(dir.path(), name, &recipe);
        let out = dir.path().join(format!("{name}.warped.stl"));
        let printed = ok(&["warp", "--cad", s(&path), "--recipe", s(&r), "-o", s(&out)]);
        assert!(
            printed.contains(&format!("→ {n} triangles")),
            "{name}: {printed}"
        );
        let info: Value = serde_json::from_str(&ok(&["info", "--json", s(&out)])).unwrap();
        assert_eq!(info["triangles"], n, "{name}");
        assert_eq!(info["closed"], true, "{name}");
    }
}

#[test]
fn warp_with_a_tolerance_refines_where_the_warp_bends() {
    let dir = tempfile::tempdir().unwrap();
    let (path, cad) = write_cad(
        dir.path(),
        "fan-box",
        &fan_box([0.0; 3], [90.0, 69.0, 21.0], 30),
    );
    let recipe = warpage(&cad);
    let r = write_recipe(dir.path(), "fan-box", &recipe);
    let coarse = dir.path().join("coarse.stl");
    let printed = ok(&[
        "warp",
        "--cad",
        s(&path),
        "--recipe",
        s(&r),
        "-o",
        s(&coarse),
        "--max-edge",
        "20",
    ]);
    let fine = dir.path().join("fine.stl");
    let printed_fine = ok(&[
        "warp",
        "--cad",
        s(&path),
        "--recipe",
        s(&r),
        "-o",
        s(&fine),
        "--max-edge",
        "20",
        "--tolerance",
        "0.002",
    ]);
    assert!(
        printed_fine.contains("chordal error at most"),
        "{printed_fine}"
    );
    let count = |p: &Path| -> u64 {
        let info: Value = serde_json::from_str(&ok(&["info", "--json", s(p)])).unwrap();
        assert_eq!(info["closed"], true);
        info["triangles"].as_u64().unwrap()
    };
    assert!(count(&fine) > count(&coarse), "{printed} / {printed_fine}");
    // the chordal error of the tolerance run, against the exactly warped surface at the
    // centroids of its triangles: within the tolerance (the recipe blended into the CAD's
    // material, as every command does)
    let recipe = warpfit::model::regions::blend_recipe(&cad, &recipe);
    let map = |p: &Point3| -> Result<Point3, ModelError> { Ok(recipe.map(p)) };
    let o = RefineOptions {
        tolerance: 0.002,
        min_edge: 0.002,
        max_triangles: 20_000_000,
        sample_spacing: warpfit::produce::compensation::sample_spacing(&recipe),
    };
    let split = split_to_edge(&cad, 20.0, 20_000_000).unwrap();
    let ref_mesh = refine(&split, &map, &o).unwrap();
    assert_eq!(ref_mesh.triangles.len() as u64, count(&fine));
    let mut worst = 0.0f64;
    for t in &ref_mesh.triangles {
        let x = t.map(|v| ref_mesh.nominal[v as usize]);
        let y = t.map(|v| ref_mesh.mapped[v as usize]);
        let n = (y[1] - y[0]).cross(&(y[2] - y[0])).normalize();
        let centroid = Point3::from((x[0].coords + x[1].coords + x[2].coords) / 3.0);
        let flat = (y[0].coords + y[1].coords + y[2].coords) / 3.0;
        worst = worst.max(n.dot(&(recipe.map(&centroid).coords - flat)).abs());
    }
    assert!(worst <= 0.002 * 1.05, "chordal error {worst}");
}

#[test]
fn a_cad_over_the_budget_gets_one_line_and_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, cad) = write_cad(dir.path(), "artefact", &artefact());
    let recipe = warpage(&cad);
    let r = write_recipe(dir.path(), "artefact", &recipe);
    let out = dir.path().join("out.stl");
    let needed = split_count(&cad, 0.5, usize::MAX - 1);
    let limit = (needed - 1).to_string();
    let base = ["--cad", s(&path), "--recipe", s(&r), "-o", s(&out)];
    let warp: Vec<&str> = ["warp"].iter().chain(&base).copied().collect();
    let err = refused_in_one_line(
        &[&warp[..], &["--max-triangles", &limit]].concat(),
        &[s(&path), &limit, "--max-edge", "--max-triangles", "0.5 mm"],
        &out,
    );
    assert!(err.contains("needs more than"), "{err}");
    // the default limit, at edges a uniform split would have needed 10¹³ triangles for
    refused_in_one_line(
        &[&warp[..], &["--max-edge", "0.001"]].concat(),
        &[s(&path), "20000000"],
        &out,
    );
    // simulate: its own limit, and a CAD over it even unrefined
    let ply = dir.path().join("scan.ply");
    let sim: Vec<&str> = [
        "simulate",
        "--cad",
        s(&path),
        "--recipe",
        s(&r),
        "-o",
        s(&ply),
    ]
    .to_vec();
    refused_in_one_line(
        &[&sim[..], &["--max-triangles", &limit]].concat(),
        &[s(&path), &limit, "--max-edge"],
        &ply,
    );
    let err = refused_in_one_line(
        &[&sim[..], &["--max-triangles", "1000"]].concat(),
        &[s(&path), "26352 triangles"],
        &ply,
    );
    assert!(err.contains("--max-triangles"), "{err}");
    // within the limit, exactly: the count is the refinement's
    let (fan_path, fan) = write_cad(
        dir.path(),
        "fan",
        &fan_box([0.0; 3], [90.0, 69.0, 21.0], 30),
    );
    let needed = split_count(&fan, 2.0, usize::MAX - 1).to_string();
    let args = [
        "warp",
        "--cad",
        s(&fan_path),
        "--recipe",
        s(&r),
        "-o",
        s(&out),
        "--max-edge",
        "2",
    ];
    refused_in_one_line(
        &[
            &args[..],
            &[
                "--max-triangles",
                &(split_count(&fan, 2.0, usize::MAX - 1) - 1).to_string(),
            ],
        ]
        .concat(),
        &[s(&fan_path)],
        &out,
    );
    ok(&[&args[..], &["--max-triangles", &needed]].concat());
    let info: Value = serde_json::from_str(&ok(&["info", "--json", s(&out)])).unwrap();
    assert_eq!(info["triangles"].to_string(), needed);
}

/// Noise-free scan points of the warped `cad`: each mapped back through the recipe lies on
/// the CAD's surface (the simulator moves every hit onto the exactly warped surface).
fn check_scan(name: &str, cad: &TriMesh, recipe: &Recipe, spacing: f64) {
    let seed = 11;
    let name = &format!("{name} (seed {seed})");
    let scan = simulate_scan(
        cad,
        recipe,
        &ScanOptions {
            noise_sigma: 0.0,
            outlier_fraction: 0.0,
            spacing,
            seed,
            ..ScanOptions::default()
        },
    )
    .unwrap();
    let st = scan.stats;
    assert_eq!(
        st.warped_triangles,
        split_count(cad, 0.5, usize::MAX - 1),
        "{name}"
    );
    assert!(st.surface_points > 1000, "{name}: {st:?}");
    assert!(
        (st.not_refined as f64) < 1e-3 * st.surface_points as f64,
        "{name}: {st:?}"
    );
    let surface = MeshDistance::new(cad).unwrap();
    let mut worst = 0.0f64;
    for p in scan.points.iter().step_by(7) {
        let q = recipe.inverse(p, &InverseOptions::default()).unwrap();
        worst = worst.max(surface.closest(&q).signed_distance.abs());
    }
    // the hits kept on the refined mesh are within its chord error, ~h²κ/8
    assert!(
        worst < 1e-4,
        "{name}: a point {worst} mm off the warped surface"
    );
}

#[test]
fn simulate_scans_sliver_cads_at_half_millimetre_edges() {
    let fan = fan_box([0.0; 3], [90.0, 69.0, 21.0], 30);
    check_scan("fan box", &fan, &warpage(&fan), 0.5);
    let cyl = exported_cylinder([0.0; 3], 10.0, 10.0, 628);
    check_scan("cylinder", &cyl, &warpage(&cyl), 0.2);
    let rear = warpfit::io::read_mesh(&rear_case()).unwrap().mesh;
    check_scan("rear case", &rear, &warpage(&rear), 0.5);
}

#[test]
fn compensate_refines_sliver_cads_and_the_print_comes_out_nominal() {
    let dir = tempfile::tempdir().unwrap();
    let cads = [
        ("fan-box", fan_box([0.0; 3], [90.0, 69.0, 21.0], 30)),
        ("cylinder", exported_cylinder([0.0; 3], 10.0, 10.0, 628)),
        (
            "rear-case",
            warpfit::io::read_mesh(&rear_case()).unwrap().mesh,
        ),
    ];
    for (name, cad) in &cads {
        let (path, cad) = write_cad(dir.path(), name, cad);
        let recipe = warpage(&cad);
        let r = write_recipe(dir.path(), name, &recipe);
        let out = dir.path().join(format!("{name}.comp.stl"));
        ok(&[
            "compensate",
            "--cad",
            s(&path),
            "--fit",
            s(&r),
            "-o",
            s(&out),
        ]);
        let report: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(format!("{name}.comp.report.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(report["closed"]["output"], true, "{name}");
        let rms = |when: &str| {
            report["predicted"][when]["surface"]["rms"]
                .as_f64()
                .unwrap()
        };
        assert!(
            rms("after") < 0.05 * rms("before"),
            "{name}: {} → {}",
            rms("before"),
            rms("after")
        );
        let shares: f64 = report["correction_share"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["share"].as_f64().unwrap())
            .sum();
        assert!(
            (shares - 1.0).abs() < 1e-9,
            "{name}: shares add up to {shares}"
        );
        // the oracle: each vertex of the compensated STL printed through the warpage lands
        // on the CAD (invert: to 1e-9 mm; float32 vertices: ~1e-5 mm)
        let comp = warpfit::io::read_mesh(&out).unwrap().mesh;
        assert!(comp.is_closed(), "{name}");
        let surface = MeshDistance::new(&cad).unwrap();
        let worst = comp
            .vertices()
            .iter()
            .step_by(13)
            .map(|y| surface.closest(&recipe.map(y)).signed_distance.abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-4,
            "{name}: a printed vertex {worst} mm off the CAD"
        );
    }
}

#[test]
fn fit_finds_the_curl_of_a_bar_exported_as_slivers() {
    // the tensile bar's box as a fan of 360 slivers up to 97 mm long, curled as the sample
    // bar-curl, scanned from the top and fitted through the commands
    let dir = tempfile::tempdir().unwrap();
    let (path, cad) = write_cad(dir.path(), "bar", &fan_box([0.0; 3], [95.0, 20.0, 8.0], 30));
    assert!(longest_edge(&cad) > 95.0 && worst_aspect(&cad) > 100.0);
    let truth = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        vec![27.5, 0.42, 0.24],
    )
    .unwrap()]);
    let r = write_recipe(dir.path(), "bar", &truth);
    let (scan, truth_out, out) = (
        dir.path().join("bar.ply"),
        dir.path().join("bar.truth.json"),
        dir.path().join("bar.fit.json"),
    );
    let seed = "5";
    ok(&[
        "simulate",
        "--cad",
        s(&path),
        "--recipe",
        s(&r),
        "-o",
        s(&scan),
        "--spacing",
        "0.2",
        "--seed",
        seed,
        "--turn-deg",
        "25",
        "--truth",
        s(&truth_out),
    ]);
    ok(&[
        "fit",
        "--cad",
        s(&path),
        "--scan",
        s(&scan),
        "--effects",
        "curling",
        "-o",
        s(&out),
        "--quiet",
        "--no-plots",
    ]);
    let fitted = warpfit::model::fitfile::FitFile::read(&out).unwrap();
    let params = &fitted.effects[0].params;
    for (p, t, tol) in [("d", 27.5, 0.3), ("h2", 0.24, 0.005)] {
        let f = params[p].unwrap_or(f64::NAN);
        assert!(
            (f - t).abs() <= tol,
            "seed {seed}: {p} fitted {f}, truth {t}"
        );
    }
    // the down skin is not seen from the top
    assert_eq!(params["h1"], None, "seed {seed}");
}
