//! Registration of a scan (scan frame) to the reference surface (CAD frame), mm, from any
//! pose and any coverage: the part upright, upside down, on its side or end, handheld; the
//! whole part but its down skin, one side, a crop or a ring. The reference may be an open
//! mesh (a scanned master part, a reconstruction).
//!
//! The transform is always `scan_to_cad: p_cad = R · p_scan + t`. [`coarse_register`] is a
//! chain of stages, one module each (in the manner of PCL's registration):
//!
//! 1. [`sample`] — the scan voxel-downsampled, the reference's surface sampled by area, at
//!    one voxel size (a 45th of the smaller of the two sizes): a few thousand points a side.
//! 2. [`scale`] — the units check on the pose-free sizes (a partial scan may be smaller).
//! 3. [`features`] — normals by PCA over kiddo neighbourhoods, FPFH-like descriptors that do
//!    not depend on the normals' signs.
//! 4. [`correspond`] — nearest descriptors, marked mutual.
//! 5. [`ransac`] — RANSAC over triples with the edge-length check; its best hypotheses by
//!    how many scan samples land on reference samples.
//! 6. [`candidates`] — the 24 principal-axis alignments (cheap and exact for box-like
//!    parts), the same rotations with the scan's extent put against an end of the
//!    reference's (a view of one end; the best 8 by how many scan samples land), and the
//!    symmetries of the reference's bounding box.
//! 7. [`verify`] — every hypothesis through the robust ICP ([`icp`]) with shrinking gates,
//!    scored over the scan's points; the best one's box symmetries added and verified; the
//!    distinct survivors refined on more points and ordered so that symmetric ties go to the
//!    fit, which resolves them by the warpage.
//!
//! [`within::register_within`] runs the same search on a cluster larger than the part (the
//! part and a fixture that touches it) and ranks its candidates by the share of the CAD's
//! surface they explain.
//!
//! A plain ICP against the nominal surface leans the part to hide its warpage; the fit
//! (`crate::fit::fitting`) refines these poses jointly with the effect parameters.

pub mod candidates;
pub mod correspond;
pub mod features;
pub mod icp;
pub mod ransac;
pub mod sample;
pub mod scale;
pub mod template;
pub mod verify;
pub mod within;

pub use icp::{icp_point_to_plane, increment, mean_point, subsample, IcpOptions, IcpResult};
pub use scale::check_scale;
pub use verify::Origin;

use crate::geometry::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use features::Neighbourhoods;
use icp::Surface;
use ransac::RansacOptions;
use sample::SampledSurface;
use verify::Verified;

/// Registration errors: the scan cannot be placed on this reference.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RegistrationError {
    #[error("scan has only {0} points; at least {1} are needed to register it")]
    TooFewPoints(usize, usize),
    #[error("the scan spans {scan_size:.4} mm but the CAD {cad_size:.1} mm: {} — give the units with --scan-units{}", units_hint(*factor, unit, *smaller), if *smaller { "" } else { " (or --cad-units)" })]
    Units {
        scan_size: f64,
        cad_size: f64,
        factor: f64,
        unit: &'static str,
        /// The scan is the smaller.
        smaller: bool,
    },
    #[error("the scan spans {scan_size:.1} mm but the CAD only {cad_size:.1} mm: the scan is not of this part (or holds more than the part)")]
    TooLarge { scan_size: f64, cad_size: f64 },
    #[error("the scan is not of this part: at best {fitness_pct:.1} % of its points lie within {max_distance} mm of the CAD's surface after registration (wrong part, or wrong units: see --scan-units)")]
    NoFit { fitness_pct: f64, max_distance: f64 },
}

fn units_hint(factor: f64, unit: &str, smaller: bool) -> String {
    if smaller {
        format!("every length is about {factor}× too small, the scan looks like {unit}")
    } else {
        format!("every length is about {factor}× too large, the CAD looks like {unit} or the scan is in other units")
    }
}

/// A candidate pose with its verification.
#[derive(Clone, Copy, Debug)]
pub struct ScoredPose {
    /// The ICP result; `trimmed_cost` is the verification score the candidates are ranked by.
    pub icp: IcpResult,
    /// The scanner's +Z lies on the CAD's −Z half (the part upside down on the table): the
    /// fit's last tie-break prefers views lying as printed.
    pub flipped: bool,
    pub origin: Origin,
}

