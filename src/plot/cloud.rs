//! Coloured PLY files for 3D viewers (CloudCompare, ParaView; INTERFACE.md "The deviation
//! cloud"): the fit's points with their deviation and residual (`warpfit fit --deviations`),
//! and the compensated mesh with its pre-deformation (`warpfit compensate --preview`).
//! CAD frame, mm; binary little-endian through [`crate::io::ply::write_ply_fields`], atomic.
//!
//! Per-point values are `float` properties named `scalar_…`: CloudCompare loads a property of
//! that prefix as a scalar field without asking, ParaView shows every property as an array.
//! `red green blue` (`uchar`) are the plots' diverging scale ([`super::colour`]) of the
//! deviation (cloud) or the pre-deformation (preview), clipped at the 99th percentile of its
//! magnitude over the file, as the deviation map is: red outward, blue inward. The clip is in
//! a `comment` of the header.

use std::path::Path;

use super::colour::{clip, diverging};
use super::PlotError;
use crate::fit::fitting::cloud::stride;
use crate::fit::fitting::CloudPoint;
use crate::geometry::{Point3, Vector3};
use crate::io::ply::{write_ply_fields, PlyColumn};
use crate::produce::compensation::Compensated;

/// The properties of the deviation cloud's vertices, in the file's order.
pub const CLOUD_PROPERTIES: [&str; 13] = [
    "x",
    "y",
    "z",
    "nx",
    "ny",
    "nz",
    "scalar_deviation",
    "scalar_residual",
    "scalar_inlier",
    "scalar_view",
    "red",
    "green",
    "blue",
];

/// Writes `points` (at most `max` of them, an even stride when there are more) as the
/// deviation cloud, and returns how many it wrote.
pub fn write_deviation_cloud(
    path: &Path,
    points: &[CloudPoint],
    max: usize,
) -> Result<usize, PlotError> {
    let kept: Vec<&CloudPoint> = points.iter().step_by(stride(points.len(), max)).collect();
    let scale = clip(kept.iter().map(|p| p.deviation.abs()).collect());
    let positions: Vec<Point3> = kept.iter().map(|p| p.q).collect();
    let normals: Vec<Vector3> = kept.iter().map(|p| p.normal).collect();
    let mut columns = xyz_and_normals(&positions, &normals);
    let float = |name: &str, f: &dyn Fn(&CloudPoint) -> f64| {
        PlyColumn::Float(name.into(), kept.iter().map(|p| f(p) as f32).collect())
    };
    columns.push(float("scalar_deviation", &|p| p.deviation));
    columns.push(float("scalar_residual", &|p| p.residual));
    columns.push(float("scalar_inlier", &|p| f64::from(u8::from(p.inlier))));
    columns.push(float("scalar_view", &|p| f64::from(p.view)));
    let deviations: Vec<f64> = kept.iter().map(|p| p.deviation).collect();
    columns.extend(colours(&deviations, scale));
    let comments = vec![
        "written by warpfit: deviation cloud (mm, CAD frame)".to_string(),
        "scalar_deviation: signed distance to the nominal CAD, + outside the material".into(),
        "scalar_residual: signed distance to the fitted, warped part".into(),
        format!(
            "red green blue: scalar_deviation on the plots' RdBu scale, clipped at +-{scale:.4} mm"
        ),
    ];
    write_ply_fields(path, &comments, &columns, None)?;
    Ok(kept.len())
}

