//! Input conditioning (scan frame, mm): which points of each view the fit uses, and a record
//! of what it left out and why: points with a non-finite coordinate, then clutter — table
//! planes, fixtures and other objects, outliers — by [`crate::scan::segment`] against the CAD's
//! size, clusters larger than the part searched for it by the registration
//! ([`super::touching`]: a part that touches a fixture or another part) ([`condition_scene`]).
//! A clean scan passes unchanged.

use serde::Serialize;

use super::{FitError, View};
use crate::geometry::distance::MeshDistance;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::scan::segment::{SegmentOptions, TouchingRecord};

/// Points of a view the fit left out, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeftOut {
    pub count: usize,
    pub reason: String,
}

/// A view as the fit uses it: the points kept (scan frame) and what was left out.
#[derive(Clone, Debug)]
pub struct ConditionedView {
    pub name: String,
    pub points: Vec<Point3>,
    /// A user's initial `scan_to_cad`, if given.
    pub initial: Option<Isometry3>,
    pub left_out: Vec<LeftOut>,
    /// The normal of the table the segmentation found in the view (scan frame, pointing up,
    /// away from the table), if it found one.
    pub table_normal: Option<Vector3>,
    /// How the part was cut out of a cluster it shared with what touched it, if it was.
    pub touching: Option<TouchingRecord>,
}

impl ConditionedView {
    /// Up in the scan frame: the table's normal, or the scanner's +Z where the view holds
    /// no table (a scanner looking down on the part).
    pub fn up(&self) -> Vector3 {
        self.table_normal.unwrap_or_else(Vector3::z)
    }
}

/// Conditions every view: non-finite points only (see the module doc).
pub fn condition(views: &[View]) -> Vec<ConditionedView> {
    views.iter().map(condition_view).collect()
}

/// Conditions every view and, with `segment`, leaves out the clutter around the part `cad`
/// (one body, mesh index `target`), the part searched for in clusters larger than it
/// ([`super::touching::segment_view`]; a view's initial pose cuts it there); fails when a
/// view holds no cluster the size of the part and the part explains too little of its
/// surface in every larger one.
pub fn condition_scene(
    views: &[View],
    cad: &TriMesh,
    target: &MeshDistance,
    segment: Option<&SegmentOptions>,
) -> Result<Vec<ConditionedView>, FitError> {
    let mut out = condition(views);
    let Some(opts) = segment else {
        return Ok(out);
    };
    for v in &mut out {
        let seg = super::touching::segment_view(
            &v.name,
            &v.points,
            cad,
            target,
            v.initial.as_ref(),
            opts,
        )
        .map_err(|source| FitError::Clutter {
            view: v.name.clone(),
            source,
        })?;
        if seg.unchanged {
            continue;
        }
        v.points = seg.body_points(&v.points, 0);
        v.table_normal = seg.tables.first().map(|t| t.normal);
        v.left_out.extend(seg.left_out.iter().map(|l| LeftOut {
            count: l.points,
            reason: l.reason_text(),
        }));
        if let Some(t) = &seg.touching {
            tracing::warn!("{}", t.note);
        }
        v.touching = seg.touching;
    }
    Ok(out)
}

fn condition_view(view: &View) -> ConditionedView {
    let points: Vec<Point3> = view
        .points
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .copied()
        .collect();
    let mut left_out = Vec::new();
    let dropped = view.points.len() - points.len();
    if dropped > 0 {
        left_out.push(LeftOut {
            count: dropped,
            reason: "a coordinate is not a finite number".into(),
        });
    }
    ConditionedView {
        name: view.name.clone(),
        points,
        initial: view.initial,
        left_out,
        table_normal: None,
        touching: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(points: Vec<Point3>) -> View {
        View {
            name: "v.ply".into(),
            points,
            initial: Some(Isometry3::translation(1.0, 2.0, 3.0)),
        }
    }

    /// Finite points pass unchanged and in order; nothing is recorded.
    #[test]
    fn finite_points_are_kept_in_order() {
        let pts: Vec<Point3> = (0..50)
            .map(|i| Point3::new(i as f64, -0.5 * i as f64, 1e3))
            .collect();
        let c = condition(&[view(pts.clone())]);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].points, pts);
        assert!(c[0].left_out.is_empty());
        assert_eq!(c[0].name, "v.ply");
        assert_eq!(c[0].initial, Some(Isometry3::translation(1.0, 2.0, 3.0)));
    }

    /// NaN and infinite coordinates are left out, counted, with the reason.
    #[test]
    fn non_finite_points_are_left_out_and_counted() {
        let mut pts = vec![Point3::new(1.0, 2.0, 3.0); 10];
        pts[2].x = f64::NAN;
        pts[5].z = f64::INFINITY;
        pts[9].y = f64::NEG_INFINITY;
        let c = condition(&[view(pts)]);
        assert_eq!(c[0].points.len(), 7);
        assert_eq!(c[0].left_out.len(), 1);
        assert_eq!(c[0].left_out[0].count, 3);
        assert!(c[0].left_out[0].reason.contains("finite"));
    }
}
