//! Ties between poses (issue 21, item 2): a symmetric part in a symmetric pose. Scenes from
//! the simulator with planted warpage and poses: the pincushion cube upside down and on its
//! end on the table, the curled bar and the frame on the table, the curled bar by hand at
//! several noise levels and seeds. Where the tie changes parameters, `warpfit fit` stops in
//! one line (no fit file) unless `--rest FACE` says which face lay on the table; where it
//! does not, or where a sign convention of EFFECTS.md breaks it, the fit goes on and its
//! `pose_tie` record says so. Every case prints its seed on failure.

mod common;

use std::path::{Path, PathBuf};

use common::warpfit;
use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::geometry::Cuboid;
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::fitfile::FitFile;
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scene::{simulate_handheld, ScenePart};
use warpfit::scan::simulate::{ScanOptions, SensorModel};

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `warpfit simulate` of the sample `case`'s CAD warped by its truth, with `scene` options;
/// the scan and its truth file.
fn simulate(dir: &Path, case: &str, name: &str, seed: u64, scene: &[&str]) -> (PathBuf, PathBuf) {
    let scan = dir.join(format!("{name}.ply"));
    let truth = dir.join(format!("{name}.truth.json"));
    let cad = scans().join(format!("{case}.stl"));
    let recipe = scans().join(format!("{case}.truth.json"));
    let seed = seed.to_string();
    let mut args = vec![
        "simulate",
        "--cad",
        s(&cad),
        "--recipe",
        s(&recipe),
        "-o",
        s(&scan),
        "--truth",
        s(&truth),
        "--seed",
        &seed,
        "--spacing",
        "0.4",
        "--max-edge",
        "1",
    ];
    args.extend_from_slice(scene);
    let o = warpfit(&args);
    assert!(
        o.status.success(),
        "{name} (seed {seed}): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    (scan, truth)
}

/// `warpfit fit` of `scan` against the sample `case`'s CAD, with `extra` options.
fn fit_cli(
    case: &str,
    scan: &Path,
    effects: &str,
    out: &Path,
    extra: &[&str],
) -> std::process::Output {
    let cad = scans().join(format!("{case}.stl"));
    let mut args = vec![
        "fit",
        "--cad",
        s(&cad),
        "--scan",
        s(scan),
        "--effects",
        effects,
        "-o",
        s(out),
        "--no-plots",
    ];
    args.extend_from_slice(extra);
    warpfit(&args)
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The fitted parameters of the first effect (None: null).
fn params(f: &FitFile) -> indexmap::IndexMap<String, Option<f64>> {
    f.effects[0].params.clone()
}

/// The fit file's `pose_tie` record.
fn tie(f: &FitFile) -> serde_json::Value {
    f.extra
        .get("pose_tie")
        .cloned()
        .unwrap_or(serde_json::Value::Null)
}

/// Largest corner distance (mm) between the fitted and the true pose of a cube, up to a
/// quarter turn about its vertical centre line, and that turn.
fn cube_corner_error(fitted: &FitFile, truth: &FitFile) -> (f64, usize) {
    let bbox = Cuboid::new([0.0; 3], [50.0; 3]).unwrap();
    common::corner_error_square(
        &bbox,
        &fitted.registration.to_isometry().unwrap(),
        &truth.registration.to_isometry().unwrap(),
    )
}

/// The sample cube's pincushion upside down on the table: the scan cannot tell its top
/// from its down skin (every face may be the one on the table), and its faces sink by
/// different depths (sides 0.2875, top 0.1438, down skin 0), so the fit stops in one line
/// naming the tie and `--rest`, and writes nothing. With `--rest +z` it fits: the top lay on
/// the table and is `null`, the down skin (now seen) 0, the sides 0.2875; the four turns
/// about the table's normal left give the same depths (harmless, recorded).
#[test]
fn the_cube_upside_down_stops_on_the_tie_and_fits_with_rest_z() {
    const SEED: u64 = 3;
    let dir = tempfile::tempdir().unwrap();
    let (scan, truth_path) = simulate(
        dir.path(),
        "cube-pincushion",
        "cube-upside-down",
        SEED,
        &["--table", "--rest", "upside-down", "--turn-deg", "10"],
    );
    let out = dir.path().join("fit.json");
    let o = fit_cli("cube-pincushion", &scan, "pincushion", &out, &[]);
    let err = stderr(&o);
    assert!(
        !o.status.success(),
        "seed {SEED}: a tie that changes the depths was fitted"
    );
    assert_eq!(err.trim().lines().count(), 1, "seed {SEED}: {err}");
    for want in [
        "cube-upside-down.ply",
        "poses",
        "t_zpos",
        "t_zneg",
        "--rest FACE",
        "--init",
    ] {
        assert!(
            err.contains(want),
            "seed {SEED}: '{want}' missing in: {err}"
        );
    }
    assert!(!out.exists(), "seed {SEED}: a fit file was left behind");

    let o = fit_cli(
        "cube-pincushion",
        &scan,
        "pincushion",
        &out,
        &["--rest", "+z"],
    );
    assert!(o.status.success(), "seed {SEED}: {}", stderr(&o));
    let f = FitFile::read(&out).unwrap();
    let truth = FitFile::read(&truth_path).unwrap();
    let p = params(&f);
    let t = params(&truth);
    let report = format!("seed {SEED}: fitted {p:?}, truth {t:?}, tie {}", tie(&f));
    assert_eq!(p["t_zpos"], None, "{report}");
    for k in ["t_zneg", "t_xneg", "t_xpos"] {
        assert!(
            (p[k].unwrap() - t[k].unwrap()).abs() <= 0.005,
            "{k}: {report}"
        );
    }
    let (e, _) = cube_corner_error(&f, &truth);
    assert!(e <= 0.02, "corner error {e:.4} mm: {report}");
    let rec = tie(&f);
    assert_eq!(rec["harmless"], true, "{report}");
    assert!(rec["poses"].as_u64().unwrap() >= 2, "{report}");
    assert!(
        rec["broken_by"][0].as_str().unwrap().contains("--rest +z"),
        "{report}"
    );
    assert!(
        rec["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["down"][0] == "+z"),
        "{report}"
    );
}

/// The sample cube on its end (its +x face on the table): `--rest +x` fixes the pose up to
/// a turn about the table's normal; that turn still changes which of the side faces is the
/// top (0.1438) and which the down skin (0), so the fit goes on with the pose turned least
/// from the scanner's axes — the true one — and the record lists what the turn changes.
/// The +x face lay on the table: `null`.
#[test]
fn the_cube_on_its_end_fits_with_rest_x_and_names_what_the_turn_changes() {
    const SEED: u64 = 4;
    let dir = tempfile::tempdir().unwrap();
    let (scan, truth_path) = simulate(
        dir.path(),
        "cube-pincushion",
        "cube-end",
        SEED,
        &["--table", "--rest", "end"],
    );
    let out = dir.path().join("fit.json");
    let o = fit_cli(
        "cube-pincushion",
        &scan,
        "pincushion",
        &out,
        &["--rest", "+x"],
    );
    assert!(o.status.success(), "seed {SEED}: {}", stderr(&o));
    let summary = String::from_utf8_lossy(&o.stdout);
    let f = FitFile::read(&out).unwrap();
    let truth = FitFile::read(&truth_path).unwrap();
    let (p, t) = (params(&f), params(&truth));
    let report = format!("seed {SEED}: fitted {p:?}, truth {t:?}, tie {}", tie(&f));
    assert_eq!(p["t_xpos"], None, "{report}");
    let (e, k) = cube_corner_error(&f, &truth);
    assert!(
        e <= 0.02 && k == 0,
        "corner error {e:.4} mm (turned {k}): {report}"
    );
    for (name, v) in &p {
        if let Some(v) = v {
            assert!(
                (v - t[name].unwrap()).abs() <= if name == "b" { 0.3 } else { 0.005 },
                "{name}: {report}"
            );
        }
    }
    let rec = tie(&f);
    assert_eq!(rec["harmless"], false, "{report}");
    let differs: Vec<&str> = rec["differs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_str().unwrap())
        .collect();
    assert!(differs.contains(&"pincushion.t_zpos"), "{report}");
    assert!(differs.iter().all(|d| !d.contains("t_x")), "{report}");
    assert!(
        summary.contains("pose tie:") && summary.contains("--init"),
        "seed {SEED}: {summary}"
    );
}

/// The sample cube as it lies in `scans/` (on its down skin, no table in the scan) ties
/// like any cube: without a hint the fit stops; `--rest -z` fits it (tests/fit_samples.rs
/// checks the numbers). Bad `--rest` is refused in one line: an unknown face, a face count
/// that is not one per `--scan`, and a face the part cannot lie on in this scan (the bar
/// lies flat; its poses put −z or +z down, never +x), and a face the scan saw (the bar
/// scanned all round did not lie on its down skin).
#[test]
fn the_sample_cube_needs_rest_and_bad_rest_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fit.json");
    let cube = scans().join("cube-pincushion.ply");
    let o = fit_cli("cube-pincushion", &cube, "pincushion", &out, &[]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("--rest FACE") && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!out.exists());
    let o = fit_cli(
        "cube-pincushion",
        &cube,
        "pincushion",
        &out,
        &["--rest", "+w"],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("'+w' is not a face of the CAD"),
        "{}",
        stderr(&o)
    );
    let o = fit_cli(
        "cube-pincushion",
        &cube,
        "pincushion",
        &out,
        &["--rest", "-z,+z"],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--rest gives 2 face(s) for 1 view(s)"),
        "{}",
        stderr(&o)
    );
    let bar = scans().join("bar-curl-shrink.ply");
    let o = fit_cli("bar-curl-shrink", &bar, "curling", &out, &["--rest", "+x"]);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains(
            "--rest +x: no pose that explains the scan puts the CAD's +x face on the table"
        ),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!out.exists());
    // the bar seen all round: its down skin was scanned, so it did not lie on it
    let all = scans().join("bar-curl.ply");
    let o = fit_cli("bar-curl", &all, "curling", &out, &["--rest", "-z"]);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(err.contains("--rest -z: the scan saw that face"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!out.exists());
}

/// Harmless ties on the table: the curled bar lying flat (turned end for end it is the same
/// curl; turned over it would sink its ends, which EFFECTS.md §1's sign rules out), and the
/// frame lying flat and on its side (its blocked shrinkage is the same in all four poses).
/// The fits go on, within tolerance, and say so.
#[test]
fn a_bar_and_a_frame_on_the_table_tie_harmlessly() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str, u64, &[&str]); 3] = [
        (
            "bar-curl",
            "bar-flat",
            "curling",
            5,
            &["--table", "--turn-deg", "20"],
        ),
        (
            "frame-blocked",
            "frame-flat",
            "blocked_shrinkage",
            6,
            &["--table", "--turn-deg", "-15"],
        ),
        (
            "frame-blocked",
            "frame-side",
            "blocked_shrinkage",
            7,
            &["--table", "--rest", "side", "--turn-deg", "10"],
        ),
    ];
    for (case, name, effects, seed, scene) in cases {
        let (scan, truth_path) = simulate(dir.path(), case, name, seed, scene);
        let out = dir.path().join(format!("{name}.fit.json"));
        let o = fit_cli(case, &scan, effects, &out, &[]);
        assert!(o.status.success(), "{name} (seed {seed}): {}", stderr(&o));
        let f = FitFile::read(&out).unwrap();
        let truth = FitFile::read(&truth_path).unwrap();
        let (p, t) = (params(&f), params(&truth));
        let rec = tie(&f);
        let report = format!("{name} (seed {seed}): fitted {p:?}, truth {t:?}, tie {rec}");
        assert_eq!(rec["harmless"], true, "{report}");
        for (k, v) in &p {
            let tol = match k.as_str() {
                "d" | "d1" | "d2" => 0.3,
                "lambda" => 0.05,
                _ => 0.005,
            };
            if let Some(v) = v {
                assert!((v - t[k].unwrap()).abs() <= tol, "{k}: {report}");
            }
        }
        if case == "bar-curl" {
            let by = rec["broken_by"][0].as_str().unwrap_or("");
            assert!(
                by.contains("sign of curling") && by.contains("EFFECTS.md §1"),
                "{report}"
            );
            assert!(p["h1"].is_none() && p["h2"].is_some(), "{report}");
        }
    }
}

