//! Registration of the part inside a cluster larger than it (scan frame → CAD frame, mm). A
//! part that is clamped, leans on a stop or lies against another part is one Euclidean
//! cluster with what touches it, so the segmentation cannot cut it out by size. The global
//! search of [`super::coarse_register`] (features matched by RANSAC, principal-axis and
//! extent alignments, the box's symmetries, every hypothesis through the robust ICP with
//! shrinking gates) runs on the cluster as it is — without the units check, since the
//! cluster is larger than the part by what touches it — and its candidates are ranked by the
//! share of the **CAD's surface** they explain ([`SurfaceShare`]: the area-weighted samples
//! of the CAD with a cluster point within [`EXPLAIN_DISTANCE`] at the pose), not by how much
//! of the cluster lies on the part: the fixture's points lie on no pose of the part, and the
//! pose that puts the part where it lies explains the most of it.

use nalgebra::UnitQuaternion;
use rayon::prelude::*;

use super::features::Neighbourhoods;
use super::ransac::RansacOptions;
use super::verify::Origin;
use super::{
    candidates, correspond, describe, downsample_to, ransac, sample, subsample, template, verify,
    Reference, RegistrationError, FINAL_POINTS, FIT_DISTANCE, MAX_REFERENCE_SAMPLES,
    MAX_SCAN_SAMPLES, MIN_POINTS, VERIFY_POINTS,
};
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// A CAD sample is explained when a cluster point lies this close to it, mm (the
/// registration's fitness distance: noise and tenths of a mm of warpage within it).
pub const EXPLAIN_DISTANCE: f64 = FIT_DISTANCE;

/// A pose of the part inside a cluster, with how much of the part it explains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Explained {
    pub scan_to_cad: Isometry3,
    /// Share of the CAD's surface area with a cluster point within [`EXPLAIN_DISTANCE`].
    pub share: f64,
    /// The verification's trimmed cost over the cluster's points (mm², for ties in share).
    pub cost: f64,
}

/// The CAD's surface as area-weighted samples (CAD frame), for the share a point set
/// explains.
pub struct SurfaceShare {
    samples: Vec<Point3>,
}

