//! The regression's own Levenberg–Marquardt ([`super::solver::levenberg_marquardt`]) against
//! the fit's solver (argmin's trust region, [`crate::fit::fitting::solver::minimize`]) on the
//! regression's own problems: every parameter of the synthetic study ([`super::synth`]) with
//! its chosen structure and final weights, solved from the structure's start values (as the
//! final fit does) and from the full solution with one setting left out (as each
//! cross-validation fold does). Both must reach the same optimum; iterations and time are
//! printed side by side (the time as a ratio in the same run, never asserted):
//!
//! `cargo test --release --lib regression::solver_compare -- --nocapture`
//!
//! GUIDE.md ("Calibration and regression": its own Levenberg–Marquardt loop) quotes the figures.

use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};

use super::design::{ParamData, PointBasis, Structure};
use super::solver::{levenberg_marquardt, scatter_scale2, weighted, Weighted};
use super::synth::{generate, trends, Design};
use super::{param_data, regress};
use crate::fit::fitting::solver::{minimize, Evaluation, LeastSquaresModel, SolveOptions};

/// `½ Σ_s W_s (ȳ_s − μ_s(θ))² + ½ |c + Pθ|²` in the scaled parameters `z = D θ` (`D` the
/// root of the Gauss–Newton diagonal at the start, as Marquardt's damping scales), for
/// argmin: cost, gradient and Gauss–Newton Hessian in one pass.
struct RegressionProblem<'a> {
    st: &'a Structure,
    prior: &'a (DVector<f64>, DMatrix<f64>),
    points: &'a [PointBasis],
    wd: &'a Weighted,
    skip: Option<usize>,
    d: DVector<f64>,
}

impl RegressionProblem<'_> {
    /// Cost, gradient and Hessian in θ.
    fn evaluate_theta(&self, theta: &[f64]) -> Option<(f64, DVector<f64>, DMatrix<f64>)> {
        let p = theta.len();
        let mut g = vec![0.0; p];
        let mut cost = 0.0;
        let mut grad = DVector::zeros(p);
        let mut h = DMatrix::zeros(p, p);
        for (i, pb) in self.points.iter().enumerate() {
            if Some(i) == self.skip {
                continue;
            }
            let r = self.st.eval(theta, pb, Some(&mut g)) - self.wd.ybar[i];
            let w = self.wd.w[i];
            cost += w * r * r;
            let gv = DVector::from_column_slice(&g);
            grad.axpy(w * r, &gv, 1.0);
            h.ger(w, &gv, &gv, 1.0);
        }
        let (pc, pm) = self.prior;
        let rp = pc + pm * DVector::from_column_slice(theta);
        cost += rp.norm_squared();
        grad += pm.transpose() * &rp;
        h += pm.transpose() * pm;
        (cost.is_finite()).then_some((0.5 * cost, grad, h))
    }

    fn theta(&self, z: &DVector<f64>) -> Vec<f64> {
        z.component_div(&self.d).iter().copied().collect()
    }
}

impl LeastSquaresModel for RegressionProblem<'_> {
    fn n_params(&self) -> usize {
        self.d.len()
    }
    fn evaluate(&self, z: &DVector<f64>) -> Option<Evaluation> {
        let (cost, grad, h) = self.evaluate_theta(&self.theta(z))?;
        let dinv = self.d.map(|x| 1.0 / x);
        let hessian = DMatrix::from_diagonal(&dinv) * h * DMatrix::from_diagonal(&dinv);
        Some(Evaluation {
            cost,
            gradient: grad.component_mul(&dinv),
            hessian,
            weighted_ss: 2.0 * cost,
        })
    }
}

/// One problem solved both ways.
struct Pair {
    cost_lm: f64,
    cost_tr: f64,
    /// largest |μ_LM − μ_TR| over the settings, relative to the largest |ȳ|
    mu_diff: f64,
    iter_lm: usize,
    iter_tr: usize,
    time_lm: Duration,
    time_tr: Duration,
}

