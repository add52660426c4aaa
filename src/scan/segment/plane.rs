//! Table planes: seeded RANSAC plane hypotheses on the voxel representatives of the scan,
//! a least-squares refit on the inliers, and the test that tells the table from the part's
//! own flat faces (scan frame, mm).
//!
//! A hypothesis through three representatives is scored by its inliers (`|n·p − d| ≤ tol`)
//! among a fixed subsample; the best is refitted (smallest principal axis of its inliers'
//! covariance, twice). Its inliers are then split into connected patches on an in-plane grid
//! (a top face of the part and the top of a block beside it are coplanar but not connected),
//! and a patch is **table** when no face of the part could be that large: its in-plane
//! extent (0.5 % trimmed at either end) exceeds the part's diagonal (`1.1 × diagonal + 3 mm`), or its area exceeds
//! `0.6 ×` the part's surface area (a face of a closed body is at most half of its area). A
//! table must also have the rest of the cloud on one side of it (at most
//! [`PlaneOptions::max_other_side`] of the remaining representatives beyond the tolerance on
//! the other side); those few, where they lie within the table's outline
//! ([`Footprint`]), are left out with it as "below the table plane" (a table hides only what
//! is beneath it: a part beside a step of the table is not below the step).
//!
//! A patch that **could be a face** of the part is still the table when the rest lies on
//! one side of it *and* at least half of that rest lies deep in the patch's holes: a table
//! seen only just around the part (smaller than the part's top face) surrounds what stands on
//! it, while whatever lies behind a face of the part lies outside the face's outline or on
//! its rim.

use nalgebra::{Matrix3, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::footprint::Footprint;
use super::voxel::CellMap;
use crate::geometry::{Point3, Vector3};

/// A plane `n · p = offset` (unit normal `n`, scan frame) with the patch found on it.
#[derive(Clone, Debug, PartialEq)]
pub struct TablePlane {
    /// Unit normal, pointing to the side where the rest of the scene lies.
    pub normal: Vector3,
    pub offset: f64,
    /// In-plane extents of the patch along its principal directions, mm (larger first).
    pub extent_mm: [f64; 2],
    /// Area covered by the patch, mm² (occupied cells of the in-plane grid).
    pub area_mm2: f64,
}

impl TablePlane {
    /// Signed distance of `p` from the plane, positive on the scene's side, mm.
    pub fn signed_distance(&self, p: &Point3) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// Options of the plane search.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneOptions {
    /// Inlier tolerance, mm.
    pub tolerance: f64,
    /// Hypotheses per plane.
    pub iterations: usize,
    /// Representatives that score a hypothesis.
    pub score_sample: usize,
    /// Planes tried (table or not) before the search stops.
    pub max_planes: usize,
    /// Representatives beyond the table (farther than `edge_mm`), as a share of those in
    /// front of it, that a table allows.
    pub max_other_side: f64,
    /// Depth of the table's own edge faces, which a scanner may see below its top, mm.
    pub edge_mm: f64,
    pub seed: u64,
}

impl Default for PlaneOptions {
    fn default() -> Self {
        PlaneOptions {
            tolerance: 0.4,
            iterations: 250,
            score_sample: 4000,
            max_planes: 6,
            max_other_side: 0.2,
            edge_mm: 5.0,
            seed: 0x7AB1E,
        }
    }
}

/// What the part's size allows a face of it to be.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceLimits {
    /// Longest in-plane extent a face can have, mm.
    pub max_extent: f64,
    /// Largest area a face can have, mm².
    pub max_area: f64,
}

impl FaceLimits {
    /// From the largest body's diagonal (mm) and surface area (mm²).
    pub fn of_part(diagonal: f64, surface_area: f64) -> FaceLimits {
        FaceLimits {
            max_extent: 1.1 * diagonal + 3.0,
            max_area: 0.6 * surface_area,
        }
    }
}

