//! Wavefront OBJ scanned meshes: the geometry only. `v x y z` lines give the vertices
//! (extra values such as `w` or a colour are ignored), `f` lines the faces, each corner
//! `i`, `i/t`, `i//n` or `i/t/n` with 1-based or negative (relative) indices; polygons are
//! split into fans. Everything else (normals, texture coordinates, groups, materials,
//! lines, points) is ignored; `#` starts a comment and a trailing `\` continues a line.
//! Every group and object of the file goes into one mesh. Errors name the line (1-based).
//!
//! Our own few lines rather than `tobj`: its errors do not say on which line a file is
//! wrong, and only the positions and faces matter here.

use crate::geometry::Point3;

/// The vertices and triangles of an OBJ file (no triangles: a point cloud).
#[derive(Clone, Debug, Default)]
pub struct ObjRead {
    pub vertices: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
    /// Faces of the file (before they are split into triangles).
    pub faces: usize,
}

/// Parses an OBJ file held in memory; the error is the message.
pub fn parse_obj(bytes: &[u8]) -> Result<ObjRead, String> {
    if bytes.is_empty() {
        return Err("empty file (0 bytes), not an OBJ mesh".into());
    }
    let text = std::str::from_utf8(bytes)
        .map_err(|e| format!("OBJ: not text (invalid UTF-8 at byte {})", e.valid_up_to()))?;
    let mut out = ObjRead::default();
    let mut pending = String::new();
    let mut first_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("");
        if pending.is_empty() {
            first_line = i + 1;
        }
        if let Some(cont) = content.trim_end().strip_suffix('\\') {
            pending.push_str(cont);
            pending.push(' ');
            continue;
        }
        pending.push_str(content);
        let line = std::mem::take(&mut pending);
        statement(&line, first_line, &mut out)?;
    }
    if !pending.is_empty() {
        statement(&pending, first_line, &mut out)?;
    }
    if out.vertices.is_empty() {
        return Err("the OBJ file holds no vertices ('v' lines)".into());
    }
    Ok(out)
}

fn statement(line: &str, line_no: usize, out: &mut ObjRead) -> Result<(), String> {
    let mut tokens = line.split_ascii_whitespace();
    match tokens.next() {
        Some("v") => {
            let mut xyz = [0.0; 3];
            for (a, v) in xyz.iter_mut().enumerate() {
                let axis = ["x", "y", "z"][a];
                let t = tokens
                    .next()
                    .ok_or_else(|| format!("OBJ, line {line_no}: vertex without {axis}"))?;
                *v = t
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        format!("OBJ, line {line_no}: {axis} = '{t}' is not a finite number")
                    })?;
            }
            out.vertices.push(Point3::new(xyz[0], xyz[1], xyz[2]));
        }
        Some("f") => {
            let mut corners = Vec::new();
            for t in tokens {
                corners.push(corner(t, out.vertices.len(), line_no)?);
            }
            if corners.len() < 3 {
                return Err(format!(
                    "OBJ, line {line_no}: a face needs 3 corners, this one has {}",
                    corners.len()
                ));
            }
            for k in 2..corners.len() {
                out.triangles.push([corners[0], corners[k - 1], corners[k]]);
            }
            out.faces += 1;
        }
        _ => {}
    }
    Ok(())
}

/// A face corner's vertex index, 0-based, checked against the vertices read so far.
fn corner(token: &str, n_vertices: usize, line_no: usize) -> Result<u32, String> {
    let index = token.split('/').next().unwrap_or("");
    let i: i64 = index.parse().map_err(|_| {
        format!("OBJ, line {line_no}: face corner '{token}' does not start with a vertex index")
    })?;
    let n = n_vertices as i64;
    let zero_based = if i > 0 { i - 1 } else { n + i };
    if i == 0 || zero_based < 0 || zero_based >= n {
        return Err(format!(
            "OBJ, line {line_no}: face corner {i} refers to no vertex ({n} vertices so far)"
        ));
    }
    u32::try_from(zero_based).map_err(|_| format!("OBJ, line {line_no}: too many vertices"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertices_faces_in_every_corner_form_and_relative_indices() {
        let text = "# a quad and a triangle\nmtllib x.mtl\no a\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0 0.5 0.5 0.5\nv 0 1 0\nvn 0 0 1\nvt 0 0\ng side\nf 1/1/1 2/1/1 3//1 4\nusemtl m\nf -4 -2 \\\n -1\nl 1 2\n";
        let r = parse_obj(text.as_bytes()).unwrap();
        assert_eq!(r.vertices.len(), 4);
        assert_eq!(r.vertices[2], Point3::new(1.0, 1.0, 0.0));
        assert_eq!(r.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
        assert_eq!(r.faces, 2);
        let cloud = parse_obj(b"v 1 2 3\nv 4 5 6\n").unwrap();
        assert!(cloud.triangles.is_empty());
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_obj(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap_err();
        assert_eq!(
            e,
            "OBJ, line 4: face corner 4 refers to no vertex (3 vertices so far)"
        );
        let e = parse_obj(b"v 0 0 0\nv 1 0\n").unwrap_err();
        assert_eq!(e, "OBJ, line 2: vertex without z");
        let e = parse_obj(b"v 0 nan 0\n").unwrap_err();
        assert!(e.contains("line 1: y = 'nan'"), "{e}");
        let e = parse_obj(b"v 0 0 0\nv 1 0 0\nf 1 2\n").unwrap_err();
        assert!(e.contains("needs 3 corners"), "{e}");
        let e = parse_obj(b"v 0 0 0\nf a b c\n").unwrap_err();
        assert!(e.contains("'a' does not start"), "{e}");
        assert!(parse_obj(b"# nothing\n")
            .unwrap_err()
            .contains("no vertices"));
        assert!(parse_obj(b"").unwrap_err().contains("empty file"));
        assert!(parse_obj(b"v 1 2 3\n\xff\n")
            .unwrap_err()
            .contains("not text"));
        let e = parse_obj(b"v 0 0 0\nf 0 1 1\n").unwrap_err();
        assert!(e.contains("corner 0"), "{e}");
    }
}
