//! PLY point clouds (scans), ASCII and binary little- or big-endian, through `ply-rs-bw`.
//!
//! Only the `vertex` element is read, and of it only the scalar properties `x`, `y`, `z`
//! (any numeric type; float or double in practice), in mm in the scanner's frame. Other
//! properties (normals, colours, intensity) and other elements (faces, …) are ignored;
//! elements declared *before* `vertex` are read and skipped, those after it are not read.
//! The file is read element by element so that an error can say which vertex (0-based) and,
//! for ASCII, which line (1-based) is wrong, and how many vertices a truncated file holds.

use std::io::{BufRead, BufReader};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, Ply, PropertyAccess, PropertyAccessResult, PropertyDef,
    PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;

use super::stl::one_line;
use crate::error::IoError;
use crate::geometry::Point3;

/// One vertex as the parser fills it; properties other than x, y, z are ignored.
#[derive(Clone, Copy, Debug, Default)]
struct PlyVertex {
    xyz: [f64; 3],
}

impl PlyVertex {
    fn set(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.xyz[axis] = value;
        PropertyAccessResult::Set
    }
    fn get(&self, name: &str) -> Option<f64> {
        match name {
            "x" => Some(self.xyz[0]),
            "y" => Some(self.xyz[1]),
            "z" => Some(self.xyz[2]),
            _ => None,
        }
    }
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        Self::default()
    }
    fn set_char(&mut self, n: &str, v: i8) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_uchar(&mut self, n: &str, v: u8) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_short(&mut self, n: &str, v: i16) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_ushort(&mut self, n: &str, v: u16) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_int(&mut self, n: &str, v: i32) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_uint(&mut self, n: &str, v: u32) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_float(&mut self, n: &str, v: f32) -> PropertyAccessResult {
        self.set(n, f64::from(v))
    }
    fn set_double(&mut self, n: &str, v: f64) -> PropertyAccessResult {
        self.set(n, v)
    }
    fn get_float(&self, n: &str) -> Option<f32> {
        self.get(n).map(|v| v as f32)
    }
    fn get_double(&self, n: &str) -> Option<f64> {
        self.get(n)
    }
}

/// An element we read past without keeping anything.
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Skipped
    }
}

/// Reads the vertices of a PLY file as points (mm, scanner frame). Errors name the file and
/// the vertex or line; NaN/inf coordinates and a file without vertices are errors.
pub fn read_ply(path: &Path) -> Result<Vec<Point3>, IoError> {
    let file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let size = file.metadata().map_err(|e| IoError::io(path, e))?.len();
    if size == 0 {
        return Err(IoError::format(
            path,
            "empty file (0 bytes), not a PLY scan",
        ));
    }
    read_ply_from(BufReader::new(file), size).map_err(|m| IoError::format(path, m))
}

/// The reader behind [`read_ply`]; `size` (bytes) is only used in messages.
fn read_ply_from(source: impl BufRead, size: u64) -> Result<Vec<Point3>, String> {
    let mut reader = Reader::new(source);
    let header = Parser::<PlyVertex>::new()
        .read_header(&mut reader)
        .map_err(|e| {
            // drop the grammar's list of expected tokens, keep the line and its text
            let text = e.to_string();
            let gist = text.split("\n\tError:").next().unwrap_or(&text);
            format!("PLY header: {}", one_line(gist))
        })?;
    let vertex_def = header
        .elements
        .get("vertex")
        .ok_or_else(|| {
            let names: Vec<&str> = header.elements.keys().map(String::as_str).collect();
            format!(
                "PLY header declares no 'vertex' element (elements: {})",
                if names.is_empty() {
                    "none".to_string()
                } else {
                    names.join(", ")
                }
            )
        })?
        .clone();
    check_coordinate_properties(&vertex_def)?;
    let mut line = reader.line();
    for def in header.elements.values() {
        if def.name == "vertex" {
            break;
        }
        skip_element(&mut reader, &header, def, &mut line, size)?;
    }
    let points = read_vertices(&mut reader, &header, &vertex_def, line, size)?;
    if points.is_empty() {
        return Err("the PLY scan holds no points (element vertex 0)".into());
    }
    Ok(points)
}

