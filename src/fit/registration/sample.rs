//! Uniform samples of the scan (scan frame) and of the reference surface (CAD frame) at one
//! voxel size, mm: the point sets the global search works on.
//!
//! * [`voxel_downsample`] — the centroid of the scan points in each occupied voxel of edge
//!   `voxel`. A scan is as dense as its scanner makes it (10⁶ points and more); its voxel
//!   centroids are a few thousand points spread evenly over what it saw.
//! * [`sample_surface`] — points on the reference mesh, area-weighted (a triangle of area `A`
//!   gets `A / voxel²` points on average, at seeded random barycentric positions), then
//!   voxel-downsampled like the scan, so that scan and reference have the same density.
//!
//! * [`SampledSurface`] — reference samples with normals in a k-d tree: a stand-in for the
//!   mesh that the coarse ICP of many hypotheses queries at a fraction of the cost of exact
//!   closest points on a large mesh. A query point's distance is its distance from the
//!   nearest sample's tangent plane, plus how far it lies beyond half a sample spacing along
//!   that plane (so a point on the surface between samples is at about 0, and one off the
//!   surface's edge is not).
//!
//! Both samplers are deterministic: voxels keep the order of their first point, and the
//! surface sampler draws from a fixed ChaCha8 seed.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::icp::{Surface, SurfaceMatch, NO_TRIANGLE};
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Point3, Vector3};

/// Reference samples (CAD frame) with unit normals, in a k-d tree.
pub struct SampledSurface {
    points: Vec<Point3>,
    normals: Vec<Vector3>,
    tree: ImmutableKdTree<f64, 3>,
    /// Sample spacing, mm.
    spacing: f64,
}

impl SampledSurface {
    /// Samples without a normal (zero) are dropped; None when none is left.
    pub fn new(points: &[Point3], normals: &[Vector3], spacing: f64) -> Option<SampledSurface> {
        let (points, normals): (Vec<Point3>, Vec<Vector3>) = points
            .iter()
            .zip(normals)
            .filter(|(_, n)| **n != Vector3::zeros())
            .map(|(p, n)| (*p, *n))
            .unzip();
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&coords).ok()?;
        (!points.is_empty()).then_some(SampledSurface {
            points,
            normals,
            tree,
            spacing,
        })
    }
}