/// The curled bar by hand (turned anyhow, seen all round, no table): turned over it explains
/// the same shape with h1 and h2 negated and swapped, which EFFECTS.md §1 rules out; at
/// every noise level and seed the fit comes out the right way up, each of h1, h2 within
/// five standard errors or issue 3's tolerance scaled with the noise (at 0.3 mm the split
/// between h1 and h2 is biased by a few hundredths; turned over they would be 0.56 off),
/// and the registration within 0.02 mm at the corners scaled likewise (up to the turn end
/// for end, which maps the curl onto itself).
#[test]
fn the_curled_bar_by_hand_comes_out_the_right_way_up_at_any_noise() {
    use rand::{Rng, SeedableRng};
    let cad = reference_part("tensile-bar").unwrap();
    let truth = [24.0, 0.28, 0.28];
    let recipe = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        truth.to_vec(),
    )
    .unwrap()]);
    let mut report = String::new();
    let mut failed = false;
    for noise in [0.015, 0.1, 0.3] {
        for seed in [11u64, 12] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let angles: [f64; 3] = std::array::from_fn(|_| rng.random_range(-180.0..180.0f64));
            let part = ScenePart {
                cad: cad.clone(),
                recipe: recipe.clone(),
                rotation: nalgebra::UnitQuaternion::from_euler_angles(
                    angles[0].to_radians(),
                    angles[1].to_radians(),
                    angles[2].to_radians(),
                ),
                turn_deg: 0.0,
            };
            let opts = ScanOptions {
                spacing: 0.4,
                max_edge: 1.0,
                noise_sigma: noise,
                outlier_fraction: 0.005,
                seed,
                sensor: SensorModel {
                    points: 200,
                    ..SensorModel::default()
                },
                ..ScanOptions::default()
            };
            let scene = simulate_handheld(&part, &opts).unwrap();
            let views = [View {
                name: "handheld".into(),
                points: scene.points,
                weights: None,
                initial: None,
            }];
            let f = fit(
                &cad,
                &views,
                &["curling".into()],
                &FitOptions::default(),
                &NoProgress,
            );
            let f = match f {
                Ok(f) => f,
                Err(e) => {
                    failed = true;
                    report.push_str(&format!("noise {noise} seed {seed}: {e}   <-- FAIL\n"));
                    continue;
                }
            };
            let fe = &f.effects[0];
            let p = fe.instance.params();
            let (err, _) = common::corner_error(
                &cad.bounding_box(),
                &f.views[0].scan_to_cad,
                &scene.scan_to_cad[0],
            );
            let mut ok = err <= 0.02 * (noise / 0.015).max(1.0);
            for m in [1, 2] {
                let se = fe.std_error[m].unwrap_or(f64::INFINITY);
                let tol = (5.0 * se).max(0.005 * noise / 0.015);
                ok &= fe.null_reason[m].is_none() && (p[m] - truth[m]).abs() <= tol;
            }
            let by = f
                .tie
                .as_ref()
                .map(|t| t.broken_by.join("; "))
                .unwrap_or_default();
            report.push_str(&format!(
                "noise {noise} seed {seed} euler {angles:.0?}: h1 {:.4} ± {:.4}, h2 {:.4} ± {:.4}, corner error {err:.4} mm, tie broken by {by}{}\n",
                p[1],
                fe.std_error[1].unwrap_or(f64::NAN),
                p[2],
                fe.std_error[2].unwrap_or(f64::NAN),
                if ok { "" } else { "   <-- FAIL" }
            ));
            failed |= !ok;
        }
    }
    assert!(!failed, "{report}");
    eprint!("{report}");
}
