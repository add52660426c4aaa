//! Input conditioning of a part that touches something (scan frame → CAD frame, mm): a part
//! clamped, leaning on a stop or lying against another part, one cluster with what touches
//! it ([`crate::scan::segment::touching`]). The segmentation does not decide alone: the
//! clusters that match the part's size (as one) and every cluster larger than the part that
//! could hold it are candidates; in each the CAD is registered from any pose
//! ([`register_within`]) and the candidate whose best pose explains the largest share of
//! the **part's** surface wins — not the one most of whose points lie on the part. Then:
//!
//! * the points of every candidate that lie on the registered part are the part's
//!   ([`on_part`]: within [`ALONG_NORMAL_MM`] of the nominal surface along its normal and
//!   [`ACROSS_MM`] across it, their local normal within 30° of the surface's), the clusters
//!   that matched the part's size keep every point when they won; the rest of the winner's
//!   cluster is left out as touching the part;
//! * what is left of the winner's cluster is searched again when it has the part's size:
//!   another copy of the part. The copy that explains more of the surface is kept; two that
//!   explain it within [`TIE_SHARE`] tie, and the one whose centre comes first along the
//!   scan's X (then Y, Z) is kept — said in the record's note and a warning, never silently;
//! * with an initial pose (`--init`), the candidate that pose explains best is cut at that
//!   pose (refined by the ICP), so the user chooses which copy;
//! * a candidate that explains less than [`MIN_SHARE`] of the surface is no part: the scan
//!   is refused in one line, except where the segmentation by size alone would have passed
//!   it (a cluster of the part's size, or one object alone without a table, which the
//!   registration then judges as before); a lone cluster whose rest is a speck (outliers at
//!   its rim) passes unchanged, so that clean scans fit as they did.
//!
//! Reproducible: the registration is seeded and its sums ordered, candidates are taken in
//! cluster order, ties broken by position.

use crate::fit::registration::features::{normals, Neighbourhoods};
use crate::fit::registration::verify::refine;
use crate::fit::registration::within::{
    register_within, share_cloud, Explained, SurfaceShare, EXPLAIN_DISTANCE,
};
use crate::fit::registration::{subsample, FIT_DISTANCE};
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Point3};
use crate::scan::segment::select::{box_extents, match_score};
use crate::scan::segment::touching::is_object;
use crate::scan::segment::voxel::VoxelGrid;
use crate::scan::segment::{
    segment, segment_touching, BodySize, SegmentError, SegmentOptions, Segmentation, TouchingCopy,
    TouchingRecord,
};

/// A candidate explains the part when the CAD explains at least this share of its own
/// surface in it (a part on a table shows 35–65 % of its surface to the scanner; a fixture
/// or a part of another shape explains far less).
pub const MIN_SHARE: f64 = 0.15;
/// Two copies whose shares differ by no more than this explain the part equally.
pub const TIE_SHARE: f64 = 0.02;
/// A point lies on the registered part within this distance along the surface's normal
/// (warpage and noise) …
pub const ALONG_NORMAL_MM: f64 = 2.0;
/// … and this far across it (off a face's rim it is beside the part, not on it) …
pub const ACROSS_MM: f64 = 1.0;
/// … with its local normal within 30° of the surface's (a fixture's face beside a wall of
/// the part is square to it).
pub const NORMAL_COS: f64 = 0.866;
/// Radius of the local normals' neighbourhoods, and their voxel, mm.
const NORMAL_RADIUS_MM: f64 = 2.0;
const NORMAL_VOXEL_MM: f64 = 0.5;

/// A candidate: clusters searched as one (the size matches together, or one larger).
struct Unit {
    clusters: Vec<usize>,
    /// The clusters the segmentation gave the part by size: they keep every point.
    whole: bool,
    points: Vec<Point3>,
    index: Vec<usize>,
    best: Option<Explained>,
}

/// What the search works with: the scan, the CAD and its surface samples.
struct Search<'a> {
    points: &'a [Point3],
    target: &'a MeshDistance,
    cad: Cuboid,
    surface: SurfaceShare,
}

impl Search<'_> {
    fn spacing(&self) -> f64 {
        self.cad.diagonal() / 100.0
    }

    /// The share of the CAD's surface that `pts` explain at `pose`.
    fn share(&self, pts: &[Point3], pose: &Isometry3) -> f64 {
        self.surface
            .share(&share_cloud(pts, self.spacing()), pose, EXPLAIN_DISTANCE)
    }

    /// [`on_part`] over the points of every candidate.
    fn mask(&self, units: &[Unit], pose: &Isometry3) -> Vec<bool> {
        let which: Vec<usize> = units.iter().flat_map(|u| u.index.iter().copied()).collect();
        on_part(self.points, &which, pose, self.target)
    }
}

