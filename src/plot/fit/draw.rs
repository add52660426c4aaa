//! The drawing of the fit plots with plotters, from what [`super::reduce`] prepared: the
//! title lines, the 2×2 deviation map with its colour bar, the profile panels and the
//! residual histogram. Pixel layout and colours live here.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::reduce::{DeviationMap, FaceProfile, Grid, Histogram, Profiles, View};
use crate::fit::fitting::Fit;
use crate::geometry::{axis_name, Cuboid};
use crate::model::effects::{Frame, ParamKind};
pub(super) use crate::plot::colour::diverging;
use crate::plot::{tick_label, FONT};

pub(super) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(super) type DrawResult<T> = Result<T, Box<dyn std::error::Error + 'static>>;

pub(super) const TEXT: RGBColor = RGBColor(30, 30, 30);
pub(super) const GREY: RGBColor = RGBColor(150, 150, 150);
pub(super) const DATA: RGBColor = RGBColor(31, 119, 180);
pub(super) const DATA2: RGBColor = RGBColor(44, 160, 44);
pub(super) const MODEL: RGBColor = RGBColor(214, 39, 40);
pub(super) const MODEL2: RGBColor = RGBColor(148, 103, 189);

// ---------------------------------------------------------------- colour scale and text

/// A round step (1, 2 or 5 × 10ᵏ) giving about `n` intervals over `span`.
pub(super) fn nice_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag)
}

/// `value ± se unit`, the standard error to two significant digits and the value to the
/// same decimals (a fixed parameter: the kind's usual decimals).
pub(super) fn format_param(kind: ParamKind, unit: &str, v: f64, se: Option<f64>) -> String {
    let usual = match kind {
        ParamKind::Amplitude => 4,
        ParamKind::Breakpoint => 2,
        ParamKind::BreakpointRatio => 3,
        ParamKind::Strain => 5,
    };
    let unit = if unit == "1" || unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    match se {
        Some(se) => {
            let d = if se.is_finite() && se > 0.0 {
                (1.0 - se.log10().floor()).clamp(0.0, 8.0) as usize
            } else {
                usual
            };
            format!("{v:.d$} ± {se:.d$}{unit}")
        }
        None => format!("{v:.usual$}{unit} (fixed)"),
    }
}

/// One line per fitted effect (wrapped): its parameters ± standard errors.
pub(super) fn effects_title(fit: &Fit) -> Vec<String> {
    let mut lines = Vec::new();
    for fe in &fit.effects {
        let inst = &fe.instance;
        let name = match inst.frame() {
            Frame::Cad => inst.effect().name().to_string(),
            Frame::TurnedZ90 => format!("{} (turned 90° about Z)", inst.effect().name()),
        };
        let parts: Vec<String> = inst
            .effect()
            .params()
            .iter()
            .enumerate()
            .map(|(m, spec)| {
                let null = fe.null_reason.get(m).and_then(|r| r.as_ref()).is_some();
                match inst.params().get(m) {
                    Some(_) if null => format!("{} = null (not seen)", spec.name),
                    Some(v) => format!(
                        "{} = {}",
                        spec.name,
                        format_param(
                            spec.kind,
                            spec.unit,
                            *v,
                            fe.std_error.get(m).copied().flatten()
                        )
                    ),
                    None => format!("{} = ?", spec.name),
                }
            })
            .collect();
        let mut line = format!("{name}: ");
        let mut first = true;
        for p in parts {
            if !first && line.chars().count() + p.chars().count() > 110 {
                lines.push(format!("{line},"));
                line = format!("    {p}");
            } else {
                if !first {
                    line.push_str(", ");
                }
                line.push_str(&p);
            }
            first = false;
        }
        lines.push(line);
    }
    if lines.is_empty() {
        lines.push("no effects fitted".into());
    }
    lines
}

pub(super) fn text_style(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&TEXT)
}

