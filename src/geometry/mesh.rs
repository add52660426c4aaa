//! A validated triangle mesh (the nominal CAD or a warped copy of it), in mm.
//!
//! A [`TriMesh`] that exists is valid: every coordinate is finite, every index is in range
//! and no triangle is degenerate (zero area, or two equal corners). Errors carry the index of
//! the offending triangle or vertex.

use std::collections::HashMap;

use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// Why a mesh is not valid.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MeshError {
    #[error("the mesh has no triangles")]
    Empty,
    #[error("vertex {index} has a non-finite coordinate ({x}, {y}, {z})")]
    NonFiniteVertex {
        index: usize,
        x: f64,
        y: f64,
        z: f64,
    },
    #[error("triangle {triangle} refers to vertex {vertex}, but there are only {count} vertices")]
    IndexOutOfRange {
        triangle: usize,
        vertex: u32,
        count: usize,
    },
    #[error("triangle {triangle} is degenerate (area {area:.3e} mm²)")]
    Degenerate { triangle: usize, area: f64 },
}

/// An indexed triangle mesh; triangles are counter-clockwise seen from outside.
#[derive(Clone, Debug, PartialEq)]
pub struct TriMesh {
    vertices: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
}

/// Smallest area (mm²) of a triangle that is not degenerate: a micrometre-wide sliver on a
/// part of decimetres is still a triangle, a collapsed one is not.
pub const MIN_TRIANGLE_AREA: f64 = 1e-12;

/// The 12 outward-oriented triangles of a box over [`Cuboid::corners`] (x fastest).
pub const CUBOID_TRIANGLES: [[u32; 3]; 12] = [
    [0, 2, 1],
    [1, 2, 3],
    [4, 5, 6],
    [5, 7, 6],
    [0, 1, 4],
    [1, 5, 4],
    [2, 6, 3],
    [3, 6, 7],
    [0, 4, 2],
    [2, 4, 6],
    [1, 3, 5],
    [3, 7, 5],
];

impl TriMesh {
    /// A closed, outward-oriented box of 12 triangles, as a CAD system exports it.
    pub fn cuboid(c: &Cuboid) -> TriMesh {
        TriMesh {
            vertices: c.corners().to_vec(),
            triangles: CUBOID_TRIANGLES.to_vec(),
        }
    }

