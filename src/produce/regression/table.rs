//! Parameter tables for production: every parameter of a model predicted, with its 90 %
//! prediction interval, at each row of a grid of settings (INTERFACE.md, `warpfit table`).
//!
//! `TABLE.csv` repeats the grid's `material, binder_entry_pct, orientation_deg, scale`, then
//! per parameter `EFFECT.PARAM, EFFECT.PARAM_lo, EFFECT.PARAM_hi`, per effect (when
//! compensation factors are given) `EFFECT.factor`, and last `extrapolated`: the factors
//! outside the studied range, `;`-separated (empty when none).

use std::path::Path;

use indexmap::IndexMap;

use super::study::{CsvTable, Setting};
use super::{ModelFile, RegressionError};
use crate::error::IoError;

/// The grid columns.
pub const GRID_COLUMNS: [&str; 4] = ["material", "binder_entry_pct", "orientation_deg", "scale"];

/// One grid row with its line in the grid file.
#[derive(Clone, Debug, PartialEq)]
pub struct GridRow {
    pub line: u64,
    pub setting: Setting,
    /// The four cells as written (repeated verbatim in the table).
    pub cells: [String; 4],
}

/// Reads a grid CSV (the four columns, in any order; other columns are ignored).
pub fn read_grid(path: &Path) -> Result<Vec<GridRow>, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_grid(path, &bytes)
}

/// Parses grid CSV bytes.
pub fn parse_grid(path: &Path, bytes: &[u8]) -> Result<Vec<GridRow>, IoError> {
    let t = CsvTable::read(path, bytes, "grid")?;
    let c: Vec<usize> = GRID_COLUMNS
        .iter()
        .map(|n| t.column(n, &GRID_COLUMNS))
        .collect::<Result<_, _>>()?;
    let mut out = Vec::with_capacity(t.records.len());
    for (line, rec) in &t.records {
        let line = *line;
        let setting = t.setting(line, rec, &c)?;
        let cells = std::array::from_fn(|i| rec.get(c[i]).unwrap_or("").to_string());
        out.push(GridRow {
            line,
            setting,
            cells,
        });
    }
    Ok(out)
}

/// The table and what the user should be told about it.
#[derive(Clone, Debug)]
pub struct Table {
    pub csv: Vec<u8>,
    pub rows: usize,
    pub columns: usize,
    /// One message per grid row with an extrapolated factor.
    pub warnings: Vec<String>,
    pub extrapolated_rows: usize,
}

/// Options of [`build_table`].
#[derive(Clone, Debug, Default)]
pub struct TableOptions {
    /// Compensation factor per effect (from `warpfit calibrate`).
    pub factors: Option<IndexMap<String, f64>>,
    /// Make an extrapolated factor an error instead of a flagged row.
    pub strict: bool,
}

/// Six significant digits: enough for production, short in a spreadsheet.
pub fn format_sig(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let mag = v.abs().log10().floor() as i32;
    let decimals = (5 - mag).clamp(0, 17) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Predicts every parameter of `model` at every grid row.
pub fn build_table(
    model: &ModelFile,
    grid: &[GridRow],
    grid_path: &Path,
    opts: &TableOptions,
) -> Result<Table, RegressionError> {
    let effects = model.effects();
    let mut header: Vec<String> =
        super::study::FACTOR_NAMES
            .iter()
            .fold(vec!["material".to_string()], |mut v, f| {
                v.push(f.to_string());
                v
            });
    for e in &effects {
        for m in model.models.iter().filter(|m| &m.effect == e) {
            let name = format!("{}.{}", m.effect, m.param);
            header.push(name.clone());
            header.push(format!("{name}_lo"));
            header.push(format!("{name}_hi"));
        }
        if opts.factors.is_some() {
            header.push(format!("{e}.factor"));
        }
    }
    header.push("extrapolated".into());
    let to_csv_err = |e: csv::Error| IoError::format(grid_path, format!("writing the table: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&header).map_err(to_csv_err)?;
    let mut warnings = Vec::new();
    let mut extrapolated_rows = 0;
    for row in grid {
        let mut rec: Vec<String> = row.cells.to_vec();
        let mut flagged: Vec<String> = Vec::new();
        let mut detail: Vec<String> = Vec::new();
        for e in &effects {
            for m in model.models.iter().filter(|m| &m.effect == e) {
                let p = m
                    .predict(&row.setting)
                    .map_err(|source| RegressionError::Prediction {
                        path: grid_path.to_path_buf(),
                        line: row.line,
                        source: Box::new(source),
                    })?;
                rec.push(format_sig(p.value));
                rec.push(format_sig(p.lo));
                rec.push(format_sig(p.hi));
                for x in &p.extrapolated {
                    if !flagged.iter().any(|f| f == x.factor) {
                        flagged.push(x.factor.to_string());
                        detail.push(format!(
                            "{} = {} is outside the studied range {}–{} for {}",
                            x.factor,
                            format_sig(x.value),
                            format_sig(x.range[0]),
                            format_sig(x.range[1]),
                            row.setting.material
                        ));
                    }
                }
            }
            if let Some(f) = &opts.factors {
                rec.push(f.get(e).map(|v| format_sig(*v)).unwrap_or_default());
            }
        }
        if !flagged.is_empty() {
            let msg = format!("{}; the values are extrapolated", detail.join(", "));
            if opts.strict {
                return Err(RegressionError::Extrapolation {
                    path: grid_path.to_path_buf(),
                    line: row.line,
                    message: msg,
                });
            }
            extrapolated_rows += 1;
            warnings.push(format!("{}: line {}: {msg}", grid_path.display(), row.line));
        }
        rec.push(flagged.join(";"));
        w.write_record(&rec).map_err(to_csv_err)?;
    }
    let csv = w
        .into_inner()
        .map_err(|e| IoError::format(grid_path, format!("writing the table: {}", e.error())))?;
    Ok(Table {
        csv,
        rows: grid.len(),
        columns: header.len(),
        warnings,
        extrapolated_rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn six_significant_digits() {
        assert_eq!(format_sig(0.28934512), "0.289345");
        assert_eq!(format_sig(24.123456789), "24.1235");
        assert_eq!(format_sig(-0.0012345678), "-0.00123457");
        assert_eq!(format_sig(1234567.8), "1234568");
        assert_eq!(format_sig(0.0), "0");
        assert_eq!(format_sig(2.5), "2.5");
    }

    #[test]
    fn grid_errors_name_line_and_column() {
        let p = Path::new("g.csv");
        let e = parse_grid(p, b"material,binder_entry_pct,scale\nPolyPor,15,1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("g.csv") && e.contains("missing column 'orientation_deg'"),
            "{e}"
        );
        let e = parse_grid(
            p,
            b"material,binder_entry_pct,orientation_deg,scale\nPolyPor,15,0,1\nPolyPor,x,0,1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("line 3, column 'binder_entry_pct': 'x'"), "{e}");
        let g = parse_grid(
            p,
            b"scale,material,orientation_deg,binder_entry_pct,note\n2,PolyDens,45,20,hi\n",
        )
        .unwrap();
        assert_eq!(g[0].setting.scale, 2.0);
        assert_eq!(g[0].cells[0], "PolyDens");
    }
}
