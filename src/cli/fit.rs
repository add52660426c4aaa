//! `warpfit fit --cad CAD.stl --scan SCAN [--scan SCAN2 …] --effects LIST -o FIT.json`
//! (INTERFACE.md): registers the views and fits the effects jointly; writes the fit file,
//! a summary on the terminal and plots.

use std::path::{Path, PathBuf};

use super::progress::Bar;
use anyhow::Context;
use indexmap::IndexMap;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use warpfit::fitfile::FitFile;
use warpfit::fitting::{FitOptions, View};

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// A scan (PLY, XYZ, E57) in its scanner frame; repeat for several views of one part.
    #[arg(long, required = true)]
    scan: Vec<PathBuf>,
    /// Comma-separated effects: curling, trapezoid, blocked_shrinkage, pincushion, shrinkage,
    /// and freeform (a smooth net fitted to what the others leave; not in by default).
    #[arg(long, value_delimiter = ',', required = true)]
    effects: Vec<String>,
    /// Output fit file (JSON).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// A fit or truth file whose registration(s) start the fit instead of the search.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Process factors of the print, stored in the fit (`material=PolyPor,binder_entry_pct=15,…`
    /// or a JSON object).
    #[arg(long)]
    factors: Option<String>,
    /// Folder for the plots (default: beside the fit file, named after it).
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Do not write plots.
    #[arg(long)]
    no_plots: bool,
    /// No summary on the terminal.
    #[arg(long, short = 'q')]
    quiet: bool,
}

fn progress(quiet: bool) -> Bar {
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{spinner} fitting [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    Bar(bar)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let init = match &args.init {
        Some(p) => Some(FitFile::read(p)?),
        None => None,
    };
    let mut views = Vec::new();
    for (i, path) in args.scan.iter().enumerate() {
        let points = warpfit::io::read_scan(path)?;
        let initial = match &init {
            Some(f) => {
                let reg = f
                    .views
                    .get(i)
                    .map(|v| v.registration)
                    .unwrap_or(f.registration);
                Some(reg.to_isometry().with_context(|| {
                    args.init
                        .as_ref()
                        .map_or(String::new(), |p| p.display().to_string())
                })?)
            }
            None => None,
        };
        views.push(View {
            name: path.display().to_string(),
            points,
            initial,
        });
    }
    let factors = match &args.factors {
        Some(t) => warpfit::report::parse_factors(t, "--factors")?,
        None => IndexMap::new(),
    };
    let bar = progress(args.quiet);
    let full =
        warpfit::full_fit::fit_all(&cad, &views, &args.effects, &FitOptions::default(), &bar)?;
    bar.0.finish_and_clear();
    let file = full.fit_file(&args.cad.display().to_string(), factors);
    file.write(&args.output)?;
    if !args.no_plots {
        let dir = args.plots.clone().unwrap_or_else(|| {
            args.output
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default()
        });
        let stem = args
            .output
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| "fit".into());
        let mut written = warpfit::plot::fit::write_fit_plots(&full.fit, &cad, &dir, &stem)?;
        if let Some(a) = &full.assessment {
            let path = dir.join(format!("{stem}.lack_of_fit.png"));
            warpfit::plot::lack_of_fit::write_lack_of_fit_plot(a, &path)?;
            written.push(path);
        }
        if !args.quiet {
            for w in written {
                eprintln!("plot: {}", w.display());
            }
        }
    }
    if !args.quiet {
        print!("{}", full.summary(&args.output));
    }
    Ok(())
}
