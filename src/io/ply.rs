//! PLY scans, ASCII and binary little- or big-endian, through `ply-rs-bw`: point clouds, and
//! scanned meshes (a `face` element with a `vertex_indices` or `vertex_index` list).
//!
//! Of the `vertex` element only the scalar properties `x`, `y`, `z` are read (any numeric
//! type; float or double in practice), in the file's units, scanner frame; of the `face`
//! element only its index list (polygons are split into fans of triangles). Other
//! properties (normals, colours, intensity) and other elements (edges, tristrips, …) are
//! read past and ignored, in whatever order the header declares them; reading stops once
//! the vertices and the faces (if any) are in.
//! The file is read element by element so that an error can say which vertex (0-based) and,
//! for ASCII, which line (1-based) is wrong, and how many vertices a truncated file holds.
//!
//! Writing: points ([`write_ply`]), a mesh ([`write_ply_mesh`]), and vertices with named
//! per-vertex properties ([`write_ply_fields`]: `float` or `uchar` columns, optional faces),
//! what the coloured deviation clouds (`warpfit fit --deviations`) are made of. Binary little-endian:
//! the header through `ply-rs-bw`'s writer, the rows as their bytes in column order.

use std::io::{BufRead, BufReader, Write};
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

/// One face: its vertex indices (any integer list type).
#[derive(Clone, Debug, Default)]
struct PlyFace {
    indices: Vec<i64>,
}

impl PlyFace {
    fn set(&mut self, name: &str, v: impl Iterator<Item = i64>) -> PropertyAccessResult {
        if FACE_LISTS.contains(&name) {
            self.indices = v.collect();
            PropertyAccessResult::Set
        } else {
            PropertyAccessResult::Ignored
        }
    }
}

