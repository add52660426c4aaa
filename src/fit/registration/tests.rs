//! The whole chain on planted poses: points on a box's faces (no down skin, or one side
//! only), turned by seeded random rotations.

use super::*;
use crate::geometry::mesh::TriMesh;
use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};

fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3 {
    let axis: [f64; 3] = UnitSphere.sample(rng);
    let angle = rng.random_range(0.0..std::f64::consts::PI);
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-300.0..300.0),
            rng.random_range(-300.0..300.0),
            rng.random_range(-300.0..300.0),
        ),
        UnitQuaternion::from_scaled_axis(nalgebra::Vector3::from(axis) * angle),
    )
}

/// Points on the faces of `b` that `keep` accepts (CAD frame), about one per `step²`, with
/// Gaussian noise along the normal.
fn box_points(
    b: &Cuboid,
    step: f64,
    sigma: f64,
    rng: &mut ChaCha8Rng,
    keep: impl Fn(usize, bool) -> bool,
) -> Vec<Point3> {
    let noise = Normal::new(0.0, sigma).unwrap();
    let e = b.extent();
    let mut out = Vec::new();
    for axis in 0..3 {
        for hi in [false, true] {
            if !keep(axis, hi) {
                continue;
            }
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let n = ((e[u] * e[v]) / (step * step)) as usize;
            for _ in 0..n {
                let mut p = [0.0; 3];
                p[u] = b.min[u] + rng.random::<f64>() * e[u];
                p[v] = b.min[v] + rng.random::<f64>() * e[v];
                p[axis] = if hi { b.max[axis] } else { b.min[axis] } + noise.sample(rng);
                out.push(Point3::new(p[0], p[1], p[2]));
            }
        }
    }
    out
}

fn corner_error(b: &Cuboid, got: &Isometry3, truth: &Isometry3) -> f64 {
    verify::pose_distance(got, truth, b)
}

/// The best corner error over the returned candidates that tie with the first (a box's
/// symmetric poses are all right as far as its geometry goes).
fn tied_error(b: &Cuboid, ranked: &[ScoredPose], truth: &Isometry3) -> f64 {
    let best = ranked[0].icp.trimmed_cost;
    ranked
        .iter()
        .filter(|s| s.icp.trimmed_cost <= 1.5 * best + 1e-4)
        .map(|s| corner_error(b, &s.icp.scan_to_cad, truth))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_bar_in_random_poses_registers_whole_and_from_one_side() {
    const SEED: u64 = 41;
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let b = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
    let md = MeshDistance::new(&TriMesh::cuboid(&b)).unwrap();
    for case in 0..4 {
        let truth = random_pose(&mut rng);
        let cad_pts = if case % 2 == 0 {
            box_points(&b, 0.5, 0.02, &mut rng, |axis, hi| axis != 2 || hi)
        } else {
            // the top, one long side and one end (without the end, the length along the
            // bar would be fixed only by the outline)
            box_points(&b, 0.5, 0.02, &mut rng, |axis, hi| {
                (axis == 2 && hi) || (axis != 2 && !hi)
            })
        };
        let scan: Vec<Point3> = cad_pts.iter().map(|p| truth.inverse() * p).collect();
        let ranked = coarse_register(&scan, &md, &b).unwrap();
        let e = tied_error(&b, &ranked, &truth);
        assert!(
            e < 0.05,
            "seed {SEED} case {case}: corner error {e} mm; {:?}",
            ranked[0]
        );
    }
}

#[test]
fn random_points_and_a_too_large_scan_are_errors() {
    const SEED: u64 = 42;
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let b = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
    let md = MeshDistance::new(&TriMesh::cuboid(&b)).unwrap();
    let random: Vec<Point3> = (0..5000)
        .map(|_| {
            Point3::new(
                rng.random_range(0.0..95.0),
                rng.random_range(0.0..20.0),
                rng.random_range(0.0..8.0),
            )
        })
        .collect();
    let e = coarse_register(&random, &md, &b).unwrap_err();
    assert!(
        matches!(e, RegistrationError::NoFit { .. }),
        "seed {SEED}: {e}"
    );
    let big: Vec<Point3> = random
        .iter()
        .map(|p| Point3::from(p.coords * 25.4))
        .collect();
    let e = coarse_register(&big, &md, &b).unwrap_err().to_string();
    assert!(
        e.contains("--scan-units") && e.contains("--cad-units"),
        "{e}"
    );
    let small: Vec<Point3> = random
        .iter()
        .map(|p| Point3::from(p.coords / 25.4))
        .collect();
    let e = coarse_register(&small, &md, &b).unwrap_err().to_string();
    assert!(e.contains("inches") && e.contains("--scan-units"), "{e}");
}
