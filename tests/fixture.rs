//! Issue 21 item 1, "a part touching a fixture is refused": the frame (60×24×10 mm, walls 2
//! mm) lying on its side with a 30×30×20 mm block against one of its side faces at 0, 0.5 or
//! 2 mm (the slot between them hidden from the scanner), with and without the table; against
//! a second copy of itself; held between two blocks. Part and block are one cluster larger
//! than the part; the fit must find the part inside it (`fit::fitting::touching`), recover the
//! planted blocked shrinkage, and say in the fit file's `input.left_out` that the block's
//! points were left out. Scenes from `warpfit::scan::scene` (planted warp, poses and a
//! label per point), small scans (0.8 mm profile spacing) so that the file runs in about a
//! minute.

mod common;

use std::time::Instant;

use indexmap::IndexMap;
use warpfit::fit::fitting::touching::segment_view;
use warpfit::fit::fitting::{fit, Fit, FitOptions, View};
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::mesh::TriMesh;
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scene::{
    simulate_scene, Against, Rest, SceneLabel, SceneOptions, ScenePart, SceneScan, Side, Toucher,
};
use warpfit::scan::segment::{PointClass, SegmentOptions};
use warpfit::scan::simulate::{ScanOptions, SensorModel};

/// The planted blocked shrinkage: h, d1, d2, λ.
const TRUTH: [f64; 4] = [0.26, 8.2, 13.5, 0.45];
const BLOCK: [f64; 3] = [30.0, 30.0, 20.0];

fn frame() -> TriMesh {
    reference_part("frame").unwrap()
}

fn recipe(cad: &TriMesh) -> Recipe {
    Recipe::new(vec![EffectInstance::new(
        effect_by_name("blocked_shrinkage").unwrap(),
        cad.bounding_box(),
        TRUTH.to_vec(),
    )
    .unwrap()])
}

fn scene(against: &[Against], table: bool, seed: u64) -> SceneScan {
    scene_rest(against, table, seed, Rest::Side)
}

fn scene_rest(against: &[Against], table: bool, seed: u64, rest: Rest) -> SceneScan {
    let cad = frame();
    let opts = SceneOptions {
        scan: ScanOptions {
            spacing: 0.8,
            max_edge: 1.0,
            noise_sigma: 0.015,
            outlier_fraction: 0.003,
            seed,
            sensor: SensorModel {
                points: 160,
                ..SensorModel::default()
            },
            ..ScanOptions::default()
        },
        table_margin_mm: table.then_some(30.0),
        against: against.to_vec(),
        ..SceneOptions::default()
    };
    let part = ScenePart {
        recipe: recipe(&cad),
        cad,
        rotation: rest.rotation(),
        turn_deg: 0.0,
    };
    simulate_scene(&[part], &opts).unwrap()
}

fn block(side: Side, gap_mm: f64) -> Against {
    Against {
        object: Toucher::Block(BLOCK),
        side,
        gap_mm,
    }
}

/// What a case measured, for the report.
struct Measured {
    line: String,
}

/// The fit of a scene's single view, with the fit file it makes.
fn fit_scene(
    s: &SceneScan,
    initial: Option<warpfit::geometry::Isometry3>,
    what: &str,
) -> (Fit, serde_json::Value) {
    let cad = frame();
    let views = vec![View {
        name: "scene.ply".into(),
        points: s.points.clone(),
        weights: None,
        initial,
    }];
    let f = fit(
        &cad,
        &views,
        &["blocked_shrinkage".to_string()],
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap_or_else(|e| panic!("{what}: {e}"));
    let file = warpfit::fit::report::fit_file(&f, "frame.stl", IndexMap::new());
    let value = serde_json::to_value(&file).unwrap();
    (f, value)
}

/// The fitted blocked shrinkage against the truth: h determined and within tolerance, every
/// other parameter within tolerance or null.
fn check_truth(f: &Fit, what: &str) -> String {
    let e = &f.effects[0];
    let p = e.instance.params();
    let mut out = String::new();
    for (k, spec) in e.instance.effect().params().iter().enumerate() {
        let tol = common::tolerance("blocked_shrinkage", spec.name, spec.kind);
        match e.null_reason[k] {
            Some(_) => {
                assert!(k != 0, "{what}: h is null");
                out.push_str(&format!(" {}=null", spec.name));
            }
            None => {
                assert!(
                    (p[k] - TRUTH[k]).abs() <= tol,
                    "{what}: {} {} (truth {}, tolerance {tol}, SE {:?})",
                    spec.name,
                    p[k],
                    TRUTH[k],
                    e.std_error[k]
                );
                out.push_str(&format!(" {}={:.4}", spec.name, p[k]));
            }
        }
    }
    out
}

/// Points of `label` in the scene, and how many of them the fit file's `input.left_out`
/// entries of `reasons` (prefixes) count against the truth: the left-out points of the
/// segmentation against the truth labels.
fn left_out_sum(file: &serde_json::Value, prefixes: &[&str]) -> usize {
    file["input"]["left_out"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|l| {
                    let r = l["reason"].as_str().unwrap_or("");
                    prefixes.iter().any(|p| r.starts_with(p))
                })
                .map(|l| l["points"].as_u64().unwrap_or(0) as usize)
                .sum()
        })
        .unwrap_or(0)
}

