//! Registration of a scan (scanner frame) to the nominal CAD (CAD frame), mm.
//!
//! * [`footprint`] — the scan's trimmed, minimum-area bounding rectangle in the scanner's XY
//!   plane: the part lies about upright (or upside down) on the scanner's table, turned by
//!   any angle about Z.
//! * [`check_scale`] — a scan in inches, or of another part, is an error with a hint.
//! * [`coarse_candidates`] — the poses that align the footprint with the CAD's, one for each
//!   symmetry of a box (turned 180° about Z; 90° too for a square footprint) and upright or
//!   upside down (turned 180° about X).
//! * [`icp_point_to_plane`] — a short robust ICP loop in the manner of Open3D's: closest
//!   points on the mesh within a maximum distance, a point-to-plane Gauss–Newton step with
//!   Huber weights, a result with fitness and inlier RMSE.
//!
//! The transform found is always `scan_to_cad: p_cad = R · p_scan + t`. A plain ICP against
//! the nominal surface leans the part to hide its warpage; the fit (`crate::fitting`) refines
//! these poses jointly with the effect parameters.

use nalgebra::{Matrix6, Rotation3, Translation3, UnitQuaternion, Vector6};
use rayon::prelude::*;

use crate::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// Registration errors: the scan cannot be placed on this CAD.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RegistrationError {
    #[error("scan has only {0} points; at least {1} are needed to register it")]
    TooFewPoints(usize, usize),
    #[error("scan footprint is {scan_l:.3} × {scan_w:.3} but the CAD is {cad_l:.1} × {cad_w:.1} mm: every length is about 25.4× too small — the scan looks like inches; convert it to millimetres (multiply by 25.4)")]
    Inches {
        scan_l: f64,
        scan_w: f64,
        cad_l: f64,
        cad_w: f64,
    },
    #[error("scan footprint is {scan_l:.1} × {scan_w:.1} mm but the CAD is {cad_l:.1} × {cad_w:.1} mm: the scan is not of this part (wrong part, or wrong units)")]
    WrongPart {
        scan_l: f64,
        scan_w: f64,
        cad_l: f64,
        cad_w: f64,
    },
    #[error("the scan does not fit the CAD: only {fitness_pct:.1} % of its points lie within {max_distance} mm of the surface after registration (wrong part?)")]
    NoFit { fitness_pct: f64, max_distance: f64 },
}

/// The trimmed minimum-area rectangle of the scan's XY projection.
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    /// Direction (rad, scanner frame) of the rectangle's long side.
    pub yaw: f64,
    /// Centre in the scanner's XY.
    pub center: [f64; 2],
    /// Long and short side, mm.
    pub extent: [f64; 2],
}

/// Fraction trimmed at each end when measuring extents: outliers float around the part, and a
/// scanner spreads them over its whole field, so up to about 2 % of the points (1.4 % beyond
/// each side of a long part turned across the field) lie outside it.
const TRIM: f64 = 0.025;

fn quantile(values: &mut [f64], q: f64) -> f64 {
    let n = values.len();
    let k = ((q * (n - 1) as f64).round() as usize).min(n - 1);
    let (_, v, _) = values.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *v
}

fn trimmed_range(values: &mut [f64]) -> (f64, f64) {
    (quantile(values, TRIM), quantile(values, 1.0 - TRIM))
}

/// Extent along the rotated axes `(cos a, sin a)` and `(−sin a, cos a)`.
fn rect_at(points: &[Point3], a: f64, buf: &mut (Vec<f64>, Vec<f64>)) -> ([f64; 2], [f64; 2]) {
    let (s, c) = a.sin_cos();
    buf.0.clear();
    buf.1.clear();
    for p in points {
        buf.0.push(c * p.x + s * p.y);
        buf.1.push(-s * p.x + c * p.y);
    }
    let (u0, u1) = trimmed_range(&mut buf.0);
    let (v0, v1) = trimmed_range(&mut buf.1);
    ([u1 - u0, v1 - v0], [0.5 * (u0 + u1), 0.5 * (v0 + v1)])
}

