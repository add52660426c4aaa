//! The scene plot: the scan seen from above and from the side, each point coloured by what
//! segmentation made of it (kept for the part; table; other clusters; outliers; what touched
//! the part, where something did), with the counts in the legend. With a table, "above" is along the table's normal (scan frame
//! otherwise), mm.

use std::path::Path;

use plotters::prelude::*;

use super::{write_png_atomic, PlotError, FONT};
use crate::geometry::{Point3, Vector3};
use crate::scan::segment::{PointClass, Segmentation};

/// Points drawn at most (every k-th, so the picture is the same for the same input).
const MAX_DRAWN: usize = 150_000;

const KEPT: RGBColor = RGBColor(31, 119, 180);
const TABLE: RGBColor = RGBColor(170, 170, 170);
const OTHER: RGBColor = RGBColor(255, 127, 14);
const OUTLIER: RGBColor = RGBColor(214, 39, 40);
const TOUCHING: RGBColor = RGBColor(148, 103, 189);

fn colour(c: Option<&PointClass>) -> (RGBColor, usize) {
    match c {
        None | Some(PointClass::Body(_)) => (KEPT, 0),
        Some(PointClass::Table(_)) | Some(PointClass::BelowTable) => (TABLE, 1),
        Some(PointClass::Other(_)) => (OTHER, 2),
        Some(PointClass::Outlier) => (OUTLIER, 3),
        Some(PointClass::Touching(_)) => (TOUCHING, 4),
    }
}

/// Writes the scene plot of one view (`points` as segmented into `seg`) to `path` (PNG).
pub fn write_scene_plot(
    path: &Path,
    points: &[Point3],
    seg: &Segmentation,
    title: &str,
) -> Result<(), PlotError> {
    let (drawn, counts) = project(points, seg);
    let range = |k: usize| {
        let (lo, hi) = drawn
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| {
                (lo.min(d.0[k]), hi.max(d.0[k]))
            });
        if lo.is_finite() {
            (lo - 1.0, hi + 1.0)
        } else {
            (0.0, 1.0)
        }
    };
    let (ru, rv, rw) = (range(0), range(1), range(2));
    write_png_atomic(path, (1000, 900), |root| {
        let root = root.titled(title, (FONT, 20)).map_err(|e| e.to_string())?;
        let (top, side) = root.split_vertically(560);
        let labels = [
            "kept (the part)",
            "table plane",
            "other objects",
            "outliers",
            "touching the part",
        ];
        let panel = |area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
                     caption: &str,
                     axes: (usize, usize),
                     ranges: ((f64, f64), (f64, f64)),
                     legend: bool|
         -> Result<(), String> {
            let mut chart = ChartBuilder::on(area)
                .caption(caption, (FONT, 15))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(45)
                .build_cartesian_2d(ranges.0 .0..ranges.0 .1, ranges.1 .0..ranges.1 .1)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("mm")
                .y_desc("mm")
                .label_style((FONT, 12))
                .draw()
                .map_err(|e| e.to_string())?;
            // table first, the part last, so the part is not hidden; what touched the part
            // only where something did
            let order: &[usize] = if counts[4] > 0 {
                &[1, 3, 2, 4, 0]
            } else {
                &[1, 3, 2, 0]
            };
            for &k in order {
                let s = chart
                    .draw_series(
                        drawn
                            .iter()
                            .filter(|d| d.1 == k)
                            .map(|d| Pixel::new((d.0[axes.0], d.0[axes.1]), d.2)),
                    )
                    .map_err(|e| e.to_string())?;
                if legend {
                    let col = [KEPT, TABLE, OTHER, OUTLIER, TOUCHING][k];
                    s.label(format!("{}: {} points", labels[k], counts[k]))
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 4), (x + 10, y + 4)], col.filled())
                        });
                }
            }
            if legend {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font((FONT, 13))
                    .draw()
                    .map_err(|e| e.to_string())?;
            }
            Ok(())
        };
        panel(&top, "from above", (0, 1), (ru, rv), true)?;
        panel(&side, "from the side", (0, 2), (ru, rw), false)?;
        Ok(())
    })
}

/// A drawn point: its coordinates along the picture's axes (the scan's X laid into the
/// table, across, up), its class index and colour.
type Drawn = ([f64; 3], usize, RGBColor);

/// At most [`MAX_DRAWN`] of `points` in the picture's axes, and the points of each class.
fn project(points: &[Point3], seg: &Segmentation) -> (Vec<Drawn>, [usize; 5]) {
    let up = seg
        .tables
        .first()
        .map(|t| t.normal)
        .unwrap_or_else(Vector3::z);
    // the scan's X laid into the table plane, so the picture keeps the scanner's axes
    let x_in_plane = Vector3::x() - up * up.x;
    let u = if x_in_plane.norm() > 0.1 {
        x_in_plane.normalize()
    } else {
        Vector3::y() - up * up.y
    }
    .normalize();
    let v = up.cross(&u);
    let step = points.len().div_ceil(MAX_DRAWN).max(1);
    let drawn: Vec<Drawn> = points
        .iter()
        .enumerate()
        .step_by(step)
        .map(|(i, p)| {
            let (col, k) = colour(seg.class.get(i));
            (
                [u.dot(&p.coords), v.dot(&p.coords), up.dot(&p.coords)],
                k,
                col,
            )
        })
        .collect();
    let mut counts = [0usize; 5];
    if seg.class.is_empty() {
        counts[0] = points.len();
    } else {
        for c in &seg.class {
            counts[colour(Some(c)).1] += 1;
        }
    }
    (drawn, counts)
}