/// The least-squares plane of `pts` (centroid, unit normal), or None when degenerate.
pub fn fit_plane(pts: &[Point3]) -> Option<(Point3, Vector3)> {
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in pts {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = eig.eigenvectors.column(k).into_owned();
    let norm = normal.norm();
    (norm.is_finite() && norm > 0.5).then(|| (Point3::from(c), normal / norm))
}

/// Best plane through the `active` representatives by RANSAC + refit: (normal, offset).
fn ransac(
    reps: &[Point3],
    active: &[usize],
    opts: &PlaneOptions,
    round: u64,
) -> Option<(Vector3, f64)> {
    if active.len() < 3 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    rng.set_stream(round);
    let sample: Vec<usize> = if active.len() <= opts.score_sample {
        active.to_vec()
    } else {
        rand::seq::index::sample(&mut rng, active.len(), opts.score_sample)
            .into_iter()
            .map(|k| active[k])
            .collect()
    };
    let tol = opts.tolerance;
    let mut best: Option<(usize, Vector3, f64)> = None;
    for _ in 0..opts.iterations {
        let a = reps[sample[rng.random_range(0..sample.len())]];
        let b = reps[sample[rng.random_range(0..sample.len())]];
        let c = reps[sample[rng.random_range(0..sample.len())]];
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        if len.is_nan() || len <= 1e-6 {
            continue;
        }
        let n = n / len;
        let d = n.dot(&a.coords);
        let score = sample
            .iter()
            .filter(|&&i| (n.dot(&reps[i].coords) - d).abs() <= tol)
            .count();
        if best.as_ref().is_none_or(|b| score > b.0) {
            best = Some((score, n, d));
        }
    }
    let (_, mut n, mut d) = best?;
    for _ in 0..2 {
        let inl: Vec<Point3> = active
            .iter()
            .map(|&i| reps[i])
            .filter(|p| (n.dot(&p.coords) - d).abs() <= tol)
            .collect();
        let (c, m) = fit_plane(&inl)?;
        n = m;
        d = n.dot(&c.coords);
    }
    Some((n, d))
}

/// Connected patches of in-plane points (cells of edge `cell` mm, 8-neighbourhood), each a
/// list of indices into `uv`, in the order of their first point.
fn patches(uv: &[[f64; 2]], cell: f64) -> Vec<Vec<usize>> {
    let key = |p: &[f64; 2]| {
        let i = (p[0] / cell).floor() as i64;
        let j = (p[1] / cell).floor() as i64;
        (i, j)
    };
    let pack = |(i, j): (i64, i64)| {
        ((i + (1 << 31)) as u64) << 32 | ((j + (1 << 31)) as u64 & 0xFFFF_FFFF)
    };
    let mut cells: CellMap<Vec<usize>> = CellMap::default();
    let mut order: Vec<(i64, i64)> = Vec::new();
    for (k, p) in uv.iter().enumerate() {
        let c = key(p);
        let e = cells.entry(pack(c)).or_default();
        if e.is_empty() {
            order.push(c);
        }
        e.push(k);
    }
    let mut seen: CellMap<()> = CellMap::default();
    let mut out = Vec::new();
    for &start in &order {
        if seen.contains_key(&pack(start)) {
            continue;
        }
        seen.insert(pack(start), ());
        let mut stack = vec![start];
        let mut members = Vec::new();
        while let Some((i, j)) = stack.pop() {
            if let Some(m) = cells.get(&pack((i, j))) {
                members.extend_from_slice(m);
            }
            for di in -1..=1 {
                for dj in -1..=1 {
                    let nb = (i + di, j + dj);
                    if cells.contains_key(&pack(nb)) && !seen.contains_key(&pack(nb)) {
                        seen.insert(pack(nb), ());
                        stack.push(nb);
                    }
                }
            }
        }
        members.sort_unstable();
        out.push(members);
    }
    out
}

/// In-plane principal extents of 2D points (larger first).
fn extents_2d(uv: &[[f64; 2]]) -> [f64; 2] {
    let n = uv.len().max(1) as f64;
    let (mu, mv) = uv.iter().fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
    let (mu, mv) = (mu / n, mv / n);
    let (mut suu, mut suv, mut svv) = (0.0, 0.0, 0.0);
    for p in uv {
        let (a, b) = (p[0] - mu, p[1] - mv);
        suu += a * a;
        suv += a * b;
        svv += b * b;
    }
    let theta = 0.5 * (2.0 * suv).atan2(suu - svv);
    let (c, s) = (theta.cos(), theta.sin());
    // ranges without the 0.5 % most extreme at either end (stray points near the plane)
    let trimmed = |mut v: Vec<f64>| -> (f64, f64) {
        let n = v.len();
        if n == 0 {
            return (0.0, 0.0);
        }
        let k = n / 200;
        let lo = *v.select_nth_unstable_by(k, f64::total_cmp).1;
        let hi = *v.select_nth_unstable_by(n - 1 - k, f64::total_cmp).1;
        (lo, hi)
    };
    let (lo0, hi0) = trimmed(uv.iter().map(|p| c * p[0] + s * p[1]).collect());
    let (lo1, hi1) = trimmed(uv.iter().map(|p| -s * p[0] + c * p[1]).collect());
    let (lo, hi) = ([lo0, lo1], [hi0, hi1]);
    let e = [(hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0)];
    if e[0] >= e[1] {
        e
    } else {
        [e[1], e[0]]
    }
}

/// Points a cell needs to count as surface: a quarter (rounded up) of the typical point's
/// cell — the median of the cell counts weighted by those counts, i.e. the count of the cell
/// that holds the median point — when cells hold several points (a sparse scan of one point
/// per cell keeps every cell).
///
/// Weighted by points, not by cells: a carpet of scattered outliers makes far more cells
/// (of one or two points each) than the surfaces do, and the plain median of the cell counts
/// would then be an outlier cell's, letting the carpet into the plane search, where it joins
/// the part's top face to the whole scene and makes it a "table". The points, by contrast,
/// are nearly all on surfaces, whatever the outlier share of a real scan.
fn min_support(counts: &[u32]) -> u32 {
    let median = median_point_cell(counts);
    if median < 8 {
        1
    } else {
        median.div_ceil(4)
    }
}

/// The count of the cell that holds the median point: the median of the cell counts
/// weighted by those counts (0 for no cells).
pub(crate) fn median_point_cell(counts: &[u32]) -> u32 {
    let mut c = counts.to_vec();
    c.sort_unstable();
    let total: u64 = c.iter().map(|&n| u64::from(n)).sum();
    let mut acc = 0u64;
    for &n in &c {
        acc += u64::from(n);
        if 2 * acc >= total {
            return n;
        }
    }
    0
}

/// Two unit vectors spanning the plane of normal `n`.
fn plane_basis(n: &Vector3) -> (Vector3, Vector3) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = n.cross(&helper).normalize();
    (u, n.cross(&u))
}

