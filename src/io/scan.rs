//! What a scan read from a file is: its format (from the extension, else from the first
//! bytes), the options of reading it, its views and where its points came from (a point
//! cloud, or a scanned mesh's vertices with their area weights). The readers themselves are in
//! [`super::scan_formats`], which builds these from each format.

use std::path::Path;
use std::str::FromStr;

use crate::error::IoError;
use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

use super::grid::{self, GridSpec};
use super::surface;
use super::units::LengthUnit;
use super::weights::{MeshSampling, PointWeights};

/// A scan file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanFormat {
    Ply,
    Xyz,
    E57,
    Pcd,
    Stl,
    Obj,
}

impl ScanFormat {
    pub fn name(self) -> &'static str {
        match self {
            ScanFormat::Ply => "PLY",
            ScanFormat::Xyz => "XYZ text",
            ScanFormat::E57 => "E57",
            ScanFormat::Pcd => "PCD",
            ScanFormat::Stl => "STL",
            ScanFormat::Obj => "OBJ",
        }
    }

    /// The unit of a file of this format when nobody says otherwise.
    pub fn default_unit(self) -> LengthUnit {
        match self {
            ScanFormat::E57 => LengthUnit::M,
            _ => LengthUnit::Mm,
        }
    }
}

/// How the scans of an E57 file with several point clouds are returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum E57Mode {
    /// One cloud: the file's poses already put every scan in the file's frame.
    #[default]
    Merged,
    /// One view per point cloud (each registered on its own by the fit).
    Views,
}

impl FromStr for E57Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "merged" | "merge" => Ok(E57Mode::Merged),
            "views" | "view" => Ok(E57Mode::Views),
            other => Err(format!("unknown E57 mode '{other}' (known: merged, views)")),
        }
    }
}

/// How to read a scan.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScanOptions {
    /// The unit of the file's coordinates; `None`: the format's own
    /// ([`ScanFormat::default_unit`]).
    pub units: Option<LengthUnit>,
    /// Read a text file as a height grid with these pitches.
    pub grid: Option<GridSpec>,
    pub e57: E57Mode,
}

/// One view of a scan: points in mm, in that view's scanner frame.
#[derive(Clone, Debug)]
pub struct ScanView {
    /// The file, or `FILE#NAME` for one scan of an E57 file read as views.
    pub name: String,
    pub points: Vec<Point3>,
    /// The points' weights (a scanned mesh's area weights); `None`: each point weighs 1.
    pub weights: Option<PointWeights>,
}

/// What the file was, beyond its points.
#[derive(Clone, Debug)]
pub enum ScanSource {
    /// A point cloud (PLY, PCD, E57, XYZ text).
    Points,
    /// A laser-profiler height grid of `rows` profiles by `columns` points.
    Grid { rows: usize, columns: usize },
    /// A scanned mesh (STL, PLY with faces, OBJ), in mm: its vertices (and, in coarse
    /// triangles, interior samples) area-weighted, as `sampling` says.
    Mesh {
        mesh: TriMesh,
        sampling: MeshSampling,
        dropped_degenerate: usize,
    },
}

/// A scan as read: its views (one unless an E57 file is read as views) and what it was.
#[derive(Clone, Debug)]
pub struct ScanRead {
    pub format: ScanFormat,
    pub views: Vec<ScanView>,
    pub source: ScanSource,
    /// The unit the file was read in (its coordinates were scaled from it into mm).
    pub units: LengthUnit,
    /// Points (or mesh vertices, or grid cells) as the file holds them, valid or not.
    pub file_points: usize,
    /// Records dropped as invalid (NaN, invalid state, grid sentinels).
    pub dropped_invalid: usize,
    /// Odd but readable things, one line each, without the path.
    pub warnings: Vec<String>,
}

impl ScanRead {
    /// Every view's points in one list (views in order).
    pub fn merged_points(self) -> Vec<Point3> {
        self.views.into_iter().flat_map(|v| v.points).collect()
    }
    /// Every view in one, named after the first: the only view as it is (a scanned mesh with
    /// its weights), or several views' points merged (E57 scans, which carry no weights).
    pub fn merged_view(mut self) -> ScanView {
        if self.views.len() == 1 {
            return self.views.remove(0);
        }
        let name = self
            .views
            .first()
            .map(|v| v.name.clone())
            .unwrap_or_default();
        ScanView {
            name,
            points: self.merged_points(),
            weights: None,
        }
    }
    pub fn point_count(&self) -> usize {
        self.views.iter().map(|v| v.points.len()).sum()
    }
}

/// The lower-case extension of `path`, if any.
pub(crate) fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

