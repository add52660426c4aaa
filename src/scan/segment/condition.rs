//! Input conditioning of the fit and the registration: each view of the scan is segmented
//! against the CAD's bodies (see the [module doc](super)), and what was left out is kept for
//! the fit file (`input`) and the scene plot.

use serde_json::{json, Value};

use super::{segment, BodySize, Reason, SegmentError, SegmentOptions, Segmentation};
use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

/// A view's segmentation failed; names the scan.
#[derive(Debug, thiserror::Error)]
#[error("{scan}: {source}")]
pub struct ConditionError {
    pub scan: String,
    #[source]
    pub source: Box<SegmentError>,
}

/// One conditioned view: what was left out, and the part's points when some were.
#[derive(Clone, Debug)]
pub struct ConditionedView {
    pub scan: String,
    /// The part's points; None when nothing was left out (the scan's points are the part's).
    pub kept: Option<Vec<Point3>>,
    pub segmentation: Segmentation,
}

impl ConditionedView {
    /// Points kept for the fit.
    pub fn kept_count(&self) -> usize {
        let seg = &self.segmentation;
        if seg.unchanged {
            seg.points_in
        } else {
            seg.kept.iter().sum()
        }
    }
}

/// Segments the scan `points` of file `scan` against the single body `cad`.
pub fn condition_view(
    scan: &str,
    points: &[Point3],
    cad: &TriMesh,
    opts: &SegmentOptions,
) -> Result<ConditionedView, ConditionError> {
    let seg =
        segment(points, &[BodySize::of_mesh(cad)], opts).map_err(|source| ConditionError {
            scan: scan.to_string(),
            source: Box::new(source),
        })?;
    Ok(ConditionedView::of(scan, points, seg))
}

impl ConditionedView {
    /// The view of `points` (file `scan`) as segmented into `seg`.
    pub fn of(scan: &str, points: &[Point3], seg: Segmentation) -> ConditionedView {
        let kept = (!seg.unchanged).then(|| seg.body_points(points, 0));
        ConditionedView {
            scan: scan.to_string(),
            kept,
            segmentation: seg,
        }
    }
}

/// The fit file's `input` object: points read and kept, and per view what was left out
/// (`{"scan", "reason", "points", "extent_mm"?}`), the table planes found and, for a part
/// cut out of a cluster it shared with what touched it, how (`touching`).
pub fn input_record(views: &[ConditionedView]) -> Value {
    let mut left_out = Vec::new();
    let mut tables = Vec::new();
    for v in views {
        for l in &v.segmentation.left_out {
            let mut o = json!({"scan": v.scan, "reason": l.reason_text(), "points": l.points});
            if let Reason::Cluster { extent_mm, .. } = &l.reason {
                o["extent_mm"] = json!(extent_mm.map(|e| (e * 10.0).round() / 10.0));
            }
            left_out.push(o);
        }
        for t in &v.segmentation.tables {
            tables.push(json!({
                "scan": v.scan,
                "normal": [t.normal.x, t.normal.y, t.normal.z],
                "offset": t.offset,
                "extent_mm": t.extent_mm,
                "area_mm2": t.area_mm2,
            }));
        }
    }
    let points: usize = views.iter().map(|v| v.segmentation.points_in).sum();
    let kept: usize = views.iter().map(ConditionedView::kept_count).sum();
    let mut record =
        json!({"points": points, "kept": kept, "left_out": left_out, "tables": tables});
    let touching: Vec<Value> = views
        .iter()
        .filter_map(|v| {
            let mut t = serde_json::to_value(v.segmentation.touching.as_ref()?).ok()?;
            t.as_object_mut()?.insert("scan".into(), json!(v.scan));
            Some(t)
        })
        .collect();
    if !touching.is_empty() {
        record["touching"] = json!(touching);
    }
    record
}
