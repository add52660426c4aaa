//! The fit on freshly simulated scans (`warpfit::scan::simulate`): seeds, parameters, table poses
//! and coverage other than the sample scans', checked against the planted truth with the
//! tolerances of issue 3 (`common::check_params`, `common::corner_error`).
//!
//! Every case plants effect parameters on a reference part, simulates one or two laser scans
//! with a known table pose (`SimulatedScan::scan_to_cad` is the true registration), fits the
//! listed effects and compares. "All round" coverage is one cloud merged from an upright and
//! an upside-down scan of the same warped part, the second moved into the first's scanner
//! frame: `p₁ = (scan_to_cad₁)⁻¹ · scan_to_cad₂ · p₂`, so the true registration of the merged
//! cloud is `scan_to_cad₁`. Profile spacings of 0.4–1 mm (2–3·10⁵ points per cloud) keep
//! the file's runtime to a few minutes.

mod common;

use common::{corner_error_square, quarter_turn};

use warpfit::fit::fitting::{fit, Face, Fit, FitOptions, View};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Isometry3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

/// Noise, outliers and profile spacing of a simulated scan.
#[derive(Clone, Copy)]
struct Quality {
    /// σ along the laser ray, mm.
    noise_sigma: f64,
    outlier_fraction: f64,
    /// Profile spacing, mm: chosen per part for about 2–3·10⁵ points per cloud.
    spacing: f64,
}

/// The truth: `effects` (name, parameters in EFFECTS.md order) on the part's bounding box.
fn truth_recipe(cad: &TriMesh, effects: &[(&str, Vec<f64>)]) -> Recipe {
    let bbox = cad.bounding_box();
    Recipe::new(
        effects
            .iter()
            .map(|(name, p)| EffectInstance::new(effect_by_name(name).unwrap(), bbox, p.clone()))
            .collect::<Result<Vec<_>, _>>()
            .unwrap(),
    )
}

fn pose(turn_deg: f64, tilt_deg: [f64; 2], offset: [f64; 3], upside_down: bool) -> TablePose {
    TablePose {
        turn_deg,
        tilt_deg,
        offset: Vector3::new(offset[0], offset[1], offset[2]),
        upside_down,
    }
}

/// One simulated view: its points (scanner frame) and true `scan_to_cad`.
fn scan(
    cad: &TriMesh,
    recipe: &Recipe,
    table: &TablePose,
    q: Quality,
    seed: u64,
) -> (Vec<Point3>, Isometry3) {
    let opts = ScanOptions {
        noise_sigma: q.noise_sigma,
        outlier_fraction: q.outlier_fraction,
        seed,
        spacing: q.spacing,
        max_edge: 1.0,
        pose: Some(table.clone()),
        ..ScanOptions::default()
    };
    let s = simulate_scan(cad, recipe, &opts).unwrap();
    (s.points, s.scan_to_cad)
}

/// An all-round cloud: an upright scan in `table`'s pose merged with an upside-down scan
/// (seed + 1) moved into the same scanner frame. Returns the points and their true
/// `scan_to_cad`.
fn all_round(
    cad: &TriMesh,
    recipe: &Recipe,
    table: &TablePose,
    q: Quality,
    seed: u64,
) -> (Vec<Point3>, Isometry3) {
    let up = TablePose {
        upside_down: false,
        ..table.clone()
    };
    let down = TablePose {
        upside_down: true,
        ..table.clone()
    };
    let (mut points, to_cad) = scan(cad, recipe, &up, q, seed);
    let (second, second_to_cad) = scan(cad, recipe, &down, q, seed + 1);
    let into_first = to_cad.inverse() * second_to_cad;
    points.extend(second.iter().map(|p| into_first * p));
    (points, to_cad)
}

/// Fits `names` to the views (no initial pose: the fit must find them).
fn run_fit(cad: &TriMesh, views: &[(Vec<Point3>, Isometry3)], names: &[&str]) -> Fit {
    run_fit_resting(cad, views, names, &[])
}