/// One view's segmentation against the single body `body` (mesh `target`), clusters larger
/// than the part searched for it (see the module doc). `scan` names the view in the record's
/// note, which the caller says (a warning: what touched the part was left out).
pub fn segment_view(
    scan: &str,
    points: &[Point3],
    target: &MeshDistance,
    body: &BodySize,
    initial: Option<&Isometry3>,
    opts: &SegmentOptions,
) -> Result<Segmentation, SegmentError> {
    let mut seg = segment_touching(points, body, opts)?;
    if seg.candidates.is_empty() {
        return Ok(seg);
    }
    let _span = tracing::debug_span!("touching", scan, candidates = seg.candidates.len()).entered();
    let cad = target_box(target);
    let search = Search {
        points,
        target,
        cad,
        surface: SurfaceShare::new(target, cad.diagonal() / 100.0),
    };
    let mut units = units(&seg, points);
    for u in &mut units {
        u.best = explain(u, &search, initial);
    }
    let best = match winner(&units) {
        Some(w) if units[w].best.is_some_and(|b| b.share >= MIN_SHARE) => w,
        w => {
            let share = w.and_then(|w| units[w].best).map(|b| b.share);
            return fallback(seg, points, body, opts, &units, share);
        }
    };
    let mut pose = units[best]
        .best
        .map_or(Isometry3::identity(), |b| b.scan_to_cad);
    let mut mask = search.mask(&units, &pose);
    let unit = &units[best];
    let rest: Vec<Point3> = unit
        .index
        .iter()
        .filter(|&&i| !mask[i])
        .map(|&i| points[i])
        .collect();
    if unit.whole || !is_object(&rest, opts) {
        // nothing touches the part's own cluster: it stands whole (the lone cluster with a
        // few specks passes unchanged), and what other clusters hold of the part joins it
        let whole = unit.clusters.clone();
        let own = members(points.len(), &unit.index);
        if !(0..points.len()).any(|i| mask[i] && !own[i]) {
            if seg.lone() {
                seg.pass_unchanged();
                return Ok(seg);
            }
            if unit.whole {
                return segment(points, std::slice::from_ref(body), opts);
            }
        }
        let record = record(scan, &seg, &search, (&units, best), &mask, &pose, None);
        seg.settle_touching(&whole, &mask, Some(record));
        return Ok(seg);
    }
    let up = seg.tables.first().map(|t| t.normal);
    let mut copy = None;
    if initial.is_none() {
        if let Some(other) = other_copy(&search, unit, &rest, body, up.as_ref()) {
            let first = unit.best.map_or(0.0, |b| b.share);
            let (keep_other, c) = choose_copy(&search, &pose, first, &other);
            if keep_other {
                pose = other.scan_to_cad;
                mask = search.mask(&units, &pose);
            }
            copy = Some(c);
        }
    }
    let record = record(scan, &seg, &search, (&units, best), &mask, &pose, copy);
    seg.settle_touching(&[], &mask, Some(record));
    Ok(seg)
}

/// The CAD's bounding box from its mesh index.
fn target_box(target: &MeshDistance) -> Cuboid {
    let corners: Vec<Point3> = (0..target.triangle_count())
        .flat_map(|t| target.triangle_corners(t))
        .collect();
    Cuboid::bounding(&corners).unwrap_or(Cuboid {
        min: [0.0; 3],
        max: [0.0; 3],
    })
}

/// The candidates: the clusters that matched the part's size (one unit), then each larger
/// cluster, with their points.
fn units(seg: &Segmentation, points: &[Point3]) -> Vec<Unit> {
    let matched: Vec<usize> = (0..seg.clusters.len())
        .filter(|&k| seg.clusters[k].body.is_some())
        .collect();
    let mut out = Vec::new();
    let mut add = |clusters: Vec<usize>, whole: bool| {
        let (pts, index) = seg.cluster_points(points, &clusters);
        out.push(Unit {
            clusters,
            whole,
            points: pts,
            index,
            best: None,
        });
    };
    if !matched.is_empty() {
        add(matched, true);
    }
    for &c in &seg.candidates {
        add(vec![c], false);
    }
    out
}

