//! The influence-factor study: one row per print, effect and parameter (the long format of
//! `scans/studies/polymer-study.csv`), read from CSV or from a folder of fit files that carry
//! their process factors.
//!
//! Columns (CSV, header names; order free, other columns such as `print_id` and `part` are
//! kept or ignored): `material` (text), `binder_entry_pct` (%), `orientation_deg` (° from
//! lying flat, 0 … 90), `scale` (part size relative to the paper's, > 0), `effect`, `param`
//! (names of EFFECTS.md), `value` (the fitted parameter, in its unit — mm for heights and
//! depths) and `std_error` (the fit's standard error, same unit, > 0).

use std::path::{Path, PathBuf};

use crate::error::IoError;
use crate::model::fitfile::FitFile;

/// The columns a study must have.
pub const STUDY_COLUMNS: [&str; 8] = [
    "material",
    "binder_entry_pct",
    "orientation_deg",
    "scale",
    "effect",
    "param",
    "value",
    "std_error",
];

/// Names of the three numeric process factors, in the order used everywhere.
pub const FACTOR_NAMES: [&str; 3] = ["binder_entry_pct", "orientation_deg", "scale"];

/// The process setting of a print.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    pub material: String,
    pub binder_entry_pct: f64,
    pub orientation_deg: f64,
    pub scale: f64,
}

impl Setting {
    /// The numeric factors in the order of [`FACTOR_NAMES`].
    pub fn factors(&self) -> [f64; 3] {
        [self.binder_entry_pct, self.orientation_deg, self.scale]
    }
}

/// One fitted parameter of one print.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    /// Line in the CSV (1 = header), or 0 when read from fit files.
    pub line: u64,
    pub print_id: Option<String>,
    pub setting: Setting,
    pub effect: String,
    pub param: String,
    pub value: f64,
    pub std_error: f64,
}

/// A study: its rows and where they came from.
#[derive(Clone, Debug)]
pub struct Study {
    /// The study file or folder, as given.
    pub source: PathBuf,
    /// FNV-1a 64-bit hash of the source bytes (for a folder: of its fit files in name order).
    pub hash: String,
    pub rows: Vec<StudyRow>,
}

/// FNV-1a, 64 bit: a simple, stable content hash for the model file.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A CSV file read into records with their line numbers; the shared reader of studies,
/// grids and re-print tables. Errors name the file, the line and the column.
pub(crate) struct CsvTable {
    pub path: PathBuf,
    pub headers: Vec<String>,
    pub records: Vec<(u64, csv::StringRecord)>,
}

impl CsvTable {
    pub fn read(path: &Path, bytes: &[u8], what: &str) -> Result<CsvTable, IoError> {
        if bytes.iter().all(|b| b.is_ascii_whitespace()) {
            return Err(IoError::format(
                path,
                format!("empty file (expected a {what} CSV with a header line)"),
            ));
        }
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(false)
            .from_reader(bytes);
        let headers: Vec<String> = rdr
            .headers()
            .map_err(|e| IoError::format(path, format!("header: {e}")))?
            .iter()
            .map(|h| h.trim_start_matches('\u{feff}').to_string())
            .collect();
        let mut records = Vec::new();
        for rec in rdr.records() {
            let rec = rec.map_err(|e| {
                let line = e.position().map(|p| p.line()).unwrap_or(0);
                IoError::format(path, format!("line {line}: {}", csv_error_text(&e)))
            })?;
            let line = rec.position().map(|p| p.line()).unwrap_or(0);
            if rec.iter().all(|f| f.is_empty()) {
                continue;
            }
            records.push((line, rec));
        }
        if records.is_empty() {
            return Err(IoError::format(
                path,
                format!("no data rows (the {what} has only a header)"),
            ));
        }
        Ok(CsvTable {
            path: path.to_path_buf(),
            headers,
            records,
        })
    }

