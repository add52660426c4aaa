//! Plots of a fit ([`Fit`]), CAD frame, mm, drawn from its residual samples
//! ([`ResidualSample`]: foot point on the nominal surface, outward face normal `n`, the
//! deviation `n·(q − foot)` of the registered scan point `q` from the nominal surface at the
//! fitted pose, and the residual against the fitted, warped surface).
//!
//! - `{stem}.deviation.png`: colour maps of the top view (X–Y: the +Z face, or the −Z face
//!   where the top was not scanned) and the side view (X–Z: the ±Y face with more points),
//!   before the fit (the deviation) and after it (the residual). A map cell (3 px) shows the
//!   mean over the samples nearest the viewer (within 0.25 mm of the cell's extreme depth, so
//!   an inner wall does not mix with the outer one). One diverging scale on all four panels,
//!   symmetric about 0 and clipped at the 99th percentile of |deviation| of the before panels:
//!   red is outward (material beyond the nominal), blue inward. Equal aspect, except that a
//!   panel thinner than 56 px is stretched across (the caption says by how much).
//! - `{stem}.profile.png`: the paper's Fig. 2 shapes. The deviation of the main face (+Z, or
//!   the most populated of −Z, −Y, +Y) binned along X — median and quartiles per bin, of the
//!   samples on the face's outer plane within the middle half of the face across — and over
//!   it the fitted model along the face's middle line, `Σ_e u_e(p)·n` (every fitted effect
//!   instance, `p` on the nominal face); the −Z face beside the +Z face where both were seen
//!   (curling: `h2` on top, `h1` below). Where the ±Y side faces show at least half as much
//!   as the main faces (blocked shrinkage bulges in Y), their profiles are drawn below.
//! - `{stem}.histogram.png`: the residuals, with the Gaussian `N·Δ·φ(r/σ̂)/σ̂` of the fit's
//!   robust residual scale σ̂ (bin width `Δ`, `N` samples) and the samples' RMS.
//!
//! What is drawn is reduced from the samples in [`reduce`]; [`draw`] turns it into pixels.

use std::path::{Path, PathBuf};

use super::{write_png_atomic, PlotError};
use crate::error::IoError;
use crate::fit::fitting::Fit;
use crate::geometry::mesh::TriMesh;
use draw::{
    draw_deviation, draw_histogram, draw_profiles, effects_title, map_title, MapLayout, HIST_SIZE,
};
use reduce::{finite_samples, DeviationMap, Histogram, Profiles};

/// Writes `{stem}.deviation.png`, `{stem}.profile.png`, `{stem}.histogram.png` and, where the
/// fit's model check ran, `{stem}.lack_of_fit.png` into `dir` (created if missing), each
/// atomically, and returns their paths in that order.
pub fn write_fit_plots(
    fit: &Fit,
    cad: &TriMesh,
    dir: &Path,
    stem: &str,
) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|e| IoError::io(dir, e))?;
    let bbox = cad.bounding_box();
    let samples = finite_samples(fit);
    let title = effects_title(fit);

    let map = DeviationMap::new(&samples, &bbox);
    let map_title = map_title(&title);
    let map_layout = MapLayout::new(&bbox, map_title.len());
    let deviation = dir.join(format!("{stem}.deviation.png"));
    write_png_atomic(&deviation, map_layout.size, |root| {
        draw_deviation(root, &map, &map_layout, &map_title)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;

    let profiles = Profiles::new(fit, &samples, &bbox);
    let profile = dir.join(format!("{stem}.profile.png"));
    write_png_atomic(&profile, profiles.size(title.len()), |root| {
        draw_profiles(root, &profiles, &title)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;

    let hist = Histogram::new(fit, &samples);
    let histogram = dir.join(format!("{stem}.histogram.png"));
    write_png_atomic(&histogram, HIST_SIZE, |root| {
        draw_histogram(root, &hist, fit)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;
    let mut written = vec![deviation, profile, histogram];
    // the structured residual, where the model check ran
    if let Some(a) = &fit.check.assessment {
        let path = dir.join(format!("{stem}.lack_of_fit.png"));
        super::lack_of_fit::write_lack_of_fit_plot(a, &path)?;
        written.push(path);
    }
    Ok(written)
}

mod draw;
mod reduce;
#[cfg(test)]
mod tests;
