//! A scanned mesh (STL, PLY with faces, OBJ) turned into a scan: points sampled on its
//! surface, area-weighted, not its vertices (a scanner's mesh has dense vertices where the
//! surface curves and few on flat faces; a vertex soup would weight the fit by that).
//!
//! Density: about one sample per vertex of a regular triangulation at the mesh's own mean
//! edge length `s` (one vertex per `√3/2 · s²` of area), so a scanner's mesh keeps the
//! density it was measured at, with at least [`MIN_MESH_SAMPLES`] (a coarse, CAD-like mesh
//! still gives a dense scan) and at most [`MAX_MESH_SAMPLES`].
//!
//! Sampling is systematic: sample `k` lies at the cumulative area `(k + u_k) / n · A`
//! (`u_k` uniform in [0, 1)), so every triangle gets the floor or the ceiling of its share
//! `n · a_t / A`; within its triangle a sample is uniform (`√r₁` barycentric rule). The
//! random numbers come from ChaCha8 seeded with [`MESH_SAMPLING_SEED`], drawn in sample
//! order on one thread: the same mesh gives the same points, bit for bit, on any machine
//! and with any thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

/// Fewest samples a scanned mesh gives.
pub const MIN_MESH_SAMPLES: usize = 20_000;
/// Most samples a scanned mesh gives.
pub const MAX_MESH_SAMPLES: usize = 2_000_000;
/// The seed of the sampling.
pub const MESH_SAMPLING_SEED: u64 = 0x5ca9_ed3e_5a30;

/// How a mesh was sampled into a scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSampling {
    /// Number of points sampled.
    pub points: usize,
    /// The mesh's mean edge length, mm (the spacing the density follows).
    pub mean_edge_mm: f64,
    /// The mesh's area, mm².
    pub area_mm2: f64,
}

/// The mean length of the mesh's edges (each triangle's three, shared edges twice).
pub fn mean_edge_length(mesh: &TriMesh) -> f64 {
    let n = mesh.triangles().len();
    let sum: f64 = (0..n)
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            (b - a).norm() + (c - b).norm() + (a - c).norm()
        })
        .sum();
    sum / (3 * n) as f64
}

/// The number of samples for a mesh (see the module doc).
pub fn sample_count(mesh: &TriMesh) -> usize {
    let s = mean_edge_length(mesh);
    let per_vertex = 3f64.sqrt() / 2.0 * s * s;
    let n = mesh.total_area() / per_vertex;
    if n.is_finite() {
        (n.round() as usize).clamp(MIN_MESH_SAMPLES, MAX_MESH_SAMPLES)
    } else {
        MIN_MESH_SAMPLES
    }
}

/// Samples a mesh's surface at [`sample_count`] points (see the module doc).
pub fn sample_mesh(mesh: &TriMesh) -> (Vec<Point3>, SurfaceSampling) {
    let n = sample_count(mesh);
    let points = sample_surface(mesh, n, MESH_SAMPLING_SEED);
    let info = SurfaceSampling {
        points: points.len(),
        mean_edge_mm: mean_edge_length(mesh),
        area_mm2: mesh.total_area(),
    };
    (points, info)
}

