//! The closed loop, predicted: a simulated print of the compensated mesh through the fitted
//! forward model `F(q) = q + Σ_e u_e(q)` (factors 1), compared with the nominal part.
//! CAD frame, mm.
//!
//! Both the uncompensated print (`F` applied to the nominal surface) and the compensated one
//! (`F` applied to the flat output triangles) are sampled at the same *material points*: a
//! sample with barycentric weights `w` on a triangle of the refined mesh has the nominal
//! position `X = Σ wᵢ xᵢ` (on the CAD surface) and is printed at
//!
//! - before: `F(X)`;  after: `F(Σ wᵢ yᵢ)` (the point of the output triangle).
//!
//! Two measures are reported:
//! - *surface*: the signed distance of the printed point to the nominal CAD surface
//!   ([`MeshDistance`], positive outside) — what a scan compared with the CAD shows, and
//! - *material*: `|printed − X|`, how far the material point moved, tangential sliding
//!   included (exact at the vertices, where `invert` gives `F(y) = x` to 1e-9 mm).
//!
//! Samples are spread by area (systematic sampling): with `S_t` the cumulative area up to
//! triangle `t` and `a = total area / target samples`, triangle `t` gets
//! `k_t = ⌊S_t/a⌋ − ⌊S_{t−1}/a⌋` samples (none for a triangle far smaller than `a`, so a
//! mesh of millions of triangles costs no more than the target), placed at the centroids of
//! `n² ≈ k_t` equal sub-triangles, together standing for the area `k_t · a`. RMS values are
//! thus area-weighted over the surface. Maxima also include every vertex when there are no
//! more vertices than samples. Work is split into fixed chunks reduced in order, so the
//! figures do not depend on the thread count.

use rayon::prelude::*;

use super::{Compensated, CompensationError};
use crate::geometry::distance::MeshDistance;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;
use crate::model::recipe::Recipe;

/// Sampling of [`predict`].
#[derive(Clone, Copy, Debug)]
pub struct PredictOptions {
    /// About how many area samples over the whole surface (at least one per triangle).
    pub target_samples: usize,
    /// Bins of the profile along X.
    pub bins: usize,
}

impl Default for PredictOptions {
    fn default() -> Self {
        PredictOptions {
            target_samples: 200_000,
            bins: 120,
        }
    }
}

/// Summary of one deviation measure, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct DeviationStats {
    /// Area-weighted RMS.
    pub rms: f64,
    /// Largest absolute value (samples and corners).
    pub max: f64,
}

/// Surface and material-point deviation of one print.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Deviation {
    pub surface: DeviationStats,
    pub material: DeviationStats,
}

/// The surface deviation in one slab `x_min ≤ X < x_max` of the nominal part.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ProfileBin {
    pub x_min: f64,
    pub x_max: f64,
    pub before_max: f64,
    pub after_max: f64,
    pub before_rms: f64,
    pub after_rms: f64,
    pub samples: usize,
}

/// The predicted deviation of the uncompensated and the compensated print.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Prediction {
    pub before: Deviation,
    pub after: Deviation,
    pub samples: usize,
    pub profile: Vec<ProfileBin>,
}

impl Prediction {
    /// `after / before` of the surface RMS and maximum (0 when nothing deviates before).
    pub fn ratios(&self) -> (f64, f64) {
        let r = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        (
            r(self.after.surface.rms, self.before.surface.rms),
            r(self.after.surface.max, self.before.surface.max),
        )
    }
}

/// Largest number of sub-triangles per edge of one triangle's samples.
const MAX_STEPS: usize = 256;

/// Triangles per reduction chunk (fixed, so the sums do not depend on the thread count).
const CHUNK: usize = 2048;

#[derive(Clone, Default)]
struct Acc {
    weight: f64,
    sq: [f64; 4],
    max: [f64; 4],
    samples: usize,
    bin_weight: Vec<f64>,
    bin_sq: Vec<[f64; 2]>,
    bin_max: Vec<[f64; 2]>,
    bin_samples: Vec<usize>,
}

