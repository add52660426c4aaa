//! `warpfit fit --cad CAD.stl --scan SCAN [--scan SCAN2 …] --effects LIST|--regions FILE -o FIT.json`
//! (INTERFACE.md): registers the views and fits the effects jointly; writes the fit file,
//! a summary on the terminal and plots, and with `--deviations` the deviation cloud (a PLY
//! of the fit's points with scalar fields, [`warpfit::plot::cloud`]).

use std::path::{Path, PathBuf};

use super::progress::Bar;
use anyhow::Context;
use indexmap::IndexMap;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use warpfit::fit::fitting::{self, bodies::BodiesFit, FitOptions, View};
use warpfit::model::fitfile::FitFile;
use warpfit::plot::scene::write_scene_plot;
use warpfit::scan::segment::{BodySize, SegmentOptions};

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// A scan (PLY, PCD, E57, XYZ text, a height grid, or a scanned mesh: STL, PLY with
    /// faces, OBJ) in its scanner frame; repeat for several views of one part.
    #[arg(long, required = true)]
    scan: Vec<PathBuf>,
    #[command(flatten)]
    scan_input: super::input::ScanInput,
    #[command(flatten)]
    cad_input: super::input::CadInput,
    /// E57 files of several scans: `merged` (one cloud, posed by the file) or `views`
    /// (one view per scan, each registered on its own).
    #[arg(long, value_name = "MODE", default_value = "merged")]
    e57: warpfit::io::E57Mode,
    /// Comma-separated effects: curling, trapezoid, blocked_shrinkage, pincushion, shrinkage,
    /// each on the CAD's bounding box, and freeform (a smooth net fitted to what the others
    /// leave; not in by default).
    #[arg(long, value_delimiter = ',', required_unless_present = "regions")]
    effects: Vec<String>,
    /// A regions file (JSON, INTERFACE.md "Regions"): effects on sub-cuboids of the part,
    /// fitted jointly, each named after its region in the fit file. Instead of --effects.
    /// With a CAD of several bodies (a build job), each body is found in the scans,
    /// registered and fitted on its own; the fit file lists `bodies`.
    #[arg(long, conflicts_with = "effects")]
    regions: Option<PathBuf>,
    /// Output fit file (JSON).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// A fit or truth file whose registration(s) start the fit instead of the search.
    #[arg(long, conflicts_with = "rest")]
    init: Option<PathBuf>,
    /// The face of the CAD that lay on the table (-x, +x, -y, +y, -z, +z; -z: as printed),
    /// one per --scan: only poses that put it down are compared, where a symmetric part
    /// would otherwise tie (down: the table the segmentation found, else the scanner's −Z).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = parse_face)]
    rest: Vec<fitting::Face>,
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
    /// Keep every point: no search for the table, fixtures and other objects.
    #[arg(long)]
    keep_clutter: bool,
    /// Write the deviation cloud: the fit's points (CAD frame, mm) as a binary PLY with
    /// normals, scalar_deviation, scalar_residual, scalar_inlier, scalar_view and colours
    /// (INTERFACE.md "The deviation cloud"; CloudCompare loads the scalar fields).
    #[arg(long, value_name = "DEV.ply")]
    deviations: Option<PathBuf>,
    /// At most N points in the deviation cloud, an even stride over the points (default:
    /// every point).
    #[arg(long, value_name = "N", requires = "deviations", value_parser = super::parse_at_least_one)]
    deviations_max: Option<usize>,
}

fn parse_face(text: &str) -> Result<fitting::Face, String> {
    fitting::Face::parse(text).ok_or_else(|| {
        format!(
            "'{text}' is not a face of the CAD: one of {}",
            fitting::tie::FACE_NAMES
        )
    })
}