pub(super) fn draw_title(root: &Area, head: &str, lines: &[String]) -> DrawResult<()> {
    root.draw_text(head, &(FONT, 19).into_font().color(&TEXT), (14, 10))?;
    for (i, l) in lines.iter().enumerate() {
        root.draw_text(l, &text_style(15), (14, 36 + 20 * i as i32))?;
    }
    Ok(())
}

pub(super) fn title_height(lines: usize) -> u32 {
    44 + 20 * lines as u32
}

/// Pixel geometry of the deviation map: two columns (before, after), two rows (top, side).
#[derive(Clone, Debug)]
pub(super) struct MapLayout {
    pub(super) size: (u32, u32),
    /// Plot width (px) and heights of the top and side rows.
    pub(super) wp: u32,
    pub(super) hp: [u32; 2],
    /// Pixels per mm across (X) and, per row, down.
    pub(super) scale_h: f64,
    pub(super) scale_v: [f64; 2],
    /// Vertical stretch of each row against equal aspect (1 = equal).
    pub(super) stretch: [f64; 2],
    /// Pad (mm) around the part in each panel.
    pub(super) pad: f64,
    pub(super) col_x: [i32; 2],
    pub(super) row_y: [i32; 2],
    pub(super) bar_x: i32,
}

pub(super) const MAP_LAB_L: u32 = 62;
pub(super) const MAP_LAB_B: u32 = 44;
pub(super) const MAP_PAD_R: u32 = 22;
pub(super) const MAP_CAPTION: u32 = 26;
pub(super) const MAP_ROW_GAP: u32 = 10;
pub(super) const MAP_BAR_W: u32 = 150;
pub(super) const MAP_MIN_H: f64 = 56.0;

impl MapLayout {
    pub(super) fn new(bbox: &Cuboid, title_lines: usize) -> MapLayout {
        let e = bbox.extent().map(|x| x.max(1e-3));
        let pad = 0.015 * e[0].max(e[1]).max(e[2]);
        let (ex, ey, ez) = (e[0] + 2.0 * pad, e[1] + 2.0 * pad, e[2] + 2.0 * pad);
        let s = (520.0 / ex).min(330.0 / ey).min(330.0 / ez);
        let wp = (ex * s).round().max(40.0) as u32;
        let row = |ev: f64| {
            let h = (ev * s).max(MAP_MIN_H);
            (h.round() as u32, h / ev, h / (ev * s))
        };
        let (h_top, sv_top, st_top) = row(ey);
        let (h_side, sv_side, st_side) = row(ez);
        let panel_w = MAP_LAB_L + wp + MAP_PAD_R;
        let width = (12 + 2 * panel_w + MAP_BAR_W + 12).max(1000);
        let t = title_height(title_lines);
        let row0 = t as i32;
        let row1 = row0 + (MAP_CAPTION + h_top + MAP_LAB_B + MAP_ROW_GAP) as i32;
        let height = row1 as u32 + MAP_CAPTION + h_side + MAP_LAB_B + 12;
        MapLayout {
            size: (width, height),
            wp,
            hp: [h_top, h_side],
            scale_h: wp as f64 / ex,
            scale_v: [sv_top, sv_side],
            stretch: [st_top, st_side],
            pad,
            col_x: [12, 12 + panel_w as i32],
            row_y: [row0, row1],
            bar_x: 12 + 2 * panel_w as i32,
        }
    }
}

/// Where a map panel's plotting area lies, in pixels, and what it spans, in mm.
#[derive(Clone, Debug)]
#[cfg_attr(not(test), allow(dead_code))] // read by the tests' pixel checks
pub(super) struct PanelGeom {
    pub(super) px: std::ops::Range<i32>,
    pub(super) py: std::ops::Range<i32>,
    pub(super) h: std::ops::Range<f64>,
    pub(super) v: std::ops::Range<f64>,
}

