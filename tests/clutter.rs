//! Scenes from the simulator (`warpfit::scan::scene`) against segmentation (`warpfit::scan::segment`):
//! the bar on a table with a clamp block and another part, in several poses; a build job of
//! two parts; a handheld scan; a clean scan that must pass unchanged; a scene without the
//! part. Planted truth: the simulator labels every point with the object it lies on and
//! gives each part's true `scan_to_cad`. Spacings of 0.5 mm keep each case to seconds.

use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::Point3;
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::scan::scene::{
    bodies, simulate_handheld, simulate_scene, Rest, SceneLabel, SceneOptions, ScenePart, SceneScan,
};
use warpfit::scan::segment::{segment, BodySize, PointClass, SegmentError, SegmentOptions};
use warpfit::scan::simulate::{simulate_scan, ScanOptions, SensorModel};

fn scan_opts(seed: u64) -> ScanOptions {
    ScanOptions {
        spacing: 0.5,
        max_edge: 1.0,
        noise_sigma: 0.02,
        outlier_fraction: 0.003,
        seed,
        // a quarter of the sensor's columns: 0.16 mm across the line, enough for clusters
        sensor: SensorModel {
            points: 160,
            ..SensorModel::default()
        },
        ..ScanOptions::default()
    }
}

fn curled(cad: &TriMesh) -> Recipe {
    let inst = EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        vec![21.3, 0.352, 0.183],
    )
    .unwrap();
    Recipe::new(vec![inst])
}

fn part(name: &str, rotation: nalgebra::UnitQuaternion<f64>, turn_deg: f64) -> ScenePart {
    let cad = reference_part(name).unwrap();
    ScenePart {
        recipe: curled(&cad),
        cad,
        rotation,
        turn_deg,
    }
}

/// The simulator's truth holds: every point labelled part `i`, moved by `scan_to_cad[i]`,
/// lies on the part (within the curling's 0.35 mm and the noise).
fn check_truth(scene: &SceneScan, cads: &[&TriMesh]) {
    for (i, cad) in cads.iter().enumerate() {
        let index = MeshDistance::new(cad).unwrap();
        let mine: Vec<Point3> = scene
            .points
            .iter()
            .zip(&scene.label)
            .filter(|(_, l)| **l == SceneLabel::Part(i as u16))
            .map(|(p, _)| scene.scan_to_cad[i] * p)
            .collect();
        assert!(mine.len() > 1000, "part {i}: {} points", mine.len());
        let worst = mine
            .iter()
            .map(|p| (index.closest(p).point - p).norm())
            .fold(0.0, f64::max);
        assert!(worst < 0.55, "part {i}: a point {worst:.3} mm off its part");
    }
}

/// Kept points against the truth: at least `recall` of body `b`'s points are kept, and at
/// most 1 % of what is kept is not the part (outliers excepted).
fn check_kept(
    scene: &SceneScan,
    seg: &warpfit::scan::segment::Segmentation,
    b: usize,
    recall: f64,
) {
    let want = SceneLabel::Part(b as u16);
    let (mut hit, mut truth, mut wrong) = (0usize, 0usize, 0usize);
    for (l, c) in scene.label.iter().zip(&seg.class) {
        let kept = *c == PointClass::Body(b as u16);
        if *l == want {
            truth += 1;
            hit += kept as usize;
        } else if kept && *l != SceneLabel::Outlier {
            wrong += 1;
        }
    }
    let r = hit as f64 / truth as f64;
    assert!(
        r >= recall,
        "body {b}: kept {hit} of {truth} ({r:.4}); {:?}",
        seg.left_out
    );
    assert!(
        (wrong as f64) < 0.01 * hit as f64,
        "body {b}: {wrong} foreign points kept with {hit}; {:?}",
        seg.left_out
    );
}

fn clutter_opts(seed: u64) -> SceneOptions {
    SceneOptions {
        scan: scan_opts(seed),
        clamp_mm: Some([30.0, 30.0, 20.0]),
        others: vec![reference_part("frame").unwrap()],
        ..SceneOptions::default()
    }
}

