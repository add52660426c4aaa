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

    /// The correspondences within `gate` at the engine's edge margin: `reuse` narrowed where
    /// it covers them (the set an outer iteration found at the present state), else a pass.
    pub(super) fn narrowed(&self, reuse: Option<CorrSet>, gate: f64) -> CorrSet {
        let margin = self.edge_margin;
        match reuse {
            Some(mut cs) if cs.covers(gate, margin) => {
                cs.restrict(gate, margin);
                cs
            }
            _ => self.correspondences(gate),
        }
    }

    /// One outer iteration: correspondences (`reuse` narrowed, when it holds those of the
    /// present state at a gate at least as wide), then the trust-region solve at fixed ones.
    /// The step is taken only if it lowers the robust cost measured on fresh
    /// correspondences (same gate, edge margin and Huber threshold); else the state is kept
    /// and half the step is tried, then a quarter ([`DAMPED_TRIES`]); a refused step that
    /// moves the part by less than [`REFUSED_NEGLIGIBLE`] is the convergence it looks like,
    /// and is not damped.
    pub(super) fn outer(
        &mut self,
        gate: f64,
        inner: usize,
        reuse: Option<CorrSet>,
    ) -> Result<Outer, FitError> {
        let t_start = std::time::Instant::now();
        let margin = self.edge_margin;
        let floor = margin.min(EDGE_FLOOR);
        let mut cs = match reuse {
            Some(s) if s.covers(gate, margin) => s,
            _ => self.correspondences_at(gate, floor),
        };
        cs.restrict(gate, margin);
        let t_corr = t_start.elapsed().as_secs_f64();
        let huber = self.huber_k * cs.sigma;
        let before = cs.robust_cost(gate, margin, huber);
        let layout = self.layout();
        let m = JointModel {
            corr: &cs.corr,
            layout: &layout,
            effects: &self.effects,
            pivot: self.pivot,
            huber,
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
        let per_point = cs.corr.len().max(1) as f64;
        let kept = (self.poses.clone(), self.effects.clone());
        for attempt in 0..=DAMPED_TRIES {
            let z = &rep.z * 0.5f64.powi(attempt as i32);
            let motion = self.commit(&layout, &z)?;
            let next = self.correspondences_at(gate, floor);
            let after = next.robust_cost(gate, margin, huber);
            let accepted = after <= before;
            tracing::debug!(
                corr_s = t_corr,
                total_s = t_start.elapsed().as_secs_f64(),
                n = cs.corr.len(),
                gate,
                sigma = cs.sigma,
                cost = rep.evaluation.cost / per_point,
                robust_before = before,
                robust_after = after,
                accepted,
                attempt,
                motion,
                termination = ?rep.termination,
                it = rep.iterations,
                params = %self.params_text(),
                "outer iteration"
            );
            if accepted {
                return Ok(Outer {
                    motion,
                    cost: rep.evaluation.cost / per_point,
                    termination: rep.termination,
                    cs,
                    next: Some(next),
                    accepted,
                });
            }
            (self.poses, self.effects) = kept.clone();
            if motion < REFUSED_NEGLIGIBLE {
                break;
            }
        }
        let cost = cs
            .abs_r
            .iter()
            .map(|r| model::huber(*r, huber).0)
            .sum::<f64>()
            / per_point;
        Ok(Outer {
            motion: 0.0,
            cost,
            termination: rep.termination,
            cs,
            next: None,
            accepted: false,
        })
    }

    /// The effects and their parameters, for the debug events.
    fn params_text(&self) -> String {
        self.effects
            .iter()
            .map(|e| format!("{}{:?}", e.effect().name(), e.params()))
            .collect::<Vec<_>>()
            .join(" ")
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
        let mut reuse = None;
        for it in 0..max {
            let out = self.outer(gate, 8, reuse.take())?;
            let previous = last.1;
            let sigma = out.cs.sigma;
            last = (it + 1, out.cost, out.termination, sigma);
            let new_gate = (6.0 * sigma).max(if it < 3 { 0.5 } else { 0.1 }).min(gate);
            let margin = (5.0 * sigma).clamp(0.05, 0.3);
            // converged: the part no longer moves, or it drifts along a valley in which the
            // cost (at an unchanged gate) no longer falls; or no step lowers the cost and
            // the next iteration would be this one again
            let stalled = new_gate == gate && (previous - out.cost).abs() <= 1e-6 * out.cost;
            let refused = !out.accepted && new_gate == gate && margin == self.edge_margin;
            gate = new_gate;
            self.edge_margin = margin;
            let moved = out.motion;
            reuse = Some(out.into_reuse());
            if ((moved < tol || stalled) && it >= 2) || refused {
                break;
            }
        }
        Ok(last)
    }
}

