//! Effects on regions of one part (issue 12 item 1): a bar with a tower on it, curling on
//! the bar and the trapezoid only on the tower, planted in the simulator and scanned in two
//! views (upright and upside down, each in its own table pose). The fit from the regions
//! file must give every region's parameters within the tolerances of issue 3
//! (`common::check_params`) and each view's registration within 0.02 mm at the corners.

mod common;

use common::{ok, warpfit};

use warpfit::fit::fitting::{fit_effects, EffectSpec, FitOptions, View};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance, Frame};
use warpfit::model::recipe::Recipe;
use warpfit::model::regions::Regions;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

const REGIONS: &str = r#"{ "regions": [
    { "name": "bar",   "min": [0, 0, 0],  "max": [95, 20, 8],  "effects": ["curling"] },
    { "name": "tower", "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"] }
] }"#;

/// The bar 95 × 20 × 8 mm with a tower 25 × 20 × 22 mm on it at x = 25…50: the profile in
/// the XZ plane extruded along Y, a closed mesh with outward normals.
fn bar_with_tower() -> TriMesh {
    let profile = [
        [0.0, 0.0],
        [95.0, 0.0],
        [95.0, 8.0],
        [50.0, 8.0],
        [50.0, 30.0],
        [25.0, 30.0],
        [25.0, 8.0],
        [0.0, 8.0],
    ];
    let n = profile.len() as u32;
    let mut v = Vec::new();
    for y in [0.0, 20.0] {
        v.extend(profile.iter().map(|[x, z]| Point3::new(*x, y, *z)));
    }
    // the −Y face, counter-clockwise in (x, z); the +Y face reversed
    let face = [
        [0, 1, 2],
        [0, 2, 3],
        [0, 3, 6],
        [0, 6, 7],
        [6, 3, 4],
        [6, 4, 5],
    ];
    let mut t = Vec::new();
    for [a, b, c] in face {
        t.push([a, b, c]);
        t.push([n + a, n + c, n + b]);
    }
    for i in 0..n {
        let j = (i + 1) % n;
        t.push([i, n + i, n + j]);
        t.push([i, n + j, j]);
    }
    TriMesh::new(v, t).unwrap()
}

/// The fit's specifications of a regions file's text, placed on `cad` as `warpfit fit
/// --regions` places them (main's regions file and resolver).
fn specs_of(text: &str, cad: &TriMesh) -> Vec<EffectSpec> {
    let regions = Regions::parse(std::path::Path::new("regions.json"), text).unwrap();
    warpfit::fit::fitting::spec::on_regions(&regions.resolve(cad).unwrap())
}

fn scan(cad: &TriMesh, truth: &Recipe, pose: TablePose, seed: u64) -> View {
    let opts = ScanOptions {
        noise_sigma: 0.025,
        outlier_fraction: 0.01,
        seed,
        spacing: 0.6,
        max_edge: 1.0,
        pose: Some(pose),
        ..ScanOptions::default()
    };
    // the truth as `warpfit simulate` plants it: faded where regions meet
    let s = simulate_scan(
        cad,
        &warpfit::model::regions::blend_recipe(cad, truth),
        &opts,
    )
    .unwrap();
    View {
        name: format!("view seed {seed}"),
        points: s.points,
        weights: None,
        initial: Some(s.scan_to_cad),
    }
}

/// The planted truth on the regions of [`REGIONS`]: curling (d, h1, h2) on the bar and
/// trapezoid (b, h) on the tower, the numbers of issue 12.
fn truth_on(specs: &[EffectSpec]) -> Recipe {
    planted(specs, &[vec![27.5, 0.42, 0.245], vec![0.12, 6.0]])
}

