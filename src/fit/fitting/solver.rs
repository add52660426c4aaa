//! The nonlinear least-squares solver: a trust-region method (argmin's `TrustRegion` with
//! Steihaug's subproblem) on the Gauss–Newton model of a robust cost.
//!
//! The model (see [`LeastSquaresModel`]) hands over, in one pass over the data, the robust
//! cost `Σ ρ(r_i)`, its gradient `Σ ψ(r_i) ∇r_i` and the Gauss–Newton Hessian
//! `Σ w_i ∇r_i ∇r_iᵀ` (IRLS weights `w = ψ(r)/r`). With that Hessian the trust-region step is
//! a Levenberg–Marquardt step with an adaptive radius. Infeasible parameters (outside an
//! effect's valid range) have infinite cost, so the step is refused and the radius shrinks:
//! bounds are honoured without a special solver. argmin owns the iteration; this module only
//! restarts it one iteration at a time (keeping the solver's radius) to stop on the step size
//! and the relative decrease of the cost, and to report why it stopped.

use std::cell::RefCell;

use argmin::core::{CostFunction, Executor, Gradient, Hessian, State};
use argmin::solver::trustregion::{Steihaug, TrustRegion};
use nalgebra::{DMatrix, DVector};

/// Cost, gradient and Gauss–Newton Hessian of a model at one parameter vector.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub cost: f64,
    pub gradient: DVector<f64>,
    pub hessian: DMatrix<f64>,
    /// `Σ w_i r_i²` with the robust weights `w_i = ψ(r_i)/r_i` (the residual variance's
    /// numerator); models without weights give `2·cost`.
    pub weighted_ss: f64,
}

/// A least-squares model in well-scaled parameters `z` (each of order 1 per typical step).
pub trait LeastSquaresModel {
    fn n_params(&self) -> usize;
    /// `None` where `z` is infeasible.
    fn evaluate(&self, z: &DVector<f64>) -> Option<Evaluation>;
}

/// Why the solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The step fell below the step tolerance.
    StepTolerance,
    /// The relative decrease of the cost fell below the cost tolerance.
    CostTolerance,
    /// The trust region shrank to nothing: no feasible step decreases the cost.
    TrustRegionCollapsed,
    MaxIterations,
}

#[derive(Clone, Debug)]
pub struct SolveOptions {
    pub max_iterations: usize,
    /// Stop when the accepted step is shorter than this (in scaled units).
    pub step_tolerance: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub cost_tolerance: f64,
    pub initial_radius: f64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            max_iterations: 30,
            step_tolerance: 1e-6,
            cost_tolerance: 1e-8,
            initial_radius: 1.0,
        }
    }
}

#[derive(Clone, Debug)]
pub struct SolveReport {
    pub z: DVector<f64>,
    pub evaluation: Evaluation,
    pub iterations: usize,
    pub termination: Termination,
}

/// argmin's view of a [`LeastSquaresModel`], with a one-entry cache so that cost, gradient
/// and Hessian at one point cost one pass over the data.
struct ArgminProblem<'m, M> {
    model: &'m M,
    cache: RefCell<Option<(DVector<f64>, Option<Evaluation>)>>,
}

impl<M: LeastSquaresModel> ArgminProblem<'_, M> {
    fn eval(&self, z: &DVector<f64>) -> Option<Evaluation> {
        if let Some((cz, ev)) = self.cache.borrow().as_ref() {
            if cz == z {
                return ev.clone();
            }
        }
        let ev = self.model.evaluate(z).map(|mut e| {
            // a whisper of ridge keeps the subproblem well posed where a parameter has no
            // influence at all (the fit detects and freezes those separately)
            let n = e.hessian.nrows();
            let tr = e.hessian.trace().abs().max(1e-300);
            for i in 0..n {
                e.hessian[(i, i)] += 1e-12 * tr / n as f64;
            }
            e
        });
        *self.cache.borrow_mut() = Some((z.clone(), ev.clone()));
        ev
    }
}

impl<M: LeastSquaresModel> CostFunction for ArgminProblem<'_, M> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, z: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.eval(z).map_or(f64::INFINITY, |e| e.cost))
    }
}
impl<M: LeastSquaresModel> Gradient for ArgminProblem<'_, M> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, z: &Self::Param) -> Result<DVector<f64>, argmin::core::Error> {
        self.eval(z)
            .map(|e| e.gradient)
            .ok_or_else(|| argmin::core::Error::msg("gradient requested at an infeasible point"))
    }
}
impl<M: LeastSquaresModel> Hessian for ArgminProblem<'_, M> {
    type Param = DVector<f64>;
    type Hessian = DMatrix<f64>;
    fn hessian(&self, z: &Self::Param) -> Result<DMatrix<f64>, argmin::core::Error> {
        self.eval(z)
            .map(|e| e.hessian)
            .ok_or_else(|| argmin::core::Error::msg("Hessian requested at an infeasible point"))
    }
}

/// Errors of the solver: the start is infeasible, or argmin failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    #[error("the starting parameters are infeasible")]
    InfeasibleStart,
    #[error("trust-region solver: {0}")]
    Argmin(String),
}