/// `n` points on the surface, area-weighted and systematic (see the module doc).
pub fn sample_surface(mesh: &TriMesh, n: usize, seed: u64) -> Vec<Point3> {
    let mut cumulative = Vec::with_capacity(mesh.triangles().len());
    let mut total = 0.0;
    for t in 0..mesh.triangles().len() {
        total += mesh.area(t);
        cumulative.push(total);
    }
    let last = cumulative.len() - 1; // a TriMesh has triangles
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(n);
    for k in 0..n {
        let at = (k as f64 + rng.random::<f64>()) / n as f64 * total;
        let t = cumulative.partition_point(|&c| c <= at).min(last);
        let [a, b, c] = mesh.triangle(t);
        let (r1, r2): (f64, f64) = (rng.random(), rng.random());
        let s = r1.sqrt();
        let p = a.coords * (1.0 - s) + b.coords * (s * (1.0 - r2)) + c.coords * (s * r2);
        points.push(Point3::from(p));
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cuboid;

    /// Two triangles in z = 0 of areas 1 and 3 (the unit square's halves, one stretched).
    fn two_triangles() -> TriMesh {
        let v = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(16.0, 0.0, 0.0),
            Point3::new(10.0, 1.0, 0.0),
        ];
        TriMesh::new(v, vec![[0, 1, 2], [3, 4, 5]]).unwrap()
    }

    #[test]
    fn samples_follow_the_area_exactly_up_to_one_and_lie_on_the_triangles() {
        let m = two_triangles();
        for n in [4, 1000, 4001] {
            let p = sample_surface(&m, n, 3);
            assert_eq!(p.len(), n);
            let first = p.iter().filter(|q| q.x < 5.0).count() as f64;
            assert!((first - n as f64 / 4.0).abs() <= 1.0, "n {n}: {first}");
            for q in &p {
                assert_eq!(q.z, 0.0);
                let inside = if q.x < 5.0 {
                    q.x >= 0.0 && q.y >= 0.0 && q.x / 2.0 + q.y <= 1.0 + 1e-12
                } else {
                    q.x >= 10.0 && q.y >= 0.0 && (q.x - 10.0) / 6.0 + q.y <= 1.0 + 1e-12
                };
                assert!(inside, "{q}");
            }
        }
    }

    #[test]
    fn samples_are_uniform_within_a_triangle() {
        // the centroid of uniform samples is the triangle's centroid; the share below the
        // mid-line y = 1/2 of the triangle (0,0),(2,0),(0,1) is 3/4
        let m = two_triangles();
        let p: Vec<Point3> = sample_surface(&m, 80_000, 5)
            .into_iter()
            .filter(|q| q.x < 5.0)
            .collect();
        let n = p.len() as f64;
        let mean = p
            .iter()
            .fold(nalgebra::Vector3::zeros(), |s, q| s + q.coords)
            / n;
        assert!((mean.x - 2.0 / 3.0).abs() < 0.01, "{mean}");
        assert!((mean.y - 1.0 / 3.0).abs() < 0.005, "{mean}");
        let below = p.iter().filter(|q| q.y < 0.5).count() as f64 / n;
        assert!((below - 0.75).abs() < 0.01, "{below}");
    }

    #[test]
    fn the_count_follows_the_mesh_density_and_the_points_are_reproducible() {
        let cube = TriMesh::cuboid(&Cuboid::new([0.0; 3], [10.0; 3]).unwrap());
        // coarse: 12 triangles → the floor
        assert_eq!(sample_count(&cube), MIN_MESH_SAMPLES);
        let fine = cube.refined_uniform(0.1);
        let s = mean_edge_length(&fine);
        let want = 600.0 / (3f64.sqrt() / 2.0 * s * s);
        let got = sample_count(&fine) as f64;
        assert!(
            want > MIN_MESH_SAMPLES as f64 && (got - want).abs() <= 1.0,
            "{got} {want}"
        );
        let (a, info) = sample_mesh(&cube);
        let (b, _) = sample_mesh(&cube);
        assert_eq!(a, b);
        assert_eq!(info.points, MIN_MESH_SAMPLES);
        assert!((info.area_mm2 - 600.0).abs() < 1e-9);
        for q in &a {
            let on_face = (0..3).any(|k| q[k].abs() < 1e-9 || (q[k] - 10.0).abs() < 1e-9);
            assert!(on_face, "{q}");
        }
        // about a sixth on each face (systematic sampling: within a triangle's rounding)
        let top = a.iter().filter(|q| (q.z - 10.0).abs() < 1e-9).count() as f64;
        assert!((top - MIN_MESH_SAMPLES as f64 / 6.0).abs() <= 2.0, "{top}");
    }
}
