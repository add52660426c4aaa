//! Which clusters are the part: each cluster's box is compared with each body's, and bodies
//! are given clusters by best match, so that the N bodies of a build job find N clusters.
//!
//! A cluster's box is the smallest (by `Π (eᵢ + 1 mm)`) of boxes aligned with a candidate
//! "up" direction (the table's normal when there is a table, else each principal axis of
//! the cluster) and turned about it in 2° steps; its extents are sorted, larger first, like
//! the body's (the CAD body's bounding box, CAD frame). A cluster **fits** a body when every
//! extent is at most `(1 + fit_rel) · body + fit_abs_mm` (it is not larger than the part,
//! allowing noise, warpage and outliers at the rim) and its longest extent covers at least
//! `min_cover` of the body's (a partial view, but not a fragment). The match score is
//! `Σ |ln((eᵢ + 2)/(bᵢ + 2))|`; pairs are taken best first, each cluster for one body. Then a
//! cluster left over joins a body when the union of the two still fits the body (a part cut in
//! two by a shadow or a fixture's occlusion).

use nalgebra::SymmetricEigen;

use crate::geometry::mesh::TriMesh;
use crate::geometry::{Matrix3, Point3, Vector3};

/// What selection knows of a body of the CAD.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodySize {
    /// Bounding-box extents, sorted, larger first, mm.
    pub extent_mm: [f64; 3],
    /// Surface area, mm².
    pub area_mm2: f64,
}

