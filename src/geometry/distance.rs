//! Closest points on a triangle mesh, signed distances and ray casts, in the mesh's frame
//! (the CAD frame for the nominal part), mm.
//!
//! The search runs on the bounding-volume hierarchy of `parry3d-f64` (its triangle projection
//! is exact: Voronoi regions of the vertices, edges and face). The sign is that of
//! Bærentzen & Aanæs (2005), "Signed distance computation using the angle weighted
//! pseudonormal": with `q` the closest point of `p` on the surface and `n*` the pseudo-normal
//! of the feature `q` lies on,
//!
//! `signed_distance(p) = sign((p − q) · n*) · |p − q|`, positive outside the solid,
//!
//! where `n*` is the face normal for a point inside a face, `n_a + n_b` for a point on the
//! edge shared by faces `a` and `b`, and `Σ α_t n_t` (the incident face normals weighted by
//! their angle `α_t` at the vertex) for a vertex. For a closed, outward-oriented mesh this
//! sign is exact at edges and corners too. Where the mesh is open (an edge without exactly
//! one oppositely oriented partner, or a vertex on such an edge), the face normal of the
//! closest triangle is used instead.

use parry3d_f64::math::Vector as GVec;
use parry3d_f64::query::{PointQueryWithLocation, Ray, RayCast};
use parry3d_f64::shape::{TriMesh as ParryMesh, TrianglePointLocation};
use rayon::prelude::*;

use crate::geometry::mesh::TriMesh;
use crate::geometry::{Point3, Vector3};

/// Queries per parallel task in [`MeshDistance::closest_batch`].
const QUERY_CHUNK: usize = 1024;

/// Relative and absolute widening (mm) of a hint's distance in [`MeshDistance::closest_near`]:
/// far above the rounding of a distance (10⁻¹⁴ mm at 100 mm); it only loosens the bound.
const HINT_MARGIN: f64 = 1e-9;

/// No oppositely oriented partner across this edge (an open or non-manifold edge).
const NO_NEIGHBOUR: u32 = u32::MAX;

/// Why a distance index could not be built.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DistanceError {
    #[error("closest-point index: the mesh has {0} triangles, more than a 32-bit index holds")]
    TooManyTriangles(usize),
    #[error("closest-point index: {0}")]
    Build(String),
}

/// The closest point of the surface to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// The closest point on the surface (mesh frame, mm).
    pub point: Point3,
    /// The triangle it lies on (index into the mesh's triangles).
    pub triangle: u32,
    /// Unit outward normal of that triangle (from its winding).
    pub normal: Vector3,
    /// Distance to the surface, mm; `> 0` outside the solid, `< 0` inside. NaN for a
    /// non-finite query point.
    pub signed_distance: f64,
}

/// The first intersection of a ray with the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Distance from the ray's origin along its (normalised) direction, mm.
    pub toi: f64,
    pub point: Point3,
    pub triangle: u32,
    /// Unit outward normal of the triangle hit (from its winding, whichever side was hit).
    pub normal: Vector3,
}

/// A triangle mesh prepared for closest-point, signed-distance and ray queries.
pub struct MeshDistance {
    mesh: ParryMesh,
    /// Unit outward normal of each triangle.
    face_normals: Vec<Vector3>,
    /// Per triangle and edge (0 = AB, 1 = BC, 2 = CA): the triangle across it, or
    /// [`NO_NEIGHBOUR`].
    neighbours: Vec<[u32; 3]>,
    /// Angle-weighted pseudo-normal of each vertex (not normalised); zero on an open edge.
    vertex_normals: Vec<Vector3>,
    closed: bool,
}

fn to_glam(p: &Point3) -> GVec {
    GVec::new(p.x, p.y, p.z)
}
fn from_glam(v: GVec) -> Point3 {
    Point3::new(v.x, v.y, v.z)
}