    // `!(area > MIN)` on purpose: a NaN area is degenerate too
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn new(vertices: Vec<Point3>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        if triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        for (index, v) in vertices.iter().enumerate() {
            if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                return Err(MeshError::NonFiniteVertex {
                    index,
                    x: v.x,
                    y: v.y,
                    z: v.z,
                });
            }
        }
        for (t, tri) in triangles.iter().enumerate() {
            for &v in tri {
                if v as usize >= vertices.len() {
                    return Err(MeshError::IndexOutOfRange {
                        triangle: t,
                        vertex: v,
                        count: vertices.len(),
                    });
                }
            }
            let area = triangle_area(&vertices, tri);
            if tri[0] == tri[1]
                || tri[1] == tri[2]
                || tri[0] == tri[2]
                || !(area > MIN_TRIANGLE_AREA)
            {
                return Err(MeshError::Degenerate { triangle: t, area });
            }
        }
        Ok(TriMesh {
            vertices,
            triangles,
        })
    }

    /// Builds an indexed mesh from separate triangles, welding corners with bit-identical
    /// coordinates, and dropping degenerate triangles. Returns the mesh and how many
    /// triangles were dropped.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // a NaN area is degenerate too
    pub fn from_soup(soup: &[[Point3; 3]]) -> Result<(Self, usize), MeshError> {
        let mut index: HashMap<[u64; 3], u32> = HashMap::new();
        let mut vertices = Vec::new();
        let mut triangles = Vec::with_capacity(soup.len());
        let mut dropped = 0;
        for (t, tri) in soup.iter().enumerate() {
            let mut ids = [0u32; 3];
            for (c, p) in tri.iter().enumerate() {
                if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                    return Err(MeshError::NonFiniteVertex {
                        index: 3 * t + c,
                        x: p.x,
                        y: p.y,
                        z: p.z,
                    });
                }
                // +0.0 and −0.0 are the same corner
                let key = [
                    (p.x + 0.0).to_bits(),
                    (p.y + 0.0).to_bits(),
                    (p.z + 0.0).to_bits(),
                ];
                ids[c] = *index.entry(key).or_insert_with(|| {
                    vertices.push(*p);
                    (vertices.len() - 1) as u32
                });
            }
            if ids[0] == ids[1]
                || ids[1] == ids[2]
                || ids[0] == ids[2]
                || !(triangle_area(&vertices, &ids) > MIN_TRIANGLE_AREA)
            {
                dropped += 1;
                continue;
            }
            triangles.push(ids);
        }
        Ok((TriMesh::new(vertices, triangles)?, dropped))
    }

    pub fn vertices(&self) -> &[Point3] {
        &self.vertices
    }
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    pub fn triangle(&self, t: usize) -> [Point3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.vertices[a as usize],
            self.vertices[b as usize],
            self.vertices[c as usize],
        ]
    }
    /// Unit outward normal of triangle `t` (from its winding).
    pub fn normal(&self, t: usize) -> Vector3 {
        let [a, b, c] = self.triangle(t);
        (b - a).cross(&(c - a)).normalize()
    }
    /// Per vertex, the sum of its triangles' unit normals weighted by their angle at it
    /// (Bærentzen & Aanæs's pseudo-normal, not normalised; [`super::distance`] signs by it).
    pub fn angle_weighted_normals(&self, face_normals: &[Vector3]) -> Vec<Vector3> {
        let mut normals = vec![Vector3::zeros(); self.vertices.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let corners = self.triangle(t);
            for c in 0..3 {
                let p = corners[c];
                let e1 = corners[(c + 1) % 3] - p;
                let e2 = corners[(c + 2) % 3] - p;
                normals[tri[c] as usize] += face_normals[t] * e1.angle(&e2);
            }
        }
        normals
    }
    /// Unit normal of each vertex: the angle-weighted pseudo-normal normalised (on a face,
    /// the face's normal; on an edge of a box, the bisector). Zero where it vanishes.
    pub fn vertex_normals(&self) -> Vec<Vector3> {
        let faces: Vec<Vector3> = (0..self.triangles.len()).map(|t| self.normal(t)).collect();
        let mut normals = self.angle_weighted_normals(&faces);
        for n in &mut normals {
            *n = n.try_normalize(1e-12).unwrap_or_else(Vector3::zeros);
        }
        normals
    }
    pub fn area(&self, t: usize) -> f64 {
        triangle_area(&self.vertices, &self.triangles[t])
    }
    pub fn total_area(&self) -> f64 {
        (0..self.triangles.len()).map(|t| self.area(t)).sum()
    }
    pub fn bounding_box(&self) -> Cuboid {
        Cuboid::bounding(&self.vertices).expect("a valid mesh has vertices")
    }

    /// Closed and consistently oriented: every directed edge appears once and its reverse
    /// once (every edge shared by exactly two triangles, in opposite directions).
    pub fn is_closed(&self) -> bool {
        self.open_edge_count() == 0
    }

    /// Directed edges without exactly one opposite partner (0 for a closed mesh).
    pub fn open_edge_count(&self) -> usize {
        let mut directed: HashMap<(u32, u32), i32> =
            HashMap::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            for e in 0..3 {
                *directed.entry((t[e], t[(e + 1) % 3])).or_insert(0) += 1;
            }
        }
        directed
            .iter()
            .filter(|((a, b), n)| **n != 1 || directed.get(&(*b, *a)).copied() != Some(1))
            .count()
    }

    /// Signed volume (positive for an outward-oriented closed mesh), mm³.
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle(t);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    /// The mesh with every vertex mapped by `f` (topology kept). Fails if the map makes a
    /// triangle degenerate or a coordinate non-finite.
    pub fn map_vertices(&self, f: impl Fn(&Point3) -> Point3) -> Result<TriMesh, MeshError> {
        TriMesh::new(
            self.vertices.iter().map(f).collect(),
            self.triangles.clone(),
        )
    }

    pub fn transformed(&self, iso: &Isometry3) -> TriMesh {
        TriMesh {
            vertices: self.vertices.iter().map(|p| iso * p).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// A mesh whose triangles are each split into `n²` equal triangles, with `n` chosen so
    /// that no edge is longer than `max_edge` (mm). One `n` for the whole mesh keeps it
    /// crack-free: a shared edge is split at the same points for both its triangles. For
    /// meshes made in code (tests, benches): `n` comes from the longest edge, so a CAD export
    /// of long slivers would make billions of triangles. A CAD goes through
    /// [`crate::geometry::refine::split_to_edge`], which counts before it allocates.
    pub fn refined_uniform(&self, max_edge: f64) -> TriMesh {
        let longest = (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle(t);
                (b - a).norm().max((c - b).norm()).max((a - c).norm())
            })
            .fold(0.0, f64::max);
        let n = ((longest / max_edge).ceil() as usize).max(1);
        let mut vertices = self.vertices.clone();
        let mut edge_points: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
        let mut triangles = Vec::with_capacity(self.triangles.len() * n * n);
        // row i of the barycentric grid holds n + 1 − i points
        let idx = |i: usize, j: usize| -> usize { i * (n + 1) - i * i.saturating_sub(1) / 2 + j };
        let mut grid = vec![0u32; (n + 1) * (n + 2) / 2];
        for tri in &self.triangles {
            for i in 0..=n {
                for j in 0..=(n - i) {
                    grid[idx(i, j)] = grid_vertex(&mut vertices, &mut edge_points, tri, n, i, j);
                }
            }
            for i in 0..n {
                for j in 0..(n - i) {
                    let p = grid[idx(i, j)];
                    let q = grid[idx(i, j + 1)];
                    let r = grid[idx(i + 1, j)];
                    triangles.push([p, q, r]);
                    if j + 1 < n - i {
                        let s = grid[idx(i + 1, j + 1)];
                        triangles.push([q, s, r]);
                    }
                }
            }
        }
        TriMesh {
            vertices,
            triangles,
        }
    }
}

