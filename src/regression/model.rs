//! The model of one effect parameter against the process factors, its weighted fit, the
//! choice of its complexity by cross-validation, and predictions with intervals. The
//! formulas are in the module doc of [`super`].

use indexmap::IndexMap;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::curve::{choose_knots, KnotCurve};
use super::stats::student_t_quantile;
use super::study::{Setting, FACTOR_NAMES};

/// Prior standard deviation of a curve's curvature `D_j` (change of slope per range; see
/// [`super::curve`]). Weak: a kink of 5 costs 0.03 in χ², but a knot without data is
/// interpolated linearly from its neighbours instead of being undetermined.
pub const CURVATURE_PRIOR_SD: f64 = 30.0;
/// Prior standard deviation of shape parameters (knot values about 1, size exponents about
/// 0): only a numerical safeguard.
pub const SHAPE_PRIOR_SD: f64 = 1000.0;
/// Largest number of knots tried per factor curve.
pub const MAX_KNOTS: usize = 12;
/// Largest degree in `ln(s/s₀)` of the size law.
pub const MAX_SIZE_DEGREE: usize = 2;
/// Relative error floor: errors are relative to `max(|value|, FLOOR · |A_m|)`, `A_m` the
/// material's value at the base setting, so that values near zero do not blow up.
pub const RELATIVE_FLOOR: f64 = 0.1;

/// The complexity of a model: what cross-validation chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Complexity {
    /// Knots of the binder-entry curve (0: the study did not vary binder entry).
    pub binder_knots: usize,
    /// Knots of the orientation curve (0: not varied).
    pub orientation_knots: usize,
    /// Degree of the size law in `ln(s/s₀)` (0: no size dependence; 1: power law).
    pub size_degree: usize,
    /// Whether each material has its own binder curve (material × binder interaction).
    pub per_material_binder: bool,
    pub per_material_orientation: bool,
    pub per_material_size: bool,
}

impl Complexity {
    fn cost(&self) -> usize {
        self.binder_knots
            + self.orientation_knots
            + self.size_degree
            + usize::from(self.per_material_binder)
            + usize::from(self.per_material_orientation)
            + usize::from(self.per_material_size)
    }
}

/// The model structure: curves, size law and the layout of the coefficient vector `θ`:
/// `[A_m for each material] [binder knot values per group] [orientation knot values per
/// group] [size coefficients α_1…α_D per group]`, a group being one material when that
/// factor's shape is per material, else all materials together.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Structure {
    pub materials: Vec<String>,
    pub binder: Option<KnotCurve>,
    pub orientation: Option<KnotCurve>,
    /// The base scale `s₀` of the size law.
    pub size_base: f64,
    pub size_degree: usize,
    pub per_material_binder: bool,
    pub per_material_orientation: bool,
    pub per_material_size: bool,
}

/// Precomputed basis values of one setting.
#[derive(Clone, Debug)]
pub(crate) struct PointBasis {
    material: usize,
    b0: f64,
    b: Vec<f64>,
    o0: f64,
    o: Vec<f64>,
    /// `ln(s/s₀)`.
    ell: f64,
}

#[derive(Clone, Copy, Debug)]
struct Offsets {
    binder: usize,
    n_binder: usize,
    orientation: usize,
    n_orientation: usize,
    size: usize,
    total: usize,
}

impl Structure {
    fn groups(&self, per_material: bool) -> usize {
        if per_material {
            self.materials.len()
        } else {
            1
        }
    }

    fn offsets(&self) -> Offsets {
        let m = self.materials.len();
        let nb = self.binder.as_ref().map_or(0, KnotCurve::n_free);
        let no = self.orientation.as_ref().map_or(0, KnotCurve::n_free);
        let binder = m;
        let orientation = binder + nb * self.groups(self.per_material_binder);
        let size = orientation + no * self.groups(self.per_material_orientation);
        let total = size + self.size_degree * self.groups(self.per_material_size);
        Offsets {
            binder,
            n_binder: nb,
            orientation,
            n_orientation: no,
            size,
            total,
        }
    }

    /// Length of `θ`.
    pub fn n_params(&self) -> usize {
        self.offsets().total
    }

    pub(crate) fn basis(&self, material: usize, x: [f64; 3]) -> PointBasis {
        let (b0, b) = match &self.binder {
            Some(c) => {
                let mut phi = vec![0.0; c.n_free()];
                (c.basis(x[0], &mut phi), phi)
            }
            None => (1.0, vec![]),
        };
        let (o0, o) = match &self.orientation {
            Some(c) => {
                let mut phi = vec![0.0; c.n_free()];
                (c.basis(x[1], &mut phi), phi)
            }
            None => (1.0, vec![]),
        };
        PointBasis {
            material,
            b0,
            b,
            o0,
            o,
            ell: (x[2] / self.size_base).ln(),
        }
    }

    /// `μ(θ)` at a point; with `grad`, also `∂μ/∂θ` (zeroed first).
    pub(crate) fn eval(&self, theta: &[f64], pb: &PointBasis, grad: Option<&mut [f64]>) -> f64 {
        let off = self.offsets();
        let m = pb.material;
        let gb = if self.per_material_binder { m } else { 0 };
        let go = if self.per_material_orientation { m } else { 0 };
        let gs = if self.per_material_size { m } else { 0 };
        let ob = off.binder + gb * off.n_binder;
        let oo = off.orientation + go * off.n_orientation;
        let os = off.size + gs * self.size_degree;
        let a = theta[m];
        let fb = pb.b0
            + pb.b
                .iter()
                .zip(&theta[ob..ob + off.n_binder])
                .map(|(p, v)| p * v)
                .sum::<f64>();
        let fo = pb.o0
            + pb.o
                .iter()
                .zip(&theta[oo..oo + off.n_orientation])
                .map(|(p, v)| p * v)
                .sum::<f64>();
        let mut log_fs = 0.0;
        let mut pow = 1.0;
        for d in 0..self.size_degree {
            pow *= pb.ell;
            log_fs += theta[os + d] * pow;
        }
        let fs = log_fs.exp();
        let mu = a * fb * fo * fs;
        if let Some(g) = grad {
            g.iter_mut().for_each(|x| *x = 0.0);
            g[m] = fb * fo * fs;
            for (k, p) in pb.b.iter().enumerate() {
                g[ob + k] = a * fo * fs * p;
            }
            for (k, p) in pb.o.iter().enumerate() {
                g[oo + k] = a * fb * fs * p;
            }
            let mut pow = 1.0;
            for d in 0..self.size_degree {
                pow *= pb.ell;
                g[os + d] = mu * pow;
            }
        }
        mu
    }

