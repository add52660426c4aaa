//! CAD meshes as exporters write them (issue 21, item 5): long thin slivers, faces
//! triangulated as fans from one corner, cylinders of 100:1 strips. Closed and outward
//! oriented; generated, so that every test and the bench build the same ones. CAD frame, mm.

use std::collections::HashMap;

use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Point3};

/// The box `min`–`max` with every face a fan from one corner over `n` points to an edge on
/// its two far edges (the six edges that touch neither the corner at `min` nor the one at
/// `max`): `12 n` triangles, the longest the diagonal of the largest face. A CAD system
/// that meshes a face with many boundary vertices exports it so.
pub fn fan_box(min: [f64; 3], max: [f64; 3], n: usize) -> TriMesh {
    let c = Cuboid::new(min, max).unwrap();
    let corners = c.corners();
    let mut vertices: Vec<Point3> = corners.to_vec();
    // corners x fastest: 0 = min, 7 = max; each face (apex, c1, c2, c3) counter-clockwise
    // seen from outside, its far edges c1–c2 and c2–c3
    let faces: [[usize; 4]; 6] = [
        [0, 2, 3, 1], // z = min
        [0, 1, 5, 4], // y = min
        [0, 4, 6, 2], // x = min
        [7, 5, 1, 3], // x = max
        [7, 3, 2, 6], // y = max
        [7, 6, 4, 5], // z = max
    ];
    let mut edge_points: HashMap<(usize, usize), Vec<u32>> = HashMap::new();
    let mut triangles = Vec::new();
    for f in faces {
        let mut ring = vec![f[1] as u32];
        for (a, b) in [(f[1], f[2]), (f[2], f[3])] {
            let inner: Vec<u32> = match edge_points.get(&(b, a)) {
                Some(p) => p.iter().rev().copied().collect(),
                None => {
                    let p: Vec<u32> = (1..n)
                        .map(|k| {
                            let t = k as f64 / n as f64;
                            vertices.push(corners[a] + (corners[b] - corners[a]) * t);
                            (vertices.len() - 1) as u32
                        })
                        .collect();
                    edge_points.insert((a, b), p.clone());
                    p
                }
            };
            ring.extend(inner);
            ring.push(b as u32);
        }
        for w in ring.windows(2) {
            triangles.push([f[0] as u32, w[0], w[1]]);
        }
    }
    TriMesh::new(vertices, triangles).unwrap()
}

/// A cylinder standing on `base` (axis +Z), as CAD exporters write it: `segments` strips of
/// two triangles along its whole height (chord `2πr/segments`: 100:1 for a height of 100
/// chords) and each cap a fan from one rim vertex, `4 segments − 4` triangles.
pub fn exported_cylinder(base: [f64; 3], radius: f64, height: f64, segments: usize) -> TriMesh {
    let s = segments as u32;
    let mut vertices = Vec::with_capacity(2 * segments);
    for z in [base[2], base[2] + height] {
        for i in 0..segments {
            let a = std::f64::consts::TAU * i as f64 / segments as f64;
            vertices.push(Point3::new(
                base[0] + radius * a.cos(),
                base[1] + radius * a.sin(),
                z,
            ));
        }
    }
    let (bot, top) = (|i: u32| i % s, |i: u32| s + i % s);
    let mut triangles = Vec::with_capacity(4 * segments);
    for i in 0..s {
        triangles.push([bot(i), bot(i + 1), top(i + 1)]);
        triangles.push([bot(i), top(i + 1), top(i)]);
    }
    for i in 1..s - 1 {
        triangles.push([bot(0), bot(i + 1), bot(i)]);
        triangles.push([top(0), top(i), top(i + 1)]);
    }
    TriMesh::new(vertices, triangles).unwrap()
}

/// Like the SolidWorks export of an AM benchmark artefact that broke `warp` and `simulate`
/// (issue 21, item 5: 26,350 triangles, 90×69×21 mm, triangles up to 94 mm long): the
/// 90×69×21 mm box as a fan of `12 · 2196 = 26,352` slivers, up to 113 mm long and a few
/// hundredths of a millimetre wide — more slivered than any real export.
pub fn artefact() -> TriMesh {
    fan_box([0.0; 3], [90.0, 69.0, 21.0], 2196)
}

/// The longest edge of a mesh, mm.
pub fn longest_edge(m: &TriMesh) -> f64 {
    (0..m.triangles().len())
        .map(|t| {
            let [a, b, c] = m.triangle(t);
            (b - a).norm().max((c - b).norm()).max((a - c).norm())
        })
        .fold(0.0, f64::max)
}

/// Largest ratio of a triangle's longest edge to its height over that edge.
pub fn worst_aspect(m: &TriMesh) -> f64 {
    (0..m.triangles().len())
        .map(|t| {
            let [a, b, c] = m.triangle(t);
            let l = (b - a).norm().max((c - b).norm()).max((a - c).norm());
            l * l / (2.0 * m.area(t))
        })
        .fold(0.0, f64::max)
}
