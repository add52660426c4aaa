//! `warpfit distance --mesh MESH.stl --points POINTS -o OUT.csv`: the signed distance of
//! every given point to a mesh (`warpfit::geometry::distance::MeshDistance`: exact closest point on
//! the BVH, sign from the angle-weighted pseudo-normal, positive outside the solid), in the
//! mesh's frame, mm. The points are read as a scan (PLY float or double, XYZ text, E57) and
//! are not registered: they must already be in the mesh's frame.
//!
//! `OUT.csv` has one row per point, in input order:
//! `signed_distance,closest_x,closest_y,closest_z,triangle` (shortest round-trip decimals,
//! so every f64 reads back exactly; NaN for a non-finite point).

use std::io::Write;
use std::path::PathBuf;

use warpfit::geometry::distance::MeshDistance;

#[derive(clap::Args)]
pub struct Args {
    /// The mesh (STL, mm).
    #[arg(long)]
    mesh: PathBuf,
    /// The points (any scan format; a mesh is sampled), in the mesh's frame.
    #[arg(long)]
    points: PathBuf,
    #[command(flatten)]
    scan_input: super::input::ScanInput,
    #[command(flatten)]
    cad_input: super::input::CadInput,
    /// Output CSV: signed_distance,closest_x,closest_y,closest_z,triangle.
    #[arg(short = 'o', long)]
    output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mesh = args.cad_input.read(&args.mesh)?.mesh;
    let points = args.scan_input.read_points(&args.points)?;
    let index =
        MeshDistance::new(&mesh).map_err(|e| anyhow::anyhow!("{}: {e}", args.mesh.display()))?;
    let closest = index.closest_batch(&points);
    warpfit::io::write_atomic_with(&args.output, |w| {
        writeln!(w, "signed_distance,closest_x,closest_y,closest_z,triangle")?;
        for c in &closest {
            writeln!(
                w,
                "{:?},{:?},{:?},{:?},{}",
                c.signed_distance, c.point.x, c.point.y, c.point.z, c.triangle
            )?;
        }
        Ok(())
    })?;
    outln!(
        "{}: signed distances of {} points to {} ({} triangles{}); wrote {}",
        args.points.display(),
        points.len(),
        args.mesh.display(),
        index.triangle_count(),
        if index.is_closed() {
            ""
        } else {
            ", open: signs from face normals near open edges"
        },
        args.output.display()
    );
    Ok(())
}
