//! Euclidean clustering: the voxel representatives that are not table, joined into one
//! cluster when they lie within `gap` mm of each other (a k-d tree radius query per
//! representative, kiddo's `ImmutableKdTree`, and a union–find). Clusters are numbered by
//! their first representative, so the labels depend on neither threads nor the tree's
//! layout. Scan frame, mm.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::geometry::Point3;

/// Union–find over `0..n` with path halving; the root is always the smallest index.
struct Forest(Vec<u32>);

impl Forest {
    fn root(&mut self, mut i: u32) -> u32 {
        while self.0[i as usize] != i {
            let up = self.0[self.0[i as usize] as usize];
            self.0[i as usize] = up;
            i = up;
        }
        i
    }
    fn join(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.root(a), self.root(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.0[hi as usize] = lo;
        }
    }
}

/// The cluster of each of `pts` (0, 1, … in the order of each cluster's first point) and the
/// number of clusters: two points share a cluster when a chain of points, each within `gap`
/// mm of the next, joins them.
pub fn euclidean_clusters(pts: &[Point3], gap: f64) -> (Vec<u32>, usize) {
    if pts.is_empty() {
        return (vec![], 0);
    }
    let coords: Vec<[f64; 3]> = pts.iter().map(|p| [p.x, p.y, p.z]).collect();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&coords) else {
        // kiddo refuses only degenerate inputs (e.g. too many identical points): fall back
        // to one cluster per point rather than guess
        return ((0..pts.len() as u32).collect(), pts.len());
    };
    let gap_sq = gap * gap;
    // neighbour lists in parallel (chunks in order), then joined sequentially
    let neighbours: Vec<Vec<u32>> = coords
        .par_iter()
        .with_min_len(1024)
        .enumerate()
        .map(|(i, c)| {
            tree.query(c)
                .within::<SquaredEuclidean<f64>>(gap_sq)
                .unsorted()
                .execute()
                .into_iter()
                .map(|r| r.item)
                .filter(|&j| (j as usize) > i)
                .collect()
        })
        .collect();
    let mut forest = Forest((0..pts.len() as u32).collect());
    for (i, nb) in neighbours.iter().enumerate() {
        for &j in nb {
            forest.join(i as u32, j);
        }
    }
    let mut label_of_root = vec![u32::MAX; pts.len()];
    let mut labels = vec![0u32; pts.len()];
    let mut n = 0u32;
    for i in 0..pts.len() as u32 {
        let r = forest.root(i) as usize;
        if label_of_root[r] == u32::MAX {
            label_of_root[r] = n;
            n += 1;
        }
        labels[i as usize] = label_of_root[r];
    }
    (labels, n as usize)
}

/// For each of `loose` (cells too sparse to join clusters), the label of the nearest of
/// `pts` (labelled `labels`) when it lies within `gap` mm, else `u32::MAX`. The loose points
/// join no two clusters: each goes to one, or to none.
pub fn attach(pts: &[Point3], labels: &[u32], loose: &[Point3], gap: f64) -> Vec<u32> {
    if pts.is_empty() || loose.is_empty() {
        return vec![u32::MAX; loose.len()];
    }
    let coords: Vec<[f64; 3]> = pts.iter().map(|p| [p.x, p.y, p.z]).collect();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&coords) else {
        return vec![u32::MAX; loose.len()];
    };
    let gap_sq = gap * gap;
    loose
        .par_iter()
        .with_min_len(1024)
        .map(|p| {
            let near = tree
                .query(&[p.x, p.y, p.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            if near.distance <= gap_sq {
                labels[near.item as usize]
            } else {
                u32::MAX
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Brute force: connected components of the graph "within gap", by flood fill.
    fn brute(pts: &[Point3], gap: f64) -> Vec<u32> {
        let mut label = vec![u32::MAX; pts.len()];
        let mut n = 0;
        for s in 0..pts.len() {
            if label[s] != u32::MAX {
                continue;
            }
            label[s] = n;
            let mut stack = vec![s];
            while let Some(i) = stack.pop() {
                for j in 0..pts.len() {
                    if label[j] == u32::MAX && (pts[i] - pts[j]).norm() <= gap {
                        label[j] = n;
                        stack.push(j);
                    }
                }
            }
            n += 1;
        }
        label
    }

    #[test]
    fn clusters_match_brute_force_flood_fill() {
        for seed in [1u64, 2, 3] {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let pts: Vec<Point3> = (0..1500)
                .map(|_| {
                    Point3::new(
                        rng.random_range(0.0..60.0),
                        rng.random_range(0.0..60.0),
                        rng.random_range(0.0..5.0),
                    )
                })
                .collect();
            let (got, n) = euclidean_clusters(&pts, 2.2);
            let want = brute(&pts, 2.2);
            assert_eq!(got, want, "seed {seed}");
            assert_eq!(n as u32, want.iter().max().unwrap() + 1, "seed {seed}");
        }
    }

    #[test]
    fn two_blocks_a_gap_apart_are_two_clusters() {
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                pts.push(Point3::new(i as f64 * 0.5, j as f64 * 0.5, 0.0));
                pts.push(Point3::new(15.0 + i as f64 * 0.5, j as f64 * 0.5, 0.0));
            }
        }
        let (labels, n) = euclidean_clusters(&pts, 1.0);
        assert_eq!(n, 2);
        assert!(labels.iter().step_by(2).all(|&l| l == 0));
        assert!(labels.iter().skip(1).step_by(2).all(|&l| l == 1));
        assert_eq!(euclidean_clusters(&[], 1.0).1, 0);
    }

    #[test]
    fn loose_points_go_to_the_nearest_cluster_within_the_gap_and_join_none() {
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(10.0, 0.0, 0.0)];
        let labels = vec![0, 1];
        // brute force: nearest within 2 mm
        let loose: Vec<Point3> = (0..=20)
            .map(|k| Point3::new(k as f64 * 0.5, 0.3, 0.0))
            .collect();
        let got = attach(&pts, &labels, &loose, 2.0);
        for (q, &l) in loose.iter().zip(&got) {
            let (d0, d1) = ((q - pts[0]).norm(), (q - pts[1]).norm());
            let want = if d0.min(d1) > 2.0 {
                u32::MAX
            } else if d0 < d1 {
                0
            } else {
                1
            };
            assert_eq!(l, want, "{q:?}");
        }
        // the loose chain between them (at 0.5 mm) did not join 0 and 1
        assert!(got.contains(&0) && got.contains(&1) && got.contains(&u32::MAX));
        assert_eq!(attach(&[], &[], &loose, 2.0), vec![u32::MAX; loose.len()]);
    }
}