#[test]
fn the_bar_is_picked_from_table_clamp_and_frame_in_every_rest() {
    let bar = reference_part("tensile-bar").unwrap();
    let size = BodySize::of_mesh(&bar);
    for (k, (rest, turn)) in [
        (Rest::Flat, 0.0),
        (Rest::UpsideDown, 30.0),
        (Rest::Side, -20.0),
        (Rest::End, 0.0),
    ]
    .into_iter()
    .enumerate()
    {
        let scene = simulate_scene(
            &[part("tensile-bar", rest.rotation(), turn)],
            &clutter_opts(k as u64),
        )
        .unwrap();
        check_truth(&scene, &[&bar]);
        let seg = segment(&scene.points, &[size], &SegmentOptions::default()).unwrap();
        assert!(!seg.unchanged);
        assert_eq!(seg.tables.len(), 1, "{rest:?}: {:?}", seg.tables);
        // the table's points go, and so do the block's and the frame's
        let left: Vec<String> = seg.left_out.iter().map(|l| l.to_string()).collect();
        assert!(
            left.iter().any(|l| l.starts_with("table plane")),
            "{left:?}"
        );
        // the clamp block and the frame are clusters of about their size (the table's
        // tolerance band and the trimmed rim take up to 2.5 mm)
        for want in [[30.0, 30.0, 20.0], [60.0, 24.0, 10.0]] {
            let near = |c: &&warpfit::scan::segment::Cluster| {
                c.body.is_none() && (0..3).all(|i| (c.extent_mm[i] - want[i]).abs() < 2.5)
            };
            assert!(
                seg.clusters.iter().any(|c| near(&c)),
                "{rest:?} {want:?}: {left:?}"
            );
        }
        // the bar standing on its end shows 20×8 mm from above: its sides are steep, so
        // fewer of its points survive the cut at the table
        let recall = if rest == Rest::End { 0.9 } else { 0.97 };
        check_kept(&scene, &seg, 0, recall);
        // the table plate: its top, and its edge faces below it
        let table_pts = scene
            .label
            .iter()
            .filter(|l| **l == SceneLabel::Table)
            .count();
        let table_left = seg
            .class
            .iter()
            .zip(&scene.label)
            .filter(|(c, l)| {
                **l == SceneLabel::Table
                    && matches!(c, PointClass::Table(_) | PointClass::BelowTable)
            })
            .count();
        assert!(
            table_left as f64 > 0.99 * table_pts as f64,
            "{rest:?}: {table_left} of {table_pts}"
        );
    }
}

#[test]
fn a_scene_without_the_part_is_an_error_that_says_what_was_found() {
    // the frame and a clamp block on the table, searched for the tensile bar
    let opts = SceneOptions {
        scan: scan_opts(7),
        clamp_mm: Some([30.0, 30.0, 20.0]),
        ..SceneOptions::default()
    };
    let scene = simulate_scene(&[part("frame", Rest::Flat.rotation(), 0.0)], &opts).unwrap();
    let bar = BodySize::of_mesh(&reference_part("tensile-bar").unwrap());
    let err = segment(&scene.points, &[bar], &SegmentOptions::default()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, SegmentError::PartNotFound { .. }));
    assert!(!msg.contains('\n'), "{msg}");
    assert!(msg.contains("95×20×8 mm"), "{msg}");
    assert!(msg.contains("table plane"), "{msg}");
    assert!(msg.contains(", 30×30×"), "{msg}");
    assert!(msg.contains(", 60×2"), "{msg}");
}