impl Surface for SampledSurface {
    fn matches(&self, points: &[Point3]) -> Vec<SurfaceMatch> {
        points
            .par_iter()
            .map(|p| {
                let nn = self
                    .tree
                    .query(&[p.x, p.y, p.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute();
                let i = (nn.item as usize).min(self.points.len() - 1);
                let (q, n) = (self.points[i], self.normals[i]);
                let d = p - q;
                let normal_part = n.dot(&d);
                let tangential = (d - n * normal_part).norm();
                let beyond = (tangential - 0.5 * self.spacing).max(0.0);
                SurfaceMatch {
                    point: p - n * normal_part,
                    normal: n,
                    dist: (normal_part * normal_part + beyond * beyond).sqrt(),
                    triangle: NO_TRIANGLE,
                }
            })
            .collect()
    }
}

/// Seed of the reference-surface sampler (fixed: the same reference gives the same samples).
const SURFACE_SEED: u64 = 0x0005_eed0_fcad;

/// The centroid of the finite points in each occupied voxel (edge `voxel`, mm), in the order
/// of each voxel's first point. Non-finite points are skipped.
pub fn voxel_downsample(points: &[Point3], voxel: f64) -> Vec<Point3> {
    let mut index: HashMap<[i64; 3], usize> = HashMap::new();
    let mut sums: Vec<(Vector3, usize)> = Vec::new();
    for p in points {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            continue;
        }
        let key = [
            (p.x / voxel).floor() as i64,
            (p.y / voxel).floor() as i64,
            (p.z / voxel).floor() as i64,
        ];
        let slot = *index.entry(key).or_insert_with(|| {
            sums.push((Vector3::zeros(), 0));
            sums.len() - 1
        });
        sums[slot].0 += p.coords;
        sums[slot].1 += 1;
    }
    sums.into_iter()
        .map(|(s, n)| Point3::from(s / n as f64))
        .collect()
}

/// Area-weighted random points on the surface of `target` (its frame), about one per
/// `voxel²` of area, then voxel-downsampled. At most `max_raw` raw samples are drawn (the
/// expected count per triangle is scaled down to fit).
pub fn sample_surface(target: &MeshDistance, voxel: f64, max_raw: usize) -> Vec<Point3> {
    let n_tri = target.triangle_count();
    let areas: Vec<f64> = (0..n_tri)
        .map(|t| {
            let [a, b, c] = target.triangle_corners(t);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .collect();
    let total: f64 = areas.iter().sum();
    // four raw samples per voxel face on average, so that every voxel the surface crosses
    // is hit and its centroid lies near the surface's middle in it
    let per_area = (4.0 / (voxel * voxel)).min(max_raw as f64 / total.max(1e-12));
    let mut rng = ChaCha8Rng::seed_from_u64(SURFACE_SEED);
    let mut raw = Vec::new();
    for (t, area) in areas.iter().enumerate() {
        let expected = area * per_area;
        let mut n = expected.floor() as usize;
        if rng.random::<f64>() < expected - n as f64 {
            n += 1;
        }
        if n == 0 {
            continue;
        }
        let [a, b, c] = target.triangle_corners(t);
        for _ in 0..n {
            let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            raw.push(a + (b - a) * u + (c - a) * v);
        }
    }
    voxel_downsample(&raw, voxel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::TriMesh;
    use crate::geometry::Cuboid;

    #[test]
    fn voxel_centroids_are_the_mean_of_their_points_in_first_seen_order() {
        let pts = vec![
            Point3::new(0.1, 0.1, 0.1),
            Point3::new(5.2, 0.0, 0.0),
            Point3::new(0.3, 0.5, 0.9),
            Point3::new(f64::NAN, 0.0, 0.0),
            Point3::new(5.8, 0.4, 0.2),
        ];
        let v = voxel_downsample(&pts, 1.0);
        assert_eq!(v.len(), 2);
        assert!((v[0] - Point3::new(0.2, 0.3, 0.5)).norm() < 1e-12);
        assert!((v[1] - Point3::new(5.5, 0.2, 0.1)).norm() < 1e-12);
    }

    /// On a box's samples, the stand-in's distances agree with the exact ones within a
    /// quarter of the spacing for points near the faces.
    #[test]
    fn sampled_surface_distances_follow_the_exact_ones() {
        use rand::{Rng, SeedableRng};
        const SEED: u64 = 51;
        let c = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let md = MeshDistance::new(&TriMesh::cuboid(&c)).unwrap();
        let pts = sample_surface(&md, 1.0, 1_000_000);
        let normals: Vec<Vector3> = pts.iter().map(|p| md.closest(p).normal).collect();
        let ss = SampledSurface::new(&pts, &normals, 1.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let q: Vec<Point3> = (0..500)
            .map(|_| {
                let p = Point3::new(
                    rng.random_range(2.0..38.0),
                    rng.random_range(2.0..18.0),
                    10.0,
                );
                p + Vector3::new(0.0, 0.0, rng.random_range(-0.5..0.5))
            })
            .collect();
        for (m, p) in ss.matches(&q).iter().zip(&q) {
            let exact = md.closest(p).signed_distance.abs();
            // between samples the stand-in overestimates by up to about a fifth of the spacing
            assert!(
                (m.dist - exact).abs() < 0.25,
                "seed {SEED}: {} vs {exact}",
                m.dist
            );
        }
    }

    #[test]
    fn surface_samples_lie_on_the_box_and_cover_every_face_by_its_area() {
        let c = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let md = MeshDistance::new(&TriMesh::cuboid(&c)).unwrap();
        let s = sample_surface(&md, 1.0, 1_000_000);
        // a voxel centroid lies within the voxel's reach of the surface
        for p in &s {
            assert!(md.closest(p).signed_distance.abs() < 0.6, "{p:?}");
        }
        // the 40 × 20 faces hold about twice the samples of the 40 × 10 faces
        let top = s.iter().filter(|p| p.z > 9.5).count() as f64;
        let front = s.iter().filter(|p| p.y < 0.5).count() as f64;
        let ratio = top / front;
        assert!((ratio - 2.0).abs() < 0.35, "top {top} front {front}");
        assert!(
            (1500..3500).contains(&s.len()),
            "{} samples for 2800 mm²",
            s.len()
        );
    }
}
