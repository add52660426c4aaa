//! Compensation factors learned from re-prints (paper §6, Table 1; INTERFACE.md
//! `warpfit calibrate`).
//!
//! A row is one measured feature of an effect on two prints: `p` the pre-deformation applied
//! (mm), `u` the deviation without compensation, `c` the deviation with it. The part does not
//! take the pre-deformation fully: the deviation falls by `G` per millimetre of
//! pre-deformation, `u − c = G · p`. `G` is the least-squares slope through the origin over an
//! effect's rows, `G = Σ p (u − c) / Σ p²`, with the standard error
//! `se(G) = √(Σ r² / (n − 1) / Σ p²)`, `r = u − c − G p`. The factor to pass to
//! `compensate --factor` is `F = 1/G` (so that `F ×` the fitted deviation is cancelled), with
//! `se(F) = se(G) / G²` (delta method). With a single row there is no scatter to estimate an
//! error from: `std_error` is `null` and a note says so.
//!
//! The rows can also come from scans alone: the fit of the uncompensated print (`before`),
//! the fit of the compensated one (`after`) and the recipe that was applied. Each amplitude
//! parameter of an effect in all three is a row: `p = f · θ_recipe` (`f` the recipe's factor),
//! `u = θ_before`, `c = θ_after`.

use std::path::Path;

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use crate::error::IoError;
use crate::model::effects::{effect_by_name, ParamKind};
use crate::model::fitfile::FitFile;
use crate::produce::regression::study::CsvTable;

/// The columns the re-print table must have.
pub const REPRINT_COLUMNS: [&str; 4] = [
    "effect",
    "precompensation_mm",
    "uncompensated_mm",
    "compensated_mm",
];

/// One measured feature on an uncompensated and a compensated print.
#[derive(Clone, Debug, PartialEq)]
pub struct ReprintRow {
    /// Where it came from (e.g. `R.csv line 3`, or `curling.h1`).
    pub origin: String,
    pub effect: String,
    pub precompensation_mm: f64,
    pub uncompensated_mm: f64,
    pub compensated_mm: f64,
}

/// The calibration of one effect.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EffectFactor {
    /// `F = 1/G`: the factor for `compensate --factor`.
    pub factor: f64,
    /// Standard error of `F` (delta method); `null` with a single row.
    pub std_error: Option<f64>,
    /// `G`: the fall of the deviation per mm of pre-deformation.
    pub gain: f64,
    pub gain_std_error: Option<f64>,
    pub rows: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// FACTORS.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub factors: IndexMap<String, EffectFactor>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sources: Vec<String>,
}

/// Errors of calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{effect}: {message}")]
    Effect { effect: String, message: String },
}

/// Reads a re-print table (INTERFACE.md columns; others ignored).
pub fn read_reprints(path: &Path) -> Result<Vec<ReprintRow>, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_reprints(path, &bytes)
}

/// Parses re-print CSV bytes.
pub fn parse_reprints(path: &Path, bytes: &[u8]) -> Result<Vec<ReprintRow>, IoError> {
    let t = CsvTable::read(path, bytes, "re-print table")?;
    let c: Vec<usize> = REPRINT_COLUMNS
        .iter()
        .map(|n| t.column(n, &REPRINT_COLUMNS))
        .collect::<Result<_, _>>()?;
    let mut rows = Vec::with_capacity(t.records.len());
    for (line, rec) in &t.records {
        let effect = t.text(*line, rec, c[0])?;
        effect_by_name(&effect).map_err(|e| t.error(*line, e))?;
        rows.push(ReprintRow {
            origin: format!("{} line {line}", path.display()),
            effect,
            precompensation_mm: t.number(*line, rec, c[1])?,
            uncompensated_mm: t.number(*line, rec, c[2])?,
            compensated_mm: t.number(*line, rec, c[3])?,
        });
    }
    Ok(rows)
}

