//! `warpfit warp --cad CAD.stl --recipe R.json -o WARPED.stl [--max-edge MM]`: the part as
//! the recipe predicts it prints — the nominal mesh refined uniformly (no edge longer than
//! `--max-edge`, so the curved field is carried) and every vertex mapped through
//! `x' = x + Σ_e f_e u_e(x)` (EFFECTS.md "Conventions"). CAD frame, mm. The output is binary
//! STL (float32 vertices). The inverse operation, the pre-deformed part, is `compensate`.

use std::path::PathBuf;

use warpfit::geometry::ffd::DisplacementField;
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
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.max_edge.is_finite() && args.max_edge > 0.0) {
        anyhow::bail!(
            "--max-edge {} must be a positive length (mm)",
            args.max_edge
        );
    }
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let fit = FitFile::read(&args.recipe)?;
    // where regions meet, the fields fade out as `fit` and `compensate` model them
    let recipe =
        warpfit::model::regions::blend_recipe(&cad, &Recipe::from_fit(&fit, &args.recipe)?);
    let refined = cad.refined_uniform(args.max_edge);
    let warped = refined.map_vertices(|p| recipe.map(p)).map_err(|e| {
        anyhow::anyhow!("{}: the warped mesh is invalid: {e}", args.recipe.display())
    })?;
    warpfit::io::write_stl(&args.output, &warped)?;
    outln!(
        "{}: {} triangles warped by {} effect(s); wrote {}",
        args.cad.display(),
        warped.triangles().len(),
        recipe.items.len(),
        args.output.display()
    );
    Ok(())
}
