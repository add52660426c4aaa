//! Segmentation of a scan (input conditioning): the table planes, the fixtures and other
//! objects in the scanner's field of view, and which of the clusters are the part — or the
//! parts, one per body of a build job. Scan frame, mm.
//!
//! The stages, each a module:
//! 1. [`voxel`] — a voxel hash of the cloud (one linear pass); its cell centroids stand in
//!    for the points in the searches below, so their cost does not grow with the point count.
//! 2. [`plane`] — seeded RANSAC planes with a refit on the inliers; a plane patch is the table
//!    when no face of the part could be that large and the rest of the scene lies on one side.
//!    A point is left out as table when it lies within the tolerance of the plane and its
//!    cell belongs to a table patch or lies at the foot of an object standing on it (centroid
//!    within two cells of the plane), and as "below the table" when it lies beyond a table.
//! 3. [`cluster`] — Euclidean clustering of the remaining cells on a kiddo k-d tree.
//! 4. [`select`] — the clusters that match each body's size (partial views allowed); the
//!    others are left out with their sizes, specks (fewer than `min_cluster_cells` cells) as
//!    outliers.
//! 5. [`touching`] — a part that is clamped, leans on a stop or lies against another part is
//!    one cluster with what touches it, larger than the part: size alone cannot cut it out.
//!    [`segment_touching`] (one body) lists the clusters larger than the part that could hold
//!    it as **candidates** instead of refusing the scan (and instead of passing a lone such
//!    cluster on unchanged), with the clusters of the part's size where the scan holds
//!    anything else (they may hold more than the part); the fit's input conditioning
//!    (`fit::fitting::touching`)
//!    registers the CAD inside each, keeps the candidate that explains the most of the
//!    part's surface and, of every candidate, the points that lie on the registered part;
//!    [`Segmentation::settle_touching`] labels the rest of such a cluster
//!    [`PointClass::Touching`] (left out as "touching the part"). [`segment`] decides by size
//!    alone, as before.
//!
//! **A clean scan passes unchanged**: when no table is found and every sizeable cluster went
//! to a body, the points are returned as they came (not even the specks are dropped), so fits
//! of clean scans stay what they were. Reproducible: no step depends on the thread count
//! (seeded RANSAC, cells numbered in input order, clusters by their first cell).

pub mod cluster;
pub mod condition;
pub mod footprint;
pub mod plane;
pub mod select;
pub mod touching;
pub mod voxel;

use std::fmt;

pub use plane::{PlaneOptions, TablePlane};
pub use select::{BodySize, SelectOptions};
pub use touching::{TouchingCopy, TouchingRecord};

use crate::geometry::{Point3, Vector3};
use voxel::VoxelGrid;

/// Options of [`segment`].
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentOptions {
    /// Cell edge of the plane search, mm (None: the largest body's diagonal / 100, in
    /// [0.5, 2] mm).
    pub plane_cell_mm: Option<f64>,
    /// Objects closer than this (mm) are one cluster; a part's scan must have no hole wider.
    pub cluster_gap_mm: f64,
    /// Clusters of fewer cells (of edge gap/3), or of fewer than two points per cell, are
    /// outliers, not objects.
    pub min_cluster_cells: usize,
    pub plane: PlaneOptions,
    pub select: SelectOptions,
}

impl Default for SegmentOptions {
    fn default() -> Self {
        SegmentOptions {
            plane_cell_mm: None,
            cluster_gap_mm: 2.0,
            min_cluster_cells: 12,
            plane: PlaneOptions::default(),
            select: SelectOptions::default(),
        }
    }
}

/// Where a point went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointClass {
    /// Kept, for body `i`.
    Body(u16),
    /// On table plane `i`.
    Table(u16),
    /// Beyond (below) a table plane.
    BelowTable,
    /// In cluster `i` of [`Segmentation::clusters`], not the part.
    Other(u32),
    /// In a speck too small to be an object.
    Outlier,
    /// In cluster `i` of [`Segmentation::clusters`], which touches the part: the part's points
    /// were taken out of it, these lie off the registered part (a fixture, a stop, another
    /// object or another copy of the part).
    Touching(u32),
}

