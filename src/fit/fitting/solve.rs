//! The joint solve (CAD frame, mm): outer iterations — correspondences recomputed, then
//! argmin's trust region minimises the Huber cost at fixed correspondences
//! ([`super::solver`]) — until the part stops moving; first on the subsample to convergence,
//! then a few on every point.

use nalgebra::DVector;

use super::condition::ConditionedView;
use super::engine::{CorrSet, Engine};
use super::model::{self, apply, JointModel, Layout};
use super::solver::{minimize, SolveOptions, Termination};
use super::FitError;
use crate::fit::registration::increment;

impl Engine<'_> {
    /// Folds a solved increment into the poses and effects.
    pub(super) fn commit(&mut self, layout: &Layout, z: &DVector<f64>) -> Result<f64, FitError> {
        let applied = apply(layout, &self.effects, z)
            .ok_or_else(|| FitError::Solver("solution outside the valid ranges".into()))?;
        let mut motion: f64 = 0.0;
        for v in 0..self.views.len() {
            let omega = applied.rotations[v].scaled_axis();
            let inc = increment(&self.pivot, &omega, &applied.shifts[v]);
            motion = motion.max(omega.norm() * self.radius + applied.shifts[v].norm());
            self.poses[v] = inc * self.poses[v];
        }
        self.effects = applied.effects;
        let step: f64 = layout
            .slots
            .iter()
            .enumerate()
            .filter(|(_, s)| matches!(s, model::Slot::Effect { .. }))
            .map(|(i, _)| z[i].abs())
            .fold(0.0, f64::max);
        Ok(motion.max(0.01 * step))
    }

    /// One outer iteration: correspondences, then the trust-region solve at fixed ones.
    pub(super) fn outer(
        &mut self,
        gate: f64,
        inner: usize,
    ) -> Result<(f64, f64, Termination, CorrSet), FitError> {
        let t_start = std::time::Instant::now();
        let cs = self.correspondences(gate);
        let t_corr = t_start.elapsed().as_secs_f64();
        let layout = self.layout();
        let m = JointModel {
            corr: &cs.corr,
            layout: &layout,
            effects: &self.effects,
            pivot: self.pivot,
            huber: self.huber_k * cs.sigma,
        };
        let rep = minimize(
            &m,
            DVector::zeros(layout.len()),
            &SolveOptions {
                max_iterations: inner,
                ..Default::default()
            },
        )
        .map_err(|e| FitError::Solver(e.to_string()))?;
        let cost = rep.evaluation.cost / cs.corr.len().max(1) as f64;
        let motion = self.commit(&layout, &rep.z)?;
        tracing::debug!(
            corr_s = t_corr,
            total_s = t_start.elapsed().as_secs_f64(),
            n = cs.corr.len(),
            gate,
            sigma = cs.sigma,
            cost,
            motion,
            termination = ?rep.termination,
            it = rep.iterations,
            params = %self
                .effects
                .iter()
                .map(|e| format!("{}{:?}", e.effect().name(), e.params()))
                .collect::<Vec<_>>()
                .join(" "),
            "outer iteration"
        );
        Ok((motion, cost, rep.termination, cs))
    }

    /// Outer iterations until the motion is below `tol` (mm) or `max` iterations. Returns
    /// the iterations, the cost per point, why the last inner solve stopped and the robust
    /// residual scale σ̂ (mm).
    pub(super) fn run(
        &mut self,
        max: usize,
        tol: f64,
    ) -> Result<(usize, f64, Termination, f64), FitError> {
        let mut gate = 2.0;
        let mut last = (0, f64::INFINITY, Termination::MaxIterations, f64::NAN);
        for it in 0..max {
            let (motion, cost, term, cs) = self.outer(gate, 8)?;
            let previous = last.1;
            last = (it + 1, cost, term, cs.sigma);
            let new_gate = (6.0 * cs.sigma)
                .max(if it < 3 { 0.5 } else { 0.1 })
                .min(gate);
            self.edge_margin = (5.0 * cs.sigma).clamp(0.05, 0.3);
            // converged: the part no longer moves, or it drifts along a valley in which the
            // cost (at an unchanged gate) no longer falls
            let stalled = new_gate == gate && (previous - cost).abs() <= 1e-6 * cost;
            gate = new_gate;
            if (motion < tol || stalled) && it >= 2 {
                break;
            }
        }
        Ok(last)
    }
}

