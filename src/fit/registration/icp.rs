//! A short robust ICP loop in the manner of Open3D's (scan frame → CAD frame, mm): closest
//! points on the mesh within a maximum distance, a point-to-plane Gauss–Newton step with
//! Huber weights on the MAD scale of the residuals, a result with fitness and inlier RMSE.
//!
//! The transform is `scan_to_cad: p_cad = R · p_scan + t`. Each step linearises the
//! rotation about the centroid of the moved points (well conditioned), and the normal
//! equations are summed over fixed chunks in order, so the result does not depend on the
//! thread count.

use nalgebra::{Matrix6, Translation3, UnitQuaternion, Vector6};
use rayon::prelude::*;

use crate::geometry::distance::{Closest, MeshDistance};
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// The surface point an ICP step pairs a query point with (surface frame, mm).
#[derive(Clone, Copy, Debug)]
pub struct SurfaceMatch {
    pub point: Point3,
    /// Unit normal there (either sign: the point-to-plane residual does not care).
    pub normal: Vector3,
    /// Distance of the query point from the surface, mm (what the gates compare).
    pub dist: f64,
    /// The mesh triangle the point lies on ([`NO_TRIANGLE`] on a sampled surface): where
    /// [`Surface::matches_near`] starts the next search.
    pub triangle: u32,
}

/// [`SurfaceMatch::triangle`] of a surface that has no triangles.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// What an ICP registers against: the exact mesh ([`MeshDistance`]) or a sampled stand-in
/// ([`super::sample::SampledSurface`], a k-d tree: the cheap one for coarse hypotheses).
pub trait Surface: Sync {
    /// The match of every query point, in order.
    fn matches(&self, points: &[Point3]) -> Vec<SurfaceMatch>;

    /// [`Surface::matches`] of points that moved a little since `previous` were found for
    /// them (one per point, in order): the same matches, perhaps found faster.
    fn matches_near(&self, points: &[Point3], previous: &[SurfaceMatch]) -> Vec<SurfaceMatch> {
        let _ = previous;
        self.matches(points)
    }
}

fn surface_matches(closest: &[Closest], points: &[Point3]) -> Vec<SurfaceMatch> {
    closest
        .iter()
        .zip(points)
        .map(|(c, p)| SurfaceMatch {
            point: c.point,
            normal: c.normal,
            dist: (p - c.point).norm(),
            triangle: c.triangle,
        })
        .collect()
}

impl Surface for MeshDistance {
    fn matches(&self, points: &[Point3]) -> Vec<SurfaceMatch> {
        surface_matches(&self.closest_batch(points), points)
    }

    /// The previous triangles bound each search ([`MeshDistance::closest_near`]).
    fn matches_near(&self, points: &[Point3], previous: &[SurfaceMatch]) -> Vec<SurfaceMatch> {
        if previous.len() != points.len() {
            return self.matches(points);
        }
        let hints: Vec<u32> = previous.iter().map(|m| m.triangle).collect();
        surface_matches(&self.closest_batch_near(points, &hints), points)
    }
}

/// The `q`-quantile of `values` (reorders them; [`crate::stats`]' definition), 0 when there
/// is none (empty, or all NaN).
pub(crate) fn quantile(values: &mut [f64], q: f64) -> f64 {
    crate::stats::quantile_in_place(values, q).unwrap_or(0.0)
}

/// Convergence criteria and limits of [`icp_point_to_plane`].
#[derive(Clone, Copy, Debug)]
pub struct IcpOptions {
    /// Correspondences farther than this (mm) are ignored.
    pub max_correspondence_distance: f64,
    pub max_iterations: usize,
    /// Stop when an iteration moves every point of the part by less than this (mm).
    pub motion_tolerance: f64,
    /// Stop, too, when an iteration moves every point by less than this share of the
    /// pose's own precision, `σ/√n` (σ the robust residual scale, n the matched points; 0 =
    /// off). On a scanned reference (a tessellated, noisy surface) the closest points hop
    /// between triangles and the steps never fall below [`Self::motion_tolerance`]: they
    /// wander at the level of the noise's precision, a step that changes nothing the data
    /// can tell.
    pub precision_share: f64,
    /// Huber threshold in units of the robust residual scale (0 = plain least squares).
    pub huber_k: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            max_correspondence_distance: 3.0,
            max_iterations: 40,
            motion_tolerance: 1e-5,
            precision_share: 0.0,
            huber_k: 1.345,
        }
    }
}