fn check_coordinate_properties(def: &ElementDef) -> Result<(), String> {
    for axis in ["x", "y", "z"] {
        match def.properties.get(axis) {
            None => {
                let have: Vec<&str> = def.properties.keys().map(String::as_str).collect();
                return Err(format!(
                    "PLY element 'vertex' has no property '{axis}' (it has: {})",
                    if have.is_empty() {
                        "none".to_string()
                    } else {
                        have.join(", ")
                    }
                ));
            }
            Some(PropertyDef {
                data_type: PropertyType::List(..),
                ..
            }) => {
                return Err(format!(
                    "PLY vertex property '{axis}' is a list, expected a number"
                ))
            }
            Some(_) => {}
        }
    }
    Ok(())
}

fn ran_out(def: &ElementDef, got: usize, size: u64) -> String {
    format!(
        "the PLY header promises {} '{}' elements, but the file ({size} bytes) ends after {got}",
        def.count, def.name
    )
}

fn skip_element<R: BufRead>(
    reader: &mut Reader<R>,
    header: &Header,
    def: &ElementDef,
    line: &mut usize,
    size: u64,
) -> Result<(), String> {
    let parser = Parser::<Skipped>::new();
    let mut text = String::new();
    for i in 0..def.count {
        let read = match header.encoding {
            Encoding::Ascii => {
                text.clear();
                match reader.get_mut().read_line(&mut text) {
                    Ok(0) => return Err(ran_out(def, i, size)),
                    Ok(_) => parser.read_ascii_element(&text, def).map(|_| ()),
                    Err(e) => return Err(format!("line {line}: {e}")),
                }
            }
            Encoding::BinaryLittleEndian => parser
                .read_little_endian_element(reader.get_mut(), def)
                .map(|_| ()),
            Encoding::BinaryBigEndian => parser
                .read_big_endian_element(reader.get_mut(), def)
                .map(|_| ()),
        };
        if let Err(e) = read {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                return Err(ran_out(def, i, size));
            }
            return Err(format!(
                "PLY element '{}' {i}{}: {}",
                def.name,
                line_note(header, *line),
                one_line(&e.to_string())
            ));
        }
        *line += 1;
    }
    Ok(())
}

fn line_note(header: &Header, line: usize) -> String {
    if header.encoding == Encoding::Ascii {
        format!(" (line {line})")
    } else {
        String::new()
    }
}

fn read_vertices<R: BufRead>(
    reader: &mut Reader<R>,
    header: &Header,
    def: &ElementDef,
    first_line: usize,
    size: u64,
) -> Result<Vec<Point3>, String> {
    let parser = Parser::<PlyVertex>::new();
    // the header's count is not trusted for the allocation
    let mut points = Vec::with_capacity(def.count.min(1 << 20));
    let mut text = String::new();
    for i in 0..def.count {
        let line = first_line + i;
        let vertex = match header.encoding {
            Encoding::Ascii => {
                text.clear();
                match reader.get_mut().read_line(&mut text) {
                    Ok(0) => return Err(ran_out(def, i, size)),
                    Ok(_) => parser.read_ascii_element(&text, def),
                    Err(e) => return Err(format!("vertex {i} (line {line}): {e}")),
                }
            }
            Encoding::BinaryLittleEndian => {
                parser.read_little_endian_element(reader.get_mut(), def)
            }
            Encoding::BinaryBigEndian => parser.read_big_endian_element(reader.get_mut(), def),
        };
        let v = match vertex {
            Ok(v) => v,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                return Err(ran_out(def, i, size))
            }
            Err(e) => {
                return Err(format!(
                    "vertex {i}{}: {}",
                    line_note(header, line),
                    element_error_text(header, def, &text, &e.to_string())
                ))
            }
        };
        let [x, y, z] = v.xyz;
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return Err(format!(
                "vertex {i}{} has a non-finite coordinate ({x}, {y}, {z})",
                line_note(header, line)
            ));
        }
        points.push(Point3::new(x, y, z));
    }
    Ok(points)
}

