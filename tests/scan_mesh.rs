//! Scanned-mesh output of the simulators (`warpfit::scan::scan_mesh`): a simulated scan written as
//! its triangulated range image (STL, PLY with faces), read back as a scan (its vertices,
//! area-weighted: `warpfit::io::read_scan_with`) and fitted, within the tolerances of issue 3
//! that the point scan meets (`common::check_params`, corner error ≤ 0.02 mm), and through
//! `warpfit simulate --mesh` and `warpfit fit`, whose fit file says what the mesh became.
//! Planted truth: the recipe and the simulator's `scan_to_cad`.

mod common;

use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::{Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scan_mesh::{triangulate, write_scan, MeshOptions};
use warpfit::scan::scene::{simulate_scene, Rest, SceneLabel, SceneOptions, ScenePart};
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

fn curled(cad: &warpfit::geometry::mesh::TriMesh) -> Recipe {
    Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        vec![30.8, 0.281, 0.312],
    )
    .unwrap()])
}

#[test]
fn a_scanned_mesh_of_the_curled_bar_fits_like_its_points() {
    const SEED: u64 = 57;
    let cad = reference_part("tensile-bar").unwrap();
    let truth = curled(&cad);
    let opts = ScanOptions {
        noise_sigma: 0.02,
        outlier_fraction: 0.01,
        seed: SEED,
        spacing: 0.6,
        max_edge: 1.0,
        pose: Some(TablePose {
            turn_deg: -33.0,
            tilt_deg: [0.7, 1.8],
            offset: Vector3::new(25.0, 140.0, 2.0),
            upside_down: false,
        }),
        ..ScanOptions::default()
    };
    let scan = simulate_scan(&cad, &truth, &opts).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let stl = dir.path().join("bar.stl");
    let ply = dir.path().join("bar.ply");
    let mesh_opts = MeshOptions::for_spacing(opts.spacing);
    let n = write_scan(
        &stl,
        &scan.points,
        &scan.ray_dirs,
        &scan.image,
        Some(&mesh_opts),
    )
    .unwrap()
    .unwrap();
    let n_ply = write_scan(
        &ply,
        &scan.points,
        &scan.ray_dirs,
        &scan.image,
        Some(&mesh_opts),
    )
    .unwrap()
    .unwrap();
    assert_eq!(n, n_ply);
    // the mesh lies on the warped part (CAD frame): 99 % of the triangle centroids within
    // 0.1 mm (the noise), and none bridges a jump (a triangle from the top face over the
    // 8 mm drop has its centroid millimetres off; one cutting a corner of the bar, as a
    // scanner's mesh does, a few tenths)
    let mesh = triangulate(&scan.points, &scan.ray_dirs, &scan.image, &mesh_opts).unwrap();
    let (_, warped) = warpfit::scan::simulate::warped_mesh(&cad, &truth, 1.0, 6_000_000).unwrap();
    let index = MeshDistance::new(&warped).unwrap();
    let mut off: Vec<f64> = (0..mesh.triangles().len())
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let q = scan.scan_to_cad * centroid;
            (index.closest(&q).point - q).norm()
        })
        .collect();
    off.sort_by(f64::total_cmp);
    let p99 = off[off.len() * 99 / 100];
    let worst = off[off.len() - 1];
    assert!(
        p99 < 0.1,
        "99 % of the centroids within {p99:.3} mm of the part"
    );
    assert!(
        worst < 1.0,
        "a triangle centroid {worst:.3} mm off the part"
    );
    // read back as scans: both files give the same points (the vertices, and samples inside
    // the few triangles stretched up a wall) with the same area weights
    let read = |p: &std::path::Path| {
        warpfit::io::read_scan_with(p, &Default::default())
            .unwrap()
            .merged_view()
    };
    let (from_stl, from_ply) = (read(&stl), read(&ply));
    assert_eq!(from_stl.points.len(), from_ply.points.len());
    assert!(from_stl
        .points
        .iter()
        .zip(&from_ply.points)
        .all(|(a, b)| (a - b).norm() < 1e-9));
    let (ws, wp) = (from_stl.weights.unwrap(), from_ply.weights.unwrap());
    assert!(ws
        .weight
        .iter()
        .zip(&wp.weight)
        .all(|(a, b)| (a - b).abs() < 1e-6));
    let sampling = ws.mesh.unwrap();
    assert_eq!(sampling.vertices, mesh.vertices().len());
    assert_eq!(sampling.vertices_left_out, 0);
    assert_eq!(from_stl.points.len(), sampling.points());
    eprintln!("{sampling:?}");
    let views = vec![View {
        name: "bar.stl".into(),
        points: from_stl.points,
        weights: Some(ws),
        initial: None,
    }];
    let f = fit(
        &cad,
        &views,
        &["curling".to_string()],
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let (e, turned) = common::corner_error(
        &cad.bounding_box(),
        &f.views[0].scan_to_cad,
        &scan.scan_to_cad,
    );
    let params = common::check_params(&f, &truth, &["curling.h1".to_string()], &[], turned);
    match params {
        Ok(r) if e <= 0.02 => eprintln!("{r}corner error {e:.4} mm"),
        Ok(r) | Err(r) => panic!("{r}corner error {e:.4} mm (limit 0.02)"),
    }
}