fn solve_both(
    st: &Structure,
    points: &[PointBasis],
    wd: &Weighted,
    skip: Option<usize>,
    theta0: &[f64],
    max_iter: usize,
) -> Pair {
    let prior = st.prior();
    let t = Instant::now();
    let lm = levenberg_marquardt(st, &prior, points, wd, skip, theta0, max_iter);
    let time_lm = t.elapsed();

    let t = Instant::now();
    let mut problem = RegressionProblem {
        st,
        prior: &prior,
        points,
        wd,
        skip,
        d: DVector::from_element(theta0.len(), 1.0),
    };
    let (_, _, h0) = problem.evaluate_theta(theta0).expect("a finite start");
    problem.d = h0
        .diagonal()
        .map(|x| x.max(1e-12 * h0.diagonal().max()).sqrt());
    let z0 = DVector::from_column_slice(theta0).component_mul(&problem.d);
    let opts = SolveOptions {
        max_iterations: max_iter,
        step_tolerance: 1e-10,
        cost_tolerance: 1e-12,
        initial_radius: 1.0,
    };
    let tr = minimize(&problem, z0, &opts).expect("the trust region runs");
    let time_tr = t.elapsed();
    let theta_tr = problem.theta(&tr.z);

    let cost = |theta: &[f64]| problem.evaluate_theta(theta).map_or(f64::INFINITY, |e| e.0);
    let scale = wd
        .ybar
        .iter()
        .fold(0.0f64, |m, y| m.max(y.abs()))
        .max(1e-300);
    let mu_diff = points
        .iter()
        .map(|pb| (st.eval(&lm.theta, pb, None) - st.eval(&theta_tr, pb, None)).abs() / scale)
        .fold(0.0, f64::max);
    Pair {
        cost_lm: cost(&lm.theta),
        cost_tr: cost(&theta_tr),
        mu_diff,
        iter_lm: lm.iterations,
        iter_tr: tr.iterations,
        time_lm,
        time_tr,
    }
}

/// The chosen structure of every parameter with the final fit's weights.
fn problems() -> Vec<(String, Structure, ParamData, Weighted, Vec<f64>)> {
    let study = generate(&Design::sample(), &trends(), 20_251);
    let model = regress(&study).expect("the synthetic study regresses");
    model
        .models
        .iter()
        .map(|pm| {
            let data = param_data(&study, &pm.effect, &pm.param);
            let st = pm.structure.clone();
            let pts = st.points(&data);
            let mu: Vec<f64> = pts.iter().map(|pb| st.eval(&pm.theta, pb, None)).collect();
            let wd = weighted(&data, pm.kappa, &scatter_scale2(&data, &mu, &pm.theta));
            (
                format!("{}.{}", pm.effect, pm.param),
                st,
                data,
                wd,
                pm.theta.clone(),
            )
        })
        .collect()
}

#[test]
fn levenberg_marquardt_and_argmins_trust_region_reach_the_same_optimum() {
    let mut totals = [[0usize; 2]; 2];
    let mut counts_of = [0usize; 2];
    let mut times = [[Duration::ZERO; 2]; 2];
    eprintln!(
        "parameter              start  LM it  TR it  LM cost        TR cost        max |Δμ|/|ȳ|"
    );
    for (name, st, data, wd, theta_full) in problems() {
        let pts = st.points(&data);
        let mut runs = vec![(
            "cold",
            solve_both(&st, &pts, &wd, None, &st.initial_theta(&data), 200),
        )];
        // the cross-validation folds of materials with more than one setting
        let counts = data.material_counts();
        for s in (0..pts.len()).filter(|&s| counts[data.settings[s].material] >= 2) {
            runs.push(("fold", solve_both(&st, &pts, &wd, Some(s), &theta_full, 60)));
        }
        for (kind, r) in &runs {
            let k = usize::from(*kind == "fold");
            counts_of[k] += 1;
            totals[k][0] += r.iter_lm;
            totals[k][1] += r.iter_tr;
            times[k][0] += r.time_lm;
            times[k][1] += r.time_tr;
            // the same optimum: costs within 1e-8 relative, predictions within 1e-5 of the
            // data's scale
            let rel = (r.cost_lm - r.cost_tr).abs() / r.cost_lm.max(1e-300);
            assert!(
                rel < 1e-8 && r.mu_diff < 1e-5,
                "{name} ({kind}): LM cost {:.12e}, TR cost {:.12e} (rel {rel:.1e}), max Δμ {:.1e}",
                r.cost_lm,
                r.cost_tr,
                r.mu_diff
            );
        }
        let (_, r) = &runs[0];
        eprintln!(
            "{name:<22} cold   {:>5}  {:>5}  {:.8e}  {:.8e}  {:.1e}",
            r.iter_lm, r.iter_tr, r.cost_lm, r.cost_tr, r.mu_diff
        );
    }
    for (k, kind) in ["cold starts", "cross-validation folds"].iter().enumerate() {
        eprintln!(
            "{} {kind}: iterations LM {} TR {}; time LM {:.1} ms TR {:.1} ms (TR/LM {:.2})",
            counts_of[k],
            totals[k][0],
            totals[k][1],
            times[k][0].as_secs_f64() * 1e3,
            times[k][1].as_secs_f64() * 1e3,
            times[k][1].as_secs_f64() / times[k][0].as_secs_f64().max(1e-12)
        );
    }
}
