//! Several parts in one scan (issue 11 item 3): a build job of three bodies — a bar with
//! curling, a box with the trapezoid, a block with shrinkage — laid loose on the scanner's
//! table, each in its own pose, scanned in two scenes (the parts as printed, then turned
//! over). `warpfit fit --regions` must find each body in both scenes, register it on its own
//! (each view within 0.02 mm at the corners) and fit its effects within the tolerances of
//! issue 3 — but for the block's `sz`, which views of parts lying on the table cannot tell
//! (null with the reason); the fit file lists `bodies`, and `compensate` takes it as one
//! recipe for the job.

mod common;

use common::ok;

use std::path::Path;

use warpfit::fit::fitting::bodies::fit_bodies;
use warpfit::fit::fitting::{FitError, FitOptions, View};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Isometry3, Point3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::recipe::Recipe;
use warpfit::model::regions::Regions;
use warpfit::progress::NoProgress;
use warpfit::scan::scene::{simulate_scene, Rest, SceneOptions, ScenePart};
use warpfit::scan::simulate::ScanOptions;

fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
    Cuboid { min, max }
}

/// The job's bodies (CAD frame, mm), their effects and the planted parameters.
fn job() -> Vec<(Cuboid, &'static str, Vec<f64>)> {
    vec![
        (
            c([0.0; 3], [95.0, 20.0, 8.0]),
            "curling",
            vec![27.5, 0.42, 0.245],
        ),
        (
            c([120.0, 0.0, 0.0], [180.0, 30.0, 25.0]),
            "trapezoid",
            vec![0.12, 6.0],
        ),
        (
            c([200.0, 0.0, 0.0], [240.0, 25.0, 15.0]),
            "shrinkage",
            vec![0.004, 0.006, 0.003],
        ),
    ]
}

const REGIONS: &str = r#"{ "regions": [
    { "name": "bar",   "body": 0, "effects": ["curling"] },
    { "name": "box",   "body": 1, "effects": ["trapezoid"] },
    { "name": "block", "body": 2, "effects": ["shrinkage"] }
] }"#;

/// The boxes in one mesh, vertices appended per box (as an STL of a build job has them).
fn job_cad() -> TriMesh {
    let mut v: Vec<Point3> = Vec::new();
    let mut t: Vec<[u32; 3]> = Vec::new();
    for (cb, _, _) in job() {
        let m = TriMesh::cuboid(&cb);
        let off = v.len() as u32;
        v.extend_from_slice(m.vertices());
        t.extend(m.triangles().iter().map(|x| x.map(|i| i + off)));
    }
    TriMesh::new(v, t).unwrap()
}

fn truth_of(k: usize) -> Recipe {
    let (cb, e, p) = &job()[k];
    Recipe::new(vec![EffectInstance::new(
        effect_by_name(e).unwrap(),
        *cb,
        p.clone(),
    )
    .unwrap()])
}

/// A scene of the job: every body on the table, as printed or turned over, each turned
/// about the table's normal by its own angle; the true `scan_to_cad` of each body.
fn scene(upside_down: bool, turns: [f64; 3], seed: u64) -> (Vec<Point3>, Vec<Isometry3>) {
    let rest = if upside_down {
        Rest::UpsideDown
    } else {
        Rest::Flat
    };
    let parts: Vec<ScenePart> = job()
        .iter()
        .enumerate()
        .map(|(k, (cb, _, _))| ScenePart {
            cad: TriMesh::cuboid(cb),
            recipe: truth_of(k),
            rotation: rest.rotation(),
            turn_deg: turns[k],
        })
        .collect();
    let opts = SceneOptions {
        scan: ScanOptions {
            noise_sigma: 0.025,
            outlier_fraction: 0.01,
            seed,
            spacing: 0.6,
            max_edge: 1.0,
            ..ScanOptions::default()
        },
        ..SceneOptions::default()
    };
    let s = simulate_scene(&parts, &opts).unwrap();
    (s.points, s.scan_to_cad)
}