impl Acc {
    fn new(bins: usize) -> Acc {
        Acc {
            bin_weight: vec![0.0; bins],
            bin_sq: vec![[0.0; 2]; bins],
            bin_max: vec![[0.0; 2]; bins],
            bin_samples: vec![0; bins],
            ..Acc::default()
        }
    }
    fn merge(&mut self, o: &Acc) {
        self.weight += o.weight;
        self.samples += o.samples;
        for k in 0..4 {
            self.sq[k] += o.sq[k];
            self.max[k] = self.max[k].max(o.max[k]);
        }
        for b in 0..self.bin_weight.len() {
            self.bin_weight[b] += o.bin_weight[b];
            self.bin_samples[b] += o.bin_samples[b];
            for k in 0..2 {
                self.bin_sq[b][k] += o.bin_sq[b][k];
                self.bin_max[b][k] = self.bin_max[b][k].max(o.bin_max[b][k]);
            }
        }
    }
}

/// Predicts the deviation of the print of `c.mesh` (and of the uncompensated nominal) under
/// the forward recipe `forward`, measured against the nominal `cad` (whose surface `c.nominal`
/// refines).
pub fn predict(
    cad: &TriMesh,
    c: &Compensated,
    forward: &Recipe,
    opts: &PredictOptions,
) -> Result<Prediction, CompensationError> {
    let index = MeshDistance::new(cad)?;
    let nominal = &c.nominal;
    let bins = opts.bins.max(1);
    let bbox = nominal.bounding_box();
    let (x0, x1) = (bbox.min[0], bbox.max[0]);
    let bin_of = |x: f64| -> usize {
        let f = (x - x0) / (x1 - x0);
        ((f * bins as f64).floor().max(0.0) as usize).min(bins - 1)
    };
    let target = opts.target_samples.max(1);
    let (sample_area, per_triangle) = samples_per_triangle(nominal, target);
    let with_vertices = nominal.vertices().len() <= target;
    // the four measures of one material point x printed at `before` and `after`
    let measure = |x: &Point3, before: &Point3, after: &Point3| -> [f64; 4] {
        [
            index.closest(before).signed_distance,
            (before - x).norm(),
            index.closest(after).signed_distance,
            (after - x).norm(),
        ]
    };
    let x_v = nominal.vertices();
    let y_v = c.mesh.vertices();
    let vertex_dev: Vec<[f64; 4]> = if with_vertices {
        x_v.par_iter()
            .zip(y_v.par_iter())
            .map(|(x, y)| measure(x, &forward.map(x), &forward.map(y)))
            .collect()
    } else {
        Vec::new()
    };
    let tris = nominal.triangles();
    let partial: Vec<Acc> = tris
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(ci, chunk)| {
            let mut acc = Acc::new(bins);
            for (k, tri) in chunk.iter().enumerate() {
                let t = ci * CHUNK + k;
                let x: [Point3; 3] = nominal.triangle(t);
                let y: [Point3; 3] = c.mesh.triangle(t);
                for &v in tri.iter().filter(|_| with_vertices) {
                    for (m, val) in acc.max.iter_mut().zip(vertex_dev[v as usize]) {
                        *m = m.max(val.abs());
                    }
                }
                let k_t = per_triangle[t];
                if k_t == 0 {
                    continue;
                }
                let steps = ((k_t as f64).sqrt().round() as usize).clamp(1, MAX_STEPS);
                let w_sample = k_t as f64 * sample_area / (steps * steps) as f64;
                for w in sub_centroids(steps) {
                    let xp =
                        Point3::from(x[0].coords * w[0] + x[1].coords * w[1] + x[2].coords * w[2]);
                    let yp =
                        Point3::from(y[0].coords * w[0] + y[1].coords * w[1] + y[2].coords * w[2]);
                    let vals = measure(&xp, &forward.map(&xp), &forward.map(&yp));
                    acc.add(w_sample, bin_of(xp.x), &vals);
                }
            }
            acc
        })
        .collect();
    let mut total = Acc::new(bins);
    for p in &partial {
        total.merge(p);
    }
    Ok(total.prediction(x0, x1))
}