    /// The prior as affine residual rows `c + P θ` (dense `P`).
    fn prior(&self) -> (DVector<f64>, DMatrix<f64>) {
        let off = self.offsets();
        let p = off.total;
        let mut rows: Vec<(f64, Vec<(usize, f64)>)> = Vec::new();
        let mut curve_rows = |curve: &Option<KnotCurve>, start: usize, n: usize, groups: usize| {
            if let Some(c) = curve {
                let curv = c.curvature_rows();
                for g in 0..groups {
                    let o = start + g * n;
                    for (c0, a) in &curv {
                        rows.push((
                            c0 / CURVATURE_PRIOR_SD,
                            a.iter()
                                .enumerate()
                                .map(|(i, v)| (o + i, v / CURVATURE_PRIOR_SD))
                                .collect(),
                        ));
                    }
                    for i in 0..n {
                        rows.push((-1.0 / SHAPE_PRIOR_SD, vec![(o + i, 1.0 / SHAPE_PRIOR_SD)]));
                    }
                }
            }
        };
        curve_rows(
            &self.binder,
            off.binder,
            off.n_binder,
            self.groups(self.per_material_binder),
        );
        curve_rows(
            &self.orientation,
            off.orientation,
            off.n_orientation,
            self.groups(self.per_material_orientation),
        );
        for i in off.size..off.total {
            rows.push((0.0, vec![(i, 1.0 / SHAPE_PRIOR_SD)]));
        }
        let mut c = DVector::zeros(rows.len());
        let mut pm = DMatrix::zeros(rows.len(), p);
        for (r, (c0, entries)) in rows.iter().enumerate() {
            c[r] = *c0;
            for (i, v) in entries {
                pm[(r, *i)] += v;
            }
        }
        (c, pm)
    }

    /// A starting point: amplitudes from the data, flat curves, no size dependence.
    fn initial_theta(&self, data: &ParamData) -> Vec<f64> {
        let off = self.offsets();
        let mut theta = vec![0.0; off.total];
        for (m, t) in theta.iter_mut().enumerate().take(self.materials.len()) {
            let vals: Vec<f64> = data
                .settings
                .iter()
                .filter(|s| s.material == m)
                .map(|s| s.mean())
                .collect();
            // the median of the material's settings is robust to the odd extreme level
            *t = median(&vals).unwrap_or(1.0);
            if *t == 0.0 {
                *t = 1e-9;
            }
        }
        for (i, t) in theta.iter_mut().enumerate() {
            if i >= off.binder && i < off.size {
                *t = 1.0;
            }
        }
        theta
    }
}

/// The replicates of one setting of one parameter.
#[derive(Clone, Debug)]
pub(crate) struct SettingData {
    pub material: usize,
    pub x: [f64; 3],
    pub values: Vec<f64>,
    pub std_errors: Vec<f64>,
}

impl SettingData {
    fn mean(&self) -> f64 {
        self.values.iter().sum::<f64>() / self.values.len() as f64
    }
}

/// The study rows of one (effect, parameter), grouped by setting.
#[derive(Clone, Debug)]
pub(crate) struct ParamData {
    pub effect: String,
    pub param: String,
    pub materials: Vec<String>,
    pub settings: Vec<SettingData>,
}

impl ParamData {
    pub fn n_rows(&self) -> usize {
        self.settings.iter().map(|s| s.values.len()).sum()
    }

    fn levels(&self, f: usize) -> Vec<f64> {
        let mut v: Vec<f64> = self.settings.iter().map(|s| s.x[f]).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    }

    /// Settings per material.
    fn material_counts(&self) -> Vec<usize> {
        let mut c = vec![0; self.materials.len()];
        for s in &self.settings {
            c[s.material] += 1;
        }
        c
    }
}

/// Setting means and weights `W_s = Σ 1/v_i`, `v_i = se_i² + κ² q_s²` (module doc of
/// [`super`]); `ȳ_s` is the weighted mean of the replicates.
#[derive(Clone, Debug)]
struct Weighted {
    ybar: Vec<f64>,
    w: Vec<f64>,
}

fn weighted(data: &ParamData, kappa: f64, scale2: &[f64]) -> Weighted {
    let mut ybar = Vec::with_capacity(data.settings.len());
    let mut w = Vec::with_capacity(data.settings.len());
    for (s, q2) in data.settings.iter().zip(scale2) {
        let mut sw = 0.0;
        let mut swy = 0.0;
        for (y, se) in s.values.iter().zip(&s.std_errors) {
            let wi = 1.0 / (se * se + kappa * kappa * q2);
            sw += wi;
            swy += wi * y;
        }
        ybar.push(swy / sw);
        w.push(sw);
    }
    Weighted { ybar, w }
}

/// Why the Levenberg–Marquardt loop stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// The relative decrease of the cost fell below 1e-12.
    Converged,
    /// No step decreased the cost even with strong damping (a minimum to machine precision).
    NoFurtherDecrease,
    MaxIterations,
}

struct LmOutcome {
    theta: Vec<f64>,
    iterations: usize,
    stop: Stop,
    /// `JᵀJ` of data and prior at the solution.
    normal: DMatrix<f64>,
    /// `JᵀJ` of the data alone.
    normal_data: DMatrix<f64>,
}