fn progress(quiet: bool) -> Bar {
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    // debug lines on stderr would be drawn over
    if quiet || super::log::debugging() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{spinner} fitting [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    Bar(bar)
}

/// `quiet` (the global `-q`): no progress bar and no summary either.
pub fn run(args: Args, quiet: bool) -> anyhow::Result<()> {
    if let Some(path) = &args.deviations {
        super::require_output_folder(path, "--deviations")?;
    }
    let cad = args.cad_input.read(&args.cad)?.mesh;
    super::require_closed_cad(&args.cad, &cad, "the effects")?;
    let init = match &args.init {
        Some(p) => Some(FitFile::read(p)?),
        None => None,
    };
    let mut views = Vec::new();
    let read: Vec<warpfit::io::ScanView> = args
        .scan
        .iter()
        .map(|path| Ok(args.scan_input.read(path, args.e57)?.views))
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    for (i, view) in read.into_iter().enumerate() {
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
            name: view.name,
            points: view.points,
            weights: view.weights,
            initial,
        });
    }
    let factors = match &args.factors {
        Some(t) => warpfit::fit::report::parse_factors(t, "--factors")?,
        None => IndexMap::new(),
    };
    let bar = progress(quiet);
    if !args.rest.is_empty() && args.rest.len() != views.len() {
        anyhow::bail!(
            "--rest gives {} face(s) for {} view(s): give one per --scan, in their order (e.g. --rest -z,+z)",
            args.rest.len(),
            views.len()
        );
    }
    let opts = FitOptions {
        segment: (!args.keep_clutter).then(SegmentOptions::default),
        rest: args.rest.iter().map(|f| Some(*f)).collect(),
        cloud: args.deviations.as_ref().map(|_| cloud_max(&args)),
        ..FitOptions::default()
    };
    // a regions file places effects on regions, and a CAD of several bodies is a build job
    // whose parts are found, registered and fitted each on its own
    let job = match &args.regions {
        Some(path) => {
            let regions = warpfit::model::regions::Regions::load(path)?.resolve(&cad)?;
            fitting::bodies::fit_bodies(&cad, &views, &regions, &opts, &bar)?
        }
        None => BodiesFit::single(
            &cad,
            fitting::fit(&cad, &views, &args.effects, &opts, &bar)?,
        ),
    };
    bar.0.finish_and_clear();
    let file = job.fit_file(&args.cad.display().to_string(), factors);
    file.write(&args.output)?;
    if !args.no_plots {
        write_plots(&args, &job, &views, opts.segment.as_ref())?;
    }
    if let Some(path) = &args.deviations {
        // every body's points (one CAD frame), thinned again where the bodies' sum is over
        let points: Vec<_> = job
            .bodies
            .iter()
            .flat_map(|b| b.fit.cloud.iter().copied())
            .collect();
        let n = warpfit::plot::cloud::write_deviation_cloud(path, &points, cloud_max(&args))?;
        tracing::info!(file = %path.display(), points = n, "deviation cloud: {} ({n} points)", path.display());
    }
    if !quiet {
        out!("{}", job.summary(&args.output));
    }
    Ok(())
}

/// The most points of the deviation cloud.
fn cloud_max(args: &Args) -> usize {
    args.deviations_max.unwrap_or(usize::MAX)
}

/// The plots of each body's fit (named after the body when the CAD has several) and of each
/// view that lost points to clutter.
fn write_plots(
    args: &Args,
    job: &BodiesFit,
    views: &[View],
    segment: Option<&SegmentOptions>,
) -> anyhow::Result<()> {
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
    let mut written = Vec::new();
    for b in &job.bodies {
        let name = match job.bodies.len() {
            1 => stem.clone(),
            _ => format!("{stem}_body{}", b.index),
        };
        written.extend(warpfit::plot::fit::write_fit_plots(
            &b.fit, &b.mesh, &dir, &name,
        )?);
        // a tie the hint left: what each of its poses would have given
        if let Some(tie) = b.fit.tie.as_ref().filter(|t| !t.harmless) {
            let path = dir.join(format!("{name}.tie.png"));
            let scans: Vec<&str> = b.fit.views.iter().map(|v| v.name.as_str()).collect();
            let title = format!("{}: the poses of the tie, chosen first", scans.join(", "));
            warpfit::plot::tie::write_tie_plot(tie, &title, &path)?;
            written.push(path);
        }
        // two views that trade with the net: what the net holds where they cannot tell
        let net = b.fit.check.freeform.as_ref();
        if let Some((net, trade)) = net.and_then(|n| Some((n, n.trade.as_ref()?))) {
            if trade.traded > 0 && trade.holds {
                let path = dir.join(format!("{name}.views_trade.png"));
                let scans: Vec<&str> = b.fit.views.iter().map(|v| v.name.as_str()).collect();
                let title = format!("{}: what the views cannot tell", scans.join(", "));
                warpfit::plot::trade::write_trade_plot(net, trade, &title, &path)?;
                written.push(path);
            }
        }
    }
    let sizes: Vec<BodySize> = job
        .bodies
        .iter()
        .map(|b| BodySize::of_mesh(&b.mesh))
        .collect();
    // the scene of each view that lost points to clutter: its segmentation again (the
    // same points give the same result)
    let lost = job.bodies[0]
        .fit
        .views
        .iter()
        .any(|v| !v.left_out.is_empty());
    let target = match &sizes[..] {
        [_] if lost => Some(
            warpfit::geometry::distance::MeshDistance::new(&job.bodies[0].mesh)
                .map_err(|e| anyhow::anyhow!("{}: {e}", args.cad.display()))?,
        ),
        _ => None,
    };
    if let Some(seg_opts) = segment {
        for (i, (view, vf)) in views.iter().zip(&job.bodies[0].fit.views).enumerate() {
            if vf.left_out.is_empty() {
                continue;
            }
            let finite: Vec<_> = view
                .points
                .iter()
                .filter(|p| p.iter().all(|c| c.is_finite()))
                .copied()
                .collect();
            // one body: the part searched for in clusters larger than it, as the fit did
            let seg = match (&sizes[..], &target) {
                ([_], Some(target)) => warpfit::fit::fitting::touching::segment_view(
                    &view.name,
                    &finite,
                    &job.bodies[0].mesh,
                    target,
                    view.initial.as_ref(),
                    seg_opts,
                )?,
                _ => warpfit::scan::segment::segment(&finite, &sizes, seg_opts)?,
            };
            let path = dir.join(format!("{stem}_scene{i}.png"));
            let title = format!("{}: what was kept and left out", view.name);
            write_scene_plot(&path, &finite, &seg, &title)?;
            written.push(path);
        }
    }
    for w in written {
        tracing::info!(file = %w.display(), "plot: {}", w.display());
    }
    Ok(())
}
