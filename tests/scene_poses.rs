//! The fit from any pose, on scenes from the simulator (`warpfit::scan::scene`, planted poses and
//! warpage): the curled bar lying on its side and on its end on a table with a clamp block
//! and the frame beside it, and handheld (turned anyhow, seen from two sides, no table).
//! The segmentation leaves the table and the other objects out, the global registration
//! finds the pose without a hint, and the fit lands within the fit tests' tolerances: every
//! view within 0.02 mm at the corners, the curl's observed parameters within issue 3's.
//! Through the library and through the binary (`warpfit simulate --table --clamp --rest
//! side|end`, `--handheld`, then `warpfit fit`).

mod common;

use common::warpfit;

use std::path::Path;

use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::Isometry3;
use warpfit::model::effects::{effect_by_name, EffectInstance, ParamKind};
use warpfit::model::fitfile::FitFile;
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scene::{simulate_handheld, simulate_scene, Rest, SceneOptions, ScenePart};
use warpfit::scan::simulate::{ScanOptions, SensorModel};

/// The planted curl: `d`, `h1`, `h2`.
const TRUTH: [f64; 3] = [24.5, 0.38, 0.22];
/// Corner error of every view after the fit, mm (the fit tests' tolerance).
const CORNER_TOL: f64 = 0.02;

fn scan_opts(seed: u64) -> ScanOptions {
    ScanOptions {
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
    }
}

fn bar_part(rotation: nalgebra::UnitQuaternion<f64>, turn_deg: f64) -> ScenePart {
    let cad = reference_part("tensile-bar").unwrap();
    let recipe = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        TRUTH.to_vec(),
    )
    .unwrap()]);
    ScenePart {
        cad,
        recipe,
        rotation,
        turn_deg,
    }
}

/// The bar on the table with a 30×30×20 mm clamp block and the frame beside it.
fn table_scene(
    rest: Rest,
    turn_deg: f64,
    seed: u64,
) -> (Vec<warpfit::geometry::Point3>, Isometry3) {
    let opts = SceneOptions {
        scan: scan_opts(seed),
        clamp_mm: Some([30.0, 30.0, 20.0]),
        others: vec![reference_part("frame").unwrap()],
        ..SceneOptions::default()
    };
    let s = simulate_scene(&[bar_part(rest.rotation(), turn_deg)], &opts).unwrap();
    (s.points, s.scan_to_cad[0])
}

/// Checks a fitted pose and curl against the truth: the corner error (up to the bar's 180°
/// turn about its vertical centre line, which maps the curl onto itself) and every
/// parameter the view determined; returns the corner error.
fn check(
    what: &str,
    cad: &TriMesh,
    (fitted, truth): (&Isometry3, &Isometry3),
    params: &[Option<f64>; 3],
    planted: &[f64; 3],
) -> f64 {
    let (err, _) = common::corner_error(&cad.bounding_box(), fitted, truth);
    assert!(err <= CORNER_TOL, "{what}: corner error {err:.4} mm");
    let tol = [
        common::tolerance("curling", "d", ParamKind::Breakpoint),
        common::tolerance("curling", "h1", ParamKind::Amplitude),
        common::tolerance("curling", "h2", ParamKind::Amplitude),
    ];
    let mut seen = 0;
    for (k, name) in ["d", "h1", "h2"].iter().enumerate() {
        if let Some(v) = params[k] {
            seen += 1;
            assert!(
                (v - planted[k]).abs() <= tol[k],
                "{what}: {name} {v} (truth {})",
                planted[k]
            );
        }
    }
    assert!(seen >= 2, "{what}: only {seen} parameters determined");
    err
}

/// The library: on its side, on its end, handheld, each fitted without a hint.
#[test]
fn the_bar_fits_on_its_side_on_its_end_and_handheld() {
    let cad = reference_part("tensile-bar").unwrap();
    let handheld = simulate_handheld(
        &bar_part(
            nalgebra::UnitQuaternion::from_euler_angles(
                40f64.to_radians(),
                -115f64.to_radians(),
                70f64.to_radians(),
            ),
            0.0,
        ),
        &scan_opts(43),
    )
    .unwrap();
    let cases = [
        ("side", table_scene(Rest::Side, -20.0, 41)),
        ("end", table_scene(Rest::End, 15.0, 42)),
        ("handheld", (handheld.points, handheld.scan_to_cad[0])),
    ];
    let mut report = String::new();
    for (what, (points, truth)) in cases {
        let views = vec![View {
            name: what.into(),
            points,
            weights: None,
            initial: None,
        }];
        let f = fit(
            &cad,
            &views,
            &["curling".to_string()],
            &FitOptions::default(),
            &NoProgress,
        )
        .unwrap_or_else(|e| panic!("{what}: {e}"));
        let p = f.effects[0].instance.params();
        let params: [Option<f64>; 3] =
            std::array::from_fn(|k| f.effects[0].null_reason[k].is_none().then_some(p[k]));
        let err = check(
            what,
            &cad,
            (&f.views[0].scan_to_cad, &truth),
            &params,
            &TRUTH,
        );
        report.push_str(&format!("{what}: corner error {err:.4} mm, {params:?}\n"));
    }
    eprint!("{report}");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The binary: `warpfit simulate` makes the scenes (on its side and on its end with table
/// and clamp, handheld), `warpfit fit` fits them without a hint.
#[test]
fn warpfit_fits_simulated_scenes_in_any_pose() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // the sample bar and its planted curl
    let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("scans");
    let cad_path = samples.join("bar-curl.stl");
    let recipe_path = samples.join("bar-curl.truth.json");
    let cad = warpfit::io::read_mesh(&cad_path).unwrap().mesh;
    let cases: [(&str, &[&str]); 3] = [
        (
            "side",
            &["--table", "--clamp", "--rest", "side", "--turn-deg", "30"],
        ),
        (
            "end",
            &["--table", "--clamp", "--rest", "end", "--turn-deg", "-10"],
        ),
        ("handheld", &["--handheld", "-35,140,20"]),
    ];
    for (k, (what, scene_args)) in cases.iter().enumerate() {
        let scan = d.join(format!("{what}.ply"));
        let truth = d.join(format!("{what}.truth.json"));
        let seed = (51 + k).to_string();
        let mut args = vec![
            "simulate",
            "--cad",
            s(&cad_path),
            "--recipe",
            s(&recipe_path),
            "-o",
            s(&scan),
            "--truth",
            s(&truth),
            "--seed",
            &seed,
            "--spacing",
            "0.4",
        ];
        args.extend_from_slice(scene_args);
        let o = warpfit(&args);
        assert!(
            o.status.success(),
            "{what}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let out = d.join(format!("{what}.fit.json"));
        let o = warpfit(&[
            "fit",
            "--cad",
            s(&cad_path),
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
            "{what}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let fitted = FitFile::read(&out).unwrap();
        let truth = FitFile::read(&truth).unwrap();
        let curl = |f: &FitFile| {
            let p = &f.effects[0].params;
            [p["d"], p["h1"], p["h2"]]
        };
        let planted = curl(&truth).map(|v| v.unwrap());
        let err = check(
            what,
            &cad,
            (
                &fitted.registration.to_isometry().unwrap(),
                &truth.registration.to_isometry().unwrap(),
            ),
            &curl(&fitted),
            &planted,
        );
        eprintln!("warpfit fit, {what}: corner error {err:.4} mm");
    }
}
