//! Local shape descriptors of a sampled surface (any frame, mm): normals by PCA over a
//! k-d-tree neighbourhood (kiddo's `ImmutableKdTree`, `within` queries) and FPFH-like
//! histograms (Rusu et al. 2009, "Fast Point Feature Histograms for 3D registration").
//!
//! For a point `p` with unit normal `u = n_p` and a neighbour `q` (normal `n_q`) at
//! `d = (q − p) / |q − p|`, with `v = d × u / |d × u|`, PFH measures
//! `α = v · n_q`, `φ = u · d` and `θ = atan2((u × v) · n_q, u · n_q)`. A scan's normals have no
//! known outside (a partial view, a handheld scanner, an open reference), so this descriptor
//! keeps only what does not change when either normal is flipped:
//!
//! `a₁ = |α|`, `a₂ = |φ|`, `a₃ = |u · n_q|`, each in `[0, 1]`, binned into [`BINS`] bins.
//!
//! `SPFH(p)` is the three histograms of `p`'s neighbours within `radius`, each normalised to
//! 100; `FPFH(p) = SPFH(p) + (1/k) Σ_q SPFH(q) / |q − p|` (the neighbours weighted by inverse
//! distance, as in PCL), normalised again per sub-histogram. The descriptor is invariant to
//! rigid motions, so a scan point and the CAD point it lies on get about the same one when
//! both neighbourhoods saw the same surface.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, SymmetricEigen};
use rayon::prelude::*;

use crate::geometry::{Point3, Vector3};

/// Bins per angle feature.
pub const BINS: usize = 11;
/// Length of a descriptor: three histograms of [`BINS`] bins.
pub const DIM: usize = 3 * BINS;

/// A descriptor.
pub type Descriptor = [f64; DIM];

/// A sampled surface with a k-d tree over its points.
pub struct Neighbourhoods {
    points: Vec<Point3>,
    tree: ImmutableKdTree<f64, 3>,
}

