//! `warpfit compensate --cad CAD.stl --fit FIT.json -o OUT.stl [--method negate|invert]
//! [--factor NAME=F,…] [--tolerance MM] [--drop EFFECT,…]` (INTERFACE.md, EFFECTS.md §6).
//!
//! Writes the pre-deformed STL, refined to the chordal tolerance, and beside it
//! `OUT.report.json` (recipe, triangle counts, what was left uncompensated, the predicted
//! deviation before and after) and `OUT.deviation.png` (the predicted deviation along X);
//! with `--preview PREVIEW.ply` also the compensated mesh as a PLY whose vertices carry
//! `scalar_predisplacement` ([`warpfit::plot::cloud::write_preview`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use serde_json::json;
use warpfit::io::MeshRead;
use warpfit::plot::compensation::plot_profile;
use warpfit::produce::compensation::composite::RegionPrediction;
use warpfit::produce::compensation::plan::{read_fits, FactorSource, Plan};
use warpfit::produce::compensation::predict::Prediction;
use warpfit::produce::compensation::{
    blend_plan, check_regions, compensate, parse_factor_list, plan, predict, predict_regions,
    CompensateOptions, Compensated, CompensationError, Method, PlanOptions, PredictOptions,
    DEFAULT_MAX_TRIANGLES, DEFAULT_TOLERANCE,
};

#[derive(clap::Args)]
pub struct Args {
    /// The nominal CAD (STL, binary or ASCII, mm).
    #[arg(long)]
    cad: PathBuf,
    /// A fit file or recipe; repeat it to compose the fits of several regions of one part.
    #[arg(long = "fit", required = true)]
    fits: Vec<PathBuf>,
    /// The compensated STL (binary).
    #[arg(short, long)]
    output: PathBuf,
    /// negate: y = x − Σ f·u(x) (the paper's); invert: y + Σ f·u(y) = x (exact inverse).
    #[arg(long, default_value = "invert", value_parser = parse_method)]
    method: Method,
    /// Compensation factor per effect, NAME=F,… (overrides a fit file's `factor`; default 1).
    #[arg(long = "factor")]
    factors: Vec<String>,
    /// Largest chordal error of the compensated mesh against the mapped surface, mm.
    #[arg(long, default_value_t = DEFAULT_TOLERANCE, allow_negative_numbers = true)]
    tolerance: f64,
    /// Effects to leave uncompensated, EFFECT,…
    #[arg(long = "drop", value_delimiter = ',')]
    drop: Vec<String>,
    /// The report (default: OUT.report.json beside the STL).
    #[arg(long)]
    report: Option<PathBuf>,
    /// The plot of predicted deviation along X (default: OUT.deviation.png).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Fail rather than write more triangles than this.
    #[arg(long, default_value_t = DEFAULT_MAX_TRIANGLES)]
    max_triangles: usize,
    /// Also write the compensated mesh as a binary PLY with, per vertex, the nominal normal
    /// and scalar_predisplacement (mm along it, + outward) and colours (INTERFACE.md).
    #[arg(long, value_name = "PREVIEW.ply")]
    preview: Option<PathBuf>,
}

fn parse_method(s: &str) -> Result<Method, String> {
    s.parse().map_err(|e: CompensationError| e.to_string())
}

/// `OUT.stl` → `OUT<suffix>` (the extension replaced).
fn beside(output: &Path, suffix: &str) -> PathBuf {
    let stem = output.with_extension("");
    PathBuf::from(format!("{}{suffix}", stem.display()))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.tolerance.is_finite() && args.tolerance > 0.0) {
        return Err(CompensationError::Tolerance(args.tolerance).into());
    }
    let factors = factor_options(&args.factors)?;
    if let Some(path) = &args.preview {
        super::require_output_folder(path, "--preview")?;
    }
    let read = warpfit::io::read_mesh(&args.cad)?;
    super::require_closed_cad(&args.cad, &read.mesh, "compensation and its prediction")?;
    let fits = read_fits(&args.fits)?;
    let regions = check_regions(&read.mesh, &fits)?;
    let plan = blend_plan(
        &read.mesh,
        plan(
            &fits,
            &PlanOptions {
                factors,
                drop: args.drop.clone(),
            },
        )?,
    );
    let opts = CompensateOptions {
        method: args.method,
        tolerance: args.tolerance,
        max_triangles: args.max_triangles,
    };
    let started = Instant::now();
    let comp = compensate(&read.mesh, &plan.compensation, &opts)
        .with_context(|| format!("compensating {}", args.cad.display()))?;
    let compensate_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let pred = predict(&read.mesh, &comp, &plan.forward, &PredictOptions::default())?;
    let per_region = predict_regions(
        &read.mesh,
        &comp,
        &plan.forward,
        &regions,
        &PredictOptions::default(),
    )?;
    let predict_s = started.elapsed().as_secs_f64();

    let outputs = Outputs {
        report: args
            .report
            .clone()
            .unwrap_or_else(|| beside(&args.output, ".report.json")),
        plot: args
            .plot
            .clone()
            .unwrap_or_else(|| beside(&args.output, ".deviation.png")),
    };
    let shares =
        warpfit::produce::compensation::shares::correction_shares(&read.mesh, &plan.compensation)
            .with_context(|| format!("sampling {} for the correction shares", args.cad.display()))?;
    let report = report_json(
        &args,
        &read,
        &plan,
        &comp,
        &pred,
        &per_region,
        &shares,
        &outputs,
    );
    let text = serde_json::to_string_pretty(&report)?;
    write_outputs(&args, &comp, &pred, &text, &outputs)?;
    if let Some(path) = &args.preview {
        if let Err(e) = warpfit::plot::cloud::write_preview(path, &comp) {
            for p in [&args.output, &outputs.report, &outputs.plot] {
                let _ = std::fs::remove_file(p);
            }
            return Err(e.into());
        }
    }

    print_refinement(&args, &comp, compensate_s)?;
    print_plan(&plan)?;
    print_prediction(&plan, &pred, &per_region, predict_s)?;
    print_freeform_share(&plan, &shares)?;
    outln!(
        "report: {}, plot: {}",
        outputs.report.display(),
        outputs.plot.display()
    );
    Ok(())
}