/// [`run_fit`] told which face of the CAD each view lay on (`--rest`).
fn run_fit_resting(
    cad: &TriMesh,
    views: &[(Vec<Point3>, Isometry3)],
    names: &[&str],
    rest: &[Face],
) -> Fit {
    let views: Vec<View> = views
        .iter()
        .enumerate()
        .map(|(i, (points, _))| View {
            name: format!("view{i}"),
            points: points.clone(),
            weights: None,
            initial: None,
        })
        .collect();
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    let opts = FitOptions {
        rest: rest.iter().map(|f| Some(*f)).collect(),
        ..FitOptions::default()
    };
    fit(cad, &views, &names, &opts, &NoProgress).unwrap()
}

/// Corner errors of every view (allowing the box's 180° turn) and whether the first view's
/// fitted pose is the turned one; a report line per view.
fn registration_report(
    bbox: &Cuboid,
    fit: &Fit,
    views: &[(Vec<Point3>, Isometry3)],
) -> (bool, bool, String) {
    let mut ok = true;
    let mut first_turned = false;
    let mut report = String::new();
    for (i, (vf, (points, truth))) in fit.views.iter().zip(views).enumerate() {
        let (e, turned) = common::corner_error(bbox, &vf.scan_to_cad, truth);
        report.push_str(&format!(
            "view {i}: {} points, corner error {e:.4} mm{}{}\n",
            points.len(),
            if turned { " (turned 180°)" } else { "" },
            if e <= 0.02 { "" } else { "   <-- FAIL" }
        ));
        ok &= e <= 0.02;
        if i == 0 {
            first_turned = turned;
        }
    }
    (ok, first_turned, report)
}

/// Checks parameters (`unobservable` must be null) and registrations; panics with the
/// whole report (and `seed`) on any failure.
fn check(
    case: &str,
    seed: u64,
    cad: &TriMesh,
    fit: &Fit,
    truth: &Recipe,
    views: &[(Vec<Point3>, Isometry3)],
    unobservable: &[&str],
) {
    let bbox = cad.bounding_box();
    let (reg_ok, turned, reg) = registration_report(&bbox, fit, views);
    let unobservable: Vec<String> = unobservable.iter().map(|s| s.to_string()).collect();
    let params = common::check_params(fit, truth, &unobservable, &[], turned);
    let reasons = null_reasons(fit);
    match params {
        Ok(r) if reg_ok => eprintln!("{case} (seed {seed}):\n{r}{reg}{reasons}"),
        Ok(r) | Err(r) => panic!("{case} (seed {seed}):\n{r}{reg}{reasons}"),
    }
}

/// Every null parameter's reason, a line each.
fn null_reasons(fit: &Fit) -> String {
    fit.effects
        .iter()
        .flat_map(|fe| fe.null_reason.iter().flatten())
        .map(|r| format!("null: {r}\n"))
        .collect()
}

/// The null reason of `effect.param` in a fit.
fn null_reason<'a>(fit: &'a Fit, effect: &str, param: &str) -> Option<&'a str> {
    let fe = fit
        .effects
        .iter()
        .find(|e| e.instance.effect().name() == effect)?;
    let m = fe
        .instance
        .effect()
        .params()
        .iter()
        .position(|s| s.name == param)?;
    fe.null_reason[m].as_deref()
}

