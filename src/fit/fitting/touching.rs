//! Input conditioning of a part that touches something (scan frame → CAD frame, mm): a part
//! clamped, leaning on a stop or lying against another part is one cluster with what
//! touches it ([`crate::scan::segment::touching`]). The segmentation does not decide alone:
//! the clusters that match the part's size (as one candidate, where the scan holds anything
//! else) and every cluster larger than the part that could hold it are candidates. Each is
//! searched with its neighbours (the clusters within [`NEIGHBOUR_MM`] of it: pieces of the
//! part that a shadow cut off), the CAD registered in it from any pose
//! ([`register_within`]), and the candidate whose best pose explains the largest share of
//! the **part's** surface wins — not the one most of whose points lie on the part. Then:
//!
//! * the points of every cluster that lie on the registered part ([`carve::on_part`]) are
//!   the part's — pieces of the part that a fixture took into its cluster come back; what
//!   else the winner and its neighbours hold is left out as touching the part when it holds
//!   an object, else the winner stands whole, as the segmentation made it;
//! * that rest is searched again when it has the part's size: another copy of the part. The
//!   copy that explains more of the surface (each over the points not on the other) is kept;
//!   two within [`TIE_SHARE`] tie, and the one whose centre comes first along the scan's X
//!   (then Y, Z) is kept — said in the record's note, never silently;
//! * with an initial pose (`--init`) every candidate is judged at that pose, refined by the
//!   ICP, and no copy is searched: the user chose;
//! * a candidate that explains less than [`MIN_SHARE`] of the surface, or less than
//!   [`MIN_SEEN`] of the surface that faces the scanner where it lies, is no part: the scan is
//!   refused in one line, except where the segmentation by size alone would have passed it
//!   (a cluster of the part's size, or one object alone without a table, which the
//!   registration then judges as before). A lone cluster whose rest holds no object passes
//!   unchanged, and a cluster of the part's size with nothing touching it stays as
//!   [`segment`] made it, so that clean scans and plain clutter fit as they did.
//!
//! Reproducible: the registration is seeded and its sums ordered, candidates are taken in
//! cluster order, ties are broken by position.

use super::carve::{self, on_part};
use crate::fit::registration::verify::refine;
use crate::fit::registration::within::EXPLAIN_DISTANCE;
use crate::fit::registration::within::{register_within, share_cloud, Explained, SurfaceShare};
use crate::fit::registration::{subsample, FIT_DISTANCE, MIN_POINTS};
use crate::geometry::distance::MeshDistance;
use crate::geometry::edges::SharpEdges;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::scan::segment::select::{box_extents, SelectOptions};
use crate::scan::segment::touching::holds_object;
use crate::scan::segment::{
    segment, segment_touching, BodySize, PointClass, SegmentError, SegmentOptions, Segmentation,
    TouchingCopy, TouchingRecord,
};

/// A candidate explains the part when the CAD explains at least this share of its own
/// surface in it (a part on a table shows 25–65 % of its surface to the scanner; the frame
/// on its side between two blocks, 24 %) …
pub const MIN_SHARE: f64 = 0.2;
/// … and at least this share of its surface that faces the scanner at the pose (up within
/// 45°, under neither the part itself nor anything scanned 3 mm or more above it), which the
/// scanner must have seen: the right pose explains 98–100 % of it, a pose tilted by 2.5° or
/// a wall's thickness low 0–65 %, the bar placed on the frame and a block 64 %.
pub const MIN_SEEN: f64 = 0.85;
/// Two copies whose shares differ by no more than this explain the part equally.
pub const TIE_SHARE: f64 = 0.02;
/// A point both copies could hold goes to the one whose nominal surface it lies this much
/// nearer, mm (warpage moves walls by tenths of a mm).
pub const SHARED_MARGIN_MM: f64 = 0.25;
/// Rounds of cutting two copies apart and refining their poses.
const SPLIT_ROUNDS: usize = 2;
/// Clusters whose boxes lie this close to a candidate's are searched with it, mm.
pub const NEIGHBOUR_MM: f64 = 4.0;

/// What the search works with: the scan, the CAD, its surface samples and sharp edges, the
/// cluster of every point.
struct Search<'a> {
    points: &'a [Point3],
    target: &'a MeshDistance,
    edges: SharpEdges,
    cad: Cuboid,
    surface: SurfaceShare,
    /// Indices of the points in clusters (not table, not specks).
    objects: Vec<usize>,
    /// The cluster of each point (`usize::MAX`: none).
    cluster_of: Vec<usize>,
    /// Up in the scan frame: the table's normal, else the scanner's +Z.
    up: Vector3,
}