/// Minimises `Σ_s W_s (ȳ_s − μ_s(θ))² + |c + Pθ|²` over the settings not skipped.
#[allow(clippy::too_many_arguments)]
fn levenberg_marquardt(
    st: &Structure,
    prior: &(DVector<f64>, DMatrix<f64>),
    points: &[PointBasis],
    wd: &Weighted,
    skip: Option<usize>,
    theta0: &[f64],
    max_iter: usize,
) -> LmOutcome {
    let p = theta0.len();
    let (pc, pm) = prior;
    let ptp = pm.transpose() * pm;
    let mut g = vec![0.0; p];
    let assemble = |theta: &[f64], g: &mut [f64], with_normal: bool| {
        let mut cost = 0.0;
        let mut hd = DMatrix::<f64>::zeros(
            if with_normal { p } else { 0 },
            if with_normal { p } else { 0 },
        );
        let mut grad = DVector::<f64>::zeros(p);
        for (i, pb) in points.iter().enumerate() {
            if Some(i) == skip {
                continue;
            }
            let mu = st.eval(theta, pb, Some(g));
            let r = mu - wd.ybar[i];
            let w = wd.w[i];
            cost += w * r * r;
            for a in 0..p {
                if g[a] == 0.0 {
                    continue;
                }
                grad[a] += w * g[a] * r;
                if with_normal {
                    for b in a..p {
                        hd[(a, b)] += w * g[a] * g[b];
                    }
                }
            }
        }
        if with_normal {
            for a in 0..p {
                for b in 0..a {
                    hd[(a, b)] = hd[(b, a)];
                }
            }
        }
        let th = DVector::from_column_slice(theta);
        let rp = pc + pm * &th;
        cost += rp.norm_squared();
        grad += pm.transpose() * rp;
        (cost, grad, hd)
    };
    let mut theta = theta0.to_vec();
    let (mut cost, mut grad, mut hd) = assemble(&theta, &mut g, true);
    let mut lambda = 1e-3;
    let mut stop = Stop::MaxIterations;
    let mut iterations = 0;
    for it in 0..max_iter {
        iterations = it + 1;
        let h = &hd + &ptp;
        let dmax = h.diagonal().max().max(1e-300);
        let mut accepted = false;
        while lambda < 1e16 {
            let mut a = h.clone();
            for k in 0..p {
                a[(k, k)] += lambda * h[(k, k)].max(1e-12 * dmax);
            }
            let Some(ch) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = ch.solve(&(-&grad));
            let trial: Vec<f64> = theta.iter().zip(delta.iter()).map(|(t, d)| t + d).collect();
            let (c_new, _, _) = assemble(&trial, &mut g, false);
            if c_new.is_finite() && c_new <= cost {
                let rel = (cost - c_new) / cost.max(1e-300);
                theta = trial;
                let (c2, g2, h2) = assemble(&theta, &mut g, true);
                cost = c2;
                grad = g2;
                hd = h2;
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                if rel < 1e-12 {
                    stop = Stop::Converged;
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            stop = Stop::NoFurtherDecrease;
            break;
        }
        if stop == Stop::Converged {
            break;
        }
    }
    LmOutcome {
        theta,
        iterations,
        stop,
        normal: &hd + &ptp,
        normal_data: hd,
    }
}

/// `κ` such that the Pearson χ² of the rows equals `target` (Paule–Mandel); 0 when the
/// reported standard errors already explain the scatter.
fn paule_mandel(data: &ParamData, mu: &[f64], scale2: &[f64], target: f64) -> f64 {
    let q = |k2: f64| -> f64 {
        let mut q = 0.0;
        for ((s, m), q2) in data.settings.iter().zip(mu).zip(scale2) {
            for (y, se) in s.values.iter().zip(&s.std_errors) {
                q += (y - m) * (y - m) / (se * se + k2 * q2);
            }
        }
        q
    };
    let target = target.max(1.0);
    if q(0.0) <= target {
        return 0.0;
    }
    let mut hi = 1e-4;
    while q(hi) > target {
        hi *= 4.0;
        if hi > 100.0 {
            return hi.sqrt();
        }
    }
    let mut lo = 0.0;
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if q(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 * hi {
            break;
        }
    }
    (0.5 * (lo + hi)).sqrt()
}

/// `μ_s² + (φ A_m)²`, `φ` = [`RELATIVE_FLOOR`]: the extra scatter is relative to the value
/// but does not vanish where the value crosses zero (lack of fit does not).
fn scatter_scale2(data: &ParamData, mu: &[f64], theta: &[f64]) -> Vec<f64> {
    data.settings
        .iter()
        .zip(mu)
        .map(|(s, m)| m * m + (RELATIVE_FLOOR * theta[s.material]).powi(2))
        .collect()
}

/// A fit with its variance model.
struct FullFit {
    theta: Vec<f64>,
    kappa: f64,
    mu: Vec<f64>,
    /// `μ_s² + (φ A_m)²` per setting: what `κ²` multiplies.
    scale2: Vec<f64>,
    covariance: DMatrix<f64>,
    p_eff: f64,
    stop: Stop,
    iterations: usize,
}

fn fit_with_kappa(st: &Structure, data: &ParamData, points: &[PointBasis]) -> Option<FullFit> {
    let prior = st.prior();
    let n = data.n_rows() as f64;
    let mut mu: Vec<f64> = data.settings.iter().map(SettingData::mean).collect();
    let mut kappa = 0.0;
    let mut theta = st.initial_theta(data);
    let mut scale2 = scatter_scale2(data, &mu, &theta);
    let mut last = None;
    for round in 0..12 {
        let wd = weighted(data, kappa, &scale2);
        let lm = levenberg_marquardt(st, &prior, points, &wd, None, &theta, 200);
        theta = lm.theta.clone();
        mu = points.iter().map(|pb| st.eval(&theta, pb, None)).collect();
        let cov = lm.normal.clone().try_inverse()?;
        let p_eff = (&cov * &lm.normal_data).trace();
        scale2 = scatter_scale2(data, &mu, &theta);
        let k_new = paule_mandel(data, &mu, &scale2, n - p_eff);
        let done = round > 0 && (k_new - kappa).abs() <= 1e-4 * kappa.max(1e-3);
        last = Some(FullFit {
            theta: theta.clone(),
            kappa,
            mu: mu.clone(),
            scale2: scale2.clone(),
            covariance: cov,
            p_eff,
            stop: lm.stop,
            iterations: lm.iterations,
        });
        if done {
            break;
        }
        kappa = k_new;
    }
    last
}

/// Leave-one-setting-out predictions with fixed weights; `None` for folds that cannot be
/// predicted (the only setting of its material).
fn loso(
    st: &Structure,
    data: &ParamData,
    points: &[PointBasis],
    wd: &Weighted,
    theta_full: &[f64],
) -> Vec<Option<f64>> {
    let prior = st.prior();
    let counts = data.material_counts();
    (0..points.len())
        .map(|s| {
            if counts[data.settings[s].material] < 2 {
                return None;
            }
            let lm = levenberg_marquardt(st, &prior, points, wd, Some(s), theta_full, 60);
            let mu = st.eval(&lm.theta, &points[s], None);
            mu.is_finite().then_some(mu)
        })
        .collect()
}

/// The structure for a complexity.
fn structure_for(
    data: &ParamData,
    base: [f64; 3],
    levels: &[Vec<f64>; 3],
    c: &Complexity,
) -> Option<Structure> {
    let curve = |k: usize, f: usize| -> Option<Option<KnotCurve>> {
        if k == 0 {
            return Some(None);
        }
        let knots = choose_knots(&levels[f], k);
        KnotCurve::new(knots, base[f]).ok().map(Some)
    };
    Some(Structure {
        materials: data.materials.clone(),
        binder: curve(c.binder_knots, 0)?,
        orientation: curve(c.orientation_knots, 1)?,
        size_base: base[2],
        size_degree: c.size_degree,
        per_material_binder: c.per_material_binder,
        per_material_orientation: c.per_material_orientation,
        per_material_size: c.per_material_size,
    })
}

/// One candidate tried by the selection, with its cross-validation score.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Candidate {
    pub complexity: Complexity,
    /// Weighted PRESS: `Σ_s W_s (ȳ_s − μ̂_{−s})²` over the left-out settings.
    pub cv_press: f64,
}

/// How the complexity was chosen.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SelectionRecord {
    pub criterion: String,
    pub folds: usize,
    /// `κ` of the reference (most flexible) fit whose weights all candidates share.
    pub reference_kappa: f64,
    pub candidates_tried: usize,
    /// The best candidates, best first (at most 8).
    pub best: Vec<Candidate>,
}

