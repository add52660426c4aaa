//! The global registration (`registration::coarse_register`) on planted truth: simulated
//! laser scans of the reference parts turned by seeded random rotations in SO(3), whole and
//! partial (top only, one side, one end, a ring), with noise σ 0.02 mm and a smooth
//! systematic error of 0.15 mm (a real scan's residual floor); and the Stanford bunny's
//! range scans against its reconstruction (an open mesh), m → mm.

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, UnitSphere};
use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::fit::registration::candidates::box_symmetries;
use warpfit::fit::registration::{
    coarse_register, verify::pose_distance, ScoredPose, MAX_CANDIDATES,
};
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Isometry3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

fn formats() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/formats")
}

fn random_rotation(rng: &mut ChaCha8Rng) -> Isometry3 {
    let axis: [f64; 3] = UnitSphere.sample(rng);
    let angle = rng.random_range(0.0..std::f64::consts::PI);
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-500.0..500.0),
            rng.random_range(-500.0..500.0),
            rng.random_range(-500.0..500.0),
        ),
        UnitQuaternion::from_scaled_axis(Vector3::from(axis) * angle),
    )
}

fn recipe(cad: &TriMesh, effects: &[(&str, Vec<f64>)]) -> Recipe {
    let bbox = cad.bounding_box();
    Recipe::new(
        effects
            .iter()
            .map(|(name, p)| EffectInstance::new(effect_by_name(name).unwrap(), bbox, p.clone()))
            .collect::<Result<_, _>>()
            .unwrap(),
    )
}

/// A smooth systematic error of amplitude `a` mm (each component a sine of wavelength
/// 40–60 mm): what a scanner's calibration leaves on a real scan.
fn bias(p: &Point3, a: f64) -> Vector3 {
    let tau = std::f64::consts::TAU;
    Vector3::new(
        (tau * p.y / 47.0 + 0.3).sin(),
        (tau * p.z / 53.0 + 1.1).sin(),
        (tau * p.x / 41.0 + 2.0).sin(),
    ) * (a / 3f64.sqrt())
}

/// A simulated scan of `cad` (upright on the table, no down skin), the points kept by
/// `keep` (CAD frame, at the truth), biased, then moved by a random rigid motion: the points
/// and their true `scan_to_cad`.
fn scan(
    cad: &TriMesh,
    truth: &Recipe,
    seed: u64,
    spacing: f64,
    bias_mm: f64,
    keep: &dyn Fn(&Point3) -> bool,
) -> (Vec<Point3>, Isometry3) {
    let opts = ScanOptions {
        noise_sigma: 0.02,
        outlier_fraction: 0.005,
        seed,
        spacing,
        max_edge: 1.0,
        pose: Some(TablePose {
            turn_deg: 30.0,
            ..TablePose::default()
        }),
        ..ScanOptions::default()
    };
    let s = simulate_scan(cad, truth, &opts).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let moved = random_rotation(&mut rng);
    let points: Vec<Point3> = s
        .points
        .iter()
        .filter(|p| keep(&(s.scan_to_cad * *p)))
        .map(|p| moved * (p + bias(p, bias_mm)))
        .collect();
    (points, s.scan_to_cad * moved.inverse())
}

/// The corner error of the best of the first four tied candidates (those the fit compares)
/// up to the symmetries of the part's box (which its geometry cannot tell apart: the fit's
/// warpage does), and how many candidates tie by the fit's rule (cost within 1.5 × the
/// first's).
fn tied_error(bbox: &Cuboid, ranked: &[ScoredPose], truth: &Isometry3) -> (f64, usize) {
    let best = ranked[0].icp.trimmed_cost;
    let tied = ranked
        .iter()
        .filter(|s| s.icp.trimmed_cost <= 1.5 * best + 1e-4)
        .count();
    // the fit compares the first four tied candidates of a view
    let e = ranked
        .iter()
        .take(tied.min(4))
        .flat_map(|c| {
            box_symmetries(bbox, 0.02)
                .into_iter()
                .map(move |s| pose_distance(&(s * c.icp.scan_to_cad), truth, bbox))
        })
        .fold(f64::INFINITY, f64::min);
    (e, tied)
}

