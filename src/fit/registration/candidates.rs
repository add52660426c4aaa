//! Pose hypotheses that need no features: principal axes, and the symmetries of the
//! reference's bounding box (CAD frame, mm).
//!
//! * [`principal_axes`] — centroid and principal directions (largest spread first) of a
//!   point set.
//! * [`axis_candidates`] — `scan_to_cad = (R, t)` with `R = A_cad · P · A_scanᵀ` for each of
//!   the 24 proper signed permutations `P` (the rotation group of a cube) and `t` putting
//!   the scan's centroid on the reference's. For a scan that saw most of a box-like part the
//!   principal axes agree and one of the 24 is within the robust ICP's reach; for a partial
//!   view whose axes come in another order (a bar seen from the side) another `P` lines them
//!   up. Cheap and exact for boxes; for other shapes ([`super::ransac`]) is the method.
//! * [`extent_candidates`] — the same 24 rotations, each with the translations that put the
//!   scan's extent against the reference's along each principal axis (its low end on the
//!   low end, its high end on the high end, or its centroid on the centroid): for a view of
//!   one end or a corner of a part, whose centroid is not the part's. A prismatic part seen
//!   at one end otherwise fits as well slid along its length, except for the end face,
//!   which the ICP's gates cannot reach from there.
//! * [`normal_frame_rotations`] — the same 24 rotations between the frames of the two point
//!   sets' dominant normal directions ([`dominant_frame`]) instead of their principal axes:
//!   the faces of a box-like part and of a block it touches share their directions, while
//!   the principal axes of the pair are anyone's (a cluster of part and fixture).
//! * [`box_symmetries`] — the signed permutations about the bounding box's centre that map
//!   the box onto itself (4 for a bar, 8 for a square slab, 24 for a cube): the poses a box's
//!   geometry cannot tell apart, which the fit resolves by the warpage.

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion};

use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// The 24 proper (determinant +1) signed permutation matrices.
pub fn signed_permutations() -> Vec<Matrix3<f64>> {
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut out = Vec::with_capacity(24);
    for p in perms {
        for signs in 0..8u32 {
            let mut m = Matrix3::zeros();
            for (row, col) in p.iter().enumerate() {
                m[(row, *col)] = if signs >> row & 1 == 1 { -1.0 } else { 1.0 };
            }
            if m.determinant() > 0.0 {
                out.push(m);
            }
        }
    }
    out
}

/// Centroid and principal directions (columns, largest variance first, right-handed).
pub fn principal_axes(points: &[Point3]) -> (Point3, Matrix3<f64>) {
    let n = points.len().max(1) as f64;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut axes = Matrix3::from_columns(&[
        eig.eigenvectors.column(order[0]).into_owned(),
        eig.eigenvectors.column(order[1]).into_owned(),
        eig.eigenvectors.column(order[2]).into_owned(),
    ]);
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    (Point3::from(c), axes)
}