/// The table planes among the representatives `reps` of cell edge `cell` mm: each plane,
/// per representative the index of the plane whose table patch holds it (or that it lies
/// beneath), else None, and each table's outline ([`Footprint`]).
pub fn find_tables(
    reps: &[Point3],
    counts: &[u32],
    cell: f64,
    limits: &FaceLimits,
    opts: &PlaneOptions,
) -> (Vec<TablePlane>, Vec<Option<usize>>, Vec<Footprint>) {
    let mut owner: Vec<Option<usize>> = vec![None; reps.len()];
    // representatives still open to hypotheses (tables and rejected planes leave); cells of
    // scattered outliers (far fewer points than a surface's cells) never are: a carpet of
    // them would join a face to the whole scene in the patch search
    let support = min_support(counts);
    let mut open: Vec<bool> = counts.iter().map(|&n| n >= support).collect();
    let mut tables = Vec::new();
    let mut footprints = Vec::new();
    let tol = opts.tolerance;
    for round in 0..opts.max_planes {
        let active: Vec<usize> = (0..reps.len()).filter(|&i| open[i]).collect();
        let Some((n, d)) = ransac(reps, &active, opts, round as u64) else {
            break;
        };
        let inl: Vec<usize> = active
            .iter()
            .copied()
            .filter(|&i| (n.dot(&reps[i].coords) - d).abs() <= tol)
            .collect();
        if inl.len() < 3 {
            break;
        }
        let (u, v) = plane_basis(&n);
        let uv: Vec<[f64; 2]> = inl
            .iter()
            .map(|&i| [u.dot(&reps[i].coords), v.dot(&reps[i].coords)])
            .collect();
        for patch in patches(&uv, 2.0 * cell) {
            let members: Vec<usize> = patch.iter().map(|&k| inl[k]).collect();
            for &i in &members {
                open[i] = false;
            }
            // too few cells to be judged a table (`surrounds` needs as many beside it); each
            // judgement reads every cell, so a scene of isolated cells (a scan 25× too
            // large, in the CAD's cells) would otherwise cost cells² here
            if members.len() < MIN_TABLE_CELLS {
                continue;
            }
            let puv: Vec<[f64; 2]> = patch.iter().map(|&k| uv[k]).collect();
            let candidate = Candidate {
                n,
                d,
                extent: extents_2d(&puv),
                area: occupied_area(&puv, cell),
                footprint: Footprint::new(&puv, u, v, 2.0 * cell),
                members: members.len(),
            };
            let scene = Scene {
                reps,
                counts,
                support,
                owner: &owner,
            };
            let Some(sign) = candidate.table_side(&scene, limits, opts) else {
                continue;
            };
            let k = tables.len();
            let plane = TablePlane {
                normal: n * sign,
                offset: d * sign,
                extent_mm: candidate.extent,
                area_mm2: candidate.area,
            };
            for &i in &members {
                owner[i] = Some(k);
            }
            for (i, p) in reps.iter().enumerate() {
                if owner[i].is_none()
                    && plane.signed_distance(p) < -tol
                    && candidate.footprint.covers(p)
                {
                    owner[i] = Some(k);
                    open[i] = false;
                }
            }
            tables.push(plane);
            footprints.push(candidate.footprint);
        }
    }
    (tables, owner, footprints)
}

