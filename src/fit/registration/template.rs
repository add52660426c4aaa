//! Where in a cluster the part lies, for a given rotation (scan frame, mm): the part's
//! surface samples are slid over an occupancy grid of the cluster's points, and a shift
//! scores by how many samples land in occupied cells (2 each) or next to one (1 each, the 26
//! neighbours) — template matching, in the manner of a correlation, coarse to fine. It needs
//! no correspondence and is not misled by what else the cluster holds (a fixture, another
//! part): a shift that puts the part into the fixture's empty inside or off its faces scores
//! low, the one that puts it where it lies scores the most.

use nalgebra::UnitQuaternion;
use rayon::prelude::*;

use super::icp::subsample;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// Grids of more cells than this are coarsened.
const MAX_CELLS: usize = 8_000_000;
/// Shifts tried per rotation at the coarse level, at most (the step grows to fit).
const MAX_SHIFTS: usize = 6_000;
/// Samples scored at the coarse and the fine level.
const COARSE_SAMPLES: usize = 256;
const FINE_SAMPLES: usize = 1024;
/// Coarse shifts kept per rotation, and overall for the fine level.
const KEEP_PER_ROTATION: usize = 2;
const KEEP_COARSE: usize = 24;

/// Occupancy of a point set on a grid: 2 in a cell holding a point, 1 next to one, else 0.
pub struct Occupancy {
    min: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    weight: Vec<u8>,
}

impl Occupancy {
    /// The grid over the finite `points` with a margin of two cells, of cells `cell` mm (or
    /// larger, so that at most [`MAX_CELLS`] cells); None without finite points.
    pub fn new(points: &[Point3], cell: f64) -> Option<Occupancy> {
        let finite = points.iter().filter(|p| p.iter().all(|c| c.is_finite()));
        let b = Cuboid::bounding(finite)?;
        let e = b.extent();
        let mut cell = cell.max(1e-6);
        let dims = loop {
            let d = [0, 1, 2].map(|a| (e[a] / cell).floor() as usize + 5);
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= MAX_CELLS {
                break d;
            }
            cell *= 1.25;
        };
        let min = [0, 1, 2].map(|a| b.min[a] - 2.0 * cell);
        let mut occ = Occupancy {
            min,
            cell,
            dims,
            weight: vec![0; dims[0] * dims[1] * dims[2]],
        };
        let occupied: Vec<usize> = points.iter().filter_map(|p| occ.index(p)).collect();
        for &i in &occupied {
            occ.weight[i] = 2;
        }
        for &i in &occupied {
            occ.mark_neighbours(i);
        }
        Some(occ)
    }

    pub fn cell(&self) -> f64 {
        self.cell
    }

    fn index(&self, p: &Point3) -> Option<usize> {
        let mut k = [0usize; 3];
        for a in 0..3 {
            let f = ((p[a] - self.min[a]) / self.cell).floor();
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            k[a] = f as usize;
        }
        Some((k[2] * self.dims[1] + k[1]) * self.dims[0] + k[0])
    }

    fn mark_neighbours(&mut self, i: usize) {
        let [nx, ny, nz] = self.dims;
        let (x, y, z) = (i % nx, i / nx % ny, i / (nx * ny));
        for dz in z.saturating_sub(1)..=(z + 1).min(nz - 1) {
            for dy in y.saturating_sub(1)..=(y + 1).min(ny - 1) {
                for dx in x.saturating_sub(1)..=(x + 1).min(nx - 1) {
                    let j = (dz * ny + dy) * nx + dx;
                    if self.weight[j] == 0 {
                        self.weight[j] = 1;
                    }
                }
            }
        }
    }

    /// The score of `samples` shifted by `shift`: the sum of their cells' weights.
    pub fn score(&self, samples: &[Point3], shift: &Vector3) -> u32 {
        samples
            .iter()
            .map(|p| {
                self.index(&(p + shift))
                    .map_or(0, |i| self.weight[i] as u32)
            })
            .sum()
    }
}