fn count(s: &SceneScan, f: impl Fn(&SceneLabel) -> bool) -> usize {
    s.label.iter().filter(|l| f(l)).count()
}

/// One case: the frame with `against`, fitted; the planted parameters recovered, the
/// blocks' points left out (as touching the part, or as clusters of their own where the
/// scanner's shadow parted them), and none of them kept.
fn block_case(what: &str, against: &[Against], table: bool, seed: u64) -> Measured {
    let t0 = Instant::now();
    let s = scene(against, table, seed);
    let what = format!("{what} (seed {seed})");
    let (f, file) = fit_scene(&s, None, &what);
    let params = check_truth(&f, &what);
    let blocks = count(&s, |l| matches!(l, SceneLabel::Fixture(_)));
    let touching = left_out_sum(&file, &["touching the part"]);
    let clusters = left_out_sum(&file, &["cluster of"]);
    // the blocks' points go as touching the part or as clusters; their feet within the
    // table's tolerance go with the table
    let left = touching + clusters;
    let foot = if table { 0.04 } else { 0.0 };
    assert!(
        (left as f64) >= (1.0 - foot - 0.01) * blocks as f64
            && (left as f64) <= 1.01 * blocks as f64 + 50.0,
        "{what}: {left} points left out as touching or clusters ({touching} touching), the blocks hold {blocks}; {}",
        file["input"]
    );
    let part = count(&s, |l| *l == SceneLabel::Part(0));
    let kept = f.n_points;
    let t = &file["input"]["touching"][0];
    let share = format!(
        "{}, facing up {}",
        t["surface_explained"], t["facing_up_explained"]
    );
    Measured {
        line: format!(
            "{what}: {params}; kept {kept} of the part's {part} (surface explained {share}), blocks {blocks}: left out {touching} touching + {clusters} in clusters; {:.1} s",
            t0.elapsed().as_secs_f64()
        ),
    }
}

#[test]
fn the_frame_against_a_block_at_every_gap_and_side_with_and_without_the_table() {
    use Side::*;
    // every gap with every side, the table on and off so that each gap and each side sees both
    let cases = [
        (0.0, XNeg, true),
        (0.0, XPos, false),
        (0.0, YNeg, true),
        (0.0, YPos, false),
        (0.5, XNeg, false),
        (0.5, XPos, true),
        (0.5, YNeg, false),
        (0.5, YPos, true),
        (2.0, XNeg, true),
        (2.0, XPos, false),
        (2.0, YNeg, false),
        (2.0, YPos, true),
    ];
    let mut report = String::new();
    for (k, (gap, side, table)) in cases.into_iter().enumerate() {
        let what = format!(
            "block at {gap} mm against {}, {}",
            side.name(),
            if table { "table" } else { "no table" }
        );
        let m = block_case(&what, &[block(side, gap)], table, 100 + k as u64);
        report.push_str(&m.line);
        report.push('\n');
    }
    eprint!("{report}");
}

#[test]
fn the_frame_held_between_two_blocks() {
    let mut report = String::new();
    for (k, (gap, table)) in [(0.5, true), (0.0, false)].into_iter().enumerate() {
        let what = format!(
            "between two blocks at {gap} mm, {}",
            if table { "table" } else { "no table" }
        );
        let m = block_case(
            &what,
            &[block(Side::XNeg, gap), block(Side::XPos, gap)],
            table,
            200 + k as u64,
        );
        report.push_str(&m.line);
        report.push('\n');
    }
    eprint!("{report}");
}

