//! The 3D view's scene (`GET /api/fits/ID/view.bin`, INTERFACE.md "The 3D view's scene"): the
//! fit's points with their deviation, residual and view, the nominal CAD and the fitted,
//! warped part as triangle meshes, and the effect regions, in one compact binary file the
//! page's viewer (`web/src/view.js`, bundled into `web/dist/view.js`) reads into typed arrays without
//! parsing numbers. CAD frame, mm.
//!
//! Layout (little-endian): the four bytes `WFV1`; a `u32` length L; L bytes of a JSON header
//! padded with spaces to a multiple of 4; then the arrays the header's `arrays` lists, each
//! `{name, type, count}` with type `f32`, `u32` or `u8`, one after the other, each padded with
//! zero bytes to a multiple of 4. Positions are `f32` triples. The header also carries the
//! colour scale (the plots' RdBu stops, [`super::colour::RDBU`]) and its default clips (the
//! 99th percentile of |deviation| and of |residual| over the inliers kept, the points the
//! deviation map draws), so that the view's colours and colour bar are the plots'.
//!
//! The points are every point of the fit, or an even stride of at most `max_points`
//! ([`MAX_VIEW_POINTS`] for the browser). The fitted part is the CAD split to edges of a
//! 150th of its diagonal (at most [`MAX_VIEW_TRIANGLES`] triangles; coarser when that would be
//! more) with every vertex mapped by the fit's recipe, as `warpfit warp` does.

use std::path::Path;

use rayon::prelude::*;
use serde_json::json;

use super::colour::{clip, RDBU};
use super::PlotError;
use crate::fit::fitting::cloud::stride;
use crate::fit::fitting::CloudPoint;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::TriMesh;
use crate::geometry::refine::split_to_edge;
use crate::io::write_atomic;
use crate::model::fitfile::FitFile;
use crate::model::recipe::Recipe;

/// Most points the browser is sent.
pub const MAX_VIEW_POINTS: usize = 300_000;
/// Most triangles of the fitted part's mesh.
pub const MAX_VIEW_TRIANGLES: usize = 200_000;

/// One array of the scene.
enum Column {
    F32(String, Vec<f32>),
    U32(String, Vec<u32>),
    U8(String, Vec<u8>),
}

impl Column {
    fn describe(&self) -> serde_json::Value {
        let (name, ty, count) = match self {
            Column::F32(n, v) => (n, "f32", v.len()),
            Column::U32(n, v) => (n, "u32", v.len()),
            Column::U8(n, v) => (n, "u8", v.len()),
        };
        json!({"name": name, "type": ty, "count": count})
    }

    fn append(&self, out: &mut Vec<u8>) {
        match self {
            Column::F32(_, v) => v.iter().for_each(|x| out.extend(x.to_le_bytes())),
            Column::U32(_, v) => v.iter().for_each(|x| out.extend(x.to_le_bytes())),
            Column::U8(_, v) => out.extend(v),
        }
        out.resize(out.len().next_multiple_of(4), 0);
    }
}

/// The fit's part of the scene: views' names and effects' regions.
pub struct ViewFit<'a> {
    pub file: &'a FitFile,
    pub views: Vec<String>,
}

/// The scene of `points` (at most `max_points` of them), the nominal `cad` and, where the fit
/// file's effects make a recipe, the fitted part.
pub fn view_scene(
    points: &[CloudPoint],
    max_points: usize,
    cad: &TriMesh,
    fit: &ViewFit,
) -> Result<Vec<u8>, PlotError> {
    let kept: Vec<&CloudPoint> = points
        .iter()
        .step_by(stride(points.len(), max_points))
        .collect();
    // the colour scale of the points the fit counts, as the plots clip
    let inliers: Vec<&&CloudPoint> = kept.iter().filter(|p| p.inlier).collect();
    let mut columns = point_columns(&kept);
    let mut meshes = vec![mesh_columns("nominal", cad, &mut columns)];
    if let Some(fitted) = fitted_part(cad, fit.file) {
        meshes.push(mesh_columns("fitted", &fitted, &mut columns));
    }
    let header = json!({
        "format": "warpfit 3D view scene",
        "units": "mm",
        "frame": "CAD",
        "points": kept.len(),
        "points_in_fit": points.len(),
        "views": fit.views,
        "clip": {
            "deviation": clip(inliers.iter().map(|p| p.deviation.abs()).collect()),
            "residual": clip(inliers.iter().map(|p| p.residual.abs()).collect()),
        },
        "colours": RDBU.iter().map(|c| [c.0, c.1, c.2]).collect::<Vec<_>>(),
        "meshes": meshes,
        "regions": regions(fit.file),
        "arrays": columns.iter().map(Column::describe).collect::<Vec<_>>(),
    });
    Ok(encode(&header, &columns))
}