/// (a) A tensile bar curled and shrunk, two views: upright (turned 137°, tilted, shifted)
/// and upside down (turned −60°), σ = 0.025 mm, `outlier_fraction` outliers.
///
/// `sz` is expected `null`: each view has its own pose, and a shift along Z of one view
/// cannot be told from the shrinkage in Z (the top face is seen only in the first view, the
/// down skin only in the second; the side faces move in their own planes). So every
/// parameter but `sz` is compared, and the corner error carries the ambiguity of the
/// registrations along Z, `|sz − sz_assumed| · H / 2`.
fn bar_two_views(outlier_fraction: f64) {
    const SEED: u64 = 31;
    let cad = reference_part("tensile-bar").unwrap();
    let truth = truth_recipe(
        &cad,
        &[
            ("curling", vec![21.3, 0.352, 0.183]),
            ("shrinkage", vec![0.0041, 0.0029, 0.0061]),
        ],
    );
    let q = Quality {
        noise_sigma: 0.025,
        outlier_fraction,
        spacing: 0.6,
    };
    let views = [
        scan(
            &cad,
            &truth,
            &pose(137.0, [1.5, -0.6], [-120.0, 35.0, 4.0], false),
            q,
            SEED,
        ),
        scan(
            &cad,
            &truth,
            &pose(-60.0, [-0.8, 0.5], [60.0, -90.0, 1.0], true),
            q,
            SEED + 1,
        ),
    ];
    let f = run_fit(&cad, &views, &["curling", "shrinkage"]);
    check(
        &format!("bar, curling + shrinkage, two views, {outlier_fraction} outliers"),
        SEED,
        &cad,
        &f,
        &truth,
        &views,
        &["shrinkage.sz"],
    );
}

#[test]
fn bar_curling_and_shrinkage_two_views_two_percent_outliers() {
    bar_two_views(0.02);
}

/// (a) with 1 % outliers, which the coarse registration's footprint survives.
#[test]
fn bar_curling_and_shrinkage_two_views_one_percent_outliers() {
    bar_two_views(0.01);
}

/// (b) A bar curled, top only (the down skin lies on the table): `h1` is null with a reason
/// that names the down skin; `d` and `h2` are fitted.
#[test]
fn bar_curling_top_only_reports_h1_null() {
    const SEED: u64 = 57;
    let cad = reference_part("tensile-bar").unwrap();
    let truth = truth_recipe(&cad, &[("curling", vec![30.8, 0.281, 0.312])]);
    let q = Quality {
        noise_sigma: 0.02,
        outlier_fraction: 0.01,
        spacing: 0.6,
    };
    let views = [scan(
        &cad,
        &truth,
        &pose(-33.0, [0.7, 1.8], [25.0, 140.0, 2.0], false),
        q,
        SEED,
    )];
    let f = run_fit(&cad, &views, &["curling"]);
    check(
        "bar, curling, top only",
        SEED,
        &cad,
        &f,
        &truth,
        &views,
        &["curling.h1"],
    );
    let reason = null_reason(&f, "curling", "h1").unwrap_or_default();
    assert!(
        reason.contains("down skin"),
        "seed {SEED}: the reason for h1 should name the down skin: {reason}"
    );
}

/// (c) A trapezoid box turned 200°, one all-round cloud (upright and upside-down scans
/// merged).
#[test]
fn box_trapezoid_all_round_turned_200() {
    const SEED: u64 = 83;
    let cad = reference_part("trapezoid-box").unwrap();
    let truth = truth_recipe(&cad, &[("trapezoid", vec![0.27, 7.4])]);
    let q = Quality {
        noise_sigma: 0.02,
        outlier_fraction: 0.01,
        spacing: 1.0,
    };
    let views = [all_round(
        &cad,
        &truth,
        &pose(200.0, [-1.1, 0.9], [-40.0, -75.0, 3.0], false),
        q,
        SEED,
    )];
    let f = run_fit(&cad, &views, &["trapezoid"]);
    check(
        "trapezoid box, trapezoid, all round",
        SEED,
        &cad,
        &f,
        &truth,
        &views,
        &[],
    );
}

/// (d) A frame with blocked shrinkage (other h, d1, d2, λ than the sample), all round.
#[test]
fn frame_blocked_shrinkage_all_round() {
    const SEED: u64 = 101;
    let cad = reference_part("frame").unwrap();
    let truth = truth_recipe(&cad, &[("blocked_shrinkage", vec![0.21, 9.2, 12.4, 0.62])]);
    let q = Quality {
        noise_sigma: 0.025,
        outlier_fraction: 0.015,
        spacing: 0.4,
    };
    let views = [all_round(
        &cad,
        &truth,
        &pose(75.0, [0.6, -1.4], [110.0, 20.0, 1.5], false),
        q,
        SEED,
    )];
    let f = run_fit(&cad, &views, &["blocked_shrinkage"]);
    check(
        "frame, blocked shrinkage, all round",
        SEED,
        &cad,
        &f,
        &truth,
        &views,
        &[],
    );
}