/// Scan points fewer than this cannot be registered.
pub const MIN_POINTS: usize = 100;
/// At least this fraction of the (subsampled) scan must lie within [`FIT_DISTANCE`] of the
/// surface at the best pose. A scan of the part keeps more than 0.95 (outliers, warpage of
/// tenths of a mm and a residual floor of tenths of a mm aside); a part of about the same
/// size but another shape (the 100 × 20 × 10 box on the 95 × 20 × 8 bar, or the other way
/// round) keeps 0.6–0.7.
pub const MIN_FITNESS: f64 = 0.8;
/// mm; the final gate of the verification and the distance of [`MIN_FITNESS`].
pub const FIT_DISTANCE: f64 = 1.0;
/// At most this many candidates are returned.
pub const MAX_CANDIDATES: usize = 8;

/// Samples per side of the global search (upper bounds; the voxel grows until they hold).
const MAX_SCAN_SAMPLES: usize = 3000;
const MAX_REFERENCE_SAMPLES: usize = 5000;
/// Points of the coarse verification, and of the final refinement.
const VERIFY_POINTS: usize = 1500;
const FINAL_POINTS: usize = 4000;
/// Extent alignments that go on to the verification (the best by their landed samples).
const EXTENT_CANDIDATES: usize = 8;
/// Hypotheses that go on from the wide gates of the coarse verification.
const KEEP_AFTER_WIDE_GATES: usize = 8;

/// The reference prepared for the global search: samples, descriptors, size.
pub struct Reference<'a> {
    pub target: &'a MeshDistance,
    pub bbox: Cuboid,
    /// Pose-free size of the surface (see [`scale::robust_size`]), mm.
    pub size: f64,
}

/// The sampled, described point sets of one search.
struct Described {
    nb: Neighbourhoods,
    normals: Vec<Vector3>,
    desc: Vec<features::Descriptor>,
}

fn describe(points: Vec<Point3>, voxel: f64) -> Described {
    let nb = Neighbourhoods::new(points);
    let normals = features::normals(&nb, 2.0 * voxel);
    let desc = features::fpfh(&nb, &normals, 5.0 * voxel);
    Described { nb, normals, desc }
}

/// The global search's output: hypotheses, and the reference samples as a stand-in surface
/// for their coarse verification.
struct Search {
    hypotheses: Vec<(Isometry3, Origin)>,
    samples: Option<SampledSurface>,
}

/// Voxel-downsamples until at most `max` remain.
fn downsample_to(points: &[Point3], voxel: &mut f64, max: usize) -> Vec<Point3> {
    loop {
        let v = sample::voxel_downsample(points, *voxel);
        if v.len() <= max {
            return v;
        }
        *voxel *= (v.len() as f64 / max as f64).sqrt().max(1.1);
    }
}

/// How many of `scan` (scan samples) land within `reach` mm of a reference sample at `pose`.
fn landed(scan: &[Point3], reference: &Neighbourhoods, pose: &Isometry3, reach: f64) -> usize {
    scan.iter()
        .filter(|p| reference.nearest_dist_sq(&(pose * *p)) <= reach * reach)
        .count()
}

/// The best [`EXTENT_CANDIDATES`] distinct extent alignments
/// ([`candidates::extent_candidates`]) by how many of a few hundred scan samples land within
/// 2 voxels of a reference sample (in parallel, ranked in their order).
fn best_extent_candidates(
    scan: &[Point3],
    reference: &Neighbourhoods,
    voxel: f64,
) -> Vec<Isometry3> {
    use rayon::prelude::*;
    let few = subsample(scan, 400);
    let poses = candidates::extent_candidates(scan, reference.points());
    let mut scored: Vec<(usize, Isometry3)> = poses
        .par_iter()
        .map(|p| (landed(&few, reference, p, 2.0 * voxel), *p))
        .collect();
    scored.sort_by_key(|x| std::cmp::Reverse(x.0));
    let centre = mean_point(scan);
    let mut out: Vec<Isometry3> = Vec::new();
    for (_, p) in scored {
        let distinct = out.iter().all(|o| {
            o.rotation.angle_to(&p.rotation) > 1e-6
                || (o * centre - p * centre).norm() > 2.0 * voxel
        });
        if distinct {
            out.push(p);
        }
        if out.len() == EXTENT_CANDIDATES {
            break;
        }
    }
    out
}

/// RANSAC on the feature matches at samples `voxel` mm apart, as both searches run it.
fn feature_ransac(voxel: f64) -> RansacOptions {
    RansacOptions {
        iterations: 10_000,
        inlier_distance: 1.5 * voxel,
        edge_tolerance: 0.1,
        min_edge: 3.0 * voxel,
        keep: 24,
        seed: 0x0005_ca17,
    }
}