/// Area covered by in-plane points: occupied cells of edge `cell`, mm².
fn occupied_area(uv: &[[f64; 2]], cell: f64) -> f64 {
    let mut occ: CellMap<()> = CellMap::default();
    for p in uv {
        let k = ((p[0] / cell).floor() as i64 + (1 << 31)) as u64
            | (((p[1] / cell).floor() as i64 + (1 << 31)) as u64) << 32;
        occ.insert(k, ());
    }
    occ.len() as f64 * cell * cell
}

/// The representatives a candidate is judged against.
struct Scene<'a> {
    reps: &'a [Point3],
    counts: &'a [u32],
    support: u32,
    /// Representatives already given to a table (not counted).
    owner: &'a [Option<usize>],
}

impl Scene<'_> {
    /// The representatives that count: surface cells not yet given to a table.
    fn open(&self) -> impl Iterator<Item = &Point3> + '_ {
        self.reps
            .iter()
            .enumerate()
            .filter(|(i, _)| self.owner[*i].is_none() && self.counts[*i] >= self.support)
            .map(|(_, p)| p)
    }
}

/// A plane patch on trial.
struct Candidate {
    n: Vector3,
    d: f64,
    extent: [f64; 2],
    area: f64,
    footprint: Footprint,
    members: usize,
}

impl Candidate {
    /// The side (±1 along `n`) on which the rest of the scene lies when the patch is a
    /// table, else None. A patch too large for a face of the part is a table when the rest
    /// lies on one side of it. A patch that could be a face is a table only when, besides,
    /// the rest on that side lies in its holes (it surrounds what stands on it, as a table
    /// seen only just around the part does; the part's own faces have what lies behind them
    /// outside their outline).
    fn table_side(&self, scene: &Scene, limits: &FaceLimits, opts: &PlaneOptions) -> Option<f64> {
        let could_be_face = self.extent[0] <= limits.max_extent && self.area <= limits.max_area;
        let (sign, mine, other) = self.one_side(scene, opts);
        let one_sided = other as f64 <= opts.max_other_side * mine.max(1) as f64;
        if self.members > 50 {
            tracing::debug!(
                n = ?self.n.as_slice(),
                d = self.d,
                reps = self.members,
                extent_mm = ?self.extent,
                area_mm2 = self.area,
                on_its_side = mine,
                beyond = other,
                could_be_face,
                "plane patch"
            );
        }
        if !one_sided {
            return None;
        }
        if could_be_face && !self.surrounds(scene, sign, limits, opts) {
            return None;
        }
        Some(sign)
    }

