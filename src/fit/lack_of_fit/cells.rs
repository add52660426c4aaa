//! Binned residual maps and the test for structure beyond the noise (CAD frame, mm).
//!
//! The points are binned by face direction (their nominal face normal closest to ±X, ±Y,
//! ±Z) and by a grid on the part's bounding box, `n_a = max(1, round(L_a / s))` cells along
//! each axis with `s = clamp(max(L) / 12, 2 mm, 10 mm)`. Under pure noise of σ_f (the
//! face's noise along its normal, [`super::noise`]), a cell's mean residual `m_c` of `n_c`
//! points is `N(0, σ_f²/n_c)`, so `χ² = Σ_c n_c m_c² / σ_f²` is `χ²(C)` over the `C` cells
//! with at least [`MIN_CELL_POINTS`] points. The statistic is `z = (χ² − C) / √(2C)`; the
//! residual is *significantly* structured when `z > Z_THRESHOLD` **and** the structured
//! part is large enough to matter: its RMS `√(max(0, Σ_c n_c m_c² − Σ_c σ_f²) / N)` above
//! `max(FLOOR_MM, FLOOR_NOISE · σ)` — a scan of 10⁶ points makes a micron statistically
//! significant, and nobody compensates a micron. The test is made over the whole part and
//! over each face direction's cells ([`significant_anywhere`]).

use std::collections::BTreeMap;

use super::noise::{face_of, NoiseEstimate};
use super::residuals::ResidualPoint;
use crate::geometry::{Cuboid, Point3};

/// A cell needs this many points.
pub const MIN_CELL_POINTS: usize = 20;
/// `z` above which the residual is structured (one-sided p ≈ 3·10⁻⁵ for a normal `z`).
pub const Z_THRESHOLD: f64 = 4.0;
/// Structured RMS below this is never significant, mm.
pub const FLOOR_MM: f64 = 0.005;
/// … nor below this fraction of the noise.
pub const FLOOR_NOISE: f64 = 0.25;

/// Names of the face directions.
pub const FACE_NAMES: [&str; 6] = ["-X", "+X", "-Y", "+Y", "-Z", "+Z"];

/// The grid of the binned maps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellGrid {
    pub bounds: Cuboid,
    pub counts: [usize; 3],
}

impl CellGrid {
    pub fn for_part(bounds: &Cuboid) -> CellGrid {
        let ext = bounds.extent();
        let s = (ext.iter().copied().fold(0.0, f64::max) / 12.0).clamp(2.0, 10.0);
        CellGrid {
            bounds: *bounds,
            counts: ext.map(|l| ((l / s).round() as usize).max(1)),
        }
    }
    /// Cell size along each axis, mm.
    pub fn size(&self) -> [f64; 3] {
        let e = self.bounds.extent();
        std::array::from_fn(|a| e[a] / self.counts[a] as f64)
    }
    fn index(&self, p: &Point3) -> [usize; 3] {
        let e = self.bounds.extent();
        std::array::from_fn(|a| {
            let t = (p[a] - self.bounds.min[a]) / e[a].max(1e-12);
            ((t * self.counts[a] as f64).floor().max(0.0) as usize).min(self.counts[a] - 1)
        })
    }
}

/// One cell of a binned map.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub face: usize,
    pub index: [usize; 3],
    /// Mean foot of its points.
    pub center: Point3,
    pub n: usize,
    /// Mean residual and mean deviation from the nominal, mm.
    pub mean_residual: f64,
    pub mean_deviation: f64,
    /// The face's noise σ_f, mm.
    pub sigma: f64,
}

impl Cell {
    /// `n m² / σ²` of the residual: its share of χ².
    pub fn chi2(&self) -> f64 {
        self.n as f64 * self.mean_residual.powi(2) / self.sigma.powi(2)
    }
}

/// A cell's key: (face, k, j, i).
type CellKey = (usize, usize, usize, usize);
/// A cell's running sums: (n, Σ foot, Σ r, Σ dev).
type CellSums = (usize, Point3, f64, f64);

