//! A voxel hash of a point cloud: one linear pass that maps every point to the cell of edge
//! `size` mm holding it and gives each occupied cell a representative (the centroid of its
//! points). Cells are numbered in the order of their first point, so the result does not
//! depend on hashing or threads. Frame: whatever frame the points are in (the scan frame).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use crate::geometry::Point3;

/// A multiply-shift hash for packed cell keys (the keys are already well spread integers;
/// SipHash would cost more than the rest of the pass).
#[derive(Default)]
pub(crate) struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, k: u64) {
        self.0 = (k ^ (k >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

pub(crate) type CellMap<V> = HashMap<u64, V, BuildHasherDefault<CellHasher>>;

/// The packed key of the cell holding `p` (21 bits per axis, offset so that negative
/// coordinates pack; a cloud spans far less than 2²⁰ cells per axis at the sizes used).
pub(crate) fn cell_key(p: &Point3, inv_size: f64) -> u64 {
    const OFF: i64 = 1 << 20;
    const MASK: i64 = (1 << 21) - 1;
    let c = |v: f64| (((v * inv_size).floor() as i64) + OFF) & MASK;
    (c(p.x) as u64) | ((c(p.y) as u64) << 21) | ((c(p.z) as u64) << 42)
}

/// Occupied cells of a cloud (or of the points that `keep` selects).
#[derive(Clone, Debug)]
pub struct VoxelGrid {
    /// Cell edge, mm.
    pub size: f64,
    /// Centroid of each occupied cell's points.
    pub centroids: Vec<Point3>,
    /// Points per cell.
    pub counts: Vec<u32>,
    /// Cell of each input point (`u32::MAX` for points not selected).
    pub cell_of: Vec<u32>,
}

impl VoxelGrid {
    /// Bins the points with `keep(i)` true into cells of edge `size` (> 0, finite).
    pub fn new(points: &[Point3], size: f64, keep: impl Fn(usize) -> bool) -> VoxelGrid {
        let inv = 1.0 / size;
        let mut map: CellMap<u32> = CellMap::default();
        let mut sums: Vec<[f64; 3]> = Vec::new();
        let mut counts: Vec<u32> = Vec::new();
        let mut cell_of = vec![u32::MAX; points.len()];
        for (i, p) in points.iter().enumerate() {
            if !keep(i) {
                continue;
            }
            let next = counts.len() as u32;
            let c = *map.entry(cell_key(p, inv)).or_insert(next);
            if c == next {
                sums.push([0.0; 3]);
                counts.push(0);
            }
            let s = &mut sums[c as usize];
            s[0] += p.x;
            s[1] += p.y;
            s[2] += p.z;
            counts[c as usize] += 1;
            cell_of[i] = c;
        }
        let centroids = sums
            .iter()
            .zip(&counts)
            .map(|(s, &n)| {
                let n = f64::from(n);
                Point3::new(s[0] / n, s[1] / n, s[2] / n)
            })
            .collect();
        VoxelGrid {
            size,
            centroids,
            counts,
            cell_of,
        }
    }

    pub fn len(&self) -> usize {
        self.counts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cells_match_brute_force_binning() {
        // seed 5: points over a box that straddles the origin (negative cells pack too)
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pts: Vec<Point3> = (0..5000)
            .map(|_| {
                Point3::new(
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-3.0..3.0),
                )
            })
            .collect();
        let g = VoxelGrid::new(&pts, 1.5, |i| i % 7 != 0);
        // brute force: two selected points share a cell iff their floored coordinates agree
        let floor = |p: &Point3| {
            [
                (p.x / 1.5).floor() as i64,
                (p.y / 1.5).floor() as i64,
                (p.z / 1.5).floor() as i64,
            ]
        };
        for i in (0..pts.len()).step_by(37) {
            for j in (0..pts.len()).step_by(41) {
                let (ci, cj) = (g.cell_of[i], g.cell_of[j]);
                if i % 7 == 0 || j % 7 == 0 {
                    continue;
                }
                assert_eq!(ci == cj, floor(&pts[i]) == floor(&pts[j]), "{i} {j}");
            }
        }
        assert!(pts
            .iter()
            .enumerate()
            .all(|(i, _)| (i % 7 == 0) == (g.cell_of[i] == u32::MAX)));
        let total: u32 = g.counts.iter().sum();
        assert_eq!(total as usize, pts.len() - pts.len().div_ceil(7));
        // each centroid lies in its cell
        for (i, p) in pts.iter().enumerate() {
            if g.cell_of[i] != u32::MAX {
                assert_eq!(floor(&g.centroids[g.cell_of[i] as usize]), floor(p));
            }
        }
    }
}
