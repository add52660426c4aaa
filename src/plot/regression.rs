//! Plots like the paper's Fig. 3: for one effect, each parameter against each process factor
//! — the study's prints on that one-factor slice (the other factors at the base) with their
//! standard errors as bars, and the fitted curve with its 90 % prediction band, per material.

use std::path::Path;

use plotters::prelude::*;

use super::tick_label;
use super::{write_png_atomic, PlotError, FONT};
use crate::produce::regression::study::FACTOR_NAMES;
use crate::produce::regression::{ModelFile, ParamModel, Setting, Study};

const PANEL: (u32, u32) = (430, 300);
const TITLE_H: u32 = 44;
const COLORS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
];

fn factor_label(f: usize) -> &'static str {
    match f {
        0 => "binder entry (%)",
        1 => "orientation (°)",
        _ => "scale (–)",
    }
}

/// The base setting with factor `f` set to `x`.
fn slice_setting(material: &str, base: [f64; 3], f: usize, x: f64) -> Setting {
    let mut v = base;
    v[f] = x;
    Setting {
        material: material.to_string(),
        binder_entry_pct: v[0],
        orientation_deg: v[1],
        scale: v[2],
    }
}

struct Series {
    color: RGBColor,
    material: String,
    curve: Vec<(f64, f64, f64, f64)>,
    points: Vec<(f64, f64, f64)>,
}

fn panel_series(
    pm: &ParamModel,
    study: &Study,
    base: [f64; 3],
    f: usize,
) -> (f64, f64, Vec<Series>) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for r in pm.ranges.values() {
        let range = match f {
            0 => r.binder_entry_pct,
            1 => r.orientation_deg,
            _ => r.scale,
        };
        lo = lo.min(range[0]);
        hi = hi.max(range[1]);
    }
    let mut series = Vec::new();
    for (mi, material) in pm.structure.materials.iter().enumerate() {
        let color = COLORS[mi % COLORS.len()];
        let n = 121;
        let curve: Vec<(f64, f64, f64, f64)> = (0..n)
            .filter_map(|i| {
                let x = if hi > lo {
                    lo + (hi - lo) * i as f64 / (n - 1) as f64
                } else {
                    lo
                };
                pm.predict(&slice_setting(material, base, f, x))
                    .ok()
                    .map(|p| (x, p.value, p.lo, p.hi))
            })
            .collect();
        let points: Vec<(f64, f64, f64)> = study
            .rows
            .iter()
            .filter(|r| {
                r.effect == pm.effect && r.param == pm.param && &r.setting.material == material
            })
            .filter(|r| {
                let x = r.setting.factors();
                (0..3).all(|g| g == f || x[g] == base[g])
            })
            .map(|r| (r.setting.factors()[f], r.value, r.std_error))
            .collect();
        series.push(Series {
            color,
            material: material.clone(),
            curve,
            points,
        });
    }
    (lo, hi, series)
}