/// The best few shifts of `samples` (scan frame, centred on the origin) that put their
/// centre on a grid of step `step` over `range`, best first: at most `keep`, each at least
/// two steps from a better one.
fn best_shifts(
    occ: &Occupancy,
    samples: &[Point3],
    range: &Cuboid,
    step: f64,
    keep: usize,
) -> Vec<(u32, Vector3)> {
    let e = range.extent();
    let n = [0, 1, 2].map(|a| (e[a] / step).floor() as usize + 1);
    let mut scored: Vec<(u32, Vector3)> = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let s = Vector3::new(
                    range.min[0] + i as f64 * step,
                    range.min[1] + j as f64 * step,
                    range.min[2] + k as f64 * step,
                );
                scored.push((occ.score(samples, &s), s));
            }
        }
    }
    // stable: equal scores keep the grid's order
    scored.sort_by_key(|x| std::cmp::Reverse(x.0));
    let mut out: Vec<(u32, Vector3)> = Vec::new();
    for (score, s) in scored {
        if out.iter().all(|(_, o)| (o - s).amax() >= 2.0 * step - 1e-9) {
            out.push((score, s));
        }
        if out.len() == keep {
            break;
        }
    }
    out
}

/// `samples` (CAD frame) turned into the scan frame by the inverse of `rotation` (a
/// `scan_to_cad` rotation), centred on the origin; and the centre taken off.
fn turned(samples: &[Point3], rotation: &UnitQuaternion<f64>) -> (Vec<Point3>, Vector3) {
    let inv = rotation.inverse();
    let pts: Vec<Point3> = samples.iter().map(|s| inv * s).collect();
    let n = pts.len().max(1) as f64;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    (pts.iter().map(|p| p - c).collect(), c)
}

/// The `scan_to_cad` pose that puts the turned samples' centre (`centre` off the origin
/// before centring) at `at` (scan frame).
fn pose_at(rotation: &UnitQuaternion<f64>, centre: &Vector3, at: &Vector3) -> Isometry3 {
    // p_scan = R⁻¹ s − c + at, so s = R (p_scan + c − at)
    let t = rotation * (centre - at);
    Isometry3::from_parts(t.into(), *rotation)
}

