//! `warpfit info FILE [--json]` (INTERFACE.md): what a mesh or a scan holds. A `.stl` is a
//! mesh (read with `--cad-units`); anything else is read as a scan (`--scan-units`, grids
//! with `--grid-pitch`). A mesh also says what the scan readers make of it (`scan_sampling`:
//! its vertices area-weighted, and samples inside coarse triangles), and a scanned mesh (PLY with faces, OBJ) reports the mesh and its vertices as `points`.

use std::path::PathBuf;

use serde_json::json;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::Cuboid;
use warpfit::io::{is_mesh_path, E57Mode, ScanRead, ScanSource};

#[derive(clap::Args)]
pub struct Args {
    /// An STL mesh, or a scan (.ply, .pcd, .e57, .obj, .xyz, .txt, .csv, .asc).
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    scan_input: super::input::ScanInput,
    #[command(flatten)]
    cad_input: super::input::CadInput,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let value = if is_mesh_path(&args.file) {
        let read = args.cad_input.read(&args.file)?;
        let mut v = mesh_info(&args.file, &read.mesh, read.dropped_degenerate);
        v["units"] = json!(args.cad_input.cad_units.unwrap_or_default().name());
        let (_, weights) = warpfit::io::surface::mesh_points(&read.mesh, 0);
        if let Some(sampling) = &weights.mesh {
            v["scan_sampling"] = sampling_json(sampling);
        }
        v
    } else {
        let read = args.scan_input.read(&args.file, E57Mode::Views)?;
        scan_info(&args.file, &read)?
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_text(&value)?;
    }
    Ok(())
}

fn sampling_json(s: &warpfit::io::surface::MeshSampling) -> serde_json::Value {
    json!({
        "method": warpfit::io::surface::METHOD,
        "points": s.points(),
        "vertex_points": s.vertex_points,
        "vertices_left_out": s.vertices_left_out,
        "coarse_edge_mm": s.coarse_edge_mm,
        "coarse_triangles": s.coarse_triangles,
        "interior_samples": s.interior_samples,
        "mean_edge_mm": s.mean_edge_mm,
    })
}

fn scan_info(path: &std::path::Path, read: &ScanRead) -> anyhow::Result<serde_json::Value> {
    let all = read.views.iter().flat_map(|v| v.points.iter());
    let b =
        Cuboid::bounding(all).ok_or_else(|| anyhow::anyhow!("{}: no points", path.display()))?;
    let mut v = match &read.source {
        ScanSource::Mesh {
            mesh,
            sampling,
            dropped_degenerate,
        } => {
            let mut v = mesh_info(path, mesh, *dropped_degenerate);
            v["points"] = json!(read.file_points);
            v["scan_sampling"] = sampling_json(sampling);
            v
        }
        source => {
            let mut v = json!({
                "file": path.display().to_string(),
                "kind": "scan",
                "points": read.point_count(),
                "min": b.min,
                "max": b.max,
                "size": b.extent(),
                "dropped_invalid": read.dropped_invalid,
            });
            if let ScanSource::Grid { rows, columns } = source {
                v["grid"] = json!({"rows": rows, "columns": columns});
            }
            if read.views.len() > 1 {
                v["views"] = read
                    .views
                    .iter()
                    .map(|w| json!({"name": w.name, "points": w.points.len()}))
                    .collect();
            }
            v
        }
    };
    v["format"] = json!(read.format.name());
    v["units"] = json!(read.units.name());
    Ok(v)
}

fn mesh_info(path: &std::path::Path, m: &TriMesh, dropped_degenerate: usize) -> serde_json::Value {
    let b = m.bounding_box();
    let closed = m.is_closed();
    json!({
        "file": path.display().to_string(),
        "kind": "mesh",
        "format": "STL",
        "triangles": m.triangles().len(),
        "vertices": m.vertices().len(),
        "closed": closed,
        "open_edges": m.open_edge_count(),
        "min": b.min,
        "max": b.max,
        "size": b.extent(),
        // the enclosed volume only means something for a closed surface
        "volume": closed.then(|| m.signed_volume()),
        "area": m.total_area(),
        "dropped_degenerate": dropped_degenerate,
    })
}

fn print_text(v: &serde_json::Value) -> anyhow::Result<()> {
    let triple = |key: &str| -> String {
        let a: Vec<String> = v[key]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|x| format!("{:.4}", x.as_f64().unwrap_or(f64::NAN)))
                    .collect()
            })
            .unwrap_or_default();
        format!("({})", a.join(", "))
    };
    outln!(
        "{}: {} ({}, read in {})",
        v["file"].as_str().unwrap_or(""),
        v["kind"].as_str().unwrap_or(""),
        v["format"].as_str().unwrap_or(""),
        v["units"].as_str().unwrap_or("mm")
    );
    if v["kind"] == "mesh" {
        outln!("  triangles:    {}", v["triangles"]);
        outln!("  vertices:     {}", v["vertices"]);
        if v["closed"] == true {
            outln!("  closed:       yes");
        } else {
            outln!("  closed:       no ({} open edges)", v["open_edges"]);
        }
        outln!(
            "  bounding box: min {} max {} mm",
            triple("min"),
            triple("max")
        );
        outln!("  size:         {} mm", triple("size"));
        match v["volume"].as_f64() {
            Some(vol) => outln!("  volume:       {vol:.3} mm³"),
            None => outln!("  volume:       n/a (the mesh is not closed)"),
        }
        outln!(
            "  area:         {:.3} mm²",
            v["area"].as_f64().unwrap_or(f64::NAN)
        );
        outln!(
            "  dropped degenerate triangles: {}",
            v["dropped_degenerate"]
        );
        if let Some(n) = v["scan_sampling"]["points"].as_u64() {
            let s = &v["scan_sampling"];
            outln!(
                "  as a scan:    {n} points: {} vertices weighted by area, {} samples inside {} triangles longer than {:.4} mm (mean edge {:.4} mm)",
                s["vertex_points"],
                s["interior_samples"],
                s["coarse_triangles"],
                s["coarse_edge_mm"].as_f64().unwrap_or(f64::NAN),
                s["mean_edge_mm"].as_f64().unwrap_or(f64::NAN)
            );
        }
    } else {
        outln!("  points:       {}", v["points"]);
        if let Some(g) = v.get("grid") {
            outln!(
                "  height grid:  {} profiles × {} points",
                g["rows"],
                g["columns"]
            );
        }
        if v["dropped_invalid"].as_u64().unwrap_or(0) > 0 {
            outln!("  dropped:      {} invalid", v["dropped_invalid"]);
        }
        if let Some(views) = v["views"].as_array() {
            for w in views {
                outln!(
                    "  view:         {} ({} points)",
                    w["name"].as_str().unwrap_or(""),
                    w["points"]
                );
            }
        }
        outln!(
            "  bounding box: min {} max {} mm",
            triple("min"),
            triple("max")
        );
        outln!("  size:         {} mm", triple("size"));
    }
    Ok(())
}