/// A cluster found in the scan.
#[derive(Clone, Debug, PartialEq)]
pub struct Cluster {
    pub points: usize,
    /// Box extents, sorted, larger first, mm.
    pub extent_mm: [f64; 3],
    /// Centroid of its cells, scan frame.
    pub center: Point3,
    /// The body it was given to.
    pub body: Option<usize>,
}

/// Why points were left out.
#[derive(Clone, Debug, PartialEq)]
pub enum Reason {
    TablePlane {
        plane: usize,
    },
    BelowTable,
    Cluster {
        cluster: usize,
        extent_mm: [f64; 3],
    },
    /// What is left of a cluster the part was found in (see [`PointClass::Touching`]);
    /// `copy`: it holds another copy of the part.
    Touching {
        cluster: usize,
        copy: bool,
    },
    Outlier,
}

/// A group of points left out.
#[derive(Clone, Debug, PartialEq)]
pub struct LeftOut {
    pub reason: Reason,
    pub points: usize,
}

impl fmt::Display for LeftOut {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.reason {
            Reason::TablePlane { .. } => write!(f, "table plane ({} points)", self.points),
            Reason::BelowTable => write!(f, "below the table plane ({} points)", self.points),
            Reason::Cluster { extent_mm: e, .. } => write!(
                f,
                "cluster of {} points, {:.0}×{:.0}×{:.0} mm",
                self.points, e[0], e[1], e[2]
            ),
            Reason::Touching { copy, .. } => write!(
                f,
                "{} ({} points)",
                touching::reason_text(*copy),
                self.points
            ),
            Reason::Outlier => write!(f, "outlier ({} points)", self.points),
        }
    }
}

impl LeftOut {
    /// The reason as the fit file says it: "table plane", "below the table plane",
    /// "cluster of N points, A×B×C mm", "touching the part (a fixture or another object)",
    /// "another copy of the part, touching it", "outlier".
    pub fn reason_text(&self) -> String {
        match &self.reason {
            Reason::TablePlane { .. } => "table plane".into(),
            Reason::BelowTable => "below the table plane".into(),
            Reason::Cluster { .. } => self.to_string(),
            Reason::Touching { copy, .. } => touching::reason_text(*copy).into(),
            Reason::Outlier => "outlier".into(),
        }
    }
}

/// The outcome of [`segment`].
#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    pub points_in: usize,
    /// True when nothing was left out: the points pass as they came.
    pub unchanged: bool,
    pub tables: Vec<TablePlane>,
    pub clusters: Vec<Cluster>,
    /// Per input point (empty when `unchanged`).
    pub class: Vec<PointClass>,
    /// Points kept per body.
    pub kept: Vec<usize>,
    pub left_out: Vec<LeftOut>,
    /// Clusters (indices into `clusters`) to be searched for the part ([`segment_touching`]):
    /// those of its size (`Cluster::body` set) where anything else is in the scan, and those
    /// larger than the part that could hold it; every cluster's points are
    /// [`PointClass::Other`] until [`Segmentation::settle_touching`].
    pub candidates: Vec<usize>,
    /// How a part found inside a cluster larger than it was cut out of it.
    pub touching: Option<TouchingRecord>,
}

impl Segmentation {
    /// The points of body `b` (all of them when unchanged).
    pub fn body_points(&self, points: &[Point3], b: usize) -> Vec<Point3> {
        if self.unchanged {
            return points.to_vec();
        }
        let want = PointClass::Body(b as u16);
        points
            .iter()
            .zip(&self.class)
            .filter(|(_, c)| **c == want)
            .map(|(p, _)| *p)
            .collect()
    }

    /// Which of the `n` points given to the segmentation are body `b`'s, in their order (all
    /// of them when it changed nothing): the mask of [`Self::body_points`], for what travels
    /// with the points (a scanned mesh's weights).
    pub fn body_mask(&self, n: usize, b: usize) -> Vec<bool> {
        if self.unchanged {
            return vec![true; n];
        }
        let want = PointClass::Body(b as u16);
        self.class.iter().map(|c| *c == want).collect()
    }

