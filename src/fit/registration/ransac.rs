//! Robust estimation of `scan_to_cad` from putative correspondences: RANSAC over minimal
//! samples of three, with the edge-length pre-check of Buch et al. (2013) and the pose of
//! each sample by Kabsch / Umeyama (the SVD of the cross-covariance).
//!
//! A rigid motion keeps distances, so three correspondences `(sᵢ, cᵢ)` whose pairwise
//! distances disagree (`| |sᵢ − sⱼ| − |cᵢ − cⱼ| | > tol · max`) cannot all be right and are
//! skipped before any pose is computed; that rejects almost all wrong samples for the price of
//! three distances. A surviving sample's pose is scored by the number of correspondences it
//! carries within `inlier_distance`, then re-estimated on those inliers.
//!
//! Deterministic and independent of the thread count: the iterations run in fixed chunks,
//! chunk `k` drawing from ChaCha8 stream `k` of the seed, and the chunks' best hypotheses
//! are merged in chunk order.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::correspond::Correspondence;
use crate::geometry::{Isometry3, Point3, Vector3};

/// Options of [`ransac`].
#[derive(Clone, Copy, Debug)]
pub struct RansacOptions {
    pub iterations: usize,
    /// A correspondence is an inlier of a pose when `|T s − c| ≤` this (mm).
    pub inlier_distance: f64,
    /// Relative tolerance of the edge-length check.
    pub edge_tolerance: f64,
    /// Shortest edge of a sample (mm): shorter ones fix the rotation badly.
    pub min_edge: f64,
    /// How many distinct hypotheses to return.
    pub keep: usize,
    pub seed: u64,
}

/// A pose hypothesis with the number of correspondences it explains.
#[derive(Clone, Copy, Debug)]
pub struct Hypothesis {
    pub scan_to_cad: Isometry3,
    pub inliers: usize,
}

const CHUNK: usize = 512;