impl MeshDistance {
    /// Builds the index (BVH, normals, edge adjacency) of `mesh`.
    pub fn new(mesh: &TriMesh) -> Result<MeshDistance, DistanceError> {
        let n_tri = mesh.triangles().len();
        if n_tri >= NO_NEIGHBOUR as usize {
            return Err(DistanceError::TooManyTriangles(n_tri));
        }
        let face_normals: Vec<Vector3> = (0..n_tri).map(|t| mesh.normal(t)).collect();
        let (neighbours, closed) = edge_neighbours(mesh.triangles());

        // vertices on an open edge get no pseudo-normal (face normal fallback)
        let n_vert = mesh.vertices().len();
        let mut on_open_edge = vec![false; n_vert];
        for (tri, nb) in mesh.triangles().iter().zip(&neighbours) {
            for e in 0..3 {
                if nb[e] == NO_NEIGHBOUR {
                    on_open_edge[tri[e] as usize] = true;
                    on_open_edge[tri[(e + 1) % 3] as usize] = true;
                }
            }
        }
        let mut vertex_normals = mesh.angle_weighted_normals(&face_normals);
        for (n, open) in vertex_normals.iter_mut().zip(&on_open_edge) {
            if *open {
                *n = Vector3::zeros();
            }
        }

        let vertices = mesh.vertices().iter().map(to_glam).collect();
        let parry = ParryMesh::new(vertices, mesh.triangles().to_vec())
            .map_err(|e| DistanceError::Build(e.to_string()))?;
        Ok(MeshDistance {
            mesh: parry,
            face_normals,
            neighbours,
            vertex_normals,
            closed,
        })
    }

    /// Whether every edge has exactly one oppositely oriented partner (then every sign is
    /// that of the angle-weighted pseudo-normal).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// The corners of triangle `t` (mesh frame, mm), e.g. to sample the surface; panics if
    /// `t` is not below [`Self::triangle_count`].
    pub fn triangle_corners(&self, t: usize) -> [Point3; 3] {
        let idx = self.mesh.indices()[t];
        let v = self.mesh.vertices();
        idx.map(|i| {
            let g = v[i as usize];
            Point3::new(g.x, g.y, g.z)
        })
    }

    pub fn triangle_count(&self) -> usize {
        self.face_normals.len()
    }

    /// The closest point of the surface to `p` (mesh frame, mm), with the signed distance.
    pub fn closest(&self, p: &Point3) -> Closest {
        self.closest_from(p, None)
    }

    /// [`MeshDistance::closest`] of `p`, the search bounded by the distance to triangle
    /// `hint` (the closest triangle of a nearby query, e.g. the same point one ICP iteration
    /// earlier): the same closest point, triangle and sign bit for bit, found visiting fewer
    /// nodes. An index out of range is no hint.
    ///
    /// Why the same: the hierarchy is searched depth first, nearer child first (an order that
    /// does not depend on the bound), and a triangle replaces the best only when strictly
    /// nearer, so the answer is the first triangle at the least distance in that order. A
    /// bound above the least distance only prunes boxes farther than the bound, whose
    /// triangles are farther too; both searches make the same decisions about every box and
    /// triangle nearer than that. The hint's distance is widened by [`HINT_MARGIN`], so that
    /// rounding (a box's distance against its triangle's, 10⁻¹⁴ mm) cannot tell them apart.
    pub fn closest_near(&self, p: &Point3, hint: u32) -> Closest {
        self.closest_from(p, Some(hint))
    }

