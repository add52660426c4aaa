//! The tie plot: the poses that explained the scan equally well ([`PoseTie`]), each with the
//! heights and depths its short fit gave (mm, ± one standard error of the coarse stage's
//! subsample), side by side per parameter; a parameter a pose did not see is drawn as a
//! hollow mark in a row below the values. Where the marks of one parameter differ, the scan could not say
//! which face of the CAD is which. CAD frame, mm.

use std::path::Path;

use plotters::prelude::*;

use super::{tick_label, write_png_atomic, PlotError, FONT};
use crate::fit::fitting::tie::PoseTie;
use crate::model::effects::{effect_by_name, ParamKind};

const SIZE: (u32, u32) = (1100, 620);
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// The `effect.param` names of the heights and depths (mm) among the record's parameters.
fn amplitudes(tie: &PoseTie) -> Vec<String> {
    let Some(first) = tie.candidates.first() else {
        return vec![];
    };
    first
        .params
        .keys()
        .filter(|name| {
            let (effect, param) = name.split_once('.').unwrap_or(("", name.as_str()));
            effect_by_name(effect).is_ok_and(|e| {
                e.params()
                    .iter()
                    .any(|p| p.name == param && p.kind == ParamKind::Amplitude)
            })
        })
        .cloned()
        .collect()
}

/// Writes the plot of `tie`; `title` names the scan.
pub fn write_tie_plot(tie: &PoseTie, title: &str, path: &Path) -> Result<(), PlotError> {
    let names = amplitudes(tie);
    let mut lo: f64 = 0.0;
    let mut hi: f64 = 0.0;
    for c in &tie.candidates {
        for n in &names {
            if let Some(v) = c.params.get(n).copied().flatten() {
                let s = c.std_error.get(n).copied().flatten().unwrap_or(0.0);
                lo = lo.min(v - s);
                hi = hi.max(v + s);
            }
        }
    }
    let pad = 0.12 * (hi - lo).max(1e-3);
    // a row below the values for the parameters a pose did not see
    let (lo, hi) = (lo - 2.0 * pad, hi + pad);
    let unseen = lo + 0.6 * pad;
    let n = names.len().max(1) as f64;
    let k = tie.candidates.len().max(1) as f64;
    write_png_atomic(path, SIZE, |root| {
        let (chart_area, legend) = root.split_horizontally(SIZE.0 - 330);
        let mut chart = ChartBuilder::on(&chart_area)
            .margin(14)
            .caption(title, (FONT, 17))
            .x_label_area_size(40)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_labels(names.len().max(1))
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
                    names[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| {
                if *v < unseen + 0.6 * pad {
                    String::new()
                } else {
                    tick_label(*v)
                }
            })
            .y_desc("fitted value (mm)")
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 13))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.5, 0.0), (n - 0.5, 0.0)],
                BLACK.mix(0.4),
            )))
            .map_err(|e| e.to_string())?;
        // the row of the parameters not seen: a grey band, not a value
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(-0.5, lo), (n - 0.5, unseen + 0.6 * pad)],
                RGBColor(235, 235, 235).filled(),
            )))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(Text::new(
                "not seen",
                (-0.48, unseen + 0.55 * pad),
                (FONT, 11).into_font(),
            )))
            .map_err(|e| e.to_string())?;
        for (j, c) in tie.candidates.iter().enumerate() {
            let color = COLORS[j % COLORS.len()];
            let dx = 0.6 * ((j as f64 + 0.5) / k - 0.5);
            for (i, name) in names.iter().enumerate() {
                let x = i as f64 + dx;
                match c.params.get(name).copied().flatten() {
                    Some(v) => {
                        let s = c.std_error.get(name).copied().flatten().unwrap_or(0.0);
                        chart
                            .draw_series(std::iter::once(PathElement::new(
                                vec![(x, v - s), (x, v + s)],
                                color.stroke_width(2),
                            )))
                            .map_err(|e| e.to_string())?;
                        chart
                            .draw_series(std::iter::once(Circle::new((x, v), 5, color.filled())))
                            .map_err(|e| e.to_string())?;
                    }
                    None => {
                        chart
                            .draw_series(std::iter::once(Circle::new(
                                (x, unseen),
                                5,
                                color.stroke_width(2),
                            )))
                            .map_err(|e| e.to_string())?;
                    }
                }
            }
        }
        draw_legend(&legend, tie)
    })
}