    /// The index of a required column.
    pub fn column(&self, name: &str, required: &[&str]) -> Result<usize, IoError> {
        self.headers.iter().position(|h| h == name).ok_or_else(|| {
            IoError::format(
                &self.path,
                format!(
                    "missing column '{name}' (needs {}; has {})",
                    required.join(", "),
                    self.headers.join(", ")
                ),
            )
        })
    }

    /// A text cell (non-empty).
    pub fn text(&self, line: u64, rec: &csv::StringRecord, col: usize) -> Result<String, IoError> {
        let v = rec.get(col).unwrap_or("");
        if v.is_empty() {
            return Err(IoError::format(
                &self.path,
                format!("line {line}, column '{}': empty cell", self.headers[col]),
            ));
        }
        Ok(v.to_string())
    }

    /// A finite number cell.
    pub fn number(&self, line: u64, rec: &csv::StringRecord, col: usize) -> Result<f64, IoError> {
        let v = rec.get(col).unwrap_or("");
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(IoError::format(
                &self.path,
                format!(
                    "line {line}, column '{}': '{v}' is not a finite number",
                    self.headers[col]
                ),
            )),
        }
    }

    /// The process setting of a record whose first four columns `c` are material, binder
    /// entry, orientation and scale (the order of the study and grid column lists), checked.
    pub fn setting(
        &self,
        line: u64,
        rec: &csv::StringRecord,
        c: &[usize],
    ) -> Result<Setting, IoError> {
        let setting = Setting {
            material: self.text(line, rec, c[0])?,
            binder_entry_pct: self.number(line, rec, c[1])?,
            orientation_deg: self.number(line, rec, c[2])?,
            scale: self.number(line, rec, c[3])?,
        };
        check_setting(&setting).map_err(|m| self.error(line, m))?;
        Ok(setting)
    }

    pub fn error(&self, line: u64, message: impl std::fmt::Display) -> IoError {
        IoError::format(&self.path, format!("line {line}: {message}"))
    }
}

fn csv_error_text(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields where the header has {expected_len}"),
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8".into(),
        _ => e.to_string(),
    }
}

/// Checks the factor values of a setting; `at` names the place for the message.
pub(crate) fn check_setting(s: &Setting) -> Result<(), String> {
    if s.scale.is_nan() || s.scale <= 0.0 {
        return Err(format!(
            "scale = {} must be positive (size enters as a power law)",
            s.scale
        ));
    }
    if !(-360.0..=360.0).contains(&s.orientation_deg) {
        return Err(format!(
            "orientation_deg = {} is not an angle in degrees",
            s.orientation_deg
        ));
    }
    if s.binder_entry_pct < 0.0 {
        return Err(format!(
            "binder_entry_pct = {} is negative",
            s.binder_entry_pct
        ));
    }
    Ok(())
}

fn check_effect_param(effect: &str, param: &str) -> Result<(), String> {
    let e = crate::model::effects::effect_by_name(effect).map_err(|e| e.to_string())?;
    if !e.params().iter().any(|p| p.name == param) {
        let names: Vec<&str> = e.params().iter().map(|p| p.name).collect();
        return Err(format!(
            "effect '{effect}' has no parameter '{param}' (it has {})",
            names.join(", ")
        ));
    }
    Ok(())
}

impl Study {
    /// Reads a study CSV; every error names the file, and a bad cell its line and column.
    pub fn read_csv(path: &Path) -> Result<Study, IoError> {
        let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
        let mut study = Self::parse_csv(path, &bytes)?;
        study.hash = format!("fnv1a64:{:016x}", fnv1a64(&bytes));
        Ok(study)
    }