impl Search<'_> {
    /// The share of the CAD's surface that the points `which` explain at `pose`.
    fn share(&self, which: impl Iterator<Item = usize>, pose: &Isometry3) -> f64 {
        let pts: Vec<Point3> = which.map(|i| self.points[i]).collect();
        let cloud = share_cloud(&pts, self.cad.diagonal() / 100.0);
        self.surface.share(&cloud, pose, EXPLAIN_DISTANCE)
    }

    /// The shares of the CAD's surface, and of its surface facing the scanner, that the
    /// points `which` explain at `pose`.
    fn shares(&self, which: impl Iterator<Item = usize>, pose: &Isometry3) -> (f64, Option<f64>) {
        let pts: Vec<Point3> = which.map(|i| self.points[i]).collect();
        let cloud = share_cloud(&pts, self.cad.diagonal() / 100.0);
        (self.surface).shares((&cloud, EXPLAIN_DISTANCE), pose, &self.up, self.target)
    }

    /// The two copies' cuts made exclusive: a point either holds goes to the copy whose
    /// nominal surface it lies nearer by [`SHARED_MARGIN_MM`], else to neither — where two
    /// copies touch, a wall of one lies within the other's gate (its hidden face), and a
    /// point between the two nominal surfaces (a warped wall) could be either's.
    fn split_shared(
        &self,
        (a, mask_a): (&Isometry3, &mut [bool]),
        (b, mask_b): (&Isometry3, &mut [bool]),
    ) {
        let either: Vec<usize> = self
            .objects
            .iter()
            .copied()
            .filter(|&i| mask_a[i] || mask_b[i])
            .collect();
        let at = |pose: &Isometry3| -> Vec<f64> {
            let moved: Vec<Point3> = either.iter().map(|&i| pose * self.points[i]).collect();
            self.target
                .closest_batch(&moved)
                .iter()
                .map(|c| c.signed_distance.abs())
                .collect()
        };
        let (da, db) = (at(a), at(b));
        for (k, &i) in either.iter().enumerate() {
            if da[k] + SHARED_MARGIN_MM > db[k] {
                mask_a[i] = false;
            }
            if db[k] + SHARED_MARGIN_MM > da[k] {
                mask_b[i] = false;
            }
        }
    }

    /// The points of every cluster on the part at `pose`, within `gate` along the normal.
    fn cut_at(&self, pose: &Isometry3, gate: f64) -> Vec<bool> {
        on_part(
            self.points,
            &self.objects,
            (pose, gate),
            self.target,
            &self.edges,
        )
    }

    /// `pose` refined by the robust ICP on the points of `mask`, and the along gate of their
    /// distances there ([`carve::along_gate`]); `pose` and the least gate when too few.
    fn refine_on(&self, mask: &[bool], pose: &Isometry3) -> (Isometry3, f64) {
        let kept: Vec<Point3> = self
            .objects
            .iter()
            .filter(|&&i| mask[i])
            .map(|&i| self.points[i])
            .collect();
        let sub = subsample(&kept, 20_000);
        if sub.len() < MIN_POINTS {
            return (*pose, carve::MIN_ALONG_MM);
        }
        let refined = refine(&sub, self.target, pose, &[FIT_DISTANCE], 30).scan_to_cad;
        let moved: Vec<Point3> = sub.iter().map(|p| refined * p).collect();
        let dist: Vec<f64> = self
            .target
            .closest_batch(&moved)
            .iter()
            .map(|c| c.signed_distance)
            .collect();
        (refined, carve::along_gate(&dist))
    }

    /// The cut at `pose` ([`carve`]): the points of every cluster on the part at the least
    /// gate, the pose refined on them, and the cut again there at the gate of their
    /// distances. The mask and the refined pose.
    fn cut(&self, pose: &Isometry3) -> (Vec<bool>, Isometry3) {
        let first = self.cut_at(pose, carve::MIN_ALONG_MM);
        let (refined, gate) = self.refine_on(&first, pose);
        (self.cut_at(&refined, gate), refined)
    }

    /// The cuts of two copies that touch, made exclusive ([`Search::split_shared`]) and each
    /// pose refined on its own points, in [`SPLIT_ROUNDS`] rounds: a copy's cut holds the
    /// other's wall at first, which pulls its pose towards it.
    fn split_copies(
        &self,
        a: (&mut Isometry3, &mut Vec<bool>),
        b: (&mut Isometry3, &mut Vec<bool>),
    ) {
        let ((pa, ma), (pb, mb)) = (a, b);
        for _ in 0..SPLIT_ROUNDS {
            self.split_shared((pa, ma), (pb, mb));
            let (qa, ga) = self.refine_on(ma, pa);
            let (qb, gb) = self.refine_on(mb, pb);
            (*pa, *pb) = (qa, qb);
            *ma = self.cut_at(pa, ga);
            *mb = self.cut_at(pb, gb);
        }
        self.split_shared((pa, ma), (pb, mb));
    }
}

