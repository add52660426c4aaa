//! `warpfit fit` and `warpfit register` on cluttered scenes through the binary: the bar on a
//! table with a clamp block and the frame beside it, upright (turned about Z) and upside down
//! — the poses the current coarse registration handles; lying on its side waits for the
//! global registration — fitted within the tolerances of issue 3; the fit file's `input`
//! says what was left out. A scene without the bar: one line on stderr naming the scan and
//! what was found, non-zero exit, no fit file. Scenes from `warpfit::scan::scene` (seeded, planted
//! poses), written as PLY.

mod common;

use common::warpfit;

use std::path::Path;

use serde_json::Value;
use warpfit::geometry::mesh::TriMesh;
use warpfit::model::effects::{effect_by_name, EffectInstance, ParamKind};
use warpfit::model::fitfile::FitFile;
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::scan::scene::{simulate_scene, Rest, SceneOptions, ScenePart};
use warpfit::scan::simulate::{ScanOptions, SensorModel};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const TRUTH: [f64; 3] = [27.5, 0.42, 0.24];

fn scene_file(
    dir: &Path,
    name: &str,
    part: &str,
    rest: Rest,
    turn_deg: f64,
    seed: u64,
) -> (std::path::PathBuf, warpfit::geometry::Isometry3) {
    let cad = reference_part(part).unwrap();
    let recipe = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        reference_part("tensile-bar").unwrap().bounding_box(),
        TRUTH.to_vec(),
    )
    .unwrap()]);
    let opts = SceneOptions {
        scan: ScanOptions {
            spacing: 0.4,
            max_edge: 1.0,
            noise_sigma: 0.015,
            outlier_fraction: 0.005,
            seed,
            sensor: SensorModel {
                points: 200,
                ..SensorModel::default()
            },
            ..ScanOptions::default()
        },
        clamp_mm: Some([30.0, 30.0, 20.0]),
        others: vec![reference_part(if part == "frame" { "cube" } else { "frame" }).unwrap()],
        ..SceneOptions::default()
    };
    let scene = simulate_scene(
        &[ScenePart {
            cad,
            recipe,
            rotation: rest.rotation(),
            turn_deg,
        }],
        &opts,
    )
    .unwrap();
    let path = dir.join(name);
    warpfit::io::write_ply(&path, &scene.points, true).unwrap();
    (path, scene.scan_to_cad[0])
}

fn bar_stl(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("bar.stl");
    let bar: TriMesh = reference_part("tensile-bar").unwrap();
    warpfit::io::write_stl(&p, &bar).unwrap();
    p
}

#[test]
fn the_bar_on_a_cluttered_table_fits_upright_and_upside_down() {
    let dir = tempfile::tempdir().unwrap();
    let cad = bar_stl(dir.path());
    for (k, (rest, turn, seen)) in [(Rest::Flat, 35.0, "h2"), (Rest::UpsideDown, -60.0, "h1")]
        .into_iter()
        .enumerate()
    {
        let (scan, truth) = scene_file(
            dir.path(),
            &format!("scene{k}.ply"),
            "tensile-bar",
            rest,
            turn,
            20 + k as u64,
        );
        let out = dir.path().join(format!("fit{k}.json"));
        let o = warpfit(&[
            "fit",
            "--cad",
            s(&cad),
            "--scan",
            s(&scan),
            "--effects",
            "curling",
            "-o",
            s(&out),
            "--quiet",
        ]);
        assert!(
            o.status.success(),
            "{rest:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let fit = FitFile::read(&out).unwrap();
        let p = &fit.effects[0].params;
        let tol_d = common::tolerance("curling", "d", ParamKind::Breakpoint);
        let tol_h = common::tolerance("curling", "h1", ParamKind::Amplitude);
        let d = p["d"].unwrap();
        assert!((d - TRUTH[0]).abs() < tol_d, "{rest:?}: d {d}");
        let h = p[seen].unwrap();
        let want = if seen == "h1" { TRUTH[1] } else { TRUTH[2] };
        assert!((h - want).abs() < tol_h, "{rest:?}: {seen} {h}");
        let (err, _) = common::corner_error(
            &reference_part("tensile-bar").unwrap().bounding_box(),
            &fit.registration.to_isometry().unwrap(),
            &truth,
        );
        assert!(err < 0.1, "{rest:?}: corner error {err} mm");
        // the fit file says what went: the table, the block, the frame
        let input: &Value = &fit.extra["input"];
        let reasons: Vec<&str> = input["left_out"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["reason"].as_str().unwrap())
            .collect();
        assert!(reasons.contains(&"table plane"), "{reasons:?}");
        assert!(
            reasons
                .iter()
                .filter(|r| r.starts_with("cluster of"))
                .count()
                >= 2,
            "{reasons:?}"
        );
        assert!(input["kept"].as_u64().unwrap() < input["points"].as_u64().unwrap() / 3);
        assert!(dir.path().join(format!("fit{k}_scene0.png")).exists());
    }
    // register alone on the last scene
    let (scan, truth) = scene_file(
        dir.path(),
        "scene_r.ply",
        "tensile-bar",
        Rest::Flat,
        10.0,
        31,
    );
    let out = dir.path().join("reg.json");
    let o = warpfit(&[
        "register",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan),
        "-o",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let reg = FitFile::read(&out).unwrap();
    // a rigid registration of a box cannot tell its four 180° symmetries apart (the fit
    // can, by the warpage): the corner error is taken against the nearest of them
    let bbox = reference_part("tensile-bar").unwrap().bounding_box();
    let fitted = reg.registration.to_isometry().unwrap();
    let c = bbox.center();
    let err = [
        [1.0, 1.0, 1.0],
        [1.0, -1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
    ]
    .iter()
    .map(|d| {
        bbox.corners()
            .iter()
            .map(|q| {
                let sym = c + (q - c).component_mul(&nalgebra::Vector3::new(d[0], d[1], d[2]));
                (fitted * (truth.inverse() * q) - sym).norm()
            })
            .fold(0.0, f64::max)
    })
    .fold(f64::INFINITY, f64::min);
    // a rigid ICP is biased by the 0.4 mm of curling
    assert!(err < 0.6, "register: corner error {err} mm");
    assert!(reg.extra.contains_key("input"));
}

#[test]
fn a_scene_without_the_bar_is_refused_with_what_was_found() {
    let dir = tempfile::tempdir().unwrap();
    let cad = bar_stl(dir.path());
    let (scan, _) = scene_file(dir.path(), "no-bar.ply", "frame", Rest::Flat, 0.0, 3);
    let out = dir.path().join("fit.json");
    let o = warpfit(&[
        "fit",
        "--cad",
        s(&cad),
        "--scan",
        s(&scan),
        "--effects",
        "curling",
        "-o",
        s(&out),
        "--quiet",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("no-bar.ply"), "{err}");
    assert!(
        err.contains("no cluster the size of the part (95×20×8 mm)"),
        "{err}"
    );
    assert!(err.contains("table plane"), "{err}");
    assert!(!out.exists());
}