    /// What was found, for messages: "a table plane (N points), clusters of …".
    pub fn found_text(&self) -> String {
        let n: usize = self
            .left_out
            .iter()
            .filter(|l| matches!(l.reason, Reason::TablePlane { .. }))
            .map(|l| l.points)
            .sum();
        self.found_text_with(n)
    }

    fn found_text_with(&self, n: usize) -> String {
        let mut parts: Vec<String> = Vec::new();
        if !self.tables.is_empty() {
            parts.push(format!("{} table plane(s) ({n} points)", self.tables.len()));
        }
        let mut sizeable: Vec<&Cluster> = self.clusters.iter().collect();
        sizeable.sort_by_key(|c| std::cmp::Reverse(c.points));
        if sizeable.is_empty() {
            parts.push("no cluster".into());
        }
        for c in sizeable.iter().take(6) {
            let e = c.extent_mm;
            parts.push(format!(
                "a cluster of {} points, {:.0}×{:.0}×{:.0} mm",
                c.points, e[0], e[1], e[2]
            ));
        }
        if sizeable.len() > 6 {
            parts.push(format!("{} smaller clusters", sizeable.len() - 6));
        }
        parts.join(", ")
    }
}

/// Why a scan could not be segmented.
#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    #[error("the scan holds no cluster the size of the part ({:.0}×{:.0}×{:.0} mm), and inside the {candidates} that could hold it the part, where it explains the most, explains {:.0} % of its surface and {:.0} % of what it would show the scanner (at least {:.0} % and {:.0} % needed): found {found}; if the part touches a fixture or another part, move them 4 mm or more apart and scan again, else check that the scan is of this part", extent[0], extent[1], extent[2], 100.0 * share, 100.0 * seen, 100.0 * needed[0], 100.0 * needed[1])]
    PartNotExplained {
        extent: [f64; 3],
        /// "cluster of N points, A×B×C mm" or "N clusters".
        candidates: String,
        /// The share of the part's surface explained, and of its surface facing the scanner.
        share: f64,
        seen: f64,
        needed: [f64; 2],
        found: String,
    },
    #[error("the scan holds no cluster the size of {what} ({:.0}×{:.0}×{:.0} mm): found {found}", extent[0], extent[1], extent[2])]
    PartNotFound {
        what: String,
        extent: [f64; 3],
        found: String,
    },
    #[error("segment: no body given")]
    NoBodies,
}

/// Splits `points` (scan frame) into the table, other objects, outliers and the clusters of
/// each of `bodies` (see the module doc). Fails when a body finds no cluster.
pub fn segment(
    points: &[Point3],
    bodies: &[BodySize],
    opts: &SegmentOptions,
) -> Result<Segmentation, SegmentError> {
    segment_with(points, bodies, opts, false)
}

/// [`segment`] for one body, where a cluster larger than the part that could hold it is a
/// candidate ([`Segmentation::candidates`], at most [`touching::MAX_CANDIDATES`]) rather
/// than a refusal or, alone in a scan without a table, a pass unchanged; where there is
/// such a cluster or any clutter, the clusters of the part's size are candidates too, and
/// every cluster's points are labelled [`PointClass::Other`]. Otherwise (a clean scan, a
/// scan without the part) [`segment`]'s outcome.
pub fn segment_touching(
    points: &[Point3],
    body: &BodySize,
    opts: &SegmentOptions,
) -> Result<Segmentation, SegmentError> {
    segment_with(points, std::slice::from_ref(body), opts, true)
}