/// Leave-one-setting-out prediction of a setting where two or more factors differ from the
/// base: a check of the multiplicative (no factor × factor interaction) assumption.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MixedCheck {
    pub material: String,
    pub binder_entry_pct: f64,
    pub orientation_deg: f64,
    pub scale: f64,
    pub mean: f64,
    pub cv_prediction: f64,
    /// `(mean − prediction) / σ`, σ from the replicate weights.
    pub standardized: f64,
}

/// Fit diagnostics.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Diagnostics {
    pub rows: usize,
    pub settings: usize,
    pub parameters: usize,
    /// `tr(H⁻¹ H_data)`: the parameters the data determine (the prior's share removed).
    pub effective_parameters: f64,
    /// `rows − effective_parameters`: the Student-t degrees of freedom.
    pub dof: f64,
    /// Extra relative scatter `κ` (print to print and lack of fit) beyond the fits' errors.
    pub kappa: f64,
    /// RMS of the row residuals `y − μ̂`, in the parameter's unit.
    pub residual_rms: f64,
    /// `1 − Σ w r² / Σ w (y − ȳ_w)²` with the final weights.
    pub r2_weighted: f64,
    /// `1 − Σ r² / Σ (y − ȳ)²`.
    pub r2: f64,
    /// Pooled relative standard deviation of the replicates (pure error), if any.
    pub replicate_sd_relative: Option<f64>,
    /// RMS and median of the leave-one-setting-out errors of the setting means, relative to
    /// `max(|mean|, 0.1 |A_m|)`.
    pub cv_error_rms_relative: f64,
    pub cv_error_median_relative: f64,
    pub cv_folds: usize,
    pub stop: Stop,
    pub iterations: usize,
}

/// Per-material studied range of each factor, `[lo, hi]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FactorRanges {
    pub binder_entry_pct: [f64; 2],
    pub orientation_deg: [f64; 2],
    pub scale: [f64; 2],
}

impl FactorRanges {
    fn get(&self, f: usize) -> [f64; 2] {
        match f {
            0 => self.binder_entry_pct,
            1 => self.orientation_deg,
            _ => self.scale,
        }
    }
}

/// Fitted coefficients in readable form.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Coefficients {
    /// `A_m`: the value at the base setting, with its standard error.
    pub base_value: IndexMap<String, [f64; 2]>,
    /// Knot positions and values of the binder curve per group (`all` when shared).
    pub binder_curve: IndexMap<String, Vec<[f64; 2]>>,
    pub orientation_curve: IndexMap<String, Vec<[f64; 2]>>,
    /// `α_1, …, α_D` of `F_s = exp(Σ α_d ln^d(s/s₀))` per group.
    pub size_exponents: IndexMap<String, Vec<f64>>,
}

/// The fitted model of one effect parameter, as stored in MODEL.json.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ParamModel {
    pub effect: String,
    pub param: String,
    pub unit: String,
    pub form: String,
    pub complexity: Complexity,
    pub structure: Structure,
    pub coefficients: Coefficients,
    pub theta: Vec<f64>,
    pub covariance: Vec<Vec<f64>>,
    pub kappa: f64,
    /// `ρ`: the typical relative standard error of a fit in the study (median of
    /// `se_i / q_i`, `q_i = √(μ_i² + (φ A_m)²)`) — the measurement error of a new print's fit.
    pub measurement_sd_relative: f64,
    /// The 95 % quantile of Student's t with `diagnostics.dof` degrees of freedom.
    pub t90: f64,
    pub ranges: IndexMap<String, FactorRanges>,
    pub diagnostics: Diagnostics,
    pub selection: SelectionRecord,
    pub mixed_settings_check: Vec<MixedCheck>,
}