/// The vertex at barycentric grid point `(i, j)` of triangle `tri = [a, b, c]`:
/// `p = ((n−i−j) a + j b + i c) / n`. Corners are the triangle's own vertices; edge points
/// are shared with the neighbour through `edge_points`.
fn grid_vertex(
    vertices: &mut Vec<Point3>,
    edge_points: &mut HashMap<(u32, u32), Vec<u32>>,
    tri: &[u32; 3],
    n: usize,
    i: usize,
    j: usize,
) -> u32 {
    let [a, b, c] = *tri;
    let k = n - i - j;
    if j == n {
        return b;
    }
    if i == n {
        return c;
    }
    if k == n {
        return a;
    }
    // on an edge: the point at u + t/n (v − u)
    let on_edge = if i == 0 {
        Some((a, b, j))
    } else if j == 0 {
        Some((a, c, i))
    } else if k == 0 {
        Some((b, c, i))
    } else {
        None
    };
    match on_edge {
        Some((u, v, t)) => {
            let (lo, hi, tt) = if u < v { (u, v, t) } else { (v, u, n - t) };
            let pts = edge_points.entry((lo, hi)).or_insert_with(|| {
                let (pl, ph) = (vertices[lo as usize], vertices[hi as usize]);
                (1..n)
                    .map(|s| {
                        vertices.push(pl + (ph - pl) * (s as f64 / n as f64));
                        (vertices.len() - 1) as u32
                    })
                    .collect()
            });
            pts[tt - 1]
        }
        None => {
            let (pa, pb, pc) = (
                vertices[a as usize],
                vertices[b as usize],
                vertices[c as usize],
            );
            let p = Point3::from(
                (pa.coords * k as f64 + pb.coords * j as f64 + pc.coords * i as f64) / n as f64,
            );
            vertices.push(p);
            (vertices.len() - 1) as u32
        }
    }
}

