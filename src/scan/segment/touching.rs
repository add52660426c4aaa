//! Stage 5 of the segmentation: clusters larger than the part (scan frame, mm). A part that is
//! clamped, leans on a stop or lies against another part is one Euclidean cluster with what
//! touches it, so that no cluster has the part's size. Such a cluster is a **candidate**
//! ([`candidates`]); the fit's input conditioning registers the CAD inside it and decides
//! which of its points lie on the part, and [`Segmentation::settle_touching`] labels the
//! points by that verdict: those on the part are kept, the rest of a cluster the part was
//! found in is [`PointClass::Touching`] — left out as "touching the part", counted in the fit
//! file's `input.left_out`, never drawn in the deviation plots.

use serde::Serialize;

use super::cluster::euclidean_clusters;
use super::select::{match_score, BodySize, SelectOptions};
use super::voxel::VoxelGrid;
use super::{tally, Cluster, PointClass, SegmentOptions, Segmentation};
use crate::geometry::Point3;

/// Candidates searched at most (the ones with the most points).
pub const MAX_CANDIDATES: usize = 4;

/// The left-out reason of what touched the part, as the fit file says it.
pub fn reason_text(copy: bool) -> &'static str {
    if copy {
        "another copy of the part, touching it"
    } else {
        "touching the part (a fixture or another object)"
    }
}

/// The clusters (indices into `clusters`) larger than `body` that could hold it: given to
/// no body, their longest extent at least `min_cover` of the body's (a partial view of the
/// part, and what touches it), and too large for the body in some extent. At most
/// [`MAX_CANDIDATES`], the most points first (equal counts in cluster order).
pub fn candidates(clusters: &[Cluster], body: &BodySize, opts: &SelectOptions) -> Vec<usize> {
    let mut out: Vec<usize> = (0..clusters.len())
        .filter(|&c| {
            let cl = &clusters[c];
            cl.body.is_none()
                && cl.extent_mm[0] >= opts.min_cover * body.extent_mm[0]
                && match_score(&cl.extent_mm, body, opts).is_none()
        })
        .collect();
    out.sort_by(|&a, &b| clusters[b].points.cmp(&clusters[a].points).then(a.cmp(&b)));
    out.truncate(MAX_CANDIDATES);
    out
}

/// Whether `points` hold an object by the clustering's rule rather than specks: a Euclidean
/// cluster (the cluster gap, on cells of a third of it) of at least `min_cluster_cells`
/// cells and two points a cell on average — what is left of a cluster once the part's points
/// are taken out is a fixture only then (scattered outliers at a part's rim are not).
pub fn holds_object(points: &[Point3], opts: &SegmentOptions) -> bool {
    let grid = VoxelGrid::new(points, opts.cluster_gap_mm / 3.0, |i| {
        points[i].iter().all(|c| c.is_finite())
    });
    let (labels, n) = euclidean_clusters(&grid.centroids, opts.cluster_gap_mm);
    let mut cells = vec![0usize; n];
    let mut count = vec![0usize; n];
    for (c, &l) in labels.iter().enumerate() {
        cells[l as usize] += 1;
        count[l as usize] += grid.counts[c] as usize;
    }
    (0..n).any(|k| cells[k] >= opts.min_cluster_cells && count[k] >= 2 * cells[k])
}

/// Another copy of the part in the cluster it was found in.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TouchingCopy {
    /// Its points (left out).
    pub points: usize,
    /// The share of the CAD's surface it explains at its own pose.
    pub surface_explained: f64,
    /// It explains the part as well as the copy kept (within the tie's margin).
    pub tie: bool,
    /// How the copy kept was chosen.
    pub chosen_by: String,
}

/// How a part found inside a cluster larger than it was cut out (the fit file's
/// `input.touching`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TouchingRecord {
    /// The cluster the part was found in (index into [`Segmentation::clusters`]).
    #[serde(skip)]
    pub cluster: usize,
    pub cluster_points: usize,
    pub cluster_extent_mm: [f64; 3],
    /// Points of that cluster kept as the part's, and left out as touching it.
    pub kept: usize,
    pub left_out: usize,
    /// Points of other clusters that lie on the registered part, kept (fragments of the part
    /// that a fixture took into its cluster).
    pub kept_from_other_clusters: usize,
    /// The share of the CAD's surface the kept points explain at the registered pose …
    pub surface_explained: f64,
    /// … and of its surface that faces the scanner there (up, within 45°, not under the part
    /// itself): what the scanner must have seen of the part where it lies.
    pub facing_up_explained: Option<f64>,
    /// Clusters searched for the part.
    pub candidates: usize,
    pub copy: Option<TouchingCopy>,
    /// What was done, one sentence (also a warning).
    pub note: String,
}