/// Poses (`scan_to_cad`) of the part, whose surface samples are `samples` (CAD frame), in the
/// cluster `points` (scan frame): for each of `rotations`, the shifts whose samples land on
/// the most occupied cells of a grid of `cell` mm (at most [`MAX_SHIFTS`] a rotation over the
/// cluster's box), the best [`KEEP_COARSE`] refined by a third of the step on a grid a third
/// as fine; `extra` poses are scored at the fine level as they are. The best `keep` of all
/// by the fine score, in order (equal scores in the order tried).
pub fn place(
    points: &[Point3],
    samples: &[Point3],
    rotations: &[UnitQuaternion<f64>],
    extra: &[Isometry3],
    cell: f64,
    keep: usize,
) -> Vec<Isometry3> {
    let (Some(coarse), Some(fine)) = (
        Occupancy::new(points, cell),
        Occupancy::new(points, cell / 3.0),
    ) else {
        return vec![];
    };
    let Some(range) = Cuboid::bounding(points.iter().filter(|p| p.iter().all(|c| c.is_finite())))
    else {
        return vec![];
    };
    let volume: f64 = range.extent().iter().map(|e| e + coarse.cell()).product();
    let step = coarse.cell().max((volume / MAX_SHIFTS as f64).cbrt());
    let few = subsample(samples, COARSE_SAMPLES);
    let many = subsample(samples, FINE_SAMPLES);
    let mut pool: Vec<(u32, usize, Vector3)> = rotations
        .par_iter()
        .enumerate()
        .flat_map_iter(|(r, rot)| {
            let (pts, _) = turned(&few, rot);
            best_shifts(&coarse, &pts, &range, step, KEEP_PER_ROTATION)
                .into_iter()
                .map(move |(s, at)| (s, r, at))
        })
        .collect();
    pool.sort_by_key(|x| std::cmp::Reverse(x.0));
    pool.truncate(KEEP_COARSE);
    let fine_step = step / 3.0;
    let mut found: Vec<(u32, Isometry3)> = pool
        .par_iter()
        .map(|(_, r, at)| {
            let (pts, c) = turned(&many, &rotations[*r]);
            let around = Cuboid {
                min: [0, 1, 2].map(|a| at[a] - step),
                max: [0, 1, 2].map(|a| at[a] + step + 1e-9),
            };
            let best = best_shifts(&fine, &pts, &around, fine_step, 1);
            let (score, at) = best.first().copied().unwrap_or((0, *at));
            (score, pose_at(&rotations[*r], &c, &at))
        })
        .collect();
    found.extend(extra.iter().map(|pose| {
        let (pts, c) = turned(&many, &pose.rotation);
        // the shift that puts the turned samples where the pose does
        let at = c - pose.rotation.inverse() * pose.translation.vector;
        (fine.score(&pts, &at), *pose)
    }));
    found.sort_by_key(|x| std::cmp::Reverse(x.0));
    found.into_iter().take(keep).map(|(_, p)| p).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the five upper faces of a box (no bottom), 0.5 mm grid.
    fn shell(b: &Cuboid) -> Vec<Point3> {
        let mut out = Vec::new();
        let e = b.extent();
        let steps = |l: f64| (0..=(2.0 * l) as usize).map(|k| 0.5 * k as f64);
        for u in steps(e[0]) {
            for v in steps(e[1]) {
                out.push(Point3::new(b.min[0] + u, b.min[1] + v, b.max[2]));
            }
            for w in steps(e[2]) {
                out.push(Point3::new(b.min[0] + u, b.min[1], b.min[2] + w));
                out.push(Point3::new(b.min[0] + u, b.max[1], b.min[2] + w));
            }
        }
        for v in steps(e[1]) {
            for w in steps(e[2]) {
                out.push(Point3::new(b.min[0], b.min[1] + v, b.min[2] + w));
                out.push(Point3::new(b.max[0], b.min[1] + v, b.min[2] + w));
            }
        }
        out
    }

    #[test]
    fn occupied_cells_weigh_two_their_neighbours_one() {
        let occ = Occupancy::new(
            &[Point3::new(0.5, 0.5, 0.5), Point3::new(9.5, 0.5, 0.5)],
            1.0,
        )
        .unwrap();
        let at = |x: f64, y: f64, z: f64| occ.score(&[Point3::new(x, y, z)], &Vector3::zeros());
        assert_eq!(at(0.5, 0.5, 0.5), 2);
        assert_eq!(at(1.5, 1.5, -0.5), 1);
        assert_eq!(at(2.5, 0.5, 0.5), 0);
        assert_eq!(at(9.5, 0.5, 0.5), 2);
        assert_eq!(at(500.0, 0.5, 0.5), 0);
        assert_eq!(
            occ.score(&[Point3::new(0.5, 0.5, 0.5)], &Vector3::new(9.0, 0.0, 0.0)),
            2
        );
    }

    /// A 40×20×10 box beside a 30×30×20 block it touches, seen as one cluster (scan frame =
    /// CAD frame shifted): at the true rotation the best placement is within a fine step
    /// of the truth, although the cluster's centre is 16 mm away.
    #[test]
    fn the_box_is_placed_where_it_lies_beside_the_block() {
        let part = Cuboid::new([0.0; 3], [40.0, 20.0, 10.0]).unwrap();
        let samples = shell(&part);
        let truth = Isometry3::translation(-100.0, 20.0, -5.0);
        let mut cluster: Vec<Point3> = samples.iter().map(|p| truth.inverse() * p).collect();
        let block = Cuboid::new([40.5, -5.0, 0.0], [70.5, 25.0, 20.0]).unwrap();
        cluster.extend(shell(&block).iter().map(|p| truth.inverse() * p));
        let found = place(
            &cluster,
            &samples,
            &[UnitQuaternion::identity()],
            &[],
            3.0,
            1,
        );
        let err = (found[0].translation.vector - truth.translation.vector).amax();
        assert!(err <= 1.0 + 1e-9, "{:?} vs {:?}", found[0], truth);
        assert!(found[0].rotation.angle() < 1e-12);
    }
}
