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

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::tick_label;
use super::{write_png_atomic, PlotError, FONT};
use crate::effects::{Frame, ParamKind};
use crate::error::IoError;
use crate::ffd::DisplacementField;
use crate::fitting::{Fit, ResidualSample};
use crate::geometry::{axis_name, Cuboid, Point3, Vector3};
use crate::mesh::TriMesh;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult<T> = Result<T, Box<dyn std::error::Error + 'static>>;

/// A face counts as seen with at least this many samples.
const MIN_FACE_SAMPLES: usize = 30;
/// `n·face_normal` above which a sample lies on that face.
const NORMAL_COS: f64 = 0.9;
/// Samples within this depth (mm) of the one nearest the viewer make a map cell.
const DEPTH_TOL: f64 = 0.25;
/// Profile samples lie within this distance (mm) of the face's outer plane.
const PLANE_TOL: f64 = 0.25;
const CELL_PX: f64 = 3.0;
const PROFILE_BINS: usize = 60;
const HIST_BINS: usize = 81;

const TEXT: RGBColor = RGBColor(30, 30, 30);
const GREY: RGBColor = RGBColor(150, 150, 150);
const DATA: RGBColor = RGBColor(31, 119, 180);
const DATA2: RGBColor = RGBColor(44, 160, 44);
const MODEL: RGBColor = RGBColor(214, 39, 40);
const MODEL2: RGBColor = RGBColor(148, 103, 189);

/// Writes `{stem}.deviation.png`, `{stem}.profile.png` and `{stem}.histogram.png` into `dir`
/// (created if missing), each atomically, and returns their paths in that order.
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
    Ok(vec![deviation, profile, histogram])
}

fn finite_samples(fit: &Fit) -> Vec<&ResidualSample> {
    fit.samples
        .iter()
        .filter(|s| {
            s.foot.coords.iter().all(|c| c.is_finite())
                && s.face_normal.iter().all(|c| c.is_finite())
                && s.deviation.is_finite()
                && s.residual.is_finite()
        })
        .collect()
}

/// A face of the part's bounding box: the axis of its normal and the normal's sign.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Face {
    axis: usize,
    positive: bool,
}

impl Face {
    const fn new(axis: usize, positive: bool) -> Face {
        Face { axis, positive }
    }
    fn normal(self) -> Vector3 {
        let mut n = Vector3::zeros();
        n[self.axis] = if self.positive { 1.0 } else { -1.0 };
        n
    }
    fn label(self) -> String {
        format!(
            "{}{}",
            if self.positive { "+" } else { "−" },
            axis_name(self.axis)
        )
    }
    fn holds(self, s: &ResidualSample) -> bool {
        s.face_normal.dot(&self.normal()) > NORMAL_COS
    }
    /// The coordinate of the face's outer plane.
    fn plane(self, bbox: &Cuboid) -> f64 {
        if self.positive {
            bbox.max[self.axis]
        } else {
            bbox.min[self.axis]
        }
    }
    /// Depth towards a viewer outside this face: larger is nearer.
    fn nearness(self, p: &Point3) -> f64 {
        if self.positive {
            p[self.axis]
        } else {
            -p[self.axis]
        }
    }
}

fn count_on(samples: &[&ResidualSample], face: Face) -> usize {
    samples.iter().filter(|s| face.holds(s)).count()
}

// ---------------------------------------------------------------- colour scale and text

/// ColorBrewer RdBu, from −1 (dark blue) through white-ish 0 to +1 (dark red).
const RDBU: [(u8, u8, u8); 11] = [
    (5, 48, 97),
    (33, 102, 172),
    (67, 147, 195),
    (146, 197, 222),
    (209, 229, 240),
    (247, 247, 247),
    (253, 219, 199),
    (244, 165, 130),
    (214, 96, 77),
    (178, 24, 43),
    (103, 0, 31),
];