/// The correspondence gate after convergence at residual scale `sigma` (mm).
pub(super) fn gate_for(sigma: f64) -> f64 {
    (6.0 * sigma).max(0.05)
}

/// Outer iterations to convergence (at most `max_outer`); the robust residual scale σ̂ (mm).
pub(super) fn converge(eng: &mut Engine, max_outer: usize) -> Result<f64, FitError> {
    Ok(eng.run(max_outer, 2e-5)?.3)
}

/// What the outer iterations on every point leave.
pub(super) struct LastSolve {
    pub(super) termination: Termination,
    pub(super) outer_iterations: usize,
    /// The correspondence gate (mm).
    pub(super) gate: f64,
    /// The correspondences of an outer iteration that did not move anything: those of the
    /// final state, from which the observability stage starts instead of a pass of its own.
    pub(super) unmoved: Option<CorrSet>,
}

/// Up to `final_outer` outer iterations on every point of `views`, at the gate and edge
/// margin of the subsample's residual scale `sigma`.
pub(super) fn on_every_point(
    eng: &mut Engine,
    views: &[ConditionedView],
    sigma: f64,
    final_outer: usize,
) -> Result<LastSolve, FitError> {
    eng.views = views.iter().map(|v| v.points.clone()).collect();
    eng.edge_margin = (5.0 * sigma).clamp(0.05, 0.3);
    let gate = gate_for(sigma);
    let mut last = LastSolve {
        termination: Termination::MaxIterations,
        outer_iterations: 0,
        gate,
        unmoved: None,
    };
    for k in 0..final_outer {
        let (motion, _, term, cs) = eng.outer(gate, if k == 0 { 4 } else { 2 })?;
        last.termination = term;
        last.outer_iterations += 1;
        if motion == 0.0 {
            last.unmoved = Some(cs);
        }
        if motion < 1e-4 {
            break;
        }
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::{Isometry3, Vector3};

    /// A planted curl and a planted pose, without noise, are recovered by the outer
    /// iterations from the flat start at the identity pose.
    #[test]
    fn outer_iterations_recover_a_planted_pose_and_curl() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let warped = face_points(
            &c,
            &[0, 1, 2, 3, 4, 5],
            0.5,
            &[instance("curling", &c, &truth)],
            0.0,
            3,
        );
        let scan_to_cad = Isometry3::new(
            Vector3::new(0.05, -0.03, 0.08),
            Vector3::new(0.002, -0.001, 0.003),
        );
        let scan: Vec<_> = warped.iter().map(|p| scan_to_cad.inverse() * p).collect();
        let mut eng = engine(
            &c,
            vec![instance("curling", &c, &[0.29 * 95.0, 0.0, 0.0])],
            scan,
            Isometry3::identity(),
        );
        let sigma = converge(&mut eng, 25).unwrap();
        let p = eng.effects[0].params();
        for (got, want) in p.iter().zip(truth) {
            assert!(
                (got - want).abs() < 2e-3 * want.max(1.0),
                "{p:?} vs {truth:?}"
            );
        }
        for corner in c.corners() {
            let e = (eng.poses[0] * (scan_to_cad.inverse() * corner) - corner).norm();
            assert!(e < 1e-3, "corner error {e} mm");
        }
        assert!(sigma < 1e-3, "{sigma}");
        // on every point: nothing moves any more
        let cv = vec![super::super::condition::ConditionedView {
            name: "v".into(),
            points: eng.views[0].clone(),
            initial: None,
            left_out: vec![],
            table_normal: None,
        }];
        let last = on_every_point(&mut eng, &cv, sigma, 3).unwrap();
        assert!(last.outer_iterations >= 1 && last.outer_iterations <= 3);
        assert_eq!(last.gate, gate_for(sigma));
        assert_eq!(gate_for(0.001), 0.05);
        assert_eq!(gate_for(0.02), 0.12);
    }
}