fn segment_with(
    points: &[Point3],
    bodies: &[BodySize],
    opts: &SegmentOptions,
    touching: bool,
) -> Result<Segmentation, SegmentError> {
    let largest = bodies
        .iter()
        .copied()
        .max_by(|a, b| a.diagonal().total_cmp(&b.diagonal()))
        .ok_or(SegmentError::NoBodies)?;
    // 1–2. tables on a coarse voxel grid
    let (tables, class) = remove_tables(points, &largest, opts);
    // 3. clusters of what is left, on a finer grid
    let up: Option<Vector3> = tables.first().map(|t| t.normal);
    let objects = find_objects(points, &class, up.as_ref(), opts);
    // 4. which clusters are the bodies
    let mut picked = pick_bodies(&objects, bodies, up.as_ref(), opts);
    let mut seg = Segmentation {
        points_in: points.len(),
        unchanged: false,
        tables,
        clusters: std::mem::take(&mut picked.clusters),
        class: vec![],
        kept: vec![0; bodies.len()],
        left_out: vec![],
        candidates: vec![],
        touching: None,
    };
    // clusters larger than the part: candidates, to be searched for it by the registration
    if touching {
        seg.candidates = touching::candidates(&seg.clusters, &bodies[0], &opts.select);
        // the clusters of the part's size may hold more than the part (a second copy beside
        // it, of which the scan saw the top faces only): searched too, where anything else
        // is in the scan
        let matched = (0..seg.clusters.len()).filter(|&k| seg.clusters[k].body.is_some());
        let matched: Vec<usize> = matched.collect();
        let clutter = !seg.tables.is_empty() || seg.clusters.iter().any(|c| c.body.is_none());
        if !matched.is_empty() && clutter {
            seg.candidates.splice(0..0, matched);
        }
    }
    if !seg.candidates.is_empty() {
        // every cluster's points as another object's, the body's too: which of them are the
        // part is the registration's to say (`Cluster::body` still names the size matches)
        picked.body_of = vec![None; objects.len()];
        let class = label_points(class, &objects, &picked);
        seg.left_out = tally(&class, &seg);
        seg.class = class;
        return Ok(seg);
    }
    // one object and no table: there is nothing to separate, and whether the object is the
    // part is the registration's to judge (a dense or noisy view can fail the size test)
    let sizeable = objects.eligible.iter().filter(|&&e| e).count();
    if bodies.len() == 1 && seg.tables.is_empty() && sizeable <= 1 {
        seg.unchanged = true;
        seg.kept = vec![points.len()];
        return Ok(seg);
    }
    if let Some(b) = picked.of_body.iter().position(Vec::is_empty) {
        let table_points = class
            .iter()
            .filter(|c| matches!(c, Some(PointClass::Table(_))))
            .count();
        return Err(SegmentError::PartNotFound {
            what: if bodies.len() == 1 {
                "the part".into()
            } else {
                format!("body {b}")
            },
            extent: bodies[b].extent_mm,
            found: seg.found_text_with(table_points),
        });
    }
    let clutter = !seg.tables.is_empty()
        || (0..objects.len()).any(|c| objects.eligible[c] && picked.body_of[c].is_none());
    // nothing to leave out: one body keeps every point; several bodies still need their
    // points told apart (a build job scanned without a table)
    if !clutter && bodies.len() == 1 {
        seg.unchanged = true;
        seg.kept = vec![points.len()];
        return Ok(seg);
    }
    let class = label_points(class, &objects, &picked);
    seg.left_out = tally(&class, &seg);
    for c in &class {
        if let PointClass::Body(b) = c {
            seg.kept[*b as usize] += 1;
        }
    }
    seg.class = class;
    Ok(seg)
}

fn finite(p: &Point3) -> bool {
    p.coords.iter().all(|v| v.is_finite())
}