impl PanelGeom {
    /// The pixel of `(h, v)` mm.
    #[cfg(test)]
    pub(super) fn pixel(&self, h: f64, v: f64) -> (i32, i32) {
        let fx = (h - self.h.start) / (self.h.end - self.h.start);
        let fy = (v - self.v.start) / (self.v.end - self.v.start);
        (
            self.px.start + (fx * (self.px.end - self.px.start) as f64).round() as i32,
            self.py.end - (fy * (self.py.end - self.py.start) as f64).round() as i32,
        )
    }
}

/// The map's lines under its heading: what before and after mean, then the effects.
pub(super) fn map_title(effects: &[String]) -> Vec<String> {
    let mut lines = vec![
        "before: deviation of the scan from the nominal surface at the fitted pose; after: residual against the fitted warpage"
            .to_string(),
    ];
    lines.extend(effects.iter().cloned());
    lines
}

/// Draws the 2×2 map; returns the panels' geometry in the order top-before, top-after,
/// side-before, side-after.
pub(super) fn draw_deviation(
    root: &Area,
    map: &DeviationMap,
    layout: &MapLayout,
    title: &[String],
) -> DrawResult<Vec<PanelGeom>> {
    draw_title(
        root,
        "Deviation from the nominal surface before and after the fit (mm, CAD frame)",
        title,
    )?;
    let mut geoms = Vec::new();
    for (r, view) in [map.top, map.side].into_iter().enumerate() {
        for (c, after) in [false, true].into_iter().enumerate() {
            let g = draw_map_panel(root, map, layout, view, r, c, after)?;
            geoms.push(g);
        }
    }
    draw_colour_bar(root, map.clip, layout)?;
    Ok(geoms)
}

pub(super) fn draw_map_panel(
    root: &Area,
    map: &DeviationMap,
    layout: &MapLayout,
    view: View,
    row: usize,
    col: usize,
    after: bool,
) -> DrawResult<PanelGeom> {
    let bbox = &map.bbox;
    let va = view.v_axis;
    let what = if after {
        "after the fit"
    } else {
        "before the fit"
    };
    let which = if row == 0 { "top view" } else { "side view" };
    let stretch = layout.stretch[row];
    let stretched = if stretch > 1.01 {
        format!(", {} ×{stretch:.1}", axis_name(va))
    } else {
        String::new()
    };
    let x0 = layout.col_x[col];
    let y0 = layout.row_y[row];
    root.draw_text(
        &format!("{which} ({} face{stretched}), {what}", view.face.label()),
        &text_style(14),
        (x0 + MAP_LAB_L as i32 - 30, y0 + 5),
    )?;
    let area = root.clone().shrink(
        (x0, y0 + MAP_CAPTION as i32),
        (
            MAP_LAB_L + layout.wp + MAP_PAD_R,
            layout.hp[row] + MAP_LAB_B,
        ),
    );
    let h = (bbox.min[0] - layout.pad)..(bbox.max[0] + layout.pad);
    let v = (bbox.min[va] - layout.pad)..(bbox.max[va] + layout.pad);
    let mut chart = ChartBuilder::on(&area)
        .margin_right(MAP_PAD_R)
        .x_label_area_size(MAP_LAB_B)
        .y_label_area_size(MAP_LAB_L)
        .build_cartesian_2d(h.clone(), v.clone())?;
    let y_ticks = ((layout.hp[row] as f64 / 28.0).floor() as usize).clamp(2, 10);
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(10)
        .y_labels(y_ticks)
        .x_label_formatter(&|x| tick_label(*x))
        .y_label_formatter(&|x| tick_label(*x))
        .x_desc("X (mm)")
        .y_desc(format!("{} (mm)", axis_name(va)))
        .label_style(text_style(12))
        .axis_desc_style(text_style(13))
        .draw()?;
    let grid = Grid::new(
        &map.samples,
        view,
        bbox,
        (
            (bbox.max[0] - bbox.min[0]) * layout.scale_h,
            (bbox.max[va] - bbox.min[va]) * layout.scale_v[row],
        ),
    );
    let ch = (bbox.max[0] - bbox.min[0]) / grid.nh as f64;
    let cv = (bbox.max[va] - bbox.min[va]) / grid.nv as f64;
    let mut any = false;
    chart.draw_series(grid.cells.iter().enumerate().filter_map(|(k, cell)| {
        let (dev, res) = (*cell)?;
        any = true;
        let (ih, iv) = (k % grid.nh, k / grid.nh);
        let a = (bbox.min[0] + ih as f64 * ch, bbox.min[va] + iv as f64 * cv);
        let b = (a.0 + ch, a.1 + cv);
        let value = if after { res } else { dev };
        Some(Rectangle::new([a, b], diverging(value, map.clip).filled()))
    }))?;
    // the nominal outline of the part in this view
    chart.draw_series(std::iter::once(Rectangle::new(
        [(bbox.min[0], bbox.min[va]), (bbox.max[0], bbox.max[va])],
        GREY.stroke_width(1),
    )))?;
    if !any {
        let c = ((h.start + h.end) * 0.5, (v.start + v.end) * 0.5);
        chart.draw_series(std::iter::once(Text::new(
            format!("no points on the {} face", view.face.label()),
            c,
            text_style(14).pos(Pos::new(HPos::Center, VPos::Center)),
        )))?;
    }
    let (px, py) = chart.plotting_area().get_pixel_range();
    Ok(PanelGeom { px, py, h, v })
}

