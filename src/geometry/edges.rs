//! Sharp edges of the nominal mesh, for telling edge points apart (CAD frame, mm).
//!
//! A scan point within the noise of a sharp edge has two candidate faces, and the closest
//! one is a coin toss: a point of the end face just above the down skin may be matched to the
//! down skin, which the scanner never saw. Such points would inform parameters that the scan
//! cannot determine (the down-skin curl `h1`, shrinkage in Z) with nothing but noise, so the
//! fit leaves out points whose foot lies within a margin of a sharp edge. The edges (dihedral
//! angle above 20°, and open boundaries) form a polyline whose exact point distance parry
//! answers through its BVH.

use std::collections::HashMap;

use parry3d_f64::math::Vector as GVec;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::Polyline;

use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

/// The sharp edges of a mesh.
pub struct SharpEdges {
    polyline: Option<Polyline>,
    /// The segments `(a, b − a)` themselves when there are few (a box has 12): a plain scan
    /// over them is cheaper than a BVH traversal, and the fit asks once per point and pass.
    few: Vec<(Point3, crate::geometry::Vector3, f64)>,
}

/// Up to this many sharp edges, [`SharpEdges::distance`] scans them all.
const FEW_EDGES: usize = 32;

/// Dihedral angle above which an edge is sharp.
const SHARP_COS: f64 = 0.94; // cos 20°

impl SharpEdges {
    pub fn new(mesh: &TriMesh) -> SharpEdges {
        let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
        for (t, tri) in mesh.triangles().iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                edges.entry((a.min(b), a.max(b))).or_default().push(t);
            }
        }
        let mut sharp: Vec<(Point3, Point3)> = edges
            .iter()
            .filter(|(_, ts)| {
                ts.len() != 2 || mesh.normal(ts[0]).dot(&mesh.normal(ts[1])) < SHARP_COS
            })
            .map(|((a, b), _)| (mesh.vertices()[*a as usize], mesh.vertices()[*b as usize]))
            .collect();
        sharp.sort_by(|x, y| {
            let kx = [x.0.x, x.0.y, x.0.z, x.1.x, x.1.y, x.1.z];
            let ky = [y.0.x, y.0.y, y.0.z, y.1.x, y.1.y, y.1.z];
            kx.partial_cmp(&ky).unwrap_or(std::cmp::Ordering::Equal)
        });
        let mut vertices = Vec::with_capacity(2 * sharp.len());
        let mut indices = Vec::with_capacity(sharp.len());
        for (a, b) in &sharp {
            let i = vertices.len() as u32;
            vertices.push(GVec::new(a.x, a.y, a.z));
            vertices.push(GVec::new(b.x, b.y, b.z));
            indices.push([i, i + 1]);
        }
        let few = if sharp.len() <= FEW_EDGES {
            sharp
                .iter()
                .map(|(a, b)| {
                    let d = b - a;
                    let len2 = d.norm_squared();
                    (*a, d, if len2 > 0.0 { 1.0 / len2 } else { 0.0 })
                })
                .collect()
        } else {
            Vec::new()
        };
        let polyline = (!indices.is_empty()).then(|| Polyline::new(vertices, Some(indices)));
        SharpEdges { polyline, few }
    }

    /// Distance (mm) from `p` to the nearest sharp edge (∞ when there is none).
    pub fn distance(&self, p: &Point3) -> f64 {
        if !self.few.is_empty() {
            return self.distance_by_scan(p);
        }
        self.distance_by_bvh(p)
    }

    /// [`SharpEdges::distance`] by scanning the segments (closest point `a + t·d`,
    /// `t = clamp((p − a)·d / |d|², 0, 1)`).
    fn distance_by_scan(&self, p: &Point3) -> f64 {
        let mut best = f64::INFINITY;
        for (a, d, inv_len2) in &self.few {
            let ap = p - a;
            let t = (ap.dot(d) * inv_len2).clamp(0.0, 1.0);
            best = best.min((ap - d * t).norm_squared());
        }
        best.sqrt()
    }

    /// [`SharpEdges::distance`] through parry's BVH over the polyline.
    fn distance_by_bvh(&self, p: &Point3) -> f64 {
        match &self.polyline {
            Some(pl) => {
                let q = GVec::new(p.x, p.y, p.z);
                let proj = pl.project_local_point(q, false);
                (proj.point - q).length()
            }
            None => f64::INFINITY,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cuboid;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn box_mesh() -> TriMesh {
        TriMesh::cuboid(&Cuboid::new([0.0; 3], [10.0, 4.0, 2.0]).unwrap())
    }

    #[test]
    fn distance_to_the_box_edges_matches_brute_force() {
        let m = box_mesh();
        let e = SharpEdges::new(&m);
        let seed = 31;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = Cuboid::new([0.0; 3], [10.0, 4.0, 2.0]).unwrap();
        let corners = c.corners();
        // the 12 box edges; face diagonals are not sharp
        let mut edges = vec![];
        for i in 0..8usize {
            for j in (i + 1)..8usize {
                if (i ^ j).count_ones() == 1 {
                    edges.push((corners[i], corners[j]));
                }
            }
        }
        for _ in 0..500 {
            let p = Point3::new(
                rng.random_range(-1.0..11.0),
                rng.random_range(-1.0..5.0),
                rng.random_range(-1.0..3.0),
            );
            let brute = edges
                .iter()
                .map(|(a, b)| {
                    let d = b - a;
                    let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                    (p - (a + d * t)).norm()
                })
                .fold(f64::INFINITY, f64::min);
            let got = e.distance(&p);
            assert!(
                (got - brute).abs() <= 1e-9,
                "seed {seed} {p}: {got} vs {brute}"
            );
            // the BVH path of larger meshes agrees with the scan
            let bvh = e.distance_by_bvh(&p);
            assert!((bvh - brute).abs() <= 1e-9, "seed {seed} {p}: bvh {bvh}");
        }
        // a point in the middle of a face diagonal is far from every sharp edge
        assert!(e.distance(&Point3::new(5.0, 2.0, 2.0)) > 1.9);
    }
}