impl Segmentation {
    /// The candidates' points and their indices in `points` (the scan the segmentation is
    /// of), for the clusters `which`.
    pub fn cluster_points(&self, points: &[Point3], which: &[usize]) -> (Vec<Point3>, Vec<usize>) {
        let mut pts = Vec::new();
        let mut idx = Vec::new();
        for (i, c) in self.class.iter().enumerate() {
            if let PointClass::Other(k) = c {
                if which.contains(&(*k as usize)) {
                    pts.push(points[i]);
                    idx.push(i);
                }
            }
        }
        (pts, idx)
    }

    /// Settles the candidates: the clusters `whole` are the part's with every point (the
    /// clusters that matched its size, where the part was found); of the other clusters,
    /// the points with `on_part` true (per input point) are the part's, and the rest of a
    /// cluster that gave it points, or that `record` names, touches it
    /// ([`PointClass::Touching`]). Other clusters stay as they were; the counts and the
    /// left-out groups follow. `record` says how, for the fit file.
    pub fn settle_touching(
        &mut self,
        whole: &[usize],
        on_part: &[bool],
        record: Option<TouchingRecord>,
    ) {
        let mut gave = vec![false; self.clusters.len()];
        if let Some(r) = &record {
            gave[r.cluster] = true;
        }
        for (i, c) in self.class.iter_mut().enumerate() {
            if let PointClass::Other(k) = *c {
                if whole.contains(&(k as usize)) || on_part.get(i).copied().unwrap_or(false) {
                    *c = PointClass::Body(0);
                    gave[k as usize] = true;
                }
            }
        }
        for c in self.class.iter_mut() {
            if let PointClass::Other(k) = *c {
                if gave[k as usize] && !whole.contains(&(k as usize)) {
                    *c = PointClass::Touching(k);
                }
            }
        }
        for (k, cl) in self.clusters.iter_mut().enumerate() {
            cl.body = (gave[k] || whole.contains(&k)).then_some(0);
        }
        self.candidates.clear();
        self.touching = record;
        self.kept = vec![self
            .class
            .iter()
            .filter(|c| **c == PointClass::Body(0))
            .count()];
        self.left_out = tally(&self.class, self);
    }

    /// The points pass as they came (a lone cluster that held no fixture after all).
    pub fn pass_unchanged(&mut self) {
        self.unchanged = true;
        self.class.clear();
        self.candidates.clear();
        self.left_out.clear();
        self.touching = None;
        self.kept = vec![self.points_in];
    }

    /// The candidate path began with one cluster alone and no table, which [`super::segment`]
    /// passes on unchanged.
    pub fn lone(&self) -> bool {
        self.tables.is_empty() && self.clusters.len() == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point3;

    fn cluster(points: usize, extent_mm: [f64; 3], body: Option<usize>) -> Cluster {
        Cluster {
            points,
            extent_mm,
            center: Point3::origin(),
            body,
        }
    }

    /// For the frame (60×24×10): the frame with a block (90×30×24) and a long plate are
    /// candidates, most points first; a block shorter than 70 % of the frame, a cluster that
    /// fits it and one given to the body are not.
    #[test]
    fn clusters_larger_than_the_part_that_could_hold_it_are_candidates() {
        let frame = BodySize {
            extent_mm: [60.0, 24.0, 10.0],
            area_mm2: 3840.0,
        };
        let clusters = vec![
            cluster(5000, [90.0, 30.0, 24.0], None),
            cluster(900, [30.0, 30.0, 20.0], None),
            cluster(4000, [61.0, 24.0, 10.0], None),
            cluster(8000, [200.0, 40.0, 3.0], None),
            cluster(7000, [90.0, 30.0, 24.0], Some(0)),
        ];
        let got = candidates(&clusters, &frame, &SelectOptions::default());
        assert_eq!(got, vec![3, 0]);
    }

    #[test]
    fn specks_hold_no_object_and_a_patch_does() {
        let opts = SegmentOptions::default();
        // 300 scattered points, one a cell, 3 mm apart: no object however many
        let speck: Vec<Point3> = (0..300)
            .map(|i| Point3::new(3.0 * (i % 20) as f64, 3.0 * (i / 20) as f64, 0.0))
            .collect();
        assert!(!holds_object(&speck, &opts));
        // a 10 × 10 mm patch, 0.2 mm grid: 225 cells of 0.67 mm, 11 points a cell
        let mut patch: Vec<Point3> = (0..50)
            .flat_map(|i| (0..50).map(move |j| Point3::new(0.2 * i as f64, 0.2 * j as f64, 0.0)))
            .collect();
        assert!(holds_object(&patch, &opts));
        // with the specks around it, still
        patch.extend(
            speck
                .iter()
                .map(|p| p + crate::geometry::Vector3::new(20.0, 0.0, 0.0)),
        );
        assert!(holds_object(&patch, &opts));
        // 11 cells of many points: under the 12 cells of an object
        let small: Vec<Point3> = (0..11)
            .flat_map(|i| (0..20).map(move |_| Point3::new(0.5 + 0.67 * i as f64, 0.1, 0.1)))
            .collect();
        assert!(!holds_object(&small, &opts));
    }
}