/// Stages 1–2: the table planes, found on the representatives of a coarse voxel grid, and
/// per point its class when it is table, below a table or not finite (None: left for the
/// clusters).
fn remove_tables(
    points: &[Point3],
    largest: &BodySize,
    opts: &SegmentOptions,
) -> (Vec<TablePlane>, Vec<Option<PointClass>>) {
    let cell = opts
        .plane_cell_mm
        .unwrap_or_else(|| (largest.diagonal() / 100.0).clamp(0.5, 2.0));
    let coarse = VoxelGrid::new(points, cell, |i| finite(&points[i]));
    let limits = plane::FaceLimits::of_part(largest.diagonal(), largest.area_mm2);
    let (tables, owner, footprints) = plane::find_tables(
        &coarse.centroids,
        &coarse.counts,
        cell,
        &limits,
        &opts.plane,
    );
    let tol = opts.plane.tolerance;
    let mut class: Vec<Option<PointClass>> = vec![None; points.len()];
    if tables.is_empty() {
        return (tables, class);
    }
    for (i, p) in points.iter().enumerate() {
        let c = coarse.cell_of[i];
        if c == u32::MAX {
            class[i] = Some(PointClass::Outlier);
            continue;
        }
        if let Some(k) = owner[c as usize] {
            if tables[k].signed_distance(p).abs() <= tol {
                class[i] = Some(PointClass::Table(k as u16));
                continue;
            }
        }
        // a cell at the foot of an object holds table points too: its centroid is
        // raised by the object's points, so the cell did not join the patch
        // (within the table's outline: a part beside a step of the table is not at its foot)
        let centroid = &coarse.centroids[c as usize];
        if let Some(k) = tables.iter().zip(&footprints).position(|(t, f)| {
            t.signed_distance(p).abs() <= tol
                && t.signed_distance(centroid) <= 2.0 * cell
                && f.covers(p)
        }) {
            class[i] = Some(PointClass::Table(k as u16));
            continue;
        }
        // a table hides what is beneath it, and only that
        if tables
            .iter()
            .zip(&footprints)
            .any(|(t, f)| t.signed_distance(p) < -tol && f.covers(p))
        {
            class[i] = Some(PointClass::BelowTable);
        }
    }
    (tables, class)
}

/// The clusters of stage 3, on the fine grid of the points not yet classed.
struct Objects {
    /// Fine cell of each point (`u32::MAX`: classed before, or not finite).
    cell_of: Vec<u32>,
    /// Cluster of each fine cell (`u32::MAX`: a sparse cell, an outlier).
    labels: Vec<u32>,
    /// Representatives (fine cell centroids) of each cluster.
    members: Vec<Vec<Point3>>,
    /// Points of each cluster.
    counts: Vec<usize>,
    /// False for specks.
    eligible: Vec<bool>,
    /// Box extents of each eligible cluster (sorted, mm; zeros for specks).
    extents: Vec<[f64; 3]>,
}

impl Objects {
    fn len(&self) -> usize {
        self.members.len()
    }
}

/// Stage 3: Euclidean clusters of the points `class` left open, their sizes and boxes (about
/// `up`, the table's normal, when there is a table).
fn find_objects(
    points: &[Point3],
    class: &[Option<PointClass>],
    up: Option<&Vector3>,
    opts: &SegmentOptions,
) -> Objects {
    let fine_cell = opts.cluster_gap_mm / 3.0;
    let fine = VoxelGrid::new(points, fine_cell, |i| {
        class[i].is_none() && finite(&points[i])
    });
    // sparse cells (scattered outliers) join no clusters: at a dense scan's outlier density
    // they are so many that, within the gap of each other, they join every object into one
    let support = cluster_support(&fine.counts);
    let dense: Vec<usize> = (0..fine.len())
        .filter(|&c| fine.counts[c] >= support)
        .collect();
    let reps: Vec<Point3> = dense.iter().map(|&c| fine.centroids[c]).collect();
    let (dense_labels, n_clusters) = cluster::euclidean_clusters(&reps, opts.cluster_gap_mm);
    let mut labels = vec![u32::MAX; fine.len()];
    let mut members: Vec<Vec<Point3>> = vec![Vec::new(); n_clusters];
    let mut counts = vec![0usize; n_clusters];
    for (&c, &l) in dense.iter().zip(&dense_labels) {
        labels[c] = l;
        members[l as usize].push(fine.centroids[c]);
        counts[l as usize] += fine.counts[c] as usize;
    }
    if support > 1 {
        let sparse: Vec<usize> = (0..fine.len())
            .filter(|&c| fine.counts[c] < support)
            .collect();
        attach_sparse(
            &fine.centroids,
            sparse,
            reps,
            dense_labels,
            &mut labels,
            opts,
        );
    }
    // a speck: too few cells, or cells of one or two points (scattered outliers)
    let eligible: Vec<bool> = members
        .iter()
        .zip(&counts)
        .map(|(m, &n)| m.len() >= opts.min_cluster_cells && n >= 2 * m.len())
        .collect();
    let extents: Vec<[f64; 3]> = members
        .iter()
        .zip(&eligible)
        .map(|(m, &e)| {
            if e {
                select::box_extents(&thin(m, 20_000), up)
            } else {
                [0.0; 3]
            }
        })
        .collect();
    for (c, m) in members.iter().enumerate().filter(|(c, _)| eligible[*c]) {
        tracing::debug!(
            cluster = c,
            cells = m.len(),
            points = counts[c],
            extent_mm = ?extents[c],
            "cluster"
        );
    }
    Objects {
        cell_of: fine.cell_of,
        labels,
        members,
        counts,
        eligible,
        extents,
    }
}