    /// Parses study CSV bytes (`path` is only used in messages).
    pub fn parse_csv(path: &Path, bytes: &[u8]) -> Result<Study, IoError> {
        let t = CsvTable::read(path, bytes, "study")?;
        let c: Vec<usize> = STUDY_COLUMNS
            .iter()
            .map(|n| t.column(n, &STUDY_COLUMNS))
            .collect::<Result<_, _>>()?;
        let id_col = t.headers.iter().position(|h| h == "print_id");
        let mut rows = Vec::with_capacity(t.records.len());
        for (line, rec) in &t.records {
            let line = *line;
            let setting = t.setting(line, rec, &c)?;
            let effect = t.text(line, rec, c[4])?;
            let param = t.text(line, rec, c[5])?;
            check_effect_param(&effect, &param).map_err(|m| t.error(line, m))?;
            let value = t.number(line, rec, c[6])?;
            let std_error = t.number(line, rec, c[7])?;
            if std_error <= 0.0 {
                return Err(t.error(
                    line,
                    format!("std_error = {std_error} must be positive (it weights the row)"),
                ));
            }
            rows.push(StudyRow {
                line,
                print_id: id_col.and_then(|i| rec.get(i)).map(str::to_string),
                setting,
                effect,
                param,
                value,
                std_error,
            });
        }
        Ok(Study {
            source: path.to_path_buf(),
            hash: format!("fnv1a64:{:016x}", fnv1a64(bytes)),
            rows,
        })
    }

    /// Builds a study from the fit files (`*.json`) of a folder. Each must carry `factors`
    /// with `material`, `binder_entry_pct`, `orientation_deg` and `scale`; every parameter
    /// with a value and a standard error becomes a row (`null`s are skipped).
    pub fn from_fit_dir(dir: &Path) -> Result<Study, IoError> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| IoError::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(IoError::format(dir, "no fit files (*.json) in the folder"));
        }
        let mut hash_input = Vec::new();
        let mut rows = Vec::new();
        for f in &files {
            let bytes = std::fs::read(f).map_err(|e| IoError::io(f, e))?;
            hash_input.extend_from_slice(&fnv1a64(&bytes).to_le_bytes());
            let fit = FitFile::read(f)?;
            let setting = setting_of_fit(&fit).map_err(|m| IoError::format(f, m))?;
            let id = f.file_stem().map(|s| s.to_string_lossy().into_owned());
            for e in &fit.effects {
                // parameters in the order of EFFECTS.md (FitFile::read checked the name)
                let specs = crate::model::effects::effect_by_name(&e.effect)
                    .map(|eff| eff.params())
                    .unwrap_or(&[]);
                for p in specs.iter().map(|s| s.name) {
                    let (Some(Some(v)), Some(Some(se))) = (e.params.get(p), e.std_error.get(p))
                    else {
                        continue;
                    };
                    if !(v.is_finite() && *se > 0.0 && se.is_finite()) {
                        continue;
                    }
                    rows.push(StudyRow {
                        line: 0,
                        print_id: id.clone(),
                        setting: setting.clone(),
                        effect: e.effect.clone(),
                        param: p.to_string(),
                        value: *v,
                        std_error: *se,
                    });
                }
            }
        }
        if rows.is_empty() {
            return Err(IoError::format(
                dir,
                "the fit files hold no parameter with a value and a standard error",
            ));
        }
        Ok(Study {
            source: dir.to_path_buf(),
            hash: format!("fnv1a64:{:016x}", fnv1a64(&hash_input)),
            rows,
        })
    }

    /// The (effect, parameter) pairs in order of first appearance.
    pub fn params(&self) -> Vec<(String, String)> {
        let mut out: Vec<(String, String)> = Vec::new();
        for r in &self.rows {
            if !out.iter().any(|(e, p)| *e == r.effect && *p == r.param) {
                out.push((r.effect.clone(), r.param.clone()));
            }
        }
        out
    }

    /// Materials in order of first appearance.
    pub fn materials(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for r in &self.rows {
            if !out.contains(&r.setting.material) {
                out.push(r.setting.material.clone());
            }
        }
        out
    }

    /// Writes the study in the CSV layout of [`STUDY_COLUMNS`] (with `print_id` first).
    pub fn to_csv(&self) -> Result<Vec<u8>, csv::Error> {
        let mut w = csv::Writer::from_writer(Vec::new());
        let mut header = vec!["print_id"];
        header.extend_from_slice(&STUDY_COLUMNS);
        w.write_record(&header)?;
        for r in &self.rows {
            w.write_record([
                r.print_id.clone().unwrap_or_default(),
                r.setting.material.clone(),
                format!("{}", r.setting.binder_entry_pct),
                format!("{}", r.setting.orientation_deg),
                format!("{}", r.setting.scale),
                r.effect.clone(),
                r.param.clone(),
                format!("{}", r.value),
                format!("{}", r.std_error),
            ])?;
        }
        w.into_inner().map_err(|e| csv::Error::from(e.into_error()))
    }
}

