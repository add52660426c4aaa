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
//! pose that puts the part where it lies explains the most of it. The ICP at gates of 2 and
//! 1 mm settles a thin-walled part a wall's thickness off as readily (the frame's top on the
//! inner face of its own wall explains 39 % of its surface where the right pose explains
//! 42 %), so the best few poses restart 2 mm off along each CAD axis ([`shifted_starts`]),
//! and the caller checks what faces the scanner ([`SurfaceShare::facing_up_share`]).

use nalgebra::UnitQuaternion;
use rayon::prelude::*;

use super::features::Neighbourhoods;
use super::verify::Origin;
use super::{
    candidates, correspond, describe, ransac, sample, subsample, template, verify, Reference,
    RegistrationError, FINAL_POINTS, FIT_DISTANCE, MIN_POINTS, VERIFY_POINTS,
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

/// The CAD's surface as area-weighted samples (CAD frame) with their outward normals, for
/// the share a point set explains.
pub struct SurfaceShare {
    samples: Vec<Point3>,
    normals: Vec<Vector3>,
    /// The diagonal of the mesh's box (mm): how far up a cover is looked for.
    diagonal: f64,
}

/// A sample faces the scanner when its outward normal lies within 45° of up (its cosine).
pub const FACING_UP_COS: f64 = std::f64::consts::FRAC_1_SQRT_2;

impl SurfaceShare {
    /// Samples about `spacing` mm apart (at most 400,000 drawn).
    pub fn new(target: &MeshDistance, spacing: f64) -> SurfaceShare {
        let samples = sample::sample_surface(target, spacing.max(1e-6), 400_000);
        let normals = target
            .closest_batch(&samples)
            .iter()
            .map(|c| c.normal)
            .collect();
        SurfaceShare {
            samples,
            normals,
            diagonal: target_diagonal(target),
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Per sample, whether a point of `cloud` (scan frame) lies within `reach` mm of it when
    /// the part lies at `scan_to_cad`.
    pub fn explained(
        &self,
        cloud: &Neighbourhoods,
        scan_to_cad: &Isometry3,
        reach: f64,
    ) -> Vec<bool> {
        let to_scan = scan_to_cad.inverse();
        self.samples
            .par_iter()
            .map(|s| cloud.nearest_dist_sq(&(to_scan * *s)) <= reach * reach)
            .collect()
    }

    /// The share of the samples that [`SurfaceShare::explained`] holds; 0 without samples.
    pub fn share(&self, cloud: &Neighbourhoods, scan_to_cad: &Isometry3, reach: f64) -> f64 {
        fraction(&self.explained(cloud, scan_to_cad, reach))
    }

    /// [`SurfaceShare::share`] and [`SurfaceShare::facing_up_share`] at once, the samples
    /// explained found once for both.
    pub fn shares(
        &self,
        (cloud, reach): (&Neighbourhoods, f64),
        scan_to_cad: &Isometry3,
        up: &Vector3,
        target: &MeshDistance,
    ) -> (f64, Option<f64>) {
        let explained = self.explained(cloud, scan_to_cad, reach);
        let up = self.facing_up_among(&explained, (cloud, reach), scan_to_cad, up, target);
        (fraction(&explained), up)
    }

    /// Of the samples a scanner looking down along −`up` (scan frame) must have seen at
    /// `scan_to_cad` — facing up ([`FACING_UP_COS`]), with nothing of the part above them (a
    /// ray up from just off the surface hits none of `target`) and no point of `cloud` within
    /// `reach` of that ray from [`HIDDEN_ABOVE_MM`] up to the part's diagonal (a clamp's jaw
    /// on the part) — the share `cloud` explains within `reach`; None when none is left. A
    /// wrong pose, or another part, puts faces where the scanner saw nothing.
    pub fn facing_up_share(
        &self,
        (cloud, reach): (&Neighbourhoods, f64),
        scan_to_cad: &Isometry3,
        up: &Vector3,
        target: &MeshDistance,
    ) -> Option<f64> {
        let explained = self.explained(cloud, scan_to_cad, reach);
        self.facing_up_among(&explained, (cloud, reach), scan_to_cad, up, target)
    }

    /// [`SurfaceShare::facing_up_share`] with the samples `explained` already found.
    fn facing_up_among(
        &self,
        explained: &[bool],
        (cloud, reach): (&Neighbourhoods, f64),
        scan_to_cad: &Isometry3,
        up: &Vector3,
        target: &MeshDistance,
    ) -> Option<f64> {
        let up_scan = up.try_normalize(1e-12)?;
        let up_cad = scan_to_cad.rotation * up_scan;
        let to_scan = scan_to_cad.inverse();
        let height = self.diagonal;
        let (seen, facing) = (0..self.samples.len())
            .into_par_iter()
            .filter(|&k| self.normals[k].dot(&up_cad) >= FACING_UP_COS)
            .filter(|&k| {
                let from = self.samples[k] + self.normals[k] * 0.05;
                target.ray_cast(&from, &up_cad, f64::INFINITY).is_none()
            })
            .filter(|&k| {
                // unexplained but under something the scan saw: hidden, not missing
                explained[k] || {
                    let s = to_scan * self.samples[k];
                    let steps = ((height - HIDDEN_ABOVE_MM) / reach).max(0.0) as usize;
                    !(0..=steps).any(|j| {
                        let q = s + up_scan * (HIDDEN_ABOVE_MM + j as f64 * reach);
                        cloud.nearest_dist_sq(&q) <= reach * reach
                    })
                }
            })
            .map(|k| (usize::from(explained[k]), 1usize))
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        (facing > 0).then(|| seen as f64 / facing as f64)
    }
}

/// A sample with scan points at least this far above it is hidden (by a clamp's jaw, say),
/// mm; nearer points above it are the part's own surface, not a cover (a wrong pose puts the
/// part's top a wall's thickness under the scanned top).
pub const HIDDEN_ABOVE_MM: f64 = 3.0;

/// The share of `explained` that is true; 0 when empty.
fn fraction(explained: &[bool]) -> f64 {
    if explained.is_empty() {
        return 0.0;
    }
    explained.iter().filter(|&&e| e).count() as f64 / explained.len() as f64
}

/// The diagonal of the mesh's box, mm.
fn target_diagonal(target: &MeshDistance) -> f64 {
    let corners: Vec<Point3> = (0..target.triangle_count())
        .flat_map(|t| target.triangle_corners(t))
        .collect();
    Cuboid::bounding(&corners).map_or(0.0, |b| b.diagonal())
}

/// The cluster thinned for [`SurfaceShare::share`]: voxel centroids a third of the sample
/// spacing apart (a point set as dense as the scan, its cost bounded).
pub fn share_cloud(points: &[Point3], spacing: f64) -> Neighbourhoods {
    Neighbourhoods::new(sample::voxel_downsample(points, (spacing / 3.0).max(1e-6)))
}

/// Poses placed by the template search that go on to the ICP.
const PLACED: usize = 12;
/// Of those, the best few refined on more points at the end.
const FINAL: usize = 4;
/// Placements of the dominant-normal alignments that go on to the ICP in any case.
const FRAME_PLACED: usize = 6;
/// Shares within this of the best's tie, and the closest pose goes first.
const SHARE_TIE: f64 = 0.01;

/// The rotations the template search tries (`scan_to_cad`'s), in this order: the
/// dominant-normal alignments of the cluster with the CAD (24), the rotations of RANSAC on
/// the feature matches, the principal-axis alignments (24); and RANSAC's poses, whole.
fn rotations(
    points: &[Point3],
    reference: &Reference,
) -> (Vec<UnitQuaternion<f64>>, usize, Vec<Isometry3>) {
    let (scan_s, ref_s, voxel) = super::common_samples(points, reference);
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
    let n_frame = rots.len();
    let corr = correspond::match_features(&scan_d.desc, &ref_d.desc);
    let opts = super::feature_ransac(voxel);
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
    let mut frames = 0;
    for (k, r) in rots.into_iter().enumerate() {
        if distinct.iter().all(|d| d.angle_to(&r) > 1f64.to_radians()) {
            distinct.push(r);
            frames += usize::from(k < n_frame);
        }
    }
    (distinct, frames, whole)
}

/// Orders by share, largest first (to 10⁻⁹), equal shares by cost.
fn by_share(a: &Explained, b: &Explained) -> std::cmp::Ordering {
    let q = |e: &Explained| (e.share * 1e9).round() as i64;
    q(b).cmp(&q(a)).then(a.cost.total_cmp(&b.cost))
}

/// Of the candidates (ordered [`by_share`]) whose shares lie within [`SHARE_TIE`] of the
/// best's, the one of the least trimmed cost goes first: at 1 mm a pose tilted by a
/// degree or two explains about as much of a thin-walled part as the right one, whose
/// points lie closer.
fn closest_of_the_best(out: &mut [Explained]) {
    let Some(top) = out.first().map(|e| e.share) else {
        return;
    };
    let near = out
        .iter()
        .take_while(|e| e.share >= top - SHARE_TIE)
        .count();
    if let Some(k) = (0..near).min_by(|&a, &b| out[a].cost.total_cmp(&out[b].cost).then(a.cmp(&b)))
    {
        out[..=k].rotate_right(1);
    }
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

/// How far, mm, the restarts of [`shifted_starts`] move a pose along each CAD axis: the
/// ICP's wider gate, about a thin wall's thickness.
const RESTART_SHIFT: f64 = 2.0 * FIT_DISTANCE;

/// Each pose moved by ±[`RESTART_SHIFT`] along each axis of the CAD frame: the ICP at gates
/// of 2 and 1 mm settles a thin-walled part a wall's thickness off (its top matched to the
/// inner face of its own wall explains nearly as much of the part), and a start on the other
/// side of the wall reaches the right pose.
fn shifted_starts(poses: impl Iterator<Item = Isometry3>) -> Vec<Isometry3> {
    let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
    poses
        .flat_map(|p| {
            axes.into_iter().flat_map(move |a| {
                [1.0, -1.0].map(|s| nalgebra::Translation3::from(a * (s * RESTART_SHIFT)) * p)
            })
        })
        .collect()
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
/// 10⁻⁹) by the ICP's trimmed cost, and of those within [`SHARE_TIE`] of the best the
/// closest first: rotations from the dominant normals, RANSAC on the features and the
/// principal axes; each placed by the template search ([`super::template::place`]); the
/// best [`PLACED`] (and the best [`FRAME_PLACED`] of the dominant-normal alignments)
/// through the robust ICP (gates 2 and 1 mm) on a subsample, the best [`FINAL`] again on
/// more points. Fails only on too few points.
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
    let (rots, frames, whole) = rotations(&finite, &reference);
    let cell = (cad.diagonal() / 25.0).max(3.0 * FIT_DISTANCE);
    // the dominant-normal alignments' best placements go on whatever the others score: at
    // the template's resolution a tilted pose scores as well as the right one
    let mut placed = template::place(
        &finite,
        &surface.samples,
        &rots[..frames],
        &[],
        cell,
        FRAME_PLACED,
    );
    placed.extend(template::place(
        &finite,
        &surface.samples,
        &rots,
        &whole,
        cell,
        4 * PLACED,
    ));
    let placed = distinct_poses(placed, |p| *p, cad, FRAME_PLACED + PLACED);
    let cloud = share_cloud(&finite, spacing);
    let verify_pts = subsample(&finite, VERIFY_POINTS);
    let gates = [2.0 * FIT_DISTANCE, FIT_DISTANCE];
    let mut coarse = refine_and_share(&verify_pts, target, cad, &placed, &gates, &surface, &cloud);
    closest_of_the_best(&mut coarse);
    let shifted = shifted_starts(coarse.iter().take(FINAL).map(|e| e.scan_to_cad));
    coarse.extend(refine_and_share(
        &verify_pts,
        target,
        cad,
        &shifted,
        &gates,
        &surface,
        &cloud,
    ));
    coarse.sort_by(by_share);
    let n = coarse.len();
    let mut coarse = distinct_poses(coarse, |e| e.scan_to_cad, cad, n);
    closest_of_the_best(&mut coarse);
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
    closest_of_the_best(&mut out);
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

    /// Points on the top face of a 40×20×10 box: at the pose that carries them with it, the
    /// whole up-facing surface is explained; the box turned on its side (its 40×10 face up,
    /// the points over half of it and beyond) puts a face where nothing was scanned, so only
    /// about half of it; far off, none; without an up, no answer. Under a jaw the top is
    /// hidden, not missing; the scanned top 2 mm above the CAD's hides nothing.
    #[test]
    fn what_faces_the_scanner_must_have_been_seen() {
        let c = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let md = MeshDistance::new(&TriMesh::cuboid(&c)).unwrap();
        let surface = SurfaceShare::new(&md, 0.5);
        let top = grid([0.0, 40.0], [0.0, 20.0], 10.0, 0.25);
        let cloud = share_cloud(&top, 0.5);
        let up = Vector3::z();
        let at = |pose: &Isometry3| surface.facing_up_share((&cloud, 1.0), pose, &up, &md);
        let seen = at(&Isometry3::identity()).unwrap();
        assert!(seen > 0.99, "{seen}");
        // scan → CAD: the scan's z is the CAD's y, the top's points land on the y = 20 plane
        // at z = 25 − y: the +Y face (40 × 10) faces up, and they cover its upper half
        let side = Isometry3::from_parts(
            Translation3::new(0.0, 10.0, 25.0),
            UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        );
        let half = at(&side).unwrap();
        // half, and the reach of 1 mm below it: 6 of 10 mm
        assert!(half > 0.5 && half < 0.7, "{half}");
        assert_eq!(at(&Isometry3::translation(0.0, 0.0, 100.0)), Some(0.0));
        // a jaw 5 mm above the left half of the top hides it: of what is left, all seen
        let mut covered: Vec<Point3> = top.iter().filter(|p| p.x >= 20.0).copied().collect();
        covered.extend(grid([0.0, 20.0], [0.0, 20.0], 15.0, 0.25));
        let cloud = share_cloud(&covered, 0.5);
        let seen = surface
            .facing_up_share((&cloud, 1.0), &Isometry3::identity(), &up, &md)
            .unwrap();
        assert!(seen > 0.99, "{seen}");
        // a top 2 mm above the CAD's hides nothing: none of it is seen
        let above = Isometry3::translation(0.0, 0.0, -2.0);
        let cloud = share_cloud(&top, 0.5);
        let missing = surface
            .facing_up_share((&cloud, 1.0), &above, &up, &md)
            .unwrap();
        assert!(missing < 0.01, "{missing}");
        assert_eq!(
            surface.facing_up_share(
                (&cloud, 1.0),
                &Isometry3::identity(),
                &Vector3::zeros(),
                &md
            ),
            None
        );
    }

    /// Shares within 0.01 of the best tie, and the least cost of those goes first; the rest
    /// keeps its order.
    #[test]
    fn of_shares_that_tie_the_closest_goes_first() {
        let e = |share: f64, cost: f64| Explained {
            scan_to_cad: Isometry3::translation(share, cost, 0.0),
            share,
            cost,
        };
        let mut out = vec![
            e(0.45, 0.035),
            e(0.445, 0.029),
            e(0.441, 0.030),
            e(0.43, 0.01),
        ];
        out.sort_by(by_share);
        closest_of_the_best(&mut out);
        let got: Vec<(f64, f64)> = out.iter().map(|x| (x.share, x.cost)).collect();
        assert_eq!(
            got,
            vec![(0.445, 0.029), (0.45, 0.035), (0.441, 0.030), (0.43, 0.01)]
        );
        let mut one = vec![e(0.3, 0.1)];
        closest_of_the_best(&mut one);
        assert_eq!(one[0].share, 0.3);
        closest_of_the_best(&mut []);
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