/// The colour of `value` on the diverging scale clipped at ±`clip`.
fn diverging(value: f64, clip: f64) -> RGBColor {
    let t = if clip > 0.0 && value.is_finite() {
        (value / clip).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let x = (t + 1.0) * 0.5 * (RDBU.len() - 1) as f64;
    let i = (x.floor() as usize).min(RDBU.len() - 2);
    let f = x - i as f64;
    let (a, b) = (RDBU[i], RDBU[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + f * (q as f64 - p as f64)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// A round step (1, 2 or 5 × 10ᵏ) giving about `n` intervals over `span`.
fn nice_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag)
}

/// Linear-interpolated quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let x = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let i = (x.floor() as usize).min(n - 2);
            let f = x - i as f64;
            sorted[i] + f * (sorted[i + 1] - sorted[i])
        }
    }
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// `value ± se unit`, the standard error to two significant digits and the value to the
/// same decimals (a fixed parameter: the kind's usual decimals).
fn format_param(kind: ParamKind, unit: &str, v: f64, se: Option<f64>) -> String {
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
fn effects_title(fit: &Fit) -> Vec<String> {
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

fn text_style(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&TEXT)
}

fn draw_title(root: &Area, head: &str, lines: &[String]) -> DrawResult<()> {
    root.draw_text(head, &(FONT, 19).into_font().color(&TEXT), (14, 10))?;
    for (i, l) in lines.iter().enumerate() {
        root.draw_text(l, &text_style(15), (14, 36 + 20 * i as i32))?;
    }
    Ok(())
}

fn title_height(lines: usize) -> u32 {
    44 + 20 * lines as u32
}

// ---------------------------------------------------------------- deviation map

/// A view of the part: its face, and the vertical axis of the picture (X is across).
#[derive(Clone, Copy, Debug)]
struct View {
    face: Face,
    v_axis: usize,
}

/// Mean before/after values per cell of a view, over the bounding box's extent.
#[derive(Clone, Debug)]
struct Grid {
    nh: usize,
    nv: usize,
    /// `(mean deviation, mean residual)` per cell, `ih + nh·iv`.
    cells: Vec<Option<(f64, f64)>>,
}

/// Cells (of at least [`CELL_PX`] px) hold about this many samples on average.
const SAMPLES_PER_CELL: f64 = 8.0;

impl Grid {
    /// The grid of `view` over the part's extent, `px` = that extent in pixels (across,
    /// down). A cell takes the samples within [`DEPTH_TOL`] of the nearest one to the
    /// viewer in its 5×5 neighbourhood (so a far wall does not show through gaps of the
    /// near one); an empty cell with at least 5 of its 8 neighbours filled takes their
    /// mean (sampling gaps, not the part's holes).
    fn new(samples: &[&ResidualSample], view: View, bbox: &Cuboid, px: (f64, f64)) -> Grid {
        let on: Vec<&&ResidualSample> = samples.iter().filter(|s| view.face.holds(s)).collect();
        let cell_px = (SAMPLES_PER_CELL * px.0 * px.1 / on.len().max(1) as f64)
            .sqrt()
            .clamp(CELL_PX, 4.0 * CELL_PX);
        let nh = ((px.0 / cell_px).round() as usize).max(1);
        let nv = ((px.1 / cell_px).round() as usize).max(1);
        let va = view.v_axis;
        let index = |x: f64, lo: f64, hi: f64, n: usize| -> usize {
            let t = if hi > lo { (x - lo) / (hi - lo) } else { 0.5 };
            ((t * n as f64).floor().max(0.0) as usize).min(n - 1)
        };
        let cell = |p: &Point3| -> (usize, usize) {
            (
                index(p[0], bbox.min[0], bbox.max[0], nh),
                index(p[va], bbox.min[va], bbox.max[va], nv),
            )
        };
        let mut nearest = vec![f64::NEG_INFINITY; nh * nv];
        for s in &on {
            let (i, j) = cell(&s.foot);
            let k = i + nh * j;
            nearest[k] = nearest[k].max(view.face.nearness(&s.foot));
        }
        let mut reference = nearest.clone();
        for j in 0..nv {
            for i in 0..nh {
                let mut m = f64::NEG_INFINITY;
                for jj in j.saturating_sub(2)..(j + 3).min(nv) {
                    for ii in i.saturating_sub(2)..(i + 3).min(nh) {
                        m = m.max(nearest[ii + nh * jj]);
                    }
                }
                reference[i + nh * j] = m;
            }
        }
        let mut acc = vec![(0.0, 0.0, 0usize); nh * nv];
        for s in &on {
            let (i, j) = cell(&s.foot);
            let k = i + nh * j;
            if view.face.nearness(&s.foot) >= reference[k] - DEPTH_TOL {
                acc[k].0 += s.deviation;
                acc[k].1 += s.residual;
                acc[k].2 += 1;
            }
        }
        let mean: Vec<Option<(f64, f64)>> = acc
            .into_iter()
            .map(|(d, r, n)| (n > 0).then(|| (d / n as f64, r / n as f64)))
            .collect();
        let mut cells = mean.clone();
        for j in 0..nv {
            for i in 0..nh {
                if mean[i + nh * j].is_some() {
                    continue;
                }
                let mut sum = (0.0, 0.0, 0usize);
                for jj in j.saturating_sub(1)..(j + 2).min(nv) {
                    for ii in i.saturating_sub(1)..(i + 2).min(nh) {
                        if let Some((d, r)) = mean[ii + nh * jj] {
                            sum = (sum.0 + d, sum.1 + r, sum.2 + 1);
                        }
                    }
                }
                if sum.2 >= 5 {
                    cells[i + nh * j] = Some((sum.0 / sum.2 as f64, sum.1 / sum.2 as f64));
                }
            }
        }
        Grid { nh, nv, cells }
    }
}

/// What the deviation map shows: the two views and the colour scale's clip.
#[derive(Clone, Debug)]
struct DeviationMap<'a> {
    samples: Vec<&'a ResidualSample>,
    /// The nominal part's bounding box (CAD frame).
    bbox: Cuboid,
    top: View,
    side: View,
    /// The colour scale spans ±`clip` (mm).
    clip: f64,
}