/// The least-squares rigid motion `dst ≈ R src + t` (Kabsch), None for fewer than three
/// pairs or a degenerate (collinear) set.
pub fn kabsch(src: &[Point3], dst: &[Point3]) -> Option<Isometry3> {
    let n = src.len().min(dst.len());
    if n < 3 {
        return None;
    }
    let cs = src[..n].iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let cd = dst[..n].iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let mut h = Matrix3::zeros();
    for (s, d) in src[..n].iter().zip(&dst[..n]) {
        h += (s.coords - cs) * (d.coords - cd).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let sv = svd.singular_values;
    let floor = 1e-9 * sv[0].max(1e-300);
    if sv[1].is_nan() || sv[1] <= floor {
        return None;
    }
    let v = vt.transpose();
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = v * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cd - rot * cs;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

fn edges_agree(s: [&Point3; 3], c: [&Point3; 3], opts: &RansacOptions) -> bool {
    for (i, j) in [(0, 1), (1, 2), (0, 2)] {
        let ds = (s[i] - s[j]).norm();
        let dc = (c[i] - c[j]).norm();
        if ds.min(dc) < opts.min_edge || (ds - dc).abs() > opts.edge_tolerance * ds.max(dc) {
            return false;
        }
    }
    true
}

fn inliers_of(
    pose: &Isometry3,
    scan: &[Point3],
    reference: &[Point3],
    pool: &[Correspondence],
    dist: f64,
) -> Vec<usize> {
    let d2 = dist * dist;
    pool.iter()
        .enumerate()
        .filter(|(_, c)| (pose * scan[c.scan] - reference[c.reference]).norm_squared() <= d2)
        .map(|(i, _)| i)
        .collect()
}

/// Whether two poses map the scan's samples to about the same places (rotation within
/// 5°, shift of the centroid within `dist`).
fn similar(a: &Isometry3, b: &Isometry3, centre: &Point3, dist: f64) -> bool {
    a.rotation.angle_to(&b.rotation) < 5f64.to_radians() && (a * centre - b * centre).norm() < dist
}

/// The best distinct hypotheses (most inliers first) from `corr` between `scan` (scan frame)
/// and `reference` (CAD frame) samples. Empty when no sample survives the checks.
pub fn ransac(
    scan: &[Point3],
    reference: &[Point3],
    corr: &[Correspondence],
    opts: &RansacOptions,
) -> Vec<Hypothesis> {
    let mutual: Vec<Correspondence> = corr.iter().copied().filter(|c| c.mutual).collect();
    let pool: &[Correspondence] = if mutual.len() >= 12 { &mutual } else { corr };
    if pool.len() < 3 {
        return vec![];
    }
    let chunks = opts.iterations.div_ceil(CHUNK);
    let per_chunk: Vec<Vec<(usize, Isometry3)>> = (0..chunks)
        .into_par_iter()
        .map(|k| {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
            rng.set_stream(k as u64);
            let mut found = Vec::new();
            for _ in 0..CHUNK {
                let i = rng.random_range(0..pool.len());
                let j = rng.random_range(0..pool.len());
                let l = rng.random_range(0..pool.len());
                if i == j || j == l || i == l {
                    continue;
                }
                let s = [pool[i], pool[j], pool[l]].map(|c| scan[c.scan]);
                let c = [pool[i], pool[j], pool[l]].map(|c| reference[c.reference]);
                if !edges_agree([&s[0], &s[1], &s[2]], [&c[0], &c[1], &c[2]], opts) {
                    continue;
                }
                let Some(pose) = kabsch(&s, &c) else {
                    continue;
                };
                let n = inliers_of(&pose, scan, reference, pool, opts.inlier_distance).len();
                found.push((n, pose));
            }
            // the chunk's best few, most inliers first (stable: draw order among equals)
            found.sort_by_key(|x| std::cmp::Reverse(x.0));
            found.truncate(4 * opts.keep);
            found
        })
        .collect();
    let mut all: Vec<(usize, Isometry3)> = per_chunk.into_iter().flatten().collect();
    all.sort_by_key(|x| std::cmp::Reverse(x.0));
    let centre = Point3::from(
        scan.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / scan.len().max(1) as f64,
    );
    let mut out: Vec<Hypothesis> = Vec::new();
    for (n, pose) in all {
        if n < 3 {
            break;
        }
        // re-estimated on its inliers
        let idx = inliers_of(&pose, scan, reference, pool, opts.inlier_distance);
        let s: Vec<Point3> = idx.iter().map(|&i| scan[pool[i].scan]).collect();
        let c: Vec<Point3> = idx.iter().map(|&i| reference[pool[i].reference]).collect();
        let refined = kabsch(&s, &c).unwrap_or(pose);
        if out.iter().any(|h| {
            similar(
                &h.scan_to_cad,
                &refined,
                &centre,
                2.0 * opts.inlier_distance,
            )
        }) {
            continue;
        }
        out.push(Hypothesis {
            scan_to_cad: refined,
            inliers: n,
        });
        if out.len() >= opts.keep {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, UnitSphere};

    fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3 {
        let axis: [f64; 3] = UnitSphere.sample(rng);
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        Isometry3::from_parts(
            Translation3::new(rng.random_range(-50.0..50.0), 3.0, -20.0),
            UnitQuaternion::from_scaled_axis(Vector3::from(axis) * angle),
        )
    }

    #[test]
    fn kabsch_recovers_a_planted_motion_exactly() {
        const SEED: u64 = 31;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        for _ in 0..20 {
            let truth = random_pose(&mut rng);
            let src: Vec<Point3> = (0..10)
                .map(|_| Point3::new(rng.random(), rng.random(), rng.random()) * 30.0)
                .collect();
            let dst: Vec<Point3> = src.iter().map(|p| truth * p).collect();
            let got = kabsch(&src, &dst).unwrap();
            assert!(got.rotation.angle_to(&truth.rotation) < 1e-9, "seed {SEED}");
            assert!((got.translation.vector - truth.translation.vector).norm() < 1e-8);
        }
        let line: Vec<Point3> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(kabsch(&line, &line).is_none());
    }

    /// 70 % of the correspondences are wrong (random reference samples): RANSAC's best
    /// hypothesis is the planted pose, and the same seed gives the same answer.
    #[test]
    fn ransac_finds_the_planted_pose_among_outliers() {
        const SEED: u64 = 32;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let truth = random_pose(&mut rng);
        let reference: Vec<Point3> = (0..1000)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random()) * 60.0)
            .collect();
        let inv = truth.inverse();
        let scan: Vec<Point3> = reference.iter().map(|p| inv * p).collect();
        let corr: Vec<Correspondence> = (0..400)
            .map(|s| Correspondence {
                scan: s,
                reference: if rng.random::<f64>() < 0.3 {
                    s
                } else {
                    rng.random_range(0..1000)
                },
                dist_sq: 0.0,
                mutual: true,
            })
            .collect();
        let opts = RansacOptions {
            iterations: 4000,
            inlier_distance: 0.5,
            edge_tolerance: 0.05,
            min_edge: 2.0,
            keep: 3,
            seed: SEED,
        };
        let h = ransac(&scan, &reference, &corr, &opts);
        assert!(!h.is_empty(), "seed {SEED}");
        let best = h[0].scan_to_cad;
        assert!(
            best.rotation.angle_to(&truth.rotation) < 1e-6,
            "seed {SEED}"
        );
        assert!((best.translation.vector - truth.translation.vector).norm() < 1e-5);
        assert!(h[0].inliers >= 100, "seed {SEED}: {}", h[0].inliers);
        let again = ransac(&scan, &reference, &corr, &opts);
        assert_eq!(again[0].scan_to_cad, best);
    }
}