#[test]
fn a_clean_scan_passes_unchanged() {
    let bar = reference_part("tensile-bar").unwrap();
    let scan = simulate_scan(&bar, &curled(&bar), &scan_opts(3)).unwrap();
    let seg = segment(
        &scan.points,
        &[BodySize::of_mesh(&bar)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert!(seg.unchanged, "{:?}", seg.left_out);
    assert!(seg.left_out.is_empty());
    assert_eq!(seg.body_points(&scan.points, 0), scan.points);
}

#[test]
fn a_handheld_scan_turned_anyhow_has_its_truth_and_passes_unchanged() {
    let bar = reference_part("tensile-bar").unwrap();
    let rot = nalgebra::UnitQuaternion::from_euler_angles(0.7, -0.4, 2.1);
    let scene = simulate_handheld(&part("tensile-bar", rot, 0.0), &scan_opts(5)).unwrap();
    check_truth(&scene, &[&bar]);
    // both sides were seen: points lie on faces whose normals point opposite ways
    let index = MeshDistance::new(&bar).unwrap();
    let mut seen = [false; 6];
    for (p, l) in scene.points.iter().zip(&scene.label).step_by(7) {
        if *l == SceneLabel::Part(0) {
            let n = index.closest(&(scene.scan_to_cad[0] * p)).normal;
            let a = n.iamax();
            seen[2 * a + usize::from(n[a] > 0.0)] = true;
        }
    }
    assert!(seen.iter().filter(|s| **s).count() >= 5, "{seen:?}");
    let seg = segment(
        &scene.points,
        &[BodySize::of_mesh(&bar)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert!(seg.unchanged, "{:?}", seg.left_out);
}

#[test]
fn two_parts_of_a_build_job_get_one_cluster_each() {
    let bar = reference_part("tensile-bar").unwrap();
    let cube = reference_part("cube").unwrap();
    // one CAD of two bodies, split back into them
    let job = {
        let mut v = bar.vertices().to_vec();
        let shift = nalgebra::Vector3::new(0.0, 40.0, 0.0);
        let base = v.len() as u32;
        v.extend(cube.vertices().iter().map(|p| p + shift));
        let mut t = bar.triangles().to_vec();
        t.extend(
            cube.triangles()
                .iter()
                .map(|[a, b, c]| [a + base, b + base, c + base]),
        );
        TriMesh::new(v, t).unwrap()
    };
    let parts = bodies(&job);
    assert_eq!(parts.len(), 2);
    assert_eq!(parts[0].bounding_box(), bar.bounding_box());
    let scene_parts = vec![
        ScenePart {
            recipe: curled(&parts[0]),
            cad: parts[0].clone(),
            rotation: Rest::Side.rotation(),
            turn_deg: 15.0,
        },
        ScenePart {
            recipe: Recipe::new(vec![]),
            cad: parts[1].clone(),
            rotation: Rest::Flat.rotation(),
            turn_deg: -25.0,
        },
    ];
    let opts = SceneOptions {
        scan: scan_opts(9),
        clamp_mm: Some([30.0, 30.0, 20.0]),
        ..SceneOptions::default()
    };
    let scene = simulate_scene(&scene_parts, &opts).unwrap();
    check_truth(&scene, &[&parts[0], &parts[1]]);
    let sizes: Vec<BodySize> = parts.iter().map(BodySize::of_mesh).collect();
    let seg = segment(&scene.points, &sizes, &SegmentOptions::default()).unwrap();
    check_kept(&scene, &seg, 0, 0.97);
    check_kept(&scene, &seg, 1, 0.97);
}

/// Every sample scan is a clean scan of its part: segmentation must pass it unchanged, so
/// that the samples' fits stay what they were.
#[test]
fn the_sample_scans_pass_unchanged() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scans");
    let cases = [
        ("bar-curl-shrink", "bar-curl-shrink.ply"),
        ("bar-curl", "bar-curl.ply"),
        ("box-trapezoid", "box-trapezoid.ply"),
        ("cube-pincushion", "cube-pincushion.ply"),
        ("frame-blocked", "frame-blocked.ply"),
        ("slab-curl-trap", "slab-curl-trap.bottom.ply"),
        ("slab-curl-trap", "slab-curl-trap.top.ply"),
    ];
    for (stl, scan) in cases {
        let cad = warpfit::io::read_mesh(&dir.join(format!("{stl}.stl")))
            .unwrap()
            .mesh;
        let points = warpfit::io::read_scan(&dir.join(scan)).unwrap();
        let seg = segment(
            &points,
            &[BodySize::of_mesh(&cad)],
            &SegmentOptions::default(),
        )
        .unwrap();
        assert!(
            seg.unchanged,
            "{scan}: {:?} tables {:?}",
            seg.left_out, seg.tables
        );
    }
}

/// The failure class of the outlier carpet, more broadly: scenes where a plane of the part
/// could pass for the table or the table for a face of the part. Each must keep at least
/// 97 % of the part's points (90 % for a part standing on its side; the table's band and
/// sparse grazing faces take the rest) with under 1 % foreign points among them, and leave
/// out at least 99 % of the table's.
fn check_table_left_out(scene: &SceneScan, seg: &warpfit::scan::segment::Segmentation, case: &str) {
    let table_pts = scene
        .label
        .iter()
        .filter(|l| **l == SceneLabel::Table)
        .count();
    let table_left = seg
        .class
        .iter()
        .zip(&scene.label)
        .filter(|(c, l)| **l == SceneLabel::Table && !matches!(c, PointClass::Body(_)))
        .count();
    assert!(
        table_left as f64 > 0.99 * table_pts as f64,
        "{case}: {table_left} of {table_pts} table points left out; {:?}",
        seg.left_out
    );
}

/// The slab (120×30×6 mm) on a table seen only 8 mm beyond it: the visible table (about
/// 2,700 mm²) is smaller than the slab's own top face (3,600 mm²), so the face limits do not
/// make it the table; it must still be found (it surrounds the slab), and the slab's top
/// must not be taken for it.
#[test]
fn a_table_smaller_than_the_parts_top_face_is_still_the_table() {
    let slab = reference_part("slab").unwrap();
    let opts = SceneOptions {
        scan: scan_opts(31),
        table_margin_mm: Some(8.0),
        ..SceneOptions::default()
    };
    let scene = simulate_scene(&[part("slab", Rest::Flat.rotation(), 10.0)], &opts).unwrap();
    check_truth(&scene, &[&slab]);
    let seg = segment(
        &scene.points,
        &[BodySize::of_mesh(&slab)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(seg.tables.len(), 1, "{:?}", seg.tables);
    check_kept(&scene, &seg, 0, 0.97);
    check_table_left_out(&scene, &seg, "small table");
}

/// The whole scene (bar, clamp block, frame on the table) seen at a slant: the scan frame
/// turned by 25° and 40° about two axes, so that the table is no coordinate plane.
#[test]
fn a_table_seen_at_a_slant_is_removed() {
    let bar = reference_part("tensile-bar").unwrap();
    let mut scene = simulate_scene(
        &[part("tensile-bar", Rest::Flat.rotation(), 15.0)],
        &clutter_opts(32),
    )
    .unwrap();
    let tilt = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(40.0, -15.0, 120.0),
        nalgebra::UnitQuaternion::from_euler_angles(25f64.to_radians(), 0.0, 0.0)
            * nalgebra::UnitQuaternion::from_euler_angles(0.0, 40f64.to_radians(), 0.3),
    );
    for p in scene.points.iter_mut() {
        *p = tilt * *p;
    }
    for t in scene.scan_to_cad.iter_mut() {
        *t *= tilt.inverse();
    }
    check_truth(&scene, &[&bar]);
    let seg = segment(
        &scene.points,
        &[BodySize::of_mesh(&bar)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(seg.tables.len(), 1, "{:?}", seg.tables);
    let up = tilt.rotation * nalgebra::Vector3::z();
    assert!(seg.tables[0].normal.dot(&up) > 0.999, "{:?}", seg.tables[0]);
    check_kept(&scene, &seg, 0, 0.97);
    check_table_left_out(&scene, &seg, "slanted table");
}

/// Two table planes, a step: the bar and the clamp block lie on the table, beside a wide
/// 5 mm high plate (a raised table level, 100 × the table's width). The step's top is a
/// second table; the bar's walls below its height, beside it, are the bar's, not "below
/// the table".
#[test]
fn a_step_in_the_table_is_a_second_table_and_the_bar_beside_it_is_kept() {
    let bar = reference_part("tensile-bar").unwrap();
    let step = TriMesh::cuboid(&warpfit::geometry::Cuboid {
        min: [0.0, 0.0, 0.0],
        max: [100.0, 110.0, 5.0],
    });
    let opts = SceneOptions {
        scan: scan_opts(33),
        clamp_mm: Some([30.0, 30.0, 20.0]),
        others: vec![step],
        ..SceneOptions::default()
    };
    let scene = simulate_scene(&[part("tensile-bar", Rest::Flat.rotation(), 0.0)], &opts).unwrap();
    check_truth(&scene, &[&bar]);
    let seg = segment(
        &scene.points,
        &[BodySize::of_mesh(&bar)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(seg.tables.len(), 2, "{:?}", seg.tables);
    check_kept(&scene, &seg, 0, 0.97);
    check_table_left_out(&scene, &seg, "step");
    // the step's top is left out as a table, not kept
    let step_kept = seg
        .class
        .iter()
        .zip(&scene.label)
        .filter(|(c, l)| **l == SceneLabel::Other(0) && matches!(c, PointClass::Body(_)))
        .count();
    assert_eq!(step_kept, 0);
}

/// The slab lying on its side (its 120×30 mm face vertical, the 120×6 mm face up) on a
/// table among a clamp block and the frame: its big side face is a plane as long as the
/// table patch is wide, and must not be taken for a table.
#[test]
fn a_part_on_its_side_keeps_its_big_side_face() {
    let slab = reference_part("slab").unwrap();
    let scene = simulate_scene(
        &[part("slab", Rest::Side.rotation(), -10.0)],
        &clutter_opts(34),
    )
    .unwrap();
    check_truth(&scene, &[&slab]);
    let seg = segment(
        &scene.points,
        &[BodySize::of_mesh(&slab)],
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(seg.tables.len(), 1, "{:?}", seg.tables);
    // as for the bar on its end: the 30 mm tall faces are seen at grazing incidence, and
    // the sparsest of their cells, far from any dense one, go as outliers (93 % kept today)
    check_kept(&scene, &seg, 0, 0.9);
    check_table_left_out(&scene, &seg, "on its side");
}
