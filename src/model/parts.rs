//! The reference parts of INTERFACE.md as closed CAD meshes, in mm, CAD frame (= printer
//! frame: Z up, the part lying on the build plate), minimum corner at the origin.
//!
//! | name | shape | volume (mm³) |
//! |---|---|---|
//! | `tensile-bar` | box 95 × 20 × 8 | 15 200 |
//! | `frame` | ring 60 × 24 × 10, walls 2 mm, open cavity 56 × 20 through Z | 3 200 |
//! | `cube` | box 50 × 50 × 50 | 125 000 |
//! | `trapezoid-box` | box 100 × 20 × 10 | 20 000 |
//! | `slab` | box 120 × 30 × 6 | 21 600 |
//!
//! Like a CAD export, each face is split into as few triangles as it takes: 12 for a box,
//! 32 for the frame (a genus-1 ring: 8 outer, 8 inner, 8 top, 8 bottom). Triangles are
//! counter-clockwise seen from outside, so the meshes are closed with positive volume.

use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::Point3;

/// The names [`reference_part`] knows, in the order of INTERFACE.md.
pub const PART_NAMES: [&str; 5] = ["tensile-bar", "frame", "cube", "trapezoid-box", "slab"];

/// Why a reference part cannot be made.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PartError {
    #[error("unknown part '{name}' (known: tensile-bar, frame, cube, trapezoid-box, slab)")]
    Unknown { name: String },
    #[error("part '{name}': {source}")]
    Mesh {
        name: String,
        #[source]
        source: MeshError,
    },
}

/// A one-line description of a reference part (shape and size in mm).
pub fn part_description(name: &str) -> Option<&'static str> {
    Some(match name {
        "tensile-bar" => "box 95 × 20 × 8 mm",
        "frame" => "ring 60 × 24 × 10 mm, 2 mm walls, open cavity 56 × 20 mm through Z",
        "cube" => "box 50 × 50 × 50 mm",
        "trapezoid-box" => "box 100 × 20 × 10 mm",
        "slab" => "box 120 × 30 × 6 mm",
        _ => return None,
    })
}

/// The reference part `name` (one of [`PART_NAMES`]) as a closed mesh.
pub fn reference_part(name: &str) -> Result<TriMesh, PartError> {
    let mesh = match name {
        "tensile-bar" => box_mesh([95.0, 20.0, 8.0]),
        "frame" => frame_mesh([60.0, 24.0, 10.0], 2.0),
        "cube" => box_mesh([50.0, 50.0, 50.0]),
        "trapezoid-box" => box_mesh([100.0, 20.0, 10.0]),
        "slab" => box_mesh([120.0, 30.0, 6.0]),
        _ => {
            return Err(PartError::Unknown {
                name: name.to_string(),
            })
        }
    };
    mesh.map_err(|source| PartError::Mesh {
        name: name.to_string(),
        source,
    })
}

/// Builds a mesh from corner points and quads `[a, b, c, d]`, counter-clockwise from
/// outside; each quad becomes the triangles `abc` and `acd`.
fn from_quads(vertices: Vec<Point3>, quads: &[[u32; 4]]) -> Result<TriMesh, MeshError> {
    let triangles = quads
        .iter()
        .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
        .collect();
    TriMesh::new(vertices, triangles)
}

/// The box `[0, L] × [0, W] × [0, H]`.
fn box_mesh([l, w, h]: [f64; 3]) -> Result<TriMesh, MeshError> {
    // corner k = (x, y, z) with x = bit 0, y = bit 1, z = bit 2
    let v = (0..8)
        .map(|k| {
            Point3::new(
                if k & 1 == 0 { 0.0 } else { l },
                if k & 2 == 0 { 0.0 } else { w },
                if k & 4 == 0 { 0.0 } else { h },
            )
        })
        .collect();
    from_quads(
        v,
        &[
            [0, 2, 3, 1], // bottom, −Z
            [4, 5, 7, 6], // top, +Z
            [0, 1, 5, 4], // −Y
            [2, 6, 7, 3], // +Y
            [0, 4, 6, 2], // −X
            [1, 3, 7, 5], // +X
        ],
    )
}

