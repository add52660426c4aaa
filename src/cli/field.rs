//! `warpfit field --recipe R.json [--points POINTS -o U.csv] [--net NET.json]`: the
//! displacement field of a recipe (a fit file, truth file or recipe; EFFECTS.md
//! "Conventions"), for checking it against other tools.
//!
//! - `-o U.csv`: `u(x) = Σ_e f_e u_e(x)` (CAD frame, mm) at every given point, one row
//!   `ux,uy,uz` per point in input order (shortest round-trip decimals). The points are read
//!   as a scan (PLY float or double, XYZ text, E57) and must be in the CAD frame.
//! - `--net NET.json`: the FFD of every effect: its definition cuboid in the effect's own
//!   frame, orders, full knot vectors, the identity control points (Greville abscissae) and
//!   the control-point displacements `ΔP`, indexed `i + n_x (j + n_y k)` — the material of
//!   the paper's Figs. 4–7.

use std::io::Write;
use std::path::PathBuf;

use serde_json::json;
use warpfit::geometry::ffd::DisplacementField;
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;

#[derive(clap::Args)]
pub struct Args {
    /// Recipe, fit or truth file; every parameter must be known.
    #[arg(long)]
    recipe: PathBuf,
    /// Points (any scan format) in the CAD frame; needs -o.
    #[arg(long, requires = "output")]
    points: Option<PathBuf>,
    #[command(flatten)]
    scan_input: super::input::ScanInput,
    /// Output CSV of u at the points: ux,uy,uz (mm).
    #[arg(short = 'o', long, requires = "points")]
    output: Option<PathBuf>,
    /// Output JSON of each effect's control net.
    #[arg(long)]
    net: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.output.is_none() && args.net.is_none() {
        anyhow::bail!("nothing to write: give --points P -o U.csv, --net NET.json or both");
    }
    let fit = FitFile::read(&args.recipe)?;
    let recipe = Recipe::from_fit(&fit, &args.recipe)?;
    if let (Some(points_path), Some(out)) = (&args.points, &args.output) {
        let points = args.scan_input.read_points(points_path)?;
        let u = recipe.displacement_batch(&points);
        warpfit::io::write_atomic_with(out, |w| {
            writeln!(w, "ux,uy,uz")?;
            for v in &u {
                writeln!(w, "{:?},{:?},{:?}", v.x, v.y, v.z)?;
            }
            Ok(())
        })?;
        outln!(
            "{}: displacements of {} points under {} effect(s); wrote {}",
            points_path.display(),
            points.len(),
            recipe.items.len(),
            out.display()
        );
    }
    if let Some(net_path) = &args.net {
        let nets: Vec<serde_json::Value> = recipe
            .items
            .iter()
            .map(|item| {
                let inst = &item.instance;
                let ffd = inst.ffd();
                let bases = ffd.bases();
                let xyz = |p: &[f64; 3]| json!(p);
                json!({
                    "effect": inst.effect().name(),
                    "params": inst.effect().params().iter().zip(inst.params())
                        .map(|(s, v)| (s.name.to_string(), json!(v)))
                        .collect::<serde_json::Map<String, serde_json::Value>>(),
                    "factor": item.factor,
                    "frame": inst.frame(),
                    "margin": inst.margin(),
                    "region": inst.region(),
                    "local_cuboid": ffd.cuboid(),
                    "orders": bases.iter().map(|b| b.order()).collect::<Vec<_>>(),
                    "knots": bases.iter().map(|b| b.knots().to_vec()).collect::<Vec<_>>(),
                    "counts": ffd.counts(),
                    "index": "i + n_x (j + n_y k)",
                    "identity_control_points": ffd.identity_control_points().iter()
                        .map(|p| xyz(&[p.x, p.y, p.z])).collect::<Vec<_>>(),
                    "displacements": ffd.displacements().iter()
                        .map(|v| xyz(&[v.x, v.y, v.z])).collect::<Vec<_>>(),
                })
            })
            .collect();
        let text = serde_json::to_string_pretty(&json!({ "effects": nets }))?;
        warpfit::io::write_atomic(net_path, text.as_bytes())?;
        outln!(
            "control nets of {} effect(s); wrote {}",
            recipe.items.len(),
            net_path.display()
        );
    }
    Ok(())
}
