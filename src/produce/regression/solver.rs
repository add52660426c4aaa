//! The weighted least-squares fit of one structure: the Levenberg–Marquardt loop on the
//! setting means, the Paule–Mandel estimate of the extra scatter `κ`, their alternation
//! ([`fit_with_kappa`]) and the leave-one-setting-out refits of cross-validation. The
//! formulas are in the module doc of [`super`].

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::design::{ParamData, PointBasis, SettingData, Structure, RELATIVE_FLOOR};

/// Setting means and weights `W_s = Σ 1/v_i`, `v_i = se_i² + κ² q_s²` (module doc of
/// [`super`]); `ȳ_s` is the weighted mean of the replicates.
#[derive(Clone, Debug)]
pub(super) struct Weighted {
    pub ybar: Vec<f64>,
    pub w: Vec<f64>,
}

pub(super) fn weighted(data: &ParamData, kappa: f64, scale2: &[f64]) -> Weighted {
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

/// The solution of one Levenberg–Marquardt solve and why it stopped.
pub(super) struct LmOutcome {
    pub theta: Vec<f64>,
    pub iterations: usize,
    pub stop: Stop,
    /// `JᵀJ` of data and prior at the solution.
    pub normal: DMatrix<f64>,
    /// `JᵀJ` of the data alone.
    pub normal_data: DMatrix<f64>,
}

/// Minimises `Σ_s W_s (ȳ_s − μ_s(θ))² + |c + Pθ|²` over the settings not skipped.
#[allow(clippy::too_many_arguments)]
pub(super) fn levenberg_marquardt(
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
pub(super) fn scatter_scale2(data: &ParamData, mu: &[f64], theta: &[f64]) -> Vec<f64> {
    data.settings
        .iter()
        .zip(mu)
        .map(|(s, m)| m * m + (RELATIVE_FLOOR * theta[s.material]).powi(2))
        .collect()
}

/// A fit with its variance model.
pub(super) struct FullFit {
    pub theta: Vec<f64>,
    pub kappa: f64,
    pub mu: Vec<f64>,
    /// `μ_s² + (φ A_m)²` per setting: what `κ²` multiplies.
    pub scale2: Vec<f64>,
    pub covariance: DMatrix<f64>,
    pub p_eff: f64,
    pub stop: Stop,
    pub iterations: usize,
}

/// Alternates the weighted fit and the Paule–Mandel update of `κ` until `κ` settles; `None`
/// when the normal matrix is singular.
pub(super) fn fit_with_kappa(
    st: &Structure,
    data: &ParamData,
    points: &[PointBasis],
) -> Option<FullFit> {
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
pub(super) fn loso(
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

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