/// The names of a face's index list in the files of the tools we know.
const FACE_LISTS: [&str; 2] = ["vertex_indices", "vertex_index"];

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        Self::default()
    }
    fn set_list_char(&mut self, n: &str, v: Vec<i8>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
    fn set_list_uchar(&mut self, n: &str, v: Vec<u8>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
    fn set_list_short(&mut self, n: &str, v: Vec<i16>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
    fn set_list_ushort(&mut self, n: &str, v: Vec<u16>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
    fn set_list_int(&mut self, n: &str, v: Vec<i32>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
    fn set_list_uint(&mut self, n: &str, v: Vec<u32>) -> PropertyAccessResult {
        self.set(n, v.into_iter().map(i64::from))
    }
}

/// What a PLY file holds: its vertices, and its faces as triangles (indices checked
/// against the vertices; empty for a point cloud).
#[derive(Clone, Debug, Default)]
pub struct PlyRead {
    pub vertices: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
    /// Faces of the file (before they are split into triangles).
    pub faces: usize,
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
    read_ply_from(BufReader::new(file), size)
        .map(|r| r.vertices)
        .map_err(|m| IoError::format(path, m))
}

/// Reads a PLY file's vertices and faces (see the module doc): a point cloud, or a mesh.
pub fn read_ply_mesh(path: &Path) -> Result<PlyRead, IoError> {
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
fn read_ply_from(source: impl BufRead, size: u64) -> Result<PlyRead, String> {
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
    let face_def = header
        .elements
        .get("face")
        .filter(|d| FACE_LISTS.iter().any(|n| d.properties.contains_key(*n)));
    let mut line = reader.line();
    let mut points = None;
    let mut faces: Option<Vec<PlyFace>> = None;
    for def in header.elements.values() {
        if points.is_some() && (faces.is_some() || face_def.is_none()) {
            break;
        }
        if def.name == "vertex" {
            points = Some(read_vertices(
                &mut reader,
                &header,
                &vertex_def,
                line,
                size,
            )?);
            line += def.count;
        } else if face_def.is_some_and(|f| f.name == def.name) {
            faces = Some(read_elements(&mut reader, &header, def, &mut line, size)?);
        } else {
            read_elements::<Skipped, _>(&mut reader, &header, def, &mut line, size)?;
        }
    }
    let vertices = points.unwrap_or_default();
    if vertices.is_empty() {
        return Err("the PLY scan holds no points (element vertex 0)".into());
    }
    let faces = faces.unwrap_or_default();
    let triangles = fan_triangles(&faces, vertices.len())?;
    Ok(PlyRead {
        vertices,
        triangles,
        faces: faces.len(),
    })
}

/// The faces split into fans of triangles; an index outside the vertices is an error.
fn fan_triangles(faces: &[PlyFace], n_vertices: usize) -> Result<Vec<[u32; 3]>, String> {
    let mut triangles = Vec::with_capacity(faces.len());
    for (f, face) in faces.iter().enumerate() {
        for &i in &face.indices {
            if i < 0 || i as u64 >= n_vertices as u64 {
                return Err(format!(
                    "PLY face {f} refers to vertex {i}, but there are only {n_vertices} vertices"
                ));
            }
        }
        let ix = &face.indices;
        for k in 2..ix.len() {
            triangles.push([ix[0] as u32, ix[k - 1] as u32, ix[k] as u32]);
        }
    }
    Ok(triangles)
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

/// Reads the `def.count` elements of `def` as `E` (`Skipped` keeps nothing).
fn read_elements<E: PropertyAccess, R: BufRead>(
    reader: &mut Reader<R>,
    header: &Header,
    def: &ElementDef,
    line: &mut usize,
    size: u64,
) -> Result<Vec<E>, String> {
    if def.properties.is_empty() && header.encoding != Encoding::Ascii {
        // a binary element of no properties takes no bytes: there is nothing to read, and
        // a count of 10¹² would loop that often on nothing
        return Ok(vec![]);
    }
    let parser = Parser::<E>::new();
    let mut text = String::new();
    let mut out = Vec::new();
    for i in 0..def.count {
        let read = match header.encoding {
            Encoding::Ascii => {
                text.clear();
                match reader.get_mut().read_line(&mut text) {
                    Ok(0) => return Err(ran_out(def, i, size)),
                    Ok(_) => parser.read_ascii_element(&text, def),
                    Err(e) => return Err(format!("line {line}: {e}")),
                }
            }
            Encoding::BinaryLittleEndian => {
                parser.read_little_endian_element(reader.get_mut(), def)
            }
            Encoding::BinaryBigEndian => parser.read_big_endian_element(reader.get_mut(), def),
        };
        match read {
            Ok(e) => out.push(e),
            Err(e) => {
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
        }
        *line += 1;
    }
    Ok(out)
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
    // the header's count is not trusted for the allocation: a vertex takes 3 bytes or more
    let most = usize::try_from(size / 3).unwrap_or(usize::MAX);
    let mut points = Vec::with_capacity(def.count.min(1 << 20).min(most));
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

/// One triangle as the writer reads it.
#[derive(Clone, Copy, Debug, Default)]
struct PlyTriangle {
    indices: [u32; 3],
}

impl PropertyAccess for PlyTriangle {
    fn new() -> Self {
        Self::default()
    }
    fn get_list_uint(&self, name: &str) -> Option<&[u32]> {
        (name == "vertex_indices").then_some(&self.indices[..])
    }
}

/// Writes a mesh (a scanned mesh) as a binary little-endian PLY: a `vertex` element of
/// `float x, y, z` (mm) and a `face` element of `list uchar uint vertex_indices`, through
/// [`super::write_atomic_with`].
pub fn write_ply_mesh(path: &Path, mesh: &crate::geometry::mesh::TriMesh) -> Result<(), IoError> {
    let mut header = Header::new();
    header.encoding = Encoding::BinaryLittleEndian;
    header.comments.push("written by warpfit (mm)".to_string());
    let mut vdef = ElementDef::new("vertex".to_string());
    for axis in ["x", "y", "z"] {
        vdef.properties.insert(
            axis.to_string(),
            PropertyDef::new(axis.to_string(), PropertyType::Scalar(ScalarType::Float)),
        );
    }
    vdef.count = mesh.vertices().len();
    let mut fdef = ElementDef::new("face".to_string());
    fdef.properties.insert(
        "vertex_indices".to_string(),
        PropertyDef::new(
            "vertex_indices".to_string(),
            PropertyType::List(ScalarType::UChar, ScalarType::UInt),
        ),
    );
    fdef.count = mesh.triangles().len();
    header.elements.insert("vertex".to_string(), vdef.clone());
    header.elements.insert("face".to_string(), fdef.clone());
    let vertices: Vec<PlyVertex> = mesh
        .vertices()
        .iter()
        .map(|p| PlyVertex {
            xyz: [p.x, p.y, p.z],
        })
        .collect();
    let faces: Vec<PlyTriangle> = mesh
        .triangles()
        .iter()
        .map(|&indices| PlyTriangle { indices })
        .collect();
    super::write_atomic_with(path, |w| {
        Writer::<PlyVertex>::new().write_header(w, &header)?;
        Writer::<PlyVertex>::new().write_payload_of_element(w, &vertices, &vdef, &header)?;
        Writer::<PlyTriangle>::new().write_payload_of_element(w, &faces, &fdef, &header)?;
        Ok(())
    })
}

/// One property of every vertex of [`write_ply_fields`], one value per vertex, written as a
/// PLY `float` or `uchar`.
#[derive(Clone, Debug, PartialEq)]
pub enum PlyColumn {
    Float(String, Vec<f32>),
    UChar(String, Vec<u8>),
}

impl PlyColumn {
    fn name(&self) -> &str {
        match self {
            PlyColumn::Float(n, _) | PlyColumn::UChar(n, _) => n,
        }
    }
    fn len(&self) -> usize {
        match self {
            PlyColumn::Float(_, v) => v.len(),
            PlyColumn::UChar(_, v) => v.len(),
        }
    }
    fn scalar_type(&self) -> ScalarType {
        match self {
            PlyColumn::Float(..) => ScalarType::Float,
            PlyColumn::UChar(..) => ScalarType::UChar,
        }
    }
}

/// Writes a binary little-endian PLY whose `vertex` element has the `columns` as its
/// properties, in their order (x, y, z first for the viewers; the caller names them), and,
/// with `triangles`, a `face` element of `list uchar uint vertex_indices`; each comment a
/// `comment` line. Through [`super::write_atomic_with`]: a failure leaves no file behind.
/// Columns of unequal length, or a triangle that names no vertex, are an error (nothing
/// is written).
pub fn write_ply_fields(
    path: &Path,
    comments: &[String],
    columns: &[PlyColumn],
    triangles: Option<&[[u32; 3]]>,
) -> Result<(), IoError> {
    let n = columns.first().map_or(0, PlyColumn::len);
    if let Some(c) = columns.iter().find(|c| c.len() != n) {
        return Err(IoError::format(
            path,
            format!(
                "PLY property '{}' has {} values for {n} vertices",
                c.name(),
                c.len()
            ),
        ));
    }
    let faces = triangles.unwrap_or_default();
    if let Some(t) = faces.iter().find(|t| t.iter().any(|&i| i as usize >= n)) {
        return Err(IoError::format(
            path,
            format!("PLY face {t:?} names a vertex beyond the {n} vertices"),
        ));
    }
    let mut header = Header::new();
    header.encoding = Encoding::BinaryLittleEndian;
    header.comments = comments.to_vec();
    let mut vdef = ElementDef::new("vertex".to_string());
    for c in columns {
        vdef.properties.insert(
            c.name().to_string(),
            PropertyDef::new(c.name().to_string(), PropertyType::Scalar(c.scalar_type())),
        );
    }
    vdef.count = n;
    header.elements.insert("vertex".to_string(), vdef);
    let mut fdef = ElementDef::new("face".to_string());
    if triangles.is_some() {
        fdef.properties.insert(
            "vertex_indices".to_string(),
            PropertyDef::new(
                "vertex_indices".to_string(),
                PropertyType::List(ScalarType::UChar, ScalarType::UInt),
            ),
        );
        fdef.count = faces.len();
        header.elements.insert("face".to_string(), fdef.clone());
    }
    super::write_atomic_with(path, |w| {
        Writer::<PlyVertex>::new().write_header(w, &header)?;
        // the vertices row by row, each property's value in the column order
        let mut row = Vec::with_capacity(4 * columns.len());
        for i in 0..n {
            row.clear();
            for c in columns {
                match c {
                    PlyColumn::Float(_, v) => row.extend_from_slice(&v[i].to_le_bytes()),
                    PlyColumn::UChar(_, v) => row.push(v[i]),
                }
            }
            w.write_all(&row)?;
        }
        if triangles.is_some() {
            let faces: Vec<PlyTriangle> = faces
                .iter()
                .map(|&indices| PlyTriangle { indices })
                .collect();
            Writer::<PlyTriangle>::new().write_payload_of_element(w, &faces, &fdef, &header)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(bytes: &[u8]) -> Result<Vec<Point3>, String> {
        read_ply_from(std::io::Cursor::new(bytes), bytes.len() as u64).map(|r| r.vertices)
    }

    fn read_mesh(bytes: &[u8]) -> Result<PlyRead, String> {
        read_ply_from(std::io::Cursor::new(bytes), bytes.len() as u64)
    }

    #[test]
    fn faces_before_or_after_the_vertices_are_split_into_fans() {
        let verts = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n";
        let faces = "4 0 1 2 3\n3 0 2 3\n";
        let after = format!(
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nelement edge 1\nproperty int a\nend_header\n{verts}{faces}oops\n"
        );
        let r = read_mesh(after.as_bytes()).unwrap();
        assert_eq!(r.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
        assert_eq!((r.vertices.len(), r.faces), (4, 2));
        let before = format!(
            "ply\nformat ascii 1.0\nelement face 2\nproperty list uchar uint vertex_index\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nend_header\n{faces}{verts}"
        );
        assert_eq!(read_mesh(before.as_bytes()).unwrap().triangles, r.triangles);
        let bad = after.replace("3 0 2 3\n", "3 0 2 4\n");
        let e = read_mesh(bad.as_bytes()).unwrap_err();
        assert_eq!(
            e,
            "PLY face 1 refers to vertex 4, but there are only 4 vertices"
        );
        // a point cloud has no triangles
        let cloud = header(
            "ascii",
            "property float x\nproperty float y\nproperty float z\n",
            1,
        ) + "1 2 3\n";
        assert!(read_mesh(cloud.as_bytes()).unwrap().triangles.is_empty());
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
    fn fields_are_written_in_order_and_read_back_by_the_reader() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.ply");
        let cols = vec![
            PlyColumn::Float("x".into(), vec![1.5, 4.0, 0.0]),
            PlyColumn::Float("y".into(), vec![2.0, 5.0, 1.0]),
            PlyColumn::Float("z".into(), vec![3.0, 6.0, 0.0]),
            PlyColumn::Float("scalar_a".into(), vec![-0.25, 0.5, 0.0]),
            PlyColumn::UChar("red".into(), vec![7, 8, 9]),
        ];
        write_ply_fields(&path, &["c".into()], &cols, Some(&[[0, 1, 2]])).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let head = "ply\nformat binary_little_endian 1.0\ncomment c\nelement vertex 3\n\
                    property float x\nproperty float y\nproperty float z\n\
                    property float scalar_a\nproperty uchar red\nelement face 1\n\
                    property list uchar uint vertex_indices\nend_header\n";
        assert!(text.starts_with(head), "{text}");
        // 3 vertices of 4 floats and a byte, one face of a count and 3 indices
        assert_eq!(bytes.len(), head.len() + 3 * 17 + 13);
        let body = &bytes[head.len()..];
        assert_eq!(&body[12..16], &(-0.25f32).to_le_bytes());
        assert_eq!(body[16], 7);
        let back = read_ply_mesh(&path).unwrap();
        assert_eq!(back.vertices[1], Point3::new(4.0, 5.0, 6.0));
        assert_eq!(back.triangles, vec![[0, 1, 2]]);
        // unequal columns and a face beyond the vertices write nothing
        let bad = dir.path().join("bad.ply");
        let short = [cols[0].clone(), PlyColumn::UChar("red".into(), vec![1])];
        let e = write_ply_fields(&bad, &[], &short, None).unwrap_err();
        assert!(e.to_string().contains("'red' has 1 values for 3"), "{e}");
        let e = write_ply_fields(&bad, &[], &cols, Some(&[[0, 1, 3]])).unwrap_err();
        assert!(e.to_string().contains("beyond the 3 vertices"), "{e}");
        assert!(!bad.exists());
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
