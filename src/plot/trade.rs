//! The two-views plot: what the free-form net holds in the directions the views' relative
//! pose mimics ([`Trade`]), drawn along the part's length. Two views that each see one skin
//! (top and bottom) cannot tell a field that turns one skin against the other from the
//! views' relative pose; the picture shows that field on the top and the bottom skin's centre
//! lines, beside the whole net on the same lines. CAD frame, mm.

use std::path::Path;

use plotters::prelude::*;

use super::{write_png_atomic, PlotError, FONT};
use crate::fit::freeform::trade::Trade;
use crate::fit::freeform::FreeformFit;
use crate::geometry::ffd::{DisplacementField, Ffd};
use crate::geometry::{Point3, Vector3};

const SIZE: (u32, u32) = (1100, 700);
const SAMPLES: usize = 161;
const TOP: RGBColor = RGBColor(214, 39, 40);
const BOTTOM: RGBColor = RGBColor(31, 119, 180);

/// The net `like` with the coefficients `c` (3 per control point, x y z).
fn field_of(like: &Ffd, c: &nalgebra::DVector<f64>, path: &Path) -> Result<Ffd, PlotError> {
    let d: Vec<Vector3> = (0..like.control_point_count())
        .map(|j| Vector3::new(c[3 * j], c[3 * j + 1], c[3 * j + 2]))
        .collect();
    Ffd::new(*like.cuboid(), like.bases().clone(), d).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Along X on the top (+Z) and bottom (−Z) faces' centre lines of the part's box: (x, the
/// field's Z component on the top, on the bottom), mm.
fn along(field: &impl DisplacementField, net: &FreeformFit) -> Vec<(f64, f64, f64)> {
    let b = net.instance.region();
    let y = 0.5 * (b.min[1] + b.max[1]);
    (0..SAMPLES)
        .map(|i| {
            let x = b.min[0] + (b.max[0] - b.min[0]) * i as f64 / (SAMPLES - 1) as f64;
            let top = field.displacement(&Point3::new(x, y, b.max[2])).z;
            let bottom = field.displacement(&Point3::new(x, y, b.min[2])).z;
            (x, top, bottom)
        })
        .collect()
}

/// Writes the plot of `trade` for the net `net`; `title` names the scans.
pub fn write_trade_plot(
    net: &FreeformFit,
    trade: &Trade,
    title: &str,
    path: &Path,
) -> Result<(), PlotError> {
    let traded = along(&field_of(net.instance.ffd(), &trade.fitted, path)?, net);
    let whole = along(net.instance.ffd(), net);
    let panels = [
        (
            format!(
                "what the views cannot tell: the net's part in the {} traded direction(s), {:.3} mm RMS",
                trade.traded, trade.net_rms_mm
            ),
            traded,
        ),
        ("the whole net, for comparison".to_string(), whole),
    ];
    let lim = panels
        .iter()
        .flat_map(|p| p.1.iter().flat_map(|s| [s.1.abs(), s.2.abs()]))
        .fold(1e-4, f64::max)
        * 1.15;
    let b = net.instance.region();
    write_png_atomic(path, SIZE, |root| {
        let root = root.titled(title, (FONT, 18)).map_err(|e| e.to_string())?;
        let (upper, lower) = root.split_vertically(SIZE.1 / 2 - 10);
        for (area, (caption, line)) in [upper, lower].iter().zip(&panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(caption, (FONT, 15))
                .margin(10)
                .x_label_area_size(32)
                .y_label_area_size(60)
                .build_cartesian_2d(b.min[0]..b.max[0], -lim..lim)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("x along the part (CAD frame), mm")
                .y_desc("uz, mm")
                .label_style((FONT, 12))
                .draw()
                .map_err(|e| e.to_string())?;
            for (k, (colour, name)) in [(TOP, "top skin (+Z)"), (BOTTOM, "bottom skin (−Z)")]
                .into_iter()
                .enumerate()
            {
                let pts = line.iter().map(|s| (s.0, if k == 0 { s.1 } else { s.2 }));
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FONT, 13))
                .draw()
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    })
}
