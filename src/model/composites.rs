//! Composite parts made of axis-aligned boxes, as closed CAD meshes (mm, CAD frame, Z up):
//! the production-like parts that [`crate::model::regions`] decomposes and `warpfit recipe`
//! compensates. [`union_of_boxes`] builds any of them; the named ones are:
//!
//! | name | shape |
//! |---|---|
//! | `bar-with-tower` | the tensile bar 95 × 20 × 8 with a tower 25 × 20 × 22 on it at x = 25…50 |
//! | `l-bracket` | a plate 60 × 30 × 5 and a wall 5 × 30 × 45 standing on its end |
//! | `benchmark` | our reading of the paper's benchmark part (Fig. 9): two rods 100 × 6 × 8 (positions 1 and 2) joined by end blocks into a frame around a 80 × 28 cavity, and a cuboid 30 × 30 × 30 (position 3) beside it |
//!
//! The surface is the boundary of the union's cells on the grid of all the boxes' planes, two
//! triangles per cell face: closed, outward-oriented, no T-junctions (neighbouring faces share
//! the grid's vertices). Boxes that touch only along an edge would make a non-manifold edge;
//! the named parts have none.

use std::collections::HashMap;

use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::{Cuboid, Point3};

/// The names [`composite_part`] knows.
pub const COMPOSITE_NAMES: [&str; 3] = ["bar-with-tower", "l-bracket", "benchmark"];

fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
    Cuboid { min, max }
}

/// The boxes of a named composite part (they may overlap).
pub fn composite_boxes(name: &str) -> Option<Vec<Cuboid>> {
    Some(match name {
        "bar-with-tower" => vec![
            c([0.0; 3], [95.0, 20.0, 8.0]),
            c([25.0, 0.0, 8.0], [50.0, 20.0, 30.0]),
        ],
        "l-bracket" => vec![
            c([0.0; 3], [60.0, 30.0, 5.0]),
            c([0.0, 0.0, 5.0], [5.0, 30.0, 50.0]),
        ],
        "benchmark" => vec![
            c([0.0; 3], [100.0, 6.0, 8.0]),
            c([0.0, 34.0, 0.0], [100.0, 40.0, 8.0]),
            c([0.0, 6.0, 0.0], [10.0, 34.0, 8.0]),
            c([90.0, 6.0, 0.0], [100.0, 34.0, 8.0]),
            c([100.0, 5.0, 0.0], [130.0, 35.0, 30.0]),
        ],
        _ => return None,
    })
}

/// A one-line description of a composite part.
pub fn composite_description(name: &str) -> Option<&'static str> {
    Some(match name {
        "bar-with-tower" => "bar 95 × 20 × 8 mm with a tower 25 × 20 × 22 mm at x = 25…50",
        "l-bracket" => "plate 60 × 30 × 5 mm with a wall 5 × 30 × 45 mm on its end",
        "benchmark" => "after the paper's Fig. 9: two rods joined into a frame 100 × 40 × 8 mm, and a cube 30 mm beside it",
        _ => return None,
    })
}

/// The named composite part as a closed mesh.
pub fn composite_part(name: &str) -> Option<Result<TriMesh, MeshError>> {
    composite_boxes(name).map(|b| union_of_boxes(&b))
}

/// The closed surface of the union of `boxes`.
pub fn union_of_boxes(boxes: &[Cuboid]) -> Result<TriMesh, MeshError> {
    let planes: [Vec<f64>; 3] = std::array::from_fn(|a| {
        let mut p: Vec<f64> = boxes.iter().flat_map(|b| [b.min[a], b.max[a]]).collect();
        p.sort_by(f64::total_cmp);
        p.dedup();
        p
    });
    let n = [0, 1, 2].map(|a| planes[a].len().saturating_sub(1));
    let filled = |cell: [isize; 3]| -> bool {
        if (0..3).any(|a| cell[a] < 0 || cell[a] as usize >= n[a]) {
            return false;
        }
        let centre: [f64; 3] = std::array::from_fn(|a| {
            let i = cell[a] as usize;
            0.5 * (planes[a][i] + planes[a][i + 1])
        });
        boxes
            .iter()
            .any(|b| (0..3).all(|a| centre[a] > b.min[a] && centre[a] < b.max[a]))
    };
    let mut ids: HashMap<[usize; 3], u32> = HashMap::new();
    let mut vertices: Vec<Point3> = Vec::new();
    let mut vertex = |g: [usize; 3]| -> u32 {
        *ids.entry(g).or_insert_with(|| {
            vertices.push(Point3::new(
                planes[0][g[0]],
                planes[1][g[1]],
                planes[2][g[2]],
            ));
            (vertices.len() - 1) as u32
        })
    };
    let mut triangles = Vec::new();
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let cell = [i as isize, j as isize, k as isize];
                if !filled(cell) {
                    continue;
                }
                for a in 0..3 {
                    let (b, cc) = ((a + 1) % 3, (a + 2) % 3);
                    for up in [false, true] {
                        let mut nb = cell;
                        nb[a] += if up { 1 } else { -1 };
                        if filled(nb) {
                            continue;
                        }
                        let base = [i, j, k];
                        let corner = |db: usize, dc: usize| {
                            let mut g = base;
                            g[a] += up as usize;
                            g[b] += db;
                            g[cc] += dc;
                            g
                        };
                        let mut q = [
                            vertex(corner(0, 0)),
                            vertex(corner(1, 0)),
                            vertex(corner(1, 1)),
                            vertex(corner(0, 1)),
                        ];
                        if !up {
                            q.reverse();
                        }
                        triangles.push([q[0], q[1], q[2]]);
                        triangles.push([q[0], q[2], q[3]]);
                    }
                }
            }
        }
    }
    TriMesh::new(vertices, triangles)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composites_are_closed_with_the_volume_of_their_union() {
        for name in COMPOSITE_NAMES {
            let m = composite_part(name).unwrap().unwrap();
            assert!(m.is_closed(), "{name}");
            let boxes = composite_boxes(name).unwrap();
            let vol = |b: &Cuboid| b.extent().iter().product::<f64>();
            // the named parts' boxes overlap nowhere
            let want: f64 = boxes.iter().map(vol).sum();
            assert!(
                (m.signed_volume() - want).abs() < 1e-9 * want,
                "{name}: {} vs {want}",
                m.signed_volume()
            );
            assert!(composite_description(name).is_some());
            assert_eq!(crate::model::regions::bodies(&m).len(), 1, "{name}");
        }
        // overlapping boxes: the union's volume, brute force on a 1 mm lattice
        let boxes = [
            c([0.0; 3], [4.0, 3.0, 2.0]),
            c([2.0, 1.0, 1.0], [6.0, 2.0, 5.0]),
        ];
        let m = union_of_boxes(&boxes).unwrap();
        assert!(m.is_closed());
        let mut count = 0;
        for x in 0..6 {
            for y in 0..3 {
                for z in 0..5 {
                    let p = [x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5];
                    if boxes
                        .iter()
                        .any(|b| (0..3).all(|a| p[a] > b.min[a] && p[a] < b.max[a]))
                    {
                        count += 1;
                    }
                }
            }
        }
        assert!(
            (m.signed_volume() - count as f64).abs() < 1e-9,
            "{}",
            m.signed_volume()
        );
    }
}