    /// The side holding more of the rest (+1: along `n`), how many are on it and how many
    /// lie far on the other side (the table's own edge, seen within its thickness, does not
    /// count).
    fn one_side(&self, scene: &Scene, opts: &PlaneOptions) -> (f64, usize, usize) {
        let tol = opts.tolerance;
        let (mut above, mut below, mut far_above, mut far_below) = (0usize, 0, 0, 0);
        let far = (3.0 * tol).max(opts.edge_mm);
        for p in scene.open() {
            let s = self.n.dot(&p.coords) - self.d;
            if s > tol {
                above += 1;
                far_above += usize::from(s > far);
            } else if s < -tol {
                below += 1;
                far_below += usize::from(s < -far);
            }
        }
        if above >= below {
            (1.0, above, far_below)
        } else {
            (-1.0, below, far_above)
        }
    }

    /// Whether most of the rest on side `sign`, up to the part's size from the plane, lies
    /// in the patch's holes: at least [`MIN_IN_HOLES`] of it, and enough of it to be an
    /// object.
    fn surrounds(
        &self,
        scene: &Scene,
        sign: f64,
        limits: &FaceLimits,
        opts: &PlaneOptions,
    ) -> bool {
        let (mut near, mut inside) = (0usize, 0usize);
        for p in scene.open() {
            let s = sign * (self.n.dot(&p.coords) - self.d);
            if s > opts.tolerance && s <= limits.max_extent {
                near += 1;
                inside += usize::from(self.footprint.in_hole(p));
            }
        }
        near >= MIN_TABLE_CELLS && inside as f64 >= MIN_IN_HOLES * near as f64
    }
}

/// Share of the rest beside a patch that must lie in its holes for a patch that could be a
/// face of the part to be the table.
const MIN_IN_HOLES: f64 = 0.5;