fn isometry(r: &Matrix3<f64>, t: Vector3) -> Isometry3 {
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// The 24 principal-axis alignments of `scan` (scan frame) onto `reference` (CAD frame).
pub fn axis_candidates(scan: &[Point3], reference: &[Point3]) -> Vec<Isometry3> {
    let (cs, a_s) = principal_axes(scan);
    let (cr, a_r) = principal_axes(reference);
    signed_permutations()
        .iter()
        .map(|p| {
            let r = a_r * p * a_s.transpose();
            isometry(&r, cr.coords - r * cs.coords)
        })
        .collect()
}

/// Normals within this angle of a direction count for it (10°, as its cosine).
const SAME_DIRECTION_COS: f64 = 0.984_807_753;

/// The mean of the normals within 10° of `d` (either sign, turned to `d`'s), normalised, and
/// how many there were.
fn gather(normals: &[Vector3], d: &Vector3) -> (Vector3, usize) {
    let mut sum = Vector3::zeros();
    let mut n = 0;
    for m in normals {
        let c = m.dot(d);
        if c.abs() >= SAME_DIRECTION_COS {
            sum += if c < 0.0 { -m } else { *m };
            n += 1;
        }
    }
    (sum.try_normalize(1e-12).unwrap_or(*d), n)
}

/// The frame (columns, right-handed) of the dominant directions of unit normals of either
/// sign: the first holds the most normals within 10°, the second the most among the normals
/// within 10° of square to the first, the third completes them; each the mean of its
/// normals, shifted to their mean until it settles. At most 1,500 normals are read (every k-th; zero normals skipped). None when no
/// normal lies square to the first.
pub fn dominant_frame(normals: &[Vector3]) -> Option<Matrix3<f64>> {
    let usable: Vec<Vector3> = normals
        .iter()
        .filter(|n| n.norm() > 0.5)
        .map(|n| n.normalize())
        .collect();
    let step = usable.len().div_ceil(1500).max(1);
    let few: Vec<Vector3> = usable.into_iter().step_by(step).collect();
    // the normal with the most within 10°, then the mean of those, moved to its own mean
    // until it settles (a mean shift: the mode, not the cone's lean towards one side)
    let most = |among: &[Vector3]| -> Option<Vector3> {
        let counts: Vec<usize> = among.iter().map(|d| gather(among, d).1).collect();
        let best = (0..among.len()).max_by(|&a, &b| counts[a].cmp(&counts[b]).then(b.cmp(&a)))?;
        let mut d = among[best];
        for _ in 0..10 {
            let next = gather(among, &d).0;
            let settled = next.dot(&d) > 1.0 - 1e-12;
            d = next;
            if settled {
                break;
            }
        }
        Some(d)
    };
    let d1 = most(&few)?;
    let square: Vec<Vector3> = few
        .iter()
        .filter(|n| n.dot(&d1).abs() <= (1.0 - SAME_DIRECTION_COS * SAME_DIRECTION_COS).sqrt())
        .copied()
        .collect();
    let d2 = most(&square)?;
    let d2 = (d2 - d1 * d1.dot(&d2)).try_normalize(1e-9)?;
    Some(Matrix3::from_columns(&[d1, d2, d1.cross(&d2)]))
}

/// The 24 rotations (`scan_to_cad`'s) that turn the dominant normal frame of `scan_normals`
/// (scan frame) onto that of `reference_normals` (CAD frame), one per signed permutation;
/// none when either has no frame.
pub fn normal_frame_rotations(
    scan_normals: &[Vector3],
    reference_normals: &[Vector3],
) -> Vec<UnitQuaternion<f64>> {
    let (Some(fs), Some(fr)) = (
        dominant_frame(scan_normals),
        dominant_frame(reference_normals),
    ) else {
        return vec![];
    };
    signed_permutations()
        .iter()
        .map(|p| {
            let r = fr * p * fs.transpose();
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
        })
        .collect()
}

/// Robust extent of a point set along each of the columns of `axes`: the 1 % and 99 %
/// quantiles and the mean of the coordinates (outliers do not move the ends).
fn extents(points: &[Point3], axes: &Matrix3<f64>) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let a = axes.column(k).into_owned();
        let mut c: Vec<f64> = points.iter().map(|p| a.dot(&p.coords)).collect();
        let mean = c.iter().sum::<f64>() / c.len().max(1) as f64;
        let lo = crate::stats::quantile_in_place(&mut c, 0.01).unwrap_or(mean);
        let hi = crate::stats::quantile_in_place(&mut c, 0.99).unwrap_or(mean);
        *o = [lo, hi, mean];
    }
    out
}

