//! `warpfit register --cad CAD.stl --scan SCAN -o REG.json`: the rigid registration alone,
//! no warpage model — warpfit's global search from any pose (FPFH-like features matched and
//! solved by RANSAC, principal-axis candidates, each verified by the robust ICP; see
//! `registration`) followed by its robust point-to-plane ICP
//! (`registration::icp_point_to_plane`, Huber weights): to convergence on a subsample of
//! [`FINISH_SUBSAMPLE`] points, then a few iterations on every point (none when the
//! subsample is every point). Converged means a step moves the part by less than 10⁻⁵ mm or
//! by less than [`PRECISION_SHARE`] of the pose's precision σ/√n: against a scanned,
//! tessellated reference the steps wander at that level for ever. This is the
//! registration a plain ICP gives, biased by the warpage; `warpfit fit` does better by
//! fitting pose and warpage together. The CAD may be an open mesh (a scanned master part).
//!
//! Writes a fit file (INTERFACE.md layout, `effects: []`) whose `registration` is the refined
//! `scan_to_cad` (`p_cad = R · p_scan + t`, mm) and whose `coarse_registration` is the global
//! search's; it can start a fit (`warpfit fit --init REG.json`).

use std::path::PathBuf;

use serde_json::json;
use warpfit::fit::fitting::touching::segment_view;
use warpfit::fit::registration::{
    coarse_register, icp_point_to_plane, subsample, IcpOptions, IcpResult,
};
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::{Isometry3, Point3};
use warpfit::model::fitfile::{FitFile, Registration, ViewRecord};
use warpfit::scan::segment::condition::{ConditionError, ConditionedView};
use warpfit::scan::segment::SegmentOptions;

/// Points of the ICP's subsample stage.
pub const FINISH_SUBSAMPLE: usize = 50_000;
/// ICP iterations on every point after the subsample stage converged.
pub const FINISH_ITERATIONS: usize = 4;
/// Both ICP stages stop once a step moves the part by less than this share of the pose's
/// precision σ/√n (`IcpOptions::precision_share`).
pub const PRECISION_SHARE: f64 = 0.5;

#[derive(clap::Args)]
pub struct Args {
    /// Nominal CAD (STL, mm).
    #[arg(long)]
    cad: PathBuf,
    /// The scan (any format `fit` reads; E57 scans merged) in its scanner frame.
    #[arg(long)]
    scan: PathBuf,
    #[command(flatten)]
    scan_input: super::input::ScanInput,
    #[command(flatten)]
    cad_input: super::input::CadInput,
    /// Output registration (a fit file without effects, JSON).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Maximum correspondence distance of the final ICP, mm.
    #[arg(long, default_value_t = 1.0)]
    max_distance: f64,
    /// Keep every point: no search for the table, fixtures and other objects.
    #[arg(long)]
    keep_clutter: bool,
}

/// The final ICP from the coarse pose: to convergence on a subsample, then a few iterations
/// on every point (each full pass costs a closest-point query per point; none when the
/// subsample is every point). Returns the subsample's run and the final one.
fn finish(
    points: &[Point3],
    target: &MeshDistance,
    coarse: &Isometry3,
    max_distance: f64,
) -> (IcpResult, IcpResult) {
    let opts = IcpOptions {
        max_correspondence_distance: max_distance,
        precision_share: PRECISION_SHARE,
        ..IcpOptions::default()
    };
    let sub = subsample(points, FINISH_SUBSAMPLE);
    let on_sub = icp_point_to_plane(&sub, target, coarse, &opts);
    if sub.len() == points.len() {
        let none = IcpResult {
            iterations: 0,
            ..on_sub
        };
        return (on_sub, none);
    }
    let last = IcpOptions {
        max_iterations: FINISH_ITERATIONS,
        ..opts
    };
    let icp = icp_point_to_plane(points, target, &on_sub.scan_to_cad, &last);
    (on_sub, icp)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.max_distance.is_finite() && args.max_distance > 0.0) {
        anyhow::bail!(
            "--max-distance {} must be a positive length (mm)",
            args.max_distance
        );
    }
    let cad = args.cad_input.read(&args.cad)?.mesh;
    let mut points = args.scan_input.read_points(&args.scan)?;
    let target =
        MeshDistance::new(&cad).map_err(|e| anyhow::anyhow!("{}: {e}", args.cad.display()))?;
    let conditioned = if args.keep_clutter {
        None
    } else {
        // the clutter left out, the part searched for in clusters larger than it (a part
        // that touches a fixture or another part)
        let scan = args.scan.display().to_string();
        let seg = segment_view(
            &scan,
            &points,
            &cad,
            &target,
            None,
            &SegmentOptions::default(),
        )
        .map_err(|source| ConditionError {
            scan: scan.clone(),
            source: Box::new(source),
        })?;
        if let Some(t) = &seg.touching {
            tracing::warn!("{}", t.note);
        }
        let mut cond = ConditionedView::of(&scan, &points, seg);
        if let Some(kept) = cond.kept.take() {
            points = kept;
        }
        Some(cond)
    };
    let ranked = coarse_register(&points, &target, &cad.bounding_box())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.scan.display()))?;
    let coarse = ranked
        .first()
        .ok_or_else(|| anyhow::anyhow!("{}: no registration candidate", args.scan.display()))?;
    let (on_sub, icp) = finish(&points, &target, &coarse.icp.scan_to_cad, args.max_distance);
    let iterations = on_sub.iterations + icp.iterations;
    let registration = Registration::from_isometry(&icp.scan_to_cad);
    let mut file = FitFile::new(vec![]);
    file.registration = registration;
    file.views = vec![ViewRecord {
        scan: args.scan.display().to_string(),
        registration,
        n_points: Some(points.len()),
        n_inliers: None,
        rms: Some(icp.inlier_rmse),
    }];
    let extra = [
        ("cad", json!(args.cad.display().to_string())),
        (
            "coarse_registration",
            json!(Registration::from_isometry(&coarse.icp.scan_to_cad)),
        ),
        (
            "icp",
            json!({
                "method": format!("robust point-to-plane ICP (Huber weights, k = 1.345 MAD scale): to convergence (a step under 1e-5 mm or under {PRECISION_SHARE} of the pose's precision sigma/sqrt(n)) on {FINISH_SUBSAMPLE} points, then at most {FINISH_ITERATIONS} iterations on every point"),
                "max_correspondence_distance": args.max_distance,
                "fitness": icp.fitness,
                "inlier_rmse": icp.inlier_rmse,
                "iterations": iterations,
                "converged_on_subsample": on_sub.converged,
                "converged": icp.converged,
                "upside_down": coarse.flipped,
                "coarse_origin": format!("{:?}", coarse.origin),
                "candidates": ranked.len(),
            }),
        ),
    ];
    for (k, v) in extra {
        file.extra.insert(k.to_string(), v);
    }
    if let Some(c) = &conditioned {
        file.extra.insert(
            "input".into(),
            warpfit::scan::segment::condition::input_record(std::slice::from_ref(c)),
        );
    }
    file.write(&args.output)?;
    outln!(
        "{}: {} points registered, fitness {:.4}, inlier RMSE {:.4} mm after {} ICP iterations{}; wrote {}",
        args.scan.display(),
        points.len(),
        icp.fitness,
        icp.inlier_rmse,
        iterations,
        if on_sub.converged { "" } else { " (not converged)" },
        args.output.display()
    );
    Ok(())
}
