//! Uncertainty (CAD frame, mm): `Cov = σ̂² (JᵀWJ)⁻¹` with `σ̂² = Σ wᵢ rᵢ² / (N − p)` over the
//! inliers (Huber weights `w`, `N` inliers, `p` free parameters) at the solution; from it the
//! standard errors of the free effect parameters and their correlation matrix.
//!
//! **Weighted points** (a scanned mesh: area weights `a`, mean 1). The weights say how much
//! of the surface a point stands for, not how precise it is: every measured vertex has the
//! scanner's noise σ. So the covariance is the sandwich of the weighted problem,
//! `Cov = σ̂² H⁻¹ M H⁻¹` with `H = Σ aᵢ wᵢ JᵢJᵢᵀ` (what the solve minimises) and
//! `M = Σ_v g_v g_vᵀ` summed over the measured vertices `v`, `g_v = Σ_i aᵢ √wᵢ c_iv Jᵢ`: a
//! vertex point is its own measurement (`c = 1`), a sample inside a coarse triangle
//! interpolates three (`c_iv` its barycentric coefficients), so that samples add no
//! information and the standard errors count vertices. `σ̂² = Σ aᵢ wᵢ rᵢ² / (N_eff − p)`
//! with `N_eff = Σ aᵢ Σ_v c_iv²` (the expected `Σ a r²` of pure noise per σ²: a sample's
//! noise is its vertices' interpolated). With unit weights and no samples `M = H` and this is
//! the formula above, which point clouds keep bit for bit. The Huber weights enter as in it
//! (rows scaled by `√w`).

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::engine::{CorrSet, Engine};
use super::model::{self, apply, JointModel, Layout};
use super::solver;
use super::FitError;
use crate::io::Source;
use crate::model::effects::EffectInstance;

