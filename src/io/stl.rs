//! STL meshes (the nominal CAD, or a scanned mesh), binary and ASCII, read as numpy-stl and
//! trimesh read them.
//!
//! Binary or ASCII is decided by the size, not by the first word: a binary file is
//! `84 + 50·n` bytes for the `n` triangles its header announces, and many CAD systems begin
//! the 80-byte header of a *binary* file with `solid`. A file of exactly that size is binary;
//! otherwise one that starts with `solid` and whose first kilobyte is text is ASCII
//! ([`super::stl_ascii`]: every solid, any case, CRLF); otherwise a file *longer* than its
//! announced triangles is binary with trailing bytes, read with a warning. A shorter one is
//! truncated, an error. The binary layout (80-byte header, `u32` count, per triangle 12
//! little-endian `f32` — normal, three corners — and a `u16` attribute) is decoded here.
//!
//! Binary vertices are `f32` in the file and `f64` here (exact); ASCII ones are parsed as
//! `f64`. Corners with bit-identical coordinates are welded ([`TriMesh::from_soup`]);
//! degenerate triangles (collapsed or of area below [`crate::geometry::mesh::MIN_TRIANGLE_AREA`]) are
//! dropped and counted. The file's normals are ignored: the winding defines the outside.
//! Triangle indices in errors are 0-based, in file order.

use std::path::Path;

use crate::error::IoError;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::Point3;

/// A mesh read from a file, with what was dropped on the way.
#[derive(Clone, Debug)]
pub struct MeshRead {
    pub mesh: TriMesh,
    /// Degenerate triangles of the file that are not in `mesh`.
    pub dropped_degenerate: usize,
    /// What was odd but readable (e.g. trailing bytes after a binary STL's triangles), one
    /// line each, without the path; the caller reports them.
    pub warnings: Vec<String>,
}

const HEADER_BYTES: usize = 80;
const PREAMBLE_BYTES: usize = HEADER_BYTES + 4;
const RECORD_BYTES: usize = 50;

/// Reads a binary or ASCII STL file and validates it (see the module doc).
pub fn read_stl(path: &Path) -> Result<MeshRead, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let (soup, warnings) = parse_stl(&bytes).map_err(|m| IoError::format(path, m))?;
    let mut read = mesh_from_soup(&soup).map_err(|m| IoError::format(path, m))?;
    read.warnings = warnings;
    Ok(read)
}

/// The triangles of an STL file in memory, as a soup, and the warnings; the error is the
/// message (no path).
fn parse_stl(bytes: &[u8]) -> Result<(Vec<[Point3; 3]>, Vec<String>), String> {
    if bytes.is_empty() {
        return Err("empty file (0 bytes), not an STL mesh".into());
    }
    let announced = (bytes.len() >= PREAMBLE_BYTES).then(|| announced_triangles(bytes));
    let expected = announced.and_then(binary_size);
    let len = bytes.len() as u64;
    if expected == Some(len) {
        return Ok((parse_binary(bytes)?, vec![]));
    }
    if looks_like_ascii(bytes) {
        return Ok((super::stl_ascii::parse_ascii(bytes)?, vec![]));
    }
    match (announced, expected) {
        (None, _) => Err(format!(
            "truncated binary STL: {} bytes, shorter than the 84-byte header",
            bytes.len()
        )),
        (Some(n), Some(size)) if size < len && n > 0 => {
            let warning = format!(
                "{} trailing bytes after the {n} triangles the binary header announces ({size} bytes); ignored",
                len - size
            );
            let end = usize::try_from(size).unwrap_or(bytes.len());
            Ok((parse_binary(&bytes[..end])?, vec![warning]))
        }
        (Some(n), _) => Err(format!(
            "binary STL size does not match its triangle count: the header announces {n} triangles ({} bytes), the file has {} bytes",
            expected.unwrap_or(u64::MAX),
            bytes.len()
        )),
    }
}

fn announced_triangles(bytes: &[u8]) -> u32 {
    let mut count = [0u8; 4];
    count.copy_from_slice(&bytes[HEADER_BYTES..PREAMBLE_BYTES]);
    u32::from_le_bytes(count)
}

fn binary_size(triangles: u32) -> Option<u64> {
    (triangles as u64)
        .checked_mul(RECORD_BYTES as u64)
        .and_then(|b| b.checked_add(PREAMBLE_BYTES as u64))
}

/// Starts with `solid` (after blanks) and the first kilobyte holds no control bytes other
/// than tab, CR and LF: binary float data practically always contains some.
fn looks_like_ascii(bytes: &[u8]) -> bool {
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    let head = &bytes[start..bytes.len().min(start + 1024)];
    head.starts_with(b"solid")
        && head
            .iter()
            .all(|&b| b >= 0x20 || b == b'\t' || b == b'\n' || b == b'\r')
}

