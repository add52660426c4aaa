//! The scanner's noise, estimated from the scan alone (no model): local plane fits on a
//! k-d tree (kiddo). CAD frame, mm.
//!
//! For a query point, its `k` nearest neighbours (itself included) are fitted by a plane
//! (principal axes of their scatter). With Gaussian noise of σ along the normal, the sum of
//! squared plane distances is `σ² χ²(k − 3)`, so `s² = k λ_min / (k − 3)` estimates σ²
//! (`λ_min` the smallest eigenvalue of the neighbourhood's covariance). Neighbourhoods
//! across an edge or with an outlier give larger values: the *median* of `s²` over many
//! neighbourhoods, divided by the median of `χ²(ν)/ν` (Wilson–Hilferty:
//! `(1 − 2/(9ν))³`), is robust to them. Line-like neighbourhoods (one scan line: the plane
//! could turn about it and hide noise) are skipped. What it measures is the noise *along
//! the surface normal* — what a residual against the surface sees (a laser's noise along its
//! ray times the cosine of the incidence).
//!
//! Per face axis (the neighbourhood's normal closest to X, Y or Z; a fitted plane's normal
//! has no sign, so both faces of an axis share it) there is a value of its own: faces
//! scanned at grazing incidence are quieter along their normal.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, SymmetricEigen};
use rayon::prelude::*;

use crate::geometry::{Point3, Vector3};

/// Neighbours per plane fit (the point itself included).
pub const NEIGHBOURS: usize = 24;
/// At most this many neighbourhoods are fitted (evenly spread over the points).
pub const MAX_QUERIES: usize = 40_000;

/// The noise of a scan along the surface normal, mm.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseEstimate {
    /// Over all neighbourhoods.
    pub sigma: f64,
    /// Per face direction −X, +X, −Y, +Y, −Z, +Z (CAD frame; both faces of an axis share
    /// the axis' value), where at least [`MIN_PER_FACE`] neighbourhoods were fitted.
    pub by_face: [Option<f64>; 6],
    /// Neighbourhoods fitted.
    pub neighbourhoods: usize,
}

/// Neighbourhoods a face direction needs for a value of its own.
pub const MIN_PER_FACE: usize = 50;

impl NoiseEstimate {
    /// The noise for a face direction, or the overall value.
    pub fn for_face(&self, face: usize) -> f64 {
        self.by_face
            .get(face)
            .copied()
            .flatten()
            .unwrap_or(self.sigma)
    }
}

/// The face direction (0…5: −X, +X, −Y, +Y, −Z, +Z) a normal points along most.
pub fn face_of(n: &Vector3) -> usize {
    let a = (0..3)
        .max_by(|&i, &j| n[i].abs().total_cmp(&n[j].abs()))
        .unwrap_or(2);
    2 * a + usize::from(n[a] > 0.0)
}

/// Why the noise cannot be estimated.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum NoiseError {
    #[error("noise estimate: {0} points are too few for plane fits of {NEIGHBOURS} neighbours")]
    TooFew(usize),
    #[error("noise estimate: the k-d tree could not be built: {0}")]
    Tree(String),
    #[error("noise estimate: no neighbourhood was planar (is the scan a surface?)")]
    NoPlanes,
}

/// Median of a non-empty list (sorted copy).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Estimates the noise along the normal of one or more views' points (each view its own
/// cloud: neighbours never mix views). Points in the CAD frame for the per-face values; the
/// overall value does not depend on the frame. Deterministic: queries are every `step`-th
/// point, fitted in parallel and collected in order.
pub fn estimate_noise(views: &[Vec<Point3>]) -> Result<NoiseEstimate, NoiseError> {
    let total: usize = views.iter().map(Vec::len).sum();
    if total < 4 * NEIGHBOURS {
        return Err(NoiseError::TooFew(total));
    }
    let step = total.div_ceil(MAX_QUERIES).max(1);
    let mut fits: Vec<(f64, usize)> = Vec::new();
    for pts in views {
        if pts.len() < NEIGHBOURS {
            continue;
        }
        let coords: Vec<[f64; 3]> = pts
            .iter()
            .map(|p| [p.x, p.y, p.z])
            .filter(|c| c.iter().all(|v| v.is_finite()))
            .collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords)
            .map_err(|e| NoiseError::Tree(e.to_string()))?;
        let k = NonZeroUsize::new(NEIGHBOURS).ok_or(NoiseError::TooFew(0))?;
        let queries: Vec<usize> = (0..coords.len()).step_by(step).collect();
        let found: Vec<Option<(f64, usize)>> = queries
            .par_iter()
            .map(|&i| {
                let nn = tree
                    .query(&coords[i])
                    .nearest_n::<SquaredEuclidean<f64>>(k)
                    .execute();
                let nbrs: Vec<[f64; 3]> = nn.iter().map(|n| coords[n.item as usize]).collect();
                plane_fit(&nbrs)
            })
            .collect();
        fits.extend(found.into_iter().flatten());
    }
    if fits.is_empty() {
        return Err(NoiseError::NoPlanes);
    }
    let nu = (NEIGHBOURS - 3) as f64;
    let median_ratio = (1.0 - 2.0 / (9.0 * nu)).powi(3);
    let sigma_of = |v: &mut Vec<f64>| (median(v) / median_ratio).sqrt();
    let mut all: Vec<f64> = fits.iter().map(|f| f.0).collect();
    let sigma = sigma_of(&mut all);
    // a neighbourhood's normal has no sign: per axis, the same value for both faces
    let by_axis: [Option<f64>; 3] = std::array::from_fn(|axis| {
        let mut v: Vec<f64> = fits
            .iter()
            .filter(|f| f.1 / 2 == axis)
            .map(|f| f.0)
            .collect();
        (v.len() >= MIN_PER_FACE).then(|| sigma_of(&mut v))
    });
    let by_face = std::array::from_fn(|face| by_axis[face / 2]);
    Ok(NoiseEstimate {
        sigma,
        by_face,
        neighbourhoods: fits.len(),
    })
}