    fn closest_from(&self, p: &Point3, hint: Option<u32>) -> Closest {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return Closest {
                point: *p,
                triangle: 0,
                normal: self.face_normals[0],
                signed_distance: f64::NAN,
            };
        }
        let g = to_glam(p);
        let bounded = hint
            .filter(|&t| (t as usize) < self.triangle_count())
            .and_then(|t| {
                let (proj, _) = self
                    .mesh
                    .triangle(t)
                    .project_local_point_and_get_location(g, false);
                let bound = (proj.point - g).length();
                self.mesh
                    .project_local_point_and_get_location_with_max_dist(
                        g,
                        false,
                        bound + HINT_MARGIN * (1.0 + bound),
                    )
            });
        let (proj, (tri, location)) =
            bounded.unwrap_or_else(|| self.mesh.project_local_point_and_get_location(g, false));
        let q = from_glam(proj.point);
        let t = tri as usize;
        let face = self.face_normals[t];
        let pseudo = match location {
            TrianglePointLocation::OnEdge(e, _) => {
                // parry's edge 2 is AC, which is our edge CA
                let nb = self.neighbours[t][(e as usize).min(2)];
                if nb == NO_NEIGHBOUR {
                    face
                } else {
                    face + self.face_normals[nb as usize]
                }
            }
            TrianglePointLocation::OnVertex(c) => {
                let v = self.mesh.indices()[t][(c as usize).min(2)] as usize;
                let n = self.vertex_normals[v];
                if n == Vector3::zeros() {
                    face
                } else {
                    n
                }
            }
            TrianglePointLocation::OnFace(..) | TrianglePointLocation::OnSolid => face,
        };
        let d = p - q;
        let dist = d.norm();
        Closest {
            point: q,
            triangle: tri,
            normal: face,
            signed_distance: if d.dot(&pseudo) < 0.0 { -dist } else { dist },
        }
    }

    /// [`MeshDistance::closest`] of every point, in parallel; the result does not depend on
    /// the thread count.
    pub fn closest_batch(&self, pts: &[Point3]) -> Vec<Closest> {
        pts.par_iter()
            .with_min_len(QUERY_CHUNK)
            .map(|p| self.closest(p))
            .collect()
    }

    /// [`MeshDistance::closest_near`] of every point with its hint, in parallel; the same
    /// as [`MeshDistance::closest_batch`] bit for bit. Panics if the lengths differ.
    pub fn closest_batch_near(&self, pts: &[Point3], hints: &[u32]) -> Vec<Closest> {
        assert_eq!(pts.len(), hints.len(), "one hint per point");
        pts.par_iter()
            .zip(hints)
            .with_min_len(QUERY_CHUNK)
            .map(|(p, &h)| self.closest_near(p, h))
            .collect()
    }

    /// The first hit of the ray `origin + s · dir/|dir|`, `0 ≤ s ≤ max_toi` (mm), on either
    /// side of the surface. None for a zero or non-finite direction.
    pub fn ray_cast(&self, origin: &Point3, dir: &Vector3, max_toi: f64) -> Option<RayHit> {
        let len = dir.norm();
        if !(len > 0.0 && len.is_finite()) {
            return None;
        }
        let unit = dir / len;
        let ray = Ray::new(to_glam(origin), GVec::new(unit.x, unit.y, unit.z));
        let hit = self
            .mesh
            .cast_local_ray_and_get_normal(&ray, max_toi, false)?;
        let t = hit.subshape;
        let normal = *self.face_normals.get(t as usize)?;
        Some(RayHit {
            toi: hit.time_of_impact,
            point: origin + unit * hit.time_of_impact,
            triangle: t,
            normal,
        })
    }
}

