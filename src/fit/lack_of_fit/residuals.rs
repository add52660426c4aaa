//! The residual field left by a fit: for scan points of every view at the fitted pose, the
//! foot on the nominal surface and the signed distances to the nominal and to the warped
//! surface (CAD frame, mm). The correspondence is the fit's own (see
//! [`crate::fit::fitting::model`]): `q = T_v p`, pulled back through the fitted warpage,
//! `x̂ = closest(q − u(q))`, the face normal carried through the warpage
//! `n_w ∝ (I + ∇u(x̂))^{−T} n`, residual `r = n_w · (q − x̂ − u(x̂))`. Points beyond the gate
//! and within a margin of a sharp edge are left out, as in the fit.

use rayon::prelude::*;

use crate::geometry::distance::MeshDistance;
use crate::geometry::edges::SharpEdges;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::{Isometry3, Matrix3, Point3, Vector3};

/// One scan point against the fitted model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResidualPoint {
    /// Index of its view.
    pub view: u32,
    /// The point at the fitted pose (CAD frame).
    pub q: Point3,
    /// Foot on the nominal surface.
    pub foot: Point3,
    /// Nominal face normal at the foot.
    pub face_normal: Vector3,
    /// Normal of the warped surface at the warped foot.
    pub normal: Vector3,
    /// Signed distance from the nominal surface, `n · (q − x̂)`.
    pub deviation: f64,
    /// Signed distance from the fitted, warped surface.
    pub residual: f64,
}

/// How the residual field is sampled.
#[derive(Clone, Copy, Debug)]
pub struct ResidualOptions {
    /// Correspondences farther than this from the surface are outliers, mm.
    pub gate: f64,
    /// Feet within this of a sharp edge are left out, mm.
    pub edge_margin: f64,
    /// At most this many points (every `k`-th of each view).
    pub max_points: usize,
}

impl ResidualOptions {
    /// The fit's own gate and edge margin for a residual scale `sigma` (mm).
    pub fn for_sigma(sigma: f64) -> Self {
        let s = if sigma.is_finite() && sigma > 0.0 {
            sigma
        } else {
            0.02
        };
        ResidualOptions {
            gate: (6.0 * s).max(0.05),
            edge_margin: (5.0 * s).clamp(0.05, 0.3),
            max_points: 200_000,
        }
    }
}

const CHUNK: usize = 4096;

/// The residual points of views (`scan_to_cad`, points in the scan frame) against the
/// nominal surface `target` warped by `field`. Deterministic: chunks in order.
pub fn residual_points(
    target: &MeshDistance,
    edges: &SharpEdges,
    views: &[(Isometry3, &[Point3])],
    field: &(impl DisplacementField + ?Sized),
    opts: &ResidualOptions,
) -> Vec<ResidualPoint> {
    let total: usize = views.iter().map(|v| v.1.len()).sum();
    let step = total.div_ceil(opts.max_points.max(1)).max(1);
    let mut out = Vec::new();
    for (v, (pose, pts)) in views.iter().enumerate() {
        let picked: Vec<Point3> = pts.iter().step_by(step).copied().collect();
        let found: Vec<Vec<ResidualPoint>> = picked
            .par_chunks(CHUNK)
            .map(|chunk| {
                chunk
                    .iter()
                    .filter_map(|p| one_point(target, edges, pose, p, field, opts, v as u32))
                    .collect()
            })
            .collect();
        out.extend(found.into_iter().flatten());
    }
    out
}

fn one_point(
    target: &MeshDistance,
    edges: &SharpEdges,
    pose: &Isometry3,
    p: &Point3,
    field: &(impl DisplacementField + ?Sized),
    opts: &ResidualOptions,
    view: u32,
) -> Option<ResidualPoint> {
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    let q = pose * p;
    let pulled = q - field.displacement(&q);
    let c = target.closest(&pulled);
    if (pulled - c.point).norm() > opts.gate || edges.distance(&c.point) < opts.edge_margin {
        return None;
    }
    let u = field.displacement(&c.point);
    let ju = field.displacement_jacobian(&c.point);
    let normal = warped_normal(&c.normal, &ju);
    Some(ResidualPoint {
        view,
        q,
        foot: c.point,
        face_normal: c.normal,
        normal,
        deviation: c.normal.dot(&(q - c.point)),
        residual: normal.dot(&(q - c.point - u)),
    })
}

/// `(I + ∇u)^{−T} n`, normalised (the fit's rule).
fn warped_normal(n: &Vector3, grad_u: &Matrix3) -> Vector3 {
    match (Matrix3::identity() + grad_u).try_inverse() {
        Some(inv) => {
            let w = inv.transpose() * n;
            let len = w.norm();
            if len > 0.0 && len.is_finite() {
                w / len
            } else {
                *n
            }
        }
        None => *n,
    }
}