/// `s² = k λ_min / (k − 3)` of a neighbourhood and the face direction of its normal; None
/// when the neighbourhood is line-like (the middle spread below 5 % of the largest).
fn plane_fit(nbrs: &[[f64; 3]]) -> Option<(f64, usize)> {
    let k = nbrs.len();
    if k < 4 {
        return None;
    }
    let mut mean = Vector3::zeros();
    for p in nbrs {
        mean += Vector3::new(p[0], p[1], p[2]);
    }
    mean /= k as f64;
    let mut cov = Matrix3::zeros();
    for p in nbrs {
        let d = Vector3::new(p[0], p[1], p[2]) - mean;
        cov += d * d.transpose();
    }
    cov /= k as f64;
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (lo, mid, hi) = (
        eig.eigenvalues[order[0]].max(0.0),
        eig.eigenvalues[order[1]],
        eig.eigenvalues[order[2]],
    );
    if hi.is_nan() || hi <= 0.0 || mid < 0.05 * hi {
        return None;
    }
    let normal = eig.eigenvectors.column(order[0]).into_owned();
    Some((k as f64 * lo / (k as f64 - 3.0), face_of(&normal)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Points on the six faces of a 40×30×20 box on a 0.25 mm grid with Gaussian noise of
    /// σ along each face's normal: the estimate is σ within 5 %, per face too.
    #[test]
    fn planted_normal_noise_is_recovered_on_a_box() {
        const SEED: u64 = 17;
        for sigma in [0.005, 0.015, 0.04] {
            let mut rng = ChaCha8Rng::seed_from_u64(SEED);
            let nd = Normal::new(0.0, sigma).unwrap();
            let size = [40.0, 30.0, 20.0];
            let mut pts = Vec::new();
            for axis in 0..3 {
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                for side in [0.0, size[axis]] {
                    let (na, nb) = ((size[a] / 0.25) as usize, (size[b] / 0.25) as usize);
                    for i in 0..na {
                        for j in 0..nb {
                            let mut p = [0.0; 3];
                            p[axis] = side + nd.sample(&mut rng);
                            p[a] = (i as f64 + 0.5) * 0.25 + rng.random_range(-0.05..0.05);
                            p[b] = (j as f64 + 0.5) * 0.25 + rng.random_range(-0.05..0.05);
                            pts.push(Point3::new(p[0], p[1], p[2]));
                        }
                    }
                }
            }
            let est = estimate_noise(&[pts]).unwrap();
            let rel = est.sigma / sigma - 1.0;
            assert!(
                rel.abs() < 0.05,
                "seed {SEED}: σ {sigma} estimated {}",
                est.sigma
            );
            for (f, v) in est.by_face.iter().enumerate() {
                let v = v.expect("every face has neighbourhoods");
                assert!((v / sigma - 1.0).abs() < 0.08, "face {f}: σ {sigma} → {v}");
            }
        }
    }

    /// Outliers (5 %) and a scan line alone do not bias it; too few points are an error.
    #[test]
    fn outliers_do_not_bias_and_degenerate_input_is_an_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nd = Normal::new(0.0, 0.02).unwrap();
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..200 {
                let z = if rng.random_bool(0.05) {
                    rng.random_range(-2.0..2.0)
                } else {
                    nd.sample(&mut rng)
                };
                pts.push(Point3::new(i as f64 * 0.2, j as f64 * 0.2, z));
            }
        }
        let est = estimate_noise(&[pts]).unwrap();
        assert!((est.sigma / 0.02 - 1.0).abs() < 0.1, "{}", est.sigma);
        assert!(est.by_face[5].is_some() || est.by_face[4].is_some());
        let line: Vec<Point3> = (0..500)
            .map(|i| Point3::new(i as f64 * 0.1, 0.0, 0.0))
            .collect();
        assert_eq!(estimate_noise(&[line]), Err(NoiseError::NoPlanes));
        assert_eq!(
            estimate_noise(&[vec![Point3::origin(); 10]]),
            Err(NoiseError::TooFew(10))
        );
    }
}