/// The recipe of `params` on the specifications' cuboids, frames and margins.
fn planted(specs: &[EffectSpec], params: &[Vec<f64>]) -> Recipe {
    assert_eq!(specs.len(), params.len());
    Recipe::new(
        specs
            .iter()
            .zip(params)
            .map(|(s, p)| {
                let e = effect_by_name(&s.effect).unwrap();
                EffectInstance::with_frame(e, s.cuboid, s.frame, s.margin, p.clone())
            })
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

/// The mesh is closed and has the volume of its two boxes (the oracle of the test part).
#[test]
fn the_bar_with_tower_is_a_closed_mesh() {
    let m = bar_with_tower();
    assert!(m.is_closed());
    assert!((m.signed_volume() - (95.0 * 20.0 * 8.0 + 25.0 * 20.0 * 22.0)).abs() < 1e-6);
}

#[test]
fn bar_with_tower_curling_on_the_bar_trapezoid_on_the_tower_two_views() {
    const SEED: u64 = 71;
    let cad = bar_with_tower();
    let specs = specs_of(REGIONS, &cad);
    let truth = truth_on(&specs);
    let truths = [
        pose(131.0, [1.2, -0.5], [-110.0, 30.0, 3.0], false),
        pose(-55.0, [-0.7, 0.4], [50.0, -80.0, 1.0], true),
    ];
    let mut views: Vec<View> = truths
        .iter()
        .enumerate()
        .map(|(i, p)| scan(&cad, &truth, p.clone(), SEED + i as u64))
        .collect();
    // the true registrations, kept for the check; the fit must find its own
    let true_poses: Vec<_> = views
        .iter_mut()
        .map(|v| v.initial.take().unwrap())
        .collect();
    let fit = fit_effects(&cad, &views, &specs, &FitOptions::default(), &NoProgress).unwrap();

    let names: Vec<_> = fit
        .effects
        .iter()
        .map(|e| e.region_name.as_deref())
        .collect();
    assert_eq!(names, [Some("bar"), Some("tower")]);
    assert_eq!(fit.effects[1].instance.frame(), Frame::Cad);
    assert_eq!(
        fit.effects[1].instance.region(),
        &Cuboid::new([25.0, 0.0, 8.0], [50.0, 20.0, 30.0]).unwrap()
    );
    let file = warpfit::fit::report::fit_file(&fit, "bar-with-tower.stl", Default::default());
    assert_eq!(file.effects[0].name.as_deref(), Some("bar"));
    assert_eq!(file.effects[1].name.as_deref(), Some("tower"));

    let bbox = cad.bounding_box();
    let mut report = String::new();
    let mut reg_ok = true;
    for (i, (vf, t)) in fit.views.iter().zip(&true_poses).enumerate() {
        // the part is not symmetric under the 180° turn: the straight pose must be the one
        let (e, turned) = common::corner_error(&bbox, &vf.scan_to_cad, t);
        report.push_str(&format!(
            "view {i}: corner error {e:.4} mm, turned {turned}\n"
        ));
        reg_ok &= e <= 0.02 && !turned;
    }
    match common::check_params(&fit, &truth, &[], &[], false) {
        Ok(r) if reg_ok => eprintln!("{r}{report}"),
        Ok(r) | Err(r) => panic!("{r}{report}"),
    }
}

/// Observability per region: scanned from above only, the bar's down skin is unseen, so the
/// bar's `curling.h1` is null with a reason that names it; the tower's trapezoid, whose end
/// faces were scanned, is still fitted within tolerance.
#[test]
fn an_unseen_down_skin_nulls_the_bars_h1_only() {
    const SEED: u64 = 83;
    let cad = bar_with_tower();
    let specs = specs_of(REGIONS, &cad);
    let truth = truth_on(&specs);
    let mut view = scan(
        &cad,
        &truth,
        pose(40.0, [0.8, 0.3], [20.0, 10.0, 2.0], false),
        SEED,
    );
    view.initial = None;
    let fit = fit_effects(&cad, &[view], &specs, &FitOptions::default(), &NoProgress).unwrap();
    let unobservable = vec!["curling.h1".to_string()];
    let report = common::check_params(&fit, &truth, &unobservable, &[], false)
        .unwrap_or_else(|r| panic!("{r}"));
    let reason = fit.effects[0].null_reason[1].as_deref().unwrap();
    assert!(reason.contains("down skin"), "{reason}\n{report}");
    assert!(
        fit.effects[1].null_reason.iter().all(|r| r.is_none()),
        "{report}"
    );
}

/// The bar with the tower and a second trapezoid on the tower in the turned frame of
/// EFFECTS.md §2 (its end faces are the tower's ±Y faces), with curling on the bar.
const TURNED: &str = r#"{ "regions": [
    { "name": "bar",     "min": [0, 0, 0],  "max": [95, 20, 8],  "effects": ["curling"] },
    { "name": "tower",   "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"] },
    { "name": "tower_y", "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"],
      "frame": "turned" }
] }"#;

