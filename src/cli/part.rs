//! `warpfit part NAME -o OUT.stl` (INTERFACE.md): writes a reference part as binary STL,
//! mm, minimum corner at the origin.

use std::path::PathBuf;

use warpfit::parts::{part_description, reference_part, PART_NAMES};

#[derive(clap::Args)]
#[command(after_help = parts_help())]
pub struct Args {
    /// The part: tensile-bar, frame, cube, trapezoid-box or slab.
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
    s
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mesh = reference_part(&args.name)?;
    warpfit::io::write_stl(&args.output, &mesh)?;
    println!(
        "{}: {} ({}, {} triangles)",
        args.output.display(),
        args.name,
        part_description(&args.name).unwrap_or(""),
        mesh.triangles().len()
    );
    Ok(())
}
