//! `warpfit info FILE [--json]` (INTERFACE.md): what a mesh or a scan holds. A `.stl` is a
//! mesh; anything else is read as a scan (PLY, E57, XYZ text).

use std::path::PathBuf;

use serde_json::json;
use warpfit::geometry::Cuboid;
use warpfit::io::{is_mesh_path, read_mesh, read_scan, scan_format, MeshRead};

#[derive(clap::Args)]
pub struct Args {
    /// An STL mesh, or a scan (.ply, .e57, .xyz, .txt, .csv, .asc).
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let value = if is_mesh_path(&args.file) {
        mesh_info(&args.file, &read_mesh(&args.file)?)
    } else {
        let format = scan_format(&args.file)?;
        let points = read_scan(&args.file)?;
        let b = Cuboid::bounding(&points)
            .ok_or_else(|| anyhow::anyhow!("{}: no points", args.file.display()))?;
        json!({
            "file": args.file.display().to_string(),
            "kind": "scan",
            "format": format.name(),
            "points": points.len(),
            "min": b.min,
            "max": b.max,
            "size": b.extent(),
        })
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_text(&value);
    }
    Ok(())
}

fn mesh_info(path: &std::path::Path, read: &MeshRead) -> serde_json::Value {
    let m = &read.mesh;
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
        "dropped_degenerate": read.dropped_degenerate,
    })
}

fn print_text(v: &serde_json::Value) {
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
    println!(
        "{}: {} ({})",
        v["file"].as_str().unwrap_or(""),
        v["kind"].as_str().unwrap_or(""),
        v["format"].as_str().unwrap_or("")
    );
    if v["kind"] == "mesh" {
        println!("  triangles:    {}", v["triangles"]);
        println!("  vertices:     {}", v["vertices"]);
        if v["closed"] == true {
            println!("  closed:       yes");
        } else {
            println!("  closed:       no ({} open edges)", v["open_edges"]);
        }
        println!(
            "  bounding box: min {} max {} mm",
            triple("min"),
            triple("max")
        );
        println!("  size:         {} mm", triple("size"));
        match v["volume"].as_f64() {
            Some(vol) => println!("  volume:       {vol:.3} mm³"),
            None => println!("  volume:       n/a (the mesh is not closed)"),
        }
        println!(
            "  area:         {:.3} mm²",
            v["area"].as_f64().unwrap_or(f64::NAN)
        );
        println!(
            "  dropped degenerate triangles: {}",
            v["dropped_degenerate"]
        );
    } else {
        println!("  points:       {}", v["points"]);
        println!(
            "  bounding box: min {} max {} mm",
            triple("min"),
            triple("max")
        );
        println!("  size:         {} mm", triple("size"));
    }
}