/// The frame lying flat against a second copy of itself, side by side on the table, at 0 and
/// 0.5 mm: one copy is fitted, the other left out as "another copy of the part", and the
/// note says which was kept and why.
#[test]
fn the_frame_against_a_copy_of_itself() {
    let mut report = String::new();
    for (k, (side, gap)) in [(Side::YPos, 0.0), (Side::YNeg, 0.5)]
        .into_iter()
        .enumerate()
    {
        let seed = 300 + k as u64;
        let what = format!("a copy against {} at {gap} mm (seed {seed})", side.name());
        let t0 = Instant::now();
        let against = [Against {
            object: Toucher::Copy,
            side,
            gap_mm: gap,
        }];
        let s = scene_rest(&against, true, seed, Rest::Flat);
        let (f, file) = fit_scene(&s, None, &what);
        let params = check_truth(&f, &what);
        let copies = [0u16, 1].map(|p| count(&s, |l| *l == SceneLabel::Part(p)));
        let bb = frame().bounding_box();
        let errs =
            [0, 1].map(|p| common::corner_error(&bb, &f.views[0].scan_to_cad, &s.scan_to_cad[p]).0);
        let copy_left = left_out_sum(&file, &["another copy of the part"]);
        let touching = &file["input"]["touching"][0];
        let kept_copy = if errs[0] < errs[1] { 0 } else { 1 };
        assert!(errs[kept_copy] < 0.05, "{what}: corner errors {errs:?}");
        let other = copies[1 - kept_copy];
        // the other copy goes as "another copy of the part" where it shares the kept one's
        // cluster, as touching the part or clusters of their own where the shadows cut it
        let left = left_out_sum(&file, &["another copy", "touching the part", "cluster of"]);
        assert!(
            (copy_left as f64) >= 0.8 * other as f64
                && (left as f64) >= 0.97 * other as f64
                && (left as f64) <= 1.02 * other as f64 + 50.0,
            "{what}: {copy_left} left out as the other copy and {left} in all, the other copy holds {other}; {}",
            file["input"]
        );
        let note = touching["note"].as_str().unwrap_or("");
        assert!(note.contains("another copy of the part"), "{what}: {note}");
        report.push_str(&format!(
            "{what}: {params}; kept copy {kept_copy} (corner error {:.3} mm), the other's {other} points: {copy_left} left out as a copy; {note}; {:.1} s\n",
            errs[kept_copy],
            t0.elapsed().as_secs_f64()
        ));
    }
    eprint!("{report}");
}

/// The bar searched for in the frame and block: no cluster of the bar's size, and the bar
/// explains too little of its surface in the frame's: one line naming the scan and what was
/// found, and how to proceed.
#[test]
fn a_part_that_is_not_in_the_cluster_is_refused_in_one_line() {
    const SEED: u64 = 400;
    let s = scene(&[block(Side::XPos, 0.5)], true, SEED);
    let bar = reference_part("tensile-bar").unwrap();
    let target = MeshDistance::new(&bar).unwrap();
    let err = segment_view(
        "scene.ply",
        &s.points,
        &bar,
        &target,
        None,
        &SegmentOptions::default(),
    )
    .map(|seg| format!("{:?}", seg.left_out))
    .unwrap_err();
    let msg = err.to_string();
    assert!(!msg.contains('\n'), "seed {SEED}: {msg}");
    assert!(
        msg.contains("95×20×8 mm")
            && msg.contains("where it explains the most")
            && msg.contains("needed"),
        "seed {SEED}: {msg}"
    );
    assert!(
        msg.contains("move them 4 mm or more apart"),
        "seed {SEED}: {msg}"
    );
    eprintln!("{msg}");
}

/// The same scene segmented in a pool of one thread and of two: the same classes, the same
/// record.
#[test]
fn the_cut_does_not_depend_on_the_thread_count() {
    const SEED: u64 = 500;
    let s = scene(&[block(Side::YNeg, 0.0)], true, SEED);
    let cad = frame();
    let target = MeshDistance::new(&cad).unwrap();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                segment_view(
                    "scene.ply",
                    &s.points,
                    &cad,
                    &target,
                    None,
                    &SegmentOptions::default(),
                )
                .unwrap()
            })
    };
    let (one, two) = (run(1), run(2));
    assert!(one.touching.is_some(), "seed {SEED}: {:?}", one.left_out);
    assert_eq!(one, two, "seed {SEED}");
    let kept_block = one
        .class
        .iter()
        .zip(&s.label)
        .filter(|(c, l)| **c == PointClass::Body(0) && matches!(l, SceneLabel::Fixture(_)))
        .count();
    assert!(
        kept_block < 50,
        "seed {SEED}: {kept_block} of the block's points kept"
    );
}
