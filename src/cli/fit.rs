//! `warpfit fit --cad CAD.stl --scan SCAN [--scan SCAN2 …] --effects LIST -o FIT.json`
//! (INTERFACE.md): registers the views and fits the effects jointly; writes the fit file,
//! a summary on the terminal and plots.

use std::path::{Path, PathBuf};

use anyhow::Context;
use indexmap::IndexMap;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use warpfit::fitfile::{EffectRecord, FitFile, Registration, ResidualSummary, ViewRecord};
use warpfit::fitting::{self, Fit, FitOptions, View};

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// A scan (PLY, XYZ, E57) in its scanner frame; repeat for several views of one part.
    #[arg(long, required = true)]
    scan: Vec<PathBuf>,
    /// Comma-separated effects: curling, trapezoid, blocked_shrinkage, pincushion, shrinkage.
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

/// Parses `k=v,k=v` (numbers stay numbers) or a JSON object.
pub fn parse_factors(text: &str) -> anyhow::Result<IndexMap<String, serde_json::Value>> {
    let t = text.trim();
    if t.starts_with('{') {
        let v: IndexMap<String, serde_json::Value> =
            serde_json::from_str(t).context("--factors is not a JSON object")?;
        return Ok(v);
    }
    let mut out = IndexMap::new();
    for part in t.split(',').filter(|s| !s.trim().is_empty()) {
        let (k, v) = part
            .split_once('=')
            .with_context(|| format!("--factors: '{part}' is not KEY=VALUE"))?;
        let v = v.trim();
        let value = match v.parse::<f64>() {
            Ok(x) if x.is_finite() => serde_json::json!(x),
            _ => serde_json::json!(v),
        };
        out.insert(k.trim().to_string(), value);
    }
    Ok(out)
}

fn progress(quiet: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{spinner} fitting [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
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
                    format!(
                        "{}",
                        args.init
                            .as_ref()
                            .map_or(String::new(), |p| p.display().to_string())
                    )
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
        Some(t) => parse_factors(t)?,
        None => IndexMap::new(),
    };
    let bar = progress(args.quiet);
    let fit = fitting::fit(&cad, &views, &args.effects, &FitOptions::default(), &bar)?;
    bar.finish_and_clear();
    let file = fit_file(&fit, &args, factors);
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
        let written = warpfit::plot::fit::write_fit_plots(&fit, &cad, &dir, &stem)?;
        if !args.quiet {
            for w in written {
                eprintln!("plot: {}", w.display());
            }
        }
    }
    if !args.quiet {
        print!("{}", summary(&fit, &args.output));
    }
    Ok(())
}

/// The fit file of INTERFACE.md with the project's extras.
pub fn fit_file(fit: &Fit, args: &Args, factors: IndexMap<String, serde_json::Value>) -> FitFile {
    let effects = fit
        .effects
        .iter()
        .map(|fe| {
            let mut rec = EffectRecord::from_instance(&fe.instance);
            for (m, spec) in fe.instance.effect().params().iter().enumerate() {
                if let Some(reason) = &fe.null_reason[m] {
                    rec.params.insert(spec.name.to_string(), None);
                    rec.std_error.insert(spec.name.to_string(), None);
                    rec.reasons.insert(spec.name.to_string(), reason.clone());
                } else {
                    rec.std_error.insert(spec.name.to_string(), fe.std_error[m]);
                }
            }
            rec
        })
        .collect();
    let mut file = FitFile::new(effects);
    file.registration = Registration::from_isometry(&fit.views[0].scan_to_cad);
    file.views = fit
        .views
        .iter()
        .map(|v| ViewRecord {
            scan: v.name.clone(),
            registration: Registration::from_isometry(&v.scan_to_cad),
            n_points: Some(v.n_points),
            n_inliers: Some(v.n_inliers),
            rms: Some(v.rms),
        })
        .collect();
    file.residual = Some(ResidualSummary {
        rms: fit.rms,
        n_points: fit.n_points,
        n_inliers: fit.n_inliers,
        rms_before: Some(fit.rms_rigid),
    });
    file.factors = factors;
    let corr: Vec<Vec<f64>> = (0..fit.correlation.nrows())
        .map(|i| {
            (0..fit.correlation.ncols())
                .map(|j| fit.correlation[(i, j)])
                .collect()
        })
        .collect();
    file.extra.insert(
        "cad".into(),
        serde_json::json!(args.cad.display().to_string()),
    );
    file.extra.insert(
        "solver".into(),
        serde_json::json!({
            "method": "joint robust fit: argmin trust region (Steihaug) on the Gauss-Newton model of a Huber cost, correspondences re-computed per outer iteration",
            "termination": fit.termination,
            "outer_iterations": fit.outer_iterations,
            "sigma_mm": fit.sigma,
        }),
    );
    file.extra.insert(
        "correlation".into(),
        serde_json::json!({ "params": fit.param_names, "matrix": corr }),
    );
    file.extra.insert(
        "coverage".into(),
        serde_json::json!(fit
            .views
            .iter()
            .map(|v| serde_json::json!({
                "scan": v.name,
                "upside_down": v.upside_down,
                "inliers_by_face": {"-X": v.face_coverage[0], "+X": v.face_coverage[1], "-Y": v.face_coverage[2],
                                    "+Y": v.face_coverage[3], "-Z": v.face_coverage[4], "+Z": v.face_coverage[5]},
            }))
            .collect::<Vec<_>>()),
    );
    file.extra.insert(
        "warpfit_version".into(),
        serde_json::json!(env!("CARGO_PKG_VERSION")),
    );
    file
}

/// The human summary: parameter ± standard error, RMS before and after.
pub fn summary(fit: &Fit, output: &Path) -> String {
    let mut s = String::new();
    for v in &fit.views {
        s.push_str(&format!(
            "view {}: {} points, {} inliers, rms {:.4} mm{}\n",
            v.name,
            v.n_points,
            v.n_inliers,
            v.rms,
            if v.upside_down { " (upside down)" } else { "" }
        ));
    }
    for fe in &fit.effects {
        s.push_str(&format!("{}:\n", fe.instance.effect().name()));
        for (m, spec) in fe.instance.effect().params().iter().enumerate() {
            match (&fe.null_reason[m], fe.std_error[m]) {
                (Some(reason), _) => s.push_str(&format!("  {:<7} null — {}\n", spec.name, reason)),
                (None, Some(se)) => s.push_str(&format!(
                    "  {:<7} {:>12.6} ± {:.6} {}\n",
                    spec.name,
                    fe.instance.params()[m],
                    se,
                    spec.unit
                )),
                (None, None) => s.push_str(&format!(
                    "  {:<7} {:>12.6} (fixed) {}\n",
                    spec.name,
                    fe.instance.params()[m],
                    spec.unit
                )),
            }
        }
    }
    s.push_str(&format!(
        "rms against the nominal after rigid registration {:.4} mm; against the fitted warpage {:.4} mm ({} of {} points inliers; stopped: {:?})\nwrote {}\n",
        fit.rms_rigid,
        fit.rms,
        fit.n_inliers,
        fit.n_points,
        fit.termination,
        output.display()
    ));
    s
}
