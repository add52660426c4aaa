//! Lack of fit: does the fitted model leave spatially structured deviation beyond the
//! scanner's noise? (issue 13; fit file key `lack_of_fit`, INTERFACE.md). CAD frame, mm.
//!
//! Three steps, one module each:
//! 1. [`noise`] — the scanner's noise along the surface normal from local plane fits of the
//!    scan itself (k-d tree), independent of any model;
//! 2. [`residuals`] — the residual field of the fit: every scan point (up to 200 000) at its
//!    fitted pose against the fitted, warped surface;
//! 3. [`cells`] — the residual binned per face direction on a grid over the part, cell means
//!    against `σ²/n`: a χ² statistic, `z = (χ² − C)/√(2C) > 4`, and a floor on the RMS of the
//!    structured part (`max(0.005 mm, σ/4)`), so that huge scans do not flag microns; over
//!    the whole part or over any one face direction's cells (a field on the narrow faces
//!    alone is diluted by the large faces' clean cells).
//!
//! The *share of the deviation the effects explain* is `1 − S_res / S_dev`, with `S` the
//! structured energy (cell means squared, weighted by their counts, less the noise's share)
//! of the residual and of the deviation from the nominal surface at the fitted pose.

pub mod cells;
pub mod noise;
pub mod residuals;

use serde::Serialize;

use crate::geometry::distance::MeshDistance;
use crate::geometry::edges::SharpEdges;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::{Cuboid, Isometry3, Point3};
use cells::{CellGrid, Structure, FACE_NAMES};
pub use noise::{estimate_noise, NoiseError, NoiseEstimate};
pub use residuals::{residual_points, ResidualOptions, ResidualPoint};

/// What the fit file's `lack_of_fit` holds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LackOfFit {
    /// Structured deviation beyond the noise, large enough to matter.
    pub significant: bool,
    /// RMS of the residual against the fitted model, mm.
    pub rms_mm: f64,
    /// The scanner's noise along the surface normal, mm.
    pub noise_mm: f64,
    /// RMS of the structured part of the residual, mm.
    pub structured_rms_mm: f64,
    /// Share of the residual's mean square beyond the scanner's noise, `1 − noise²/rms²`
    /// in [0, 1]: what the fitted model leaves that the scanner's noise does not explain.
    pub beyond_noise_share: f64,
    /// The residual's RMS is at least [`FAR_ABOVE_NOISE`] times the noise: the fitted model
    /// does not describe the scan (an out-of-family warpage, a scanner's calibration error,
    /// or the wrong effects), whatever the test says about its structure.
    pub far_above_noise: bool,
    /// Share of the structured deviation from the nominal that the effects explain (None
    /// when the deviation itself is noise).
    pub explained_share: Option<f64>,
    pub test: TestRecord,
    /// Noise per face direction, mm.
    pub noise_by_face_mm: indexmap::IndexMap<String, f64>,
    /// Where the unexplained part lies: per face direction, largest structured RMS first.
    pub faces: Vec<FaceRecord>,
    /// The cells that contribute most to χ².
    pub worst_cells: Vec<CellRecord>,
    /// The same test after the `freeform` effect, when it was fitted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub after_freeform: Option<AfterRecord>,
}