/// A factor outside the studied range.
#[derive(Clone, Debug, PartialEq)]
pub struct Extrapolation {
    pub factor: &'static str,
    pub value: f64,
    pub range: [f64; 2],
}

/// A prediction with its 90 % prediction interval.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
    /// Standard error of the predicted mean (from the coefficient covariance).
    pub std_error_mean: f64,
    pub extrapolated: Vec<Extrapolation>,
}

/// A material the model was not fitted on.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown material '{material}' for {effect}.{param} (the model knows {known})")]
pub struct UnknownMaterial {
    pub material: String,
    pub effect: String,
    pub param: String,
    pub known: String,
}

impl ParamModel {
    /// The material's index.
    fn material_index(&self, material: &str) -> Result<usize, UnknownMaterial> {
        self.structure
            .materials
            .iter()
            .position(|m| m == material)
            .ok_or_else(|| UnknownMaterial {
                material: material.to_string(),
                effect: self.effect.clone(),
                param: self.param.clone(),
                known: self.structure.materials.join(", "),
            })
    }

    /// The prediction at a setting: `μ̂ ± t₀.₉₅ √(gᵀCg + (κ² + ρ²)(μ̂² + (φA_m)²))` (module
    /// doc of [`super`]),
    /// with every factor outside the material's studied range listed.
    pub fn predict(&self, s: &Setting) -> Result<Prediction, UnknownMaterial> {
        let m = self.material_index(&s.material)?;
        let x = s.factors();
        let pb = self.structure.basis(m, x);
        let mut g = vec![0.0; self.theta.len()];
        let mu = self.structure.eval(&self.theta, &pb, Some(&mut g));
        let mut var_mean = 0.0;
        for (a, row) in self.covariance.iter().enumerate() {
            for (b, c) in row.iter().enumerate() {
                var_mean += g[a] * c * g[b];
            }
        }
        let var_mean = var_mean.max(0.0);
        let q2 = mu * mu + (RELATIVE_FLOOR * self.theta[m]).powi(2);
        let rho = self.measurement_sd_relative;
        let half = self.t90 * (var_mean + (self.kappa * self.kappa + rho * rho) * q2).sqrt();
        let mut extrapolated = Vec::new();
        if let Some(r) = self.ranges.get(&s.material) {
            for (f, name) in FACTOR_NAMES.iter().enumerate() {
                let range = r.get(f);
                // a factor the study held fixed is "studied" only at that level
                let tol = 1e-9 * range[1].abs().max(1.0);
                if x[f] < range[0] - tol || x[f] > range[1] + tol {
                    extrapolated.push(Extrapolation {
                        factor: name,
                        value: x[f],
                        range,
                    });
                }
            }
        }
        Ok(Prediction {
            value: mu,
            lo: mu - half,
            hi: mu + half,
            std_error_mean: var_mean.sqrt(),
            extrapolated,
        })
    }

    /// Checks a model read from a file: sizes and curves consistent.
    pub fn validate(&self) -> Result<(), String> {
        let st = &self.structure;
        if st.materials.is_empty() {
            return Err("no materials".into());
        }
        for c in [&st.binder, &st.orientation].into_iter().flatten() {
            KnotCurve::new(c.knots.clone(), c.base)?;
        }
        if !st.size_base.is_finite() || st.size_base <= 0.0 || st.size_degree > MAX_SIZE_DEGREE {
            return Err("bad size law".into());
        }
        let p = st.n_params();
        if self.theta.len() != p
            || self.covariance.len() != p
            || self.covariance.iter().any(|r| r.len() != p)
        {
            return Err(format!(
                "theta/covariance sizes do not match the structure ({p} coefficients)"
            ));
        }
        if !self
            .theta
            .iter()
            .chain(self.covariance.iter().flatten())
            .all(|v| v.is_finite())
        {
            return Err("non-finite coefficient".into());
        }
        if let Some(m) = st.materials.iter().find(|m| !self.ranges.contains_key(*m)) {
            return Err(format!("no studied ranges for material '{m}'"));
        }
        if !(self.kappa >= 0.0
            && self.kappa.is_finite()
            && self.measurement_sd_relative >= 0.0
            && self.measurement_sd_relative.is_finite()
            && self.t90 > 0.0
            && self.t90.is_finite())
        {
            return Err("bad variance model (kappa, t90)".into());
        }
        Ok(())
    }
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    })
}

/// The base used for one parameter: the global base, or the nearest studied level when the
/// parameter's data do not reach it.
fn param_base(levels: &[Vec<f64>; 3], base: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|f| {
        let l = &levels[f];
        if l.is_empty() {
            return base[f];
        }
        if base[f] >= l[0] && base[f] <= l[l.len() - 1] {
            base[f]
        } else {
            *l.iter()
                .min_by(|a, b| (*a - base[f]).abs().total_cmp(&(*b - base[f]).abs()))
                .unwrap_or(&base[f])
        }
    })
}

/// Errors of the fit of one parameter.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{effect}.{param}: {message}")]
pub struct FitError {
    pub effect: String,
    pub param: String,
    pub message: String,
}