impl Neighbourhoods {
    pub fn new(points: Vec<Point3>) -> Neighbourhoods {
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&coords)
            .unwrap_or_else(|_| ImmutableKdTree::new_from_slice(&[[0.0; 3]]).expect("one point"));
        Neighbourhoods { points, tree }
    }

    pub fn points(&self) -> &[Point3] {
        &self.points
    }

    /// Indices of the points within `radius` of `p` (including `p` itself when it is one).
    pub fn within(&self, p: &Point3, radius: f64) -> Vec<usize> {
        if self.points.is_empty() {
            return vec![];
        }
        self.tree
            .query(&[p.x, p.y, p.z])
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .filter(|&i| i < self.points.len())
            .collect()
    }

    /// The squared distance from `p` to the nearest point (`dist_sq`), infinite when empty.
    pub fn nearest_dist_sq(&self, p: &Point3) -> f64 {
        if self.points.is_empty() {
            return f64::INFINITY;
        }
        self.tree
            .query(&[p.x, p.y, p.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute()
            .distance
    }
}

/// Unit normal (either sign) of each point from the PCA of its neighbours within `radius`;
/// zero where fewer than 5 neighbours make a plane.
pub fn normals(nb: &Neighbourhoods, radius: f64) -> Vec<Vector3> {
    nb.points()
        .par_iter()
        .map(|p| local_plane(nb, p, radius).map_or_else(Vector3::zeros, |(n, _)| n))
        .collect()
}

/// Like [`normals`], but zero where the neighbourhood is no plane: where its points spread
/// along one line (the middle eigenvalue of their covariance under `min_spread` times the
/// largest) — a laser line across a face, whose smallest eigenvector points anywhere about it.
pub fn planar_normals(nb: &Neighbourhoods, radius: f64, min_spread: f64) -> Vec<Vector3> {
    nb.points()
        .par_iter()
        .map(|p| match local_plane(nb, p, radius) {
            Some((n, [_, mid, top])) if mid >= min_spread * top => n,
            _ => Vector3::zeros(),
        })
        .collect()
}

/// The unit normal of the points of `nb` within `radius` of `p` (their covariance's
/// smallest eigenvector) and the covariance's eigenvalues, ascending; None for fewer than
/// five points or no finite normal.
fn local_plane(nb: &Neighbourhoods, p: &Point3, radius: f64) -> Option<(Vector3, [f64; 3])> {
    let idx = nb.within(p, radius);
    if idx.len() < 5 {
        return None;
    }
    let pts = nb.points();
    let mut c = Vector3::zeros();
    for &i in &idx {
        c += pts[i].coords;
    }
    c /= idx.len() as f64;
    let mut cov = Matrix3::zeros();
    for &i in &idx {
        let d = pts[i].coords - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let n: Vector3 = eig.eigenvectors.column(k).into_owned();
    let norm = n.norm();
    let mut ev = [eig.eigenvalues[0], eig.eigenvalues[1], eig.eigenvalues[2]];
    ev.sort_by(f64::total_cmp);
    (norm.is_finite() && norm > 0.0).then(|| (n / norm, ev))
}

fn bin(x: f64) -> usize {
    ((x.clamp(0.0, 1.0) * BINS as f64) as usize).min(BINS - 1)
}

fn normalise(h: &mut Descriptor) {
    for k in 0..3 {
        let s: f64 = h[k * BINS..(k + 1) * BINS].iter().sum();
        if s > 0.0 {
            for v in &mut h[k * BINS..(k + 1) * BINS] {
                *v *= 100.0 / s;
            }
        }
    }
}

/// The sign-invariant pair features `(|α|, |φ|, |u · n_q|)` of `p → q`, or None when the
/// pair has no Darboux frame (coincident points, or `q − p` along the normal).
pub fn pair_features(p: &Point3, np: &Vector3, q: &Point3, nq: &Vector3) -> Option<[f64; 3]> {
    let d = q - p;
    let len = d.norm();
    if len <= 1e-12 {
        return None;
    }
    let d = d / len;
    let v = d.cross(np);
    let vn = v.norm();
    if vn <= 1e-9 {
        return None;
    }
    let v = v / vn;
    Some([v.dot(nq).abs(), np.dot(&d).abs(), np.dot(nq).abs()])
}

/// The FPFH-like descriptor of every point (see the module doc), with neighbourhoods of
/// `radius` mm. Points without a normal get an all-zero descriptor (they match nothing well).
pub fn fpfh(nb: &Neighbourhoods, normals: &[Vector3], radius: f64) -> Vec<Descriptor> {
    let pts = nb.points();
    let neighbours: Vec<Vec<usize>> = pts.par_iter().map(|p| nb.within(p, radius)).collect();
    let spfh: Vec<Descriptor> = (0..pts.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0.0; DIM];
            if normals[i] == Vector3::zeros() {
                return h;
            }
            for &j in &neighbours[i] {
                if j == i || normals[j] == Vector3::zeros() {
                    continue;
                }
                if let Some(f) = pair_features(&pts[i], &normals[i], &pts[j], &normals[j]) {
                    for (k, x) in f.iter().enumerate() {
                        h[k * BINS + bin(*x)] += 1.0;
                    }
                }
            }
            normalise(&mut h);
            h
        })
        .collect();
    (0..pts.len())
        .into_par_iter()
        .map(|i| {
            let mut h = spfh[i];
            if normals[i] == Vector3::zeros() {
                return h;
            }
            let others: Vec<usize> = neighbours[i].iter().copied().filter(|&j| j != i).collect();
            if others.is_empty() {
                return h;
            }
            let k = others.len() as f64;
            for j in others {
                let w = 1.0 / (pts[j] - pts[i]).norm().max(1e-9) / k;
                for (a, b) in h.iter_mut().zip(&spfh[j]) {
                    *a += w * b;
                }
            }
            normalise(&mut h);
            h
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn kd_tree_neighbourhoods_match_brute_force() {
        const SEED: u64 = 11;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let pts: Vec<Point3> = (0..2000)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random()) * 10.0)
            .collect();
        let nb = Neighbourhoods::new(pts.clone());
        for q in pts.iter().step_by(97) {
            let mut got = nb.within(q, 1.3);
            got.sort();
            let want: Vec<usize> = (0..pts.len())
                .filter(|&j| (pts[j] - q).norm_squared() <= 1.3 * 1.3)
                .collect();
            assert_eq!(got, want, "seed {SEED}");
            let best = pts
                .iter()
                .map(|p| (p - q).norm_squared())
                .fold(f64::INFINITY, f64::min);
            assert_eq!(nb.nearest_dist_sq(q), best);
        }
    }

    /// A tilted plate of points: every normal is the plate's (to 1e-9) from both functions;
    /// a line of points along a tilted direction: `normals` gives some unit vector square to
    /// it, `planar_normals` none; a strip two points (0.1 mm) wide is a line too (its spreads
    /// 1 : 0.007 in the middle, 1 : 0.025 at its ends).
    #[test]
    fn planar_normals_are_the_plane_s_and_none_on_a_line() {
        let rot = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7);
        let n_true = rot * Vector3::z();
        let plate: Vec<Point3> = (0..21)
            .flat_map(|i| (0..21).map(move |j| (i, j)))
            .map(|(i, j)| rot * Point3::new(0.25 * i as f64, 0.25 * j as f64, 0.0))
            .collect();
        let nb = Neighbourhoods::new(plate);
        for (a, b) in normals(&nb, 1.0).iter().zip(planar_normals(&nb, 1.0, 0.05)) {
            assert!((a.dot(&n_true).abs() - 1.0).abs() < 1e-9, "{a}");
            assert_eq!(*a, b);
        }
        let dir = rot * Vector3::x();
        let line: Vec<Point3> = (0..60)
            .map(|i| Point3::origin() + dir * (0.1 * i as f64))
            .collect();
        let nb = Neighbourhoods::new(line);
        for (a, b) in normals(&nb, 1.0).iter().zip(planar_normals(&nb, 1.0, 0.05)) {
            assert!(
                (a.norm() - 1.0).abs() < 1e-9 && a.dot(&dir).abs() < 1e-6,
                "{a}"
            );
            assert_eq!(b, Vector3::zeros());
        }
        let strip: Vec<Point3> = (0..60)
            .flat_map(|i| (0..2).map(move |j| (i, j)))
            .map(|(i, j)| rot * Point3::new(0.1 * i as f64, 0.1 * j as f64, 0.0))
            .collect();
        let nb = Neighbourhoods::new(strip);
        assert!(planar_normals(&nb, 1.0, 0.05)
            .iter()
            .all(|n| *n == Vector3::zeros()));
    }

    #[test]
    fn pair_features_do_not_change_when_a_normal_is_flipped() {
        const SEED: u64 = 12;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        for _ in 0..200 {
            let mut r =
                || Vector3::new(rng.random(), rng.random(), rng.random()) - Vector3::repeat(0.5);
            let (p, q) = (Point3::from(r()), Point3::from(r()));
            let (np, nq) = (r().normalize(), r().normalize());
            let f = pair_features(&p, &np, &q, &nq).unwrap();
            for (a, b) in [(np, -nq), (-np, nq), (-np, -nq)] {
                let g = pair_features(&p, &a, &q, &b).unwrap();
                for k in 0..3 {
                    assert!((f[k] - g[k]).abs() < 1e-12, "seed {SEED}");
                }
            }
        }
    }

    /// Points on a sphere of radius 10 and on a plane: the normals are radial and vertical,
    /// and the descriptors of a rotated and shifted copy are the same.
    #[test]
    fn normals_and_descriptors_follow_a_rigid_motion() {
        const SEED: u64 = 13;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let mut pts = Vec::new();
        for _ in 0..3000 {
            let v = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            );
            if v.norm() > 0.05 {
                pts.push(Point3::from(v.normalize() * 10.0));
            }
        }
        let nb = Neighbourhoods::new(pts.clone());
        let n = normals(&nb, 2.5);
        for (p, ni) in pts.iter().zip(&n) {
            assert!(ni.dot(&p.coords.normalize()).abs() > 0.99, "seed {SEED}");
        }
        let f = fpfh(&nb, &n, 4.0);
        let rot = UnitQuaternion::from_euler_angles(0.7, -1.9, 2.4);
        let moved: Vec<Point3> = pts
            .iter()
            .map(|p| rot * p + Vector3::new(30.0, -4.0, 7.0))
            .collect();
        let nb2 = Neighbourhoods::new(moved);
        let n2 = normals(&nb2, 2.5);
        let f2 = fpfh(&nb2, &n2, 4.0);
        let worst = f
            .iter()
            .zip(&f2)
            .map(|(a, b)| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "seed {SEED}: {worst}");
    }
}
