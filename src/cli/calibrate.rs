//! `warpfit calibrate` (INTERFACE.md): compensation factors from prints made with and without
//! pre-compensation — from a re-print table, or from the fits of the two prints and the
//! recipe that was applied.

use std::path::PathBuf;

use warpfit::model::fitfile::FitFile;
use warpfit::produce::calibrate::{calibrate, read_reprints, reprints_from_fits};

#[derive(clap::Args)]
pub struct Args {
    /// Re-print table: columns effect, precompensation_mm, uncompensated_mm, compensated_mm.
    #[arg(long, value_name = "R.csv", required_unless_present = "before", conflicts_with_all = ["before", "after", "recipe"])]
    pub reprints: Option<PathBuf>,
    /// Fit of the print made without compensation.
    #[arg(long, value_name = "FIT", requires_all = ["after", "recipe"])]
    pub before: Option<PathBuf>,
    /// Fit of the print made from the compensated geometry.
    #[arg(long, value_name = "FIT", requires_all = ["before", "recipe"])]
    pub after: Option<PathBuf>,
    /// The recipe (fit file with factors) that made the compensated geometry.
    #[arg(long, value_name = "FIT", requires_all = ["before", "after"])]
    pub recipe: Option<PathBuf>,
    /// The factors file to write.
    #[arg(short, long, value_name = "FACTORS.json")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (rows, sources) = match (&args.reprints, &args.before, &args.after, &args.recipe) {
        (Some(r), ..) => (read_reprints(r)?, vec![r.display().to_string()]),
        (None, Some(b), Some(a), Some(r)) => {
            let rows = reprints_from_fits(
                &FitFile::read(b)?,
                &FitFile::read(a)?,
                &FitFile::read(r)?,
                r,
            )?;
            (
                rows,
                [b, a, r].iter().map(|p| p.display().to_string()).collect(),
            )
        }
        _ => anyhow::bail!("give --reprints R.csv, or --before FIT --after FIT --recipe FIT"),
    };
    let mut cal = calibrate(&rows)?;
    cal.sources = sources;
    cal.write(&args.output)?;
    outln!("wrote {}", args.output.display());
    for (e, f) in &cal.factors {
        let se = f
            .std_error
            .map(|s| format!("± {s:.3}"))
            .unwrap_or_else(|| "(no std error: one row)".into());
        outln!(
            "  {e}: factor {:.3} {se}, gain {:.3}, {} row(s)",
            f.factor,
            f.gain,
            f.rows
        );
    }
    Ok(())
}
