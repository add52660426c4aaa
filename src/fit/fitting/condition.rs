//! Input conditioning (scan frame, mm): which points of each view the fit uses, and a record
//! of what it left out and why: points with a non-finite coordinate, then clutter — table
//! planes, fixtures and other objects, outliers — by [`crate::scan::segment`] against the CAD's
//! size, clusters larger than the part searched for it by the registration
//! ([`super::touching`]: a part that touches a fixture or another part) ([`condition_scene`]).
//! A clean scan passes unchanged. A view's point weights (a scanned mesh's) are checked (one
//! finite, non-negative weight per point) and follow the points they belong to.

use serde::Serialize;

use super::{FitError, View};
use crate::geometry::distance::MeshDistance;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::io::PointWeights;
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
    /// The weights of `points` (a scanned mesh's), if the view has any.
    pub weights: Option<PointWeights>,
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

    /// At most `max` of the points, evenly through the list (every `k`-th from the first, as
    /// [`crate::fit::registration::subsample`] takes them), with their weights.
    pub fn subsample(&self, max: usize) -> (Vec<Point3>, Option<PointWeights>) {
        let points = crate::fit::registration::subsample(&self.points, max);
        let k = self.points.len().div_ceil(max.max(1)).max(1);
        let weights = match &self.weights {
            Some(w) if points.len() < self.points.len() => Some(w.step_by(k)),
            w => w.clone(),
        };
        (points, weights)
    }
}

/// The points of each view and their weights (what the engine's `views` and `weights` hold).
pub type Points = (Vec<Vec<Point3>>, Vec<Option<PointWeights>>);

/// At most `max` points of each view, with their weights ([`ConditionedView::subsample`]).
pub fn subsample(views: &[ConditionedView], max: usize) -> Points {
    views.iter().map(|v| v.subsample(max)).unzip()
}

/// Conditions every view: non-finite points only (see the module doc); fails on weights
/// that do not fit the points.
pub fn condition(views: &[View]) -> Result<Vec<ConditionedView>, FitError> {
    views.iter().map(condition_view).collect()
}

/// One finite weight ≥ 0 per point, with a positive sum; sources, if any, one per point.
fn check_weights(view: &View) -> Result<(), FitError> {
    let Some(w) = &view.weights else {
        return Ok(());
    };
    let fail = |message: String| FitError::Weights {
        view: view.name.clone(),
        message,
    };
    if w.len() != view.points.len() {
        return Err(fail(format!(
            "{} weights for {} points",
            w.len(),
            view.points.len()
        )));
    }
    if let Some(bad) = w.weight.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
        return Err(fail(format!(
            "a weight of {bad} (weights are finite and ≥ 0)"
        )));
    }
    // finite and ≥ 0 by now: the sum is a number
    if w.weight.iter().sum::<f64>() <= 0.0 {
        return Err(fail("the weights sum to zero".into()));
    }
    match &w.sources {
        Some(s) if s.len() != w.len() => Err(fail(format!(
            "{} point sources for {} points",
            s.len(),
            w.len()
        ))),
        _ => Ok(()),
    }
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
    let mut out = condition(views)?;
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
            source: Box::new(source),
        })?;
        if seg.unchanged {
            continue;
        }
        if let Some(w) = &v.weights {
            v.weights = Some(w.select(&seg.body_mask(v.points.len(), 0)));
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

fn condition_view(view: &View) -> Result<ConditionedView, FitError> {
    check_weights(view)?;
    let finite: Vec<bool> = (view.points.iter())
        .map(|p| p.iter().all(|c| c.is_finite()))
        .collect();
    let points: Vec<Point3> = (view.points.iter().zip(&finite))
        .filter(|(_, f)| **f)
        .map(|(p, _)| *p)
        .collect();
    let mut left_out = Vec::new();
    let dropped = view.points.len() - points.len();
    if dropped > 0 {
        left_out.push(LeftOut {
            count: dropped,
            reason: "a coordinate is not a finite number".into(),
        });
    }
    let weights = match &view.weights {
        Some(w) if points.len() < view.points.len() => Some(w.select(&finite)),
        w => w.clone(),
    };
    Ok(ConditionedView {
        name: view.name.clone(),
        points,
        weights,
        initial: view.initial,
        left_out,
        table_normal: None,
        touching: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(points: Vec<Point3>) -> View {
        View {
            name: "v.ply".into(),
            points,
            weights: None,
            initial: Some(Isometry3::translation(1.0, 2.0, 3.0)),
        }
    }

    /// Finite points pass unchanged and in order; nothing is recorded.
    #[test]
    fn finite_points_are_kept_in_order() {
        let pts: Vec<Point3> = (0..50)
            .map(|i| Point3::new(i as f64, -0.5 * i as f64, 1e3))
            .collect();
        let c = condition(&[view(pts.clone())]).unwrap();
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
        let c = condition(&[view(pts)]).unwrap();
        assert_eq!(c[0].points.len(), 7);
        assert_eq!(c[0].left_out.len(), 1);
        assert_eq!(c[0].left_out[0].count, 3);
        assert!(c[0].left_out[0].reason.contains("finite"));
    }

    /// Weights follow their points through the conditioning and the subsample; weights that
    /// do not fit the points are refused with the view's name.
    #[test]
    fn weights_follow_their_points_and_bad_ones_are_refused() {
        let mut pts: Vec<Point3> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        pts[3].x = f64::NAN;
        let weighted = |weight: Vec<f64>| View {
            weights: Some(PointWeights {
                weight,
                sources: None,
                mesh: None,
            }),
            ..view(pts.clone())
        };
        let w: Vec<f64> = (0..10).map(|i| 0.1 * i as f64 + 0.55).collect();
        let c = condition(&[weighted(w.clone())]).unwrap();
        let kept = c[0].weights.as_ref().unwrap();
        let want: Vec<f64> = (0..10).filter(|i| *i != 3).map(|i| w[i]).collect();
        assert_eq!(kept.weight, want);
        let (sub, sub_w) = c[0].subsample(4);
        assert_eq!(sub.len(), 3);
        assert_eq!(sub[1], c[0].points[3]);
        assert_eq!(sub_w.unwrap().weight, vec![want[0], want[3], want[6]]);
        assert_eq!(c[0].subsample(100).1.unwrap().weight, want);
        for (bad, says) in [
            (vec![1.0; 9], "9 weights for 10 points"),
            (vec![-1.0; 10], "a weight of -1"),
            (vec![0.0; 10], "sum to zero"),
        ] {
            let e = condition(&[weighted(bad)]).unwrap_err().to_string();
            assert!(e.contains("v.ply") && e.contains(says), "{e}");
        }
    }
}