/// The principal-axis rotations of [`axis_candidates`], each with the 26 translations that
/// put the scan's robust extent against the reference's along each principal axis of the
/// reference — low end on low end, high end on high end, or centroid on centroid — but not
/// on all three centroids at once (that is [`axis_candidates`]): 24 × 26 poses, grouped by
/// rotation.
pub fn extent_candidates(scan: &[Point3], reference: &[Point3]) -> Vec<Isometry3> {
    let (_, a_s) = principal_axes(scan);
    let (_, a_r) = principal_axes(reference);
    // coordinates in each one's own principal frame
    let es = extents(scan, &a_s);
    let er = extents(reference, &a_r);
    let mut out = Vec::with_capacity(24 * 26);
    for p in signed_permutations() {
        let r = a_r * p * a_s.transpose();
        // the scan's extent along the reference's axis k: P's row k picks one scan axis
        let along: Vec<[f64; 3]> = (0..3)
            .map(|k| {
                let (j, sign) = (0..3)
                    .find(|&j| p[(k, j)] != 0.0)
                    .map_or((k, 1.0), |j| (j, p[(k, j)]));
                let [lo, hi, mean] = es[j];
                if sign > 0.0 {
                    [lo, hi, mean]
                } else {
                    [-hi, -lo, -mean]
                }
            })
            .collect();
        for combo in 0..27usize {
            let choice = [combo % 3, combo / 3 % 3, combo / 9];
            if choice == [2, 2, 2] {
                continue;
            }
            // the translation in the reference's principal frame, then in the CAD frame
            let u = Vector3::from_fn(|k, _| er[k][choice[k]] - along[k][choice[k]]);
            out.push(isometry(&r, a_r * u));
        }
    }
    out
}