/// For each triangle edge (0 = AB, 1 = BC, 2 = CA) the triangle across it: the one holding
/// the reversed edge when the undirected edge is used exactly twice, once in each direction.
/// Also whether that holds for every edge (a closed, consistently oriented surface).
fn edge_neighbours(triangles: &[[u32; 3]]) -> (Vec<[u32; 3]>, bool) {
    // (undirected key, triangle, local edge, forward) sorted by key: memory-light and
    // deterministic, unlike a hash map of a million edges
    let mut half: Vec<(u64, u32, u8, bool)> = Vec::with_capacity(3 * triangles.len());
    for (t, tri) in triangles.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (tri[e], tri[(e + 1) % 3]);
            let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
            half.push((key, t as u32, e as u8, a < b));
        }
    }
    half.sort_unstable();
    let mut neighbours = vec![[NO_NEIGHBOUR; 3]; triangles.len()];
    let mut closed = true;
    let mut i = 0;
    while i < half.len() {
        let mut j = i + 1;
        while j < half.len() && half[j].0 == half[i].0 {
            j += 1;
        }
        if j - i == 2 && half[i].3 != half[i + 1].3 {
            let (ka, kb) = (half[i], half[i + 1]);
            neighbours[ka.1 as usize][ka.2 as usize] = kb.1;
            neighbours[kb.1 as usize][kb.2 as usize] = ka.1;
        } else {
            closed = false;
        }
        i = j;
    }
    (neighbours, closed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cuboid;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A box as 12 outward-oriented triangles.
    fn box_mesh(c: &Cuboid) -> TriMesh {
        TriMesh::cuboid(c)
    }

    /// Exact signed distance to an axis-aligned box.
    fn box_signed_distance(c: &Cuboid, p: &Point3) -> f64 {
        let ctr = c.center();
        let e = c.extent();
        let q: Vec<f64> = (0..3).map(|a| (p[a] - ctr[a]).abs() - 0.5 * e[a]).collect();
        let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
        let inside = q[0].max(q[1]).max(q[2]).min(0.0);
        outside + inside
    }

    /// Closest point on triangle `abc` to `p` (Ericson, Real-Time Collision Detection §5.1.5),
    /// written independently of parry.
    fn closest_on_triangle(p: &Point3, a: &Point3, b: &Point3, c: &Point3) -> Point3 {
        let ab = b - a;
        let ac = c - a;
        let ap = p - a;
        let d1 = ab.dot(&ap);
        let d2 = ac.dot(&ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return *a;
        }
        let bp = p - b;
        let d3 = ab.dot(&bp);
        let d4 = ac.dot(&bp);
        if d3 >= 0.0 && d4 <= d3 {
            return *b;
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            return a + ab * (d1 / (d1 - d3));
        }
        let cp = p - c;
        let d5 = ab.dot(&cp);
        let d6 = ac.dot(&cp);
        if d6 >= 0.0 && d5 <= d6 {
            return *c;
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            return a + ac * (d2 / (d2 - d6));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
        }
        let denom = 1.0 / (va + vb + vc);
        a + ab * (vb * denom) + ac * (vc * denom)
    }

    fn brute_distance(mesh: &TriMesh, p: &Point3) -> f64 {
        (0..mesh.triangles().len())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                (p - closest_on_triangle(p, &a, &b, &c)).norm()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Generalised winding number (Van Oosterom–Strackee solid angles / 4π): ≈ 1 inside a
    /// closed outward mesh, ≈ 0 outside.
    fn winding_number(mesh: &TriMesh, p: &Point3) -> f64 {
        let mut omega = 0.0;
        for t in 0..mesh.triangles().len() {
            let [a, b, c] = mesh.triangle(t);
            let (a, b, c) = (a - p, b - p, c - p);
            let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
            let num = a.dot(&b.cross(&c));
            let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
            omega += 2.0 * num.atan2(den);
        }
        omega / (4.0 * std::f64::consts::PI)
    }

    /// A refined box with every vertex moved by a smooth bump (its Jacobian stays below 1,
    /// so the surface cannot fold) plus a small random jitter: a closed mesh without symmetry.
    fn displaced_box(seed: u64) -> TriMesh {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = Cuboid::new([0.0, 0.0, 0.0], [12.0, 6.0, 4.0]).unwrap();
        let refined = box_mesh(&c).refined_uniform(1.5);
        let bump = |p: &Point3, a: f64| {
            0.3 * ((p.x * 0.7 + a).sin() * (p.y * 0.9).cos() + (p.z * 1.1).sin()) / 2.0
        };
        let verts: Vec<Point3> = refined
            .vertices()
            .iter()
            .map(|p| {
                p + Vector3::new(bump(p, 0.0), bump(p, 1.0), bump(p, 2.0))
                    + Vector3::new(
                        rng.random_range(-0.06..0.06),
                        rng.random_range(-0.06..0.06),
                        rng.random_range(-0.06..0.06),
                    )
            })
            .collect();
        TriMesh::new(verts, refined.triangles().to_vec()).unwrap()
    }

    fn random_point(rng: &mut ChaCha8Rng, c: &Cuboid, margin: f64) -> Point3 {
        Point3::new(
            rng.random_range(c.min[0] - margin..c.max[0] + margin),
            rng.random_range(c.min[1] - margin..c.max[1] + margin),
            rng.random_range(c.min[2] - margin..c.max[2] + margin),
        )
    }

    /// A point near the surface: a random vertex or edge point of a random triangle, pushed
    /// a little along a random direction — exercises the edges and corners.
    fn near_surface_point(rng: &mut ChaCha8Rng, mesh: &TriMesh) -> Point3 {
        let t = rng.random_range(0..mesh.triangles().len());
        let [a, b, c] = mesh.triangle(t);
        let s: f64 = rng.random_range(0.0..1.0);
        let base = match rng.random_range(0..3) {
            0 => a,
            1 => a + (b - a) * s,
            _ => a + (b - a) * s + (c - a) * (rng.random_range(0.0..1.0) * (1.0 - s)),
        };
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        base + dir * rng.random_range(0.0..0.4)
    }

    fn check_against_brute_force(mesh: &TriMesh, seed: u64, n: usize) {
        let md = MeshDistance::new(mesh).unwrap();
        assert!(md.is_closed(), "seed {seed}: test mesh must be closed");
        let bbox = mesh.bounding_box();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for i in 0..n {
            let p = match i % 3 {
                0 => near_surface_point(&mut rng, mesh),
                1 => random_point(&mut rng, &bbox, 1.0),
                _ => random_point(&mut rng, &bbox, 40.0),
            };
            let c = md.closest(&p);
            let brute = brute_distance(mesh, &p);
            assert!(
                (c.signed_distance.abs() - brute).abs() < 1e-9,
                "seed {seed} point {i} {p}: |{}| vs brute force {brute}",
                c.signed_distance
            );
            // the reported point lies on the reported triangle, at the reported distance
            let [a, b, cc] = mesh.triangle(c.triangle as usize);
            let on = closest_on_triangle(&c.point, &a, &b, &cc);
            assert!((on - c.point).norm() < 1e-9, "seed {seed} point {i}");
            assert!(((p - c.point).norm() - brute).abs() < 1e-9, "seed {seed}");
            assert!((c.normal - mesh.normal(c.triangle as usize)).norm() < 1e-15);
            if brute > 1e-6 {
                let w = winding_number(mesh, &p);
                let inside = w > 0.5;
                assert!(
                    (w - w.round()).abs() < 1e-6,
                    "seed {seed}: winding number {w}"
                );
                assert_eq!(
                    c.signed_distance < 0.0,
                    inside,
                    "seed {seed} point {i} {p}: signed distance {} but winding number {w}",
                    c.signed_distance
                );
            }
        }
    }

    #[test]
    fn closest_points_match_brute_force_on_a_refined_box() {
        let c = Cuboid::new([-3.0, 1.0, 0.5], [9.0, 5.0, 3.5]).unwrap();
        let mesh = box_mesh(&c).refined_uniform(1.0);
        check_against_brute_force(&mesh, 11, 1500);
    }

    #[test]
    fn closest_points_and_signs_match_brute_force_on_a_displaced_box() {
        for seed in [21, 22] {
            let mesh = displaced_box(seed);
            assert!(mesh.is_closed());
            check_against_brute_force(&mesh, seed, 1500);
        }
    }

    #[test]
    fn signs_match_an_analytic_box_at_faces_edges_and_corners() {
        let seed = 31;
        let c = Cuboid::new([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for mesh in [box_mesh(&c), box_mesh(&c).refined_uniform(4.0)] {
            let md = MeshDistance::new(&mesh).unwrap();
            let corners = c.corners();
            for i in 0..6000 {
                let p = match i % 3 {
                    // around a corner: every octant of it
                    0 => {
                        corners[rng.random_range(0..8)]
                            + Vector3::new(
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                            )
                    }
                    // around an edge
                    1 => {
                        let mut p = corners[rng.random_range(0..8)];
                        let a = rng.random_range(0..3);
                        p[a] = rng.random_range(c.min[a]..c.max[a]);
                        for b in 0..3 {
                            if b != a {
                                p[b] += rng.random_range(-1.0..1.0);
                            }
                        }
                        p
                    }
                    _ => random_point(&mut rng, &c, 5.0),
                };
                let want = box_signed_distance(&c, &p);
                let got = md.closest(&p).signed_distance;
                assert!(
                    (got - want).abs() < 1e-9,
                    "seed {seed} point {i} {p}: {got} vs analytic {want}"
                );
            }
            // exactly on the diagonal of an edge and a corner
            let p = Point3::new(-1.0, -1.0, 4.0);
            assert!((md.closest(&p).signed_distance - 2f64.sqrt()).abs() < 1e-12);
            let p = Point3::new(96.0, 21.0, 9.0);
            assert!((md.closest(&p).signed_distance - 3f64.sqrt()).abs() < 1e-12);
            let p = Point3::new(0.5, 0.5, 0.5);
            assert!((md.closest(&p).signed_distance + 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn an_open_mesh_is_signed_by_the_face_normal() {
        // a 2×2 square at z = 0 facing +Z
        let v = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
            Point3::new(0.0, 2.0, 0.0),
            Point3::new(2.0, 2.0, 0.0),
        ];
        let mesh = TriMesh::new(v, vec![[0, 1, 2], [1, 3, 2]]).unwrap();
        let md = MeshDistance::new(&mesh).unwrap();
        assert!(!md.is_closed());
        let c = md.closest(&Point3::new(1.0, 1.0, 0.3));
        assert!((c.signed_distance - 0.3).abs() < 1e-12);
        assert!((c.normal - Vector3::z()).norm() < 1e-15);
        assert!((md.closest(&Point3::new(0.5, 1.0, -0.2)).signed_distance + 0.2).abs() < 1e-12);
        // beyond the boundary edge and corner: the face normal still decides
        let c = md.closest(&Point3::new(-1.0, 1.0, 1.0));
        assert!((c.signed_distance - 2f64.sqrt()).abs() < 1e-12);
        let c = md.closest(&Point3::new(3.0, 3.0, -1.0));
        assert!((c.signed_distance + 3f64.sqrt()).abs() < 1e-12);
        assert!(md
            .closest(&Point3::new(f64::NAN, 0.0, 0.0))
            .signed_distance
            .is_nan());
    }

    /// The hinted search against the unbounded one, bit for bit: on a box (axis-aligned
    /// edges on the triangles' own boxes, ties between the faces at every edge and corner)
    /// and the displaced box, points near and far, hints that are the answer, a neighbour,
    /// any triangle, or out of range.
    #[test]
    fn hinted_queries_equal_unbounded_ones_bit_for_bit() {
        let c = Cuboid::new([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        for mesh in [box_mesh(&c).refined_uniform(4.0), displaced_box(43)] {
            let md = MeshDistance::new(&mesh).unwrap();
            let bbox = mesh.bounding_box();
            let n_tri = mesh.triangles().len() as u32;
            let pts: Vec<Point3> = (0..6000)
                .map(|i| match i % 3 {
                    0 => near_surface_point(&mut rng, &mesh),
                    1 => random_point(&mut rng, &bbox, 1.0),
                    _ => random_point(&mut rng, &bbox, 30.0),
                })
                .collect();
            let exact = md.closest_batch(&pts);
            let hints: Vec<u32> = exact
                .iter()
                .map(|e| match rng.random_range(0..4) {
                    0 => e.triangle,
                    1 => md.neighbours[e.triangle as usize][rng.random_range(0..3)],
                    2 => rng.random_range(0..n_tri),
                    _ => n_tri + 7,
                })
                .collect();
            let hinted = md.closest_batch_near(&pts, &hints);
            for (i, (h, e)) in hinted.iter().zip(&exact).enumerate() {
                assert_eq!(h, e, "point {i} {}, hint {}", pts[i], hints[i]);
            }
        }
    }

    #[test]
    fn batch_equals_single_queries_bit_for_bit() {
        let mesh = displaced_box(41);
        let md = MeshDistance::new(&mesh).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let bbox = mesh.bounding_box();
        let pts: Vec<Point3> = (0..5000)
            .map(|_| random_point(&mut rng, &bbox, 3.0))
            .collect();
        let batch = md.closest_batch(&pts);
        assert_eq!(batch.len(), pts.len());
        for (p, c) in pts.iter().zip(&batch) {
            assert_eq!(*c, md.closest(p));
        }
    }

    #[test]
    fn rays_hit_an_analytic_box_first() {
        let seed = 51;
        let c = Cuboid::new([0.0, 0.0, 0.0], [10.0, 4.0, 2.0]).unwrap();
        let mesh = box_mesh(&c).refined_uniform(0.7);
        let md = MeshDistance::new(&mesh).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut hits = 0;
        for i in 0..3000 {
            let o = random_point(&mut rng, &c, 20.0);
            let target = random_point(&mut rng, &c, 2.0);
            let dir = (target - o) * rng.random_range(0.1..10.0);
            // slab intersection of the ray with the box
            let u = dir.normalize();
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                let (lo, hi) = ((c.min[a] - o[a]) / u[a], (c.max[a] - o[a]) / u[a]);
                t0 = t0.max(lo.min(hi));
                t1 = t1.min(lo.max(hi));
            }
            let want = (t0 <= t1).then_some(if c.contains(&o) { t1 } else { t0 });
            match (md.ray_cast(&o, &dir, 100.0), want) {
                (Some(h), Some(w)) => {
                    hits += 1;
                    assert!(
                        (h.toi - w).abs() < 1e-9,
                        "seed {seed} ray {i}: {} vs {w}",
                        h.toi
                    );
                    assert!((h.point - (o + u * w)).norm() < 1e-9);
                    assert_eq!(h.normal, mesh.normal(h.triangle as usize));
                    // the normal is that of the box face the point lies on
                    let face_axis = (0..3)
                        .find(|&a| h.normal[a].abs() > 0.999)
                        .expect("axis-aligned normal");
                    let on = if h.normal[face_axis] > 0.0 {
                        c.max[face_axis]
                    } else {
                        c.min[face_axis]
                    };
                    assert!((h.point[face_axis] - on).abs() < 1e-9);
                }
                (None, None) => {}
                (got, want) => {
                    // grazing rays through an edge may go either way
                    let graze = (t1 - t0).abs() < 1e-9;
                    assert!(graze, "seed {seed} ray {i} from {o}: {got:?} vs {want:?}");
                }
            }
        }
        assert!(hits > 1000, "seed {seed}: only {hits} hits");
        // max_toi is respected, and a zero direction hits nothing
        let o = Point3::new(5.0, 2.0, 12.0);
        let down = Vector3::new(0.0, 0.0, -3.0);
        assert!((md.ray_cast(&o, &down, 100.0).unwrap().toi - 10.0).abs() < 1e-12);
        assert!(md.ray_cast(&o, &down, 9.9).is_none());
        assert!(md.ray_cast(&o, &Vector3::zeros(), 100.0).is_none());
    }

    #[test]
    fn twelve_and_a_million_triangles() {
        let seed = 61;
        let c = Cuboid::new([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap();
        let small = box_mesh(&c);
        assert_eq!(MeshDistance::new(&small).unwrap().triangle_count(), 12);
        // longest edge: the 95×20 diagonal; 12 n² ≈ 1e6 for n = 289
        let diag = (95.0f64.powi(2) + 20.0f64.powi(2)).sqrt();
        let big = small.refined_uniform(diag / 288.5);
        assert!(
            big.triangles().len() >= 1_000_000,
            "{}",
            big.triangles().len()
        );
        let md = MeshDistance::new(&big).unwrap();
        assert!(md.is_closed());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pts: Vec<Point3> = (0..4000).map(|_| random_point(&mut rng, &c, 3.0)).collect();
        for (p, r) in pts.iter().zip(md.closest_batch(&pts)) {
            let want = box_signed_distance(&c, p);
            assert!(
                (r.signed_distance - want).abs() < 1e-9,
                "seed {seed} {p}: {} vs {want}",
                r.signed_distance
            );
        }
    }
}
