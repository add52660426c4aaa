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
//!
//! **A clean scan passes unchanged**: when no table is found and every sizeable cluster went
//! to a body, the points are returned as they came (not even the specks are dropped), so fits
//! of clean scans stay what they were. Reproducible: no step depends on the thread count
//! (seeded RANSAC, cells numbered in input order, clusters by their first cell).

pub mod cluster;
pub mod condition;
pub mod plane;
pub mod select;
pub mod voxel;

use std::fmt;

pub use plane::{PlaneOptions, TablePlane};
pub use select::{BodySize, SelectOptions};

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
    TablePlane { plane: usize },
    BelowTable,
    Cluster { cluster: usize, extent_mm: [f64; 3] },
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
            Reason::Outlier => write!(f, "outlier ({} points)", self.points),
        }
    }
}

impl LeftOut {
    /// The reason as the fit file says it: "table plane", "below the table plane",
    /// "cluster of N points, A×B×C mm", "outlier".
    pub fn reason_text(&self) -> String {
        match &self.reason {
            Reason::TablePlane { .. } => "table plane".into(),
            Reason::BelowTable => "below the table plane".into(),
            Reason::Cluster { .. } => self.to_string(),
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
    let largest = bodies
        .iter()
        .copied()
        .max_by(|a, b| a.diagonal().total_cmp(&b.diagonal()))
        .ok_or(SegmentError::NoBodies)?;
    let finite = |i: usize| points[i].coords.iter().all(|v| v.is_finite());
    // 1–2. tables on a coarse voxel grid
    let cell = opts
        .plane_cell_mm
        .unwrap_or_else(|| (largest.diagonal() / 100.0).clamp(0.5, 2.0));
    let coarse = VoxelGrid::new(points, cell, finite);
    let limits = plane::FaceLimits::of_part(largest.diagonal(), largest.area_mm2);
    let (tables, owner) = plane::find_tables(
        &coarse.centroids,
        &coarse.counts,
        cell,
        &limits,
        &opts.plane,
    );
    let tol = opts.plane.tolerance;
    let mut class: Vec<Option<PointClass>> = vec![None; points.len()];
    if !tables.is_empty() {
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
            let centroid = &coarse.centroids[c as usize];
            if let Some(k) = tables.iter().position(|t| {
                t.signed_distance(p).abs() <= tol && t.signed_distance(centroid) <= 2.0 * cell
            }) {
                class[i] = Some(PointClass::Table(k as u16));
                continue;
            }
            if tables.iter().any(|t| t.signed_distance(p) < -tol) {
                class[i] = Some(PointClass::BelowTable);
            }
        }
    }
    drop(owner);
    drop(coarse);
    // 3. clusters of what is left, on a finer grid
    let fine_cell = opts.cluster_gap_mm / 3.0;
    let fine = VoxelGrid::new(points, fine_cell, |i| class[i].is_none() && finite(i));
    let (labels, n_clusters) = cluster::euclidean_clusters(&fine.centroids, opts.cluster_gap_mm);
    let mut members: Vec<Vec<Point3>> = vec![Vec::new(); n_clusters];
    let mut counts = vec![0usize; n_clusters];
    for (c, &l) in labels.iter().enumerate() {
        members[l as usize].push(fine.centroids[c]);
        counts[l as usize] += fine.counts[c] as usize;
    }
    // a speck: too few cells, or cells of one or two points (scattered outliers)
    let eligible: Vec<bool> = members
        .iter()
        .zip(&counts)
        .map(|(m, &n)| m.len() >= opts.min_cluster_cells && n >= 2 * m.len())
        .collect();
    let up: Option<Vector3> = tables.first().map(|t| t.normal);
    let extents: Vec<[f64; 3]> = members
        .iter()
        .zip(&eligible)
        .map(|(m, &e)| {
            if e {
                select::box_extents(&thin(m, 20_000), up.as_ref())
            } else {
                [0.0; 3]
            }
        })
        .collect();
    // 4. which clusters are the bodies
    if plane::debug_on() {
        for (c, m) in members.iter().enumerate().filter(|(c, _)| eligible[*c]) {
            eprintln!(
                "segment: cluster {c}: {} cells, {} points, {:.1?} mm",
                m.len(),
                counts[c],
                extents[c]
            );
        }
    }
    let of_body = select::assign(
        &members,
        &eligible,
        &extents,
        bodies,
        up.as_ref(),
        &opts.select,
    );
    let mut body_of = vec![None; n_clusters];
    for (b, cs) in of_body.iter().enumerate() {
        for &c in cs {
            body_of[c] = Some(b);
        }
    }
    let clusters: Vec<Cluster> = (0..n_clusters)
        .filter(|&c| eligible[c])
        .map(|c| Cluster {
            points: counts[c],
            extent_mm: extents[c],
            center: centroid(&members[c]),
            body: body_of[c],
        })
        .collect();
    // index among the eligible clusters, for `Other`
    let mut listed = vec![u32::MAX; n_clusters];
    let mut k = 0u32;
    for c in 0..n_clusters {
        if eligible[c] {
            listed[c] = k;
            k += 1;
        }
    }
    let mut seg = Segmentation {
        points_in: points.len(),
        unchanged: false,
        tables,
        clusters,
        class: vec![],
        kept: vec![0; bodies.len()],
        left_out: vec![],
    };
    // one object and no table: there is nothing to separate, and whether the object is the
    // part is the registration's to judge (a dense or noisy view can fail the size test)
    let objects = (0..n_clusters).filter(|&c| eligible[c]).count();
    if bodies.len() == 1 && seg.tables.is_empty() && objects <= 1 {
        seg.unchanged = true;
        seg.kept = vec![points.len()];
        return Ok(seg);
    }
    if let Some(b) = of_body.iter().position(Vec::is_empty) {
        return Err(SegmentError::PartNotFound {
            what: if bodies.len() == 1 {
                "the part".into()
            } else {
                format!("body {b}")
            },
            extent: bodies[b].extent_mm,
            found: seg.found_text_with(
                class
                    .iter()
                    .filter(|c| matches!(c, Some(PointClass::Table(_))))
                    .count(),
            ),
        });
    }
    let clutter =
        !seg.tables.is_empty() || (0..n_clusters).any(|c| eligible[c] && body_of[c].is_none());
    if !clutter {
        seg.unchanged = true;
        seg.kept = vec![points.len(); bodies.len().min(1)];
        seg.kept.resize(bodies.len(), 0);
        return Ok(seg);
    }
    let class: Vec<PointClass> = class
        .into_iter()
        .zip(&fine.cell_of)
        .map(|(c, &cell)| {
            c.unwrap_or_else(|| {
                if cell == u32::MAX {
                    return PointClass::Outlier;
                }
                let l = labels[cell as usize] as usize;
                match body_of[l] {
                    Some(b) => PointClass::Body(b as u16),
                    None if eligible[l] => PointClass::Other(listed[l]),
                    None => PointClass::Outlier,
                }
            })
        })
        .collect();
    seg.left_out = tally(&class, &seg);
    for c in &class {
        if let PointClass::Body(b) = c {
            seg.kept[*b as usize] += 1;
        }
    }
    seg.class = class;
    Ok(seg)
}

/// The left-out groups in a fixed order: tables, below, clusters, outliers.
fn tally(class: &[PointClass], seg: &Segmentation) -> Vec<LeftOut> {
    let mut table = vec![0usize; seg.tables.len()];
    let mut other = vec![0usize; seg.clusters.len()];
    let (mut below, mut outlier) = (0usize, 0usize);
    for c in class {
        match *c {
            PointClass::Table(k) => table[k as usize] += 1,
            PointClass::Other(k) => other[k as usize] += 1,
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
    if outlier > 0 {
        out.push(LeftOut {
            reason: Reason::Outlier,
            points: outlier,
        });
    }
    out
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
