//! Clutter removal at scale (issue 11, item 8): the fit of a ~10⁷-point scan of the curled
//! tensile bar lying on a table (about 70 % of the points on the table) against the fit of a
//! clean ~10⁶-point scan of the same bar, both in this run, with the share of the big fit
//! spent in segmentation and the peak memory of each fit (`VmHWM` after a reset through
//! `/proc/self/clear_refs`). The cluttered scan is the same sensor at a third of the profile
//! spacing, so the bar itself has about 3·10⁶ points in it.
//!
//! Run: `cargo bench --bench clutter`. Times on a shared machine are noisy; the ratios of
//! the same run are the figures.

use std::time::Instant;

use warpfit::effects::{effect_by_name, EffectInstance};
use warpfit::fitting::{fit, FitOptions, View};
use warpfit::parts::reference_part;
use warpfit::progress::NoProgress;
use warpfit::recipe::Recipe;
use warpfit::scene::{simulate_scene, Rest, SceneOptions, ScenePart};
use warpfit::segment::{segment, BodySize, SegmentOptions};
use warpfit::simulate::{simulate_scan, ScanOptions, TablePose};

const SEED: u64 = 2026;
/// Profile spacing of the clean scan (about 10⁶ points), mm.
const SPACING: f64 = 0.2;

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", b"5");
}

fn main() {
    let cad = reference_part("tensile-bar").expect("reference part");
    let recipe = Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").expect("curling"),
        cad.bounding_box(),
        vec![27.5, 0.42, 0.24],
    )
    .expect("valid parameters")]);
    let scan = |spacing: f64| ScanOptions {
        spacing,
        noise_sigma: 0.015,
        outlier_fraction: 0.005,
        seed: SEED,
        ..ScanOptions::default()
    };
    let t = Instant::now();
    let clean = simulate_scan(
        &cad,
        &recipe,
        &ScanOptions {
            pose: Some(TablePose {
                turn_deg: 30.0,
                ..TablePose::default()
            }),
            ..scan(SPACING)
        },
    )
    .expect("clean scan");
    let scene = simulate_scene(
        &[ScenePart {
            cad: cad.clone(),
            recipe: recipe.clone(),
            rotation: Rest::Flat.rotation(),
            turn_deg: 30.0,
        }],
        &SceneOptions {
            scan: scan(SPACING / 3.0),
            table_margin_mm: Some(9.0),
            ..SceneOptions::default()
        },
    )
    .expect("cluttered scan");
    let table = scene
        .label
        .iter()
        .filter(|l| **l == warpfit::scene::SceneLabel::Table)
        .count();
    println!(
        "simulated in {:.0} s: clean {} points; cluttered {} points, {:.1} % on the table",
        t.elapsed().as_secs_f64(),
        clean.points.len(),
        scene.points.len(),
        100.0 * table as f64 / scene.points.len() as f64
    );
    let opts = FitOptions::default();
    let names = vec!["curling".to_string()];
    let run = |name: &str, points: Vec<warpfit::geometry::Point3>| {
        let views = vec![View {
            name: name.into(),
            points,
            initial: None,
        }];
        reset_peak_rss();
        let t = Instant::now();
        let f = fit(&cad, &views, &names, &opts, &NoProgress).expect("fit");
        let secs = t.elapsed().as_secs_f64();
        let peak = peak_rss_mb();
        let d = f.effects[0].instance.params()[0];
        println!(
            "{name}: fit {secs:.1} s, peak {peak:.0} MB, {} points fitted, d = {d:.3} mm",
            f.n_points
        );
        (secs, peak)
    };
    let (t_clean, _) = run("clean", clean.points);
    let seg_t = {
        let t = Instant::now();
        let s = segment(
            &scene.points,
            &[BodySize::of_mesh(&cad)],
            &SegmentOptions::default(),
        )
        .expect("segmentation");
        std::hint::black_box(s);
        t.elapsed().as_secs_f64()
    };
    let (t_big, peak_big) = run("cluttered", scene.points);
    println!(
        "ratio cluttered/clean fit time {:.2} (target ≤ 10); segmentation {:.1} s = {:.0} % of the cluttered fit; peak {:.0} MB (target < 2500)",
        t_big / t_clean,
        seg_t,
        100.0 * seg_t / t_big,
        peak_big
    );
}