pub(super) fn draw_colour_bar(root: &Area, clip: f64, layout: &MapLayout) -> DrawResult<()> {
    let x = layout.bar_x + 26;
    let w = 26;
    let top = layout.row_y[0] + MAP_CAPTION as i32;
    let bottom = (layout.row_y[1] + (MAP_CAPTION + layout.hp[1]) as i32).max(top + 120);
    let span = (bottom - top).max(1) as f64;
    root.draw_text(
        "deviation (mm)",
        &text_style(14),
        (layout.bar_x + 8, top - 22),
    )?;
    for y in top..=bottom {
        let value = clip * (1.0 - 2.0 * (y - top) as f64 / span);
        root.draw(&Rectangle::new(
            [(x, y), (x + w, y + 1)],
            diverging(value, clip).filled(),
        ))?;
    }
    root.draw(&Rectangle::new(
        [(x, top), (x + w, bottom)],
        TEXT.stroke_width(1),
    ))?;
    let step = nice_step(2.0 * clip, 6.0);
    let k_max = (clip / step + 1e-9).floor() as i64;
    for k in -k_max..=k_max {
        let value = k as f64 * step;
        let y = top + ((clip - value) / (2.0 * clip) * span).round() as i32;
        root.draw(&PathElement::new(
            vec![(x + w, y), (x + w + 5, y)],
            TEXT.stroke_width(1),
        ))?;
        root.draw_text(
            &tick_label(value),
            &text_style(12).pos(Pos::new(HPos::Left, VPos::Center)),
            (x + w + 8, y),
        )?;
    }
    root.draw_text(
        &format!("clipped at ±{}", tick_label(clip)),
        &text_style(12),
        (layout.bar_x + 8, bottom + 8),
    )?;
    root.draw_text(
        "(99th pct. of |before|)",
        &text_style(12),
        (layout.bar_x + 8, bottom + 24),
    )?;
    Ok(())
}

pub(super) const PROFILE_W: u32 = 1100;
pub(super) const PROFILE_PANEL_H: u32 = 420;

impl Profiles {
    pub(super) fn size(&self, title_lines: usize) -> (u32, u32) {
        (
            PROFILE_W,
            title_height(title_lines) + self.panels() as u32 * PROFILE_PANEL_H + 8,
        )
    }
}

/// Where a profile panel's plotting area lies (pixels) and what it spans (mm).
pub(super) type ProfileGeom = PanelGeom;