/// The corner error of a fitted pose against the truth, allowing the symmetries of the
/// body's box that its warpage does not break: the turn by 180° about the vertical centre
/// line for all, and for the block's shrinkage also the flips about X and Y.
fn body_error(k: usize, fitted: &Isometry3, truth: &Isometry3) -> f64 {
    let cb = job()[k].0;
    let (e, _) = common::corner_error(&cb, fitted, truth);
    if k != 2 {
        return e;
    }
    let m = cb.center();
    let flip = |axis: nalgebra::Unit<nalgebra::Vector3<f64>>| {
        let r = nalgebra::UnitQuaternion::from_axis_angle(&axis, std::f64::consts::PI);
        Isometry3::from_parts(nalgebra::Translation3::from(m.coords - r * m.coords), r)
    };
    [nalgebra::Vector3::x_axis(), nalgebra::Vector3::y_axis()]
        .into_iter()
        .map(|a| common::corner_error(&cb, &(flip(a) * fitted), truth).0)
        .fold(e, f64::min)
}

#[test]
fn a_build_job_of_three_loose_parts_is_fitted_body_by_body_and_compensated_as_one() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n).display().to_string();
    let cad = job_cad();
    warpfit::io::write_stl(Path::new(&d("job.stl")), &cad).unwrap();
    std::fs::write(d("regions.json"), REGIONS).unwrap();
    let scenes = [
        scene(false, [20.0, -35.0, 70.0], 201),
        scene(true, [-60.0, 110.0, 15.0], 202),
    ];
    for (i, (pts, _)) in scenes.iter().enumerate() {
        warpfit::io::write_ply(Path::new(&d(&format!("scene{i}.ply"))), pts, true).unwrap();
    }
    let (stl, fit) = (d("job.stl"), d("fit.json"));
    let out = ok(&[
        "fit",
        "--cad",
        &stl,
        "--scan",
        &d("scene0.ply"),
        "--scan",
        &d("scene1.ply"),
        "--regions",
        &d("regions.json"),
        "-o",
        &fit,
    ]);
    assert!(out.contains("body 2 ("), "{out}");
    // each body's plots, and each scene with what was kept and left out
    for k in 0..3 {
        assert!(Path::new(&d(&format!("fit_body{k}.deviation.png"))).exists());
    }
    assert!(Path::new(&d("fit_scene1.png")).exists());
    let file = warpfit::model::fitfile::FitFile::read(Path::new(&fit)).unwrap();

    // the top level is one recipe for the job, in the regions file's order
    let names: Vec<_> = file
        .effects
        .iter()
        .map(|e| (e.name.as_deref().unwrap(), e.body.unwrap()))
        .collect();
    assert_eq!(names, [("bar", 0), ("box", 1), ("block", 2)]);
    assert_eq!(file.bodies.len(), 3);
    assert_eq!(file.registration, file.bodies[0].registration);
    assert_eq!(file.views, file.bodies[0].views);
    // the residual over all bodies: counts summed, the RMS over all inliers between theirs
    let (all, each): (_, Vec<_>) = (
        file.residual.clone().unwrap(),
        file.bodies
            .iter()
            .map(|b| b.residual.clone().unwrap())
            .collect(),
    );
    assert_eq!(all.n_points, each.iter().map(|r| r.n_points).sum::<usize>());
    assert_eq!(
        all.n_inliers,
        each.iter().map(|r| r.n_inliers).sum::<usize>()
    );
    let want = (each
        .iter()
        .map(|r| r.rms * r.rms * r.n_inliers as f64)
        .sum::<f64>()
        / all.n_inliers as f64)
        .sqrt();
    assert!(
        (all.rms - want).abs() <= 1e-12 * want,
        "{} vs {want}",
        all.rms
    );
    let mut report = String::new();
    let mut failed = false;
    for (k, ((cb, effect, truth), body)) in job().iter().zip(&file.bodies).enumerate() {
        assert_eq!((body.index, body.bounds), (k, *cb));
        assert_eq!(body.effects, vec![file.effects[k].clone()]);
        let rec = &file.effects[k];
        assert_eq!(&rec.effect, effect);
        let e = effect_by_name(effect).unwrap();
        for (spec, t) in e.params().iter().zip(truth) {
            let v = rec.params[spec.name];
            let tol = common::tolerance(effect, spec.name, spec.kind);
            // the block's height change: each view sees its top or its down skin, never both
            // (the other lies on the table), so `sz` is null with the reason
            let good = if (k, spec.name) == (2, "sz") {
                v.is_none() && rec.reasons["sz"].contains("is not determined")
            } else {
                v.is_some_and(|v| (v - t).abs() <= tol)
            };
            failed |= !good;
            report.push_str(&format!(
                "body {k} {effect}.{}: truth {t} fitted {v:?}{}\n",
                spec.name,
                if good { "" } else { "   <-- FAIL" }
            ));
        }
        assert_eq!(body.views.len(), 2);
        for (i, (vr, (_, poses))) in body.views.iter().zip(&scenes).enumerate() {
            let err = body_error(k, &vr.registration.to_isometry().unwrap(), &poses[k]);
            failed |= err > 0.02;
            report.push_str(&format!("body {k} view {i}: corner error {err:.4} mm\n"));
        }
        // each body's fit says what it left out: the table and the other bodies
        let left = body.extra["input"]["left_out"].to_string();
        assert!(left.contains("table plane"), "{left}");
        for other in (0..3).filter(|&o| o != k) {
            assert!(left.contains(&format!("body {other}")), "{left}");
        }
    }
    eprintln!("{report}");
    assert!(!failed, "{report}");

    let out = ok(&[
        "compensate",
        "--cad",
        &stl,
        "--fit",
        &fit,
        "-o",
        &d("out.stl"),
    ]);
    for r in [
        "region bar (curling)",
        "region box (trapezoid)",
        "region block (shrinkage)",
    ] {
        assert!(out.contains(r), "{out}");
    }
    let comp: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("out.report.json")).unwrap()).unwrap();
    assert_eq!(comp["closed"]["output"], true, "{comp}");
    let per = comp["predicted"]["regions"].as_array().unwrap();
    assert_eq!(per.len(), 3, "{comp}");
    for r in per {
        let (b, a) = (
            r["before"]["rms"].as_f64().unwrap(),
            r["after"]["rms"].as_f64().unwrap(),
        );
        // the fitted recipe, printed through its own forward model, comes out true
        assert!(b > 0.0 && a <= 0.05 * b, "{r}");
    }
    let mesh = warpfit::io::read_mesh(Path::new(&d("out.stl")))
        .unwrap()
        .mesh;
    assert!(mesh.is_closed());
    assert_eq!(warpfit::model::regions::bodies(&mesh).len(), 3);
}