/// A refused outer step is tried again at half its length, at most this many times.
const DAMPED_TRIES: usize = 2;
/// A refused step that moves the part by less than this (mm) is not tried again.
const REFUSED_NEGLIGIBLE: f64 = 1e-3;
/// The edge margin down to which an outer iteration keeps the correspondences of the state
/// it leaves (mm): the smallest the schedule uses, so that the next iteration narrows them.
const EDGE_FLOOR: f64 = 0.05;

/// What one outer iteration did.
pub(super) struct Outer {
    /// Largest motion of the part (mm); 0 when no step lowered the cost.
    pub(super) motion: f64,
    /// The inner solve's cost per correspondence at fixed correspondences.
    pub(super) cost: f64,
    pub(super) termination: Termination,
    /// The correspondences the step was solved on (those of the state before it).
    pub(super) cs: CorrSet,
    /// Those of the state after the step, within the same gate down to the floor margin;
    /// None when the step was refused (the state is that of `cs`).
    pub(super) next: Option<CorrSet>,
    pub(super) accepted: bool,
}

impl Outer {
    /// The correspondences of the state the iteration leaves, for the next one.
    pub(super) fn into_reuse(self) -> CorrSet {
        self.next.unwrap_or(self.cs)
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
    /// The correspondences of the final state (at the gate and the engine's edge margin),
    /// from which the observability stage starts instead of a pass of its own.
    pub(super) current: Option<CorrSet>,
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
    eng.weights = views.iter().map(|v| v.weights.clone()).collect();
    eng.edge_margin = (5.0 * sigma).clamp(0.05, 0.3);
    let gate = gate_for(sigma);
    let mut last = LastSolve {
        termination: Termination::MaxIterations,
        outer_iterations: 0,
        gate,
        current: None,
    };
    let mut reuse = None;
    for k in 0..final_outer {
        let out = eng.outer(gate, if k == 0 { 4 } else { 2 }, reuse.take())?;
        last.termination = out.termination;
        last.outer_iterations += 1;
        let (motion, accepted) = (out.motion, out.accepted);
        reuse = Some(out.into_reuse());
        if motion < 1e-4 || !accepted {
            break;
        }
    }
    last.current = Some(eng.narrowed(reuse, gate));
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::{Isometry3, Point3, Vector3};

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
            weights: None,
            initial: None,
            left_out: vec![],
            table_normal: None,
            touching: None,
        }];
        let last = on_every_point(&mut eng, &cv, sigma, 3).unwrap();
        assert!(last.outer_iterations >= 1 && last.outer_iterations <= 3);
        assert_eq!(last.gate, gate_for(sigma));
        assert_eq!(gate_for(0.001), 0.05);
        assert_eq!(gate_for(0.02), 0.12);
    }

    /// Every outer step taken lowers the robust cost on fresh correspondences (same gate,
    /// edge margin and Huber threshold, measured here by a pass of its own); a refused one
    /// leaves the poses and effects bit for bit as they were. The curled bar, noisy, from the
    /// flat start and a pose 0.2 mm off, to convergence and on: close to the optimum the
    /// fresh correspondences turn some steps down.
    #[test]
    fn outer_steps_never_raise_the_fresh_robust_cost() {
        let c = bar();
        let truth = [instance("curling", &c, &[25.0, 0.4, 0.25])];
        let mut pts = face_points(&c, &[0, 1, 2, 3, 4, 5], 0.5, &truth, 0.03, 31);
        // 2 % outliers within 1 mm of the bar (a fixed pattern)
        let n = pts.len();
        for k in (0..n).step_by(50) {
            let t = k as f64 / n as f64;
            pts[k] = Point3::new(
                -1.0 + 97.0 * t,
                -1.0 + 22.0 * (37.0 * t).fract(),
                -1.0 + 10.0 * (71.0 * t).fract(),
            );
        }
        let off = Isometry3::new(Vector3::new(0.1, -0.1, 0.15), Vector3::new(0.0, 0.001, 0.0));
        let start = instance("curling", &c, &[0.29 * 95.0, 0.0, 0.0]);
        let mut eng = engine(&c, vec![start], pts, off);
        let (mut taken, mut refused) = (0, 0);
        let mut gate = 2.0;
        let mut reuse = None;
        for _ in 0..40 {
            let margin = eng.edge_margin;
            let fresh = |e: &Engine, k: f64| {
                e.correspondences_at(gate, margin)
                    .robust_cost(gate, margin, k)
            };
            let state = (eng.poses.clone(), eng.effects.clone());
            let k = eng.huber_k * eng.correspondences_at(gate, margin).sigma;
            let before = fresh(&eng, k);
            let out = eng.outer(gate, 8, reuse.take()).unwrap();
            let after = fresh(&eng, k);
            if out.accepted {
                taken += 1;
                assert!(after <= before, "{before} → {after}");
            } else {
                refused += 1;
                assert_eq!(eng.poses, state.0);
                for (a, b) in eng.effects.iter().zip(&state.1) {
                    assert_eq!(a.params(), b.params());
                }
                assert_eq!(out.motion, 0.0);
            }
            gate = (6.0 * out.cs.sigma).max(0.1).min(gate);
            eng.edge_margin = (5.0 * out.cs.sigma).clamp(0.05, 0.3);
            reuse = Some(out.into_reuse());
        }
        assert!(taken >= 3, "taken {taken}, refused {refused}");
    }

    /// A step that does not lower the cost the iteration starts from is refused and the
    /// state kept: handed the correspondences of the converged state while its pose lies
    /// 0.1 mm off, the iteration measures its start by them (a cost the off pose cannot
    /// reach) and refuses whatever it finds; given none, it takes the step back.
    #[test]
    fn a_step_that_does_not_lower_the_cost_is_refused() {
        let c = bar();
        let truth = [instance("curling", &c, &[25.0, 0.4, 0.25])];
        let pts = face_points(&c, &[0, 1, 2, 3, 4, 5], 0.5, &truth, 0.01, 32);
        let mut eng = engine(&c, truth.to_vec(), pts, Isometry3::identity());
        let good = eng.correspondences_at(0.5, eng.edge_margin);
        let off = Isometry3::new(Vector3::new(0.0, 0.0, 0.1), Vector3::zeros());
        eng.poses[0] = off;
        let out = eng.outer(0.5, 8, Some(good)).unwrap();
        assert!(!out.accepted && out.motion == 0.0 && out.next.is_none());
        assert_eq!(eng.poses[0], off);
        assert_eq!(eng.effects[0].params(), truth[0].params());
        let out = eng.outer(0.5, 8, None).unwrap();
        assert!(out.accepted && out.motion > 0.05, "{}", out.motion);
        let dz = (eng.poses[0] * Point3::new(47.5, 10.0, 4.0)).z - 4.0;
        assert!(dz.abs() < 0.01, "{dz}");
    }
}
