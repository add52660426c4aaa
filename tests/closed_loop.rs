//! The closed loop, end to end through the command line: fit a sample scan, compensate the
//! CAD with that fit, "print" the compensated part through the true warpage (the truth
//! file's recipe: a simulated print), and measure the printed part against the nominal CAD.
//! Issue 4: with `invert` the printed RMS deviation is at most 5 % of the uncompensated
//! part's and its largest deviation at most 10 %.

use std::path::{Path, PathBuf};
use std::process::Command;

use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;

fn scans() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

fn warpfit(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "warpfit {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// RMS and largest distance (mm) of the printed surface from the nominal CAD, sampled at the
/// vertices and triangle centroids of `printed`.
fn deviation(printed: &TriMesh, nominal: &MeshDistance) -> (f64, f64) {
    let mut samples: Vec<_> = printed.vertices().to_vec();
    for t in 0..printed.triangles().len() {
        let [a, b, c] = printed.triangle(t);
        samples.push(nalgebra::Point3::from(
            (a.coords + b.coords + c.coords) / 3.0,
        ));
    }
    let d: Vec<f64> = nominal
        .closest_batch(&samples)
        .iter()
        .map(|c| c.signed_distance.abs())
        .collect();
    let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
    (rms, d.iter().copied().fold(0.0, f64::max))
}

/// What GUIDE.md's closed-loop table states for a case: the uncompensated RMS and max
/// (mm, to ±0.0005: they depend on the truth alone) and the compensated RMS and max with the
/// tolerance each is asserted to (a change of that size is a real one).
struct Stated {
    rms0: f64,
    max0: f64,
    rms1: (f64, f64),
    max1: (f64, f64),
}

fn round_trip(case: &str, scan_args: &[&str], effects: &str, readme: Stated) {
    let dir = tempfile::tempdir().unwrap();
    let cad_path = scans().join(format!("{case}.stl"));
    let fit_path = dir.path().join("fit.json");
    let out_path = dir.path().join("comp.stl");
    let cad_s = cad_path.to_str().unwrap();
    let mut args = vec![
        "fit",
        "--cad",
        cad_s,
        "--effects",
        effects,
        "-o",
        fit_path.to_str().unwrap(),
        "-q",
        "--no-plots",
    ];
    let scan_paths: Vec<String> = scan_args
        .iter()
        .map(|s| scans().join(s).display().to_string())
        .collect();
    for s in &scan_paths {
        args.push("--scan");
        args.push(s);
    }
    warpfit(&args);
    warpfit(&[
        "compensate",
        "--cad",
        cad_s,
        "--fit",
        fit_path.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
    ]);

    let truth_path = scans().join(format!("{case}.truth.json"));
    let truth = Recipe::from_fit(&FitFile::read(&truth_path).unwrap(), &truth_path).unwrap();
    let cad = warpfit::io::read_mesh(&cad_path).unwrap().mesh;
    let nominal = MeshDistance::new(&cad).unwrap();
    let compensated = warpfit::io::read_mesh(&out_path).unwrap().mesh;
    let printed = compensated.map_vertices(|p| truth.map(p)).unwrap();
    let uncompensated = cad
        .refined_uniform(1.0)
        .map_vertices(|p| truth.map(p))
        .unwrap();
    let (rms0, max0) = deviation(&uncompensated, &nominal);
    let (rms1, max1) = deviation(&printed, &nominal);
    let msg = format!(
        "{case}: uncompensated rms {rms0:.4} max {max0:.4} mm; compensated rms {rms1:.5} ({:.1} %) max {max1:.5} ({:.1} %)",
        100.0 * rms1 / rms0,
        100.0 * max1 / max0
    );
    eprintln!("{msg}");
    assert!(rms1 <= 0.05 * rms0 && max1 <= 0.10 * max0, "{msg}");
    let near = |got: f64, (want, tol): (f64, f64)| (got - want).abs() <= tol;
    assert!(
        near(rms0, (readme.rms0, 5e-4))
            && near(max0, (readme.max0, 5e-4))
            && near(rms1, readme.rms1)
            && near(max1, readme.max1),
        "{msg}: GUIDE.md's table says {} / {} → {} / {} mm",
        readme.rms0,
        readme.max0,
        readme.rms1.0,
        readme.max1.0
    );
}

#[test]
fn fitted_curl_compensates_the_bar() {
    let readme = Stated {
        rms0: 0.067,
        max0: 0.400,
        rms1: (0.00003, 0.00002),
        max1: (0.00015, 0.00008),
    };
    round_trip("bar-curl", &["bar-curl.ply"], "curling", readme);
}

#[test]
fn fitted_curl_and_trapezoid_from_two_views_compensate_the_slab() {
    let readme = Stated {
        rms0: 0.079,
        max0: 0.460,
        rms1: (0.0004, 0.0002),
        max1: (0.0006, 0.0002),
    };
    round_trip(
        "slab-curl-trap",
        &["slab-curl-trap.top.ply", "slab-curl-trap.bottom.ply"],
        "curling,trapezoid",
        readme,
    );
}

/// A fresh case from warpfit's own simulator: a bar curled with other parameters, scanned
/// lying as printed (turned 35°) and upside down (turned −70°), fitted, compensated from the
/// fit, printed through the true warpage.
#[test]
fn fresh_simulated_two_view_scan_fit_compensates_the_bar() {
    use warpfit::fit::fitting::{fit, FitOptions, View};
    use warpfit::model::effects::{effect_by_name, EffectInstance};
    use warpfit::produce::compensation::{compensate, CompensateOptions};
    use warpfit::progress::NoProgress;
    use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

    const SEED: u64 = 4242;
    let cad = warpfit::model::parts::reference_part("tensile-bar").unwrap();
    let bbox = cad.bounding_box();
    let truth = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        bbox,
        vec![24.0, 0.36, 0.21],
    )
    .unwrap()]);
    let views: Vec<View> = [(35.0, false), (-70.0, true)]
        .iter()
        .enumerate()
        .map(|(i, (turn, down))| {
            let opts = ScanOptions {
                seed: SEED + i as u64,
                spacing: 0.6,
                max_edge: 1.0,
                pose: Some(TablePose {
                    turn_deg: *turn,
                    tilt_deg: [0.8, -0.5],
                    offset: nalgebra::Vector3::new(120.0, -35.0, 4.0),
                    upside_down: *down,
                }),
                ..ScanOptions::default()
            };
            View {
                name: format!("view{i}"),
                points: simulate_scan(&cad, &truth, &opts).unwrap().points,
                weights: None,
                initial: None,
            }
        })
        .collect();
    let f = fit(
        &cad,
        &views,
        &["curling".to_string()],
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let fitted = Recipe::new(f.effects.iter().map(|e| e.instance.clone()).collect());
    let comp = compensate(&cad, &fitted, &CompensateOptions::default()).unwrap();
    let nominal = MeshDistance::new(&cad).unwrap();
    let printed = comp.mesh.map_vertices(|p| truth.map(p)).unwrap();
    let uncompensated = cad
        .refined_uniform(1.0)
        .map_vertices(|p| truth.map(p))
        .unwrap();
    let (rms0, max0) = deviation(&uncompensated, &nominal);
    let (rms1, max1) = deviation(&printed, &nominal);
    let msg = format!(
        "seed {SEED}: fitted {:?}; uncompensated rms {rms0:.4} max {max0:.4}; compensated rms {rms1:.5} ({:.1} %) max {max1:.5} ({:.1} %)",
        f.effects[0].instance.params(),
        100.0 * rms1 / rms0,
        100.0 * max1 / max0
    );
    eprintln!("{msg}");
    assert!(rms1 <= 0.05 * rms0 && max1 <= 0.10 * max0, "{msg}");
}