/// A panel of a factor the study kept at one value: the caption and a note.
fn draw_unvaried(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    caption: &str,
    f: usize,
    value: f64,
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .caption(caption, (FONT, 15))
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(std::iter::once(Text::new(
            format!("not varied in the study ({} = {value})", FACTOR_NAMES[f]),
            (0.1, 0.5),
            (FONT, 13).into_font(),
        )))
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// The span of the panel's values: the curves with their bands and the prints with their
/// error bars; none when nothing is finite.
fn value_range(series: &[Series]) -> Option<(f64, f64)> {
    let mut ylo = f64::INFINITY;
    let mut yhi = f64::NEG_INFINITY;
    for s in series {
        for (_, v, l, h) in &s.curve {
            ylo = ylo.min(*l).min(*v);
            yhi = yhi.max(*h).max(*v);
        }
        for (_, v, e) in &s.points {
            ylo = ylo.min(v - e);
            yhi = yhi.max(v + e);
        }
    }
    (ylo.is_finite() && yhi.is_finite()).then_some((ylo, yhi))
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    pm: &ParamModel,
    study: &Study,
    base: [f64; 3],
    f: usize,
    legend: bool,
) -> Result<(), String> {
    let (lo, hi, series) = panel_series(pm, study, base, f);
    let caption = format!("{}.{} vs {}", pm.effect, pm.param, FACTOR_NAMES[f]);
    if hi <= lo {
        return draw_unvaried(area, &caption, f, lo);
    }
    let (ylo, yhi) = value_range(&series).ok_or_else(|| format!("{caption}: nothing to draw"))?;
    let pad = 0.06 * (yhi - ylo).max(1e-9);
    let (ylo, yhi) = (ylo - pad, yhi + pad);
    let xpad = 0.03 * (hi - lo);
    let unit = if pm.unit.is_empty() {
        String::new()
    } else {
        format!(" ({})", pm.unit)
    };
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .caption(&caption, (FONT, 15))
        .x_label_area_size(36)
        .y_label_area_size(58)
        .build_cartesian_2d(lo - xpad..hi + xpad, ylo..yhi)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(factor_label(f))
        .y_desc(format!("{}{unit}", pm.param))
        .label_style((FONT, 11))
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .axis_desc_style((FONT, 12))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| e.to_string())?;
    if ylo < 0.0 && yhi > 0.0 {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(lo - xpad, 0.0), (hi + xpad, 0.0)],
                BLACK.mix(0.4),
            )))
            .map_err(|e| e.to_string())?;
    }
    for s in &series {
        let band: Vec<(f64, f64)> = s
            .curve
            .iter()
            .map(|c| (c.0, c.3))
            .chain(s.curve.iter().rev().map(|c| (c.0, c.2)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                s.color.mix(0.15).filled(),
            )))
            .map_err(|e| e.to_string())?;
        let color = s.color;
        let line = chart
            .draw_series(LineSeries::new(
                s.curve.iter().map(|c| (c.0, c.1)),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?;
        if legend {
            line.label(s.material.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        }
        chart
            .draw_series(s.points.iter().map(|(x, v, e)| {
                PathElement::new(vec![(*x, v - e), (*x, v + e)], color.stroke_width(1))
            }))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                s.points
                    .iter()
                    .map(|(x, v, _)| Circle::new((*x, *v), 3, color.filled())),
            )
            .map_err(|e| e.to_string())?;
    }
    if legend {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, 12))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Writes the Fig. 3-like PNG of one effect: a row per parameter, a column per factor.
pub fn plot_effect(
    model: &ModelFile,
    study: &Study,
    effect: &str,
    path: &Path,
) -> Result<(), PlotError> {
    let params: Vec<&ParamModel> = model.models.iter().filter(|m| m.effect == effect).collect();
    if params.is_empty() {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            message: format!("the model has no parameter of effect '{effect}'"),
        });
    }
    let base = [
        model.base.binder_entry_pct,
        model.base.orientation_deg,
        model.base.scale,
    ];
    let rows = params.len() as u32;
    let size = (3 * PANEL.0, TITLE_H + rows * PANEL.1);
    write_png_atomic(path, size, |root| {
        let (title, body) = root.split_vertically(TITLE_H);
        title
            .draw_text(
                &format!(
                    "{effect}: parameters against process factors (others at base {} %, {}°, scale {})",
                    base[0], base[1], base[2]
                ),
                &(FONT, 17).into_font().color(&BLACK),
                (12, 6),
            )
            .map_err(|e| e.to_string())?;
        title
            .draw_text(
                "points: study prints ± std_error; line: regression; band: 90 % prediction interval",
                &(FONT, 13).into_font().color(&BLACK.mix(0.7)),
                (12, 26),
            )
            .map_err(|e| e.to_string())?;
        let panels = body.split_evenly((params.len(), 3));
        for (i, area) in panels.iter().enumerate() {
            let (r, f) = (i / 3, i % 3);
            draw_panel(area, params[r], study, base, f, i == 0)?;
        }
        Ok(())
    })
}