/// Fewest cells a table patch has, and fewest beside a patch for its holes to be judged.
const MIN_TABLE_CELLS: usize = 30;

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    /// A noisy table z = 0 of 200×150 mm and a 95×20×8 box surface on it (top and sides),
    /// tilted by a known rotation; seed 11.
    fn scene(rot: &nalgebra::Rotation3<f64>) -> (Vec<Point3>, usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.03).unwrap();
        let mut pts = Vec::new();
        let step = 1.0;
        let mut x: f64 = -100.0;
        while x < 100.0 {
            let mut y: f64 = -75.0;
            while y < 75.0 {
                if !(x.abs() < 48.0 && y.abs() < 11.0) {
                    pts.push(Point3::new(x, y, noise.sample(&mut rng)));
                }
                y += step;
            }
            x += step;
        }
        let n_table = pts.len();
        let mut x = -47.5;
        while x <= 47.5 {
            let mut y = -10.0;
            while y <= 10.0 {
                pts.push(Point3::new(x, y, 8.0 + noise.sample(&mut rng)));
                y += step * 0.5;
            }
            let mut z = 0.5;
            while z <= 8.0 {
                pts.push(Point3::new(x, -10.0 + noise.sample(&mut rng), z));
                pts.push(Point3::new(x, 10.0 + noise.sample(&mut rng), z));
                z += 0.5;
            }
            x += step * 0.5;
        }
        (pts.iter().map(|p| rot * p).collect(), n_table)
    }

    #[test]
    fn the_table_is_found_and_the_top_face_is_not_taken_for_it() {
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.7);
        let (pts, n_table) = scene(&rot);
        // the box's area: 2·(95·20 + 95·8 + 20·8), diagonal √(95²+20²+8²)
        let limits = FaceLimits::of_part(97.4, 2.0 * (1900.0 + 760.0 + 160.0));
        let (tables, owner, _) = find_tables(
            &pts,
            &vec![1; pts.len()],
            1.0,
            &limits,
            &PlaneOptions::default(),
        );
        assert_eq!(tables.len(), 1, "{tables:?}");
        let up = rot * Vector3::z();
        assert!(tables[0].normal.dot(&up) > 0.9999, "{:?}", tables[0].normal);
        assert!(tables[0].offset.abs() < 0.02);
        let table_hits = owner[..n_table].iter().filter(|o| o.is_some()).count();
        let part_hits = owner[n_table..].iter().filter(|o| o.is_some()).count();
        assert_eq!(table_hits, n_table);
        // only the side walls' lowest points (z = 0.5 > tolerance 0.4) may be taken: none
        assert_eq!(part_hits, 0);
    }

    /// A dense scan with a carpet of outliers (0.2 per mm³ over the scene, as 0.5 % of a
    /// 10⁷-point scan): the outlier cells must not join the bar's top face to the whole
    /// scene and make it a "table" (a failure seen at that scale).
    #[test]
    fn an_outlier_carpet_does_not_make_the_top_face_a_table() {
        let rot = nalgebra::Rotation3::identity();
        let (mut pts, n_table) = scene(&rot);
        // the surface ten times denser: each point repeated with jitter
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let dense: Vec<Point3> = pts
            .iter()
            .flat_map(|p| {
                let p = *p;
                (0..10)
                    .map(|_| {
                        p + Vector3::new(
                            rng.random_range(-0.5..0.5),
                            rng.random_range(-0.5..0.5),
                            0.0,
                        )
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        let n_surface = dense.len();
        pts = dense;
        for _ in 0..(0.2 * 200.0 * 150.0 * 13.0) as usize {
            pts.push(Point3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-75.0..75.0),
                rng.random_range(-3.0..10.0),
            ));
        }
        let grid = super::super::voxel::VoxelGrid::new(&pts, 1.0, |_| true);
        let limits = FaceLimits::of_part(97.4, 5640.0);
        let (tables, owner, _) = find_tables(
            &grid.centroids,
            &grid.counts,
            1.0,
            &limits,
            &PlaneOptions::default(),
        );
        assert_eq!(tables.len(), 1, "{tables:?}");
        assert!(tables[0].normal.z > 0.999);
        // no cell of the bar's top (z = 8) belongs to the table
        let top_owned = grid
            .centroids
            .iter()
            .zip(&owner)
            .filter(|(c, o)| {
                o.is_some() && (c.z - 8.0).abs() < 0.3 && c.x.abs() < 45.0 && c.y.abs() < 9.0
            })
            .count();
        assert_eq!(top_owned, 0);
        let _ = (n_table, n_surface);
    }

    #[test]
    fn min_support_is_a_quarter_of_the_median_points_cell() {
        // 1000 outlier cells of one point and 50 surface cells of 40: the plain median cell
        // holds one point, the median point lies in a cell of 40
        let mut counts = vec![1u32; 1000];
        counts.extend(std::iter::repeat_n(40, 50));
        assert_eq!(min_support(&counts), 10);
        // brute force: the count of the cell of the median point, points listed one by one
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let counts: Vec<u32> = (0..rng.random_range(1..200))
                .map(|_| rng.random_range(1..60))
                .collect();
            let mut per_point: Vec<u32> = counts
                .iter()
                .flat_map(|&n| std::iter::repeat_n(n, n as usize))
                .collect();
            per_point.sort_unstable();
            let median = per_point[(per_point.len() - 1) / 2];
            let want = if median < 8 { 1 } else { median.div_ceil(4) };
            assert_eq!(min_support(&counts), want, "{counts:?}");
        }
        assert_eq!(min_support(&[]), 1);
        assert_eq!(min_support(&[1, 1, 2]), 1);
    }

    #[test]
    fn a_lone_part_has_no_table() {
        let rot = nalgebra::Rotation3::identity();
        let (pts, n_table) = scene(&rot);
        let part = &pts[n_table..];
        let limits = FaceLimits::of_part(97.4, 5640.0);
        let (tables, owner, _) = find_tables(
            part,
            &vec![1; part.len()],
            1.0,
            &limits,
            &PlaneOptions::default(),
        );
        assert!(tables.is_empty(), "{tables:?}");
        assert!(owner.iter().all(Option::is_none));
    }

    #[test]
    fn fit_plane_recovers_a_planted_plane() {
        let n = Vector3::new(1.0, -2.0, 3.0).normalize();
        let (u, v) = plane_basis(&n);
        let pts: Vec<Point3> = (0..50)
            .map(|k| {
                let a = (k % 7) as f64 - 3.0;
                let b = (k / 7) as f64 - 3.0;
                Point3::from(n * 4.0 + u * a + v * b)
            })
            .collect();
        let (c, m) = fit_plane(&pts).unwrap();
        assert!(m.dot(&n).abs() > 1.0 - 1e-12);
        assert!((m.dot(&c.coords).abs() - 4.0).abs() < 1e-9);
        assert!(fit_plane(&pts[..2]).is_none());
    }
}