/// Fits one parameter: reference fit, coordinate search over the complexity by
/// leave-one-setting-out CV, final fit, diagnostics.
pub(crate) fn fit_param(
    data: &ParamData,
    base: [f64; 3],
    unit: &str,
) -> Result<ParamModel, FitError> {
    let err = |m: String| FitError {
        effect: data.effect.clone(),
        param: data.param.clone(),
        message: m,
    };
    if data.settings.len() < 2 {
        return Err(err(format!(
            "{} setting(s) in the study; a regression needs at least 2",
            data.settings.len()
        )));
    }
    let levels: [Vec<f64>; 3] = std::array::from_fn(|f| data.levels(f));
    let base = param_base(&levels, base);
    let n_mat = data.materials.len();
    let max_k = |f: usize| {
        if levels[f].len() >= 2 {
            levels[f].len().min(MAX_KNOTS)
        } else {
            0
        }
    };
    let max_deg = levels[2].len().saturating_sub(1).min(MAX_SIZE_DEGREE);
    let reference = Complexity {
        binder_knots: max_k(0),
        orientation_knots: max_k(1),
        size_degree: max_deg.min(1),
        per_material_binder: false,
        per_material_orientation: false,
        per_material_size: false,
    };
    let st_ref = structure_for(data, base, &levels, &reference)
        .ok_or_else(|| err("cannot build the reference model".into()))?;
    let pts_ref: Vec<PointBasis> = data
        .settings
        .iter()
        .map(|s| st_ref.basis(s.material, s.x))
        .collect();
    let ref_fit = fit_with_kappa(&st_ref, data, &pts_ref)
        .ok_or_else(|| err("the reference fit is singular (too few settings?)".into()))?;
    // all candidates are scored with the same weights: those of the reference fit
    let wd = weighted(data, ref_fit.kappa, &ref_fit.scale2);

    let mut cache: IndexMap<Complexity, f64> = IndexMap::new();
    let mut score = |c: &Complexity| -> f64 {
        if let Some(v) = cache.get(c) {
            return *v;
        }
        let v = match structure_for(data, base, &levels, c) {
            Some(st) => {
                let pts: Vec<PointBasis> = data
                    .settings
                    .iter()
                    .map(|s| st.basis(s.material, s.x))
                    .collect();
                let prior = st.prior();
                let full =
                    levenberg_marquardt(&st, &prior, &pts, &wd, None, &st.initial_theta(data), 200);
                let preds = loso(&st, data, &pts, &wd, &full.theta);
                preds
                    .iter()
                    .enumerate()
                    .filter_map(|(s, p)| p.map(|p| wd.w[s] * (wd.ybar[s] - p).powi(2)))
                    .sum::<f64>()
            }
            None => f64::INFINITY,
        };
        let v = if v.is_finite() { v } else { f64::INFINITY };
        cache.insert(*c, v);
        v
    };

    // coordinate search: each dimension in turn over all its options, until a sweep changes
    // nothing; ties go to the simpler candidate
    let mut cur = reference;
    let mut cur_score = score(&cur);
    for _sweep in 0..4 {
        let before = cur;
        for dim in 0..3 {
            // the options of this dimension, all else as chosen so far
            let opts: Vec<Complexity> = match dim {
                0 if max_k(0) >= 2 => (2..=max_k(0))
                    .map(|k| Complexity {
                        binder_knots: k,
                        ..cur
                    })
                    .collect(),
                1 if max_k(1) >= 2 => (2..=max_k(1))
                    .map(|k| Complexity {
                        orientation_knots: k,
                        ..cur
                    })
                    .collect(),
                2 if max_deg >= 1 => (0..=max_deg)
                    .map(|d| Complexity {
                        size_degree: d,
                        per_material_size: cur.per_material_size && d > 0,
                        ..cur
                    })
                    .collect(),
                _ => vec![],
            };
            for o in opts {
                let s = score(&o);
                if better(s, &o, cur_score, &cur) {
                    cur = o;
                    cur_score = s;
                }
            }
        }
        if n_mat >= 2 {
            let flips = [
                (max_k(0) >= 2).then_some(Complexity {
                    per_material_binder: !cur.per_material_binder,
                    ..cur
                }),
                (max_k(1) >= 2).then_some(Complexity {
                    per_material_orientation: !cur.per_material_orientation,
                    ..cur
                }),
                (max_deg >= 1 && cur.size_degree >= 1).then_some(Complexity {
                    per_material_size: !cur.per_material_size,
                    ..cur
                }),
            ];
            for o in flips.into_iter().flatten() {
                let o = Complexity {
                    per_material_binder: o.per_material_binder && o.binder_knots > 0,
                    per_material_orientation: o.per_material_orientation && o.orientation_knots > 0,
                    per_material_size: o.per_material_size && o.size_degree > 0,
                    ..o
                };
                let s = score(&o);
                if better(s, &o, cur_score, &cur) {
                    cur = o;
                    cur_score = s;
                }
            }
        }
        if cur == before {
            break;
        }
    }
    if !cur_score.is_finite() {
        return Err(err("no candidate model could be cross-validated".into()));
    }
    let mut tried: Vec<Candidate> = cache
        .iter()
        .map(|(c, s)| Candidate {
            complexity: *c,
            cv_press: *s,
        })
        .collect();
    tried.sort_by(|a, b| {
        a.cv_press
            .total_cmp(&b.cv_press)
            .then(a.complexity.cost().cmp(&b.complexity.cost()))
    });
    let candidates_tried = tried.len();
    tried.truncate(8);

    // final fit of the chosen complexity with its own variance model
    let st = structure_for(data, base, &levels, &cur)
        .ok_or_else(|| err("cannot build the chosen model".into()))?;
    let pts: Vec<PointBasis> = data
        .settings
        .iter()
        .map(|s| st.basis(s.material, s.x))
        .collect();
    let fit = fit_with_kappa(&st, data, &pts)
        .ok_or_else(|| err("the chosen model's fit is singular".into()))?;
    let n_rows = data.n_rows();
    let dof = (n_rows as f64 - fit.p_eff).max(1.0);
    let t90 = student_t_quantile(0.95, dof);

    // CV diagnostics of the chosen model (same weights as the selection)
    let prior = st.prior();
    let full_fixed = levenberg_marquardt(&st, &prior, &pts, &wd, None, &fit.theta, 200);
    let preds = loso(&st, data, &pts, &wd, &full_fixed.theta);
    let amp = |m: usize| fit.theta[m].abs();
    let mut rel = Vec::new();
    let mut mixed = Vec::new();
    for (s, p) in preds.iter().enumerate() {
        let Some(p) = p else { continue };
        let sd = &data.settings[s];
        let mean = sd.mean();
        rel.push(
            (mean - p).abs()
                / mean
                    .abs()
                    .max(RELATIVE_FLOOR * amp(sd.material))
                    .max(1e-300),
        );
        let off_base = (0..3).filter(|f| sd.x[*f] != base[*f]).count();
        if off_base >= 2 {
            mixed.push(MixedCheck {
                material: data.materials[sd.material].clone(),
                binder_entry_pct: sd.x[0],
                orientation_deg: sd.x[1],
                scale: sd.x[2],
                mean: wd.ybar[s],
                cv_prediction: *p,
                standardized: (wd.ybar[s] - p) * wd.w[s].sqrt(),
            });
        }
    }
    let cv_rms = (rel.iter().map(|r| r * r).sum::<f64>() / rel.len().max(1) as f64).sqrt();
    let cv_median = median(&rel).unwrap_or(f64::NAN);

    // residual diagnostics over rows
    let mut ss_res = 0.0;
    let mut wss_res = 0.0;
    let mut sum_y = 0.0;
    let mut sum_wy = 0.0;
    let mut sum_w = 0.0;
    for ((s, m), q2) in data.settings.iter().zip(&fit.mu).zip(&fit.scale2) {
        for (y, se) in s.values.iter().zip(&s.std_errors) {
            let w = 1.0 / (se * se + fit.kappa * fit.kappa * q2);
            ss_res += (y - m).powi(2);
            wss_res += w * (y - m).powi(2);
            sum_y += y;
            sum_wy += w * y;
            sum_w += w;
        }
    }
    let ybar = sum_y / n_rows as f64;
    let ybar_w = sum_wy / sum_w;
    let mut ss_tot = 0.0;
    let mut wss_tot = 0.0;
    for ((s, _), q2) in data.settings.iter().zip(&fit.mu).zip(&fit.scale2) {
        for (y, se) in s.values.iter().zip(&s.std_errors) {
            let w = 1.0 / (se * se + fit.kappa * fit.kappa * q2);
            ss_tot += (y - ybar).powi(2);
            wss_tot += w * (y - ybar_w).powi(2);
        }
    }
    let mut rep_num = 0.0;
    let mut rep_den = 0.0;
    for s in &data.settings {
        let n = s.values.len();
        let mean = s.mean();
        if n >= 2 && mean.abs() > RELATIVE_FLOOR * amp(s.material) {
            rep_num += s
                .values
                .iter()
                .map(|y| ((y - mean) / mean).powi(2))
                .sum::<f64>();
            rep_den += (n - 1) as f64;
        }
    }

    let rel_se: Vec<f64> = data
        .settings
        .iter()
        .zip(&fit.scale2)
        .flat_map(|(s, q2)| s.std_errors.iter().map(move |se| se / q2.sqrt()))
        .filter(|r| r.is_finite())
        .collect();
    let measurement_sd_relative = median(&rel_se).unwrap_or(0.0);
    let covariance: Vec<Vec<f64>> = (0..fit.covariance.nrows())
        .map(|i| fit.covariance.row(i).iter().copied().collect())
        .collect();
    let coefficients = coefficients_of(&st, &fit.theta, &fit.covariance);
    let mut ranges = IndexMap::new();
    for (m, name) in data.materials.iter().enumerate() {
        let r = |f: usize| -> [f64; 2] {
            let v: Vec<f64> = data
                .settings
                .iter()
                .filter(|s| s.material == m)
                .map(|s| s.x[f])
                .collect();
            [
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ]
        };
        ranges.insert(
            name.clone(),
            FactorRanges {
                binder_entry_pct: r(0),
                orientation_deg: r(1),
                scale: r(2),
            },
        );
    }
    let folds = preds.iter().filter(|p| p.is_some()).count();
    Ok(ParamModel {
        effect: data.effect.clone(),
        param: data.param.clone(),
        unit: unit.to_string(),
        form: form_text(&st),
        complexity: cur,
        structure: st.clone(),
        coefficients,
        theta: fit.theta.clone(),
        covariance,
        kappa: fit.kappa,
        measurement_sd_relative,
        t90,
        ranges,
        diagnostics: Diagnostics {
            rows: n_rows,
            settings: data.settings.len(),
            parameters: st.n_params(),
            effective_parameters: fit.p_eff,
            dof,
            kappa: fit.kappa,
            residual_rms: (ss_res / n_rows as f64).sqrt(),
            r2_weighted: if wss_tot > 0.0 { 1.0 - wss_res / wss_tot } else { f64::NAN },
            r2: if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { f64::NAN },
            replicate_sd_relative: (rep_den > 0.0).then(|| (rep_num / rep_den).sqrt()),
            cv_error_rms_relative: cv_rms,
            cv_error_median_relative: cv_median,
            cv_folds: folds,
            stop: fit.stop,
            iterations: fit.iterations,
        },
        selection: SelectionRecord {
            criterion: "leave-one-setting-out cross-validation, weighted PRESS (weights of the reference fit), coordinate search".into(),
            folds,
            reference_kappa: ref_fit.kappa,
            candidates_tried,
            best: tried,
        },
        mixed_settings_check: mixed,
    })
}