pub(super) fn draw_profiles(
    root: &Area,
    profiles: &Profiles,
    title: &[String],
) -> DrawResult<Vec<ProfileGeom>> {
    draw_title(
        root,
        "Deviation profile along X (mm, CAD frame) and the fitted effects",
        title,
    )?;
    let body = root.clone().shrink(
        (0, title_height(title.len())),
        (PROFILE_W, profiles.panels() as u32 * PROFILE_PANEL_H),
    );
    let panels = body.split_evenly((profiles.panels(), 1));
    let mut geoms = Vec::new();
    let main: Vec<&FaceProfile> = profiles.main.iter().collect();
    let sides: Vec<&FaceProfile> = profiles.sides.iter().collect();
    for (area, group) in panels.iter().zip([main, sides]) {
        geoms.push(draw_profile_panel(area, profiles.x, &group)?);
    }
    Ok(geoms)
}

pub(super) fn draw_profile_panel(
    area: &Area,
    x: (f64, f64),
    group: &[&FaceProfile],
) -> DrawResult<ProfileGeom> {
    let (mut lo, mut hi) = group
        .iter()
        .map(|p| p.value_range())
        .fold((0.0f64, 0.0f64), |(a, b), (c, d)| (a.min(c), b.max(d)));
    if hi - lo <= 1e-6 || (hi - lo).is_nan() {
        lo -= 0.01;
        hi += 0.01;
    }
    let pad_v = 0.1 * (hi - lo);
    let pad_x = 0.02 * (x.1 - x.0).max(1e-3);
    let h = (x.0 - pad_x)..(x.1 + pad_x);
    // headroom for the legend above the data: its share of the plot's height
    let plot_px = (area.dim_in_pixel().1 as f64 - 110.0).max(100.0);
    let legend_px = (38 * group.len() + 16) as f64;
    let f = (legend_px / plot_px).min(0.45);
    let span = hi - lo + 2.0 * pad_v;
    let v = (lo - pad_v)..(hi + pad_v + span * f / (1.0 - f));
    let caption = if group.is_empty() {
        "no face with enough points for a profile".to_string()
    } else {
        group
            .iter()
            .map(|p| face_caption(p))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let mut chart = styled_chart(
        area,
        12,
        &caption,
        (h.clone(), v.clone()),
        ("X (mm)", "deviation along the face normal (mm)"),
    )?;
    chart.draw_series(LineSeries::new(
        [(h.start, 0.0), (h.end, 0.0)],
        GREY.stroke_width(1),
    ))?;
    for (i, p) in group.iter().enumerate() {
        let (data, model) = if i == 0 {
            (DATA, MODEL)
        } else {
            (DATA2, MODEL2)
        };
        let light = data.mix(0.45);
        chart.draw_series(
            p.bins
                .iter()
                .map(|b| PathElement::new(vec![(b.x, b.q25), (b.x, b.q75)], light.stroke_width(2))),
        )?;
        chart
            .draw_series(
                p.bins
                    .iter()
                    .map(|b| Circle::new((b.x, b.median), 3, data.filled())),
            )?
            .label(format!(
                "scan: median per bin, {} face (N = {}; bars: quartiles)",
                p.face.label(),
                p.n
            ))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, data.filled()));
        chart
            .draw_series(LineSeries::new(
                p.curve.iter().copied(),
                model.stroke_width(2),
            ))?
            .label(format!(
                "fit: Σ u·n on the {} face at {} = {} mm",
                p.face.label(),
                axis_name(p.across).to_lowercase(),
                tick_label(p.mid)
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], model.stroke_width(2))
            });
    }
    if !group.is_empty() {
        chart
            .configure_series_labels()
            .label_font(text_style(13))
            .background_style(WHITE.mix(0.85))
            .border_style(GREY)
            .position(SeriesLabelPosition::UpperMiddle)
            .draw()?;
    }
    let (px, py) = chart.plotting_area().get_pixel_range();
    Ok(PanelGeom { px, py, h, v })
}

