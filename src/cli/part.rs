//! `warpfit part NAME -o OUT.stl` (INTERFACE.md): writes a reference part as binary STL,
//! mm, minimum corner at the origin.

use std::path::PathBuf;

use warpfit::model::composites::{composite_description, composite_part, COMPOSITE_NAMES};
use warpfit::model::parts::{part_description, reference_part, PART_NAMES};

#[derive(clap::Args)]
#[command(after_help = parts_help())]
pub struct Args {
    /// The part: tensile-bar, frame, cube, trapezoid-box or slab; or a composite:
    /// bar-with-tower, l-bracket, benchmark.
    name: String,
    /// Output STL (binary).
    #[arg(short, long)]
    output: PathBuf,
}

fn parts_help() -> String {
    let mut s = String::from("Reference parts (mm, minimum corner at the origin):\n");
    for name in PART_NAMES {
        s.push_str(&format!(
            "  {name:<14} {}\n",
            part_description(name).unwrap_or("")
        ));
    }
    s.push_str("Composite parts (for `warpfit regions` and `warpfit recipe`):\n");
    for name in COMPOSITE_NAMES {
        s.push_str(&format!(
            "  {name:<14} {}\n",
            composite_description(name).unwrap_or("")
        ));
    }
    s
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (mesh, description) = match composite_part(&args.name) {
        Some(m) => (m?, composite_description(&args.name)),
        None => (reference_part(&args.name)?, part_description(&args.name)),
    };
    warpfit::io::write_stl(&args.output, &mesh)?;
    outln!(
        "{}: {} ({}, {} triangles)",
        args.output.display(),
        args.name,
        description.unwrap_or(""),
        mesh.triangles().len()
    );
    Ok(())
}