/// `σ̂² (JᵀWJ)⁻¹` in scaled units at the current state, and `JᵀWJ` itself.
pub(super) fn covariance(
    eng: &Engine,
    cs: &CorrSet,
    layout: &Layout,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FitError> {
    let m = JointModel {
        corr: &cs.corr,
        layout,
        effects: &eng.effects,
        pivot: eng.pivot,
        huber: eng.huber_k * cs.sigma,
    };
    let ev = solver::LeastSquaresModel::evaluate(&m, &DVector::zeros(layout.len()))
        .ok_or_else(|| FitError::Solver("the solution is outside the valid ranges".into()))?;
    let p = layout.len();
    let inv = inverse(&ev.hessian)?;
    if cs.weighted {
        let meat = meat(eng, cs, layout, m.huber);
        let s2 = ev.weighted_ss / (meat.n_eff - p as f64).max(1.0);
        let cov = &inv * &meat.m * &inv * s2;
        return Ok((cov, ev.hessian));
    }
    // weighted residual variance
    let (sw, n) = (ev.weighted_ss, cs.corr.len());
    let s2 = sw / (n.saturating_sub(p)).max(1) as f64;
    Ok((inv * s2, ev.hessian))
}

/// `H⁻¹` with a whisper of ridge (a parameter without influence keeps a finite variance).
fn inverse(h: &DMatrix<f64>) -> Result<DMatrix<f64>, FitError> {
    let p = h.nrows();
    let mut a = h.clone();
    let tr = a.trace().abs().max(1e-300) / p as f64;
    for i in 0..p {
        a[(i, i)] += 1e-13 * tr;
    }
    a.clone()
        .cholesky()
        .map(|c| c.inverse())
        .or_else(|| a.try_inverse())
        .ok_or_else(|| FitError::Solver("the normal matrix is singular".into()))
}

/// The middle of the sandwich, `M`, and `N_eff` (module doc).
struct Meat {
    m: DMatrix<f64>,
    n_eff: f64,
}

/// A measured vertex: its view and index.
type Key = (u32, u32);

/// What one chunk of correspondences adds to [`Meat`]: `M` of the points that are their own
/// measurement, `N_eff`, and the vertices' `g_v` in the order first met.
type Part = (DMatrix<f64>, f64, Vec<(Key, DVector<f64>)>);

/// [`Meat`] at the engine's state: one pass over the correspondences in fixed chunks,
/// reduced in chunk order (the same for any thread count); `huber` is the threshold (mm).
fn meat(eng: &Engine, cs: &CorrSet, layout: &Layout, huber: f64) -> Meat {
    let n = layout.len();
    let applied =
        apply(layout, &eng.effects, &DVector::zeros(n)).expect("the solution is feasible");
    let sources: Vec<Option<&[Source]>> = (0..eng.views.len())
        .map(|v| {
            (eng.weights.get(v))
                .and_then(|w| w.as_ref())
                .and_then(|w| w.sources.as_deref())
        })
        .collect();
    let parts: Vec<Part> = cs
        .corr
        .par_chunks(model::CHUNK)
        .map(|chunk| {
            let (mut rates, mut row) = (Vec::new(), Vec::new());
            let mut own = DMatrix::zeros(n, n);
            let mut n_eff = 0.0;
            let mut at: HashMap<Key, usize> = HashMap::new();
            let mut g: Vec<(Key, DVector<f64>)> = Vec::new();
            for c in chunk {
                let r = model::residual_row(c, &applied, layout, &eng.pivot, &mut rates, &mut row);
                let w = model::huber(r, huber).2;
                let mut j = DVector::zeros(n);
                for &(i, x) in &row {
                    j[i] += x;
                }
                j *= c.weight * w.sqrt();
                match sources[c.view as usize] {
                    None => {
                        own.ger(1.0, &j, &j, 1.0);
                        n_eff += c.weight;
                    }
                    Some(src) => {
                        let s = &src[c.point as usize];
                        n_eff += c.weight * s.coeffs.iter().map(|k| k * k).sum::<f64>();
                        for (v, k) in s.vertices.iter().zip(s.coeffs) {
                            if k == 0.0 {
                                continue;
                            }
                            let slot = *at.entry((c.view, *v)).or_insert_with(|| {
                                g.push(((c.view, *v), DVector::zeros(n)));
                                g.len() - 1
                            });
                            g[slot].1.axpy(k, &j, 1.0);
                        }
                    }
                }
            }
            (own, n_eff, g)
        })
        .collect();
    let mut m = DMatrix::zeros(n, n);
    let mut n_eff = 0.0;
    let mut at: HashMap<Key, usize> = HashMap::new();
    let mut g: Vec<DVector<f64>> = Vec::new();
    for (own, ne, part) in parts {
        m += own;
        n_eff += ne;
        for (key, gv) in part {
            match at.get(&key) {
                Some(&slot) => g[slot] += gv,
                None => {
                    at.insert(key, g.len());
                    g.push(gv);
                }
            }
        }
    }
    for gv in &g {
        m.ger(1.0, gv, gv, 1.0);
    }
    Meat { m, n_eff }
}

/// Per view, the measurements among the correspondences: the measured vertices their points
/// are or interpolate (a view without sources: one per correspondence).
pub(super) fn measurements(eng: &Engine, cs: &CorrSet) -> Vec<usize> {
    (0..eng.views.len())
        .map(|v| {
            let src = (eng.weights.get(v))
                .and_then(|w| w.as_ref())
                .and_then(|w| w.sources.as_deref());
            let mine = cs.corr.iter().filter(|c| c.view as usize == v);
            match src {
                None => mine.count(),
                Some(src) => {
                    let mut seen = std::collections::HashSet::new();
                    for c in mine {
                        let s = &src[c.point as usize];
                        for (x, k) in s.vertices.iter().zip(s.coeffs) {
                            if k != 0.0 {
                                seen.insert(*x);
                            }
                        }
                    }
                    seen.len()
                }
            }
        })
        .collect()
}

/// Standard errors (physical units, `None` for frozen parameters) and the correlation of the
/// free effect parameters.
#[derive(Clone, Debug)]
pub(super) struct Uncertainty {
    /// Per effect and parameter.
    pub(super) std_errors: Vec<Vec<Option<f64>>>,
    /// `effect.param` of the free parameters, in the order of `correlation`.
    pub(super) param_names: Vec<String>,
    pub(super) correlation: DMatrix<f64>,
}

/// [`Uncertainty`] of `effects` from the covariance `cov` of the scaled parameters of
/// `layout`.
pub(super) fn uncertainty(
    effects: &[EffectInstance],
    layout: &Layout,
    cov: &DMatrix<f64>,
) -> Uncertainty {
    let mut param_names = Vec::new();
    let mut idx = Vec::new();
    let mut std_errors = Vec::new();
    for (e, inst) in effects.iter().enumerate() {
        let mut se = Vec::new();
        for (m, spec) in inst.effect().params().iter().enumerate() {
            match layout.effect_index[e][m] {
                Some(i) => {
                    se.push(Some(cov[(i, i)].sqrt() * layout.scales[i]));
                    param_names.push(format!("{}.{}", inst.effect().name(), spec.name));
                    idx.push(i);
                }
                None => se.push(None),
            }
        }
        std_errors.push(se);
    }
    let k = idx.len();
    let correlation = DMatrix::from_fn(k, k, |a, b| {
        let (i, j) = (idx[a], idx[b]);
        cov[(i, j)] / (cov[(i, i)] * cov[(j, j)]).sqrt()
    });
    Uncertainty {
        std_errors,
        param_names,
        correlation,
    }
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::{Isometry3, Point3};
    use crate::io::PointWeights;

    /// Standard errors and correlation from a given covariance, against the definitions:
    /// frozen parameters have none, the rest `√Cov_ii · scale`, correlation `Cov_ij / √(…)`.
    #[test]
    fn standard_errors_and_correlation_from_the_covariance() {
        let c = bar();
        let effects = vec![
            instance("curling", &c, &[25.0, 0.4, 0.25]),
            instance("shrinkage", &c, &[0.003, 0.004, 0.005]),
        ];
        let free = vec![vec![true, false, true], vec![false, true, false]];
        let layout = Layout::new(1, &effects, &free, 50.0);
        let n = layout.len();
        assert_eq!(n, 9);
        let a = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
        let cov = &a * a.transpose() + DMatrix::identity(n, n);
        let u = uncertainty(&effects, &layout, &cov);
        assert_eq!(
            u.param_names,
            vec!["curling.d", "curling.h2", "shrinkage.sy"]
        );
        assert_eq!(u.std_errors[0][1], None);
        assert_eq!(u.std_errors[1][0], None);
        let se_d = u.std_errors[0][0].unwrap();
        assert!((se_d - cov[(6, 6)].sqrt() * layout.scales[6]).abs() < 1e-15);
        let se_sy = u.std_errors[1][1].unwrap();
        assert!((se_sy - cov[(8, 8)].sqrt() * 1e-4).abs() < 1e-15);
        assert_eq!(u.correlation.nrows(), 3);
        for i in 0..3 {
            assert!((u.correlation[(i, i)] - 1.0).abs() < 1e-12);
        }
        let r = cov[(6, 8)] / (cov[(6, 6)] * cov[(8, 8)]).sqrt();
        assert!((u.correlation[(0, 2)] - r).abs() < 1e-12);
        assert_eq!(u.correlation[(0, 2)], u.correlation[(2, 0)]);
    }

    /// The reported standard error of a height against the scatter of its estimates over
    /// noisy scans with different seeds (Monte Carlo).
    #[test]
    fn standard_error_matches_the_scatter_over_seeds() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let noise = 0.02;
        let mut est = Vec::new();
        let mut se = Vec::new();
        for seed in 0..12 {
            let pts = face_points(
                &c,
                &[0, 1, 2, 3, 4, 5],
                1.0,
                &[instance("curling", &c, &truth)],
                noise,
                100 + seed,
            );
            let mut eng = engine(
                &c,
                vec![instance("curling", &c, &truth)],
                pts,
                Isometry3::identity(),
            );
            eng.run(6, 1e-6).unwrap();
            let cs = eng.correspondences(0.2);
            let layout = eng.layout();
            let (cov, _) = covariance(&eng, &cs, &layout).unwrap();
            let u = uncertainty(&eng.effects, &layout, &cov);
            est.push(eng.effects[0].params()[2]);
            se.push(u.std_errors[0][2].unwrap());
        }
        let n = est.len() as f64;
        let mean = est.iter().sum::<f64>() / n;
        let scatter = (est.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = se.iter().sum::<f64>() / n;
        let ratio = scatter / reported;
        assert!(
            (0.55..1.6).contains(&ratio),
            "scatter {scatter:.3e} vs reported {reported:.3e} (ratio {ratio:.2})"
        );
        assert!((mean - truth[2]).abs() < 4.0 * reported, "{mean}");
    }

    /// A fitted state with `copies` of each point, each of weight 1/copies: with `sources`,
    /// every copy names its original as the measurement it stands for.
    fn copies_of(eng: &Engine<'static>, copies: usize, sources: bool) -> Engine<'static> {
        let pts = &eng.views[0];
        let n = pts.len();
        let mut e = eng.clone();
        e.views = vec![(0..copies).flat_map(|_| pts.iter().copied()).collect()];
        e.weights = vec![Some(PointWeights {
            weight: vec![1.0 / copies as f64; n * copies],
            sources: sources.then(|| {
                (0..copies)
                    .flat_map(|_| (0..n as u32).map(Source::vertex))
                    .collect()
            }),
            mesh: None,
        })];
        e
    }

    /// Weights of 1 give the covariance of no weights (the sandwich `H⁻¹HH⁻¹`); points that
    /// interpolate one measured point add no information: two half-weight copies of each
    /// point that name it as their source give its covariance, while copies taken for
    /// measurements of their own would halve it.
    #[test]
    fn samples_that_interpolate_a_measurement_add_no_information() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let pts = face_points(
            &c,
            &[0, 1, 2, 3, 4, 5],
            1.0,
            &[instance("curling", &c, &truth)],
            0.02,
            77,
        );
        let mut eng = engine(
            &c,
            vec![instance("curling", &c, &truth)],
            pts,
            Isometry3::identity(),
        );
        eng.run(6, 1e-6).unwrap();
        let cov_of = |e: &Engine| {
            let cs = e.correspondences(0.2);
            covariance(e, &cs, &e.layout()).unwrap().0
        };
        let plain = cov_of(&eng);
        let close = |a: &DMatrix<f64>, k: f64, tol: f64| {
            (0..a.nrows()).all(|i| (a[(i, i)] - k * plain[(i, i)]).abs() <= tol * plain[(i, i)])
        };
        let ones = copies_of(&eng, 1, false);
        assert!(ones.correspondences(0.2).weighted);
        assert!(close(&cov_of(&ones), 1.0, 1e-9), "unit weights");
        let samples = cov_of(&copies_of(&eng, 2, true));
        assert!(
            close(&samples, 1.0, 1e-9),
            "{} vs {}",
            samples[(6, 6)],
            plain[(6, 6)]
        );
        let independent = cov_of(&copies_of(&eng, 2, false));
        assert!(
            close(&independent, 0.5, 1e-9),
            "{}",
            independent[(6, 6)] / plain[(6, 6)]
        );
        let cs = copies_of(&eng, 2, true).correspondences(0.2);
        let n = eng.correspondences(0.2).corr.len();
        assert_eq!(measurements(&copies_of(&eng, 2, true), &cs), vec![n]);
        assert_eq!(measurements(&eng, &eng.correspondences(0.2)), vec![n]);
    }

    /// Area weights on an uneven scan: the −X half of the bar scanned four times as densely
    /// as the +X half, each point weighted by its share of the area. The reported standard
    /// error of `h2` matches the scatter of its estimates over seeds, and the estimates
    /// centre on the truth.
    #[test]
    fn weighted_standard_error_matches_the_scatter_over_seeds() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let (mut est, mut se) = (Vec::new(), Vec::new());
        for seed in 0..12 {
            let all = face_points(
                &c,
                &[0, 1, 2, 3, 4, 5],
                0.5,
                &[instance("curling", &c, &truth)],
                0.02,
                200 + seed,
            );
            let pts: Vec<Point3> = (all.iter().enumerate())
                .filter(|(k, p)| p.x < 47.5 || k % 4 == 0)
                .map(|(_, p)| *p)
                .collect();
            let raw: Vec<f64> = pts
                .iter()
                .map(|p| if p.x < 47.5 { 1.0 } else { 4.0 })
                .collect();
            let mean = raw.iter().sum::<f64>() / raw.len() as f64;
            let mut eng = engine(
                &c,
                vec![instance("curling", &c, &truth)],
                pts,
                Isometry3::identity(),
            );
            eng.weights = vec![Some(PointWeights {
                weight: raw.iter().map(|w| w / mean).collect(),
                sources: None,
                mesh: None,
            })];
            eng.run(6, 1e-6).unwrap();
            let cs = eng.correspondences(0.2);
            let layout = eng.layout();
            let (cov, _) = covariance(&eng, &cs, &layout).unwrap();
            let u = uncertainty(&eng.effects, &layout, &cov);
            est.push(eng.effects[0].params()[2]);
            se.push(u.std_errors[0][2].unwrap());
        }
        let n = est.len() as f64;
        let mean = est.iter().sum::<f64>() / n;
        let scatter = (est.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = se.iter().sum::<f64>() / n;
        let ratio = scatter / reported;
        assert!(
            (0.55..1.6).contains(&ratio),
            "scatter {scatter:.3e} vs reported {reported:.3e} (ratio {ratio:.2})"
        );
        assert!((mean - truth[2]).abs() < 4.0 * reported, "{mean}");
    }
}
