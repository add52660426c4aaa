//! `warpfit table` (INTERFACE.md): every parameter of a model, with its 90 % prediction
//! interval, at each row of a grid of settings; optionally the compensation factors.

use std::path::PathBuf;

use warpfit::produce::calibrate::Calibration;
use warpfit::produce::regression::table::{build_table, read_grid, TableOptions};
use warpfit::produce::regression::ModelFile;

#[derive(clap::Args)]
pub struct Args {
    /// The model from `warpfit regress`.
    #[arg(long, value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Grid CSV with columns material, binder_entry_pct, orientation_deg, scale.
    #[arg(long, value_name = "G.csv")]
    pub grid: PathBuf,
    /// The table to write.
    #[arg(short, long, value_name = "TABLE.csv")]
    pub output: PathBuf,
    /// Compensation factors from `warpfit calibrate` (adds EFFECT.factor columns).
    #[arg(long, value_name = "FACTORS.json")]
    pub factors: Option<PathBuf>,
    /// Refuse grid rows outside the studied ranges instead of flagging them.
    #[arg(long)]
    pub strict: bool,
}

/// Warnings printed in full; the rest are counted.
const MAX_WARNINGS: usize = 20;

pub fn run(args: Args) -> anyhow::Result<()> {
    let model = ModelFile::read(&args.model)?;
    let grid = read_grid(&args.grid)?;
    let factors = match &args.factors {
        Some(p) => Some(Calibration::read(p)?.factor_map()),
        None => None,
    };
    if let Some(f) = &factors {
        for e in model.effects() {
            if !f.contains_key(&e) {
                tracing::warn!(
                    effect = %e,
                    "the factors file has no factor for {e}: its column stays empty"
                );
            }
        }
    }
    let table = build_table(
        &model,
        &grid,
        &args.grid,
        &TableOptions {
            factors,
            strict: args.strict,
        },
    )?;
    warpfit::io::write_atomic(&args.output, &table.csv)?;
    for w in table.warnings.iter().take(MAX_WARNINGS) {
        tracing::warn!("{w}");
    }
    if table.warnings.len() > MAX_WARNINGS {
        tracing::warn!(
            "… and {} more extrapolated rows",
            table.warnings.len() - MAX_WARNINGS
        );
    }
    outln!(
        "wrote {} ({} rows, {} columns; {} rows extrapolated, flagged in column 'extrapolated')",
        args.output.display(),
        table.rows,
        table.columns,
        table.extrapolated_rows
    );
    Ok(())
}
