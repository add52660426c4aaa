//! The units check: is the scan about the size of the reference, or a part of it?
//!
//! The size of a point set is the diagonal of its trimmed extents along its principal axes
//! (the 2.5 % and 97.5 % quantiles; the axes of the 95 % of points nearest the median, so
//! that stray outliers do not count): independent of the
//! pose, and for a scan of every face but the down skin within a few per cent of the CAD's.
//! A partial scan (one side, a crop, a ring) is smaller, so only these are errors:
//!
//! * a scan about 1/25.4 or 1/1000 of the reference (within −30 %/+15 %): inches or metres
//!   read as millimetres; the message names `--scan-units`;
//! * a scan about 25.4× or 1000× larger: the other way round (a reference in inches or
//!   metres, or a scan in other units); the message names `--scan-units` and `--cad-units`;
//! * any other scan more than [`MAX_RATIO`] times the reference's size: it holds more than
//!   this part.

use super::candidates::principal_axes;
use super::icp::quantile;
use super::RegistrationError;
use crate::geometry::Point3;

/// Fraction trimmed at each end of every principal axis.
const TRIM: f64 = 0.025;

/// A scan larger than this many times the reference's size is not of it.
pub const MAX_RATIO: f64 = 1.3;

/// The trimmed principal extents' diagonal of `points` (mm); 0 for fewer than two points.
pub fn robust_size(points: &[Point3]) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    // the axes of the points nearest the median centre: a few far outliers would turn them
    let median = |k: usize| {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        quantile(&mut v, 0.5)
    };
    let m = Point3::new(median(0), median(1), median(2));
    let mut r: Vec<f64> = points.iter().map(|p| (p - m).norm()).collect();
    let r_max = quantile(&mut r, 1.0 - 2.0 * TRIM);
    let core: Vec<Point3> = points
        .iter()
        .filter(|p| (*p - m).norm() <= r_max)
        .copied()
        .collect();
    let (c, axes) = principal_axes(&core);
    let mut sum_sq = 0.0;
    let mut buf = Vec::with_capacity(points.len());
    for k in 0..3 {
        let a = axes.column(k).into_owned();
        buf.clear();
        buf.extend(points.iter().map(|p| (p - c).dot(&a)));
        let lo = quantile(&mut buf, TRIM);
        let hi = quantile(&mut buf, 1.0 - TRIM);
        sum_sq += (hi - lo) * (hi - lo);
    }
    sum_sq.sqrt()
}

/// Checks the scan's size (`scan_size`, mm) against the reference's (`cad_size`).
pub fn check_scale(scan_size: f64, cad_size: f64) -> Result<(), RegistrationError> {
    let r = scan_size / cad_size;
    let near = |target: f64| r >= 0.7 * target && r <= 1.15 * target;
    let units = |factor: f64, unit: &'static str, smaller: bool| RegistrationError::Units {
        scan_size,
        cad_size,
        factor,
        unit,
        smaller,
    };
    if near(1.0 / 25.4) {
        Err(units(25.4, "inches", true))
    } else if near(1e-3) {
        Err(units(1000.0, "metres", true))
    } else if near(25.4) {
        Err(units(25.4, "inches", false))
    } else if near(1000.0) {
        Err(units(1000.0, "metres", false))
    } else if r > MAX_RATIO || !r.is_finite() {
        Err(RegistrationError::TooLarge {
            scan_size,
            cad_size,
        })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_size_of_a_box_grid_is_its_diagonal_and_ignores_a_far_outlier() {
        let mut pts: Vec<Point3> = (0..=40)
            .flat_map(|i| (0..=10).map(move |j| Point3::new(i as f64 * 2.5, j as f64 * 2.0, 0.0)))
            .collect();
        let clean = robust_size(&pts);
        let want = (100f64.powi(2) + 20f64.powi(2)).sqrt();
        assert!((clean / want - 1.0).abs() < 0.06, "{clean} vs {want}");
        pts.push(Point3::new(5000.0, 0.0, 300.0));
        assert!((robust_size(&pts) / clean - 1.0).abs() < 0.02);
    }

    #[test]
    fn units_errors_name_the_option_and_partial_scans_pass() {
        assert!(check_scale(98.0, 98.0).is_ok());
        assert!(check_scale(20.0, 98.0).is_ok(), "a crop");
        for (size, words) in [
            (98.0 / 25.4, vec!["inches", "--scan-units"]),
            (0.098, vec!["metres", "--scan-units"]),
            (98.0 * 25.4, vec!["--scan-units", "--cad-units"]),
            (98_000.0, vec!["--scan-units", "--cad-units"]),
            (400.0, vec!["not of this part"]),
        ] {
            let e = check_scale(size, 98.0).unwrap_err().to_string();
            for w in words {
                assert!(e.contains(w), "{size}: {e}");
            }
        }
    }
}
