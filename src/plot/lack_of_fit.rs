//! The lack-of-fit plot: the residual left by the fitted effects, binned on the part's
//! faces (the cells of [`crate::fit::lack_of_fit::cells`]), one panel per face direction, each
//! cell coloured by its mean residual (mm; blue below, red above the fitted surface, the
//! scale clipped at the largest |mean|). A cell whose mean is within 2 σ/√n of zero (what
//! noise alone gives) is drawn pale. CAD frame, mm.

use std::path::Path;

use plotters::prelude::*;

use super::{write_png_atomic, PlotError, FONT};
use crate::fit::lack_of_fit::cells::{Cell, FACE_NAMES};
use crate::fit::lack_of_fit::Assessment;

const SIZE: (u32, u32) = (1200, 720);

/// Blue–white–red for `value` in `[−clip, clip]`.
fn diverging(value: f64, clip: f64) -> RGBColor {
    let t = (value / clip.max(1e-12)).clamp(-1.0, 1.0);
    let (a, b) = if t < 0.0 {
        ((255.0, 255.0, 255.0), (33.0, 102.0, 172.0))
    } else {
        ((255.0, 255.0, 255.0), (178.0, 24.0, 43.0))
    };
    let s = t.abs();
    let mix = |x: f64, y: f64| (x + (y - x) * s).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The two in-face axes of a face direction.
fn face_axes(face: usize) -> (usize, usize) {
    match face / 2 {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// Writes the plot; `values` are the cell means to show (the residual's, or after freeform).
pub fn write_lack_of_fit_plot(a: &Assessment, path: &Path) -> Result<(), PlotError> {
    let lof = &a.lack_of_fit;
    let clip = a
        .cells
        .iter()
        .map(|c| c.mean_residual.abs())
        .fold(0.0, f64::max)
        .max(1e-6);
    let title = format!(
        "residual left by the fitted effects, binned per face: noise {:.4} mm, structured {:.4} mm RMS, z = {:.1} ({}) — colour ±{:.3} mm",
        lof.noise_mm,
        lof.structured_rms_mm,
        lof.test.z,
        if lof.significant { "significant lack of fit" } else { "no lack of fit" },
        clip
    );
    write_png_atomic(path, SIZE, |root| {
        root.draw_text(&title, &(FONT, 17).into_font().color(&BLACK), (12, 8))
            .map_err(|e| e.to_string())?;
        let body = root.margin(36, 8, 8, 8);
        let panels = body.split_evenly((2, 3));
        for (face, panel) in [5usize, 4, 1, 0, 3, 2].iter().zip(panels.iter()) {
            draw_face(panel, a, *face, clip).map_err(|e| e.to_string())?;
        }
        Ok(())
    })
}

fn draw_face(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    a: &Assessment,
    face: usize,
    clip: f64,
) -> Result<(), String> {
    let (u, v) = face_axes(face);
    let b = &a.grid.bounds;
    let ext = b.extent();
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as f64 - 20.0, h as f64 - 50.0);
    let scale = (w / ext[u].max(1e-9)).min(h / ext[v].max(1e-9));
    let size = a.grid.size();
    let cells: Vec<&Cell> = a.cells.iter().filter(|c| c.face == face).collect();
    let s = crate::fit::lack_of_fit::cells::structure(cells.iter().copied());
    let label = format!(
        "{} face: {} cells, {} points, z = {:.1}, structured {:.4} mm",
        FACE_NAMES[face], s.cells, s.points, s.z, s.structured_rms
    );
    area.draw_text(&label, &(FONT, 14).into_font().color(&BLACK), (10, 6))
        .map_err(|e| e.to_string())?;
    let px = |x: f64, y: f64| -> (i32, i32) {
        (
            (10.0 + (x - b.min[u]) * scale).round() as i32,
            (30.0 + (b.max[v] - y) * scale).round() as i32,
        )
    };
    area.draw(&Rectangle::new(
        [px(b.min[u], b.max[v]), px(b.max[u], b.min[v])],
        ShapeStyle::from(&RGBColor(200, 200, 200)).stroke_width(1),
    ))
    .map_err(|e| e.to_string())?;
    for c in cells {
        let (i, j) = (c.index[u], c.index[v]);
        let x0 = b.min[u] + i as f64 * size[u];
        let y0 = b.min[v] + j as f64 * size[v];
        let noise_only = c.mean_residual.abs() < 2.0 * c.sigma / (c.n as f64).sqrt();
        let col = if noise_only {
            RGBColor(238, 238, 238)
        } else {
            diverging(c.mean_residual, clip)
        };
        area.draw(&Rectangle::new(
            [px(x0, y0 + size[v]), px(x0 + size[u], y0)],
            col.filled(),
        ))
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}