impl SurfaceShare {
    /// Samples about `spacing` mm apart (at most 400,000 drawn).
    pub fn new(target: &MeshDistance, spacing: f64) -> SurfaceShare {
        SurfaceShare {
            samples: sample::sample_surface(target, spacing.max(1e-6), 400_000),
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The share of the samples with a point of `cloud` (scan frame) within `reach` mm when
    /// the part lies at `scan_to_cad`; 0 without samples.
    pub fn share(&self, cloud: &Neighbourhoods, scan_to_cad: &Isometry3, reach: f64) -> f64 {
        if self.samples.is_empty() {
            return 0.0;
        }
        let to_scan = scan_to_cad.inverse();
        let hit = self
            .samples
            .par_iter()
            .filter(|s| cloud.nearest_dist_sq(&(to_scan * **s)) <= reach * reach)
            .count();
        hit as f64 / self.samples.len() as f64
    }
}

/// The cluster thinned for [`SurfaceShare::share`]: voxel centroids a third of the sample
/// spacing apart (a point set as dense as the scan, its cost bounded).
pub fn share_cloud(points: &[Point3], spacing: f64) -> Neighbourhoods {
    Neighbourhoods::new(sample::voxel_downsample(points, (spacing / 3.0).max(1e-6)))
}

/// Poses placed by the template search that go on to the ICP.
const PLACED: usize = 12;
/// Of those, the best few refined on more points at the end.
const FINAL: usize = 3;

/// The rotations the template search tries (`scan_to_cad`'s), in this order: the
/// dominant-normal alignments of the cluster with the CAD (24), the rotations of RANSAC on
/// the feature matches, the principal-axis alignments (24); and RANSAC's poses, whole.
fn rotations(
    points: &[Point3],
    reference: &Reference,
) -> (Vec<UnitQuaternion<f64>>, Vec<Isometry3>) {
    let mut voxel = (reference.size.min(super::scale::robust_size(points)) / 45.0)
        .max(reference.size / 150.0)
        .max(1e-6);
    let scan_s = downsample_to(points, &mut voxel, MAX_SCAN_SAMPLES);
    let scan_voxel = voxel;
    let ref_raw = sample::sample_surface(reference.target, voxel, 2_000_000);
    let ref_s = downsample_to(&ref_raw, &mut voxel, MAX_REFERENCE_SAMPLES);
    let scan_s = if voxel > scan_voxel {
        sample::voxel_downsample(points, voxel)
    } else {
        scan_s
    };
    let scan_d = describe(scan_s, voxel);
    let ref_d = describe(ref_s, voxel);
    // the dominant normals first (the CAD's its faces' own): exact for box-like parts and
    // fixtures square to them, where the principal axes of part and fixture together lean
    // by degrees
    let exact: Vec<Vector3> = reference
        .target
        .closest_batch(ref_d.nb.points())
        .iter()
        .map(|c| c.normal)
        .collect();
    let mut rots = candidates::normal_frame_rotations(&scan_d.normals, &exact);
    let corr = correspond::match_features(&scan_d.desc, &ref_d.desc);
    let opts = RansacOptions {
        iterations: 10_000,
        inlier_distance: 1.5 * voxel,
        edge_tolerance: 0.1,
        min_edge: 3.0 * voxel,
        keep: 24,
        seed: 0x0005_ca17,
    };
    let whole: Vec<Isometry3> = ransac::ransac(scan_d.nb.points(), ref_d.nb.points(), &corr, &opts)
        .iter()
        .map(|h| h.scan_to_cad)
        .collect();
    rots.extend(whole.iter().map(|p| p.rotation));
    rots.extend(
        candidates::axis_candidates(scan_d.nb.points(), ref_d.nb.points())
            .iter()
            .map(|p| p.rotation),
    );
    // one of rotations within 1° of each other, the first
    let mut distinct: Vec<UnitQuaternion<f64>> = Vec::new();
    for r in rots {
        if distinct.iter().all(|d| d.angle_to(&r) > 1f64.to_radians()) {
            distinct.push(r);
        }
    }
    (distinct, whole)
}

/// Orders by share, largest first; equal shares (to 10⁻⁹) by cost.
fn by_share(a: &Explained, b: &Explained) -> std::cmp::Ordering {
    let share = if (a.share - b.share).abs() <= 1e-9 {
        std::cmp::Ordering::Equal
    } else {
        b.share.total_cmp(&a.share)
    };
    share.then(a.cost.total_cmp(&b.cost))
}

/// The first `keep` of `poses` whose corners lie 1 % of the diagonal (at least 0.5 mm) from
/// those of every pose before them.
fn distinct_poses<T>(
    items: Vec<T>,
    pose: impl Fn(&T) -> Isometry3,
    cad: &Cuboid,
    keep: usize,
) -> Vec<T> {
    let tol = (0.01 * cad.diagonal()).max(0.5);
    let mut out: Vec<T> = Vec::new();
    for p in items {
        if out.len() < keep
            && out
                .iter()
                .all(|o| verify::pose_distance(&pose(o), &pose(&p), cad) > tol)
        {
            out.push(p);
        }
    }
    out
}

/// Each pose through the robust ICP on `points` against the mesh at `gates`, scored by the
/// share it explains; distinct (corners 1 % of the diagonal apart), best first.
fn refine_and_share(
    points: &[Point3],
    target: &MeshDistance,
    cad: &Cuboid,
    inits: &[Isometry3],
    gates: &[f64],
    surface: &SurfaceShare,
    cloud: &Neighbourhoods,
) -> Vec<Explained> {
    let tagged: Vec<(Isometry3, Origin)> = inits.iter().map(|p| (*p, Origin::Features)).collect();
    let refined = verify::refine_all(points, target, &tagged, gates, 15);
    let mut out: Vec<Explained> = refined
        .iter()
        .map(|v| Explained {
            scan_to_cad: v.icp.scan_to_cad,
            share: surface.share(cloud, &v.icp.scan_to_cad, EXPLAIN_DISTANCE),
            cost: v.icp.trimmed_cost,
        })
        .collect();
    out.sort_by(by_share);
    let n = out.len();
    distinct_poses(out, |e| e.scan_to_cad, cad, n)
}

/// The distinct candidate poses of the part (`target`, box `cad`) inside the cluster
/// `points` (scan frame), the largest share of the CAD's surface first, equal shares (to
/// 10⁻⁹) by the ICP's trimmed cost: rotations from the principal axes, the dominant
/// normals and RANSAC on the features; each placed by the template search
/// ([`super::template::place`]); the best [`PLACED`] through the robust ICP (gates 2 and
/// 1 mm) on a subsample, the best [`FINAL`] again on more points. Fails only on too few
/// points.
pub fn register_within(
    points: &[Point3],
    target: &MeshDistance,
    cad: &Cuboid,
) -> Result<Vec<Explained>, RegistrationError> {
    let finite: Vec<Point3> = subsample(points, 200_000)
        .into_iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .collect();
    if finite.len() < MIN_POINTS {
        return Err(RegistrationError::TooFewPoints(finite.len(), MIN_POINTS));
    }
    let spacing = cad.diagonal() / 100.0;
    let surface = SurfaceShare::new(target, spacing);
    let reference = Reference {
        target,
        bbox: *cad,
        size: super::scale::robust_size(&surface.samples),
    };
    let (rots, whole) = rotations(&finite, &reference);
    let cell = (cad.diagonal() / 25.0).max(3.0 * FIT_DISTANCE);
    let placed = distinct_poses(
        template::place(&finite, &surface.samples, &rots, &whole, cell, 4 * PLACED),
        |p| *p,
        cad,
        PLACED,
    );
    let cloud = share_cloud(&finite, spacing);
    let verify_pts = subsample(&finite, VERIFY_POINTS);
    let gates = [2.0 * FIT_DISTANCE, FIT_DISTANCE];
    let coarse = refine_and_share(&verify_pts, target, cad, &placed, &gates, &surface, &cloud);
    let best: Vec<Isometry3> = coarse.iter().take(FINAL).map(|e| e.scan_to_cad).collect();
    let final_pts = subsample(&finite, FINAL_POINTS);
    let mut out = refine_and_share(
        &final_pts,
        target,
        cad,
        &best,
        &[FIT_DISTANCE],
        &surface,
        &cloud,
    );
    out.extend(coarse.into_iter().skip(FINAL));
    out.sort_by(by_share);
    for e in &out {
        tracing::debug!(
            share = e.share,
            cost = e.cost,
            pose = ?e.scan_to_cad,
            "candidate within the cluster"
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::TriMesh;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn grid(x: [f64; 2], y: [f64; 2], z: f64, step: f64) -> Vec<Point3> {
        let mut out = Vec::new();
        let mut u = x[0];
        while u <= x[1] {
            let mut v = y[0];
            while v <= y[1] {
                out.push(Point3::new(u, v, z));
                v += step;
            }
            u += step;
        }
        out
    }

    /// Points on the top face of a 40×20×10 box explain its area share (800 of 2,800 mm²),
    /// at any pose that carries them with the box; shifted 5 mm off, none.
    #[test]
    fn the_share_of_a_face_is_its_area_over_the_whole() {
        let c = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let md = MeshDistance::new(&TriMesh::cuboid(&c)).unwrap();
        let surface = SurfaceShare::new(&md, 0.5);
        let top = grid([0.0, 40.0], [0.0, 20.0], 10.0, 0.25);
        let pose = Isometry3::from_parts(
            Translation3::new(12.0, -7.0, 30.0),
            UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0),
        );
        // the scan frame: the points moved by the inverse of scan_to_cad
        let scan: Vec<Point3> = top.iter().map(|p| pose.inverse() * p).collect();
        let cloud = share_cloud(&scan, 0.5);
        let share = surface.share(&cloud, &pose, EXPLAIN_DISTANCE);
        // the samples within the reach of the face's rim on the side faces count too: a
        // band of 1 mm (the reach) on 120 mm of rim, 120 mm², of 2,800
        let want = 800.0 / 2800.0;
        assert!(
            share > want - 0.01 && share < want + 120.0 / 2800.0 + 0.01,
            "{share} (face alone {want})"
        );
        let off = Isometry3::translation(0.0, 0.0, 5.0) * pose;
        assert_eq!(surface.share(&cloud, &off, EXPLAIN_DISTANCE), 0.0);
    }

    /// A box beside a block it touches (one cluster): the best candidate puts the box where
    /// it lies, and explains the five faces the points cover.
    #[test]
    fn the_part_is_found_inside_a_cluster_with_the_block_it_touches() {
        const SEED: u64 = 61;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let c = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let md = MeshDistance::new(&TriMesh::cuboid(&c)).unwrap();
        // scan frame: the box at the origin, a 30×30×20 block against its +X face, both seen
        // from above and from the sides (no bottoms), 0.5 mm apart
        let mut pts = Vec::new();
        let mut faces = |b: Cuboid, skip_x_low: bool| {
            let e = b.extent();
            for axis in 0..3 {
                for hi in [false, true] {
                    if (axis == 2 && !hi) || (axis == 0 && !hi && skip_x_low) {
                        continue;
                    }
                    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                    for _ in 0..((e[u] * e[v]) * 4.0) as usize {
                        let mut p = [0.0; 3];
                        p[u] = b.min[u] + rng.random::<f64>() * e[u];
                        p[v] = b.min[v] + rng.random::<f64>() * e[v];
                        p[axis] = if hi { b.max[axis] } else { b.min[axis] };
                        pts.push(Point3::new(p[0], p[1], p[2]));
                    }
                }
            }
        };
        faces(c, false);
        faces(
            Cuboid::new([40.5, -5.0, 0.0], [70.5, 25.0, 20.0]).unwrap(),
            true,
        );
        let found = register_within(&pts, &md, &c).unwrap();
        let best = found[0];
        let err =
            super::super::verify::pose_distance(&best.scan_to_cad, &Isometry3::identity(), &c);
        // the box's symmetries explain it as well: any of them is right as far as geometry goes
        let sym = super::super::candidates::box_symmetries(&c, 0.02);
        let err = sym
            .iter()
            .map(|s| super::super::verify::pose_distance(&best.scan_to_cad, s, &c))
            .fold(err, f64::min);
        assert!(err < 0.1, "seed {SEED}: corner error {err} mm, {found:?}");
        // all but the bottom (800 mm²), and the +X face the block hides is seen too here
        assert!(best.share > 0.66, "seed {SEED}: share {}", best.share);
    }
}