/// Bins points into cells of at least [`MIN_CELL_POINTS`] points, in a fixed order (face,
/// then z, y, x index). `value` picks what is averaged as the "residual".
pub fn bin(
    points: &[ResidualPoint],
    grid: &CellGrid,
    noise: &NoiseEstimate,
    value: impl Fn(&ResidualPoint, usize) -> f64,
) -> Vec<Cell> {
    // (face, k, j, i) → (n, Σ foot, Σ r, Σ dev)
    let mut acc: BTreeMap<CellKey, CellSums> = BTreeMap::new();
    for (i, p) in points.iter().enumerate() {
        let face = face_of(&p.face_normal);
        let idx = grid.index(&p.foot);
        let e =
            acc.entry((face, idx[2], idx[1], idx[0]))
                .or_insert((0, Point3::origin(), 0.0, 0.0));
        e.0 += 1;
        e.1 += p.foot.coords;
        e.2 += value(p, i);
        e.3 += p.deviation;
    }
    acc.into_iter()
        .filter(|(_, v)| v.0 >= MIN_CELL_POINTS)
        .map(|((face, k, j, i), (n, sum, r, d))| {
            let nf = n as f64;
            Cell {
                face,
                index: [i, j, k],
                center: Point3::from(sum.coords / nf),
                n,
                mean_residual: r / nf,
                mean_deviation: d / nf,
                sigma: noise.for_face(face).max(1e-6),
            }
        })
        .collect()
}

/// The test on a set of cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Structure {
    pub cells: usize,
    pub points: usize,
    pub chi2: f64,
    pub z: f64,
    /// RMS of the structured part of the residual, mm.
    pub structured_rms: f64,
    /// RMS of the structured part of the deviation from the nominal, mm.
    pub structured_deviation_rms: f64,
}

/// `χ²`, `z` and the structured RMS of cells (of one face or all).
pub fn structure<'a>(cells: impl IntoIterator<Item = &'a Cell>) -> Structure {
    let (mut c, mut n, mut chi2, mut e_res, mut e_dev, mut e_noise) = (0, 0, 0.0, 0.0, 0.0, 0.0);
    for cell in cells {
        c += 1;
        n += cell.n;
        chi2 += cell.chi2();
        let nf = cell.n as f64;
        e_res += nf * cell.mean_residual.powi(2);
        e_dev += nf * cell.mean_deviation.powi(2);
        e_noise += cell.sigma.powi(2);
    }
    let nn = (n as f64).max(1.0);
    Structure {
        cells: c,
        points: n,
        chi2,
        z: if c > 0 {
            (chi2 - c as f64) / (2.0 * c as f64).sqrt()
        } else {
            0.0
        },
        structured_rms: ((e_res - e_noise).max(0.0) / nn).sqrt(),
        structured_deviation_rms: ((e_dev - e_noise).max(0.0) / nn).sqrt(),
    }
}

/// The floor of the structured RMS for a noise σ, mm.
pub fn floor(sigma: f64) -> f64 {
    FLOOR_MM.max(FLOOR_NOISE * sigma)
}

/// Whether a structure is significant at noise σ.
pub fn is_significant(s: &Structure, sigma: f64) -> bool {
    s.z > Z_THRESHOLD && s.structured_rms > floor(sigma)
}