/// One line per pose: its colour, the symmetry from the chosen one, the faces down and the
/// outcome; then how the tie was broken.
fn draw_legend(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    tie: &PoseTie,
) -> Result<(), String> {
    let text = |s: &str, x: i32, y: i32, size: u32| {
        area.draw_text(s, &(FONT, size).into_font().color(&BLACK), (x, y))
            .map_err(|e| e.to_string())
    };
    let mut y = 40;
    text(
        &format!("{} poses explain the scan equally well", tie.poses),
        4,
        y,
        14,
    )?;
    y += 28;
    for (j, c) in tie.candidates.iter().enumerate() {
        let color = COLORS[j % COLORS.len()];
        area.draw(&Circle::new((12, y + 8), 5, color.filled()))
            .map_err(|e| e.to_string())?;
        let down: Vec<&str> = c.down.iter().map(|d| d.as_deref().unwrap_or("?")).collect();
        text(&c.symmetry.join(", "), 24, y, 13)?;
        text(
            &format!("{} down; {}", down.join(", "), c.outcome),
            24,
            y + 16,
            12,
        )?;
        y += 42;
    }
    y += 8;
    text(
        if tie.harmless {
            "harmless: the same parameters"
        } else {
            "the poses give different parameters"
        },
        4,
        y,
        13,
    )?;
    text(
        "hollow, in the bottom row: not seen in that pose",
        4,
        y + 20,
        12,
    )?;
    for (i, rule) in tie.broken_by.iter().enumerate() {
        let short: String = rule.chars().take(48).collect();
        text(
            &format!("{}. {short}", i + 1),
            4,
            y + 48 + 18 * i as i32,
            12,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::fitting::tie::TiedPose;
    use indexmap::IndexMap;

    /// Two poses of a cube whose depths differ: a PNG is written, with more ink than the
    /// same plot of one pose (the second pose's marks and legend line are drawn); only the
    /// heights and depths are plotted (pincushion.b is a break-point).
    #[test]
    fn the_plot_draws_every_pose_and_only_amplitudes() {
        let pose = |v: f64, down: &str| {
            let mut params = IndexMap::new();
            let mut std_error = IndexMap::new();
            for (n, x) in [
                ("pincushion.b", Some(14.0)),
                ("pincushion.t_zpos", Some(v)),
                ("pincushion.t_zneg", None),
            ] {
                params.insert(n.to_string(), x);
                std_error.insert(n.to_string(), x.map(|_| 0.002));
            }
            TiedPose {
                symmetry: vec!["a half turn about X".into()],
                down: vec![Some(down.into())],
                relative_cost: 1.0,
                outcome: "differs".into(),
                params,
                std_error,
            }
        };
        let tie = |k: usize| PoseTie {
            poses: k,
            harmless: false,
            broken_by: vec!["--rest +z".into()],
            differs: vec!["pincushion.t_zpos".into()],
            rest: vec![Some("+z".into())],
            candidates: [pose(0.14, "-z"), pose(0.0, "+z")][..k].to_vec(),
        };
        assert_eq!(
            amplitudes(&tie(2)),
            vec!["pincushion.t_zpos", "pincushion.t_zneg"]
        );
        let dir = tempfile::tempdir().unwrap();
        let (one, two) = (dir.path().join("one.png"), dir.path().join("two.png"));
        write_tie_plot(&tie(1), "cube.ply", &one).unwrap();
        write_tie_plot(&tie(2), "cube.ply", &two).unwrap();
        let (one, two) = (std::fs::read(one).unwrap(), std::fs::read(two).unwrap());
        assert_eq!(&two[1..4], b"PNG");
        assert!(
            two.len() > one.len() + 200,
            "{} vs {} bytes",
            two.len(),
            one.len()
        );
    }
}