/// Every fitted parameter within the tolerances of issue 3 of its truth, except those listed
/// in `nulls` (effect index, parameter), which must be null with a reason.
fn check_by_region(
    fit: &warpfit::fit::fitting::Fit,
    truth: &Recipe,
    nulls: &[(usize, &str)],
) -> Result<String, String> {
    let mut report = String::new();
    let mut failed = false;
    for (k, (fe, te)) in fit.effects.iter().zip(&truth.items).enumerate() {
        let region = fe.region_name.as_deref().unwrap_or("-");
        for (m, spec) in fe.instance.effect().params().iter().enumerate() {
            let (v, t) = (fe.instance.params()[m], te.instance.params()[m]);
            let null = fe.null_reason[m].is_some();
            let ok = if nulls.contains(&(k, spec.name)) {
                null
            } else {
                let tol = common::tolerance(fe.instance.effect().name(), spec.name, spec.kind);
                !null && (v - t).abs() <= tol
            };
            failed |= !ok;
            report.push_str(&format!(
                "{region}: {}.{} truth {t:.5} fitted {} {}{}\n",
                fe.instance.effect().name(),
                spec.name,
                if null {
                    "null".into()
                } else {
                    format!("{v:.5}")
                },
                fe.null_reason[m].as_deref().unwrap_or(""),
                if ok { "" } else { "   <-- FAIL" }
            ));
        }
    }
    if failed {
        Err(report)
    } else {
        Ok(report)
    }
}

/// The two table views of the bar with the tower (upright, upside down), registrations to
/// be found by the fit.
fn two_views(
    cad: &TriMesh,
    truth: &Recipe,
    seed: u64,
) -> (Vec<View>, Vec<warpfit::geometry::Isometry3>) {
    let mut views: Vec<View> = [
        pose(131.0, [1.2, -0.5], [-110.0, 30.0, 3.0], false),
        pose(-55.0, [-0.7, 0.4], [50.0, -80.0, 1.0], true),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, p)| scan(cad, truth, p, seed + i as u64))
    .collect();
    let poses = views
        .iter_mut()
        .map(|v| v.initial.take().unwrap())
        .collect();
    (views, poses)
}

/// A region in the turned frame: with both views whole, the turned trapezoid on the tower
/// (its end faces the tower's ±Y faces) is fitted beside the CAD-frame one and the bar's
/// curling; with the tower's ±Y faces cropped out of both views, its `b` and `h` are null
/// with reasons that name those faces of its region, while the other regions stay fitted.
#[test]
fn a_turned_region_is_fitted_where_seen_and_null_where_its_faces_are_not() {
    const SEED: u64 = 101;
    let cad = bar_with_tower();
    let specs = specs_of(TURNED, &cad);
    assert_eq!(specs[2].frame, Frame::TurnedZ90);
    let truth = planted(
        &specs,
        &[vec![27.5, 0.42, 0.245], vec![0.12, 6.0], vec![0.09, 5.0]],
    );
    let (views, poses) = two_views(&cad, &truth, SEED);
    let fit = fit_effects(&cad, &views, &specs, &FitOptions::default(), &NoProgress).unwrap();
    let report = check_by_region(&fit, &truth, &[]).unwrap_or_else(|r| panic!("whole views:\n{r}"));
    eprintln!("whole views:\n{report}");
    for (vf, t) in fit.views.iter().zip(&poses) {
        let (e, turned) = common::corner_error(&cad.bounding_box(), &vf.scan_to_cad, t);
        assert!(
            e <= 0.02 && !turned,
            "corner error {e} turned {turned}\n{report}"
        );
    }

    // a crop: no point of the tower's ±Y faces, nor of the bar's in the margin (2 mm) of
    // the tower's region, where its effects still act
    let cropped: Vec<View> = views
        .iter()
        .zip(&poses)
        .map(|(v, t)| View {
            points: v
                .points
                .iter()
                .filter(|p| {
                    let q = t * *p;
                    !((q.y < 1.0 || q.y > 19.0) && q.z > 5.5 && q.x > 22.0 && q.x < 53.0)
                })
                .copied()
                .collect(),
            ..v.clone()
        })
        .collect();
    let fit = fit_effects(&cad, &cropped, &specs, &FitOptions::default(), &NoProgress).unwrap();
    let report = check_by_region(&fit, &truth, &[(2, "b"), (2, "h")])
        .unwrap_or_else(|r| panic!("cropped views:\n{r}"));
    eprintln!("cropped views:\n{report}");
    for reason in fit.effects[2].null_reason.iter().flatten() {
        // the region's down skin lies on the bar, inside the part: not asked for
        assert!(
            reason.contains("did not see the −Y side face, +Y side face;"),
            "{reason}\n{report}"
        );
    }
}

