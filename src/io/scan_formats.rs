//! Reading a scan of any supported format into points in mm, scanner frame.
//!
//! The extension decides (`.ply`, `.e57`, `.pcd`, `.stl`, `.obj`, `.xyz`, `.txt`, `.csv`,
//! `.asc`, any case); a file with another extension is recognised by its first bytes (`ply`
//! magic, the `ASTM-E57` signature, a PCD header, or text). Then:
//!
//! - point clouds (PLY without faces, PCD, E57, XYZ text) give their points;
//! - scanned meshes (STL, PLY with faces, OBJ) give their vertices, each weighted by its
//!   share of the area, and samples inside triangles too coarse for the effects
//!   ([`super::surface`]; deterministic);
//! - a text file is a laser-profiler height grid when [`ScanOptions::grid`] gives its
//!   pitches ([`super::grid`]); without them, a text file of many columns is an error that
//!   says it looks like a grid;
//! - an E57 file with several scans gives one view per scan or one merged cloud
//!   ([`E57Mode`]; default merged: the file's poses put the scans in one frame).
//!
//! Coordinates are scaled into mm from [`ScanOptions::units`], by default the format's own
//! unit: metres for E57 (its standard), mm for every other format (they carry none).
//!
//! One reader per scan format gives a [`ScanRead`] in the file's own units;
//! [`read_scan_with`] scales it into mm.

use std::path::Path;

use crate::error::IoError;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::Point3;

use super::scan::{
    grid_without_pitch, mesh_scan, point_scan, scan_format, E57Mode, ScanFormat, ScanOptions,
    ScanRead, ScanSource, ScanView,
};
use super::units::LengthUnit;

/// Reads a scan with default options (the format's unit, E57 clouds merged, no grid) as
/// one list of points in mm. A scanned mesh's points come without their area weights: to fit
/// one, keep them with `read_scan_with(path, &Default::default())?.merged_view()`.
pub fn read_scan(path: &Path) -> Result<Vec<Point3>, IoError> {
    Ok(read_scan_with(path, &ScanOptions::default())?.merged_points())
}

/// Reads a scan (see the module doc): views in mm, with what the file was.
pub fn read_scan_with(path: &Path, opts: &ScanOptions) -> Result<ScanRead, IoError> {
    let format = scan_format(path)?;
    if opts.grid.is_some() && format != ScanFormat::Xyz {
        return Err(IoError::format(
            path,
            format!(
                "--grid-pitch reads text height grids (.csv, .txt, …); this file is {}",
                format.name()
            ),
        ));
    }
    let units = opts.units.unwrap_or(format.default_unit());
    let mut read = read_in_file_units(path, format, opts)?;
    read.units = units;
    let k = units.mm_per_unit();
    if k != 1.0 {
        for v in &mut read.views {
            units.to_mm(&mut v.points);
        }
        if let ScanSource::Mesh { mesh, sampling, .. } = &mut read.source {
            *mesh = scaled_mesh(mesh, k);
            *sampling = sampling.scaled(k);
        }
        for w in read.views.iter_mut().filter_map(|v| v.weights.as_mut()) {
            w.mesh = w.mesh.map(|m| m.scaled(k));
        }
    }
    Ok(read)
}

fn scaled_mesh(mesh: &TriMesh, k: f64) -> TriMesh {
    // scaling by k > 0 keeps every triangle valid unless it underflows its area: then the
    // unscaled mesh is kept for reporting (the points are scaled regardless)
    mesh.map_vertices(|p| Point3::from(p.coords * k))
        .unwrap_or_else(|_| mesh.clone())
}

