//! The chordal-error estimate of one triangle under the point map (see the module doc of
//! [`crate::geometry::refine`]), and the edges it asks to split.

use super::table::longest_edge;
use super::{PointMap, RefineOptions, MAX_STEPS};
use crate::error::ModelError;
use crate::geometry::{Point3, Vector3};

/// The error estimate of one triangle and the edges it wants split.
pub(super) struct TriangleEval {
    pub(super) marks: [bool; 3],
    pub(super) error: f64,
    pub(super) evaluations: usize,
}

/// Estimates the chordal error of `tri` (see the module doc). `mids[i]` is the mapped
/// midpoint of edge `i` where already known.
pub(super) fn evaluate(
    tri: &[u32; 3],
    nominal: &[Point3],
    mapped: &[Point3],
    mids: &[Option<Point3>; 3],
    map: &impl PointMap,
    opts: &RefineOptions,
    spacing: f64,
) -> Result<TriangleEval, ModelError> {
    let x: [Point3; 3] = std::array::from_fn(|i| nominal[tri[i] as usize]);
    let y: [Point3; 3] = std::array::from_fn(|i| mapped[tri[i] as usize]);
    let normal = (y[1] - y[0]).cross(&(y[2] - y[0]));
    let longest = (0..3)
        .map(|i| (x[(i + 1) % 3] - x[i]).norm())
        .fold(0.0, f64::max);
    let splittable = longest >= opts.min_edge;
    let nn = normal.norm();
    if !(nn > 0.0 && nn.is_finite()) {
        // the map collapsed this triangle: split it if it can be, else the mesh check reports it
        return Ok(TriangleEval {
            marks: [splittable; 3],
            error: f64::INFINITY,
            evaluations: 0,
        });
    }
    let n_hat: Vector3 = normal / nn;
    let steps = if longest / spacing > MAX_STEPS as f64 {
        MAX_STEPS
    } else {
        (2 * ((longest / (2.0 * spacing)).ceil() as usize)).clamp(2, MAX_STEPS)
    };
    let mut evaluations = 0;
    let mut err_at = |w: [f64; 3]| -> Result<f64, ModelError> {
        let p = Point3::from(x[0].coords * w[0] + x[1].coords * w[1] + x[2].coords * w[2]);
        let lin = y[0].coords * w[0] + y[1].coords * w[1] + y[2].coords * w[2];
        evaluations += 1;
        Ok(n_hat.dot(&(map.sample_point(&p)?.coords - lin)))
    };
    let mut edge_err = [0.0f64; 3];
    // signed error at each edge midpoint
    let mut mid_err = [0.0f64; 3];
    for (i, e_err) in edge_err.iter_mut().enumerate() {
        let (ia, ib) = (i, (i + 1) % 3);
        for s in 1..steps {
            let err = if 2 * s == steps {
                let e = match mids[i] {
                    Some(m) => {
                        let lin = (y[ia].coords + y[ib].coords) * 0.5;
                        n_hat.dot(&(m.coords - lin))
                    }
                    None => err_at(edge_weights(ia, ib, 0.5))?,
                };
                mid_err[i] = e;
                e
            } else {
                err_at(edge_weights(ia, ib, s as f64 / steps as f64))?
            };
            *e_err = e_err.max(err.abs());
        }
    }
    let mut interior = 0.0f64;
    if steps == 2 && longest <= spacing {
        // For a map that is quadratic over the triangle, the interpolation error at
        // barycentric w is −Σ_{i<j} wᵢwⱼ Q_ij, so the centroid error is 4/9 of the sum of the
        // three (signed) edge-midpoint errors: no evaluation needed on a small triangle.
        interior = (4.0 / 9.0) * (mid_err[0] + mid_err[1] + mid_err[2]).abs();
    } else if steps == 2 {
        interior = err_at([1.0 / 3.0; 3])?.abs();
    } else {
        let inv = 1.0 / steps as f64;
        for i in 1..steps {
            for j in 1..(steps - i) {
                let (w1, w2) = (j as f64 * inv, i as f64 * inv);
                interior = interior.max(err_at([1.0 - w1 - w2, w1, w2])?.abs());
            }
        }
    }
    let error = interior.max(edge_err[0]).max(edge_err[1]).max(edge_err[2]);
    let mut marks = [false; 3];
    if splittable && error > opts.tolerance {
        for i in 0..3 {
            marks[i] = edge_err[i] > opts.tolerance;
        }
        if !marks.iter().any(|m| *m) {
            marks[longest_edge(&[0, 1, 2], &x)] = true;
        }
    }
    Ok(TriangleEval {
        marks,
        error,
        evaluations,
    })
}

/// Barycentric weights of the point `t` of the way from corner `a` to corner `b`.
fn edge_weights(a: usize, b: usize, t: f64) -> [f64; 3] {
    let mut w = [0.0; 3];
    w[a] = 1.0 - t;
    w[b] = t;
    w
}