/// Systematic area sampling of `mesh` with about `target` samples: the area per sample, and
/// the samples of each triangle (from the cumulative area, so they add up to the target).
pub fn samples_per_triangle(mesh: &TriMesh, target: usize) -> (f64, Vec<usize>) {
    let sample_area = mesh.total_area() / target.max(1) as f64;
    let mut per_triangle = Vec::with_capacity(mesh.triangles().len());
    let (mut cumulative, mut before_count) = (0.0f64, 0u64);
    for t in 0..mesh.triangles().len() {
        cumulative += mesh.area(t);
        let count = (cumulative / sample_area).floor() as u64;
        per_triangle.push((count - before_count.min(count)) as usize);
        before_count = count;
    }
    (sample_area, per_triangle)
}

impl Acc {
    /// One sample of weight `w` in profile bin `b` with the four measures of [`predict`].
    fn add(&mut self, w: f64, b: usize, vals: &[f64; 4]) {
        self.weight += w;
        self.samples += 1;
        for (k, val) in vals.iter().enumerate() {
            self.sq[k] += w * val * val;
            self.max[k] = self.max[k].max(val.abs());
        }
        self.bin_weight[b] += w;
        self.bin_samples[b] += 1;
        for (j, val) in [vals[0], vals[2]].iter().enumerate() {
            self.bin_sq[b][j] += w * val * val;
            self.bin_max[b][j] = self.bin_max[b][j].max(val.abs());
        }
    }

    /// The prediction from the summed samples, the profile over `[x0, x1]` in X.
    fn prediction(&self, x0: f64, x1: f64) -> Prediction {
        let total = self;
        let bins = total.bin_weight.len();
        let rms = |sq: f64, w: f64| if w > 0.0 { (sq / w).sqrt() } else { 0.0 };
        let stats = |k: usize| DeviationStats {
            rms: rms(total.sq[k], total.weight),
            max: total.max[k],
        };
        let width = (x1 - x0) / bins as f64;
        let profile = (0..bins)
            .map(|b| ProfileBin {
                x_min: x0 + b as f64 * width,
                x_max: x0 + (b + 1) as f64 * width,
                before_max: total.bin_max[b][0],
                after_max: total.bin_max[b][1],
                before_rms: rms(total.bin_sq[b][0], total.bin_weight[b]),
                after_rms: rms(total.bin_sq[b][1], total.bin_weight[b]),
                samples: total.bin_samples[b],
            })
            .collect();
        Prediction {
            before: Deviation {
                surface: stats(0),
                material: stats(1),
            },
            after: Deviation {
                surface: stats(2),
                material: stats(3),
            },
            samples: total.samples,
            profile,
        }
    }
}

/// Barycentric weights of the centroids of the `n²` equal sub-triangles of a triangle.
pub fn sub_centroids(n: usize) -> impl Iterator<Item = [f64; 3]> {
    let inv = 1.0 / n as f64;
    (0..n).flat_map(move |i| {
        let up = (0..n - i).map(move |j| {
            let (w1, w2) = ((j as f64 + 1.0 / 3.0) * inv, (i as f64 + 1.0 / 3.0) * inv);
            [1.0 - w1 - w2, w1, w2]
        });
        let down = (0..(n - i).saturating_sub(1)).map(move |j| {
            let (w1, w2) = ((j as f64 + 2.0 / 3.0) * inv, (i as f64 + 2.0 / 3.0) * inv);
            [1.0 - w1 - w2, w1, w2]
        });
        up.chain(down)
    })
}