/// The `--factor NAME=F,…` lists merged; a name given twice is an error.
fn factor_options(lists: &[String]) -> anyhow::Result<indexmap::IndexMap<String, f64>> {
    let mut factors = indexmap::IndexMap::new();
    for list in lists {
        for (name, f) in parse_factor_list(list)? {
            if factors.insert(name.clone(), f).is_some() {
                anyhow::bail!("factor for '{name}' is given twice");
            }
        }
    }
    Ok(factors)
}

/// Where the report and the plot go.
struct Outputs {
    report: PathBuf,
    plot: PathBuf,
}

/// `OUT.report.json`: the recipe, triangle counts, what was left uncompensated and the
/// predicted deviation before and after.
#[allow(clippy::too_many_arguments)] // the one report of everything the command made
fn report_json(
    args: &Args,
    read: &MeshRead,
    plan: &Plan,
    comp: &Compensated,
    pred: &Prediction,
    per_region: &[RegionPrediction],
    shares: &[(String, f64)],
    outputs: &Outputs,
) -> serde_json::Value {
    let (rms_ratio, max_ratio) = pred.ratios();
    let cad = &read.mesh;
    let st = &comp.stats;
    json!({
        "schema": "warpfit.compensation/1",
        "cad": args.cad.display().to_string(),
        "fits": args.fits.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "output": args.output.display().to_string(),
        "method": args.method,
        "tolerance_mm": args.tolerance,
        "effects": plan.effects,
        "uncompensated": plan.uncompensated,
        "triangles": { "input": st.input_triangles, "output": st.output_triangles },
        "vertices": { "input": cad.vertices().len(), "output": st.output_vertices },
        "dropped_degenerate_input_triangles": read.dropped_degenerate,
        "refinement": st,
        "closed": { "input": cad.is_closed(), "output": comp.mesh.is_closed() },
        "predicted": {
            "model": "the fitted forward model at factor 1 (dropped effects included), applied to the compensated mesh: a simulated print",
            "surface": "signed distance of the printed surface to the nominal CAD, mm",
            "material": "distance of each printed material point from its nominal position, mm",
            "samples": pred.samples,
            "before": pred.before,
            "after": pred.after,
            "ratio": { "rms": rms_ratio, "max": max_ratio },
            "profile_x": pred.profile,
            "regions": per_region,
        },
        "correction_share": shares.iter().map(|(e, s)| json!({"effect": e, "share": s})).collect::<Vec<_>>(),
        "plot": outputs.plot.display().to_string(),
    })
}

/// Writes the STL, the report and the plot; on a failure removes what was written.
fn write_outputs(
    args: &Args,
    comp: &Compensated,
    pred: &Prediction,
    report: &str,
    outputs: &Outputs,
) -> anyhow::Result<()> {
    warpfit::io::write_stl(&args.output, &comp.mesh)?;
    let written = [args.output.clone()];
    let rest = warpfit::io::write_atomic(&outputs.report, report.as_bytes())
        .map_err(anyhow::Error::from)
        .and_then(|()| {
            let title = format!(
                "{} — {} compensation, predicted",
                args.cad
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                args.method
            );
            plot_profile(&outputs.plot, pred, &title).map_err(|e| {
                let _ = std::fs::remove_file(&outputs.report);
                anyhow::Error::from(e)
            })
        });
    if let Err(e) = rest {
        for p in &written {
            let _ = std::fs::remove_file(p);
        }
        return Err(e);
    }
    Ok(())
}