/// Stage 4's outcome: the clusters of each body, and the listing of the eligible clusters.
struct Picked {
    of_body: Vec<Vec<usize>>,
    /// Body of each cluster.
    body_of: Vec<Option<usize>>,
    /// Index of each cluster among the eligible ones (`u32::MAX` for specks), for `Other`.
    listed: Vec<u32>,
    /// The eligible clusters, as reported.
    clusters: Vec<Cluster>,
}

/// Stage 4: which clusters are the bodies ([`select::assign`]).
fn pick_bodies(
    objects: &Objects,
    bodies: &[BodySize],
    up: Option<&Vector3>,
    opts: &SegmentOptions,
) -> Picked {
    let of_body = select::assign(
        &objects.members,
        &objects.eligible,
        &objects.extents,
        bodies,
        up,
        &opts.select,
    );
    let n = objects.len();
    let mut body_of = vec![None; n];
    for (b, cs) in of_body.iter().enumerate() {
        for &c in cs {
            body_of[c] = Some(b);
        }
    }
    let clusters: Vec<Cluster> = (0..n)
        .filter(|&c| objects.eligible[c])
        .map(|c| Cluster {
            points: objects.counts[c],
            extent_mm: objects.extents[c],
            center: centroid(&objects.members[c]),
            body: body_of[c],
        })
        .collect();
    let mut k = 0u32;
    let listed: Vec<u32> = objects
        .eligible
        .iter()
        .map(|&e| {
            if !e {
                return u32::MAX;
            }
            k += 1;
            k - 1
        })
        .collect();
    Picked {
        of_body,
        body_of,
        listed,
        clusters,
    }
}

/// The class of every point: the tables' classes, else its cluster's body, other object or
/// speck.
fn label_points(
    class: Vec<Option<PointClass>>,
    objects: &Objects,
    picked: &Picked,
) -> Vec<PointClass> {
    class
        .into_iter()
        .zip(&objects.cell_of)
        .map(|(c, &cell)| {
            c.unwrap_or_else(|| {
                if cell == u32::MAX {
                    return PointClass::Outlier;
                }
                let l = objects.labels[cell as usize];
                if l == u32::MAX {
                    return PointClass::Outlier;
                }
                let l = l as usize;
                match picked.body_of[l] {
                    Some(b) => PointClass::Body(b as u16),
                    None if objects.eligible[l] => PointClass::Other(picked.listed[l]),
                    None => PointClass::Outlier,
                }
            })
        })
        .collect()
}

