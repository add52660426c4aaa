//! The data reduction behind the fit plots: the samples that can be drawn, the faces of the
//! part's bounding box they lie on, the map grid of a view (cells nearest the viewer), the
//! colour scale's clip, the binned profiles along X with the model curve, and the residual
//! histogram. No drawing here (see [`super::draw`]). CAD frame, mm.

use crate::fit::fitting::{Fit, ResidualSample};
use crate::geometry::ffd::DisplacementField;
use crate::geometry::{axis_name, Cuboid, Point3, Vector3};

/// A face counts as seen with at least this many samples.
pub(super) const MIN_FACE_SAMPLES: usize = 30;
/// `n·face_normal` above which a sample lies on that face.
pub(super) const NORMAL_COS: f64 = 0.9;
/// Samples within this depth (mm) of the one nearest the viewer make a map cell.
pub(super) const DEPTH_TOL: f64 = 0.25;
/// Profile samples lie within this distance (mm) of the face's outer plane.
pub(super) const PLANE_TOL: f64 = 0.25;
pub(super) const CELL_PX: f64 = 3.0;
pub(super) const PROFILE_BINS: usize = 60;
pub(super) const HIST_BINS: usize = 81;

pub(super) fn finite_samples(fit: &Fit) -> Vec<&ResidualSample> {
    fit.samples
        .iter()
        .filter(|s| {
            s.foot.coords.iter().all(|c| c.is_finite())
                && s.face_normal.iter().all(|c| c.is_finite())
                && s.deviation.is_finite()
                && s.residual.is_finite()
        })
        .collect()
}

/// A face of the part's bounding box: the axis of its normal and the normal's sign.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Face {
    pub(super) axis: usize,
    pub(super) positive: bool,
}

impl Face {
    pub(super) const fn new(axis: usize, positive: bool) -> Face {
        Face { axis, positive }
    }
    pub(super) fn normal(self) -> Vector3 {
        let mut n = Vector3::zeros();
        n[self.axis] = if self.positive { 1.0 } else { -1.0 };
        n
    }
    pub(super) fn label(self) -> String {
        format!(
            "{}{}",
            if self.positive { "+" } else { "−" },
            axis_name(self.axis)
        )
    }
    pub(super) fn holds(self, s: &ResidualSample) -> bool {
        s.face_normal.dot(&self.normal()) > NORMAL_COS
    }
    /// The coordinate of the face's outer plane.
    pub(super) fn plane(self, bbox: &Cuboid) -> f64 {
        if self.positive {
            bbox.max[self.axis]
        } else {
            bbox.min[self.axis]
        }
    }
    /// Depth towards a viewer outside this face: larger is nearer.
    pub(super) fn nearness(self, p: &Point3) -> f64 {
        if self.positive {
            p[self.axis]
        } else {
            -p[self.axis]
        }
    }
}

pub(super) fn count_on(samples: &[&ResidualSample], face: Face) -> usize {
    samples.iter().filter(|s| face.holds(s)).count()
}

/// The type-7 quantile of sorted values ([`crate::stats`]), NaN when there are none.
pub(super) fn quantile(sorted: &[f64], q: f64) -> f64 {
    crate::stats::quantile_sorted(sorted, q).unwrap_or(f64::NAN)
}

/// The values without NaN, sorted ascending.
pub(super) fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.retain(|x| !x.is_nan());
    v.sort_by(f64::total_cmp);
    v
}

/// A view of the part: its face, and the vertical axis of the picture (X is across).
#[derive(Clone, Copy, Debug)]
pub(super) struct View {
    pub(super) face: Face,
    pub(super) v_axis: usize,
}

/// Mean before/after values per cell of a view, over the bounding box's extent.
#[derive(Clone, Debug)]
pub(super) struct Grid {
    pub(super) nh: usize,
    pub(super) nv: usize,
    /// `(mean deviation, mean residual)` per cell, `ih + nh·iv`.
    pub(super) cells: Vec<Option<(f64, f64)>>,
}

/// Cells (of at least [`CELL_PX`] px) hold about this many samples on average.
pub(super) const SAMPLES_PER_CELL: f64 = 8.0;