/// A candidate: its own clusters (the size matches together, or one larger), searched with
/// its neighbours.
struct Unit {
    clusters: Vec<usize>,
    /// The clusters the segmentation gave the part by size.
    matched: bool,
    /// Points of its clusters and their neighbours.
    index: Vec<usize>,
    best: Option<Explained>,
    /// At the best pose, the share of the surface facing the scanner its points explain.
    seen: Option<f64>,
}

impl Unit {
    fn points(&self, search: &Search) -> Vec<Point3> {
        self.index.iter().map(|&i| search.points[i]).collect()
    }

    fn owns(&self, search: &Search, i: usize) -> bool {
        self.clusters.contains(&search.cluster_of[i])
    }
}

/// One view's segmentation against the single body `cad` (mesh index `target`), the part
/// searched for in the clusters that could hold it (see the module doc). `scan` names the
/// view in the record's note, which the caller says (a warning: what touched the part was
/// left out).
pub fn segment_view(
    scan: &str,
    points: &[Point3],
    cad: &TriMesh,
    target: &MeshDistance,
    initial: Option<&Isometry3>,
    opts: &SegmentOptions,
) -> Result<Segmentation, SegmentError> {
    let body = BodySize::of_mesh(cad);
    let mut seg = segment_touching(points, &body, opts)?;
    if seg.candidates.is_empty() {
        return Ok(seg);
    }
    let _span = tracing::debug_span!("touching", scan, candidates = seg.candidates.len()).entered();
    let search = prepare(&seg, points, cad, target);
    let mut units = units(&seg, &search);
    for u in &mut units {
        (u.best, u.seen) = explain(u, &search, initial);
        tracing::debug!(
            clusters = ?u.clusters,
            matched = u.matched,
            points = u.index.len(),
            share = ?u.best.map(|b| b.share),
            seen = ?u.seen,
            "candidate searched"
        );
    }
    let Some(win) = winner(&units) else {
        return fallback(seg, points, &body, opts, &units);
    };
    let unit = &units[win];
    let (mut mask, mut pose) =
        search.cut(&unit.best.map_or(Isometry3::identity(), |b| b.scan_to_cad));
    let rest: Vec<Point3> = unit
        .index
        .iter()
        .filter(|&&i| !mask[i])
        .map(|&i| points[i])
        .collect();
    if !holds_object(&rest, opts) {
        return stand_whole(seg, scan, &search, unit, &mask, (&pose, &body, opts));
    }
    let mut copy = None;
    if initial.is_none() {
        if let Some((mut other_mask, mut other_pose)) = other_copy(&search, (&rest, &mask), &body) {
            search.split_copies((&mut pose, &mut mask), (&mut other_pose, &mut other_mask));
            let (keep_other, mut c) =
                choose_copy(&search, (&pose, &mask), (&other_pose, &other_mask));
            if keep_other {
                std::mem::swap(&mut mask, &mut other_mask);
                pose = other_pose;
            }
            c.points = search.objects.iter().filter(|&&i| other_mask[i]).count();
            copy = Some(c);
        }
    }
    let record = record(
        scan,
        &seg,
        &search,
        (unit, false, units.len()),
        &mask,
        &pose,
        copy,
    );
    seg.settle_touching(&[], &mask, Some(record));
    Ok(seg)
}