fn parse_binary(bytes: &[u8]) -> Result<Vec<[Point3; 3]>, String> {
    let records = bytes.get(PREAMBLE_BYTES..).unwrap_or(&[]);
    let mut soup = Vec::with_capacity(records.len() / RECORD_BYTES);
    for (t, rec) in records.chunks_exact(RECORD_BYTES).enumerate() {
        let f = |k: usize| {
            let o = 12 + 4 * k; // skip the normal
            f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]])
        };
        let corners: [[f32; 3]; 3] = [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]];
        soup.push(to_points(t, &corners)?);
    }
    Ok(soup)
}

fn to_points(t: usize, corners: &[[f32; 3]; 3]) -> Result<[Point3; 3], String> {
    let mut out = [Point3::origin(); 3];
    for (c, v) in corners.iter().enumerate() {
        if !v.iter().all(|x| x.is_finite()) {
            return Err(format!(
                "triangle {t} has a non-finite coordinate at corner {c}: ({}, {}, {})",
                v[0], v[1], v[2]
            ));
        }
        out[c] = Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
    }
    Ok(out)
}

fn mesh_from_soup(soup: &[[Point3; 3]]) -> Result<MeshRead, String> {
    if soup.is_empty() {
        return Err("the STL holds no triangles".into());
    }
    match TriMesh::from_soup(soup) {
        Ok((mesh, dropped_degenerate)) => Ok(MeshRead {
            mesh,
            dropped_degenerate,
            warnings: vec![],
        }),
        Err(MeshError::Empty) if soup.len() == 1 => {
            Err("the only triangle of the STL is degenerate (zero area)".into())
        }
        Err(MeshError::Empty) => Err(format!(
            "all {} triangles of the STL are degenerate (zero area)",
            soup.len()
        )),
        Err(e) => Err(e.to_string()),
    }
}

pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Writes `mesh` as a binary STL through [`super::write_atomic_with`], with each
/// triangle's normal computed from its winding. Coordinates are rounded to `f32`.
pub fn write_stl(path: &Path, mesh: &TriMesh) -> Result<(), IoError> {
    let triangles: Vec<stl_io::Triangle> = (0..mesh.triangles().len())
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            let n = mesh.normal(t);
            let v = |p: Point3| stl_io::Vertex::new([p.x as f32, p.y as f32, p.z as f32]);
            stl_io::Triangle {
                normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
                vertices: [v(a), v(b), v(c)],
            }
        })
        .collect();
    super::write_atomic_with(path, |w| stl_io::write_stl(w, triangles.iter()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A binary STL of the given triangles, header text `header`.
    fn binary(header: &[u8], tris: &[[[f32; 3]; 3]]) -> Vec<u8> {
        let mut out = vec![b' '; 80];
        out[..header.len()].copy_from_slice(header);
        out.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        for t in tris {
            out.extend_from_slice(&[0u8; 12]);
            for c in t {
                for x in c {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
            out.extend_from_slice(&[0u8; 2]);
        }
        out
    }

    /// The 4 faces of the tetrahedron (0,0,0), (1,0,0), (0,1,0), (0,0,1), outward.
    fn tetra() -> Vec<[[f32; 3]; 3]> {
        let o = [0.0, 0.0, 0.0];
        let x = [1.0, 0.0, 0.0];
        let y = [0.0, 1.0, 0.0];
        let z = [0.0, 0.0, 1.0];
        vec![[o, y, x], [o, x, z], [o, z, y], [x, y, z]]
    }

    fn ascii(tris: &[[[f32; 3]; 3]], first_line: &str) -> Vec<u8> {
        let mut s = format!("{first_line}\n");
        for t in tris {
            s.push_str("  facet normal 0 0 0\n    outer loop\n");
            for c in t {
                s.push_str(&format!("      vertex {} {} {}\n", c[0], c[1], c[2]));
            }
            s.push_str("    endloop\n  endfacet\n");
        }
        s.push_str("endsolid t\n");
        s.into_bytes()
    }

    #[test]
    fn binary_with_a_solid_header_is_read_as_binary() {
        let soup = parse_stl(&binary(b"solid but binary", &tetra())).unwrap().0;
        assert_eq!(soup.len(), 4);
        let m = mesh_from_soup(&soup).unwrap().mesh;
        assert!(m.is_closed());
        assert!((m.signed_volume() - 1.0 / 6.0).abs() < 1e-15);
    }

    #[test]
    fn ascii_with_and_without_a_name_matches_binary() {
        let b = parse_stl(&binary(b"", &tetra())).unwrap().0;
        for first in ["solid tetra", "solid", "  solid x y"] {
            let a = parse_stl(&ascii(&tetra(), first)).unwrap().0;
            assert_eq!(a, b, "first line {first:?}");
        }
    }

    #[test]
    fn truncated_and_padded_binaries_are_reported_with_the_numbers() {
        let full = binary(b"", &tetra());
        let cut = &full[..full.len() - 7];
        let e = parse_stl(cut).unwrap_err();
        assert!(
            e.contains("4 triangles (284 bytes)") && e.contains("277 bytes"),
            "{e}"
        );
        let e = parse_stl(&full[..40]).unwrap_err();
        assert!(
            e.contains("40 bytes") && e.contains("84-byte header"),
            "{e}"
        );
        assert!(parse_stl(&[]).unwrap_err().contains("empty"));
    }

    #[test]
    fn trailing_bytes_after_a_binary_are_read_with_a_warning() {
        let mut b = binary(b"solid looks like text", &tetra());
        b.push(b'\n');
        let (soup, warnings) = parse_stl(&b).unwrap();
        assert_eq!(soup, parse_stl(&binary(b"", &tetra())).unwrap().0);
        assert_eq!(warnings.len(), 1);
        assert!(warnings[0].starts_with("1 trailing bytes after the 4 triangles"));
        // shorter than announced stays an error; an announced zero with trailing junk too
        let e = parse_stl(&b[..b.len() - 60]).unwrap_err();
        assert!(e.contains("does not match"), "{e}");
        let mut none = binary(b"", &[]);
        none.extend_from_slice(&[1, 2, 3]);
        assert!(parse_stl(&none).unwrap_err().contains("does not match"));
    }

    #[test]
    fn several_ascii_solids_make_one_mesh() {
        let t = tetra();
        let shifted: Vec<[[f32; 3]; 3]> = t
            .iter()
            .map(|tri| tri.map(|c| [c[0] + 5.0, c[1], c[2]]))
            .collect();
        let mut text = ascii(&t, "solid a");
        text.extend(ascii(&shifted, "SOLID B").to_ascii_uppercase());
        let m = mesh_from_soup(&parse_stl(&text).unwrap().0).unwrap().mesh;
        assert_eq!(m.triangles().len(), 8);
        assert!(m.is_closed());
        assert!((m.signed_volume() - 2.0 / 6.0).abs() < 1e-15);
    }

    #[test]
    fn non_finite_coordinates_name_the_triangle() {
        let mut t = tetra();
        t[2][1][2] = f32::NAN;
        let e = parse_stl(&binary(b"", &t)).unwrap_err();
        assert!(e.contains("triangle 2") && e.contains("corner 1"), "{e}");
        let mut s = String::from_utf8(ascii(&tetra(), "solid t")).unwrap();
        s = s.replacen("vertex 1 0 0", "vertex 1 nan 0", 1);
        let e = parse_stl(s.as_bytes()).unwrap_err();
        assert!(e.contains("facet 0") && e.contains("not finite"), "{e}");
    }

    #[test]
    fn no_triangles_and_all_degenerate_are_errors_some_degenerate_are_dropped() {
        let soup = parse_stl(&binary(b"", &[])).unwrap().0;
        assert!(mesh_from_soup(&soup).unwrap_err().contains("no triangles"));
        let flat = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let soup = parse_stl(&binary(b"", &[flat, flat])).unwrap().0;
        let e = mesh_from_soup(&soup).unwrap_err();
        assert!(e.contains("all 2 triangles"), "{e}");
        let mut t = tetra();
        t.push(flat);
        let r = mesh_from_soup(&parse_stl(&binary(b"", &t)).unwrap().0).unwrap();
        assert_eq!(r.dropped_degenerate, 1);
        assert_eq!(r.mesh.triangles().len(), 4);
        assert!(r.mesh.is_closed());
    }

    #[test]
    fn malformed_ascii_names_the_facet() {
        let s = String::from_utf8(ascii(&tetra(), "solid t")).unwrap();
        let second = s.match_indices("endloop").nth(1).unwrap().0;
        let s = format!("{}endlop{}", &s[..second], &s[second + 7..]);
        let e = parse_stl(s.as_bytes()).unwrap_err();
        assert!(e.contains("'endlop'") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn write_then_read_is_exact_for_f32_coordinates() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.stl");
        let m = mesh_from_soup(&parse_stl(&binary(b"", &tetra())).unwrap().0)
            .unwrap()
            .mesh;
        write_stl(&path, &m).unwrap();
        let back = read_stl(&path).unwrap();
        assert_eq!(back.mesh, m);
        assert_eq!(back.dropped_degenerate, 0);
        // the normals written are the outward unit normals
        let bytes = std::fs::read(&path).unwrap();
        let rec = &bytes[84..134];
        let n: Vec<f32> = (0..3)
            .map(|k| {
                f32::from_le_bytes([rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]])
            })
            .collect();
        assert_eq!(n, vec![0.0, 0.0, -1.0]);
    }
}