/// Whether a candidate scoring `s` beats the current one: a lower score, or an equal one
/// (to 1e-9) with fewer knots and flags.
fn better(s: f64, o: &Complexity, cur_score: f64, cur: &Complexity) -> bool {
    s < cur_score * (1.0 - 1e-9) || (s <= cur_score * (1.0 + 1e-9) && o.cost() < cur.cost())
}

fn coefficients_of(st: &Structure, theta: &[f64], cov: &DMatrix<f64>) -> Coefficients {
    let off = st.offsets();
    let group_name = |per: bool, g: usize| -> String {
        if per {
            st.materials[g].clone()
        } else {
            "all".into()
        }
    };
    let mut base_value = IndexMap::new();
    for (m, name) in st.materials.iter().enumerate() {
        base_value.insert(name.clone(), [theta[m], cov[(m, m)].max(0.0).sqrt()]);
    }
    let curve = |c: &Option<KnotCurve>, start: usize, n: usize, per: bool| {
        let mut out = IndexMap::new();
        if let Some(c) = c {
            for g in 0..st.groups(per) {
                let v = &theta[start + g * n..start + (g + 1) * n];
                let kv = c.knot_values(v);
                out.insert(
                    group_name(per, g),
                    c.knots.iter().zip(kv).map(|(t, v)| [*t, v]).collect(),
                );
            }
        }
        out
    };
    let mut size_exponents = IndexMap::new();
    if st.size_degree > 0 {
        for g in 0..st.groups(st.per_material_size) {
            let o = off.size + g * st.size_degree;
            size_exponents.insert(
                group_name(st.per_material_size, g),
                theta[o..o + st.size_degree].to_vec(),
            );
        }
    }
    Coefficients {
        base_value,
        binder_curve: curve(&st.binder, off.binder, off.n_binder, st.per_material_binder),
        orientation_curve: curve(
            &st.orientation,
            off.orientation,
            off.n_orientation,
            st.per_material_orientation,
        ),
        size_exponents,
    }
}