/// The refinement: triangles in and out, passes, chordal error, time.
fn print_refinement(args: &Args, comp: &Compensated, seconds: f64) -> anyhow::Result<()> {
    let st = &comp.stats;
    outln!(
        "{}: {} compensation, tolerance {} mm: {} → {} triangles ({} refinement passes, max chordal error {:.4} mm, {:.2} s)",
        args.output.display(),
        args.method,
        args.tolerance,
        st.input_triangles,
        st.output_triangles,
        st.passes,
        st.max_chordal_error,
        seconds
    );
    if st.unresolved_triangles > 0 {
        outln!(
            "  warning: {} triangles stay above the tolerance at edges shorter than {} mm (the field jumps there, e.g. at an effect's margin)",
            st.unresolved_triangles, args.tolerance
        );
    }
    Ok(())
}

/// What was compensated (with which factor, from where) and what was left out and why.
fn print_plan(plan: &Plan) -> anyhow::Result<()> {
    outln!("compensated:");
    for e in plan.effects.iter().filter(|e| e.compensated) {
        let params: Vec<String> = e
            .params
            .iter()
            .map(|(k, v)| format!("{k}={v:.5}"))
            .collect();
        outln!(
            "  {} ({} #{}) × {} [{}]: {}",
            e.effect,
            e.source.display(),
            e.index,
            e.factor,
            match e.factor_from {
                FactorSource::Default => "default",
                FactorSource::FitFile => "fit file",
                FactorSource::Option => "--factor",
            },
            params.join(" ")
        );
    }
    if plan.uncompensated.is_empty() {
        outln!("left uncompensated: nothing");
    } else {
        outln!("left uncompensated:");
        for u in &plan.uncompensated {
            let what = match &u.param {
                Some(p) => format!("{}.{p}", u.effect),
                None => u.effect.clone(),
            };
            let consequence = if u.param.is_some() {
                "taken as 0: that part of the warpage stays in the print"
            } else {
                "its warpage stays in the print"
            };
            outln!(
                "  {what} ({}): {} — {consequence}",
                u.source.display(),
                u.reason
            );
        }
    }
    Ok(())
}

/// With `freeform` in the compensation, how much of the correction it makes.
fn print_freeform_share(plan: &Plan, shares: &[(String, f64)]) -> anyhow::Result<()> {
    if !plan
        .effects
        .iter()
        .any(|e| e.compensated && e.effect == warpfit::model::effects::FREEFORM)
    {
        return Ok(());
    }
    let freeform: f64 = shares
        .iter()
        .filter(|(e, _)| e == warpfit::model::effects::FREEFORM)
        .map(|(_, s)| s)
        .sum();
    outln!(
        "  of the correction, {:.1} % comes from freeform and {:.1} % from the paper's effects",
        100.0 * freeform,
        100.0 * (1.0 - freeform)
    );
    Ok(())
}

/// The predicted deviation of a print before and after compensation.
fn print_prediction(
    plan: &Plan,
    pred: &Prediction,
    per_region: &[RegionPrediction],
    seconds: f64,
) -> anyhow::Result<()> {
    let (rms_ratio, max_ratio) = pred.ratios();
    outln!(
        "predicted by the fitted forward model (a simulated print, {} samples, {:.2} s):",
        pred.samples,
        seconds
    );
    outln!(
        "  uncompensated: RMS {:.4} mm, max {:.4} mm from the nominal surface",
        pred.before.surface.rms,
        pred.before.surface.max
    );
    outln!(
        "  compensated:   RMS {:.4} mm, max {:.4} mm ({:.1} % and {:.1} % of uncompensated)",
        pred.after.surface.rms,
        pred.after.surface.max,
        100.0 * rms_ratio,
        100.0 * max_ratio
    );
    if per_region.len() > 1 {
        for r in per_region {
            let (rr, rm) = r.ratios();
            outln!(
                "  region {} ({}): RMS {:.4} → {:.4} mm, max {:.4} → {:.4} mm ({:.1} %, {:.1} %)",
                r.name,
                r.effects.join(", "),
                r.before.rms,
                r.after.rms,
                r.before.max,
                r.after.max,
                100.0 * rr,
                100.0 * rm
            );
        }
    }
    if plan
        .effects
        .iter()
        .any(|e| e.compensated && e.factor != 1.0)
    {
        outln!("  (factors ≠ 1 expect the print to respond differently from the fitted model; the model itself sees them as over- or under-compensation)");
    }
    if !plan.uncompensated.is_empty() {
        outln!("  (the prediction cannot see what the fit could not determine)");
    }
    Ok(())
}