/// The gain and factor of every effect in the rows (in order of first appearance).
pub fn calibrate(rows: &[ReprintRow]) -> Result<Calibration, CalibrateError> {
    let mut effects: Vec<&str> = Vec::new();
    for r in rows {
        if !effects.contains(&r.effect.as_str()) {
            effects.push(&r.effect);
        }
    }
    let mut factors = IndexMap::new();
    for e in effects {
        let rs: Vec<&ReprintRow> = rows.iter().filter(|r| r.effect == e).collect();
        let err = |m: String| CalibrateError::Effect {
            effect: e.to_string(),
            message: m,
        };
        let spp: f64 = rs.iter().map(|r| r.precompensation_mm.powi(2)).sum();
        if spp <= 0.0 {
            return Err(err(format!(
                "every row has zero pre-compensation ({}), so the gain is undetermined",
                rs.iter()
                    .map(|r| r.origin.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        let spd: f64 = rs
            .iter()
            .map(|r| r.precompensation_mm * (r.uncompensated_mm - r.compensated_mm))
            .sum();
        let gain = spd / spp;
        if gain.is_nan() || gain <= 0.0 {
            return Err(err(format!(
                "gain G = {gain:.4} ≤ 0: the pre-deformation did not reduce the deviation, so no factor F = 1/G exists"
            )));
        }
        let n = rs.len();
        let (gain_se, note) = if n >= 2 {
            let ssr: f64 = rs
                .iter()
                .map(|r| {
                    (r.uncompensated_mm - r.compensated_mm - gain * r.precompensation_mm).powi(2)
                })
                .sum();
            (Some((ssr / (n - 1) as f64 / spp).sqrt()), None)
        } else {
            (
                None,
                Some(
                    "one row: the gain fits it exactly, so there is no scatter to estimate a standard error from"
                        .to_string(),
                ),
            )
        };
        factors.insert(
            e.to_string(),
            EffectFactor {
                factor: 1.0 / gain,
                std_error: gain_se.map(|s| s / (gain * gain)),
                gain,
                gain_std_error: gain_se,
                rows: n,
                note,
            },
        );
    }
    Ok(Calibration {
        factors,
        sources: vec![],
    })
}

/// Rows from fits: the uncompensated print (`before`), the compensated one (`after`) and the
/// recipe applied. Effects are paired by name and order of appearance; every amplitude or
/// strain parameter known in all three is a row.
pub fn reprints_from_fits(
    before: &FitFile,
    after: &FitFile,
    recipe: &FitFile,
    recipe_path: &Path,
) -> Result<Vec<ReprintRow>, IoError> {
    let nth = |fit: &FitFile, name: &str, k: usize| {
        fit.effects
            .iter()
            .filter(|e| e.effect == name)
            .nth(k)
            .cloned()
    };
    let mut rows = Vec::new();
    let mut seen: IndexMap<String, usize> = IndexMap::new();
    for rec in &recipe.effects {
        let k = *seen
            .entry(rec.effect.clone())
            .and_modify(|k| *k += 1)
            .or_insert(0);
        let (Some(b), Some(a)) = (nth(before, &rec.effect, k), nth(after, &rec.effect, k)) else {
            continue;
        };
        let effect =
            effect_by_name(&rec.effect).map_err(|e| IoError::format(recipe_path, e.to_string()))?;
        let f = rec.factor.unwrap_or(1.0);
        for spec in effect.params() {
            if !matches!(spec.kind, ParamKind::Amplitude | ParamKind::Strain) {
                continue;
            }
            let get = |r: &crate::model::fitfile::EffectRecord| {
                r.params.get(spec.name).copied().flatten()
            };
            if let (Some(p), Some(u), Some(c)) = (get(rec), get(&b), get(&a)) {
                rows.push(ReprintRow {
                    origin: format!("{}.{}", rec.effect, spec.name),
                    effect: rec.effect.clone(),
                    precompensation_mm: f * p,
                    uncompensated_mm: u,
                    compensated_mm: c,
                });
            }
        }
    }
    if rows.is_empty() {
        return Err(IoError::format(
            recipe_path,
            "no effect amplitude is known in the recipe and in both fits (effects are paired by name)",
        ));
    }
    Ok(rows)
}

impl Calibration {
    /// Writes FACTORS.json atomically.
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| IoError::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Reads FACTORS.json.
    pub fn read(path: &Path) -> Result<Calibration, IoError> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
        let c: Calibration = serde_json::from_str(&text).map_err(|e| {
            IoError::format(
                path,
                format!(
                    "not a warpfit factors file: {e} (line {}, column {})",
                    e.line(),
                    e.column()
                ),
            )
        })?;
        for (k, v) in &c.factors {
            if !(v.factor.is_finite() && v.factor > 0.0) {
                return Err(IoError::format(
                    path,
                    format!("factors.{k}.factor = {} is not a positive number", v.factor),
                ));
            }
        }
        Ok(c)
    }

    /// The factor per effect.
    pub fn factor_map(&self) -> IndexMap<String, f64> {
        self.factors
            .iter()
            .map(|(k, v)| (k.clone(), v.factor))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(effect: &str, p: f64, u: f64, c: f64) -> ReprintRow {
        ReprintRow {
            origin: "test".into(),
            effect: effect.into(),
            precompensation_mm: p,
            uncompensated_mm: u,
            compensated_mm: c,
        }
    }

    #[test]
    fn table1_gives_the_papers_factors() {
        let text = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scans/studies/table1-reprints.csv"
        ))
        .unwrap();
        let rows = parse_reprints(Path::new("table1-reprints.csv"), &text).unwrap();
        let c = calibrate(&rows).unwrap();
        for (e, want) in [
            ("curling", 2.17),
            ("blocked_shrinkage", 0.70),
            ("trapezoid", 1.11),
        ] {
            let f = c.factors[e].factor;
            assert!((f - want).abs() <= 0.03 * want, "{e}: {f} vs {want}");
        }
        // closed form for curling: p = 0.25, u − c = 0.11 and 0.12
        let g = 0.25 * (0.11 + 0.12) / (2.0 * 0.0625);
        assert!((c.factors["curling"].gain - g).abs() < 1e-12);
        let r = [0.11 - g * 0.25, 0.12 - g * 0.25];
        let se_g = ((r[0] * r[0] + r[1] * r[1]) / 1.0 / 0.125f64).sqrt();
        assert!((c.factors["curling"].gain_std_error.unwrap() - se_g).abs() < 1e-12);
        assert!((c.factors["curling"].std_error.unwrap() - se_g / (g * g)).abs() < 1e-12);
        // GUIDE.md's figures, to the digits it gives them: "curling 2.174 ± 0.095, blocked
        // shrinkage 0.696 ± 0.006, trapezoid 1.111"
        for (e, factor, se) in [
            ("curling", 2.174, Some(0.095)),
            ("blocked_shrinkage", 0.696, Some(0.006)),
            ("trapezoid", 1.111, None),
        ] {
            let got = &c.factors[e];
            assert!((got.factor - factor).abs() <= 5e-4, "{e}: {}", got.factor);
            match (got.std_error, se) {
                (Some(g), Some(want)) => assert!((g - want).abs() <= 5e-4, "{e}: ± {g}"),
                (None, None) => {}
                (g, want) => panic!("{e}: standard error {g:?}, GUIDE.md says {want:?}"),
            }
        }
        assert_eq!(c.factors["trapezoid"].rows, 1);
        assert!(c.factors["trapezoid"].std_error.is_none());
        assert!(c.factors["trapezoid"].note.is_some());
    }

    #[test]
    fn planted_gain_is_recovered_and_bad_rows_are_refused() {
        // exact rows u − c = 0.8 p: G = 0.8, F = 1.25, zero scatter
        let rows: Vec<ReprintRow> = [0.1, 0.2, 0.35]
            .iter()
            .map(|p| row("curling", *p, 0.5, 0.5 - 0.8 * p))
            .collect();
        let c = calibrate(&rows).unwrap();
        assert!((c.factors["curling"].factor - 1.25).abs() < 1e-12);
        assert!(c.factors["curling"].std_error.unwrap() < 1e-12);
        let e = calibrate(&[row("curling", 0.0, 0.3, 0.2)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("zero pre-compensation"), "{e}");
        let e = calibrate(&[row("curling", 0.2, 0.3, 0.4)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("≤ 0"), "{e}");
        let e = parse_reprints(
            Path::new("r.csv"),
            b"effect,precompensation_mm,compensated_mm\ncurling,1,2\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("r.csv") && e.contains("missing column 'uncompensated_mm'"),
            "{e}"
        );
        let e = parse_reprints(
            Path::new("r.csv"),
            b"effect,precompensation_mm,uncompensated_mm,compensated_mm\ncurl,1,2,1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 2") && e.contains("unknown effect 'curl'"),
            "{e}"
        );
    }
}