/// The outcome of an ICP run, as Open3D reports it.
#[derive(Clone, Copy, Debug)]
pub struct IcpResult {
    pub scan_to_cad: Isometry3,
    /// Fraction of points with a correspondence within the maximum distance.
    pub fitness: f64,
    /// RMS distance (mm) of those correspondences.
    pub inlier_rmse: f64,
    /// Robust cost per point: mean of min(d², 0.2²) (mm²), used to rank candidates.
    pub trimmed_cost: f64,
    pub iterations: usize,
    pub converged: bool,
}

const CHUNK: usize = 4096;

/// Robust point-to-plane ICP of scan points (scanner frame) against the nominal surface.
pub fn icp_point_to_plane<S: Surface + ?Sized>(
    points: &[Point3],
    target: &S,
    init: &Isometry3,
    opts: &IcpOptions,
) -> IcpResult {
    let mut pose = *init;
    // rotate about the scan's centroid in the CAD frame (well conditioned)
    let mut iterations = 0;
    let mut converged = false;
    let radius = {
        let bb = Cuboid::bounding(points)
            .map(|b| b.diagonal())
            .unwrap_or(1.0);
        0.5 * bb
    };
    // each iteration's matches start the next one's searches (the same matches, faster)
    let mut previous: Vec<SurfaceMatch> = Vec::new();
    for it in 0..opts.max_iterations {
        iterations = it + 1;
        let q: Vec<Point3> = points.par_iter().map(|p| pose * p).collect();
        let centre = mean_point(&q);
        let corr = target.matches_near(&q, &previous);
        let mut abs_r: Vec<f64> = corr
            .iter()
            .zip(&q)
            .filter(|(c, _)| c.dist <= opts.max_correspondence_distance)
            .map(|(c, p)| c.normal.dot(&(p - c.point)).abs())
            .collect();
        if abs_r.len() < 6 {
            break;
        }
        let sigma = (1.4826 * quantile(&mut abs_r, 0.5)).max(1e-5);
        let k = opts.huber_k * sigma;
        let partial: Vec<(Matrix6<f64>, Vector6<f64>)> = q
            .par_chunks(CHUNK)
            .zip(corr.par_chunks(CHUNK))
            .map(|(qs, cs)| {
                let mut a = Matrix6::zeros();
                let mut b = Vector6::zeros();
                for (p, c) in qs.iter().zip(cs) {
                    if c.dist > opts.max_correspondence_distance {
                        continue;
                    }
                    let n = c.normal;
                    let r = n.dot(&(p - c.point));
                    let w = if opts.huber_k > 0.0 && r.abs() > k {
                        k / r.abs()
                    } else {
                        1.0
                    };
                    let arm = (p - centre).cross(&n);
                    let j = Vector6::new(arm.x, arm.y, arm.z, n.x, n.y, n.z);
                    a += j * j.transpose() * w;
                    b += j * (w * r);
                }
                (a, b)
            })
            .collect();
        previous = corr;
        let (mut a, mut b) = (Matrix6::zeros(), Vector6::zeros());
        for (pa, pb) in partial {
            a += pa;
            b += pb;
        }
        for i in 0..6 {
            a[(i, i)] += 1e-12 * (1.0 + a[(i, i)]);
        }
        let Some(x) = a.cholesky().map(|ch| ch.solve(&(-b))) else {
            break;
        };
        let omega = Vector3::new(x[0], x[1], x[2]);
        let delta = Vector3::new(x[3], x[4], x[5]);
        pose = increment(&centre, &omega, &delta) * pose;
        let precision = opts.precision_share * sigma / (abs_r.len() as f64).sqrt();
        if omega.norm() * radius + delta.norm() < opts.motion_tolerance.max(precision) {
            converged = true;
            break;
        }
    }
    let q: Vec<Point3> = points.par_iter().map(|p| pose * p).collect();
    let corr = target.matches_near(&q, &previous);
    let (mut n_in, mut sum_sq, mut trimmed) = (0usize, 0.0, 0.0);
    for c in &corr {
        let d = c.dist;
        if d <= opts.max_correspondence_distance {
            n_in += 1;
            sum_sq += d * d;
        }
        trimmed += (d * d).min(0.04);
    }
    let n = points.len().max(1) as f64;
    IcpResult {
        scan_to_cad: pose,
        fitness: n_in as f64 / n,
        inlier_rmse: if n_in > 0 {
            (sum_sq / n_in as f64).sqrt()
        } else {
            f64::INFINITY
        },
        trimmed_cost: trimmed / n,
        iterations,
        converged,
    }
}

/// The rigid motion `x ↦ c + R(ω)(x − c) + δ` (CAD frame): a rotation by the vector `ω`
/// about `c`, then a shift `δ`.
pub fn increment(c: &Point3, omega: &Vector3, delta: &Vector3) -> Isometry3 {
    let r = UnitQuaternion::from_scaled_axis(*omega);
    let t = c.coords + delta - r * c.coords;
    Isometry3::from_parts(Translation3::from(t), r)
}