/// Whether the cells are significantly structured over the whole part or on any one face
/// direction (at that face's noise): a field on the narrow faces alone (a sideways bow of a
/// bar) is diluted below the floor by the large faces' clean cells.
pub fn significant_anywhere(cells: &[Cell], noise: &NoiseEstimate) -> bool {
    is_significant(&structure(cells), noise.sigma)
        || (0..6).any(|f| {
            let s = structure(cells.iter().filter(|c| c.face == f));
            s.cells > 0 && is_significant(&s, noise.for_face(f))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vector3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn top_face(
        seed: u64,
        sigma: f64,
        n: usize,
        bump: impl Fn(&Point3) -> f64,
    ) -> Vec<ResidualPoint> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nd = Normal::new(0.0, sigma).unwrap();
        let side = (n as f64).sqrt() as usize;
        let mut out = Vec::new();
        for i in 0..side {
            for j in 0..side {
                let foot = Point3::new(
                    100.0 * (i as f64 + 0.5) / side as f64,
                    20.0 * (j as f64 + 0.5) / side as f64,
                    8.0,
                );
                let r = nd.sample(&mut rng) + bump(&foot);
                out.push(ResidualPoint {
                    view: 0,
                    q: foot,
                    foot,
                    face_normal: Vector3::z(),
                    normal: Vector3::z(),
                    deviation: r,
                    residual: r,
                });
            }
        }
        out
    }

    fn noise(sigma: f64) -> NoiseEstimate {
        NoiseEstimate {
            sigma,
            by_face: [None; 6],
            neighbourhoods: 1000,
        }
    }

    /// Pure noise: z is standard normal (over seeds its mean is near 0 and no seed flags);
    /// a planted twist-like ramp of 0.03 mm is flagged; a 2 µm ramp on 10⁶ points is
    /// statistically visible but below the floor.
    #[test]
    fn noise_alone_passes_a_planted_ramp_is_flagged_and_microns_are_floored() {
        let grid = CellGrid::for_part(&Cuboid::new([0.0; 3], [100.0, 20.0, 8.0]).unwrap());
        let mut zs = Vec::new();
        for seed in 0..20 {
            let pts = top_face(seed, 0.015, 40_000, |_| 0.0);
            let cells = bin(&pts, &grid, &noise(0.015), |p, _| p.residual);
            let s = structure(&cells);
            assert!(!is_significant(&s, 0.015), "seed {seed}: {s:?}");
            zs.push(s.z);
        }
        let mean = zs.iter().sum::<f64>() / zs.len() as f64;
        assert!(mean.abs() < 0.6, "mean z {mean} over 20 seeds");
        let twist = |p: &Point3| 0.03 * (p.x - 50.0) / 50.0 * (p.y - 10.0) / 10.0;
        let pts = top_face(99, 0.015, 40_000, twist);
        let s = structure(&bin(&pts, &grid, &noise(0.015), |p, _| p.residual));
        assert!(is_significant(&s, 0.015), "{s:?}");
        let micro = |p: &Point3| 0.002 * (p.x - 50.0) / 50.0;
        let pts = top_face(5, 0.015, 1_000_000, micro);
        let s = structure(&bin(&pts, &grid, &noise(0.015), |p, _| p.residual));
        assert!(s.z > Z_THRESHOLD, "10⁶ points see 2 µm: {s:?}");
        assert!(
            !is_significant(&s, 0.015),
            "but it is below the floor: {s:?}"
        );
    }

    /// A bow of 0.02 mm on a narrow side face alone: diluted by the clean top face, the
    /// whole part's structured RMS is under the floor, but that face is flagged; noise alone
    /// on both faces is not (20 seeds).
    #[test]
    fn a_field_on_one_narrow_face_is_flagged_by_its_face() {
        let grid = CellGrid::for_part(&Cuboid::new([0.0; 3], [100.0, 20.0, 8.0]).unwrap());
        let side = |seed: u64, bow: f64| {
            let mut pts = top_face(seed, 0.015, 40_000, |_| 0.0);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 1000);
            let nd = Normal::new(0.0, 0.015).unwrap();
            for i in 0..400 {
                for k in 0..10 {
                    let foot = Point3::new(0.125 + 0.25 * i as f64, 20.0, 0.4 + 0.8 * k as f64);
                    let xi = (foot.x - 50.0) / 50.0;
                    let r = nd.sample(&mut rng) + bow * (1.0 - xi * xi);
                    pts.push(ResidualPoint {
                        view: 0,
                        q: foot,
                        foot,
                        face_normal: Vector3::y(),
                        normal: Vector3::y(),
                        deviation: r,
                        residual: r,
                    });
                }
            }
            bin(&pts, &grid, &noise(0.015), |p, _| p.residual)
        };
        for seed in 0..20 {
            assert!(
                !significant_anywhere(&side(seed, 0.0), &noise(0.015)),
                "seed {seed}"
            );
        }
        let cells = side(7, 0.02);
        let all = structure(&cells);
        assert!(!is_significant(&all, 0.015), "diluted: {all:?}");
        assert!(significant_anywhere(&cells, &noise(0.015)));
    }
}