/// The statistic and its thresholds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TestRecord {
    pub method: &'static str,
    pub points: usize,
    pub cells: usize,
    pub cell_size_mm: [f64; 3],
    pub chi2: f64,
    pub z: f64,
    pub z_threshold: f64,
    pub floor_mm: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaceRecord {
    pub face: &'static str,
    pub cells: usize,
    pub points: usize,
    pub z: f64,
    pub structured_rms_mm: f64,
    pub significant: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CellRecord {
    pub face: &'static str,
    /// Mean foot of the cell's points, CAD frame.
    pub center: [f64; 3],
    pub points: usize,
    pub mean_residual_mm: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AfterRecord {
    pub significant: bool,
    pub rms_mm: f64,
    pub structured_rms_mm: f64,
    pub z: f64,
}

/// Everything the assessment computed (the freeform stage and the plot reuse it).
#[derive(Clone, Debug)]
pub struct Assessment {
    pub lack_of_fit: LackOfFit,
    pub noise: NoiseEstimate,
    pub points: Vec<ResidualPoint>,
    pub grid: CellGrid,
    pub cells: Vec<cells::Cell>,
}

/// Why lack of fit could not be assessed.
#[derive(Debug, thiserror::Error)]
pub enum LackOfFitError {
    #[error(transparent)]
    Noise(#[from] NoiseError),
    #[error("lack of fit: no scan point lies on the fitted surface")]
    NoPoints,
}

/// The inputs: the nominal surface, the part's bounds, the views at their fitted poses
/// and the fitted model.
pub struct FittedScan<'a> {
    pub target: &'a MeshDistance,
    pub edges: &'a SharpEdges,
    pub bounds: Cuboid,
    /// `(scan_to_cad, points in the scan frame)` per view.
    pub views: Vec<(Isometry3, &'a [Point3])>,
    /// The fit's robust residual scale, mm (sets the gate, as in the fit).
    pub fit_sigma: f64,
    /// A wider gate than the fit's, mm (0: the fit's). The net of [`crate::fit::freeform`] is
    /// fitted within 0.5 mm: the fit's gate cuts the points where an out-of-family field
    /// is large, and a net that never sees them cannot bring them back.
    pub min_gate: f64,
}

/// Assesses the lack of fit of `model` (the fitted effects) to the scan.
pub fn assess(
    scan: &FittedScan,
    model: &(impl DisplacementField + ?Sized),
) -> Result<Assessment, LackOfFitError> {
    let posed: Vec<Vec<Point3>> = scan
        .views
        .iter()
        .map(|(pose, pts)| pts.iter().map(|p| pose * p).collect())
        .collect();
    let noise = estimate_noise(&posed)?;
    let mut opts = ResidualOptions::for_sigma(scan.fit_sigma);
    opts.gate = opts.gate.max(scan.min_gate);
    let points = residual_points(scan.target, scan.edges, &scan.views, model, &opts);
    if points.is_empty() {
        return Err(LackOfFitError::NoPoints);
    }
    let grid = CellGrid::for_part(&scan.bounds);
    let cells = cells::bin(&points, &grid, &noise, |p, _| p.residual);
    let lack_of_fit = summarise(&points, &noise, &grid, &cells);
    Ok(Assessment {
        lack_of_fit,
        noise,
        points,
        grid,
        cells,
    })
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}

fn summarise(
    points: &[ResidualPoint],
    noise: &NoiseEstimate,
    grid: &CellGrid,
    cells: &[cells::Cell],
) -> LackOfFit {
    let all = cells::structure(cells);
    let sigma = noise.sigma;
    let mut faces: Vec<FaceRecord> = (0..6)
        .filter_map(|f| {
            let s = cells::structure(cells.iter().filter(|c| c.face == f));
            (s.cells > 0).then(|| FaceRecord {
                face: FACE_NAMES[f],
                cells: s.cells,
                points: s.points,
                z: s.z,
                structured_rms_mm: s.structured_rms,
                significant: cells::is_significant(&s, noise.for_face(f)),
            })
        })
        .collect();
    faces.sort_by(|a, b| {
        (b.structured_rms_mm * b.structured_rms_mm * b.points as f64)
            .total_cmp(&(a.structured_rms_mm * a.structured_rms_mm * a.points as f64))
    });
    let mut ranked: Vec<&cells::Cell> = cells.iter().collect();
    ranked.sort_by(|a, b| b.chi2().total_cmp(&a.chi2()));
    let worst_cells = ranked
        .iter()
        .take(6)
        .map(|c| CellRecord {
            face: FACE_NAMES[c.face],
            center: [c.center.x, c.center.y, c.center.z],
            points: c.n,
            mean_residual_mm: c.mean_residual,
        })
        .collect();
    let rms_mm = rms(points.iter().map(|p| p.residual));
    LackOfFit {
        significant: cells::significant_anywhere(cells, noise),
        rms_mm,
        noise_mm: sigma,
        structured_rms_mm: all.structured_rms,
        beyond_noise_share: beyond_noise_share(rms_mm, sigma),
        far_above_noise: rms_mm >= FAR_ABOVE_NOISE * sigma,
        explained_share: explained_share(&all),
        test: TestRecord {
            method: "residual binned per face direction on a grid over the part; cell means against sigma^2/n; chi2 over the cells, z = (chi2 - C)/sqrt(2C); significant when, over the whole part or over one face direction's cells (at that face's noise), z > z_threshold and the structured RMS exceeds floor_mm",
            points: all.points,
            cells: all.cells,
            cell_size_mm: grid.size(),
            chi2: all.chi2,
            z: all.z,
            z_threshold: cells::Z_THRESHOLD,
            floor_mm: cells::floor(sigma),
        },
        noise_by_face_mm: (0..6)
            .filter_map(|f| noise.by_face[f].map(|v| (FACE_NAMES[f].to_string(), v)))
            .collect(),
        faces,
        worst_cells,
        after_freeform: None,
    }
}

/// The residual RMS at and above which it counts as far above the noise: three quarters of
/// its mean square are then beyond the noise.
pub const FAR_ABOVE_NOISE: f64 = 2.0;

/// `1 − noise²/rms²` in [0, 1] (0 for a residual of zero).
fn beyond_noise_share(rms: f64, noise: f64) -> f64 {
    if rms > 0.0 && rms.is_finite() {
        (1.0 - (noise / rms).powi(2)).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// `1 − S_res / S_dev` in [0, 1], None when the deviation has no structure.
fn explained_share(s: &Structure) -> Option<f64> {
    let dev = s.structured_deviation_rms.powi(2);
    (dev > 0.0).then(|| (1.0 - s.structured_rms.powi(2) / dev).clamp(0.0, 1.0))
}

/// The test repeated on the residual less a further field's normal component (the
/// `freeform` effect fitted on these points): `r − n · u(x̂)`.
pub fn after_field(
    a: &Assessment,
    field: &(impl DisplacementField + ?Sized),
) -> (AfterRecord, Vec<f64>) {
    let left: Vec<f64> = a
        .points
        .iter()
        .map(|p| p.residual - p.normal.dot(&field.displacement(&p.foot)))
        .collect();
    let cells = cells::bin(&a.points, &a.grid, &a.noise, |_, i| left[i]);
    let s = cells::structure(&cells);
    (
        AfterRecord {
            significant: cells::significant_anywhere(&cells, &a.noise),
            rms_mm: rms(left.iter().copied()),
            structured_rms_mm: s.structured_rms,
            z: s.z,
        },
        left,
    )
}

impl LackOfFit {
    /// The terminal summary's sentence.
    pub fn sentence(&self) -> String {
        let share = self
            .explained_share
            .map(|s| {
                format!(
                    "; the effects explain {:.0} % of the structured deviation",
                    100.0 * s
                )
            })
            .unwrap_or_default();
        let far = if self.far_above_noise {
            format!(
                "; the residual of {:.4} mm RMS is {:.1} × the noise: {:.0} % of it (by mean square) is not noise, which the fitted effects do not describe",
                self.rms_mm,
                self.rms_mm / self.noise_mm,
                100.0 * self.beyond_noise_share
            )
        } else {
            String::new()
        };
        let mut s = if self.significant {
            let face = self.faces.first().map(|f| f.face).unwrap_or("?");
            let at = self
                .worst_cells
                .first()
                .map(|c| {
                    format!(
                        " (largest near {:.0}, {:.0}, {:.0} mm on {})",
                        c.center[0], c.center[1], c.center[2], c.face
                    )
                })
                .unwrap_or_default();
            format!(
                "lack of fit: the effects leave {:.4} mm RMS of structured deviation beyond the scanner noise of {:.4} mm (z = {:.1} > {}), mostly on the {face} faces{at}{far}{share}",
                self.structured_rms_mm, self.noise_mm, self.test.z, self.test.z_threshold
            )
        } else {
            if self.far_above_noise {
                format!(
                    "lack of fit: no structure on the test's cells beyond the scanner noise of {:.4} mm (structured part {:.4} mm, z = {:.1}){far}{share}",
                    self.noise_mm, self.structured_rms_mm, self.test.z
                )
            } else {
                format!(
                    "lack of fit: none — the residual of {:.4} mm RMS is the scanner noise of {:.4} mm (structured part {:.4} mm, z = {:.1}){share}",
                    self.rms_mm, self.noise_mm, self.structured_rms_mm, self.test.z
                )
            }
        };
        if let Some(a) = &self.after_freeform {
            s.push_str(&format!(
                "; with freeform {:.4} mm RMS, structured {:.4} mm{}",
                a.rms_mm,
                a.structured_rms_mm,
                if a.significant {
                    " (still significant)"
                } else {
                    ""
                }
            ));
        } else if self.significant {
            s.push_str(" — add freeform to --effects to fit and compensate it");
        }
        s
    }
}