/// The pincushion truth seen in a fitted CAD frame that is the true one turned by `S_k`:
/// the fitted face with outward normal `n` is the true face with normal `S_k n`.
fn pincushion_in_turned_frame(cad: &TriMesh, t: &[f64; 7], k: usize) -> Recipe {
    // faces 1..=4: −X, +X, −Y, +Y as unit normals
    let normals = [
        Vector3::new(-1.0, 0.0, 0.0),
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, -1.0, 0.0),
        Vector3::new(0.0, 1.0, 0.0),
    ];
    let r = quarter_turn(&cad.bounding_box(), k).rotation;
    let mut p = *t;
    for (i, n) in normals.iter().enumerate() {
        let turned = r * n;
        let j = normals
            .iter()
            .position(|m| (m - turned).norm() < 1e-9)
            .unwrap();
        p[1 + i] = t[1 + j];
    }
    truth_recipe(cad, &[("pincushion", p.to_vec())])
}

/// (e) A cube with pincushion (four different side depths), top only: every side depth and
/// the top within tolerance, the down skin's depth `t_zneg` null. A cube may be registered
/// turned by any quarter turn (its footprint is square and every face depth is free), so the
/// truth is compared in the frame the fit chose.
#[test]
fn cube_pincushion_top_only_four_side_depths() {
    const SEED: u64 = 149;
    let cad = reference_part("cube").unwrap();
    // b, t_xneg, t_xpos, t_yneg, t_ypos, t_zneg, t_zpos
    let t = [12.5, 0.31, 0.27, 0.25, 0.33, 0.13, 0.16];
    let truth = truth_recipe(&cad, &[("pincushion", t.to_vec())]);
    let q = Quality {
        noise_sigma: 0.02,
        outlier_fraction: 0.01,
        spacing: 1.0,
    };
    let views = [scan(
        &cad,
        &truth,
        &pose(118.0, [-1.3, -0.4], [-80.0, 60.0, 2.5], false),
        q,
        SEED,
    )];
    // a cube may lie on any face: it lay as printed
    let f = run_fit_resting(&cad, &views, &["pincushion"], &[Face::ZNeg]);
    let bbox = cad.bounding_box();
    let (e, k) = corner_error_square(&bbox, &f.views[0].scan_to_cad, &views[0].1);
    let reg = format!(
        "view 0: {} points, corner error {e:.4} mm (fitted frame = true frame turned {}°){}\n",
        views[0].0.len(),
        90 * k,
        if e <= 0.02 { "" } else { "   <-- FAIL" }
    );
    let seen = pincushion_in_turned_frame(&cad, &t, k);
    let unobservable = vec!["pincushion.t_zneg".to_string()];
    let reasons = null_reasons(&f);
    match common::check_params(&f, &seen, &unobservable, &[], false) {
        Ok(r) if e <= 0.02 => {
            eprintln!("cube, pincushion, top only (seed {SEED}):\n{r}{reg}{reasons}")
        }
        Ok(r) | Err(r) => panic!("cube, pincushion, top only (seed {SEED}):\n{r}{reg}{reasons}"),
    }
    let reason = null_reason(&f, "pincushion", "t_zneg").unwrap_or_default();
    assert!(
        reason.contains("down skin"),
        "seed {SEED}: the reason for t_zneg should name the down skin: {reason}"
    );
}