/// The footprint of a scan (scanner frame): a search over the yaw for the smallest trimmed
/// bounding rectangle, then a golden-section refinement.
pub fn footprint(points: &[Point3]) -> Footprint {
    let mut buf = (
        Vec::with_capacity(points.len()),
        Vec::with_capacity(points.len()),
    );
    let area = |a: f64, buf: &mut (Vec<f64>, Vec<f64>)| {
        let (e, _) = rect_at(points, a, buf);
        e[0] * e[1]
    };
    let step = 1.0f64.to_radians();
    let mut best = (f64::INFINITY, 0.0);
    for i in 0..90 {
        let a = i as f64 * step;
        let v = area(a, &mut buf);
        if v < best.0 {
            best = (v, a);
        }
    }
    // golden section on [a − step, a + step]
    let (mut lo, mut hi) = (best.1 - step, best.1 + step);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (area(x1, &mut buf), area(x2, &mut buf));
    for _ in 0..30 {
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = area(x1, &mut buf);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = area(x2, &mut buf);
        }
    }
    let mut a = 0.5 * (lo + hi);
    let (mut e, _) = rect_at(points, a, &mut buf);
    if e[0] < e[1] {
        a += std::f64::consts::FRAC_PI_2;
        e = [e[1], e[0]];
    }
    let (_, c_rot) = rect_at(points, a, &mut buf);
    // centre back in scanner XY
    let (s, c) = a.sin_cos();
    let center = [c * c_rot[0] - s * c_rot[1], s * c_rot[0] + c * c_rot[1]];
    Footprint {
        yaw: a,
        center,
        extent: e,
    }
}

/// The CAD's footprint: long and short side of its bounding box in XY, and whether its long
/// side is along X.
fn cad_footprint(cad: &Cuboid) -> ([f64; 2], bool) {
    let e = cad.extent();
    if e[0] >= e[1] {
        ([e[0], e[1]], true)
    } else {
        ([e[1], e[0]], false)
    }
}

/// Compares the scan's footprint with the CAD's. The scan covers the part's visible faces,
/// so its footprint matches the CAD's within a few per cent (trimming, warpage, tilt).
pub fn check_scale(fp: &Footprint, cad: &Cuboid) -> Result<(), RegistrationError> {
    let (ce, _) = cad_footprint(cad);
    let r = [fp.extent[0] / ce[0], fp.extent[1] / ce[1]];
    let near = |x: f64, target: f64| (x / target - 1.0).abs() < 0.15;
    let err = |inches: bool| {
        let (scan_l, scan_w, cad_l, cad_w) = (fp.extent[0], fp.extent[1], ce[0], ce[1]);
        if inches {
            RegistrationError::Inches {
                scan_l,
                scan_w,
                cad_l,
                cad_w,
            }
        } else {
            RegistrationError::WrongPart {
                scan_l,
                scan_w,
                cad_l,
                cad_w,
            }
        }
    };
    if near(r[0], 1.0) && near(r[1], 1.0) {
        Ok(())
    } else if near(r[0], 1.0 / 25.4) && near(r[1], 1.0 / 25.4) {
        Err(err(true))
    } else {
        Err(err(false))
    }
}

/// The coarse poses (`scan_to_cad`) that put the scan's footprint onto the CAD's: every
/// symmetric candidate of the box, upright and upside down. The fit decides among them.
pub fn coarse_candidates(points: &[Point3], fp: &Footprint, cad: &Cuboid) -> Vec<Isometry3> {
    let (ce, long_is_x) = cad_footprint(cad);
    let square = (ce[0] - ce[1]).abs() < 0.1 * ce[0];
    let turns: &[f64] = if square {
        &[0.0, 0.5, 1.0, 1.5]
    } else {
        &[0.0, 1.0]
    };
    let base = -fp.yaw
        + if long_is_x {
            0.0
        } else {
            std::f64::consts::FRAC_PI_2
        };
    let c = cad.center();
    let mut out = Vec::new();
    for flipped in [false, true] {
        for t in turns {
            let yaw =
                Rotation3::from_axis_angle(&Vector3::z_axis(), base + t * std::f64::consts::PI);
            let flip = if flipped {
                Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            } else {
                Rotation3::identity()
            };
            let rot = flip * yaw;
            // centre the footprint, and put the scan's top (seen by the scanner) on the
            // CAD's top, or on its bottom when the part lies upside down
            let mut zs: Vec<f64> = points.iter().map(|p| (rot * p).z).collect();
            let fc = rot * Point3::new(fp.center[0], fp.center[1], 0.0);
            let tz = if flipped {
                cad.min[2] - quantile(&mut zs, TRIM)
            } else {
                cad.max[2] - quantile(&mut zs, 1.0 - TRIM)
            };
            let t = Vector3::new(c.x - fc.x, c.y - fc.y, tz);
            out.push(Isometry3::from_parts(
                Translation3::from(t),
                UnitQuaternion::from_rotation_matrix(&rot),
            ));
        }
    }
    out
}