/// The format of a scan file: by extension, else by content.
pub fn scan_format(path: &Path) -> Result<ScanFormat, IoError> {
    match extension(path).as_deref() {
        Some("ply") => return Ok(ScanFormat::Ply),
        Some("e57") => return Ok(ScanFormat::E57),
        Some("pcd") => return Ok(ScanFormat::Pcd),
        Some("stl") => return Ok(ScanFormat::Stl),
        Some("obj") => return Ok(ScanFormat::Obj),
        Some("xyz" | "txt" | "csv" | "asc") => return Ok(ScanFormat::Xyz),
        _ => {}
    }
    use std::io::Read;
    let mut head = Vec::with_capacity(512);
    std::fs::File::open(path)
        .and_then(|f| f.take(512).read_to_end(&mut head))
        .map_err(|e| IoError::io(path, e))?;
    let text = std::str::from_utf8(&head).ok().filter(|t| {
        !t.is_empty()
            && t.chars()
                .all(|c| !c.is_control() || c == '\n' || c == '\r' || c == '\t')
    });
    if head.starts_with(b"ply\n") || head.starts_with(b"ply\r\n") {
        Ok(ScanFormat::Ply)
    } else if head.starts_with(b"ASTM-E57") {
        Ok(ScanFormat::E57)
    } else if text.is_some_and(looks_like_pcd) {
        Ok(ScanFormat::Pcd)
    } else if text.is_some() {
        Ok(ScanFormat::Xyz)
    } else {
        Err(IoError::format(
            path,
            "unknown scan format: the extension is not .ply, .e57, .pcd, .stl, .obj, .xyz, .txt, .csv or .asc and the content is none of these",
        ))
    }
}

/// A PCD header: `# .PCD` or a `VERSION` line first (after comments).
fn looks_like_pcd(head: &str) -> bool {
    head.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && (!l.starts_with('#') || l.contains(".PCD")))
        .is_some_and(|l| l.starts_with("# .PCD") || l.starts_with("VERSION"))
}

/// A mesh as a scan: its vertices area-weighted, coarse triangles sampled inside
/// ([`surface::mesh_points`]); `unreferenced`: the file's vertices no face used.
pub(crate) fn mesh_scan(
    name: &str,
    format: ScanFormat,
    mesh: TriMesh,
    (file_points, unreferenced): (usize, usize),
    dropped_degenerate: usize,
) -> ScanRead {
    let (points, weights) = surface::mesh_points(&mesh, unreferenced);
    let sampling = weights.mesh.expect("a mesh's weights describe it");
    let mut warnings = Vec::new();
    if sampling.vertices_left_out > 0 {
        warnings.push(format!(
            "{} vertices are in no triangle: left out (a scanned mesh's vertices are weighted by their triangles' area)",
            sampling.vertices_left_out
        ));
    }
    ScanRead {
        format,
        views: vec![ScanView {
            name: name.to_string(),
            points,
            weights: Some(weights),
        }],
        source: ScanSource::Mesh {
            mesh,
            sampling,
            dropped_degenerate,
        },
        units: LengthUnit::Mm,
        file_points,
        dropped_invalid: 0,
        warnings,
    }
}

/// A plain point list.
pub(crate) fn point_scan(name: &str, format: ScanFormat, points: Vec<Point3>) -> ScanRead {
    ScanRead {
        format,
        file_points: points.len(),
        views: vec![ScanView {
            name: name.to_string(),
            points,
            weights: None,
        }],
        source: ScanSource::Points,
        units: LengthUnit::Mm,
        dropped_invalid: 0,
        warnings: vec![],
    }
}

/// The error for a text file that looks like a height grid but came without pitches.
pub(crate) fn grid_without_pitch(text: &str) -> Option<String> {
    grid::grid_shape(text).map(|(r, c)| {
        format!(
            "looks like a laser-profiler height grid of {r}×{c} ({r} profiles of {c} heights), not a point list: give --grid-pitch DX,DY[,DZ] to read it as one"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::read_scan;

    #[test]
    fn unknown_extensions_are_sniffed() {
        let dir = tempfile::tempdir().unwrap();
        let text = dir.path().join("scan.pts");
        std::fs::write(&text, "1 2 3\n4 5 6\n").unwrap();
        assert_eq!(scan_format(&text).unwrap(), ScanFormat::Xyz);
        assert_eq!(read_scan(&text).unwrap().len(), 2);
        let ply = dir.path().join("scan.bin");
        super::super::ply::write_ply(&ply, &[Point3::new(1.0, 2.0, 3.0)], true).unwrap();
        assert_eq!(scan_format(&ply).unwrap(), ScanFormat::Ply);
        let junk = dir.path().join("scan.dat");
        std::fs::write(&junk, [0u8, 1, 2, 3, 200]).unwrap();
        let e = scan_format(&junk).unwrap_err().to_string();
        assert!(
            e.contains("scan.dat") && e.contains("unknown scan format"),
            "{e}"
        );
        let upper = dir.path().join("SCAN.PLY");
        assert_eq!(scan_format(&upper).unwrap(), ScanFormat::Ply);
        let pcd = dir.path().join("cloud.data");
        std::fs::write(&pcd, "# .PCD v.7\nVERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n").unwrap();
        assert_eq!(scan_format(&pcd).unwrap(), ScanFormat::Pcd);
        assert_eq!(read_scan(&pcd).unwrap(), vec![Point3::new(1.0, 2.0, 3.0)]);
    }

    #[test]
    fn options_parse() {
        assert_eq!("Views".parse::<E57Mode>().unwrap(), E57Mode::Views);
        assert!("all"
            .parse::<E57Mode>()
            .unwrap_err()
            .contains("merged, views"));
    }
}