impl Grid {
    /// The grid of `view` over the part's extent, `px` = that extent in pixels (across,
    /// down). A cell takes the samples within [`DEPTH_TOL`] of the nearest one to the
    /// viewer in its 5×5 neighbourhood (so a far wall does not show through gaps of the
    /// near one); an empty cell with at least 5 of its 8 neighbours filled takes their
    /// mean (sampling gaps, not the part's holes).
    pub(super) fn new(
        samples: &[&ResidualSample],
        view: View,
        bbox: &Cuboid,
        px: (f64, f64),
    ) -> Grid {
        let on: Vec<&&ResidualSample> = samples.iter().filter(|s| view.face.holds(s)).collect();
        let cell_px = (SAMPLES_PER_CELL * px.0 * px.1 / on.len().max(1) as f64)
            .sqrt()
            .clamp(CELL_PX, 4.0 * CELL_PX);
        let nh = ((px.0 / cell_px).round() as usize).max(1);
        let nv = ((px.1 / cell_px).round() as usize).max(1);
        let va = view.v_axis;
        let index = |x: f64, lo: f64, hi: f64, n: usize| -> usize {
            let t = if hi > lo { (x - lo) / (hi - lo) } else { 0.5 };
            ((t * n as f64).floor().max(0.0) as usize).min(n - 1)
        };
        let cell = |p: &Point3| -> (usize, usize) {
            (
                index(p[0], bbox.min[0], bbox.max[0], nh),
                index(p[va], bbox.min[va], bbox.max[va], nv),
            )
        };
        let mut nearest = vec![f64::NEG_INFINITY; nh * nv];
        for s in &on {
            let (i, j) = cell(&s.foot);
            let k = i + nh * j;
            nearest[k] = nearest[k].max(view.face.nearness(&s.foot));
        }
        let mut reference = nearest.clone();
        for j in 0..nv {
            for i in 0..nh {
                let mut m = f64::NEG_INFINITY;
                for jj in j.saturating_sub(2)..(j + 3).min(nv) {
                    for ii in i.saturating_sub(2)..(i + 3).min(nh) {
                        m = m.max(nearest[ii + nh * jj]);
                    }
                }
                reference[i + nh * j] = m;
            }
        }
        let mut acc = vec![(0.0, 0.0, 0usize); nh * nv];
        for s in &on {
            let (i, j) = cell(&s.foot);
            let k = i + nh * j;
            if view.face.nearness(&s.foot) >= reference[k] - DEPTH_TOL {
                acc[k].0 += s.deviation;
                acc[k].1 += s.residual;
                acc[k].2 += 1;
            }
        }
        let mean: Vec<Option<(f64, f64)>> = acc
            .into_iter()
            .map(|(d, r, n)| (n > 0).then(|| (d / n as f64, r / n as f64)))
            .collect();
        let mut cells = mean.clone();
        for j in 0..nv {
            for i in 0..nh {
                if mean[i + nh * j].is_some() {
                    continue;
                }
                let mut sum = (0.0, 0.0, 0usize);
                for jj in j.saturating_sub(1)..(j + 2).min(nv) {
                    for ii in i.saturating_sub(1)..(i + 2).min(nh) {
                        if let Some((d, r)) = mean[ii + nh * jj] {
                            sum = (sum.0 + d, sum.1 + r, sum.2 + 1);
                        }
                    }
                }
                if sum.2 >= 5 {
                    cells[i + nh * j] = Some((sum.0 / sum.2 as f64, sum.1 / sum.2 as f64));
                }
            }
        }
        Grid { nh, nv, cells }
    }
}

/// What the deviation map shows: the two views and the colour scale's clip.
#[derive(Clone, Debug)]
pub(super) struct DeviationMap<'a> {
    pub(super) samples: Vec<&'a ResidualSample>,
    /// The nominal part's bounding box (CAD frame).
    pub(super) bbox: Cuboid,
    pub(super) top: View,
    pub(super) side: View,
    /// The colour scale spans ±`clip` (mm).
    pub(super) clip: f64,
}

