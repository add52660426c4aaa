//! `warpfit simulate` of the part alone on the scanner's table (no scene option given): one
//! scan, its truth file and the summary line.

use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::Vector3;
use warpfit::model::fitfile::Registration;
use warpfit::model::recipe::Recipe;
use warpfit::scan::simulate::{simulate_scan_with_progress, ScanOptions, SensorModel, TablePose};

use super::truth::truth_file;
use super::Args;
use crate::cli::progress::Bar;

pub fn run(args: &Args, cad: &TriMesh, recipe: &Recipe) -> anyhow::Result<()> {
    let pose = table_pose(args)?;
    let opts = ScanOptions {
        noise_sigma: args.noise,
        outlier_fraction: args.outliers,
        seed: args.seed,
        spacing: args.spacing,
        max_edge: args.max_edge,
        max_triangles: args.max_triangles,
        pose: pose.clone(),
        sensor: SensorModel {
            pitch_deg: args.pitch_deg,
            ..SensorModel::default()
        },
    };

    let progress = ProgressBar::new(0);
    if let Ok(style) =
        ProgressStyle::with_template("simulate {bar:40} {pos}/{len} profiles, {eta} left")
    {
        progress.set_style(style);
    }
    let scan = simulate_scan_with_progress(cad, recipe, &opts, &Bar(progress.clone()))
        .map_err(|e| args.name_the_cad(e))?;
    progress.finish_and_clear();

    args.write_scan(&scan.points, &scan.ray_dirs, &scan.image)?;
    let registration = Registration::from_isometry(&scan.scan_to_cad);
    if let Some(path) = &args.truth {
        let (mut truth, scan_name) =
            truth_file(recipe, registration, &args.output, scan.points.len());
        let view = if args.upside_down { "bottom" } else { "top" };
        let extra = [
            ("cad", json!(args.cad.display().to_string())),
            ("scan", json!(scan_name)),
            ("view", json!(view)),
            ("points", json!(scan.points.len())),
            ("surface_points", json!(scan.stats.surface_points)),
            ("outliers", json!(scan.stats.outliers)),
            ("noise_sigma", json!(args.noise)),
            ("noise_model", json!("gaussian along the laser ray")),
            ("outlier_fraction", json!(args.outliers)),
            ("seed", json!(args.seed)),
            ("spacing", json!(args.spacing)),
            ("pitch_deg", json!(args.pitch_deg)),
            (
                "pose",
                match &pose {
                    Some(p) => json!({
                        "turn_deg": p.turn_deg,
                        "tilt_deg": p.tilt_deg,
                        "offset": [p.offset.x, p.offset.y, p.offset.z],
                        "upside_down": p.upside_down,
                    }),
                    None => json!(null),
                },
            ),
        ];
        for (k, v) in extra {
            truth.extra.insert(k.to_string(), v);
        }
        truth.write(path)?;
    }

    let s = &scan.stats;
    outln!(
        "{}: {} points ({} on the part, {} outliers) from {} profiles in {} passes; {} of {} rays hit the part ({} out of range, {} too oblique, {} hidden from the camera)",
        args.output.display(),
        scan.points.len(),
        s.surface_points,
        s.outliers,
        s.profiles,
        scan.passes.len(),
        s.hits,
        s.rays,
        s.out_of_range,
        s.too_oblique,
        s.camera_blocked
    );
    if pose.is_some() {
        let t = registration.translation;
        outln!(
            "scanner frame; scan_to_cad translation [{:.3}, {:.3}, {:.3}] mm",
            t[0],
            t[1],
            t[2]
        );
    } else {
        outln!("CAD frame (no pose given)");
    }
    Ok(())
}

/// The part's pose on the scanner's table from `--turn-deg`, `--tilt-deg`, `--offset` and
/// `--upside-down`; none when none is given (the scan stays in the CAD frame).
fn table_pose(args: &Args) -> anyhow::Result<Option<TablePose>> {
    let pose_given = args.turn_deg.is_some()
        || args.tilt_deg.is_some()
        || args.offset.is_some()
        || args.upside_down;
    let tilt = args.tilt_deg.clone().unwrap_or_default();
    if tilt.len() > 2 {
        anyhow::bail!(
            "--tilt-deg takes X or X,Y (degrees), not {} values",
            tilt.len()
        );
    }
    let offset = args.offset.clone().unwrap_or_else(|| vec![0.0; 3]);
    if offset.len() != 3 {
        anyhow::bail!("--offset takes X,Y,Z (mm), not {} values", offset.len());
    }
    let pose = pose_given.then(|| TablePose {
        turn_deg: args.turn_deg.unwrap_or(0.0),
        tilt_deg: [
            tilt.first().copied().unwrap_or(0.0),
            tilt.get(1).copied().unwrap_or(0.0),
        ],
        offset: Vector3::new(
            offset.first().copied().unwrap_or(0.0),
            offset.get(1).copied().unwrap_or(0.0),
            offset.get(2).copied().unwrap_or(0.0),
        ),
        upside_down: args.upside_down,
    });
    Ok(pose)
}