pub(crate) fn read_in_file_units(
    path: &Path,
    format: ScanFormat,
    opts: &ScanOptions,
) -> Result<ScanRead, IoError> {
    let name = path.display().to_string();
    let fail = |m: String| IoError::format(path, m);
    match format {
        ScanFormat::Ply => {
            let ply = super::ply::read_ply_mesh(path)?;
            let file_points = ply.vertices.len();
            if ply.triangles.is_empty() {
                return Ok(point_scan(&name, format, ply.vertices));
            }
            let soup: Vec<[Point3; 3]> = ply
                .triangles
                .iter()
                .map(|t| t.map(|i| ply.vertices[i as usize]))
                .collect();
            match TriMesh::from_soup(&soup) {
                Ok((mesh, dropped)) => {
                    let counts = (file_points, unreferenced(file_points, &ply.triangles));
                    Ok(mesh_scan(&name, format, mesh, counts, dropped))
                }
                // faces that are all degenerate: the vertices are the scan
                Err(MeshError::Empty) => {
                    let mut r = point_scan(&name, format, ply.vertices);
                    r.warnings.push(format!(
                        "all {} faces are degenerate: the vertices are read as points",
                        ply.faces
                    ));
                    Ok(r)
                }
                Err(e) => Err(fail(e.to_string())),
            }
        }
        ScanFormat::Stl => {
            let read = super::stl::read_stl(path)?;
            let file_points = read.mesh.vertices().len();
            let mut r = mesh_scan(
                &name,
                format,
                read.mesh,
                (file_points, 0),
                read.dropped_degenerate,
            );
            let mut warnings = read.warnings;
            warnings.append(&mut r.warnings);
            r.warnings = warnings;
            Ok(r)
        }
        ScanFormat::Obj => {
            let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
            let obj = super::obj::parse_obj(&bytes).map_err(fail)?;
            let file_points = obj.vertices.len();
            if obj.triangles.is_empty() {
                return Ok(point_scan(&name, format, obj.vertices));
            }
            let soup: Vec<[Point3; 3]> = obj
                .triangles
                .iter()
                .map(|t| t.map(|i| obj.vertices[i as usize]))
                .collect();
            let (mesh, dropped) = TriMesh::from_soup(&soup).map_err(|e| match e {
                MeshError::Empty => {
                    fail(format!("all {} faces of the OBJ are degenerate", obj.faces))
                }
                e => fail(e.to_string()),
            })?;
            let counts = (file_points, unreferenced(file_points, &obj.triangles));
            Ok(mesh_scan(&name, format, mesh, counts, dropped))
        }
        ScanFormat::Pcd => {
            let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
            let c = super::pcd::parse_pcd(&bytes).map_err(fail)?;
            let mut r = point_scan(&name, format, c.points);
            r.file_points = c.width * c.height;
            r.dropped_invalid = c.dropped_invalid;
            r.warnings = c.warnings;
            Ok(r)
        }
        ScanFormat::E57 => read_e57(path, &name, opts.e57),
        ScanFormat::Xyz => read_text(path, &name, opts),
    }
}

/// How many of a file's `n` vertices no face uses.
fn unreferenced(n: usize, faces: &[[u32; 3]]) -> usize {
    let mut used = vec![false; n];
    for f in faces {
        for &i in f {
            if let Some(u) = used.get_mut(i as usize) {
                *u = true;
            }
        }
    }
    used.iter().filter(|u| !**u).count()
}

fn read_e57(path: &Path, name: &str, mode: E57Mode) -> Result<ScanRead, IoError> {
    let clouds = super::e57::read_e57_clouds(path)?;
    let dropped: usize = clouds.iter().map(|c| c.dropped_invalid).sum();
    let views: Vec<ScanView> = match mode {
        E57Mode::Merged => vec![ScanView {
            name: name.to_string(),
            points: clouds.into_iter().flat_map(|c| c.points).collect(),
            weights: None,
        }],
        E57Mode::Views => clouds
            .into_iter()
            .map(|c| ScanView {
                name: format!("{name}#{}", c.name),
                points: c.points,
                weights: None,
            })
            .collect(),
    };
    let valid: usize = views.iter().map(|v| v.points.len()).sum();
    Ok(ScanRead {
        format: ScanFormat::E57,
        views,
        source: ScanSource::Points,
        units: LengthUnit::M,
        file_points: valid + dropped,
        dropped_invalid: dropped,
        warnings: vec![],
    })
}

fn read_text(path: &Path, name: &str, opts: &ScanOptions) -> Result<ScanRead, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let fail = |m: String| IoError::format(path, m);
    // a text file that is not UTF-8 goes to the point-list reader, which names the line
    let text = std::str::from_utf8(&bytes).ok();
    if let Some(spec) = &opts.grid {
        let text = text.ok_or_else(|| fail("a height grid must be text (invalid UTF-8)".into()))?;
        let g = super::grid::parse_grid(text, spec).map_err(fail)?;
        let mut r = point_scan(name, ScanFormat::Xyz, g.points);
        r.source = ScanSource::Grid {
            rows: g.rows,
            columns: g.columns,
        };
        r.file_points = g.rows * g.columns;
        r.dropped_invalid = g.dropped_invalid;
        return Ok(r);
    }
    if let Some(message) = text.and_then(grid_without_pitch) {
        return Err(fail(message));
    }
    let points = super::xyz::read_xyz_bytes(&bytes).map_err(fail)?;
    Ok(point_scan(name, ScanFormat::Xyz, points))
}