/// The scan's and the reference's samples for the features, at one voxel size (mm, also
/// returned): about a 45th of the smaller of the two sizes, grown until neither holds more
/// than [`MAX_SCAN_SAMPLES`] or [`MAX_REFERENCE_SAMPLES`].
fn common_samples(scan_pts: &[Point3], reference: &Reference) -> (Vec<Point3>, Vec<Point3>, f64) {
    let mut voxel = (reference.size.min(scale::robust_size(scan_pts)) / 45.0)
        .max(reference.size / 150.0)
        .max(1e-6);
    let scan_s = downsample_to(scan_pts, &mut voxel, MAX_SCAN_SAMPLES);
    let scan_voxel = voxel;
    let ref_raw = sample::sample_surface(reference.target, voxel, 2_000_000);
    let ref_s = downsample_to(&ref_raw, &mut voxel, MAX_REFERENCE_SAMPLES);
    // both at one voxel size: the scan again if the reference made it grow
    let scan_s = if voxel > scan_voxel {
        sample::voxel_downsample(scan_pts, voxel)
    } else {
        scan_s
    };
    (scan_s, ref_s, voxel)
}

/// The hypotheses of the global search: RANSAC on the descriptors' matches (its best few by
/// how many scan samples land within 1.5 voxels of a reference sample) and the principal-axis
/// alignments.
fn hypotheses(scan_pts: &[Point3], reference: &Reference) -> Search {
    let (scan_s, ref_s, voxel) = common_samples(scan_pts, reference);
    let mut out: Vec<(Isometry3, Origin)> = candidates::axis_candidates(&scan_s, &ref_s)
        .into_iter()
        .map(|p| (p, Origin::PrincipalAxes))
        .collect();
    let scan_d = describe(scan_s, voxel);
    let ref_d = describe(ref_s, voxel);
    out.extend(
        best_extent_candidates(scan_d.nb.points(), &ref_d.nb, voxel)
            .into_iter()
            .map(|p| (p, Origin::Extents)),
    );
    let corr = correspond::match_features(&scan_d.desc, &ref_d.desc);
    tracing::debug!(
        voxel_mm = voxel,
        scan_samples = scan_d.desc.len(),
        reference_samples = ref_d.desc.len(),
        matches = corr.len(),
        mutual = corr.iter().filter(|c| c.mutual).count(),
        "feature matches"
    );
    let hyps = ransac::ransac(
        scan_d.nb.points(),
        ref_d.nb.points(),
        &corr,
        &feature_ransac(voxel),
    );
    let mut scored: Vec<(usize, Isometry3)> = hyps
        .iter()
        .map(|h| {
            let on = landed(scan_d.nb.points(), &ref_d.nb, &h.scan_to_cad, 1.5 * voxel);
            (on, h.scan_to_cad)
        })
        .collect();
    scored.sort_by_key(|x| std::cmp::Reverse(x.0));
    out.extend(
        scored
            .into_iter()
            .take(6)
            .map(|(_, p)| (p, Origin::Features)),
    );
    Search {
        hypotheses: out,
        samples: SampledSurface::new(ref_d.nb.points(), &ref_d.normals, voxel),
    }
}