/// The search's view of the scan: the CAD's samples and edges, the points of every cluster.
fn prepare<'a>(
    seg: &Segmentation,
    points: &'a [Point3],
    cad: &TriMesh,
    target: &'a MeshDistance,
) -> Search<'a> {
    let bbox = cad.bounding_box();
    let cluster_of: Vec<usize> = seg
        .class
        .iter()
        .map(|c| match c {
            PointClass::Other(k) => *k as usize,
            _ => usize::MAX,
        })
        .collect();
    Search {
        points,
        target,
        edges: SharpEdges::new(cad),
        cad: bbox,
        surface: SurfaceShare::new(target, bbox.diagonal() / 100.0),
        objects: (0..points.len())
            .filter(|&i| cluster_of[i] != usize::MAX)
            .collect(),
        cluster_of,
        up: seg.tables.first().map_or_else(Vector3::z, |t| t.normal),
    }
}

/// The candidates: the clusters that matched the part's size (one unit), then each larger
/// cluster; each with its neighbours' points.
fn units(seg: &Segmentation, search: &Search) -> Vec<Unit> {
    let n = seg.clusters.len();
    let boxes: Vec<Option<Cuboid>> = {
        let mut pts: Vec<Vec<Point3>> = vec![Vec::new(); n];
        for &i in &search.objects {
            pts[search.cluster_of[i]].push(search.points[i]);
        }
        pts.iter().map(Cuboid::bounding).collect()
    };
    let near = |a: usize, b: usize| match (&boxes[a], &boxes[b]) {
        (Some(x), Some(y)) => (0..3)
            .all(|k| x.min[k] - NEIGHBOUR_MM <= y.max[k] && y.min[k] - NEIGHBOUR_MM <= x.max[k]),
        _ => false,
    };
    let unit = |clusters: Vec<usize>, matched: bool| {
        let with: Vec<bool> = (0..n)
            .map(|j| clusters.iter().any(|&c| c == j || near(c, j)))
            .collect();
        let index = search
            .objects
            .iter()
            .copied()
            .filter(|&i| with[search.cluster_of[i]])
            .collect();
        Unit {
            clusters,
            matched,
            index,
            best: None,
            seen: None,
        }
    };
    let matched: Vec<usize> = seg
        .candidates
        .iter()
        .copied()
        .filter(|&k| seg.clusters[k].body.is_some())
        .collect();
    let mut out = Vec::new();
    if !matched.is_empty() {
        out.push(unit(matched, true));
    }
    for &c in seg
        .candidates
        .iter()
        .filter(|&&k| seg.clusters[k].body.is_none())
    {
        out.push(unit(vec![c], false));
    }
    out
}

/// The best pose of the part in a candidate, and the share of the surface facing the scanner
/// its points explain there: at the initial pose refined by the ICP; else of the
/// registration's poses (best share first) the first whose share facing the scanner reaches
/// [`MIN_SEEN`] (a pose that matched the part's top to an inner face of its own wall explains
/// as much of it, and leaves the top where the scanner saw nothing), or the first. None when
/// it has too few points.
fn explain(
    unit: &Unit,
    search: &Search,
    initial: Option<&Isometry3>,
) -> (Option<Explained>, Option<f64>) {
    let pts = unit.points(search);
    let found = match initial {
        Some(init) => {
            let sub = subsample(&pts, 20_000);
            if sub.len() < MIN_POINTS {
                return (None, None);
            }
            let gates = [2.0 * FIT_DISTANCE, FIT_DISTANCE];
            let r = refine(&sub, search.target, init, &gates, 20);
            vec![Explained {
                scan_to_cad: r.scan_to_cad,
                share: search.share(unit.index.iter().copied(), &r.scan_to_cad),
                cost: r.trimmed_cost,
            }]
        }
        None => register_within(&pts, search.target, &search.cad).unwrap_or_default(),
    };
    let mut first = None;
    for e in found {
        let seen = search.shares(unit.index.iter().copied(), &e.scan_to_cad).1;
        if seen.is_none_or(|s| s >= MIN_SEEN) {
            return (Some(e), seen);
        }
        first.get_or_insert((e, seen));
    }
    first.map_or((None, None), |(e, s)| (Some(e), s))
}

/// Whether a candidate's best pose explains the part: [`MIN_SHARE`] of its surface and
/// [`MIN_SEEN`] of what faces the scanner (where anything does).
fn explains(u: &Unit) -> bool {
    u.best.is_some_and(|b| b.share >= MIN_SHARE) && u.seen.is_none_or(|s| s >= MIN_SEEN)
}

