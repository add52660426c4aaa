//! Which scan points lie on the registered part (scan frame → CAD frame, mm): the cut of a
//! part out of a cluster it shares with what touches it ([`super::touching`]). A point is
//! the part's when, at the pose, it lies
//!
//! * within a gate of the nominal surface along the surface's normal (noise and warpage:
//!   the fit, not the cut, judges how the part is warped): [`MIN_ALONG_MM`] at a pose from
//!   the search, then, at that pose refined on the points so kept, six robust scales of
//!   their distances ([`along_gate`]), within [`MIN_ALONG_MM`]–[`MAX_ALONG_MM`] — a wall of
//!   another part 2 mm beyond the part's hidden face is not the part's,
//! * on a face, or off its rim within [`ACROSS_MM`] of the edge (a point beside the part — a
//!   block's face in line with the part's, just beyond its edge, say — is not on it),
//! * with its local normal (PCA of the points within [`NORMAL_RADIUS_MM`], on cells of
//!   [`NORMAL_VOXEL_MM`]) within 30° of the surface's: a fixture's face that meets a wall of
//!   the part is square to it. Near a sharp edge of the CAD ([`EDGE_ZONE_MM`]) the local
//!   normal mixes two faces and is not asked; where too few points make a plane, or they
//!   lie along one line ([`PLANE_SPREAD`]: a coarse scan sees a part's end face as a few laser
//!   lines, whose normal points anywhere about them), the distance alone decides, within
//!   [`EXPLAIN_DISTANCE`].

use rayon::prelude::*;

use crate::fit::registration::features::{planar_normals, Neighbourhoods};
use crate::fit::registration::within::EXPLAIN_DISTANCE;
use crate::geometry::distance::MeshDistance;
use crate::geometry::edges::SharpEdges;
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::scan::segment::voxel::VoxelGrid;

/// The gate along the surface's normal, at least and at most (mm).
pub const MIN_ALONG_MM: f64 = 1.0;
pub const MAX_ALONG_MM: f64 = 2.0;
/// Off a face's rim, at most this far from the edge (mm).
pub const ACROSS_MM: f64 = 0.5;
/// The local normal within 30° of the surface's (its cosine).
pub const NORMAL_COS: f64 = 0.866;
/// Radius of the local normals' neighbourhoods, and their cells, mm.
pub const NORMAL_RADIUS_MM: f64 = 2.0;
pub const NORMAL_VOXEL_MM: f64 = 0.5;
/// A point whose closest point on the CAD lies this close to a sharp edge lies off a face's
/// rim (or on the edge), mm.
const OFF_RIM_MM: f64 = 0.01;
/// A neighbourhood is a plane whose normal is asked when its second spread (eigenvalue of
/// its covariance) reaches this share of its first: a laser line across a face (a coarse
/// scan's end face is a few lines) has none, and its distance alone decides.
pub const PLANE_SPREAD: f64 = 0.05;
/// Within this distance of a sharp edge of the CAD the normal is not asked, mm.
pub const EDGE_ZONE_MM: f64 = 1.5;

/// The gate along the normal for points whose distances from the nominal surface (at a pose
/// refined on them) are `dist`, mm: six robust scales (1.4826 · median |d|, the fit's own
/// gate), within [`MIN_ALONG_MM`]–[`MAX_ALONG_MM`]; [`MIN_ALONG_MM`] without distances.
pub fn along_gate(dist: &[f64]) -> f64 {
    let mut abs: Vec<f64> = dist.iter().map(|d| d.abs()).collect();
    let median = crate::stats::quantile_in_place(&mut abs, 0.5).unwrap_or(0.0);
    (6.0 * 1.4826 * median).clamp(MIN_ALONG_MM, MAX_ALONG_MM)
}