/// Registration alone, every reference part, random SO(3) poses, the scan's floor 0.15 mm
/// on top of σ 0.02 mm: within 0.15 mm at the corners (up to the box's symmetries, which all
/// come back as tied candidates), and the inlier RMSE at the floor.
#[test]
fn every_part_in_random_poses_lands_at_the_scans_floor() {
    const SEED: u64 = 1100;
    let mut report = String::new();
    let mut ok = true;
    for (k, name) in ["tensile-bar", "frame", "cube", "trapezoid-box", "slab"]
        .iter()
        .enumerate()
    {
        let seed = SEED + k as u64;
        let cad = reference_part(name).unwrap();
        let bbox = cad.bounding_box();
        let md = MeshDistance::new(&cad).unwrap();
        let spacing = if *name == "cube" { 1.0 } else { 0.5 };
        let (pts, truth) = scan(&cad, &Recipe::new(vec![]), seed, spacing, 0.15, &|_| true);
        let t0 = std::time::Instant::now();
        let ranked = coarse_register(&pts, &md, &bbox).unwrap();
        let (e, n) = tied_error(&bbox, &ranked, &truth);
        let r = &ranked[0].icp;
        // every symmetric pose of the box is returned as a tie (up to the cap)
        let n_sym = box_symmetries(&bbox, 0.02).len().min(MAX_CANDIDATES);
        let good = e <= 0.15 && r.inlier_rmse <= 0.2 && r.fitness >= 0.97 && n == n_sym;
        ok &= good;
        report.push_str(&format!(
            "{name} (seed {seed}): {} points, corner error {e:.4} mm, {n} tied, fitness {:.4}, inlier RMSE {:.4} mm, {:.2} s{}\n",
            pts.len(),
            r.fitness,
            r.inlier_rmse,
            t0.elapsed().as_secs_f64(),
            if good { "" } else { "   <-- FAIL" }
        ));
    }
    eprint!("{report}");
    assert!(ok, "{report}");
}

/// Which scan points a partial view keeps.
type Crop = Box<dyn Fn(&Point3) -> bool>;

/// Partial views of the bar and the slab in random poses: the top only (the top face and the
/// upper 2 mm of the sides: a single flat face alone fixes its in-plane pose only by its
/// outline), one side (what a scanner looking from −Y and above sees), one end, a ring (the
/// middle of the part cut away).
#[test]
fn partial_views_in_random_poses_land() {
    const SEED: u64 = 1200;
    let mut report = String::new();
    let mut ok = true;
    for (k, name) in ["tensile-bar", "slab"].iter().enumerate() {
        let cad = reference_part(name).unwrap();
        let bbox = cad.bounding_box();
        let md = MeshDistance::new(&cad).unwrap();
        let c = bbox.center();
        let e = bbox.extent();
        let side_dir = Vector3::new(0.0, -1.0, 1.0).normalize();
        let crops: Vec<(&str, Crop)> = vec![
            (
                "top only",
                Box::new(move |p: &Point3| p.z > bbox.max[2] - 2.0),
            ),
            (
                "one side",
                Box::new({
                    let md = MeshDistance::new(&cad).unwrap();
                    move |p: &Point3| md.closest(p).normal.dot(&side_dir) > 0.3
                }),
            ),
            (
                "one end",
                Box::new(move |p: &Point3| p.x < c.x - 0.1 * e[0]),
            ),
            (
                "ring",
                Box::new(move |p: &Point3| {
                    ((p.x - c.x) / (0.35 * e[0])).powi(2) + ((p.y - c.y) / (0.35 * e[1])).powi(2)
                        > 1.0
                }),
            ),
        ];
        for (j, (what, keep)) in crops.iter().enumerate() {
            let seed = SEED + 10 * k as u64 + j as u64;
            let (pts, truth) = scan(&cad, &Recipe::new(vec![]), seed, 0.5, 0.1, keep.as_ref());
            let ranked = coarse_register(&pts, &md, &bbox).unwrap();
            let (err, n) = tied_error(&bbox, &ranked, &truth);
            let r = &ranked[0].icp;
            let good = err <= 0.25 && r.fitness >= 0.97;
            ok &= good;
            report.push_str(&format!(
                "{name}, {what} (seed {seed}): {} points, corner error {err:.4} mm, {n} tied, fitness {:.4}, inlier RMSE {:.4} mm{}\n",
                pts.len(),
                r.fitness,
                r.inlier_rmse,
                if good { "" } else { "   <-- FAIL" }
            ));
        }
    }
    eprint!("{report}");
    assert!(ok, "{report}");
}

/// The fit from a handheld pose (a random rotation, no hint): the bar curled and shrunk,
/// every view within the fit tests' 0.02 mm at the corners.
#[test]
fn the_fit_registers_a_bar_scanned_in_a_random_pose() {
    const SEED: u64 = 1300;
    let cad = reference_part("tensile-bar").unwrap();
    let truth = recipe(
        &cad,
        &[
            ("curling", vec![22.0, 0.33, 0.2]),
            ("shrinkage", vec![0.004, 0.003, 0.005]),
        ],
    );
    let (pts, to_cad) = scan(&cad, &truth, SEED, 0.6, 0.0, &|_| true);
    let views = vec![View {
        name: "handheld".into(),
        points: pts.clone(),
        weights: None,
        initial: None,
    }];
    let names = vec!["curling".to_string(), "shrinkage".to_string()];
    let f = fit(&cad, &views, &names, &FitOptions::default(), &NoProgress).unwrap();
    let (e, turned) = common::corner_error(&cad.bounding_box(), &f.views[0].scan_to_cad, &to_cad);
    let curl = &f.effects[0].instance;
    eprintln!(
        "seed {SEED}: corner error {e:.4} mm{}, curling {:?}",
        if turned { " (turned 180°)" } else { "" },
        curl.params()
    );
    assert!(e <= 0.02, "seed {SEED}: corner error {e} mm");
    // one view from above: the down skin's curl and the height change are null with their
    // reasons, the rest within the tolerances of issue 3
    let unseen = ["curling.h1".to_string(), "shrinkage.sz".to_string()];
    let report = common::check_params(&f, &truth, &unseen, &[], turned);
    assert!(
        report.is_ok(),
        "seed {SEED}:\n{}",
        report.unwrap_or_else(|e| e)
    );
}