/// Convergence criteria and limits of [`icp_point_to_plane`].
#[derive(Clone, Copy, Debug)]
pub struct IcpOptions {
    /// Correspondences farther than this (mm) are ignored.
    pub max_correspondence_distance: f64,
    pub max_iterations: usize,
    /// Stop when an iteration moves every point of the part by less than this (mm).
    pub motion_tolerance: f64,
    /// Huber threshold in units of the robust residual scale (0 = plain least squares).
    pub huber_k: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            max_correspondence_distance: 3.0,
            max_iterations: 40,
            motion_tolerance: 1e-5,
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

/// Robust point-to-plane ICP of scan points (scanner frame) against the nominal mesh.
pub fn icp_point_to_plane(
    points: &[Point3],
    target: &MeshDistance,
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
    for it in 0..opts.max_iterations {
        iterations = it + 1;
        let q: Vec<Point3> = points.par_iter().map(|p| pose * p).collect();
        let centre = mean_point(&q);
        let corr = target.closest_batch(&q);
        let mut abs_r: Vec<f64> = corr
            .iter()
            .zip(&q)
            .filter(|(c, p)| (*p - c.point).norm() <= opts.max_correspondence_distance)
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
                    if (p - c.point).norm() > opts.max_correspondence_distance {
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
        if omega.norm() * radius + delta.norm() < opts.motion_tolerance {
            converged = true;
            break;
        }
    }
    let q: Vec<Point3> = points.par_iter().map(|p| pose * p).collect();
    let corr = target.closest_batch(&q);
    let (mut n_in, mut sum_sq, mut trimmed) = (0usize, 0.0, 0.0);
    for (c, p) in corr.iter().zip(&q) {
        let d = (p - c.point).norm();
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

/// A coarse pose with its ICP score.
#[derive(Clone, Copy, Debug)]
pub struct ScoredPose {
    pub icp: IcpResult,
    pub flipped: bool,
}

/// Registers a view without a hint: checks its scale, tries every symmetric candidate with a
/// robust ICP on a subsample and returns them best first (lowest trimmed cost).
pub fn coarse_register(
    points: &[Point3],
    target: &MeshDistance,
    cad: &Cuboid,
) -> Result<Vec<ScoredPose>, RegistrationError> {
    const MIN_POINTS: usize = 100;
    if points.len() < MIN_POINTS {
        return Err(RegistrationError::TooFewPoints(points.len(), MIN_POINTS));
    }
    let sub = subsample(points, 20_000);
    let fp = footprint(&sub);
    check_scale(&fp, cad)?;
    let icp_sub = subsample(&sub, 6_000);
    let opts = IcpOptions {
        max_correspondence_distance: 3.0,
        max_iterations: 30,
        ..Default::default()
    };
    let cands = coarse_candidates(&sub, &fp, cad);
    let mut scored: Vec<ScoredPose> = cands
        .iter()
        .enumerate()
        .map(|(i, init)| {
            let r = icp_point_to_plane(&icp_sub, target, init, &opts);
            let fine = IcpOptions {
                max_correspondence_distance: 1.0,
                ..opts
            };
            let r = icp_point_to_plane(&icp_sub, target, &r.scan_to_cad, &fine);
            ScoredPose {
                icp: r,
                flipped: i >= cands.len() / 2,
            }
        })
        .collect();
    scored.sort_by(|a, b| a.icp.trimmed_cost.total_cmp(&b.icp.trimmed_cost));
    if scored[0].icp.fitness < 0.5 {
        return Err(RegistrationError::NoFit {
            fitness_pct: 100.0 * scored[0].icp.fitness,
            max_distance: 1.0,
        });
    }
    Ok(scored)
}
