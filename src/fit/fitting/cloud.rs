//! The fit's points one by one at the fitted state (CAD frame, mm): what the deviation cloud
//! (`warpfit fit --deviations`) shows in a viewer.
//!
//! For every point the fit used (the views' points after input conditioning: what the
//! segmentation left out is not among them), `q = T_v p` at the fitted pose, and
//! - the nominal surface's closest point to `q`, its triangle's outward normal and the signed
//!   distance of `q` to it ([`MeshDistance::closest`]: + outside the material, the sign of
//!   the angle-weighted pseudo-normal at edges and corners);
//! - the residual against the fitted, warped surface as the fit measures it ([`super::model`]):
//!   `q` pulled back through the warpage, its nominal foot `x̂`, and
//!   `n_w · (q − x̂ − u(x̂))` with `n_w` the warped normal there — for every point, also those
//!   beyond the gate or at a sharp edge;
//! - whether it is an inlier: among the final correspondences (within the gate, away from
//!   sharp edges), the points the fit's RMS and σ̂ count.
//!
//! The deviation here is the distance of `q` itself, where the plots' samples take it along
//! the normal of the pulled-back point's foot: the two agree on a face and differ by the
//! warpage's tilt near edges. Thinning is an even stride over the views' points in order (the
//! `k·step`-th point, `step = ⌈n / max⌉`), and the points are computed in fixed chunks
//! concatenated in order: the same cloud at any thread count.

use rayon::prelude::*;

use super::engine::{CorrSet, Engine};
use super::model;
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Point3, Vector3};

/// One point of the fit (CAD frame, mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudPoint {
    /// The view's index (the order of the fit's views).
    pub view: u32,
    /// The scan point in the CAD frame at the fitted pose.
    pub q: Point3,
    /// Unit outward normal of the nominal surface at `q`'s closest point.
    pub normal: Vector3,
    /// Signed distance of `q` to the nominal surface, + outside the material.
    pub deviation: f64,
    /// Signed distance to the fitted, warped surface (tangent plane at the warped foot).
    pub residual: f64,
    /// Among the final correspondences.
    pub inlier: bool,
}

/// The stride that keeps at most `max` of `n` points (at least 1).
pub fn stride(n: usize, max: usize) -> usize {
    n.div_ceil(max.max(1)).max(1)
}

/// Every `stride(n, max)`-th point of the engine's views (their order, `n` over all views)
/// at its current state, the inliers those of `cs`.
pub(super) fn cloud(eng: &Engine, cs: &CorrSet, max: usize) -> Vec<CloudPoint> {
    let total: usize = eng.views.iter().map(Vec::len).sum();
    let step = stride(total, max);
    let mut inlier: Vec<Vec<bool>> = eng.views.iter().map(|v| vec![false; v.len()]).collect();
    for c in &cs.corr {
        if let Some(flag) = inlier
            .get_mut(c.view as usize)
            .and_then(|v| v.get_mut(c.point as usize))
        {
            *flag = true;
        }
    }
    let mut out = Vec::with_capacity(total / step + eng.views.len());
    let mut offset = 0;
    for (v, pts) in eng.views.iter().enumerate() {
        let chunks: Vec<Vec<CloudPoint>> = pts
            .par_chunks(model::CHUNK)
            .enumerate()
            .map(|(k, chunk)| {
                let first = k * model::CHUNK;
                chunk
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| (offset + first + i).is_multiple_of(step))
                    .map(|(i, p)| point(eng, v, p, inlier[v][first + i]))
                    .collect()
            })
            .collect();
        out.extend(chunks.into_iter().flatten());
        offset += pts.len();
    }
    out
}

/// The cloud point of scan point `p` of view `v`.
fn point(eng: &Engine, v: usize, p: &Point3, inlier: bool) -> CloudPoint {
    let q = eng.poses[v] * p;
    let nominal = closest(eng.target, &q);
    let pulled = q - eng.displacement(&q);
    let foot = eng.target.closest(&pulled);
    let (u, ju) = eng.field(&foot.point);
    let normal_w = model::warped_normal(&foot.normal, &ju);
    CloudPoint {
        view: v as u32,
        q,
        normal: nominal.1,
        deviation: nominal.0,
        residual: normal_w.dot(&(q - foot.point - u)),
        inlier,
    }
}

/// The signed distance of `q` to the nominal surface and the normal at its closest point.
fn closest(target: &MeshDistance, q: &Point3) -> (f64, Vector3) {
    let c = target.closest(q);
    (c.signed_distance, c.normal)
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;

    #[test]
    fn the_stride_keeps_at_most_max_and_every_point_by_default() {
        assert_eq!(stride(10, usize::MAX), 1);
        assert_eq!(stride(10, 10), 1);
        assert_eq!(stride(10, 3), 4);
        assert_eq!(stride(0, 0), 1);
        // 10 points at stride 4: 0, 4, 8
        assert_eq!((0..10).step_by(stride(10, 3)).count(), 3);
    }

    /// Points on the top face of a curled bar, the engine at the true curl and the pose
    /// 0.05 mm high: every deviation is the nominal distance (the curl plus the lift), every
    /// residual the lift alone; a point moved 2 mm off is no inlier but is in the cloud; the
    /// cloud thinned to a third is every third point of the whole.
    #[test]
    fn deviation_residual_and_inliers_of_every_point() {
        let c = bar();
        let curl = instance("curling", &c, &[30.0, 0.2, 0.3]);
        let mut pts = face_points(&c, &[5], 1.0, std::slice::from_ref(&curl), 0.0, 3);
        pts[10].z += 2.0;
        let lift = crate::geometry::Isometry3::translation(0.0, 0.0, 0.05);
        let eng = engine(&c, vec![curl.clone()], pts.clone(), lift);
        let cs = eng.correspondences(0.5);
        let all = cloud(&eng, &cs, usize::MAX);
        assert_eq!(all.len(), pts.len());
        for (k, (cp, p)) in all.iter().zip(&pts).enumerate() {
            assert_eq!(cp.q, Point3::new(p.x, p.y, p.z + 0.05));
            let top = cp.q.z - c.max[2];
            assert!((cp.deviation - top).abs() < 1e-9, "{k}: {cp:?}");
            assert_eq!(cp.normal, Vector3::z());
            assert_eq!(cp.inlier, k != 10, "{k}");
            let at_edge = cp.q.x < 1.0 || cp.q.x > 94.0 || cp.q.y < 1.0 || cp.q.y > 19.0;
            if k != 10 && !at_edge {
                assert!((cp.residual - 0.05).abs() < 2e-3, "{k}: {cp:?}");
            }
        }
        let third = cloud(&eng, &cs, all.len() / 3);
        let every: Vec<CloudPoint> = all
            .iter()
            .step_by(stride(all.len(), all.len() / 3))
            .copied()
            .collect();
        assert_eq!(third, every);
        assert!(third.len() <= all.len() / 3);
    }
}