/// Minimises the model from `z0`.
pub fn minimize<M: LeastSquaresModel>(
    model: &M,
    z0: DVector<f64>,
    opts: &SolveOptions,
) -> Result<SolveReport, SolveError> {
    let problem = ArgminProblem {
        model,
        cache: RefCell::new(None),
    };
    let mut current = problem.eval(&z0).ok_or(SolveError::InfeasibleStart)?;
    let mut z = z0;
    if converged(&current, opts.cost_tolerance) {
        return Ok(SolveReport {
            z,
            evaluation: current,
            iterations: 0,
            termination: Termination::CostTolerance,
        });
    }
    // Steihaug's truncated conjugate gradients solve the subproblem; argmin's dogleg returns
    // a zero step when the Cauchy point coincides with the Newton point (one dominant
    // direction), which stalls the fit
    let sub: Steihaug<DVector<f64>, f64> =
        Steihaug::new().with_max_iters(4 * model.n_params() as u64 + 10);
    let mut solver = TrustRegion::new(sub)
        .with_radius(opts.initial_radius)
        .and_then(|s| s.with_max_radius(1e6))
        .map_err(|e| SolveError::Argmin(e.to_string()))?;
    let mut problem = problem;
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;
    let mut rejected_in_a_row = 0;
    while iterations < opts.max_iterations {
        iterations += 1;
        let zc = z.clone();
        let (g, h, c) = (
            current.gradient.clone(),
            current.hessian.clone(),
            current.cost,
        );
        let result = Executor::new(problem, solver)
            .configure(|s| s.param(zc).gradient(g).hessian(h).cost(c).max_iters(1))
            .ctrlc(false)
            .timer(false)
            .run()
            .map_err(|e| SolveError::Argmin(e.to_string()))?;
        let state = result.state;
        solver = result.solver;
        problem = result
            .problem
            .problem
            .ok_or_else(|| SolveError::Argmin("argmin did not hand the problem back".into()))?;
        let Some(znew) = state.get_param().cloned() else {
            return Err(SolveError::Argmin(
                "no parameters after an iteration".into(),
            ));
        };
        let step = (&znew - &z).norm();
        if step == 0.0 {
            // step refused: the radius shrank
            rejected_in_a_row += 1;
            if rejected_in_a_row >= 12 {
                termination = Termination::TrustRegionCollapsed;
                break;
            }
            continue;
        }
        rejected_in_a_row = 0;
        let Some(ev) = problem.eval(&znew) else {
            return Err(SolveError::Argmin("accepted an infeasible step".into()));
        };
        let decrease = (current.cost - ev.cost) / current.cost.abs().max(1e-300);
        z = znew;
        current = ev;
        if step < opts.step_tolerance {
            termination = Termination::StepTolerance;
            break;
        }
        if decrease.abs() < opts.cost_tolerance || converged(&current, opts.cost_tolerance) {
            termination = Termination::CostTolerance;
            break;
        }
    }
    Ok(SolveReport {
        z,
        evaluation: current,
        iterations,
        termination,
    })
}

/// Whether the Gauss–Newton model predicts no further relative decrease of the cost above
/// `tolerance`: the Newton decrement `½ gᵀH⁻¹g ≤ tolerance · |cost|`. Stopping on it saves
/// the trial evaluation that would only confirm convergence (each one a pass over all
/// points); a Hessian that is not positive definite never counts as converged.
fn converged(ev: &Evaluation, tolerance: f64) -> bool {
    let n = ev.hessian.nrows();
    if n == 0 {
        return true;
    }
    let mut h = ev.hessian.clone();
    let tr = h.trace().abs().max(1e-300) / n as f64;
    for i in 0..n {
        h[(i, i)] += 1e-12 * tr;
    }
    let Some(ch) = h.cholesky() else {
        return false;
    };
    let decrement = 0.5 * ev.gradient.dot(&ch.solve(&ev.gradient));
    decrement.is_finite() && decrement <= tolerance * ev.cost.abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares: r = (10 (y − x²), 1 − x), with a bound x ≤ 2.
    struct Rosen;
    impl LeastSquaresModel for Rosen {
        fn n_params(&self) -> usize {
            2
        }
        fn evaluate(&self, z: &DVector<f64>) -> Option<Evaluation> {
            let (x, y) = (z[0], z[1]);
            if x > 2.0 {
                return None;
            }
            let r = DVector::from_vec(vec![10.0 * (y - x * x), 1.0 - x]);
            let j = DMatrix::from_row_slice(2, 2, &[-20.0 * x, 10.0, -1.0, 0.0]);
            Some(Evaluation {
                cost: 0.5 * r.norm_squared(),
                gradient: j.transpose() * &r,
                hessian: j.transpose() * &j,
                weighted_ss: r.norm_squared(),
            })
        }
    }

    #[test]
    fn trust_region_gauss_newton_solves_rosenbrock_from_afar() {
        let rep = minimize(
            &Rosen,
            DVector::from_vec(vec![-1.2, 1.0]),
            &SolveOptions {
                max_iterations: 200,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            (rep.z[0] - 1.0).abs() < 1e-6 && (rep.z[1] - 1.0).abs() < 1e-6,
            "{:?} {:?}",
            rep.z,
            rep.termination
        );
        assert_ne!(rep.termination, Termination::MaxIterations);
    }

    #[test]
    fn infeasible_steps_are_refused() {
        // minimum of this problem without the bound would be at x = 3
        struct Bounded;
        impl LeastSquaresModel for Bounded {
            fn n_params(&self) -> usize {
                1
            }
            fn evaluate(&self, z: &DVector<f64>) -> Option<Evaluation> {
                if z[0] >= 2.0 {
                    return None;
                }
                let r = z[0] - 3.0;
                Some(Evaluation {
                    cost: 0.5 * r * r,
                    gradient: DVector::from_element(1, r),
                    hessian: DMatrix::from_element(1, 1, 1.0),
                    weighted_ss: r * r,
                })
            }
        }
        let rep = minimize(
            &Bounded,
            DVector::from_element(1, 0.0),
            &SolveOptions::default(),
        )
        .unwrap();
        assert!(rep.z[0] < 2.0 && rep.z[0] > 1.9, "{}", rep.z[0]);
        assert!(minimize(
            &Bounded,
            DVector::from_element(1, 5.0),
            &SolveOptions::default()
        )
        .is_err());
    }
}
