//! Verification of pose hypotheses (scan frame → CAD frame, mm): every hypothesis is refined
//! by the robust ICP ([`super::icp`]) with shrinking correspondence gates and scored over what
//! the scan saw — the scan's points, never the CAD's area — so a partial view that lies well
//! on the part scores as well as a complete one.
//!
//! The score is the trimmed cost `mean(min(d², cap²))` over the scan points, `d` the distance
//! to the reference surface. `cap` is 0.2 mm, or three times the robust scale
//! (1.4826 · median |d|) of the best candidate when that is larger: a real scan's residual
//! floor (tenths of a mm: the scanner's calibration, the part's making) would otherwise put
//! every point at the cap and every candidate in a tie.
//!
//! Ties are left to the fit: [`order_ties`] puts the candidates within the fit's tie window
//! (`cost ≤ 1.5 · best + 10⁻⁴` mm²) first, taking in turn the best upright one (the scanner's
//! +Z on the CAD's +Z), the best upside down and the best on a side, so that the fit's first
//! few candidates hold one of each kind.

use rayon::prelude::*;

use super::icp::{icp_point_to_plane, quantile, IcpOptions, IcpResult, Surface};
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// The trimmed cost's cap when the scan's residuals are below it, mm.
pub const MIN_CAP: f64 = 0.2;

/// Where a hypothesis came from (reported, and kept for the tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Origin {
    /// RANSAC on FPFH-like correspondences.
    Features,
    /// A principal-axis alignment, centroid on centroid.
    PrincipalAxes,
    /// A principal-axis alignment with the scan's extent against the reference's (a view of
    /// one end or corner).
    Extents,
    /// A symmetry of the reference's bounding box applied to the best candidate.
    Symmetry,
}

/// A hypothesis after the ICP, with its score.
#[derive(Clone, Copy, Debug)]
pub struct Verified {
    pub icp: IcpResult,
    pub origin: Origin,
}

/// ICP from `init` through the correspondence gates `gates` (mm, largest first), `iterations`
/// each; the result's fitness and RMSE are those of the last gate.
pub fn refine<S: Surface + ?Sized>(
    points: &[Point3],
    target: &S,
    init: &Isometry3,
    gates: &[f64],
    iterations: usize,
) -> IcpResult {
    let mut pose = *init;
    let mut last = None;
    for &g in gates {
        let opts = IcpOptions {
            max_correspondence_distance: g,
            max_iterations: iterations,
            ..IcpOptions::default()
        };
        let r = icp_point_to_plane(points, target, &pose, &opts);
        pose = r.scan_to_cad;
        last = Some(r);
    }
    last.unwrap_or_else(|| icp_point_to_plane(points, target, init, &IcpOptions::default()))
}

/// Refines every hypothesis (in parallel, results in their order).
pub fn refine_all<S: Surface + ?Sized>(
    points: &[Point3],
    target: &S,
    hypotheses: &[(Isometry3, Origin)],
    gates: &[f64],
    iterations: usize,
) -> Vec<Verified> {
    hypotheses
        .par_iter()
        .map(|(init, origin)| Verified {
            icp: refine(points, target, init, gates, iterations),
            origin: *origin,
        })
        .collect()
}

/// Rescores `cands` over `points` with one trimmed-cost cap for all (see the module doc);
/// returns the cap, mm.
pub fn score<S: Surface + ?Sized>(points: &[Point3], target: &S, cands: &mut [Verified]) -> f64 {
    let dists: Vec<Vec<f64>> = cands
        .iter()
        .map(|c| {
            let q: Vec<Point3> = points.iter().map(|p| c.icp.scan_to_cad * p).collect();
            target.matches(&q).iter().map(|m| m.dist).collect()
        })
        .collect();
    let scale = dists
        .iter()
        .map(|d| {
            let mut d = d.clone();
            if d.is_empty() {
                f64::INFINITY
            } else {
                1.4826 * quantile(&mut d, 0.5)
            }
        })
        .fold(f64::INFINITY, f64::min);
    let cap = if scale.is_finite() {
        (3.0 * scale).max(MIN_CAP)
    } else {
        MIN_CAP
    };
    for (c, d) in cands.iter_mut().zip(&dists) {
        let n = d.len().max(1) as f64;
        c.icp.trimmed_cost = d.iter().map(|x| (x * x).min(cap * cap)).sum::<f64>() / n;
    }
    cap
}

/// The largest distance a corner of `bbox` (CAD frame) moves between poses `a` and `b`.
pub fn pose_distance(a: &Isometry3, b: &Isometry3, bbox: &Cuboid) -> f64 {
    let d = a * b.inverse();
    bbox.corners()
        .iter()
        .map(|x| (d * x - x).norm())
        .fold(0.0, f64::max)
}

/// Sorts by cost and drops candidates within `tol` mm (corner motion) of a better one.
pub fn dedupe(mut cands: Vec<Verified>, bbox: &Cuboid, tol: f64) -> Vec<Verified> {
    cands.sort_by(|a, b| a.icp.trimmed_cost.total_cmp(&b.icp.trimmed_cost));
    let mut out: Vec<Verified> = Vec::new();
    for c in cands {
        if out
            .iter()
            .all(|o| pose_distance(&o.icp.scan_to_cad, &c.icp.scan_to_cad, bbox) > tol)
        {
            out.push(c);
        }
    }
    out
}

/// Whether the scanner's +Z lies on the CAD's −Z half (the part upside down on the table).
pub fn upside_down(scan_to_cad: &Isometry3) -> bool {
    (scan_to_cad.rotation * Vector3::z()).z < 0.0
}

/// 0 upright, 1 upside down, 2 on a side (by where the scanner's +Z points in the CAD frame:
/// within 60° of +Z, of −Z, or between).
pub fn lie(scan_to_cad: &Isometry3) -> usize {
    let up = (scan_to_cad.rotation * Vector3::z()).z;
    if up > 0.5 {
        0
    } else if up < -0.5 {
        1
    } else {
        2
    }
}

/// Orders cost-sorted candidates for the fit (see the module doc): the tied ones first, by
/// turns from each way of lying, then the rest by cost.
pub fn order_ties(cands: Vec<Verified>) -> Vec<Verified> {
    let Some(best) = cands.first().map(|c| c.icp.trimmed_cost) else {
        return cands;
    };
    let (tied, rest): (Vec<Verified>, Vec<Verified>) = cands
        .into_iter()
        .partition(|c| c.icp.trimmed_cost <= 1.5 * best + 1e-4);
    let mut groups: [Vec<Verified>; 3] = [vec![], vec![], vec![]];
    for c in tied {
        groups[lie(&c.icp.scan_to_cad)].push(c);
    }
    let mut out = Vec::new();
    let longest = groups.iter().map(Vec::len).max().unwrap_or(0);
    for k in 0..longest {
        for g in &groups {
            if let Some(c) = g.get(k) {
                out.push(*c);
            }
        }
    }
    out.extend(rest);
    out
}