/// Of the candidates that explain the part, the one whose best pose explains the most of
/// its surface (equal shares: the first).
fn winner(units: &[Unit]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (k, u) in units.iter().enumerate().filter(|(_, u)| explains(u)) {
        let share = u.best.map_or(0.0, |b| b.share);
        if best.is_none_or(|(_, s)| share > s) {
            best = Some((k, share));
        }
    }
    best.map(|(k, _)| k)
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
) -> Result<Segmentation, SegmentError> {
    if units.iter().any(|u| u.matched) {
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
    // the candidate that came nearest, by its share
    let near = units.iter().filter(|u| u.best.is_some()).max_by(|a, b| {
        let s = |u: &Unit| u.best.map_or(0.0, |b| b.share);
        s(a).total_cmp(&s(b))
    });
    Err(SegmentError::PartNotExplained {
        extent: body.extent_mm,
        candidates,
        share: near.and_then(|u| u.best).map_or(0.0, |b| b.share),
        seen: near.and_then(|u| u.seen).unwrap_or(0.0),
        needed: [MIN_SHARE, MIN_SEEN],
        found: seg.found_text(),
    })
}

/// The winner's rest holds no object: nothing touches it, and its clusters stand whole; the
/// points of other clusters on the part join them (with a record), else the scan is what the
/// segmentation made of it — unchanged for a lone cluster, [`segment`]'s for clusters of the
/// part's size.
fn stand_whole(
    mut seg: Segmentation,
    scan: &str,
    search: &Search,
    unit: &Unit,
    mask: &[bool],
    (pose, body, opts): (&Isometry3, &BodySize, &SegmentOptions),
) -> Result<Segmentation, SegmentError> {
    let fragments = search
        .objects
        .iter()
        .any(|&i| mask[i] && !unit.owns(search, i));
    if !fragments {
        if seg.lone() && !unit.matched {
            seg.pass_unchanged();
            return Ok(seg);
        }
        if unit.matched {
            return segment(search.points, std::slice::from_ref(body), opts);
        }
    }
    let record = fragments.then(|| record(scan, &seg, search, (unit, true, 1), mask, pose, None));
    seg.settle_touching(&unit.clusters, mask, record);
    Ok(seg)
}

/// Another copy of the part in `rest` (what the winner and its neighbours hold off the
/// part, whose points on it are `mask`): its cut and refined pose ([`Search::cut`]), when
/// `rest` is long enough to hold the part (as a candidate cluster must be), the CAD explains
/// at least [`MIN_SHARE`] of its surface there and [`MIN_SEEN`] of what faces the scanner,
/// and most of its points are not the part's already.
fn other_copy(
    search: &Search,
    (rest, mask): (&[Point3], &[bool]),
    body: &BodySize,
) -> Option<(Vec<bool>, Isometry3)> {
    let extent = box_extents(&subsample(rest, 20_000), None);
    if extent[0] < SelectOptions::default().min_cover * body.extent_mm[0] {
        return None;
    }
    let found = register_within(rest, search.target, &search.cad).ok()?;
    let best = *found.first()?;
    if best.share < MIN_SHARE {
        return None;
    }
    let (other, pose) = search.cut(&best.scan_to_cad);
    // a copy must show what faces the scanner, as the part must: the frame laid across two
    // blocks explains a quarter of its surface on their faces, and none of its top
    let on_copy = search.objects.iter().copied().filter(|&i| other[i]);
    let seen = search.shares(on_copy, &pose).1;
    if seen.is_some_and(|s| s < MIN_SEEN) {
        return None;
    }
    let theirs = search.objects.iter().filter(|&&i| other[i]).count();
    let shared = search
        .objects
        .iter()
        .filter(|&&i| other[i] && mask[i])
        .count();
    (2 * shared < theirs).then_some((other, pose))
}

/// Which of two copies to keep: the one at `pose` (its points on the part `mask`) or the
/// `other` (its own). Each explains its share over the points not on the other; the one that explains
/// more, and within [`TIE_SHARE`] the one whose centre (the CAD box's, at its pose) comes
/// first along the scan's X, then Y, then Z (centres within 1 mm tie on an axis). True to
/// keep the other; the copy's record (its points still to count).
fn choose_copy(
    search: &Search,
    (pose, mask): (&Isometry3, &[bool]),
    (other, other_mask): (&Isometry3, &[bool]),
) -> (bool, TouchingCopy) {
    let here = search.share(not_on(&search.objects, other_mask), pose);
    let there = search.share(not_on(&search.objects, mask), other);
    let pct = |s: f64| format!("{:.1} %", 100.0 * s);
    let tie = (here - there).abs() <= TIE_SHARE;
    let (keep_other, chosen_by) = if !tie {
        let keep_other = there > here;
        let (a, b) = if keep_other {
            (there, here)
        } else {
            (here, there)
        };
        let rule = format!(
            "the copy kept explains more of the part's surface ({} against {})",
            pct(a),
            pct(b)
        );
        (keep_other, rule)
    } else {
        let c = search.cad.center();
        let (p, q) = (pose.inverse() * c, other.inverse() * c);
        let axis = (0..3).find(|&a| (p[a] - q[a]).abs() > 1.0).unwrap_or(0);
        let keep_other = q[axis] < p[axis];
        let (a, b) = if keep_other {
            (q[axis], p[axis])
        } else {
            (p[axis], q[axis])
        };
        let name = ["x", "y", "z"][axis];
        let rule = format!(
            "two copies explain the part equally ({} and {} of its surface): kept the one whose centre comes first along the scan's {} ({name} = {a:.1} mm, the other's {b:.1} mm)",
            pct(here),
            pct(there),
            name.to_ascii_uppercase()
        );
        (keep_other, rule)
    };
    let copy = TouchingCopy {
        points: 0,
        surface_explained: (if keep_other { here } else { there } * 1e4).round() / 1e4,
        tie,
        chosen_by,
    };
    (keep_other, copy)
}

/// The points of `objects` that `mask` does not hold.
fn not_on<'a>(objects: &'a [usize], mask: &'a [bool]) -> impl Iterator<Item = usize> + 'a {
    objects.iter().copied().filter(move |&i| !mask[i])
}

/// The record of the cut: the winner `unit`'s clusters (kept `whole`, or their points on the
/// part), what was kept of other clusters, what was left out of the clusters that gave the
/// part points, the share the kept points explain, the copy left out; and the note.
fn record(
    scan: &str,
    seg: &Segmentation,
    search: &Search,
    (unit, whole, candidates): (&Unit, bool, usize),
    mask: &[bool],
    pose: &Isometry3,
    copy: Option<TouchingCopy>,
) -> TouchingRecord {
    let kept_at = |i: usize| mask[i] || (whole && unit.owns(search, i));
    let mut gave = vec![false; seg.clusters.len()];
    for &c in &unit.clusters {
        gave[c] = true;
    }
    for &i in &search.objects {
        if kept_at(i) {
            gave[search.cluster_of[i]] = true;
        }
    }
    let own_points = search.objects.iter().filter(|&&i| unit.owns(search, i));
    let cluster_points = own_points.clone().count();
    let kept = own_points.filter(|&&i| kept_at(i)).count();
    let kept_all = search.objects.iter().copied().filter(|&i| kept_at(i));
    let from_others = kept_all.clone().count() - kept;
    let left_out = search
        .objects
        .iter()
        .filter(|&&i| gave[search.cluster_of[i]] && !kept_at(i))
        .count();
    let (share, seen) = search.shares(kept_all, pose);
    let e = seg.clusters[unit.clusters[0]].extent_mm;
    let shared = gave.iter().filter(|&&g| g).count();
    let shared_points = kept + from_others + left_out;
    let note = match &copy {
        None if whole => format!(
            "{scan}: {from_others} points of clusters beside the part's lie on the registered part and were kept with it (together they explain {:.1} % of its surface); the rest of those clusters, {left_out} points, is left out as touching the part",
            100.0 * share
        ),
        None => format!(
            "{scan}: the part touches another object: of the {shared_points} points of the {shared} cluster(s) they make, kept the {} on the registered part, which explain {:.1} % of its surface, and left out the other {left_out} as touching it",
            kept + from_others,
            100.0 * share
        ),
        Some(k) => format!(
            "{scan}: another copy of the part touches it: {}; left out the other's {} points; give --init with a pose of the other to fit that one",
            k.chosen_by, k.points
        ),
    };
    TouchingRecord {
        cluster: unit.clusters[0],
        cluster_points,
        cluster_extent_mm: e.map(|v| (v * 10.0).round() / 10.0),
        kept,
        left_out,
        kept_from_other_clusters: from_others,
        surface_explained: (share * 1e4).round() / 1e4,
        facing_up_explained: seen.map(|v| (v * 1e4).round() / 1e4),
        candidates,
        copy,
        note,
    }
}
