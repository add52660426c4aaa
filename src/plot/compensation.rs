//! PNG plot of the predicted surface deviation along X (mm), before and after compensation
//! ([`super::predict`]): the largest |deviation| in each slab of the part, on one scale, and
//! the compensated print alone on its own scale below.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::plot::{write_png_atomic, PlotError, FONT};
use crate::produce::compensation::predict::Prediction;

/// Writes the profile of `pred` to `path` (PNG), atomically. `title` heads the plot.
pub fn plot_profile(path: &Path, pred: &Prediction, title: &str) -> Result<(), PlotError> {
    write_png_atomic(path, (1000, 760), |root| {
        draw(root, pred, title).map_err(|e| e.to_string())
    })
}

fn draw(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    pred: &Prediction,
    title: &str,
) -> Result<(), Box<dyn std::error::Error + 'static>> {
    let root = root.titled(title, (FONT, 22))?;
    let (top, bottom) = root.split_vertically(400);
    let bins: Vec<_> = pred.profile.iter().filter(|b| b.samples > 0).collect();
    let (x0, x1) = match (pred.profile.first(), pred.profile.last()) {
        (Some(a), Some(b)) if b.x_max > a.x_min => (a.x_min, b.x_max),
        _ => (0.0, 1.0),
    };
    let mid = |b: &crate::produce::compensation::ProfileBin| 0.5 * (b.x_min + b.x_max);
    let nice_max = |m: f64| if m > 0.0 { m * 1.1 } else { 1e-3 };

    let before_max = bins.iter().map(|b| b.before_max).fold(0.0, f64::max);
    let after_max = bins.iter().map(|b| b.after_max).fold(0.0, f64::max);
    let y_top = nice_max(before_max.max(after_max));
    let mut chart = ChartBuilder::on(&top)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .caption(
            format!(
                "predicted |deviation| from the nominal (max per slab): RMS {:.4} → {:.4} mm, max {:.4} → {:.4} mm",
                pred.before.surface.rms,
                pred.after.surface.rms,
                pred.before.surface.max,
                pred.after.surface.max
            ),
            (FONT, 15),
        )
        .build_cartesian_2d(x0..x1, 0.0..y_top)?;
    chart
        .configure_mesh()
        .x_desc("X (mm, CAD frame)")
        .y_desc("deviation (mm)")
        .draw()?;
    let red = RGBColor(200, 40, 40);
    let blue = RGBColor(30, 90, 200);
    labelled_line(
        &mut chart,
        bins.iter().map(|b| (mid(b), b.before_max)),
        red.stroke_width(2),
        "uncompensated print",
    )?;
    labelled_line(
        &mut chart,
        bins.iter().map(|b| (mid(b), b.after_max)),
        blue.stroke_width(2),
        "compensated print",
    )?;
    legend(&mut chart)?;

    let mut chart = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .caption("compensated print alone (max and RMS per slab)", (FONT, 15))
        .build_cartesian_2d(x0..x1, 0.0..nice_max(after_max))?;
    chart
        .configure_mesh()
        .x_desc("X (mm, CAD frame)")
        .y_desc("deviation (mm)")
        .draw()?;
    labelled_line(
        &mut chart,
        bins.iter().map(|b| (mid(b), b.after_max)),
        blue.stroke_width(2),
        "max",
    )?;
    let light = RGBColor(120, 170, 240);
    labelled_line(
        &mut chart,
        bins.iter().map(|b| (mid(b), b.after_rms)),
        light.stroke_width(1),
        "RMS",
    )?;
    legend(&mut chart)?;
    Ok(())
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawResult = Result<(), Box<dyn std::error::Error + 'static>>;

/// A line with its legend entry (a short stroke of the same style).
fn labelled_line<'b>(
    chart: &mut Chart<'b, 'b>,
    points: impl Iterator<Item = (f64, f64)>,
    style: ShapeStyle,
    label: &str,
) -> DrawResult {
    chart
        .draw_series(LineSeries::new(points, style))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    Ok(())
}

/// The legend box, top centre.
fn legend<'b>(chart: &mut Chart<'b, 'b>) -> DrawResult {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperMiddle)
        .draw()?;
    Ok(())
}
