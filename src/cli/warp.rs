//! `warpfit warp --cad CAD.stl --recipe R.json -o WARPED.stl [--max-edge MM] [--tolerance MM]
//! [--max-triangles N]`: the part as the recipe predicts it prints — the nominal mesh refined
//! to edges of at most `--max-edge` by splitting every longer edge at midpoints shared by both
//! sides (the mesh stays closed and the curved field is carried; slivers become strips:
//! `warpfit::geometry::refine::split`), with `--tolerance` further where the chordal error of
//! the warped surface is above it (as `compensate` refines), and every vertex mapped through `x' = x + Σ_e f_e u_e(x)` (EFFECTS.md "Conventions"). The
//! triangles the refinement needs are counted before anything is allocated: a CAD that needs
//! more than `--max-triangles` gets one line. CAD frame, mm. The output is binary STL
//! (float32 vertices). The inverse operation, the pre-deformed part, is `compensate`.

use std::path::PathBuf;

use rayon::prelude::*;
use warpfit::error::ModelError;
use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::refine::{
    refine, split_to_edge, RefineError, RefineOptions, DEFAULT_MAX_TRIANGLES,
};
use warpfit::geometry::Point3;
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// Recipe, fit or truth file; every parameter must be known.
    #[arg(long)]
    recipe: PathBuf,
    /// Output STL (binary).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Longest edge of the refined mesh, mm.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    max_edge: f64,
    /// Also split where the warped surface is farther than this from its flat triangles, mm
    /// (the chordal tolerance of `compensate`; default: the edge length alone decides).
    #[arg(long, allow_negative_numbers = true)]
    tolerance: Option<f64>,
    /// Fail rather than refine to more triangles than this.
    #[arg(long, default_value_t = DEFAULT_MAX_TRIANGLES)]
    max_triangles: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.max_edge.is_finite() && args.max_edge > 0.0) {
        anyhow::bail!(
            "--max-edge {} must be a positive length (mm)",
            args.max_edge
        );
    }
    if let Some(t) = args.tolerance {
        if !(t.is_finite() && t > 0.0) {
            anyhow::bail!("--tolerance {t} must be a positive length (mm)");
        }
    }
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let fit = FitFile::read(&args.recipe)?;
    // where regions meet, the fields fade out as `fit` and `compensate` model them
    let recipe =
        warpfit::model::regions::blend_recipe(&cad, &Recipe::from_fit(&fit, &args.recipe)?);
    let too_many = |e: RefineError| match e {
        e @ RefineError::TooManyTriangles { .. } => {
            let raise = if args.tolerance.is_some() {
                "--max-edge, --tolerance or --max-triangles"
            } else {
                "--max-edge or --max-triangles"
            };
            anyhow::anyhow!("{}: {e} (raise {raise})", args.cad.display())
        }
        other => anyhow::anyhow!("{}: {other}", args.cad.display()),
    };
    let split = split_to_edge(&cad, args.max_edge, args.max_triangles).map_err(too_many)?;
    let (mapped, triangles, chordal) = match args.tolerance {
        // then where the warp bends, as `compensate` refines
        Some(tolerance) => {
            let warp = |p: &Point3| -> Result<Point3, ModelError> { Ok(recipe.map(p)) };
            let opts = RefineOptions {
                tolerance,
                // shorter edges are only asked for by a jump of the field
                min_edge: tolerance,
                max_triangles: args.max_triangles,
                sample_spacing: warpfit::produce::compensation::sample_spacing(&recipe),
            };
            let r = refine(&split, &warp, &opts).map_err(too_many)?;
            let said = format!(
                ", chordal error at most {:.4} mm ({} triangles above {tolerance} mm at the shortest edge)",
                r.stats.max_chordal_error, r.stats.unresolved_triangles
            );
            (r.mapped, r.triangles, said)
        }
        None => (
            split.vertices().par_iter().map(|p| recipe.map(p)).collect(),
            split.triangles().to_vec(),
            String::new(),
        ),
    };
    drop(split);
    let warped = TriMesh::new(mapped, triangles).map_err(|e| {
        anyhow::anyhow!("{}: the warped mesh is invalid: {e}", args.recipe.display())
    })?;
    warpfit::io::write_stl(&args.output, &warped)?;
    outln!(
        "{}: {} → {} triangles (edges at most {} mm{chordal}) warped by {} effect(s); wrote {}",
        args.cad.display(),
        cad.triangles().len(),
        warped.triangles().len(),
        args.max_edge,
        recipe.items.len(),
        args.output.display()
    );
    Ok(())
}
