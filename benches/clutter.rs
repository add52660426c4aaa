//! Clutter removal at scale (issue 11, item 8): the fit of a ~10⁷-point scan of the curled
//! tensile bar lying on a table with a clamp block and another part (the frame) beside it
//! (about 70 % of the points on the table) against the fit of a clean ~10⁶-point scan of the
//! same bar, both in this run, with the share of the big fit spent in segmentation and the
//! peak memory of each fit (`VmHWM` after a reset through `/proc/self/clear_refs`; the
//! scene's own points, held while it is fitted, count). The cluttered scan is the same
//! sensor at the profile spacing that makes it about 10⁷ points (found from a coarse scan
//! of the scene: the point count goes as 1 / spacing).
//!
//! Targets (printed as PASS / FAIL): the cluttered fit takes at most 10× the clean fit's
//! time, and peaks under 2500 MB. Run: `cargo bench --bench clutter`. Times on a shared
//! machine are noisy; the ratios of the same run are the figures.

use std::time::Instant;

use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scene::{simulate_scene, Rest, SceneOptions, ScenePart};
use warpfit::scan::segment::{segment, BodySize, SegmentOptions};
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

const SEED: u64 = 2026;
/// Profile spacing of the clean scan (about 10⁶ points), mm.
const SPACING: f64 = 0.2;
/// Points of the cluttered scan.
const TARGET_POINTS: f64 = 1.0e7;

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The machine's 1-minute load average (other jobs share the cores), for the report.
fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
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
    .expect("clean scan")
    .points;
    let scene_at = |spacing: f64| {
        simulate_scene(
            &[ScenePart {
                cad: cad.clone(),
                recipe: recipe.clone(),
                rotation: Rest::Flat.rotation(),
                turn_deg: 30.0,
            }],
            &SceneOptions {
                scan: scan(spacing),
                table_margin_mm: Some(9.0),
                clamp_mm: Some([30.0, 30.0, 20.0]),
                others: vec![reference_part("frame").expect("reference part")],
                ..SceneOptions::default()
            },
        )
        .expect("cluttered scan")
    };
    let coarse = scene_at(1.0).points.len();
    let spacing = coarse as f64 / TARGET_POINTS;
    // only the points and labels are needed: the rays and range-image indices go at once
    let warpfit::scan::scene::SceneScan {
        points: scene_points,
        label,
        ..
    } = scene_at(spacing);
    let table = label
        .iter()
        .filter(|l| **l == warpfit::scan::scene::SceneLabel::Table)
        .count();
    drop(label);
    println!(
        "simulated in {:.0} s: clean {} points; cluttered {} points (spacing {spacing:.4} mm), {:.1} % on the table",
        t.elapsed().as_secs_f64(),
        clean.len(),
        scene_points.len(),
        100.0 * table as f64 / scene_points.len() as f64
    );
    let opts = FitOptions::default();
    let names = vec!["curling".to_string()];
    let run = |name: &str, points: Vec<warpfit::geometry::Point3>| {
        let views = vec![View {
            name: name.into(),
            points,
            weights: None,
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
    println!("load before the fits {}", load());
    let (t_clean, _) = run("clean", clean);
    let seg_t = {
        let t = Instant::now();
        let s = segment(
            &scene_points,
            &[BodySize::of_mesh(&cad)],
            &SegmentOptions::default(),
        )
        .expect("segmentation");
        std::hint::black_box(s);
        t.elapsed().as_secs_f64()
    };
    let (t_big, peak_big) = run("cluttered", scene_points);
    println!("load after the fits {}", load());
    let ratio = t_big / t_clean;
    let verdict = |ok: bool| if ok { "PASS" } else { "FAIL" };
    println!(
        "segmentation {:.1} s = {:.0} % of the cluttered fit",
        seg_t,
        100.0 * seg_t / t_big
    );
    println!(
        "{}: cluttered/clean fit time {ratio:.2} (target ≤ 10)",
        verdict(ratio <= 10.0)
    );
    println!(
        "{}: cluttered fit peak {peak_big:.0} MB (target < 2500)",
        verdict(peak_big < 2500.0)
    );
}