/// The rigid motions (CAD frame) about the centre of `bbox` that map it onto itself, within
/// `rel_tol` of its extents; the identity first.
pub fn box_symmetries(bbox: &Cuboid, rel_tol: f64) -> Vec<Isometry3> {
    let e = Vector3::from(bbox.extent());
    let c = bbox.center().coords;
    let tol = rel_tol * e.max();
    let mut out: Vec<Isometry3> = signed_permutations()
        .into_iter()
        .filter(|p| {
            let turned = p.abs() * e;
            (turned - e).abs().max() <= tol
        })
        .map(|p| isometry(&p, c - p * c))
        .collect();
    out.sort_by_key(|s| s.rotation.angle() > 1e-9);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn there_are_24_distinct_rotations_of_a_cube() {
        let ps = signed_permutations();
        assert_eq!(ps.len(), 24);
        for (i, a) in ps.iter().enumerate() {
            assert!((a * a.transpose() - Matrix3::identity()).norm() < 1e-12);
            for b in &ps[i + 1..] {
                assert!((a - b).norm() > 0.5);
            }
        }
    }

    #[test]
    fn a_bar_has_four_symmetries_a_square_slab_eight_a_cube_24() {
        let count =
            |max: [f64; 3]| box_symmetries(&Cuboid::new([1.0, -2.0, 0.5], max).unwrap(), 0.01);
        assert_eq!(count([96.0, 18.0, 8.5]).len(), 4);
        assert_eq!(count([31.0, 28.0, 6.5]).len(), 8);
        assert_eq!(count([51.0, 48.0, 50.5]).len(), 24);
        let b = Cuboid::new([1.0, -2.0, 0.5], [96.0, 18.0, 8.5]).unwrap();
        for s in box_symmetries(&b, 0.01) {
            for x in b.corners() {
                let y = s * x;
                assert!(b.corners().iter().any(|z| (z - y).norm() < 1e-9), "{y:?}");
            }
        }
        assert!(box_symmetries(&b, 0.01)[0].rotation.angle() < 1e-12);
    }

    /// Points of a box turned by a planted rotation: one of the 24 candidates is the truth.
    #[test]
    fn one_axis_candidate_is_the_planted_pose_of_a_box() {
        let b = Cuboid::new([0.0; 3], [60.0, 25.0, 9.0]).unwrap();
        let pts: Vec<Point3> = (0..=12)
            .flat_map(|i| (0..=5).flat_map(move |j| (0..=3).map(move |k| (i, j, k))))
            .map(|(i, j, k)| Point3::new(5.0 * i as f64, 5.0 * j as f64, 3.0 * k as f64))
            .collect();
        let truth = Isometry3::from_parts(
            Translation3::new(4.0, -7.0, 30.0),
            UnitQuaternion::from_euler_angles(2.1, -0.6, 1.2),
        );
        let scan: Vec<Point3> = pts.iter().map(|p| truth.inverse() * p).collect();
        let best = axis_candidates(&scan, &pts)
            .iter()
            .map(|c| {
                b.corners()
                    .iter()
                    .map(|x| (c * (truth.inverse() * x) - x).norm())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-9, "{best}");
    }

    /// The normals of a box's faces (more on its larger faces) in a turned frame, with a
    /// few stray ones: the dominant frame is the turned box's axes, largest face first, and
    /// one of the 24 rotations is the planted one.
    #[test]
    fn the_dominant_normal_frame_is_the_box_axes_and_one_rotation_the_planted_one() {
        let truth = UnitQuaternion::from_euler_angles(0.7, -1.2, 2.4);
        let mut cad = Vec::new();
        for (axis, count) in [(2usize, 60), (1, 30), (0, 12)] {
            for k in 0..count {
                let mut n = Vector3::zeros();
                n[axis] = if k % 2 == 0 { 1.0 } else { -1.0 };
                // within 3° of the face's normal
                let wobble = 0.05 * ((k as f64) * 0.37).sin();
                n[(axis + 1) % 3] = wobble;
                cad.push(n.normalize());
            }
        }
        cad.push(Vector3::new(1.0, 1.0, 1.0).normalize());
        cad.push(Vector3::zeros());
        let scan: Vec<Vector3> = cad.iter().map(|n| truth.inverse() * n).collect();
        let f = dominant_frame(&cad).unwrap();
        assert!(
            f.column(0).into_owned().dot(&Vector3::z()).abs() > 0.999,
            "{f}"
        );
        assert!(
            f.column(1).into_owned().dot(&Vector3::y()).abs() > 0.999,
            "{f}"
        );
        let best = normal_frame_rotations(&scan, &cad)
            .iter()
            .map(|r| r.angle_to(&truth))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "{best}");
        assert!(dominant_frame(&[Vector3::z(); 10]).is_none());
    }

    /// A crop of one end of a box (the part's end and the first 40 % of its length), turned
    /// by a planted rotation: the centroid candidates are all tens of mm off, one of the
    /// extent candidates is within a mm (the quantile ends of a grid).
    #[test]
    fn an_extent_candidate_puts_an_end_crop_at_its_end() {
        let b = Cuboid::new([0.0; 3], [120.0, 30.0, 6.0]).unwrap();
        let grid: Vec<Point3> = (0..=120)
            .flat_map(|i| (0..=30).flat_map(move |j| (0..=6).map(move |k| (i, j, k))))
            .map(|(i, j, k)| Point3::new(i as f64, j as f64, k as f64))
            .collect();
        let truth = Isometry3::from_parts(
            Translation3::new(-40.0, 17.0, 300.0),
            UnitQuaternion::from_euler_angles(0.4, 2.6, -1.1),
        );
        let scan: Vec<Point3> = grid
            .iter()
            .filter(|p| p.x < 48.0)
            .map(|p| truth.inverse() * p)
            .collect();
        let corner = |c: &Isometry3| {
            box_symmetries(&b, 0.01)
                .iter()
                .map(|s| {
                    b.corners()
                        .iter()
                        .map(|x| ((s * c) * (truth.inverse() * x) - x).norm())
                        .fold(0.0, f64::max)
                })
                .fold(f64::INFINITY, f64::min)
        };
        let by_centroid = axis_candidates(&scan, &grid)
            .iter()
            .map(corner)
            .fold(f64::INFINITY, f64::min);
        let by_extent = extent_candidates(&scan, &grid)
            .iter()
            .map(corner)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(extent_candidates(&scan, &grid).len(), 24 * 26);
        assert!(by_centroid > 30.0, "{by_centroid}");
        assert!(by_extent < 1.5, "{by_extent}");
    }
}