impl<'a> DeviationMap<'a> {
    fn new(samples: &[&'a ResidualSample], bbox: &Cuboid) -> Self {
        let top_face = if count_on(samples, Face::new(2, true)) >= MIN_FACE_SAMPLES {
            Face::new(2, true)
        } else {
            Face::new(2, false)
        };
        let side_face =
            if count_on(samples, Face::new(1, false)) >= count_on(samples, Face::new(1, true)) {
                Face::new(1, false)
            } else {
                Face::new(1, true)
            };
        let top = View {
            face: top_face,
            v_axis: 1,
        };
        let side = View {
            face: side_face,
            v_axis: 2,
        };
        let mut before: Vec<f64> = samples
            .iter()
            .filter(|s| top.face.holds(s) || side.face.holds(s))
            .map(|s| s.deviation.abs())
            .collect();
        if before.is_empty() {
            before = samples.iter().map(|s| s.deviation.abs()).collect();
        }
        let p99 = quantile(&sorted(before), 0.99);
        let clip = if p99.is_finite() && p99 > 1e-4 {
            p99
        } else {
            1e-2
        };
        DeviationMap {
            samples: samples.to_vec(),
            bbox: *bbox,
            top,
            side,
            clip,
        }
    }
}

/// Pixel geometry of the deviation map: two columns (before, after), two rows (top, side).
#[derive(Clone, Debug)]
struct MapLayout {
    size: (u32, u32),
    /// Plot width (px) and heights of the top and side rows.
    wp: u32,
    hp: [u32; 2],
    /// Pixels per mm across (X) and, per row, down.
    scale_h: f64,
    scale_v: [f64; 2],
    /// Vertical stretch of each row against equal aspect (1 = equal).
    stretch: [f64; 2],
    /// Pad (mm) around the part in each panel.
    pad: f64,
    col_x: [i32; 2],
    row_y: [i32; 2],
    bar_x: i32,
}

const MAP_LAB_L: u32 = 62;
const MAP_LAB_B: u32 = 44;
const MAP_PAD_R: u32 = 22;
const MAP_CAPTION: u32 = 26;
const MAP_ROW_GAP: u32 = 10;
const MAP_BAR_W: u32 = 150;
const MAP_MIN_H: f64 = 56.0;

impl MapLayout {
    fn new(bbox: &Cuboid, title_lines: usize) -> MapLayout {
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
struct PanelGeom {
    px: std::ops::Range<i32>,
    py: std::ops::Range<i32>,
    h: std::ops::Range<f64>,
    v: std::ops::Range<f64>,
}

impl PanelGeom {
    /// The pixel of `(h, v)` mm.
    #[cfg(test)]
    fn pixel(&self, h: f64, v: f64) -> (i32, i32) {
        let fx = (h - self.h.start) / (self.h.end - self.h.start);
        let fy = (v - self.v.start) / (self.v.end - self.v.start);
        (
            self.px.start + (fx * (self.px.end - self.px.start) as f64).round() as i32,
            self.py.end - (fy * (self.py.end - self.py.start) as f64).round() as i32,
        )
    }
}

/// The map's lines under its heading: what before and after mean, then the effects.
fn map_title(effects: &[String]) -> Vec<String> {
    let mut lines = vec![
        "before: deviation of the scan from the nominal surface at the fitted pose; after: residual against the fitted warpage"
            .to_string(),
    ];
    lines.extend(effects.iter().cloned());
    lines
}

/// Draws the 2×2 map; returns the panels' geometry in the order top-before, top-after,
/// side-before, side-after.
fn draw_deviation(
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

fn draw_map_panel(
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

fn draw_colour_bar(root: &Area, clip: f64, layout: &MapLayout) -> DrawResult<()> {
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

// ---------------------------------------------------------------- profile along X

/// The fitted model's displacement along `n` at `p`: `Σ_e u_e(p)·n` (mm).
fn model_along(fit: &Fit, p: &Point3, n: &Vector3) -> f64 {
    fit.effects
        .iter()
        .map(|fe| fe.instance.displacement(p).dot(n))
        .sum()
}

/// Deviations of one bin along X (mm).
#[derive(Clone, Debug)]
struct Bin {
    x: f64,
    q25: f64,
    median: f64,
    q75: f64,
}

/// The binned deviation of one face along X and the fitted model on its middle line.
#[derive(Clone, Debug)]
struct FaceProfile {
    face: Face,
    /// The axis across the face (Y for ±Z faces, Z for ±Y faces), the line of the model
    /// curve on it (the middle, or the points' median where the middle is empty) and the
    /// half-width of the band about the middle the samples come from (`None`: the whole
    /// face).
    across: usize,
    mid: f64,
    half_band: Option<f64>,
    n: usize,
    bins: Vec<Bin>,
    /// `(x, Σ u·n)` along the middle line (mm).
    curve: Vec<(f64, f64)>,
}

impl FaceProfile {
    /// `None` where fewer than [`MIN_FACE_SAMPLES`] samples lie on the face's outer plane.
    fn new(
        fit: &Fit,
        samples: &[&ResidualSample],
        bbox: &Cuboid,
        face: Face,
    ) -> Option<FaceProfile> {
        let across = if face.axis == 2 { 1 } else { 2 };
        let plane = face.plane(bbox);
        let on: Vec<&&ResidualSample> = samples
            .iter()
            .filter(|s| face.holds(s) && (s.foot[face.axis] - plane).abs() < PLANE_TOL)
            .collect();
        if on.len() < MIN_FACE_SAMPLES {
            return None;
        }
        let mid = 0.5 * (bbox.min[across] + bbox.max[across]);
        let half = 0.25 * (bbox.max[across] - bbox.min[across]);
        let band: Vec<&&ResidualSample> = on
            .iter()
            .copied()
            .filter(|s| (s.foot[across] - mid).abs() <= half)
            .collect();
        // a face with nothing in its middle (the frame's ring) is profiled whole, and its
        // model curve runs along the median of its points across
        let (used, half_band, mid) = if band.len() >= MIN_FACE_SAMPLES.max(on.len() / 5) {
            (band, Some(half), mid)
        } else {
            let across_sorted = sorted(on.iter().map(|s| s.foot[across]).collect());
            // an element, not an interpolation: it lies on the material
            let m = across_sorted
                .get(across_sorted.len() / 2)
                .copied()
                .unwrap_or(mid);
            (on, None, m)
        };
        let (x0, x1) = (bbox.min[0], bbox.max[0]);
        let width = (x1 - x0).max(1e-9) / PROFILE_BINS as f64;
        let mut per_bin: Vec<Vec<f64>> = vec![Vec::new(); PROFILE_BINS];
        for s in &used {
            let i = (((s.foot[0] - x0) / width).floor().max(0.0) as usize).min(PROFILE_BINS - 1);
            per_bin[i].push(s.deviation);
        }
        let bins = per_bin
            .into_iter()
            .enumerate()
            .filter(|(_, v)| v.len() >= 3)
            .map(|(i, v)| {
                let v = sorted(v);
                Bin {
                    x: x0 + (i as f64 + 0.5) * width,
                    q25: quantile(&v, 0.25),
                    median: quantile(&v, 0.5),
                    q75: quantile(&v, 0.75),
                }
            })
            .collect();
        let n = face.normal();
        let curve = (0..=400)
            .map(|k| {
                let x = x0 + (x1 - x0) * k as f64 / 400.0;
                let mut p = Point3::origin();
                p[0] = x;
                p[across] = mid;
                p[face.axis] = plane;
                (x, model_along(fit, &p, &n))
            })
            .collect();
        Some(FaceProfile {
            face,
            across,
            mid,
            half_band,
            n: used.len(),
            bins,
            curve,
        })
    }

    /// The largest |value| of the model curve or of a bin's median (mm).
    fn amplitude(&self) -> f64 {
        let c = self.curve.iter().map(|(_, v)| v.abs()).fold(0.0, f64::max);
        let b = self.bins.iter().map(|b| b.median.abs()).fold(0.0, f64::max);
        c.max(b)
    }

    fn value_range(&self) -> (f64, f64) {
        let lo = self
            .bins
            .iter()
            .map(|b| b.q25)
            .chain(self.curve.iter().map(|c| c.1))
            .fold(f64::INFINITY, f64::min);
        let hi = self
            .bins
            .iter()
            .map(|b| b.q75)
            .chain(self.curve.iter().map(|c| c.1))
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }
}

/// The profiles to draw: the main face (with the −Z face beside +Z where both were seen),
/// and the ±Y side faces where they matter.
#[derive(Clone, Debug)]
struct Profiles {
    x: (f64, f64),
    main: Vec<FaceProfile>,
    sides: Vec<FaceProfile>,
}

const PROFILE_W: u32 = 1100;
const PROFILE_PANEL_H: u32 = 420;

impl Profiles {
    fn new(fit: &Fit, samples: &[&ResidualSample], bbox: &Cuboid) -> Profiles {
        let main = FaceProfile::new(fit, samples, bbox, Face::new(2, true)).or_else(|| {
            [Face::new(2, false), Face::new(1, false), Face::new(1, true)]
                .into_iter()
                .filter_map(|f| FaceProfile::new(fit, samples, bbox, f))
                .max_by_key(|p| p.n)
        });
        let mut main: Vec<FaceProfile> = main.into_iter().collect();
        if main.first().map(|m| m.face) == Some(Face::new(2, true)) {
            main.extend(FaceProfile::new(fit, samples, bbox, Face::new(2, false)));
        }
        let main_amp = main.iter().map(|m| m.amplitude()).fold(0.0, f64::max);
        let sides = match main.first() {
            Some(m) if m.face.axis == 2 => {
                let sides: Vec<FaceProfile> = [Face::new(1, false), Face::new(1, true)]
                    .into_iter()
                    .filter_map(|f| FaceProfile::new(fit, samples, bbox, f))
                    .collect();
                let side_amp = sides.iter().map(|s| s.amplitude()).fold(0.0, f64::max);
                if side_amp >= 0.5 * main_amp && side_amp > 0.0 {
                    sides
                } else {
                    Vec::new()
                }
            }
            _ => Vec::new(),
        };
        Profiles {
            x: (bbox.min[0], bbox.max[0]),
            main,
            sides,
        }
    }

    fn panels(&self) -> usize {
        if self.sides.is_empty() {
            1
        } else {
            2
        }
    }

    fn size(&self, title_lines: usize) -> (u32, u32) {
        (
            PROFILE_W,
            title_height(title_lines) + self.panels() as u32 * PROFILE_PANEL_H + 8,
        )
    }
}

/// Where a profile panel's plotting area lies (pixels) and what it spans (mm).
type ProfileGeom = PanelGeom;

fn draw_profiles(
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

fn draw_profile_panel(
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
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .margin_right(24)
        .caption(caption, text_style(14))
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(h.clone(), v.clone())?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(246, 246, 246))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_label_formatter(&|x| tick_label(*x))
        .y_label_formatter(&|x| tick_label(*x))
        .x_desc("X (mm)")
        .y_desc("deviation along the face normal (mm)")
        .label_style(text_style(12))
        .axis_desc_style(text_style(13))
        .draw()?;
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

fn face_caption(p: &FaceProfile) -> String {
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

const HIST_SIZE: (u32, u32) = (1000, 620);

/// Counts of the residuals in equal bins over a range symmetric about 0 (mm).
#[derive(Clone, Debug)]
struct Histogram {
    lo: f64,
    width: f64,
    counts: Vec<usize>,
    n: usize,
    outside: usize,
    rms: f64,
    sigma: f64,
}

impl Histogram {
    fn new(fit: &Fit, samples: &[&ResidualSample]) -> Histogram {
        let r: Vec<f64> = samples.iter().map(|s| s.residual).collect();
        let n = r.len();
        let rms = if n > 0 {
            (r.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt()
        } else {
            f64::NAN
        };
        let q = quantile(&sorted(r.iter().map(|x| x.abs()).collect()), 0.995);
        let sigma = fit.sigma;
        let half = if sigma.is_finite() && sigma > 0.0 {
            let q = if q.is_finite() { q } else { 0.0 };
            (4.5 * sigma).max(q.min(10.0 * sigma))
        } else if q.is_finite() && q > 0.0 {
            q
        } else {
            1e-2
        };
        let width = 2.0 * half / HIST_BINS as f64;
        let lo = -half;
        let mut counts = vec![0usize; HIST_BINS];
        let mut outside = 0;
        for x in &r {
            let i = ((x - lo) / width).floor();
            if i >= 0.0 && (i as usize) < HIST_BINS {
                counts[i as usize] += 1;
            } else {
                outside += 1;
            }
        }
        Histogram {
            lo,
            width,
            counts,
            n,
            outside,
            rms,
            sigma,
        }
    }

    fn hi(&self) -> f64 {
        self.lo + self.width * self.counts.len() as f64
    }

    /// The expected count per bin at `r` of `N` samples from `N(0, σ̂²)`.
    fn gaussian(&self, r: f64) -> f64 {
        if self.sigma <= 0.0 || self.sigma.is_nan() {
            return 0.0;
        }
        let z = r / self.sigma;
        self.n as f64 * self.width * (-0.5 * z * z).exp()
            / (self.sigma * (2.0 * std::f64::consts::PI).sqrt())
    }
}

fn draw_histogram(root: &Area, hist: &Histogram, fit: &Fit) -> DrawResult<PanelGeom> {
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
    let mut chart = ChartBuilder::on(&area)
        .margin(14)
        .margin_right(28)
        .caption(caption, text_style(14))
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(h.clone(), v.clone())?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(246, 246, 246))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_label_formatter(&|x| tick_label(*x))
        .y_label_formatter(&|x| tick_label(*x))
        .x_desc("residual (mm)")
        .y_desc("samples per bin")
        .label_style(text_style(12))
        .axis_desc_style(text_style(13))
        .draw()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::{effect_by_name, EffectInstance};
    use crate::fitting::{FittedEffect, Termination, ViewFit};
    use crate::geometry::Isometry3;
    use crate::plot::register_font;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const SEED: u64 = 20_240_605;
    const NOISE: f64 = 0.01;

    fn bar() -> TriMesh {
        crate::parts::reference_part("tensile-bar").unwrap()
    }

    /// Samples on the faces of the bar `[0,95]×[0,20]×[0,8]` warped by `inst`: deviation =
    /// `u(foot)·n` + noise, residual = noise; `per_face` counts for −X, +X, −Y, +Y, −Z, +Z.
    fn synthetic_fit(inst: EffectInstance, per_face: [usize; 6], seed: u64) -> Fit {
        let bbox = bar().bounding_box();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, NOISE).unwrap();
        let mut samples = Vec::new();
        for (f, &count) in per_face.iter().enumerate() {
            let face = Face::new(f / 2, f % 2 == 1);
            for _ in 0..count {
                let mut p = Point3::origin();
                for a in 0..3 {
                    p[a] = rng.random_range(bbox.min[a]..bbox.max[a]);
                }
                p[face.axis] = face.plane(&bbox);
                let n = face.normal();
                samples.push(ResidualSample {
                    foot: p,
                    face_normal: n,
                    deviation: inst.displacement(&p).dot(&n) + noise.sample(&mut rng),
                    residual: noise.sample(&mut rng),
                });
            }
        }
        let np = inst.params().len();
        let n = samples.len();
        Fit {
            views: vec![ViewFit {
                name: "synthetic".into(),
                scan_to_cad: Isometry3::identity(),
                upside_down: false,
                n_points: n,
                n_inliers: n,
                rms: NOISE,
                face_coverage: per_face,
                left_out: vec![],
            }],
            param_names: inst
                .effect()
                .params()
                .iter()
                .map(|p| format!("{}.{}", inst.effect().name(), p.name))
                .collect(),
            effects: vec![FittedEffect {
                instance: inst,
                std_error: vec![Some(1e-3); np],
                null_reason: vec![None; np],
            }],
            correlation: DMatrix::identity(np, np),
            termination: Termination::CostTolerance,
            outer_iterations: 4,
            rms_rigid: 0.1,
            rms: NOISE,
            sigma: NOISE,
            n_points: n,
            n_inliers: n,
            samples,
        }
    }

    /// The bar curled by `d = 25`, `h1 = 0.4`, `h2 = 0.25` mm.
    fn curl() -> EffectInstance {
        let bbox = bar().bounding_box();
        EffectInstance::new(
            effect_by_name("curling").unwrap(),
            bbox,
            vec![25.0, 0.4, 0.25],
        )
        .unwrap()
    }

    /// Draws into a buffer (RGB) as the PNG writer would.
    fn render<T>(size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult<T>) -> (Vec<u8>, T) {
        register_font().unwrap();
        let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
        let out = {
            let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
            root.fill(&WHITE).unwrap();
            let out = draw(&root).unwrap();
            root.present().unwrap();
            out
        };
        (buf, out)
    }

    /// Mean RGB over the (2r+1)² pixels about `(x, y)`.
    fn mean_rgb(buf: &[u8], size: (u32, u32), (x, y): (i32, i32), r: i32) -> [f64; 3] {
        let mut s = [0.0; 3];
        let mut n = 0.0;
        for yy in (y - r)..=(y + r) {
            for xx in (x - r)..=(x + r) {
                let k = 3 * (yy as usize * size.0 as usize + xx as usize);
                for c in 0..3 {
                    s[c] += buf[k + c] as f64;
                }
                n += 1.0;
            }
        }
        s.map(|v| v / n)
    }

    fn distinct_colours(buf: &[u8]) -> usize {
        let mut set = std::collections::HashSet::new();
        for px in buf.chunks_exact(3) {
            set.insert((px[0], px[1], px[2]));
        }
        set.len()
    }

    /// Whether some pixel within `r` of `(x, y)` has exactly `colour`.
    fn has_colour_near(
        buf: &[u8],
        size: (u32, u32),
        (x, y): (i32, i32),
        r: i32,
        colour: RGBColor,
    ) -> bool {
        ((y - r)..=(y + r)).any(|yy| {
            ((x - r)..=(x + r)).any(|xx| {
                let k = 3 * (yy as usize * size.0 as usize + xx as usize);
                buf[k..k + 3] == [colour.0, colour.1, colour.2]
            })
        })
    }

    fn png_size(bytes: &[u8]) -> (u32, u32) {
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR");
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        (be(&bytes[16..20]), be(&bytes[20..24]))
    }

    #[test]
    fn writes_three_pngs_of_their_layout_size_into_a_new_folder() {
        let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 5000], SEED);
        let cad = bar();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("plots");
        let written = write_fit_plots(&fit, &cad, &dir, "bar").unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
            .collect();
        assert_eq!(
            names,
            ["bar.deviation.png", "bar.profile.png", "bar.histogram.png"]
        );
        let bbox = cad.bounding_box();
        let samples = finite_samples(&fit);
        let title = effects_title(&fit);
        let expected = [
            MapLayout::new(&bbox, map_title(&title).len()).size,
            Profiles::new(&fit, &samples, &bbox).size(title.len()),
            HIST_SIZE,
        ];
        for (path, size) in written.iter().zip(expected) {
            let bytes = std::fs::read(path).unwrap();
            assert_eq!(png_size(&bytes), size, "{}", path.display());
            // a drawn plot does not compress to a blank page's few hundred bytes
            assert!(
                bytes.len() > 20_000,
                "{}: {} bytes",
                path.display(),
                bytes.len()
            );
        }
        // nothing but the three plots is left behind
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
    }

    #[test]
    fn a_fit_without_usable_samples_still_gets_its_three_plots() {
        let mut fit = synthetic_fit(curl(), [0; 6], SEED);
        fit.samples.push(ResidualSample {
            foot: Point3::new(f64::NAN, 1.0, 8.0),
            face_normal: Vector3::z(),
            deviation: 0.1,
            residual: f64::INFINITY,
        });
        fit.sigma = f64::NAN;
        assert!(finite_samples(&fit).is_empty());
        let tmp = tempfile::tempdir().unwrap();
        let written = write_fit_plots(&fit, &bar(), tmp.path(), "empty").unwrap();
        assert_eq!(written.len(), 3);
        for path in &written {
            let bytes = std::fs::read(path).unwrap();
            let (w, h) = png_size(&bytes);
            assert!(w >= 1000 && h > 300, "{}: {w}×{h}", path.display());
        }
    }

    #[test]
    fn deviation_map_shows_the_curl_before_and_only_noise_after() {
        let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 8000], SEED);
        let bbox = bar().bounding_box();
        let samples = finite_samples(&fit);
        let map = DeviationMap::new(&samples, &bbox);
        assert_eq!(map.top.face, Face::new(2, true));
        // the clip is the 99th percentile of |deviation| of the +Z and −Y faces: near h2
        assert!(
            (0.18..0.26).contains(&map.clip),
            "clip {} (seed {SEED})",
            map.clip
        );

        // cell means against the model: the curl's rise at the ends of the top face
        let layout = MapLayout::new(&bbox, 2);
        let px = (95.0 * layout.scale_h, 20.0 * layout.scale_v[0]);
        let grid = Grid::new(&samples, map.top, &bbox, px);
        let inst = curl();
        let mut worst: f64 = 0.0;
        for j in 0..grid.nv {
            for i in 0..grid.nh {
                if let Some((dev, res)) = grid.cells[i + grid.nh * j] {
                    let x = (i as f64 + 0.5) * 95.0 / grid.nh as f64;
                    let y = (j as f64 + 0.5) * 20.0 / grid.nv as f64;
                    let u = inst.closed_form(&Point3::new(x, y, 8.0)).unwrap().z;
                    // the cell's spread of x at the steepest slope 2·h2/d, plus the noise
                    worst = worst.max((dev - u).abs());
                    assert!(res.abs() < 0.03, "residual {res} in cell ({i}, {j})");
                }
            }
        }
        assert!(
            worst < 0.04,
            "worst cell off the model by {worst} mm (seed {SEED})"
        );

        let (buf, geoms) = render(layout.size, |root| {
            draw_deviation(root, &map, &layout, &map_title(&effects_title(&fit)))
        });
        assert!(distinct_colours(&buf) > 100, "too few colours: blank map?");
        let (before, after) = (&geoms[0], &geoms[1]);
        let red = |rgb: [f64; 3]| rgb[0] - rgb[2];
        for x in [2.0, 93.0] {
            let end = mean_rgb(&buf, layout.size, before.pixel(x, 10.0), 2);
            assert!(red(end) > 100.0, "before, x = {x}: {end:?} is not red");
            let end_after = mean_rgb(&buf, layout.size, after.pixel(x, 10.0), 2);
            assert!(
                red(end_after).abs() < 25.0 && end_after.iter().all(|c| *c > 200.0),
                "after, x = {x}: {end_after:?} is not neutral"
            );
        }
        let middle = mean_rgb(&buf, layout.size, before.pixel(47.5, 10.0), 2);
        assert!(
            red(middle).abs() < 25.0 && middle.iter().all(|c| *c > 200.0),
            "before, middle: {middle:?} is not neutral"
        );
    }

    #[test]
    fn deviation_map_falls_back_to_the_bottom_face_which_curls_inward() {
        let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 6000, 0], SEED + 1);
        let bbox = bar().bounding_box();
        let samples = finite_samples(&fit);
        let map = DeviationMap::new(&samples, &bbox);
        assert_eq!(map.top.face, Face::new(2, false));
        let layout = MapLayout::new(&bbox, 2);
        let (buf, geoms) = render(layout.size, |root| {
            draw_deviation(root, &map, &layout, &["curl".to_string()])
        });
        // the down skin rises by h1 = 0.4 at the ends: inward, blue
        let end = mean_rgb(&buf, layout.size, geoms[0].pixel(2.0, 10.0), 2);
        assert!(
            end[2] - end[0] > 100.0,
            "bottom end {end:?} is not blue (seed {})",
            SEED + 1
        );
    }