impl<'a> DeviationMap<'a> {
    pub(super) fn new(samples: &[&'a ResidualSample], bbox: &Cuboid) -> Self {
        let top_face = if count_on(samples, Face::new(2, true)) >= MIN_FACE_SAMPLES {
            Face::new(2, true)
        } else {
            Face::new(2, false)
        };
        let side_face =
            if count_on(samples, Face::new(1, false)) >= count_on(samples, Face::new(1, true)) {
                Face::new(1, false)
            } else {
                Face::new(1, true)
            };
        let top = View {
            face: top_face,
            v_axis: 1,
        };
        let side = View {
            face: side_face,
            v_axis: 2,
        };
        let mut before: Vec<f64> = samples
            .iter()
            .filter(|s| top.face.holds(s) || side.face.holds(s))
            .map(|s| s.deviation.abs())
            .collect();
        if before.is_empty() {
            before = samples.iter().map(|s| s.deviation.abs()).collect();
        }
        let clip = crate::plot::colour::clip(before);
        DeviationMap {
            samples: samples.to_vec(),
            bbox: *bbox,
            top,
            side,
            clip,
        }
    }
}

/// The fitted model's displacement along `n` at `p`: `Σ_e u_e(p)·n` (mm).
pub(super) fn model_along(fit: &Fit, p: &Point3, n: &Vector3) -> f64 {
    fit.effects
        .iter()
        .map(|fe| fe.instance.displacement(p).dot(n))
        .sum()
}

/// Deviations of one bin along X (mm).
#[derive(Clone, Debug)]
pub(super) struct Bin {
    pub(super) x: f64,
    pub(super) q25: f64,
    pub(super) median: f64,
    pub(super) q75: f64,
}

/// The binned deviation of one face along X and the fitted model on its middle line.
#[derive(Clone, Debug)]
pub(super) struct FaceProfile {
    pub(super) face: Face,
    /// The axis across the face (Y for ±Z faces, Z for ±Y faces), the line of the model
    /// curve on it (the middle, or the points' median where the middle is empty) and the
    /// half-width of the band about the middle the samples come from (`None`: the whole
    /// face).
    pub(super) across: usize,
    pub(super) mid: f64,
    pub(super) half_band: Option<f64>,
    pub(super) n: usize,
    pub(super) bins: Vec<Bin>,
    /// `(x, Σ u·n)` along the middle line (mm).
    pub(super) curve: Vec<(f64, f64)>,
}

impl FaceProfile {
    /// `None` where fewer than [`MIN_FACE_SAMPLES`] samples lie on the face's outer plane.
    pub(super) fn new(
        fit: &Fit,
        samples: &[&ResidualSample],
        bbox: &Cuboid,
        face: Face,
    ) -> Option<FaceProfile> {
        let across = if face.axis == 2 { 1 } else { 2 };
        let plane = face.plane(bbox);
        let on: Vec<&&ResidualSample> = samples
            .iter()
            .filter(|s| face.holds(s) && (s.foot[face.axis] - plane).abs() < PLANE_TOL)
            .collect();
        if on.len() < MIN_FACE_SAMPLES {
            return None;
        }
        let mid = 0.5 * (bbox.min[across] + bbox.max[across]);
        let half = 0.25 * (bbox.max[across] - bbox.min[across]);
        let band: Vec<&&ResidualSample> = on
            .iter()
            .copied()
            .filter(|s| (s.foot[across] - mid).abs() <= half)
            .collect();
        // a face with nothing in its middle (the frame's ring) is profiled whole, and its
        // model curve runs along the median of its points across
        let (used, half_band, mid) = if band.len() >= MIN_FACE_SAMPLES.max(on.len() / 5) {
            (band, Some(half), mid)
        } else {
            let across_sorted = sorted(on.iter().map(|s| s.foot[across]).collect());
            // an element, not an interpolation: it lies on the material
            let m = across_sorted
                .get(across_sorted.len() / 2)
                .copied()
                .unwrap_or(mid);
            (on, None, m)
        };
        let (x0, x1) = (bbox.min[0], bbox.max[0]);
        let width = (x1 - x0).max(1e-9) / PROFILE_BINS as f64;
        let mut per_bin: Vec<Vec<f64>> = vec![Vec::new(); PROFILE_BINS];
        for s in &used {
            let i = (((s.foot[0] - x0) / width).floor().max(0.0) as usize).min(PROFILE_BINS - 1);
            per_bin[i].push(s.deviation);
        }
        let bins = per_bin
            .into_iter()
            .enumerate()
            .filter(|(_, v)| v.len() >= 3)
            .map(|(i, v)| {
                let v = sorted(v);
                Bin {
                    x: x0 + (i as f64 + 0.5) * width,
                    q25: quantile(&v, 0.25),
                    median: quantile(&v, 0.5),
                    q75: quantile(&v, 0.75),
                }
            })
            .collect();
        let n = face.normal();
        let curve = (0..=400)
            .map(|k| {
                let x = x0 + (x1 - x0) * k as f64 / 400.0;
                let mut p = Point3::origin();
                p[0] = x;
                p[across] = mid;
                p[face.axis] = plane;
                (x, model_along(fit, &p, &n))
            })
            .collect();
        Some(FaceProfile {
            face,
            across,
            mid,
            half_band,
            n: used.len(),
            bins,
            curve,
        })
    }

    /// The largest |value| of the model curve or of a bin's median (mm).
    pub(super) fn amplitude(&self) -> f64 {
        let c = self.curve.iter().map(|(_, v)| v.abs()).fold(0.0, f64::max);
        let b = self.bins.iter().map(|b| b.median.abs()).fold(0.0, f64::max);
        c.max(b)
    }

