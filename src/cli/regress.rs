//! `warpfit regress` (INTERFACE.md): fit each effect parameter of a study against the process
//! factors; write MODEL.json and one Fig. 3-like PNG per effect.

use std::path::{Path, PathBuf};

use anyhow::Context;

use warpfit::produce::regression::{regress, summary_lines, Study};

#[derive(clap::Args)]
pub struct Args {
    /// Study CSV in long format (columns material, binder_entry_pct, orientation_deg, scale,
    /// effect, param, value, std_error; others ignored).
    #[arg(
        long,
        value_name = "S.csv",
        required_unless_present = "fits",
        conflicts_with = "fits"
    )]
    pub study: Option<PathBuf>,
    /// Instead of --study: a folder of fit files (*.json) that carry their `factors`.
    #[arg(long, value_name = "DIR")]
    pub fits: Option<PathBuf>,
    /// The model file to write.
    #[arg(short, long, value_name = "MODEL.json")]
    pub output: PathBuf,
    /// Folder for the plots (EFFECT.png); default: next to the model as MODEL.EFFECT.png.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Do not write plots.
    #[arg(long)]
    pub no_plots: bool,
}

fn plot_path(output: &Path, dir: Option<&Path>, effect: &str) -> PathBuf {
    match dir {
        Some(d) => d.join(format!("{effect}.png")),
        None => {
            let stem = output
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "model".into());
            output.with_file_name(format!("{stem}.{effect}.png"))
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = match (&args.study, &args.fits) {
        (Some(p), _) => Study::read_csv(p)?,
        (None, Some(d)) => Study::from_fit_dir(d)?,
        (None, None) => anyhow::bail!("give --study S.csv or --fits DIR"),
    };
    let model = regress(&study)?;
    model.write(&args.output)?;
    outln!(
        "wrote {} ({} parameters from {} rows of {})",
        args.output.display(),
        model.models.len(),
        study.rows.len(),
        study.source.display()
    );
    for line in summary_lines(&model) {
        outln!("  {line}");
    }
    if !args.no_plots {
        if let Some(d) = &args.plots {
            std::fs::create_dir_all(d)
                .with_context(|| format!("{}: cannot create", d.display()))?;
        }
        for effect in model.effects() {
            let path = plot_path(&args.output, args.plots.as_deref(), &effect);
            warpfit::plot::regression::plot_effect(&model, &study, &effect, &path)?;
            outln!("wrote {}", path.display());
        }
    }
    Ok(())
}