    #[test]
    fn profile_follows_the_curl_and_draws_the_model_curve() {
        let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 12_000, 12_000], SEED + 2);
        let bbox = bar().bounding_box();
        let samples = finite_samples(&fit);
        let profiles = Profiles::new(&fit, &samples, &bbox);
        let faces: Vec<Face> = profiles.main.iter().map(|p| p.face).collect();
        assert_eq!(faces, [Face::new(2, true), Face::new(2, false)]);
        // curling moves the ±Y faces within their planes: no side panel
        assert!(profiles.sides.is_empty());
        let inst = curl();
        for p in &profiles.main {
            assert_eq!(p.half_band, Some(5.0));
            assert!(p.bins.len() >= PROFILE_BINS - 2, "{} bins", p.bins.len());
            let z = p.face.plane(&bbox);
            let n = p.face.normal();
            for b in &p.bins {
                let truth = inst
                    .closed_form(&Point3::new(b.x, 10.0, z))
                    .unwrap()
                    .dot(&n);
                // ~100 samples a bin; the curl's slope spreads a bin's values by up to
                // ±0.017 mm and the noise by 0.01: the median's standard error is ~0.0018
                assert!(
                    (b.median - truth).abs() < 0.009,
                    "{} face, x = {}: median {} vs {truth} (seed {})",
                    p.face.label(),
                    b.x,
                    b.median,
                    SEED + 2
                );
                assert!(b.q25 <= b.median && b.median <= b.q75);
            }
            for (x, v) in &p.curve {
                let truth = inst.closed_form(&Point3::new(*x, 10.0, z)).unwrap().dot(&n);
                assert!((v - truth).abs() < 1e-9, "curve at x = {x}: {v} vs {truth}");
            }
        }
        let title = effects_title(&fit);
        let size = profiles.size(title.len());
        let (buf, geoms) = render(size, |root| draw_profiles(root, &profiles, &title));
        assert_eq!(geoms.len(), 1);
        assert!(
            distinct_colours(&buf) > 30,
            "too few colours: blank profile?"
        );
        // the +Z model curve passes through (x, h2·(1 − x/d)²), the −Z one through −h1·…
        for (x, colour, h) in [(3.0, MODEL, 0.25), (92.0, MODEL, 0.25), (3.0, MODEL2, -0.4)] {
            let s = if x < 47.5 { x } else { 95.0 - x };
            let v = h * (1.0 - s / 25.0f64).powi(2);
            let at = geoms[0].pixel(x, v);
            assert!(
                has_colour_near(&buf, size, at, 2, colour),
                "no model curve near {at:?} (x = {x}, value {v})"
            );
        }
    }

    #[test]
    fn profile_adds_the_side_faces_where_they_bulge() {
        let bbox = bar().bounding_box();
        let blocked = EffectInstance::new(
            effect_by_name("blocked_shrinkage").unwrap(),
            bbox,
            vec![0.3, 10.0, 20.0, 0.5],
        )
        .unwrap();
        let fit = synthetic_fit(blocked, [300, 300, 3000, 3000, 4000, 4000], SEED + 3);
        let samples = finite_samples(&fit);
        let profiles = Profiles::new(&fit, &samples, &bbox);
        let sides: Vec<Face> = profiles.sides.iter().map(|p| p.face).collect();
        assert_eq!(sides, [Face::new(1, false), Face::new(1, true)]);
        // the walls bulge outward by h between the transitions: +0.3 mm in the middle
        for p in &profiles.sides {
            let mid = p
                .bins
                .iter()
                .min_by(|a, b| (a.x - 47.5).abs().total_cmp(&(b.x - 47.5).abs()))
                .unwrap();
            assert!(
                (mid.median - 0.3).abs() < 0.01,
                "{} face middle {} (seed {})",
                p.face.label(),
                mid.median,
                SEED + 3
            );
        }
        let title = effects_title(&fit);
        let size = profiles.size(title.len());
        assert_eq!(size.1, title_height(title.len()) + 2 * PROFILE_PANEL_H + 8);
        let (_, geoms) = render(size, |root| draw_profiles(root, &profiles, &title));
        assert_eq!(geoms.len(), 2);
    }

    #[test]
    fn histogram_counts_every_residual_and_scales_the_gaussian_to_them() {
        let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 5000], SEED + 4);
        let samples = finite_samples(&fit);
        let hist = Histogram::new(&fit, &samples);
        assert_eq!(
            hist.counts.iter().sum::<usize>() + hist.outside,
            samples.len()
        );
        assert!((hist.hi() + hist.lo).abs() < 1e-12, "range not symmetric");
        assert!(hist.hi() >= 4.5 * NOISE - 1e-12);
        // the Gaussian's bin counts add up to N over a range of ±4.5 σ and more
        let expected: f64 = (0..hist.counts.len())
            .map(|i| hist.gaussian(hist.lo + (i as f64 + 0.5) * hist.width))
            .sum();
        let n = samples.len() as f64;
        assert!(
            (expected / n - 1.0).abs() < 0.01,
            "Σ gaussian {expected} vs N {n}"
        );
        // and matches the counts of normal residuals bin by bin (about √count apart)
        let mut chi2 = 0.0;
        for (i, c) in hist.counts.iter().enumerate() {
            let e = hist.gaussian(hist.lo + (i as f64 + 0.5) * hist.width);
            if e > 5.0 {
                chi2 += (*c as f64 - e).powi(2) / e;
            }
        }
        assert!(
            chi2 < 3.0 * HIST_BINS as f64,
            "χ² {chi2} (seed {})",
            SEED + 4
        );
        assert!((hist.rms / NOISE - 1.0).abs() < 0.05, "RMS {}", hist.rms);

        let (buf, geom) = render(HIST_SIZE, |root| draw_histogram(root, &hist, &fit));
        assert!(
            distinct_colours(&buf) > 20,
            "too few colours: blank histogram?"
        );
        // the Gaussian's peak is drawn at (0, N·Δ/(σ√2π))
        let at = geom.pixel(0.0, hist.gaussian(0.0));
        assert!(
            has_colour_near(&buf, HIST_SIZE, at, 3, MODEL),
            "no Gaussian at {at:?}"
        );
    }

    #[test]
    fn parameters_show_two_significant_digits_of_their_standard_error() {
        let f = |kind, v, se| format_param(kind, "mm", v, se);
        assert_eq!(
            f(ParamKind::Breakpoint, 27.500229, Some(0.012496)),
            "27.500 ± 0.012 mm"
        );
        assert_eq!(
            f(ParamKind::Amplitude, 0.418999, Some(0.000149)),
            "0.41900 ± 0.00015 mm"
        );
        assert_eq!(f(ParamKind::Amplitude, 0.418999, None), "0.4190 mm (fixed)");
        assert_eq!(
            format_param(ParamKind::Strain, "1", 0.0033512, Some(3.1e-6)),
            "0.0033512 ± 0.0000031"
        );
    }

    #[test]
    fn colour_scale_is_clipped_and_diverges_about_zero() {
        assert_eq!(diverging(0.0, 1.0), RGBColor(247, 247, 247));
        assert_eq!(diverging(1.0, 1.0), RGBColor(103, 0, 31));
        assert_eq!(diverging(5.0, 1.0), diverging(1.0, 1.0));
        assert_eq!(diverging(-1.0, 1.0), RGBColor(5, 48, 97));
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        for _ in 0..100 {
            let v: f64 = rng.random_range(0.05..1.0);
            let (p, m) = (diverging(v, 1.0), diverging(-v, 1.0));
            // red above zero, blue below
            assert!(
                p.0 > p.2 && m.2 > m.0,
                "v = {v}: {p:?} / {m:?} (seed {SEED})"
            );
        }
    }
}
