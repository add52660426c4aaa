//! `warpfit recipe --model MODEL.json --cad PART.stl --regions REGIONS.json|auto
//! --factors material=…,binder_entry_pct=…,orientation_deg=…[,scale=…]
//! [--calibration FACTORS.json] -o RECIPE.json` (INTERFACE.md): a recipe for a production
//! part, each region's effect parameters predicted by the model at those settings.

use std::path::PathBuf;

use warpfit::model::regions::Regions;
use warpfit::produce::calibrate::Calibration;
use warpfit::produce::production::{production_recipe, Settings};
use warpfit::produce::regression::ModelFile;

#[derive(clap::Args)]
pub struct Args {
    /// The model from `warpfit regress`.
    #[arg(long, value_name = "MODEL.json")]
    model: PathBuf,
    /// The production part (STL, mm).
    #[arg(long, value_name = "PART.stl")]
    cad: PathBuf,
    /// A regions file, or `auto` for the regions `warpfit regions` proposes.
    #[arg(long, value_name = "REGIONS.json|auto")]
    regions: String,
    /// The print's settings: material=…,binder_entry_pct=…,orientation_deg=…[,scale=…]
    /// (scale overrides the region's size against the effect's reference part).
    #[arg(long)]
    factors: String,
    /// Compensation factors from `warpfit calibrate` (each effect's `factor`).
    #[arg(long, value_name = "FACTORS.json")]
    calibration: Option<PathBuf>,
    /// The recipe (a fit file `compensate` reads).
    #[arg(short, long, value_name = "RECIPE.json")]
    output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let settings = Settings::parse(&args.factors)?;
    let model = ModelFile::read(&args.model)?;
    let cad = warpfit::io::read_mesh(&args.cad)?.mesh;
    let regions = match args.regions.as_str() {
        "auto" => None,
        path => Some(Regions::load(std::path::Path::new(path))?),
    };
    let calibration = match &args.calibration {
        Some(p) => Some(Calibration::read(p)?),
        None => None,
    };
    let r = production_recipe(
        &model,
        &cad,
        regions.as_ref(),
        &settings,
        calibration.as_ref(),
    )?;
    r.fit.write(&args.output)?;
    for w in &r.warnings {
        tracing::warn!("{w}");
    }
    outln!(
        "{}: {} effects on {} regions at {}{}",
        args.output.display(),
        r.fit.effects.len(),
        r.regions.regions.len(),
        args.factors,
        if r.extrapolated {
            " (extrapolated)"
        } else {
            ""
        }
    );
    for e in &r.fit.effects {
        let iv = e.extra.get("interval_90");
        let params: Vec<String> = e
            .params
            .iter()
            .map(|(k, v)| {
                let v = v.unwrap_or(f64::NAN);
                match iv.and_then(|i| i.get(k)).and_then(|x| x.as_array()) {
                    Some(a) if a.len() == 2 => format!(
                        "{k}={v:.4} [{:.4}, {:.4}]",
                        a[0].as_f64().unwrap_or(f64::NAN),
                        a[1].as_f64().unwrap_or(f64::NAN)
                    ),
                    _ => format!("{k}={v:.4}"),
                }
            })
            .collect();
        outln!(
            "  {} {} (scale {:.3}{}): {}",
            e.name.as_deref().unwrap_or("?"),
            e.effect,
            e.extra
                .get("scale")
                .and_then(|s| s.as_f64())
                .unwrap_or(f64::NAN),
            e.factor
                .map(|f| format!(", factor {f}"))
                .unwrap_or_default(),
            params.join(" ")
        );
    }
    outln!(
        "next: warpfit compensate --cad {} --fit {} -o COMPENSATED.stl",
        args.cad.display(),
        args.output.display()
    );
    Ok(())
}