/// The tiny ASCII PCDs of PCL's test data (x y z first on every data line).
fn read_ascii_pcd(path: &Path) -> Vec<Point3> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    for l in lines.by_ref() {
        if l.starts_with("DATA") {
            assert!(l.contains("ascii"), "{}", path.display());
            break;
        }
    }
    lines
        .filter_map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .take(3)
                .filter_map(|x| x.parse().ok())
                .collect();
            (v.len() == 3).then(|| Point3::new(v[0], v[1], v[2]))
        })
        .collect()
}

/// An ASCII PLY mesh (vertex x y z first, then faces as `3 a b c`), m → mm.
fn read_ascii_ply_mesh(path: &Path) -> TriMesh {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let (mut nv, mut nf) = (0usize, 0usize);
    for l in lines.by_ref() {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["element", "vertex", n] => nv = n.parse().unwrap(),
            ["element", "face", n] => nf = n.parse().unwrap(),
            ["end_header"] => break,
            _ => {}
        }
    }
    let mut vertices = Vec::with_capacity(nv);
    for l in lines.by_ref().take(nv) {
        let v: Vec<f64> = l
            .split_whitespace()
            .take(3)
            .map(|x| x.parse().unwrap())
            .collect();
        vertices.push(Point3::new(v[0], v[1], v[2]) * 1000.0);
    }
    let mut triangles = Vec::with_capacity(nf);
    for l in lines.take(nf) {
        let v: Vec<u32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
        if v[0] == 3 && v[1] != v[2] && v[2] != v[3] && v[1] != v[3] {
            triangles.push([v[1], v[2], v[3]]);
        }
    }
    TriMesh::new(vertices, triangles).unwrap()
}

/// Real partial scans: the Stanford bunny's range scans against its zipper reconstruction
/// (an open mesh), in mm. `bun045` (MeshLab's re-export of the 45° range scan, 40 097
/// points) lands on Stanford's own alignment (`bun.conf`) and at the scan's floor; PCL's
/// 397- and 361-point subsamples of the 0° view (which lies in the reconstruction's frame)
/// and of the 45° view land on theirs.
#[test]
fn the_stanford_bunny_range_scans_land_on_its_reconstruction() {
    let mesh = read_ascii_ply_mesh(&formats().join("ply/tinyply_bunny.ply"));
    assert!(
        !mesh.is_closed(),
        "the reconstruction is open at the bottom"
    );
    let bbox = mesh.bounding_box();
    let md = MeshDistance::new(&mesh).unwrap();
    let mut report = String::new();
    let mut ok = true;
    // bun.conf: "bmesh bun045.ply tx ty tz qx qy qz qw" (m): p_recon = R p_scan + t with R
    // the rotation of the conjugate quaternion (scanalyze's convention)
    let conf045 = Isometry3::from_parts(
        Translation3::new(-0.0520211e3, -0.000383981e3, -0.0109223e3),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            0.955586,
            -0.00548449,
            0.294635,
            0.0038555,
        )),
    );
    let bun045: Vec<Point3> =
        warpfit::io::read_scan(&formats().join("ply/minisal_bunny045_meshlab_vcg_reexport.ply"))
            .unwrap()
            .iter()
            .map(|p| Point3::from(p.coords * 1000.0))
            .collect();
    let cases: Vec<(&str, Vec<Point3>, Option<Isometry3>)> = vec![
        ("bun045", bun045, Some(conf045)),
        (
            "pcl bun0",
            read_ascii_pcd(&formats().join("pcd/pcl_bun0.pcd"))
                .iter()
                .map(|p| Point3::from(p.coords * 1000.0))
                .collect(),
            Some(Isometry3::identity()),
        ),
        (
            "pcl bun4",
            read_ascii_pcd(&formats().join("pcd/pcl_bun4.pcd"))
                .iter()
                .map(|p| Point3::from(p.coords * 1000.0))
                .collect(),
            Some(conf045),
        ),
    ];
    for (name, pts, truth) in cases {
        let t0 = std::time::Instant::now();
        let ranked = coarse_register(&pts, &md, &bbox).unwrap();
        let r = &ranked[0].icp;
        let e = truth.map(|t| pose_distance(&r.scan_to_cad, &t, &bbox));
        let good = r.fitness >= 0.9 && r.inlier_rmse <= 0.5 && e.is_none_or(|e| e <= 1.0);
        ok &= good;
        report.push_str(&format!(
            "{name}: {} points, fitness {:.4}, inlier RMSE {:.4} mm{}, {:.2} s{}\n",
            pts.len(),
            r.fitness,
            r.inlier_rmse,
            e.map(|e| format!(", {e:.3} mm from bun.conf at the box corners"))
                .unwrap_or_default(),
            t0.elapsed().as_secs_f64(),
            if good { "" } else { "   <-- FAIL" }
        ));
    }
    eprint!("{report}");
    assert!(ok, "{report}");
}