fn form_text(st: &Structure) -> String {
    let b = match &st.binder {
        Some(c) => format!(
            " · F_b{}(binder_entry_pct) [piecewise linear, {} knots, F_b({}) = 1]",
            if st.per_material_binder {
                "[material]"
            } else {
                ""
            },
            c.n_knots(),
            c.base
        ),
        None => String::new(),
    };
    let o = match &st.orientation {
        Some(c) => format!(
            " · F_o{}(orientation_deg) [piecewise linear, {} knots, F_o({}) = 1]",
            if st.per_material_orientation {
                "[material]"
            } else {
                ""
            },
            c.n_knots(),
            c.base
        ),
        None => String::new(),
    };
    let s = match st.size_degree {
        0 => String::new(),
        1 => format!(
            " · (scale/{})^α{}",
            st.size_base,
            if st.per_material_size {
                "[material]"
            } else {
                ""
            }
        ),
        d => format!(
            " · exp(Σ_{{d≤{d}}} α_d{} ln^d(scale/{}))",
            if st.per_material_size {
                "[material]"
            } else {
                ""
            },
            st.size_base
        ),
    };
    format!("value = A[material]{b}{o}{s}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn structure(per_material: bool, degree: usize) -> Structure {
        Structure {
            materials: vec!["A".into(), "B".into()],
            binder: Some(KnotCurve::new(vec![10.0, 15.0, 20.0, 35.0], 15.0).unwrap()),
            orientation: Some(KnotCurve::new(vec![0.0, 5.0, 45.0, 90.0], 0.0).unwrap()),
            size_base: 1.0,
            size_degree: degree,
            per_material_binder: per_material,
            per_material_orientation: false,
            per_material_size: per_material,
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let seed = 31;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (per, deg) in [(false, 1), (true, 2), (true, 0)] {
            let st = structure(per, deg);
            let p = st.n_params();
            for _ in 0..20 {
                let theta: Vec<f64> = (0..p).map(|_| rng.random_range(-1.5..1.5)).collect();
                let x = [
                    rng.random_range(8.0..37.0),
                    rng.random_range(0.0..90.0),
                    rng.random_range(0.5..4.0),
                ];
                let pb = st.basis(rng.random_range(0..2), x);
                let mut g = vec![0.0; p];
                st.eval(&theta, &pb, Some(&mut g));
                for k in 0..p {
                    let h = 1e-6;
                    let mut tp = theta.clone();
                    tp[k] += h;
                    let mut tm = theta.clone();
                    tm[k] -= h;
                    let fd = (st.eval(&tp, &pb, None) - st.eval(&tm, &pb, None)) / (2.0 * h);
                    assert!(
                        (fd - g[k]).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "seed {seed}, θ_{k}: analytic {} vs difference {fd}",
                        g[k]
                    );
                }
            }
        }
    }

    fn constant_data(kappa: f64, se_rel: f64, seed: u64) -> (ParamData, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut settings = Vec::new();
        let mut mu = Vec::new();
        for i in 0..40 {
            let m = 2.0;
            let values = (0..10)
                .map(|_| {
                    let e1: f64 = StandardNormal.sample(&mut rng);
                    let e2: f64 = StandardNormal.sample(&mut rng);
                    m * (1.0 + kappa * e1) + se_rel * m * e2
                })
                .collect();
            settings.push(SettingData {
                material: 0,
                x: [10.0 + i as f64, 0.0, 1.0],
                values,
                std_errors: vec![se_rel * m; 10],
            });
            mu.push(m);
        }
        (
            ParamData {
                effect: "curling".into(),
                param: "h1".into(),
                materials: vec!["A".into()],
                settings,
            },
            mu,
        )
    }

    #[test]
    fn paule_mandel_recovers_a_planted_extra_scatter() {
        let seed = 32;
        let (data, mu) = constant_data(0.06, 0.02, seed);
        let theta = vec![2.0];
        let scale2 = scatter_scale2(&data, &mu, &theta);
        let k = paule_mandel(&data, &mu, &scale2, data.n_rows() as f64);
        // κ² (μ² + (0.1 μ)²) = 0.06² μ²  ⇒  κ = 0.06 / √1.01
        let want = 0.06 / 1.01f64.sqrt();
        assert!(
            (k - want).abs() < 0.1 * want,
            "seed {seed}: κ = {k}, planted {want}"
        );
        // no extra scatter beyond the reported errors: κ ≈ 0
        let (data, mu) = constant_data(0.0, 0.02, seed);
        let k = paule_mandel(&data, &mu, &scale2, data.n_rows() as f64);
        assert!(
            k < 0.006,
            "seed {seed}: κ = {k} where the errors explain the scatter"
        );
    }
}