/// The process setting from a fit file's `factors` object.
pub fn setting_of_fit(fit: &FitFile) -> Result<Setting, String> {
    let get_num = |k: &str| -> Result<f64, String> {
        match fit.factors.get(k) {
            Some(v) => v
                .as_f64()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("factors.{k} = {v} is not a number")),
            None => Err(format!(
                "the fit has no factors.{k} (set the print's factors with `warpfit fit --factors`)"
            )),
        }
    };
    let material = match fit.factors.get("material") {
        Some(serde_json::Value::String(s)) if !s.is_empty() => s.clone(),
        Some(v) => return Err(format!("factors.material = {v} is not a name")),
        None => return Err("the fit has no factors.material".into()),
    };
    let s = Setting {
        material,
        binder_entry_pct: get_num("binder_entry_pct")?,
        orientation_deg: get_num("orientation_deg")?,
        scale: get_num("scale")?,
    };
    check_setting(&s)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "print_id,part,material,binder_entry_pct,orientation_deg,scale,effect,param,value,std_error\n";

    fn parse(text: &str) -> Result<Study, IoError> {
        Study::parse_csv(Path::new("s.csv"), text.as_bytes())
    }

    #[test]
    fn reads_rows_and_keeps_lines() {
        let s = parse(&format!(
            "{HEADER}P1,bar,PolyPor,15,0,1,curling,h1,0.29,0.008\nP1,bar,PolyPor,15,0,1,curling,d,24.5,0.3\n"
        ))
        .unwrap();
        assert_eq!(s.rows.len(), 2);
        assert_eq!(s.rows[1].line, 3);
        assert_eq!(s.rows[1].param, "d");
        assert_eq!(s.params().len(), 2);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let e = parse("material,binder_entry_pct,orientation_deg,scale,effect,param,value\nA,1,0,1,curling,h1,1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("s.csv") && e.contains("missing column 'std_error'"),
            "{e}"
        );
        let e = parse(&format!(
            "{HEADER}P1,bar,PolyPor,15,0,1,curling,h1,abc,0.008\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("line 2, column 'value': 'abc'"), "{e}");
        let e = parse("").unwrap_err().to_string();
        assert!(e.contains("empty file"), "{e}");
        let e = parse(HEADER).unwrap_err().to_string();
        assert!(e.contains("no data rows"), "{e}");
        let e = parse(&format!("{HEADER}P1,bar,PolyPor,15,0,1,curling,q,1,0.1\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 2") && e.contains("no parameter 'q'"),
            "{e}"
        );
        let e = parse(&format!("{HEADER}P1,bar,PolyPor,15,0,0,curling,h1,1,0.1\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("scale"), "{e}");
        let e = parse(&format!("{HEADER}P1,bar,PolyPor,15,0,1,curling,h1,1,0\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("std_error = 0 must be positive"), "{e}");
        let e = parse(&format!("{HEADER}P1,bar,PolyPor,15,0,1,curling,h1,1\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("9 fields"), "{e}");
    }

    #[test]
    fn fnv_matches_reference_vectors() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