/// Per input point, whether it lies on the part at `scan_to_cad` within `along_mm` along the
/// surface's normal (see the module doc); only the points `which` are judged, the others
/// are false.
pub fn on_part(
    points: &[Point3],
    which: &[usize],
    (scan_to_cad, along_mm): (&Isometry3, f64),
    target: &MeshDistance,
    edges: &SharpEdges,
) -> Vec<bool> {
    let mut out = vec![false; points.len()];
    let pts: Vec<Point3> = which.iter().map(|&i| points[i]).collect();
    let grid = VoxelGrid::new(&pts, NORMAL_VOXEL_MM, |k| {
        pts[k].iter().all(|c| c.is_finite())
    });
    let nb = Neighbourhoods::new(grid.centroids.clone());
    let cell_normals = planar_normals(&nb, NORMAL_RADIUS_MM, PLANE_SPREAD);
    let moved: Vec<Point3> = pts.iter().map(|p| scan_to_cad * p).collect();
    let closest = target.closest_batch(&moved);
    let verdict: Vec<bool> = (0..pts.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|k| {
            let c = &closest[k];
            let v = moved[k] - c.point;
            let along = v.dot(&c.normal);
            // off a face's rim the closest point is on an edge: the point must lie near it
            let edge = edges.distance(&c.point);
            if !(along.abs() <= along_mm && (edge > OFF_RIM_MM || v.norm() <= ACROSS_MM)) {
                return false;
            }
            let m = match grid.cell_of[k] {
                u32::MAX => Vector3::zeros(),
                cell => scan_to_cad.rotation * cell_normals[cell as usize],
            };
            if m.norm() < 0.5 {
                // no plane around it: the distance alone
                return v.norm() <= EXPLAIN_DISTANCE;
            }
            m.dot(&c.normal).abs() >= NORMAL_COS || edge <= EDGE_ZONE_MM
        })
        .collect();
    for (k, &i) in which.iter().enumerate() {
        out[i] = verdict[k];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::TriMesh;
    use crate::geometry::Cuboid;

    /// A grid of points on the rectangle `x0..x1 × y0..y1` at height `z`, `step` apart.
    fn plate(x: [f64; 2], y: [f64; 2], z: f64, step: f64) -> Vec<Point3> {
        let nx = ((x[1] - x[0]) / step).round() as usize;
        let ny = ((y[1] - y[0]) / step).round() as usize;
        (0..=nx)
            .flat_map(|i| {
                (0..=ny)
                    .map(move |j| Point3::new(x[0] + i as f64 * step, y[0] + j as f64 * step, z))
            })
            .collect()
    }

    /// A 40×20×10 box's top (raised 0.6 mm by warpage) and its +X wall, and a block's top
    /// 4 mm below the box's, from 0.3 mm off the wall: the box's points are on the part, the
    /// block's are not (square to the wall, and away from the box's edges) but for its rows
    /// that share the wall's cells; nor are points
    /// 2.5 mm above the top; a point 0.4 mm beyond the top's rim at its height is, one 0.8
    /// mm beyond is not. The same at a turned pose.
    #[test]
    fn the_part_is_cut_from_the_block_beside_its_wall() {
        let part = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let target = MeshDistance::new(&TriMesh::cuboid(&part)).unwrap();
        let edges = SharpEdges::new(&TriMesh::cuboid(&part));
        let mut pts = plate([2.0, 38.0], [2.0, 18.0], 10.6, 0.25);
        let n_top = pts.len();
        // the +X wall, x = 40, in the y-z plane
        for j in 0..=64 {
            for k in 0..=32 {
                pts.push(Point3::new(
                    40.0,
                    2.0 + 0.25 * j as f64,
                    1.0 + 0.25 * k as f64,
                ));
            }
        }
        let n_part = pts.len();
        pts.extend(plate([40.3, 60.0], [2.0, 18.0], 6.0, 0.25));
        let n_block = pts.len();
        pts.extend(plate([5.0, 10.0], [5.0, 10.0], 12.5, 0.25));
        let n_above = pts.len();
        pts.push(Point3::new(40.4, 10.0, 10.0));
        pts.push(Point3::new(40.8, 10.0, 10.0));
        let which: Vec<usize> = (0..pts.len()).collect();
        let check = |on: &[bool], what: &str| {
            assert!(on[..n_top].iter().all(|&b| b), "{what}: the warped top");
            // the wall's rows within 2 mm of the block's top mix its normal: the rest is kept
            let wall_kept = on[n_top..n_part].iter().filter(|&&b| b).count();
            assert!(wall_kept >= n_part - n_top - 16 * 65, "{what}: {wall_kept}");
            // the block's rows within a cell's diagonal (0.87 mm) of the wall share cells with
            // it (their normal is the wall's): all but those go
            let block: Vec<Point3> = (n_part..n_block)
                .filter(|&i| on[i] && pts[i].x > 40.0 + 0.87 + 0.25)
                .map(|i| pts[i])
                .collect();
            assert!(
                block.is_empty(),
                "{what}: the block {:?}",
                &block[..block.len().min(8)]
            );
            assert!(
                on[n_block..n_above].iter().all(|&b| !b),
                "{what}: 2.5 mm above"
            );
            assert!(on[n_above], "{what}: 0.4 mm beyond the rim");
            assert!(!on[n_above + 1], "{what}: 0.8 mm beyond the rim");
        };
        let id = Isometry3::identity();
        check(
            &on_part(&pts, &which, (&id, 2.0), &target, &edges),
            "identity",
        );
        let turn = Isometry3::new(Vector3::new(3.0, -50.0, 7.0), Vector3::new(0.4, -1.3, 2.2));
        let scan: Vec<Point3> = pts.iter().map(|p| turn.inverse() * p).collect();
        check(
            &on_part(&scan, &which, (&turn, 2.0), &target, &edges),
            "turned",
        );
        // points not asked about are not the part's
        let few = on_part(&pts, &[0, 1], (&id, 2.0), &target, &edges);
        assert!(few[0] && few[1] && !few[2]);
        // a gate of 0.5 mm leaves the top, raised 0.6 mm, out
        let tight = on_part(&pts, &which, (&id, 0.5), &target, &edges);
        assert!(tight[..n_top].iter().all(|&b| !b));
    }

    /// Six robust scales, clamped: distances of ±0.1 mm give 0.89 → 1 mm; of ±0.2 mm,
    /// 1.78 mm; of ±0.5 mm, 2 mm; none, 1 mm.
    #[test]
    fn the_along_gate_is_six_robust_scales_within_its_bounds() {
        let at = |d: f64| along_gate(&[d, -d, d, -d, d]);
        assert_eq!(at(0.1), MIN_ALONG_MM);
        assert!((at(0.2) - 6.0 * 1.4826 * 0.2).abs() < 1e-12);
        assert_eq!(at(0.5), MAX_ALONG_MM);
        assert_eq!(along_gate(&[]), MIN_ALONG_MM);
    }
}