/// Writes [`view_scene`] to `path`, atomically.
pub fn write_view(
    path: &Path,
    points: &[CloudPoint],
    max_points: usize,
    cad: &TriMesh,
    fit: &ViewFit,
) -> Result<(), PlotError> {
    let bytes = view_scene(points, max_points, cad, fit)?;
    write_atomic(path, &bytes)?;
    Ok(())
}

fn encode(header: &serde_json::Value, columns: &[Column]) -> Vec<u8> {
    let mut text = header.to_string().into_bytes();
    text.resize(text.len().next_multiple_of(4), b' ');
    let mut out = Vec::with_capacity(8 + text.len());
    out.extend(b"WFV1");
    out.extend((text.len() as u32).to_le_bytes());
    out.extend(text);
    for c in columns {
        c.append(&mut out);
    }
    out
}

fn point_columns(kept: &[&CloudPoint]) -> Vec<Column> {
    let position = kept
        .iter()
        .flat_map(|p| [p.q.x as f32, p.q.y as f32, p.q.z as f32])
        .collect();
    let float = |f: fn(&CloudPoint) -> f64| kept.iter().map(|p| f(p) as f32).collect();
    vec![
        Column::F32("points.position".into(), position),
        Column::F32("points.deviation".into(), float(|p| p.deviation)),
        Column::F32("points.residual".into(), float(|p| p.residual)),
        Column::U8(
            "points.view".into(),
            kept.iter().map(|p| p.view.min(255) as u8).collect(),
        ),
        Column::U8(
            "points.inlier".into(),
            kept.iter().map(|p| u8::from(p.inlier)).collect(),
        ),
    ]
}

/// Appends `mesh`'s positions and indices as `NAME.position`, `NAME.index`; its header entry.
fn mesh_columns(name: &str, mesh: &TriMesh, columns: &mut Vec<Column>) -> serde_json::Value {
    columns.push(Column::F32(
        format!("{name}.position"),
        mesh.vertices()
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect(),
    ));
    columns.push(Column::U32(
        format!("{name}.index"),
        mesh.triangles().iter().flatten().copied().collect(),
    ));
    json!({"name": name, "vertices": mesh.vertices().len(), "triangles": mesh.triangles().len()})
}

/// The CAD split fine enough to show the warp, each vertex mapped by the fit's recipe (None:
/// no effect with every parameter known, or a CAD that does not split).
fn fitted_part(cad: &TriMesh, file: &FitFile) -> Option<TriMesh> {
    let (recipe, _) = Recipe::from_fit_known(file).ok()?;
    if recipe.items.is_empty() {
        return None;
    }
    let recipe = crate::model::regions::blend_recipe(cad, &recipe);
    let diagonal = cad.bounding_box().diagonal();
    let mut edge = diagonal / 150.0;
    let split = loop {
        match split_to_edge(cad, edge, MAX_VIEW_TRIANGLES) {
            Ok(s) => break s,
            Err(_) if edge < diagonal => edge *= 2.0,
            Err(_) => return None,
        }
    };
    let mapped = split
        .vertices()
        .par_iter()
        .map(|p| DisplacementField::map(&recipe, p))
        .collect();
    TriMesh::new(mapped, split.triangles().to_vec()).ok()
}