pub fn mean_point(points: &[Point3]) -> Point3 {
    let n = points.len().max(1) as f64;
    let mut s = Vector3::zeros();
    for p in points {
        s += p.coords;
    }
    Point3::from(s / n)
}

/// Every `k`-th point, so that at most `max` remain (deterministic).
pub fn subsample(points: &[Point3], max: usize) -> Vec<Point3> {
    if points.len() <= max {
        return points.to_vec();
    }
    let k = points.len().div_ceil(max);
    points.iter().step_by(k).copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::registration::verify::pose_distance;
    use crate::geometry::mesh::TriMesh;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const AXES: [f64; 3] = [40.0, 25.0, 15.0];

    /// The ellipsoid `AXES` at latitude θ, longitude φ, and its outward normal.
    fn on_ellipsoid(theta: f64, phi: f64) -> (Point3, Vector3) {
        let u = Vector3::new(
            theta.cos() * phi.cos(),
            theta.cos() * phi.sin(),
            theta.sin(),
        );
        let p = Point3::new(AXES[0] * u.x, AXES[1] * u.y, AXES[2] * u.z);
        let n = Vector3::new(u.x / AXES[0], u.y / AXES[1], u.z / AXES[2]).normalize();
        (p, n)
    }

    /// A coarse latitude–longitude tessellation of the ellipsoid's upper half, open at the pole: a reference
    /// whose facets lie up to a few tenths of a millimetre inside the true surface.
    fn ellipsoid_mesh(rings: usize, sectors: usize) -> TriMesh {
        let mut v = Vec::new();
        for i in 0..=rings {
            let theta = std::f64::consts::FRAC_PI_2 * i as f64 / (rings + 1) as f64;
            for j in 0..sectors {
                let phi = std::f64::consts::TAU * j as f64 / sectors as f64;
                v.push(on_ellipsoid(theta, phi).0);
            }
        }
        let mut t = Vec::new();
        let id = |i: usize, j: usize| (i * sectors + j % sectors) as u32;
        for i in 0..rings {
            for j in 0..sectors {
                t.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                t.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        TriMesh::new(v, t).unwrap()
    }

    /// On a tessellated reference the plain loop never meets its 10⁻⁵ mm tolerance (the
    /// closest points hop between facets); stopping at half the pose's precision σ/√n ends
    /// it after ten steps, on a pose within that precision of the forty-step one (measured
    /// 1.1e-4 against 3.5e-4 mm); both sit 0.04 mm off the truth, the facets' bias, which no
    /// further step removes.
    #[test]
    fn the_precision_stop_ends_the_wander_on_a_tessellated_reference() {
        const SEED: u64 = 7;
        const SIGMA: f64 = 0.05;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let noise = Normal::new(0.0, SIGMA).unwrap();
        let mesh = ellipsoid_mesh(16, 48);
        let target = MeshDistance::new(&mesh).unwrap();
        let truth = Isometry3::from_parts(
            Translation3::new(3.0, -2.0, 1.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.1, 0.3)),
        );
        // a partial view: the upper cap, seen from above, in the scanner frame
        let points: Vec<Point3> = (0..20_000)
            .map(|_| {
                let theta = rng.random_range(0.35..1.4);
                let phi = rng.random_range(0.0..std::f64::consts::TAU);
                let (p, n) = on_ellipsoid(theta, phi);
                truth.inverse() * (p + n * noise.sample(&mut rng))
            })
            .collect();
        let init = Isometry3::from_parts(
            Translation3::new(0.3, 0.2, -0.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.008, 0.0)),
        ) * truth;
        let plain = icp_point_to_plane(&points, &target, &init, &IcpOptions::default());
        let opts = IcpOptions {
            precision_share: 0.5,
            ..IcpOptions::default()
        };
        let early = icp_point_to_plane(&points, &target, &init, &opts);
        let precision = SIGMA / (points.len() as f64).sqrt();
        let b = mesh.bounding_box();
        let apart = pose_distance(&early.scan_to_cad, &plain.scan_to_cad, &b);
        let off = pose_distance(&early.scan_to_cad, &truth, &b);
        eprintln!(
            "seed {SEED}: plain {} iterations (converged {}), early {} (converged {}); apart {apart:.2e} mm, off the truth {off:.2e} mm, precision {precision:.2e} mm",
            plain.iterations, plain.converged, early.iterations, early.converged
        );
        assert!(!plain.converged && plain.iterations == 40);
        assert!(early.converged && early.iterations < 15);
        assert!(apart < precision, "{apart} mm apart");
        assert!(off < 0.1, "{off} mm off the truth");
    }
}
