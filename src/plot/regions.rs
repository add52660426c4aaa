//! The regions drawn on the part (`warpfit regions`): a top view (X–Y) and a side view
//! (X–Z) of the CAD's triangles in grey, each region's cuboid outlined in its own colour and
//! labelled with its name. CAD frame, mm.

use std::path::Path;

use plotters::prelude::*;

use super::{write_png_atomic, PlotError, FONT};
use crate::geometry::mesh::TriMesh;
use crate::geometry::Cuboid;

/// Most triangles drawn (a finer mesh is drawn by a regular subset: the grey is context).
const MAX_TRIANGLES: usize = 200_000;

const COLOURS: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Draws `regions` (name, cuboid) on `cad` into the PNG `path`.
pub fn plot_regions(
    path: &Path,
    cad: &TriMesh,
    regions: &[(String, Cuboid)],
    title: &str,
) -> Result<(), PlotError> {
    let bb = cad.bounding_box();
    let pad = 0.08 * bb.diagonal().max(1.0);
    write_png_atomic(path, (1400, 720), |root| {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let root = root.titled(title, (FONT, 24).into_font()).map_err(e)?;
        let (left, right) = root.split_horizontally(700);
        for (area, (a, b), name) in [
            (left, (0, 1), "top view (X–Y)"),
            (right, (0, 2), "side view (X–Z)"),
        ] {
            let mut chart = ChartBuilder::on(&area)
                .margin(12)
                .caption(name, (FONT, 18).into_font())
                .x_label_area_size(36)
                .y_label_area_size(48)
                .build_cartesian_2d(
                    (bb.min[a] - pad)..(bb.max[a] + pad),
                    (bb.min[b] - pad)..(bb.max[b] + pad),
                )
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(format!("{} (mm)", ["X", "Y", "Z"][a]))
                .y_desc(format!("{} (mm)", ["X", "Y", "Z"][b]))
                .label_style((FONT, 13).into_font())
                .x_label_formatter(&|v| super::tick_label(*v))
                .y_label_formatter(&|v| super::tick_label(*v))
                .draw()
                .map_err(e)?;
            let step = cad.triangles().len().div_ceil(MAX_TRIANGLES).max(1);
            let grey = RGBColor(200, 200, 200).filled();
            chart
                .draw_series((0..cad.triangles().len()).step_by(step).map(|t| {
                    let p = cad.triangle(t);
                    Polygon::new(p.iter().map(|q| (q[a], q[b])).collect::<Vec<_>>(), grey)
                }))
                .map_err(e)?;
            for (i, (label, c)) in regions.iter().enumerate() {
                let colour = COLOURS[i % COLOURS.len()];
                // nested outlines (a block and its turned twin) stay apart by a pixel's worth
                let inset = 0.004 * bb.diagonal() * (i % 4) as f64;
                let (x0, x1) = (c.min[a] + inset, c.max[a] - inset);
                let (y0, y1) = (c.min[b] + inset, c.max[b] - inset);
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)],
                        colour.stroke_width(3),
                    )))
                    .map_err(e)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        label.clone(),
                        (x0, y1),
                        (FONT, 15).into_font().color(&colour),
                    )))
                    .map_err(e)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_regions_plot_is_a_png_with_the_regions_drawn() {
        let cad = crate::model::composites::composite_part("bar-with-tower")
            .unwrap()
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let bare = dir.path().join("bare.png");
        let drawn = dir.path().join("drawn.png");
        plot_regions(&bare, &cad, &[], "bar with tower").unwrap();
        let regions: Vec<(String, Cuboid)> = crate::model::regions::propose(&cad)
            .regions
            .regions
            .iter()
            .filter_map(|r| r.cuboid().map(|c| (r.name.clone(), c)))
            .collect();
        assert_eq!(regions.len(), 2);
        plot_regions(&drawn, &cad, &regions, "bar with tower").unwrap();
        let (bare, drawn) = (std::fs::read(bare).unwrap(), std::fs::read(drawn).unwrap());
        assert_eq!(&drawn[1..4], b"PNG");
        // coloured outlines and labels add pixels that do not compress away
        assert!(
            drawn.len() > bare.len() + 500,
            "{} vs {}",
            drawn.len(),
            bare.len()
        );
    }
}