fn triangle_area(vertices: &[Point3], t: &[u32; 3]) -> f64 {
    let a = vertices[t[0] as usize];
    let b = vertices[t[1] as usize];
    let c = vertices[t[2] as usize];
    0.5 * (b - a).cross(&(c - a)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn unit_box() -> TriMesh {
        let v = Cuboid::new([0.0; 3], [2.0, 1.0, 1.0])
            .unwrap()
            .corners()
            .to_vec();
        // corners x fastest: 0=(0,0,0) 1=(x) 2=(y) 3=(xy) 4=(z) 5=(xz) 6=(yz) 7=(xyz)
        let t = vec![
            [0, 2, 1],
            [1, 2, 3], // bottom (−Z)
            [4, 5, 6],
            [5, 7, 6], // top (+Z)
            [0, 1, 4],
            [1, 5, 4], // −Y
            [2, 6, 3],
            [3, 6, 7], // +Y
            [0, 4, 2],
            [2, 4, 6], // −X
            [1, 3, 5],
            [3, 7, 5], // +X
        ];
        TriMesh::new(v, t).unwrap()
    }

    #[test]
    fn a_box_is_closed_with_positive_volume() {
        let m = unit_box();
        assert!(m.is_closed());
        assert!((m.signed_volume() - 2.0).abs() < 1e-12);
        assert!((m.total_area() - 10.0).abs() < 1e-12);
        let mut t = m.triangles().to_vec();
        t.pop();
        let open = TriMesh::new(m.vertices().to_vec(), t).unwrap();
        assert!(!open.is_closed());
        let mut t = m.triangles().to_vec();
        t[0] = [0, 1, 2]; // flipped
        assert!(!TriMesh::new(m.vertices().to_vec(), t).unwrap().is_closed());
    }

    #[test]
    fn invalid_meshes_are_rejected_with_the_index() {
        let m = unit_box();
        let mut t = m.triangles().to_vec();
        t[3] = [0, 0, 1];
        assert_eq!(
            TriMesh::new(m.vertices().to_vec(), t).unwrap_err(),
            MeshError::Degenerate {
                triangle: 3,
                area: 0.0
            }
        );
        let mut v = m.vertices().to_vec();
        v[5].y = f64::NAN;
        assert!(matches!(
            TriMesh::new(v, m.triangles().to_vec()),
            Err(MeshError::NonFiniteVertex { index: 5, .. })
        ));
        let mut t = m.triangles().to_vec();
        t[7][1] = 99;
        assert!(matches!(
            TriMesh::new(m.vertices().to_vec(), t),
            Err(MeshError::IndexOutOfRange { triangle: 7, .. })
        ));
        assert_eq!(TriMesh::new(vec![], vec![]).unwrap_err(), MeshError::Empty);
    }

    #[test]
    fn soup_is_welded_and_degenerate_triangles_dropped() {
        let m = unit_box();
        let mut soup: Vec<[Point3; 3]> = (0..m.triangles().len()).map(|t| m.triangle(t)).collect();
        soup.push([
            Point3::origin(),
            Point3::origin(),
            Point3::new(2.0, 0.0, 0.0),
        ]);
        let (w, dropped) = TriMesh::from_soup(&soup).unwrap();
        assert_eq!(dropped, 1);
        assert_eq!(w.vertices().len(), 8);
        assert!(w.is_closed());
    }

    #[test]
    fn uniform_refinement_keeps_the_surface_closed() {
        let m = unit_box();
        let r = m.refined_uniform(0.3);
        let r = TriMesh::new(r.vertices().to_vec(), r.triangles().to_vec()).unwrap();
        assert!(r.is_closed());
        assert!((r.signed_volume() - 2.0).abs() < 1e-12);
        assert!((r.total_area() - 10.0).abs() < 1e-12);
        assert!(r.triangles().len() > 100);
        for t in 0..r.triangles().len() {
            let [a, b, c] = r.triangle(t);
            assert!(
                (b - a).norm() <= 0.3 * 1.5 && (c - b).norm() <= 0.45 && (a - c).norm() <= 0.45
            );
        }
    }
}