/// Each effect's region: its effect, region name and box (CAD frame, as the fit file holds
/// it).
fn regions(file: &FitFile) -> Vec<serde_json::Value> {
    file.effects
        .iter()
        .map(|e| {
            json!({
                "effect": e.effect,
                "name": e.name.clone().unwrap_or_else(|| e.effect.clone()),
                "min": e.region.min,
                "max": e.region.max,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Point3, Vector3};

    fn root() -> std::path::PathBuf {
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    /// The scene read back by its own layout: (header, arrays by name as raw bytes).
    fn decode(bytes: &[u8]) -> (serde_json::Value, Vec<(String, String, Vec<u8>)>) {
        assert_eq!(&bytes[..4], b"WFV1");
        let len = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
        assert_eq!(len % 4, 0);
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
        let mut at = 8 + len;
        let mut arrays = Vec::new();
        for a in header["arrays"].as_array().unwrap() {
            let ty = a["type"].as_str().unwrap().to_string();
            let size = if ty == "u8" { 1 } else { 4 };
            let n = a["count"].as_u64().unwrap() as usize * size;
            arrays.push((
                a["name"].as_str().unwrap().into(),
                ty,
                bytes[at..at + n].to_vec(),
            ));
            at = (at + n).next_multiple_of(4);
        }
        assert_eq!(at, bytes.len(), "nothing after the last array");
        (header, arrays)
    }

    fn f32s(bytes: &[u8]) -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    /// The curled bar's fit file and CAD; points on its top face with a planted deviation.
    #[test]
    fn the_scene_holds_the_points_the_cad_and_the_part_warped_by_the_fit() {
        let cad = crate::io::read_mesh(&root().join("scans/bar-curl.stl"))
            .unwrap()
            .mesh;
        let file = FitFile::read(&root().join("fits/bar-curl.json")).unwrap();
        let points: Vec<CloudPoint> = (0..1001)
            .map(|i| CloudPoint {
                view: (i % 3) as u32,
                q: Point3::new(-40.0 + 0.08 * i as f64, 1.0, 2.0),
                normal: Vector3::z(),
                deviation: 0.001 * (i as f64 - 500.0),
                residual: 1e-4 * (i % 7) as f64,
                inlier: i % 10 != 0,
            })
            .collect();
        let fit = ViewFit {
            file: &file,
            views: vec!["a".into(), "b".into(), "c".into()],
        };
        let bytes = view_scene(&points, 250, &cad, &fit).unwrap();
        let (header, arrays) = decode(&bytes);
        // an even stride of 5 keeps 201 of 1001
        assert_eq!(header["points"], 201);
        assert_eq!(header["points_in_fit"], 1001);
        let get = |name: &str| &arrays.iter().find(|a| a.0 == name).unwrap().2;
        let pos = f32s(get("points.position"));
        let dev = f32s(get("points.deviation"));
        for (k, p) in points.iter().step_by(5).enumerate() {
            assert_eq!(pos[3 * k], p.q.x as f32);
            assert_eq!(dev[k], p.deviation as f32);
            assert_eq!(get("points.view")[k], p.view as u8);
            assert_eq!(get("points.inlier")[k], u8::from(p.inlier));
        }
        // the clip is the 99th percentile of the kept inliers' |deviation|
        let mut inlier: Vec<f64> = points
            .iter()
            .step_by(5)
            .filter(|p| p.inlier)
            .map(|p| p.deviation.abs())
            .collect();
        let p99 = crate::stats::quantile_in_place(&mut inlier, 0.99).unwrap();
        let clip = header["clip"]["deviation"].as_f64().unwrap();
        assert_eq!(clip, p99);
        assert!((clip - 0.495).abs() < 0.006, "{clip}");
        // the nominal mesh as read
        let nominal = f32s(get("nominal.position"));
        assert_eq!(nominal.len(), 3 * cad.vertices().len());
        assert_eq!(nominal[0], cad.vertices()[0].x as f32);
        // the fitted part: every vertex where the fit's recipe maps a point of the CAD
        let (recipe, _) = Recipe::from_fit_known(&file).unwrap();
        let recipe = crate::model::regions::blend_recipe(&cad, &recipe);
        let fitted = f32s(get("fitted.position"));
        let index = get("fitted.index");
        assert!(
            fitted.len() / 3 > 1000,
            "split fine enough to show the curl"
        );
        assert_eq!(
            index.len() / 4 / 3,
            header["meshes"][1]["triangles"].as_u64().unwrap() as usize
        );
        let corner = cad.vertices()[0];
        let mapped = DisplacementField::map(&recipe, &corner);
        let nearest = fitted
            .chunks_exact(3)
            .map(|v| (Point3::new(v[0] as f64, v[1] as f64, v[2] as f64) - mapped).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1e-4,
            "the CAD's corner, warped, is a vertex: {nearest} mm"
        );
        assert!((mapped - corner).norm() > 0.01, "the curl moves the corner");
        assert_eq!(
            header["regions"].as_array().unwrap().len(),
            file.effects.len()
        );
        assert_eq!(header["colours"].as_array().unwrap().len(), RDBU.len());
    }

    #[test]
    fn a_fit_without_effects_has_no_fitted_part() {
        let cad = crate::io::read_mesh(&root().join("scans/bar-curl.stl"))
            .unwrap()
            .mesh;
        let file = FitFile::new(vec![]);
        let fit = ViewFit {
            file: &file,
            views: vec![],
        };
        let (header, arrays) = decode(&view_scene(&[], MAX_VIEW_POINTS, &cad, &fit).unwrap());
        assert_eq!(header["points"], 0);
        assert_eq!(header["meshes"].as_array().unwrap().len(), 1);
        assert_eq!(arrays.len(), 7);
    }
}