/// A rectangular ring `[0, L] × [0, W] × [0, H]` with walls `t` thick and a through-cavity
/// `[t, L − t] × [t, W − t]` along Z.
fn frame_mesh([l, w, h]: [f64; 3], t: f64) -> Result<TriMesh, MeshError> {
    // the outer and inner rectangles, counter-clockwise seen from +Z
    let outer = [[0.0, 0.0], [l, 0.0], [l, w], [0.0, w]];
    let inner = [[t, t], [l - t, t], [l - t, w - t], [t, w - t]];
    // vertex ids: outer bottom 0..4, outer top 4..8, inner bottom 8..12, inner top 12..16
    let mut v = Vec::with_capacity(16);
    for ring in [outer, inner] {
        for z in [0.0, h] {
            v.extend(ring.iter().map(|&[x, y]| Point3::new(x, y, z)));
        }
    }
    let (ob, ot, ib, it) = (0u32, 4u32, 8u32, 12u32);
    let mut quads = Vec::with_capacity(16);
    for k in 0..4u32 {
        let n = (k + 1) % 4;
        quads.push([ob + k, ob + n, ot + n, ot + k]); // outer wall, facing away from the ring
        quads.push([ib + k, it + k, it + n, ib + n]); // inner wall, facing into the cavity
        quads.push([ot + k, ot + n, it + n, it + k]); // top, +Z
        quads.push([ob + k, ib + k, ib + n, ob + n]); // bottom, −Z
    }
    from_quads(v, &quads)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Analytic size and volume of each part.
    fn expected(name: &str) -> ([f64; 3], f64) {
        match name {
            "tensile-bar" => ([95.0, 20.0, 8.0], 95.0 * 20.0 * 8.0),
            "frame" => ([60.0, 24.0, 10.0], (60.0 * 24.0 - 56.0 * 20.0) * 10.0),
            "cube" => ([50.0; 3], 50.0f64.powi(3)),
            "trapezoid-box" => ([100.0, 20.0, 10.0], 100.0 * 20.0 * 10.0),
            "slab" => ([120.0, 30.0, 6.0], 120.0 * 30.0 * 6.0),
            _ => unreachable!(),
        }
    }

    #[test]
    fn every_part_is_closed_with_its_analytic_volume_area_and_box() {
        for name in PART_NAMES {
            let m = reference_part(name).unwrap();
            let (size, volume) = expected(name);
            assert!(m.is_closed(), "{name}");
            assert!(
                (m.signed_volume() - volume).abs() < 1e-9 * volume,
                "{name}: {} vs {volume}",
                m.signed_volume()
            );
            let b = m.bounding_box();
            assert_eq!(b.min, [0.0; 3], "{name}");
            assert_eq!(b.max, size, "{name}");
            let [l, w, h] = size;
            let area = if name == "frame" {
                // outer and inner walls, top and bottom rings
                2.0 * (l + w) * h + 2.0 * (56.0 + 20.0) * h + 2.0 * (l * w - 56.0 * 20.0)
            } else {
                2.0 * (l * w + w * h + l * h)
            };
            assert!((m.total_area() - area).abs() < 1e-9 * area, "{name}");
            assert!(part_description(name).is_some());
        }
        assert_eq!(reference_part("frame").unwrap().triangles().len(), 32);
        assert_eq!(reference_part("cube").unwrap().triangles().len(), 12);
    }

    /// Euler characteristic V − E + F = 2 − 2g: a box is a sphere (g = 0), the frame a
    /// torus (g = 1).
    #[test]
    fn the_frame_is_a_ring_and_the_boxes_are_not() {
        for name in PART_NAMES {
            let m = reference_part(name).unwrap();
            let f = m.triangles().len() as i64;
            let e = 3 * f / 2; // closed: every edge in two triangles
            let chi = m.vertices().len() as i64 - e + f;
            assert_eq!(chi, if name == "frame" { 0 } else { 2 }, "{name}");
        }
        // a vertical line crosses the frame's top and bottom in the walls, nothing in the
        // cavity
        let m = reference_part("frame").unwrap();
        let crossings = |x: f64, y: f64| {
            (0..m.triangles().len())
                .filter(|&t| {
                    let [a, b, c] = m.triangle(t);
                    let d =
                        |u: Point3, v: Point3| (v.x - u.x) * (y - u.y) - (v.y - u.y) * (x - u.x);
                    let (s1, s2, s3) = (d(a, b), d(b, c), d(c, a));
                    let area = d(a, b) + d(b, c) + d(c, a);
                    area.abs() > 1e-9
                        && ((s1 > 0.0 && s2 > 0.0 && s3 > 0.0)
                            || (s1 < 0.0 && s2 < 0.0 && s3 < 0.0))
                })
                .count()
        };
        assert_eq!(crossings(30.0, 12.0), 0);
        assert_eq!(crossings(2.5, 12.0), 0);
        for (x, y) in [(1.0, 12.0), (30.0, 1.0), (59.0, 12.3), (31.0, 23.3)] {
            assert_eq!(crossings(x, y), 2, "({x}, {y})");
        }
    }

    #[test]
    fn unknown_names_list_the_known_ones() {
        let e = reference_part("gear").unwrap_err().to_string();
        assert!(e.contains("'gear'"), "{e}");
        for name in PART_NAMES {
            assert!(e.contains(name), "{e}");
        }
    }

    /// The sample CAD files of ../scans were exported by an independent implementation.
    #[test]
    fn parts_match_the_sample_cad_files() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scans");
        for (file, name) in [
            ("bar-curl.stl", "tensile-bar"),
            ("box-trapezoid.stl", "trapezoid-box"),
            ("frame-blocked.stl", "frame"),
            ("cube-pincushion.stl", "cube"),
            ("slab-curl-trap.stl", "slab"),
        ] {
            let sample = crate::io::read_mesh(&dir.join(file)).unwrap();
            let m = reference_part(name).unwrap();
            assert!(sample.mesh.is_closed(), "{file}");
            assert_eq!(sample.dropped_degenerate, 0, "{file}");
            assert_eq!(sample.mesh.bounding_box(), m.bounding_box(), "{file}");
            assert!(
                (sample.mesh.signed_volume() - m.signed_volume()).abs() < 1e-6,
                "{file}: {} vs {}",
                sample.mesh.signed_volume(),
                m.signed_volume()
            );
            assert_eq!(sample.mesh.triangles().len(), m.triangles().len(), "{file}");
        }
    }
}