#[test]
fn a_scene_as_a_scanned_mesh_keeps_the_objects_apart_from_the_table() {
    let cad = reference_part("tensile-bar").unwrap();
    let scene = simulate_scene(
        &[ScenePart {
            recipe: curled(&cad),
            cad: cad.clone(),
            rotation: Rest::Flat.rotation(),
            turn_deg: 20.0,
        }],
        &SceneOptions {
            scan: ScanOptions {
                spacing: 0.5,
                max_edge: 1.0,
                seed: 4,
                ..ScanOptions::default()
            },
            clamp_mm: Some([30.0, 30.0, 20.0]),
            ..SceneOptions::default()
        },
    )
    .unwrap();
    let opts = MeshOptions::for_spacing(0.5);
    let mesh = triangulate(&scene.points, &scene.ray_dirs, &scene.image, &opts).unwrap();
    // no triangle joins an object's top to the table (the bar's at 8 mm, the clamp's at
    // 20 mm), and hardly any climbs from the table 3 mm up a wall in one step: at the foot
    // of a wall facing the pitched sensor a sloped triangle is kept, as in a scanner's own
    // mesh (6 of some 10⁵ today)
    let part_top = scene
        .label
        .iter()
        .zip(&scene.points)
        .filter(|(l, p)| **l == SceneLabel::Part(0) && p.z > 7.0)
        .count();
    assert!(part_top > 1000);
    let span = |t: usize| {
        let [a, b, c] = mesh.triangle(t);
        (a.z.min(b.z).min(c.z), a.z.max(b.z).max(c.z))
    };
    let n = mesh.triangles().len();
    let climbing = (0..n)
        .filter(|&t| {
            let (lo, hi) = span(t);
            lo < 0.2 && hi > 3.0
        })
        .count();
    assert!(
        (climbing as f64) < 1e-4 * n as f64,
        "{climbing} of {n} triangles climb from the table"
    );
    let tallest = (0..n).map(|t| span(t).1 - span(t).0).fold(0.0, f64::max);
    assert!(tallest < 4.0, "a triangle {tallest:.2} mm tall");
}

/// `warpfit simulate --mesh` then `warpfit fit`: the fit file says what the scanned mesh
/// became (`input.mesh`, INTERFACE.md) and fits the sample's curl within issue 3's
/// tolerances: the vertices weighted by area, the samples inside the triangles stretched up
/// the walls (their reason given), every point a vertex or a sample, and the standard errors
/// counting the measured vertices among the inliers, no more than the mesh has.
#[test]
fn the_fit_file_of_a_scanned_mesh_says_what_its_points_were() {
    let dir = tempfile::tempdir().unwrap();
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (cad, scan, out) = (
        dir.path().join("bar.stl"),
        dir.path().join("bar-mesh.ply"),
        dir.path().join("fit.json"),
    );
    let truth = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scans/bar-curl.truth.json");
    common::ok(&["part", "tensile-bar", "-o", &s(&cad)]);
    common::ok(&[
        "simulate",
        "--cad",
        &s(&cad),
        "--recipe",
        &s(&truth),
        "--mesh",
        "--spacing",
        "1",
        "--seed",
        "3",
        "--turn-deg",
        "20",
        "-o",
        &s(&scan),
    ]);
    let summary = common::ok(&[
        "fit",
        "--cad",
        &s(&cad),
        "--scan",
        &s(&scan),
        "--effects",
        "curling",
        "-o",
        &s(&out),
        "--no-plots",
    ]);
    assert!(summary.contains("a scanned mesh:"), "{summary}");
    let f: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let input = &f["input"];
    let m = &input["mesh"][0];
    let n = |k: &str| m[k].as_u64().unwrap_or_else(|| panic!("{k}: {m}"));
    assert_eq!(m["scan"], s(&scan));
    assert_eq!(m["weighting"], "area");
    assert_eq!(n("vertices_left_out"), 0);
    assert_eq!(
        n("vertex_points") + n("interior_samples"),
        input["points"].as_u64().unwrap()
    );
    assert!(
        n("vertex_points") > 100_000 && n("vertex_points") <= n("vertices"),
        "{m}"
    );
    assert!(
        n("interior_samples") > 0 && n("coarse_triangles") > 0,
        "{m}"
    );
    assert!(
        m["interior_why"]
            .as_str()
            .unwrap()
            .contains("too coarse for the effects"),
        "{m}"
    );
    assert!(
        n("measurements") <= n("vertices") && n("measurements") > n("vertices") * 9 / 10,
        "{m}"
    );
    let fitted = warpfit::model::fitfile::FitFile::read(&out).unwrap();
    let p = &fitted.effects[0].params;
    let se = &fitted.effects[0].std_error;
    for (k, t, tol) in [("d", 27.5019, 0.3), ("h2", 0.2439, 0.005)] {
        let (v, e) = (p[k].unwrap(), se[k].unwrap());
        assert!((v - t).abs() <= tol && e > 0.0 && e < tol, "{k}: {v} ± {e}");
    }
}