/// Writes the compensated mesh of `comp` with, per vertex, the nominal normal `nx ny nz` and
/// `scalar_predisplacement` ([`Compensated::predisplacement`]), coloured by it.
pub fn write_preview(path: &Path, comp: &Compensated) -> Result<(), PlotError> {
    let pre = comp.predisplacement();
    let normals: Vec<Vector3> = pre.iter().map(|(n, _)| *n).collect();
    let along: Vec<f64> = pre.iter().map(|(_, d)| *d).collect();
    let scale = clip(along.iter().map(|d| d.abs()).collect());
    let mut columns = xyz_and_normals(comp.mesh.vertices(), &normals);
    columns.push(PlyColumn::Float(
        "scalar_predisplacement".into(),
        along.iter().map(|&d| d as f32).collect(),
    ));
    columns.extend(colours(&along, scale));
    let comments = vec![
        "written by warpfit: compensated mesh (mm, CAD frame)".to_string(),
        "scalar_predisplacement: (compensated - nominal vertex) . nominal normal, + outward"
            .into(),
        format!(
            "red green blue: scalar_predisplacement on the plots' RdBu scale, clipped at +-{scale:.4} mm"
        ),
    ];
    write_ply_fields(path, &comments, &columns, Some(comp.mesh.triangles()))?;
    Ok(())
}

/// `x y z nx ny nz` as `float` columns.
fn xyz_and_normals(positions: &[Point3], normals: &[Vector3]) -> Vec<PlyColumn> {
    let mut columns = Vec::with_capacity(13);
    for (a, name) in ["x", "y", "z"].into_iter().enumerate() {
        columns.push(PlyColumn::Float(
            name.into(),
            positions.iter().map(|p| p[a] as f32).collect(),
        ));
    }
    for (a, name) in ["nx", "ny", "nz"].into_iter().enumerate() {
        columns.push(PlyColumn::Float(
            name.into(),
            normals.iter().map(|n| n[a] as f32).collect(),
        ));
    }
    columns
}

/// `red green blue` of `values` on the diverging scale clipped at ±`scale`.
fn colours(values: &[f64], scale: f64) -> [PlyColumn; 3] {
    let rgb: Vec<_> = values.iter().map(|&v| diverging(v, scale)).collect();
    [
        PlyColumn::UChar("red".into(), rgb.iter().map(|c| c.0).collect()),
        PlyColumn::UChar("green".into(), rgb.iter().map(|c| c.1).collect()),
        PlyColumn::UChar("blue".into(), rgb.iter().map(|c| c.2).collect()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(k: u32, deviation: f64) -> CloudPoint {
        CloudPoint {
            view: k % 2,
            q: Point3::new(f64::from(k), 0.5, -1.0),
            normal: Vector3::z(),
            deviation,
            residual: 0.5 * deviation,
            inlier: k != 3,
        }
    }

    /// The header names the properties in [`CLOUD_PROPERTIES`]' order, the stride thins to
    /// `max`, and a row holds the point's values and its colour.
    #[test]
    fn the_cloud_lists_its_properties_and_thins_by_an_even_stride() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.ply");
        let points: Vec<CloudPoint> = (0..10).map(|k| point(k, 0.01 * f64::from(k))).collect();
        assert_eq!(write_deviation_cloud(&path, &points, 4).unwrap(), 4);
        let bytes = std::fs::read(&path).unwrap();
        let end = b"end_header\n";
        let at = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
        let head = String::from_utf8_lossy(&bytes[..at]);
        let props: Vec<&str> = head
            .lines()
            .filter_map(|l| l.strip_prefix("property "))
            .map(|l| l.rsplit(' ').next().unwrap())
            .collect();
        assert_eq!(props, CLOUD_PROPERTIES);
        assert!(head.contains("element vertex 4\n"), "{head}");
        assert!(head.contains("format binary_little_endian 1.0\n"), "{head}");
        // 10 floats and 3 bytes a row; rows of points 0, 3, 6, 9
        assert_eq!(bytes.len() - at, 4 * 43);
        let row = &bytes[at + 43..at + 86];
        let f = |i: usize| f32::from_le_bytes(row[4 * i..4 * i + 4].try_into().unwrap());
        assert_eq!([f(0), f(6), f(7), f(8), f(9)], [3.0, 0.03, 0.015, 0.0, 1.0]);
        let c = diverging(0.03, clip(vec![0.0, 0.03, 0.06, 0.09]));
        assert_eq!(&row[40..43], &[c.0, c.1, c.2]);
    }
}