/// The verification stages of [`coarse_register`]: every hypothesis through the coarse ICP
/// on the reference's samples, the best one's box symmetries, and the shortlist on the exact
/// mesh; distinct candidates, ties first.
fn verify_hypotheses(
    finite: &[Point3],
    reference: &Reference,
    search: &Search,
    stage: &dyn Fn(&str),
) -> Vec<Verified> {
    let (target, cad, ref_size) = (reference.target, &reference.bbox, reference.size);
    // the coarse stages on the reference's samples (a k-d tree), the last on the mesh
    let coarse_surface: &dyn Surface = match &search.samples {
        Some(s) => s,
        None => target,
    };

    // coarse verification on a small uniform sample, gates from a tenth of the part down:
    // every hypothesis through the wide gates on a third of the points, the best few on to
    // the final gate
    let verify_pts = subsample(
        &sample::voxel_downsample(finite, (ref_size / 200.0).max(1e-6)),
        VERIFY_POINTS,
    );
    let tol = (0.01 * ref_size).max(0.5);
    let wide = [
        (0.1 * ref_size).max(3.0 * FIT_DISTANCE),
        (0.03 * ref_size).max(1.5 * FIT_DISTANCE),
    ];
    let few_pts = subsample(&verify_pts, VERIFY_POINTS / 3);
    let mut first = verify::refine_all(&few_pts, coarse_surface, &search.hypotheses, &wide, 8);
    verify::score(&few_pts, coarse_surface, &mut first);
    let mut first = verify::dedupe(first, cad, tol);
    first.truncate(KEEP_AFTER_WIDE_GATES);
    let inits: Vec<(Isometry3, Origin)> = first
        .iter()
        .map(|c| (c.icp.scan_to_cad, c.origin))
        .collect();
    let mut coarse = verify::refine_all(
        &verify_pts,
        coarse_surface,
        &inits,
        &[wide[1], FIT_DISTANCE],
        10,
    );
    verify::score(&verify_pts, coarse_surface, &mut coarse);
    let coarse = verify::dedupe(coarse, cad, tol);
    stage("coarse verification");

    // the best one's box symmetries: what the geometry of a box cannot tell apart
    let best = coarse
        .first()
        .map(|c| c.icp.scan_to_cad)
        .unwrap_or_else(Isometry3::identity);
    let sym: Vec<(Isometry3, Origin)> = candidates::box_symmetries(cad, 0.02)
        .into_iter()
        .skip(1)
        .map(|s| (s * best, Origin::Symmetry))
        .collect();
    let mut all = coarse;
    let mut turned = verify::refine_all(&verify_pts, coarse_surface, &sym, &[FIT_DISTANCE], 10);
    all.append(&mut turned);
    verify::score(&verify_pts, coarse_surface, &mut all);
    let all = verify::dedupe(all, cad, tol);
    stage("symmetries verified");
    // what may tie after the final stage (the fit's window is 1.5 × best), at most 8
    let best_cost = all.first().map_or(0.0, |c| c.icp.trimmed_cost);
    let mut shortlist: Vec<Verified> = verify::order_ties(
        all.into_iter()
            .filter(|c| c.icp.trimmed_cost <= 2.5 * best_cost + 1e-4)
            .collect(),
    );
    shortlist.truncate(MAX_CANDIDATES);

    // the shortlist on more points and the exact surface, to convergence at the final gate
    let final_pts = subsample(finite, FINAL_POINTS);
    let inits: Vec<(Isometry3, Origin)> = shortlist
        .iter()
        .map(|c| (c.icp.scan_to_cad, c.origin))
        .collect();
    let mut fine = verify::refine_all(&final_pts, target, &inits, &[FIT_DISTANCE], 20);
    verify::score(&final_pts, target, &mut fine);
    verify::order_ties(verify::dedupe(fine, cad, tol))
}

/// Registers a view without a hint: checks its scale, searches globally (features and
/// principal axes), verifies every hypothesis by the robust ICP and returns the distinct
/// candidates, symmetric ties first (see [`verify::order_ties`]), at most
/// [`MAX_CANDIDATES`]. `cad` is the reference's bounding box (CAD frame).
pub fn coarse_register(
    points: &[Point3],
    target: &MeshDistance,
    cad: &Cuboid,
) -> Result<Vec<ScoredPose>, RegistrationError> {
    let t0 = std::time::Instant::now();
    let stage = |name: &str| {
        tracing::debug!(
            stage = name,
            wall_s = t0.elapsed().as_secs_f64(),
            "stage done"
        )
    };
    let finite: Vec<Point3> = subsample(points, 200_000)
        .into_iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .collect();
    if points.len() < MIN_POINTS || finite.len() < MIN_POINTS {
        return Err(RegistrationError::TooFewPoints(points.len(), MIN_POINTS));
    }
    let ref_size = {
        let s = sample::sample_surface(target, cad.diagonal() / 100.0, 200_000);
        scale::robust_size(&s)
    };
    let scan_size = scale::robust_size(&subsample(&finite, 20_000));
    check_scale(scan_size, ref_size)?;
    let reference = Reference {
        target,
        bbox: *cad,
        size: ref_size,
    };
    stage("scale checked");
    let search = hypotheses(&finite, &reference);
    stage("hypotheses");
    let ranked = verify_hypotheses(&finite, &reference, &search, &stage);
    stage("final refinement");
    for c in &ranked {
        tracing::debug!(
            origin = ?c.origin,
            cost = c.icp.trimmed_cost,
            fitness = c.icp.fitness,
            rmse = c.icp.inlier_rmse,
            pose = ?c.icp.scan_to_cad,
            "candidate"
        );
    }
    let best_fitness = ranked.iter().map(|c| c.icp.fitness).fold(0.0, f64::max);
    if ranked.is_empty() || best_fitness < MIN_FITNESS {
        return Err(RegistrationError::NoFit {
            fitness_pct: 100.0 * best_fitness,
            max_distance: FIT_DISTANCE,
        });
    }
    Ok(ranked
        .into_iter()
        .map(|c| ScoredPose {
            icp: c.icp,
            flipped: verify::upside_down(&c.icp.scan_to_cad),
            origin: c.origin,
        })
        .collect())
}

#[cfg(test)]
mod tests;
