//! Start values of the effects (CAD frame, mm). For each point of the effects' grids of
//! break-point parameters ([`crate::model::effects::Effect::start_grid`]), the heights and depths —
//! which enter the field linearly once the break-points are fixed — and the pose corrections
//! are solved linearly: variable projection. The best few grid points start a few outer
//! iterations each (multi-start), and the best of those goes on.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::engine::Engine;
use super::model::{self, JointModel, Layout};
use super::solver;
use super::FitError;
use crate::model::effects::{EffectInstance, ParamKind};

/// The best `k` start values over the break-point grid, by the cost reduction that the
/// linear solve for heights, depths and poses predicts (variable projection).
pub(super) fn variable_projection_starts(
    base: &Engine,
    k: usize,
) -> Result<Vec<Vec<EffectInstance>>, FitError> {
    let grids: Vec<Vec<Vec<f64>>> = base
        .effects
        .iter()
        .map(|e| e.effect().start_grid(&e.local_region(), e.params()))
        .collect();
    // Cartesian product, capped
    let mut combos: Vec<Vec<usize>> = vec![vec![]];
    for g in &grids {
        let mut next = Vec::new();
        for c in &combos {
            for i in 0..g.len() {
                let mut n = c.clone();
                n.push(i);
                next.push(n);
            }
        }
        combos = next;
        if combos.len() > 400 {
            combos.truncate(400);
        }
    }
    let cs = base.correspondences(0.5);
    let mut scored: Vec<(f64, Vec<EffectInstance>)> = Vec::new();
    for combo in combos {
        let mut effects = Vec::new();
        let mut ok = true;
        for (e, i) in combo.iter().enumerate() {
            match base.effects[e].with_params(grids[e][*i].clone()) {
                Ok(inst) => effects.push(inst),
                Err(_) => ok = false,
            }
        }
        if !ok {
            continue;
        }
        let layout = Layout::new(base.views.len(), &effects, &base.free, base.radius);
        let m = JointModel {
            corr: &cs.corr,
            layout: &layout,
            effects: &effects,
            pivot: base.pivot,
            huber: base.huber_k * cs.sigma,
        };
        let Some(ev) = solver::LeastSquaresModel::evaluate(&m, &DVector::zeros(layout.len()))
        else {
            continue;
        };
        // linear slots: poses and amplitudes / strains
        let lin: Vec<usize> = (0..layout.len())
            .filter(|i| match layout.slots[*i] {
                model::Slot::Pose { .. } => true,
                model::Slot::Effect { effect, param } => matches!(
                    effects[effect].effect().params()[param].kind,
                    ParamKind::Amplitude | ParamKind::Strain
                ),
            })
            .collect();
        let n = lin.len();
        let mut a = DMatrix::from_fn(n, n, |i, j| ev.hessian[(lin[i], lin[j])]);
        for i in 0..n {
            a[(i, i)] += 1e-9 * (1.0 + a[(i, i)]);
        }
        let g = DVector::from_fn(n, |i, _| ev.gradient[lin[i]]);
        let Some(ch) = a.cholesky() else { continue };
        let step = ch.solve(&(-&g));
        let reduction = -0.5 * g.dot(&step);
        // the linear estimate of the amplitudes, moved into the valid ranges
        let mut z = DVector::zeros(layout.len());
        for (i, li) in lin.iter().enumerate() {
            z[*li] = step[i];
        }
        let mut start = Vec::new();
        for (e, inst) in effects.iter().enumerate() {
            let mut p = inst.params().to_vec();
            for (mm, idx) in layout.effect_index[e].iter().enumerate() {
                if let (Some(i), true) = (idx, lin.contains(&idx.unwrap_or(usize::MAX))) {
                    p[mm] += z[*i] * layout.scales[*i];
                }
            }
            inst.effect().clamp_start(&mut p);
            start.push(inst.with_params(p.clone()).unwrap_or_else(|_| inst.clone()));
        }
        scored.push((cs.corr.len() as f64 * 0.0 - reduction, start));
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let out: Vec<Vec<EffectInstance>> = scored.into_iter().take(k.max(1)).map(|s| s.1).collect();
    if out.is_empty() {
        return Ok(vec![base.effects.clone()]);
    }
    Ok(out)
}

/// From `base` (its views, poses and free parameters): the best of the `starts` best
/// variable-projection starts after four outer iterations each (in parallel, compared in
/// their order).
pub(super) fn multi_start<'a>(base: &Engine<'a>, starts: usize) -> Result<Engine<'a>, FitError> {
    let started: Vec<(f64, Engine)> = variable_projection_starts(base, starts)?
        .into_par_iter()
        .map(|effects| -> Result<(f64, Engine), FitError> {
            let mut eng = Engine {
                effects,
                ..base.clone()
            };
            eng.run(4, 2e-5)?;
            Ok((eng.cost(0.5), eng))
        })
        .collect::<Result<_, _>>()?;
    let mut best: Option<(f64, Engine)> = None;
    for (cost, eng) in started {
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, eng));
        }
    }
    best.map(|b| b.1)
        .ok_or_else(|| FitError::Solver("no start converged".into()))
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::Isometry3;

    /// Noise-free points of a curl whose `d` is a grid point (0.22 L): variable projection
    /// ranks that grid point first, and its linear solve gives the heights (the residual is
    /// linear in them at fixed break-points, whatever the robust weights; only points near
    /// the ends that the curl lifts past an edge are not).
    #[test]
    fn variable_projection_finds_the_planted_breakpoint_and_heights() {
        let c = bar();
        let truth = [0.22 * 95.0, 0.4, 0.25];
        let pts = face_points(
            &c,
            &[0, 1, 2, 3, 4, 5],
            0.5,
            &[instance("curling", &c, &truth)],
            0.0,
            4,
        );
        let start = instance("curling", &c, &[0.29 * 95.0, 0.0, 0.0]);
        let eng = engine(&c, vec![start], pts.clone(), Isometry3::identity());
        let starts = variable_projection_starts(&eng, 3).unwrap();
        assert_eq!(starts.len(), 3);
        let best = starts[0][0].params();
        assert_eq!(best[0], truth[0]);
        assert!((best[1] - truth[1]).abs() < 1e-4, "{best:?}");
        assert!((best[2] - truth[2]).abs() < 1e-4, "{best:?}");
        // the next best are other grid points
        assert!(starts[1..].iter().all(|s| s[0].params()[0] != truth[0]));

        // multi-start keeps the views, poses and free parameters given and converges from
        // the best start
        let eng = multi_start(&eng, 2).unwrap();
        assert_eq!(eng.free, vec![vec![true; 3]]);
        let p = eng.effects[0].params();
        assert!((p[0] - truth[0]).abs() < 1e-3, "{p:?}");
    }

    /// Trapezoid starts are moved back inside `0.01 h ≤ b ≤ 0.9 h` by the effect.
    #[test]
    fn trapezoid_starts_stay_valid() {
        let c = Cuboid::new([0.0; 3], [60.0, 30.0, 20.0]).unwrap();
        let b_true = 0.4;
        let pts = face_points(
            &c,
            &[0, 1, 2, 3, 4, 5],
            0.5,
            &[instance("trapezoid", &c, &[b_true, 8.0])],
            0.0,
            5,
        );
        let start = instance("trapezoid", &c, &[0.05 * 13.0, 13.0]);
        let eng = engine(&c, vec![start], pts, Isometry3::identity());
        for s in variable_projection_starts(&eng, 5).unwrap() {
            let p = s[0].params();
            assert!(
                p[0] >= 0.01 * p[1] - 1e-12 && p[0] <= 0.9 * p[1] + 1e-12,
                "{p:?}"
            );
        }
    }
    use crate::geometry::Cuboid;
}