/// The best pose of the part in a candidate: at the initial pose refined by the ICP, or the
/// registration's best; None when it has too few points.
fn explain(unit: &Unit, search: &Search, initial: Option<&Isometry3>) -> Option<Explained> {
    match initial {
        Some(init) => {
            let sub = subsample(&unit.points, 20_000);
            if sub.len() < crate::fit::registration::MIN_POINTS {
                return None;
            }
            let gates = [2.0 * FIT_DISTANCE, FIT_DISTANCE];
            let r = refine(&sub, search.target, init, &gates, 20);
            Some(Explained {
                scan_to_cad: r.scan_to_cad,
                share: search.share(&unit.points, &r.scan_to_cad),
                cost: r.trimmed_cost,
            })
        }
        None => register_within(&unit.points, search.target, &search.cad)
            .ok()
            .and_then(|found| found.first().copied()),
    }
}

/// The candidate whose best pose explains the most (equal shares: the first).
fn winner(units: &[Unit]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (k, u) in units.iter().enumerate() {
        if let Some(e) = u.best {
            if best.is_none_or(|(_, s)| e.share > s) {
                best = Some((k, e.share));
            }
        }
    }
    best.map(|(k, _)| k)
}

/// Per point of `n`, whether `index` holds it.
fn members(n: usize, index: &[usize]) -> Vec<bool> {
    let mut out = vec![false; n];
    for &i in index {
        out[i] = true;
    }
    out
}

/// No candidate explains the part: the segmentation by size alone where it passed the scan
/// (a cluster of the part's size; one object alone and no table, for the registration to
/// judge), else the refusal.
fn fallback(
    mut seg: Segmentation,
    points: &[Point3],
    body: &BodySize,
    opts: &SegmentOptions,
    units: &[Unit],
    share: Option<f64>,
) -> Result<Segmentation, SegmentError> {
    if units.iter().any(|u| u.whole) {
        return segment(points, std::slice::from_ref(body), opts);
    }
    if seg.lone() {
        seg.pass_unchanged();
        return Ok(seg);
    }
    let candidates = match units {
        [u] => {
            let c = &seg.clusters[u.clusters[0]];
            let e = c.extent_mm;
            format!(
                "cluster of {} points, {:.0}×{:.0}×{:.0} mm",
                c.points, e[0], e[1], e[2]
            )
        }
        _ => format!("{} clusters", units.len()),
    };
    Err(SegmentError::PartNotExplained {
        extent: body.extent_mm,
        candidates,
        share: share.unwrap_or(0.0),
        needed: MIN_SHARE,
        found: seg.found_text(),
    })
}

/// Per input point, whether it lies on the part at `scan_to_cad` (see the module doc); only
/// the points `which` are judged, the others are false.
pub fn on_part(
    points: &[Point3],
    which: &[usize],
    scan_to_cad: &Isometry3,
    target: &MeshDistance,
) -> Vec<bool> {
    let mut out = vec![false; points.len()];
    let pts: Vec<Point3> = which.iter().map(|&i| points[i]).collect();
    let grid = VoxelGrid::new(&pts, NORMAL_VOXEL_MM, |_| true);
    let nb = Neighbourhoods::new(grid.centroids.clone());
    let cell_normals = normals(&nb, NORMAL_RADIUS_MM);
    let moved: Vec<Point3> = pts.iter().map(|p| scan_to_cad * p).collect();
    let closest = target.closest_batch(&moved);
    for (k, &i) in which.iter().enumerate() {
        let c = &closest[k];
        let v = moved[k] - c.point;
        let along = v.dot(&c.normal);
        let across = (v - c.normal * along).norm();
        let cell = grid.cell_of[k];
        let m = if cell == u32::MAX {
            nalgebra::Vector3::zeros()
        } else {
            scan_to_cad.rotation * cell_normals[cell as usize]
        };
        out[i] = if m.norm() < 0.5 {
            v.norm() <= EXPLAIN_DISTANCE
        } else {
            along.abs() <= ALONG_NORMAL_MM
                && across <= ACROSS_MM
                && m.dot(&c.normal).abs() >= NORMAL_COS
        };
    }
    out
}

/// Another copy of the part in `rest` (what is left of the winner's cluster `unit`): its
/// pose, and the share it explains over the whole cluster, when `rest` has the part's size
/// and the CAD explains at least [`MIN_SHARE`] there.
fn other_copy(
    search: &Search,
    unit: &Unit,
    rest: &[Point3],
    body: &BodySize,
    up: Option<&crate::geometry::Vector3>,
) -> Option<Explained> {
    let extent = box_extents(&subsample(rest, 20_000), up);
    match_score(&extent, body, &Default::default())?;
    let found = register_within(rest, search.target, &search.cad).ok()?;
    let mut best = *found.first()?;
    best.share = search.share(&unit.points, &best.scan_to_cad);
    (best.share >= MIN_SHARE).then_some(best)
}