/// A job's mistakes are errors before any work: a body without a region, the segmentation
/// off, an initial registration (each body has its own pose).
#[test]
fn a_job_without_a_region_for_every_body_or_without_segmentation_is_refused() {
    let cad = job_cad();
    let view = View {
        name: "scene.ply".into(),
        points: vec![Point3::new(0.0, 0.0, 0.0); 10],
        weights: None,
        initial: None,
    };
    let regions = |text: &str| {
        Regions::parse(Path::new("R.json"), text)
            .unwrap()
            .resolve(&cad)
            .unwrap()
    };
    let two = regions(
        r#"{"regions": [{"name": "bar", "body": 0, "effects": ["curling"]},
                         {"name": "box", "body": 1, "effects": ["trapezoid"]}]}"#,
    );
    let e = fit_bodies(
        &cad,
        std::slice::from_ref(&view),
        &two,
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("the CAD has 3 bodies and body 2") && e.contains("has no region"),
        "{e}"
    );
    let all = regions(REGIONS);
    let off = FitOptions {
        segment: None,
        ..FitOptions::default()
    };
    let e = fit_bodies(&cad, std::slice::from_ref(&view), &all, &off, &NoProgress).unwrap_err();
    assert!(e.to_string().contains("segmentation, which is off"), "{e}");
    let posed = View {
        weights: None,
        initial: Some(Isometry3::identity()),
        ..view.clone()
    };
    let e = fit_bodies(&cad, &[posed], &all, &FitOptions::default(), &NoProgress).unwrap_err();
    assert!(e.to_string().contains("initial registration"), "{e}");
    // a scan without the parts: the segmentation's error, naming the view
    let e = fit_bodies(&cad, &[view], &all, &FitOptions::default(), &NoProgress).unwrap_err();
    assert!(
        matches!(e, FitError::Clutter { .. }) && e.to_string().starts_with("view scene.ply: "),
        "{e}"
    );
}