/// The left-out groups in a fixed order: tables, below, clusters, what touched the part,
/// outliers.
fn tally(class: &[PointClass], seg: &Segmentation) -> Vec<LeftOut> {
    let mut table = vec![0usize; seg.tables.len()];
    let mut other = vec![0usize; seg.clusters.len()];
    let mut touching = vec![0usize; seg.clusters.len()];
    let (mut below, mut outlier) = (0usize, 0usize);
    for c in class {
        match *c {
            PointClass::Table(k) => table[k as usize] += 1,
            PointClass::Other(k) => other[k as usize] += 1,
            PointClass::Touching(k) => touching[k as usize] += 1,
            PointClass::BelowTable => below += 1,
            PointClass::Outlier => outlier += 1,
            PointClass::Body(_) => {}
        }
    }
    let mut out: Vec<LeftOut> = table
        .iter()
        .enumerate()
        .map(|(plane, &points)| LeftOut {
            reason: Reason::TablePlane { plane },
            points,
        })
        .collect();
    if below > 0 {
        out.push(LeftOut {
            reason: Reason::BelowTable,
            points: below,
        });
    }
    for (cluster, &points) in other.iter().enumerate() {
        if points > 0 {
            out.push(LeftOut {
                reason: Reason::Cluster {
                    cluster,
                    extent_mm: seg.clusters[cluster].extent_mm,
                },
                points,
            });
        }
    }
    // the copy of the part left out lies in the cluster the part was found in
    let copy_in = seg
        .touching
        .as_ref()
        .filter(|t| t.copy.is_some())
        .map(|t| t.cluster);
    for (cluster, &points) in touching.iter().enumerate() {
        if points > 0 {
            out.push(LeftOut {
                reason: Reason::Touching {
                    cluster,
                    copy: copy_in == Some(cluster),
                },
                points,
            });
        }
    }
    if outlier > 0 {
        out.push(LeftOut {
            reason: Reason::Outlier,
            points: outlier,
        });
    }
    out
}

/// Rounds of [`attach_sparse`]: how many gaps a face too sparse for the clustering may
/// reach beyond its object's dense cells.
const ATTACH_ROUNDS: usize = 4;

/// Sparse cells next to an object (a face seen at grazing incidence) are the object's, but
/// neither count for its size nor join it to another: in each of [`ATTACH_ROUNDS`] rounds,
/// every sparse cell still loose takes the label of the nearest cell labelled in the round
/// before (at first, the dense cells `reps` with `rep_labels`) within the gap.
fn attach_sparse(
    centroids: &[Point3],
    mut loose: Vec<usize>,
    mut frontier: Vec<Point3>,
    mut frontier_labels: Vec<u32>,
    labels: &mut [u32],
    opts: &SegmentOptions,
) {
    for _ in 0..ATTACH_ROUNDS {
        if loose.is_empty() || frontier.is_empty() {
            break;
        }
        let at: Vec<Point3> = loose.iter().map(|&c| centroids[c]).collect();
        let near = cluster::attach(&frontier, &frontier_labels, &at, opts.cluster_gap_mm);
        frontier.clear();
        frontier_labels.clear();
        let mut still = Vec::new();
        for (&c, l) in loose.iter().zip(near) {
            if l == u32::MAX {
                still.push(c);
            } else {
                labels[c] = l;
                frontier.push(centroids[c]);
                frontier_labels.push(l);
            }
        }
        loose = still;
    }
}

/// Points a fine cell needs to take part in the clustering: a sixteenth of the median
/// point's cell (see [`plane`]'s surface support) when cells hold several points, else one.
/// A sixteenth, not the planes' quarter: a face seen at grazing incidence holds far fewer
/// points per cell than one seen square on, and it must stay with its object; scattered
/// outliers hold one or two points per cell at any scan density.
fn cluster_support(counts: &[u32]) -> u32 {
    let median = plane::median_point_cell(counts);
    if median < 8 {
        1
    } else {
        (median / 16).max(2)
    }
}

fn centroid(pts: &[Point3]) -> Point3 {
    let n = pts.len().max(1) as f64;
    Point3::from(pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n)
}