/// ply-rs-bw's element errors quote the grammar over several lines: for an ASCII line,
/// name the first token that is not a finite number instead (its grammar refuses `nan`).
fn element_error_text(
    header: &Header,
    def: &ElementDef,
    line: &str,
    crate_message: &str,
) -> String {
    if header.encoding == Encoding::Ascii {
        let scalars_only = def
            .properties
            .values()
            .all(|p| matches!(p.data_type, PropertyType::Scalar(_)));
        let found = line.split_ascii_whitespace().count();
        if scalars_only && found < def.properties.len() {
            return format!(
                "{found} values, but the header declares {} properties",
                def.properties.len()
            );
        }
        for token in line.split_ascii_whitespace() {
            match token.parse::<f64>() {
                Ok(v) if v.is_finite() => {}
                Ok(_) => return format!("non-finite coordinate '{token}'"),
                Err(_) => return format!("'{token}' is not a number"),
            }
        }
    }
    one_line(crate_message)
}

/// Writes points as a PLY with one `vertex` element of `float x, y, z` (mm), binary
/// little-endian when `binary`, else ASCII, through [`super::write_atomic_with`].
pub fn write_ply(path: &Path, points: &[Point3], binary: bool) -> Result<(), IoError> {
    let mut ply = Ply::<PlyVertex>::new();
    ply.header.encoding = if binary {
        Encoding::BinaryLittleEndian
    } else {
        Encoding::Ascii
    };
    ply.header
        .comments
        .push("written by warpfit (mm)".to_string());
    let mut def = ElementDef::new("vertex".to_string());
    for axis in ["x", "y", "z"] {
        def.properties.insert(
            axis.to_string(),
            PropertyDef::new(axis.to_string(), PropertyType::Scalar(ScalarType::Float)),
        );
    }
    ply.header.elements.insert("vertex".to_string(), def);
    ply.payload.insert(
        "vertex".to_string(),
        points
            .iter()
            .map(|p| PlyVertex {
                xyz: [p.x, p.y, p.z],
            })
            .collect(),
    );
    let writer = Writer::<PlyVertex>::new();
    super::write_atomic_with(path, |w| writer.write_ply(w, &mut ply).map(|_| ()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(bytes: &[u8]) -> Result<Vec<Point3>, String> {
        read_ply_from(std::io::Cursor::new(bytes), bytes.len() as u64)
    }

    fn header(format: &str, props: &str, count: usize) -> String {
        format!("ply\nformat {format} 1.0\ncomment t\nelement vertex {count}\n{props}end_header\n")
    }

    #[test]
    fn ascii_with_extra_properties_and_elements() {
        let s = "ply\nformat ascii 1.0\nelement camera 1\nproperty float a\n\
                 element vertex 2\nproperty uchar red\nproperty double x\nproperty float y\n\
                 property float z\nproperty list uchar int idx\nelement face 1\n\
                 property list uchar int vertex_indices\nend_header\n\
                 7\n255 1.5 -2 3e2 2 0 1\n0 4 5 6 0\n3 0 1 1\n";
        let p = read(s.as_bytes()).unwrap();
        assert_eq!(
            p,
            vec![Point3::new(1.5, -2.0, 300.0), Point3::new(4.0, 5.0, 6.0)]
        );
    }

    #[test]
    fn binary_big_endian_double_is_exact() {
        let mut b = header(
            "binary_big_endian",
            "property double x\nproperty double y\nproperty double z\nproperty float nx\n",
            2,
        )
        .into_bytes();
        let pts = [[0.1, -1e-7, 123.456789012345], [1.0 / 3.0, 2e10, -0.0]];
        for p in pts {
            for c in p {
                b.extend_from_slice(&f64::to_be_bytes(c));
            }
            b.extend_from_slice(&1.0f32.to_be_bytes());
        }
        let got = read(&b).unwrap();
        for (g, p) in got.iter().zip(pts) {
            assert_eq!([g.x, g.y, g.z], p);
        }
    }

    #[test]
    fn truncation_names_the_count_and_where_it_ran_out() {
        let mut b = header(
            "binary_little_endian",
            "property float x\nproperty float y\nproperty float z\n",
            5,
        )
        .into_bytes();
        for k in 0..3 * 3 + 1 {
            b.extend_from_slice(&(k as f32).to_le_bytes());
        }
        let e = read(&b).unwrap_err();
        assert!(
            e.contains("promises 5 'vertex'") && e.contains("ends after 3"),
            "{e}"
        );
        let s = header(
            "ascii",
            "property float x\nproperty float y\nproperty float z\n",
            4,
        ) + "1 2 3\n4 5 6\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert!(
            e.contains("promises 4") && e.contains("ends after 2"),
            "{e}"
        );
    }

    #[test]
    fn nan_missing_property_and_garbage_are_reported_with_position() {
        let props = "property float x\nproperty float y\nproperty float z\n";
        let s = header("ascii", props, 3) + "1 2 3\n4 nan 6\n7 8 9\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert!(
            e.contains("vertex 1 (line 10)") && e.contains("non-finite"),
            "{e}"
        );
        let mut b = header("binary_little_endian", props, 2).into_bytes();
        for c in [1.0f32, 2.0, 3.0, 4.0, 5.0, f32::INFINITY] {
            b.extend_from_slice(&c.to_le_bytes());
        }
        let e = read(&b).unwrap_err();
        assert!(e.contains("vertex 1 has a non-finite"), "{e}");
        let s = header("ascii", "property float x\nproperty float y\n", 1) + "1 2\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert!(e.contains("no property 'z'") && e.contains("x, y"), "{e}");
        let s = header("ascii", props, 2) + "1 2 3\n4 five 6\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert_eq!(e, "vertex 1 (line 10): 'five' is not a number");
        let s = header("ascii", props, 2) + "1 2 3\n4 5\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert_eq!(
            e,
            "vertex 1 (line 10): 2 values, but the header declares 3 properties"
        );
        let s = "ply\nformat ascii 1.0\nelement vertex 1\nproperty floot x\nend_header\n";
        let e = read(s.as_bytes()).unwrap_err();
        assert!(
            e.contains("Line 4") && e.contains("floot") && e.len() < 100,
            "{e}"
        );
        let e = read(b"ply\nformat ascii 1.0\nend_header\n").unwrap_err();
        assert!(e.contains("no 'vertex' element"), "{e}");
        let e = read(b"not a ply\n").unwrap_err();
        assert!(e.starts_with("PLY header") && !e.contains('\n'), "{e}");
        let e = read(header("ascii", props, 0).as_bytes()).unwrap_err();
        assert!(e.contains("no points"), "{e}");
    }

    #[test]
    fn write_then_read_round_trips_at_f32() {
        let dir = tempfile::tempdir().unwrap();
        let pts = vec![Point3::new(1.25, -3.5, 1e3), Point3::new(0.1, 0.2, 0.3)];
        for binary in [true, false] {
            let path = dir.path().join(format!("p{binary}.ply"));
            write_ply(&path, &pts, binary).unwrap();
            let back = read_ply(&path).unwrap();
            assert_eq!(back.len(), 2);
            for (b, p) in back.iter().zip(&pts) {
                for a in 0..3 {
                    assert_eq!(b[a], f64::from(p[a] as f32), "binary {binary}");
                }
            }
        }
    }
}