    pub(super) fn value_range(&self) -> (f64, f64) {
        let lo = self
            .bins
            .iter()
            .map(|b| b.q25)
            .chain(self.curve.iter().map(|c| c.1))
            .fold(f64::INFINITY, f64::min);
        let hi = self
            .bins
            .iter()
            .map(|b| b.q75)
            .chain(self.curve.iter().map(|c| c.1))
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }
}

/// The profiles to draw: the main face (with the −Z face beside +Z where both were seen),
/// and the ±Y side faces where they matter.
#[derive(Clone, Debug)]
pub(super) struct Profiles {
    pub(super) x: (f64, f64),
    pub(super) main: Vec<FaceProfile>,
    pub(super) sides: Vec<FaceProfile>,
}

impl Profiles {
    pub(super) fn new(fit: &Fit, samples: &[&ResidualSample], bbox: &Cuboid) -> Profiles {
        let main = FaceProfile::new(fit, samples, bbox, Face::new(2, true)).or_else(|| {
            [Face::new(2, false), Face::new(1, false), Face::new(1, true)]
                .into_iter()
                .filter_map(|f| FaceProfile::new(fit, samples, bbox, f))
                .max_by_key(|p| p.n)
        });
        let mut main: Vec<FaceProfile> = main.into_iter().collect();
        if main.first().map(|m| m.face) == Some(Face::new(2, true)) {
            main.extend(FaceProfile::new(fit, samples, bbox, Face::new(2, false)));
        }
        let main_amp = main.iter().map(|m| m.amplitude()).fold(0.0, f64::max);
        let sides = match main.first() {
            Some(m) if m.face.axis == 2 => {
                let sides: Vec<FaceProfile> = [Face::new(1, false), Face::new(1, true)]
                    .into_iter()
                    .filter_map(|f| FaceProfile::new(fit, samples, bbox, f))
                    .collect();
                let side_amp = sides.iter().map(|s| s.amplitude()).fold(0.0, f64::max);
                if side_amp >= 0.5 * main_amp && side_amp > 0.0 {
                    sides
                } else {
                    Vec::new()
                }
            }
            _ => Vec::new(),
        };
        Profiles {
            x: (bbox.min[0], bbox.max[0]),
            main,
            sides,
        }
    }

    pub(super) fn panels(&self) -> usize {
        if self.sides.is_empty() {
            1
        } else {
            2
        }
    }
}

/// Counts of the residuals in equal bins over a range symmetric about 0 (mm).
#[derive(Clone, Debug)]
pub(super) struct Histogram {
    pub(super) lo: f64,
    pub(super) width: f64,
    pub(super) counts: Vec<usize>,
    pub(super) n: usize,
    pub(super) outside: usize,
    pub(super) rms: f64,
    pub(super) sigma: f64,
}

impl Histogram {
    pub(super) fn new(fit: &Fit, samples: &[&ResidualSample]) -> Histogram {
        let r: Vec<f64> = samples.iter().map(|s| s.residual).collect();
        let n = r.len();
        let rms = if n > 0 {
            (r.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt()
        } else {
            f64::NAN
        };
        let q = quantile(&sorted(r.iter().map(|x| x.abs()).collect()), 0.995);
        let sigma = fit.sigma;
        let half = if sigma.is_finite() && sigma > 0.0 {
            let q = if q.is_finite() { q } else { 0.0 };
            (4.5 * sigma).max(q.min(10.0 * sigma))
        } else if q.is_finite() && q > 0.0 {
            q
        } else {
            1e-2
        };
        let width = 2.0 * half / HIST_BINS as f64;
        let lo = -half;
        let mut counts = vec![0usize; HIST_BINS];
        let mut outside = 0;
        for x in &r {
            let i = ((x - lo) / width).floor();
            if i >= 0.0 && (i as usize) < HIST_BINS {
                counts[i as usize] += 1;
            } else {
                outside += 1;
            }
        }
        Histogram {
            lo,
            width,
            counts,
            n,
            outside,
            rms,
            sigma,
        }
    }

    pub(super) fn hi(&self) -> f64 {
        self.lo + self.width * self.counts.len() as f64
    }

    /// The expected count per bin at `r` of `N` samples from `N(0, σ̂²)`.
    pub(super) fn gaussian(&self, r: f64) -> f64 {
        if self.sigma <= 0.0 || self.sigma.is_nan() {
            return 0.0;
        }
        let z = r / self.sigma;
        self.n as f64 * self.width * (-0.5 * z * z).exp()
            / (self.sigma * (2.0 * std::f64::consts::PI).sqrt())
    }
}