/// The command-line round trip of a regions file: `warpfit part` and `warpfit regions --cad`
/// propose it, the user edits it (drops the body's shrinkage and the block's pincushion),
/// `fit --regions` reads it as written and names each effect after its region in the fit
/// file, with the planted parameters, and `compensate` takes that fit as a composite recipe
/// (per-region prediction, closed output). A bad regions file, or `--regions` with
/// `--effects`, is a one-line error naming the file (or the clash) and nothing is written.
#[test]
fn cli_regions_fit_compensate_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n).display().to_string();
    ok(&["part", "bar-with-tower", "-o", &d("part.stl")]);
    ok(&[
        "regions",
        "--cad",
        &d("part.stl"),
        "-o",
        &d("proposed.json"),
        "--no-plot",
    ]);
    // the user's edit: curling on the bar, the trapezoid alone on the block
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("proposed.json")).unwrap()).unwrap();
    let list = r["regions"].as_array_mut().unwrap();
    list.retain(|x| x["name"] != "part");
    let names: Vec<_> = list
        .iter()
        .map(|x| x["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names, ["bar1", "block1"], "{r}");
    list[1]["effects"] = serde_json::json!(["trapezoid"]);
    std::fs::write(d("regions.json"), serde_json::to_string_pretty(&r).unwrap()).unwrap();

    let cad = warpfit::io::read_mesh(std::path::Path::new(&d("part.stl")))
        .unwrap()
        .mesh;
    let regions = Regions::load(std::path::Path::new(&d("regions.json"))).unwrap();
    let specs = warpfit::fit::fitting::spec::on_regions(&regions.resolve(&cad).unwrap());
    let truth = truth_on(&specs);
    let mut scans = Vec::new();
    for (i, p) in [
        pose(131.0, [1.2, -0.5], [-110.0, 30.0, 3.0], false),
        pose(-55.0, [-0.7, 0.4], [50.0, -80.0, 1.0], true),
    ]
    .into_iter()
    .enumerate()
    {
        let v = scan(&cad, &truth, p, 91 + i as u64);
        let path = d(&format!("view{i}.ply"));
        warpfit::io::write_ply(std::path::Path::new(&path), &v.points, true).unwrap();
        scans.push(path);
    }
    let (stl, fit) = (d("part.stl"), d("fit.json"));
    let base = [
        "fit",
        "--cad",
        &stl,
        "--scan",
        &scans[0],
        "--scan",
        &scans[1],
        "-o",
        &fit,
        "--no-plots",
        "-q",
    ];

    std::fs::write(
        d("bad-regions.json"),
        r#"{"regions": [{"name": "bar", "effects": ["curl"]}]}"#,
    )
    .unwrap();
    let res = warpfit(&[&base[..], &["--regions", &d("bad-regions.json")]].concat());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        !res.status.success()
            && err.contains("bad-regions.json")
            && err.contains("'bar'")
            && err.contains("curl")
            && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!std::path::Path::new(&fit).exists());
    let res = warpfit(
        &[
            &base[..],
            &["--regions", &d("regions.json"), "--effects", "curling"],
        ]
        .concat(),
    );
    assert!(!res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains("--effects"));

    ok(&[&base[..], &["--regions", &d("regions.json")]].concat());
    let file = warpfit::model::fitfile::FitFile::read(std::path::Path::new(&fit)).unwrap();
    let names: Vec<_> = file
        .effects
        .iter()
        .map(|e| (e.name.as_deref(), e.body))
        .collect();
    assert_eq!(names, [(Some("bar1"), Some(0)), (Some("block1"), Some(0))]);
    for (rec, t) in file.effects.iter().zip(&truth.items) {
        assert_eq!(&rec.region, t.instance.region());
        for (spec, tv) in t.instance.effect().params().iter().zip(t.instance.params()) {
            let v = rec.params[spec.name].unwrap();
            let tol = common::tolerance(&rec.effect, spec.name, spec.kind);
            assert!(
                (v - tv).abs() <= tol,
                "{}.{}: {v} vs {tv}",
                rec.effect,
                spec.name
            );
        }
    }

    let out = ok(&[
        "compensate",
        "--cad",
        &stl,
        "--fit",
        &fit,
        "-o",
        &d("out.stl"),
    ]);
    assert!(
        out.contains("region bar1 (curling)") && out.contains("region block1 (trapezoid)"),
        "{out}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("out.report.json")).unwrap()).unwrap();
    assert_eq!(report["closed"]["output"], true, "{report}");
    let per = report["predicted"]["regions"].as_array().unwrap();
    assert_eq!(per.len(), 2, "{report}");
    let mesh = warpfit::io::read_mesh(std::path::Path::new(&d("out.stl")))
        .unwrap()
        .mesh;
    assert!(mesh.is_closed());
}