pub(super) fn face_caption(p: &FaceProfile) -> String {
    let a = axis_name(p.across).to_lowercase();
    let band = match p.half_band {
        Some(hb) => format!(
            "points with |{a} − {}| ≤ {} mm",
            tick_label(p.mid),
            tick_label(hb)
        ),
        None => "all its points".into(),
    };
    format!("{} face, {band}", p.face.label())
}

// ---------------------------------------------------------------- residual histogram

pub(super) const HIST_SIZE: (u32, u32) = (1000, 620);

pub(super) fn draw_histogram(root: &Area, hist: &Histogram, fit: &Fit) -> DrawResult<PanelGeom> {
    let lines = [
        format!(
            "RMS of the inliers: {:.4} mm against the fitted warpage, {:.4} mm against the nominal after a rigid fit",
            fit.rms, fit.rms_rigid
        ),
        format!(
            "{} of {} points inliers; solver stopped: {:?}",
            fit.n_inliers, fit.n_points, fit.termination
        ),
    ];
    draw_title(root, "Residuals against the fitted warpage (mm)", &lines)?;
    let area = root.clone().shrink(
        (0, title_height(lines.len())),
        (HIST_SIZE.0, HIST_SIZE.1 - title_height(lines.len())),
    );
    let peak = hist.counts.iter().copied().max().unwrap_or(0) as f64;
    let top = peak.max(hist.gaussian(0.0)).max(1.0) * 1.15;
    let h = hist.lo..hist.hi();
    let v = 0.0..top;
    let caption = if hist.outside > 0 {
        format!(
            "{} of {} residual samples outside ±{} mm, not shown",
            hist.outside,
            hist.n,
            tick_label(hist.hi())
        )
    } else {
        format!("{} residual samples", hist.n)
    };
    let mut chart = styled_chart(
        &area,
        14,
        &caption,
        (h.clone(), v.clone()),
        ("residual (mm)", "samples per bin"),
    )?;
    let bar = DATA.mix(0.75);
    chart
        .draw_series(
            hist.counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(i, c)| {
                    let x0 = hist.lo + i as f64 * hist.width;
                    Rectangle::new([(x0, 0.0), (x0 + hist.width, *c as f64)], bar.filled())
                }),
        )?
        .label(format!(
            "residuals: N = {}, RMS = {:.4} mm",
            hist.n, hist.rms
        ))
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], bar.filled()));
    chart
        .draw_series(LineSeries::new(
            (0..=400).map(|k| {
                let r = hist.lo + (hist.hi() - hist.lo) * k as f64 / 400.0;
                (r, hist.gaussian(r))
            }),
            MODEL.stroke_width(2),
        ))?
        .label(format!(
            "Gaussian with the fit's robust residual scale σ = {:.4} mm",
            hist.sigma
        ))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], MODEL.stroke_width(2)));
    chart
        .configure_series_labels()
        .label_font(text_style(13))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    let (px, py) = chart.plotting_area().get_pixel_range();
    Ok(PanelGeom { px, py, h, v })
}

/// A chart on `area` in the fit plots' style: the caption, room for the tick labels, a light
/// grid and the axes' descriptions; `margin` pixels around it, twice that on the right.
fn styled_chart<'a, 'b>(
    area: &'a Area<'b>,
    margin: u32,
    caption: &str,
    (h, v): (std::ops::Range<f64>, std::ops::Range<f64>),
    (x_desc, y_desc): (&str, &str),
) -> DrawResult<
    ChartContext<
        'a,
        BitMapBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
> {
    let mut chart = ChartBuilder::on(area)
        .margin(margin)
        .margin_right(2 * margin)
        .caption(caption, text_style(14))
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(h, v)?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(246, 246, 246))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_label_formatter(&|x| tick_label(*x))
        .y_label_formatter(&|x| tick_label(*x))
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(text_style(12))
        .axis_desc_style(text_style(13))
        .draw()?;
    Ok(chart)
}