/// The same scan gives the same fit, bit for bit, on 1, 2 and 3 threads (the sums over
/// points run in fixed chunks reduced in order; candidate poses and starts are compared in
/// their order, whatever finishes first).
#[test]
fn the_fit_does_not_depend_on_the_thread_count() {
    const SEED: u64 = 91;
    let cad = reference_part("tensile-bar").unwrap();
    let truth = truth_recipe(
        &cad,
        &[
            ("curling", vec![24.0, 0.35, 0.21]),
            ("shrinkage", vec![0.004, 0.0035, 0.005]),
        ],
    );
    let q = Quality {
        noise_sigma: 0.02,
        outlier_fraction: 0.01,
        spacing: 0.9,
    };
    let views = [scan(
        &cad,
        &truth,
        &pose(71.0, [0.5, -0.9], [-40.0, 12.0, 1.0], false),
        q,
        SEED,
    )];
    let fits: Vec<Fit> = [1, 2, 3]
        .iter()
        .map(|&threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| run_fit(&cad, &views, &["curling", "shrinkage"]))
        })
        .collect();
    let bits = |f: &Fit| -> Vec<u64> {
        let mut b: Vec<u64> = f
            .effects
            .iter()
            .flat_map(|e| e.instance.params().iter().map(|v| v.to_bits()))
            .collect();
        b.extend(f.effects.iter().flat_map(|e| {
            e.std_error
                .iter()
                .map(|s| s.map_or(u64::MAX, |v| v.to_bits()))
        }));
        let p = f.views[0].scan_to_cad;
        b.extend(p.translation.vector.iter().map(|v| v.to_bits()));
        b.extend(p.rotation.coords.iter().map(|v| v.to_bits()));
        b.push(f.rms.to_bits());
        b.push(f.n_inliers as u64);
        b
    };
    for (f, threads) in fits.iter().zip([1, 2, 3]).skip(1) {
        assert_eq!(
            bits(f),
            bits(&fits[0]),
            "seed {SEED}: the fit on {threads} threads differs from the one on 1"
        );
    }
}

/// A cube whose pincushion sinks the top but not the down skin, scanned upright and upside
/// down. Turned over, the fit would explain the data equally well (the down skin sinking,
/// the top flat: same cost, same physical sign), so the fit stops on the tie unless told
/// which face each view lay on: `--rest -z,+z`, the first as printed, the second upside
/// down. (Before ties were looked at, a −90° turn gave t_zneg 0.144 and t_zpos 0; then the
/// first view was taken to lie as printed.)
#[test]
fn cube_two_views_the_first_lies_as_printed() {
    const SEED: u64 = 537;
    let cad = reference_part("cube").unwrap();
    let t = [14.07, 0.2875, 0.2875, 0.2875, 0.2875, 0.0, 0.1438];
    let truth = truth_recipe(&cad, &[("pincushion", t.to_vec())]);
    let q = Quality {
        noise_sigma: 0.015,
        outlier_fraction: 0.005,
        spacing: 0.7,
    };
    let views = [
        scan(
            &cad,
            &truth,
            &pose(-90.0, [0.6, -1.1], [-120.0, 35.0, 0.0], false),
            q,
            SEED,
        ),
        scan(
            &cad,
            &truth,
            &pose(-53.0, [-0.4, 0.9], [80.0, -140.0, 0.0], true),
            q,
            SEED + 1,
        ),
    ];
    let f = run_fit_resting(&cad, &views, &["pincushion"], &[Face::ZNeg, Face::ZPos]);
    let bbox = cad.bounding_box();
    let mut reg = String::new();
    let mut reg_ok = true;
    let mut turns = Vec::new();
    for (v, (points, to_cad)) in views.iter().enumerate() {
        let (e, k) = corner_error_square(&bbox, &f.views[v].scan_to_cad, to_cad);
        reg_ok &= e <= 0.02;
        turns.push(k);
        reg.push_str(&format!(
            "view {v}: {} points, corner error {e:.4} mm (turned {}°)\n",
            points.len(),
            90 * k
        ));
    }
    let seen = pincushion_in_turned_frame(&cad, &t, turns[0]);
    match common::check_params(&f, &seen, &[], &[], false) {
        Ok(r) if reg_ok => eprintln!("cube, two views (seed {SEED}):\n{r}{reg}"),
        Ok(r) | Err(r) => panic!("cube, two views (seed {SEED}):\n{r}{reg}"),
    }
}