/// Which of two copies to keep: the one at `pose` (explaining `share`) or `other`. The one
/// that explains more; within [`TIE_SHARE`], the one whose centre (the CAD box's, at its
/// pose) comes first along the scan's X, then Y, then Z (centres within 1 mm tie on an
/// axis). True to keep the other; the copy's record (its points still to count).
fn choose_copy(
    search: &Search,
    pose: &Isometry3,
    share: f64,
    other: &Explained,
) -> (bool, TouchingCopy) {
    let pct = |s: f64| format!("{:.1} %", 100.0 * s);
    let tie = (share - other.share).abs() <= TIE_SHARE;
    let (keep_other, chosen_by) = if !tie {
        let keep_other = other.share > share;
        let (a, b) = if keep_other {
            (other.share, share)
        } else {
            (share, other.share)
        };
        (
            keep_other,
            format!(
                "the copy kept explains more of the part's surface ({} against {})",
                pct(a),
                pct(b)
            ),
        )
    } else {
        let centre = search.cad.center();
        let here = pose.inverse() * centre;
        let there = other.scan_to_cad.inverse() * centre;
        let axis = (0..3)
            .find(|&a| (here[a] - there[a]).abs() > 1.0)
            .unwrap_or(0);
        let keep_other = there[axis] < here[axis];
        let (a, b) = if keep_other {
            (there[axis], here[axis])
        } else {
            (here[axis], there[axis])
        };
        let name = ["X", "Y", "Z"][axis];
        (
            keep_other,
            format!(
                "the copies explain the part equally ({} and {} of its surface): kept the one whose centre comes first along the scan's {name} ({} = {a:.1} mm, the other's {b:.1} mm)",
                pct(share),
                pct(other.share),
                name.to_ascii_lowercase()
            ),
        )
    };
    let copy = TouchingCopy {
        points: 0,
        surface_explained: if keep_other { share } else { other.share },
        tie,
        chosen_by,
    };
    (keep_other, copy)
}

/// The record of the cut: the winner `units.1`'s cluster, what was kept of it and of the
/// other candidates, the share the kept points explain, the copy left out; and the note.
fn record(
    scan: &str,
    seg: &Segmentation,
    search: &Search,
    (units, win): (&[Unit], usize),
    mask: &[bool],
    pose: &Isometry3,
    copy: Option<TouchingCopy>,
) -> TouchingRecord {
    let unit = &units[win];
    let cluster = unit.clusters[0];
    // the winner's own points that are the part's: all of a whole cluster
    let own = |i: &usize| unit.whole || mask[*i];
    let kept = unit.index.iter().filter(|i| own(i)).count();
    let mut kept_pts: Vec<Point3> = unit
        .index
        .iter()
        .filter(|i| own(i))
        .map(|&i| search.points[i])
        .collect();
    let mine = members(mask.len(), &unit.index);
    let from_others: Vec<Point3> = (0..mask.len())
        .filter(|&i| mask[i] && !mine[i])
        .map(|i| search.points[i])
        .collect();
    kept_pts.extend_from_slice(&from_others);
    let left_out = unit.points.len() - kept;
    let share = search.share(&kept_pts, pose);
    let c = &seg.clusters[cluster];
    let e = c.extent_mm;
    let copy = copy.map(|c| TouchingCopy {
        points: left_out,
        ..c
    });
    let note = match &copy {
        None if left_out == 0 => format!(
            "{scan}: {} points of a cluster beside the part's lie on the registered part and were kept with it (they explain {:.1} % of its surface together); the rest of that cluster is left out as touching the part",
            from_others.len(), 100.0 * share
        ),
        None => format!(
            "{scan}: the part touches another object (one cluster of {} points, {:.0}×{:.0}×{:.0} mm): kept the {kept} points on the registered part, which explain {:.1} % of its surface, and left out the other {left_out} as touching it",
            c.points, e[0], e[1], e[2], 100.0 * share
        ),
        Some(k) => format!(
            "{scan}: another copy of the part touches it: {}; left out the other's {left_out} points; give --init with a pose of the other to fit that one",
            k.chosen_by
        ),
    };
    TouchingRecord {
        cluster,
        cluster_points: c.points,
        cluster_extent_mm: e.map(|v| (v * 10.0).round() / 10.0),
        kept,
        left_out,
        kept_from_other_clusters: from_others.len(),
        surface_explained: (share * 1e4).round() / 1e4,
        candidates: units.len(),
        copy,
        note,
    }
}
