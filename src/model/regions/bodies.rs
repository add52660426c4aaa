//! The bodies of a CAD mesh: its connected components (triangles that share a vertex),
//! numbered from 0 in the order of their first triangle in the file (INTERFACE.md,
//! "Regions"). Each body is a separate rigid part in the scans. CAD frame, mm.

use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::Cuboid;

/// One connected component of the CAD.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    pub index: usize,
    /// Its triangles' indices in the CAD, ascending.
    pub triangles: Vec<usize>,
    /// Its bounding box, CAD frame, mm.
    pub bounds: Cuboid,
}

impl Body {
    /// The body as a mesh of its own (vertices renumbered in order of first use).
    pub fn mesh(&self, cad: &TriMesh) -> Result<TriMesh, MeshError> {
        let mut map = vec![u32::MAX; cad.vertices().len()];
        let mut vertices = Vec::new();
        let mut triangles = Vec::with_capacity(self.triangles.len());
        for &t in &self.triangles {
            let tri = cad.triangles()[t].map(|v| {
                let slot = &mut map[v as usize];
                if *slot == u32::MAX {
                    *slot = vertices.len() as u32;
                    vertices.push(cad.vertices()[v as usize]);
                }
                *slot
            });
            triangles.push(tri);
        }
        TriMesh::new(vertices, triangles)
    }
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// The bodies of `cad`, numbered by their first triangle.
pub fn bodies(cad: &TriMesh) -> Vec<Body> {
    let nv = cad.vertices().len();
    let mut parent: Vec<usize> = (0..nv).collect();
    for tri in cad.triangles() {
        for &v in &tri[1..] {
            let (a, b) = (
                find(&mut parent, tri[0] as usize),
                find(&mut parent, v as usize),
            );
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut body_of_root: Vec<usize> = vec![usize::MAX; nv];
    let mut out: Vec<Body> = Vec::new();
    for (t, tri) in cad.triangles().iter().enumerate() {
        let root = find(&mut parent, tri[0] as usize);
        let b = if body_of_root[root] == usize::MAX {
            body_of_root[root] = out.len();
            out.push(Body {
                index: out.len(),
                triangles: Vec::new(),
                bounds: Cuboid {
                    min: [f64::INFINITY; 3],
                    max: [f64::NEG_INFINITY; 3],
                },
            });
            out.len() - 1
        } else {
            body_of_root[root]
        };
        let body = &mut out[b];
        body.triangles.push(t);
        for p in cad.triangle(t) {
            for a in 0..3 {
                body.bounds.min[a] = body.bounds.min[a].min(p[a]);
                body.bounds.max[a] = body.bounds.max[a].max(p[a]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point3;

    /// Boxes in one mesh, vertices appended per box (as an STL exports them).
    pub(crate) fn boxes(cs: &[Cuboid]) -> TriMesh {
        let mut v: Vec<Point3> = Vec::new();
        let mut t: Vec<[u32; 3]> = Vec::new();
        for c in cs {
            let m = TriMesh::cuboid(c);
            let off = v.len() as u32;
            v.extend_from_slice(m.vertices());
            t.extend(m.triangles().iter().map(|tri| tri.map(|i| i + off)));
        }
        TriMesh::new(v, t).unwrap()
    }

    fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
        Cuboid { min, max }
    }

    #[test]
    fn separate_boxes_are_bodies_in_file_order_with_their_bounds() {
        let cs = [
            c([10.0, 0.0, 0.0], [20.0, 5.0, 5.0]),
            c([0.0, 0.0, 0.0], [5.0, 5.0, 5.0]),
            c([30.0, 0.0, 0.0], [40.0, 8.0, 2.0]),
        ];
        let m = boxes(&cs);
        let b = bodies(&m);
        assert_eq!(b.len(), 3);
        for (i, body) in b.iter().enumerate() {
            assert_eq!(body.index, i);
            assert_eq!(body.bounds, cs[i]);
            assert_eq!(body.triangles, (12 * i..12 * i + 12).collect::<Vec<_>>());
            let sub = body.mesh(&m).unwrap();
            assert!(sub.is_closed());
            let e = cs[i].extent();
            assert!((sub.signed_volume() - e[0] * e[1] * e[2]).abs() < 1e-9);
        }
    }

    #[test]
    fn interleaved_triangles_and_one_ring_are_one_body_each() {
        // the frame reference part is one body
        let frame = crate::model::parts::reference_part("frame").unwrap();
        assert_eq!(bodies(&frame).len(), 1);
        // two boxes whose triangles alternate in the file: the body of triangle 0 is body 0
        let m = boxes(&[
            c([0.0; 3], [1.0, 1.0, 1.0]),
            c([5.0, 0.0, 0.0], [6.0, 1.0, 1.0]),
        ]);
        let order: Vec<usize> = (0..12).flat_map(|i| [12 + i, i]).collect();
        let tris: Vec<[u32; 3]> = order.iter().map(|&t| m.triangles()[t]).collect();
        let mixed = TriMesh::new(m.vertices().to_vec(), tris).unwrap();
        let b = bodies(&mixed);
        assert_eq!(b.len(), 2);
        assert_eq!(b[0].bounds.min[0], 5.0, "triangle 0 is the second box's");
        assert_eq!(b[0].triangles, (0..24).step_by(2).collect::<Vec<_>>());
        assert_eq!(b[1].triangles, (1..24).step_by(2).collect::<Vec<_>>());
    }
}