impl BodySize {
    pub fn of_mesh(mesh: &TriMesh) -> BodySize {
        BodySize {
            extent_mm: sorted_desc(mesh.bounding_box().extent()),
            area_mm2: mesh.total_area(),
        }
    }
    pub fn diagonal(&self) -> f64 {
        let e = self.extent_mm;
        (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
    }
}

pub(crate) fn sorted_desc(mut e: [f64; 3]) -> [f64; 3] {
    e.sort_by(|a, b| b.total_cmp(a));
    e
}

/// Tolerances of the match.
#[derive(Clone, Debug, PartialEq)]
pub struct SelectOptions {
    pub fit_rel: f64,
    pub fit_abs_mm: f64,
    pub min_cover: f64,
}

impl Default for SelectOptions {
    fn default() -> Self {
        SelectOptions {
            fit_rel: 0.1,
            fit_abs_mm: 3.0,
            min_cover: 0.7,
        }
    }
}

/// Sorted extents (larger first, mm) of the smallest box found around `pts`; `up` fixes
/// one axis of the box (the table's normal), else the principal axes are tried.
pub fn box_extents(pts: &[Point3], up: Option<&Vector3>) -> [f64; 3] {
    if pts.is_empty() {
        return [0.0; 3];
    }
    let ups: Vec<Vector3> = match up {
        Some(u) => vec![u.normalize()],
        None => principal_axes(pts),
    };
    let mut best = [f64::INFINITY; 3];
    let mut best_cost = f64::INFINITY;
    for u in &ups {
        let helper = if u.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let a = u.cross(&helper).normalize();
        let b = u.cross(&a);
        for step in 0..45 {
            let t = (2.0 * step as f64).to_radians();
            let e1 = a * t.cos() + b * t.sin();
            let e2 = u.cross(&e1);
            let e = [
                extent_along(pts, u),
                extent_along(pts, &e1),
                extent_along(pts, &e2),
            ];
            let cost = (e[0] + 1.0) * (e[1] + 1.0) * (e[2] + 1.0);
            if cost < best_cost {
                best_cost = cost;
                best = e;
            }
        }
    }
    sorted_desc(best)
}

/// Extent of `pts` along `d`, without the 0.5 % most extreme on either side (outliers at
/// the rim of a cluster do not make it larger).
fn extent_along(pts: &[Point3], d: &Vector3) -> f64 {
    let mut s: Vec<f64> = pts.iter().map(|p| d.dot(&p.coords)).collect();
    let n = s.len();
    if n == 0 {
        return 0.0;
    }
    let k = n / 200;
    let (_, lo, _) = s.select_nth_unstable_by(k, f64::total_cmp);
    let lo = *lo;
    let (_, hi, _) = s.select_nth_unstable_by(n - 1 - k, f64::total_cmp);
    *hi - lo
}

fn principal_axes(pts: &[Point3]) -> Vec<Vector3> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in pts {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let axes: Vec<Vector3> = (0..3)
        .map(|k| eig.eigenvectors.column(k).into_owned())
        .filter(|v| v.norm().is_finite() && v.norm() > 0.5)
        .map(|v| v.normalize())
        .collect();
    if axes.is_empty() {
        vec![Vector3::z()]
    } else {
        axes
    }
}

/// Whether a box of `extent` fits `body`, and its score (lower is better).
pub fn match_score(extent: &[f64; 3], body: &BodySize, opts: &SelectOptions) -> Option<f64> {
    let b = body.extent_mm;
    let fits = (0..3).all(|i| extent[i] <= (1.0 + opts.fit_rel) * b[i] + opts.fit_abs_mm);
    let covers = extent[0] >= opts.min_cover * b[0];
    (fits && covers).then(|| {
        (0..3)
            .map(|i| ((extent[i] + 2.0) / (b[i] + 2.0)).ln().abs())
            .sum()
    })
}

/// For each body, the clusters that make it (empty: not found). `clusters[c]` holds the
/// representatives of cluster `c`; `eligible[c]` is false for specks.
pub fn assign(
    clusters: &[Vec<Point3>],
    eligible: &[bool],
    extents: &[[f64; 3]],
    bodies: &[BodySize],
    up: Option<&Vector3>,
    opts: &SelectOptions,
) -> Vec<Vec<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (b, body) in bodies.iter().enumerate() {
        for c in 0..clusters.len() {
            if !eligible[c] {
                continue;
            }
            if let Some(s) = match_score(&extents[c], body, opts) {
                pairs.push((s, b, c));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut of_body: Vec<Vec<usize>> = vec![vec![]; bodies.len()];
    let mut taken = vec![false; clusters.len()];
    for &(_, b, c) in &pairs {
        if of_body[b].is_empty() && !taken[c] {
            of_body[b].push(c);
            taken[c] = true;
        }
    }
    // fragments: larger clusters first, each to the first body whose union still fits
    let mut rest: Vec<usize> = (0..clusters.len())
        .filter(|&c| eligible[c] && !taken[c])
        .collect();
    rest.sort_by(|&a, &b| clusters[b].len().cmp(&clusters[a].len()).then(a.cmp(&b)));
    for c in rest {
        for (b, body) in bodies.iter().enumerate() {
            if of_body[b].is_empty() {
                continue;
            }
            let mut union: Vec<Point3> = of_body[b]
                .iter()
                .flat_map(|&k| clusters[k].iter().copied())
                .collect();
            union.extend_from_slice(&clusters[c]);
            let e = box_extents(&union, up);
            let fits =
                (0..3).all(|i| e[i] <= (1.0 + opts.fit_rel) * body.extent_mm[i] + opts.fit_abs_mm);
            if fits {
                of_body[b].push(c);
                break;
            }
        }
    }
    of_body
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// Points on the surface of a box `e` (corner at `at`), turned by `rot`: 1 mm grid.
    fn box_surface(e: [f64; 3], at: [f64; 3], rot: &Rotation3<f64>) -> Vec<Point3> {
        let mut pts = Vec::new();
        let steps = |l: f64| (0..=(l as usize)).map(move |k| k as f64);
        for x in steps(e[0]) {
            for y in steps(e[1]) {
                for z in [0.0, e[2]] {
                    pts.push(Point3::new(x, y, z));
                }
            }
            for z in steps(e[2]) {
                for y in [0.0, e[1]] {
                    pts.push(Point3::new(x, y, z));
                }
            }
        }
        pts.iter()
            .map(|p| rot * Point3::new(p.x + at[0], p.y + at[1], p.z + at[2]))
            .collect()
    }

    #[test]
    fn box_extents_of_a_turned_box_are_its_own() {
        for (k, rot) in [
            Rotation3::from_euler_angles(0.0, 0.0, 0.6),
            Rotation3::from_euler_angles(0.4, 1.1, -0.3),
            Rotation3::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 2.0),
        ]
        .iter()
        .enumerate()
        {
            let pts = box_surface([95.0, 20.0, 8.0], [3.0, -4.0, 1.0], rot);
            let up = rot * Vector3::z();
            let with_up = box_extents(&pts, Some(&up));
            let without = box_extents(&pts, None);
            for (i, want) in [95.0, 20.0, 8.0].iter().enumerate() {
                assert!(
                    (with_up[i] - want).abs() < 0.05 * want + 0.3,
                    "rot {k}: {with_up:?}"
                );
                assert!(
                    (without[i] - want).abs() < 0.05 * want + 0.3,
                    "rot {k}: {without:?}"
                );
            }
        }
    }

    #[test]
    fn the_bar_wins_over_a_block_and_a_frame_and_two_bodies_get_two_clusters() {
        let id = Rotation3::identity();
        let bar = BodySize {
            extent_mm: [95.0, 20.0, 8.0],
            area_mm2: 5640.0,
        };
        let cube = BodySize {
            extent_mm: [50.0, 50.0, 50.0],
            area_mm2: 15000.0,
        };
        let clusters = vec![
            box_surface([30.0, 30.0, 20.0], [0.0, 0.0, 0.0], &id), // clamp block
            box_surface([60.0, 24.0, 10.0], [100.0, 0.0, 0.0], &id), // another part
            box_surface([95.0, 20.0, 8.0], [0.0, 100.0, 0.0], &id), // the bar
            box_surface([50.0, 50.0, 50.0], [200.0, 0.0, 0.0], &id), // the cube
            vec![Point3::new(500.0, 0.0, 0.0)],                    // a speck
        ];
        let eligible = vec![true, true, true, true, false];
        let up = Vector3::z();
        let ext: Vec<[f64; 3]> = clusters.iter().map(|c| box_extents(c, Some(&up))).collect();
        let opts = SelectOptions::default();
        let got = assign(&clusters, &eligible, &ext, &[bar], Some(&up), &opts);
        assert_eq!(got, vec![vec![2]]);
        let got = assign(&clusters, &eligible, &ext, &[bar, cube], Some(&up), &opts);
        assert_eq!(got, vec![vec![2], vec![3]]);
        // without the bar, nothing is taken for it (the frame is too short, the block too wide)
        let got = assign(
            &clusters[..2],
            &eligible[..2],
            &ext[..2],
            &[bar],
            Some(&up),
            &opts,
        );
        assert_eq!(got, vec![Vec::<usize>::new()]);
    }

    #[test]
    fn a_bar_cut_in_two_by_a_shadow_is_joined() {
        let id = Rotation3::identity();
        let bar = BodySize {
            extent_mm: [95.0, 20.0, 8.0],
            area_mm2: 5640.0,
        };
        let a = box_surface([70.0, 20.0, 8.0], [0.0, 0.0, 0.0], &id);
        let b = box_surface([20.0, 20.0, 8.0], [75.0, 0.0, 0.0], &id);
        let block = box_surface([20.0, 20.0, 20.0], [0.0, 40.0, 0.0], &id);
        let clusters = vec![b, a, block];
        let up = Vector3::z();
        let ext: Vec<[f64; 3]> = clusters.iter().map(|c| box_extents(c, Some(&up))).collect();
        let got = assign(
            &clusters,
            &[true; 3],
            &ext,
            &[bar],
            Some(&up),
            &SelectOptions::default(),
        );
        assert_eq!(got, vec![vec![1, 0]]);
    }
}