/// At most `max` of `pts`, every k-th (deterministic).
fn thin(pts: &[Point3], max: usize) -> Vec<Point3> {
    let step = pts.len().div_ceil(max.max(1)).max(1);
    pts.iter().step_by(step).copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Points on the five visible faces of a box (no bottom), `per_mm2` per mm², corner
    /// `at`.
    fn box_points(e: [f64; 3], at: [f64; 3], per_mm2: f64, rng: &mut ChaCha8Rng) -> Vec<Point3> {
        let faces = [
            (e[0] * e[1], 2usize, e[2]),
            (e[0] * e[2], 1, 0.0),
            (e[0] * e[2], 1, e[1]),
            (e[1] * e[2], 0, 0.0),
            (e[1] * e[2], 0, e[0]),
        ];
        let mut pts = Vec::new();
        for (area, axis, level) in faces {
            for _ in 0..(area * per_mm2) as usize {
                let mut q = [
                    rng.random_range(0.0..e[0]),
                    rng.random_range(0.0..e[1]),
                    rng.random_range(0.0..e[2]),
                ];
                q[axis] = level;
                pts.push(Point3::new(at[0] + q[0], at[1] + q[1], at[2] + q[2]));
            }
        }
        pts
    }

    /// Two bodies of a build job scanned without a table and with nothing else: each body's
    /// points are its own (the scene is not passed through unchanged as one object).
    #[test]
    fn two_bodies_without_a_table_are_told_apart() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut pts = box_points([40.0, 20.0, 10.0], [0.0, 5.0, 0.0], 20.0, &mut rng);
        let n_bar = pts.len();
        pts.extend(box_points(
            [30.0, 30.0, 20.0],
            [55.0, 0.0, 0.0],
            20.0,
            &mut rng,
        ));
        let size = |e: [f64; 3]| BodySize {
            extent_mm: e,
            area_mm2: 2.0 * (e[0] * e[1] + e[0] * e[2] + e[1] * e[2]),
        };
        let bodies = [size([40.0, 20.0, 10.0]), size([30.0, 30.0, 20.0])];
        let seg = segment(&pts, &bodies, &SegmentOptions::default()).unwrap();
        assert!(!seg.unchanged);
        assert_eq!(
            seg.kept,
            vec![n_bar, pts.len() - n_bar],
            "{:?}",
            seg.clusters
        );
        assert!(seg.class[..n_bar].iter().all(|c| *c == PointClass::Body(0)));
        assert!(seg.class[n_bar..].iter().all(|c| *c == PointClass::Body(1)));
    }

    /// A dense scan (60 points per mm²) of a 40×20×10 part and a 30×30×20 block 15 mm apart,
    /// no table, in a carpet of outliers (0.15 per mm³, as a 10⁷-point scan's 0.5 %): the
    /// outlier cells, within the 2 mm gap of each other, must not join the two into one
    /// object (a failure seen at that scale: "a cluster of 229×84×21 mm").
    #[test]
    fn an_outlier_carpet_does_not_join_the_objects() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut pts = box_points([40.0, 20.0, 10.0], [0.0, 5.0, 0.0], 60.0, &mut rng);
        let n_part = pts.len();
        pts.extend(box_points(
            [30.0, 30.0, 20.0],
            [55.0, 0.0, 0.0],
            60.0,
            &mut rng,
        ));
        let n_objects = pts.len();
        for _ in 0..(0.15 * 90.0 * 34.0 * 24.0) as usize {
            pts.push(Point3::new(
                rng.random_range(-2.0..88.0),
                rng.random_range(-2.0..32.0),
                rng.random_range(-2.0..22.0),
            ));
        }
        let part = BodySize {
            extent_mm: [40.0, 20.0, 10.0],
            area_mm2: 2.0 * (800.0 + 400.0 + 200.0),
        };
        let seg = segment(&pts, &[part], &SegmentOptions::default()).unwrap();
        assert!(!seg.unchanged);
        assert_eq!(seg.clusters.len(), 2, "{:?}", seg.clusters);
        let kept = seg.class[..n_part]
            .iter()
            .filter(|c| **c == PointClass::Body(0))
            .count();
        assert!(kept as f64 > 0.99 * n_part as f64, "{kept} of {n_part}");
        assert!(seg.class[n_part..n_objects]
            .iter()
            .all(|c| *c != PointClass::Body(0)));
    }

    #[test]
    fn cluster_support_ignores_a_carpet_of_sparse_cells() {
        // 5000 cells of one outlier and 300 of 64 points: the median point's cell holds 64
        let mut counts = vec![1u32; 5000];
        counts.extend(std::iter::repeat_n(64, 300));
        assert_eq!(cluster_support(&counts), 4);
        assert_eq!(cluster_support(&[1, 2, 3]), 1);
        assert_eq!(cluster_support(&[9; 10]), 2);
        assert_eq!(cluster_support(&[]), 1);
    }
}
