//! Stage 9 of the fit, when `freeform` is asked for: the net fitted to what the effects
//! leave ([`crate::freeform`]), alternated with the effects to a joint fixed point (CAD
//! frame, mm).
//!
//! A round fits the net afresh to what the effects alone leave at their present values
//! (the residual of the whole model plus the present net's prediction), its prediction
//! W-orthogonal to every effect parameter's and pose's direction, with Huber weights from
//! the residual of the whole model; then it refits the effects and poses on every point with
//! the net in place as a fixed field.
//!
//! Why rounds, and why afresh: fitted first, the effects see the out-of-family field, and
//! it leaks into them through what is not a plain linear projection — the correspondence
//! gate and the robust weights cut the points where that field is large (a twisted bar's
//! corners, up one side and down the other), and the fit settles where the points it keeps
//! agree with it. A net fitted to that residual, orthogonal to the effects in that same
//! biased metric, holds the leak too, and refitting the effects against it keeps them where
//! they are. In the next round every point is back and the weights are even (the whole
//! model fits); fitted afresh and orthogonal to the effects in *that* metric, the net keeps
//! only the out-of-family part, and the refit effects return to what they alone describe.
//! Rounds stop when, after the second, no effect parameter moves by more than a tenth of its
//! fit tolerance, or after [`MAX_ROUNDS`].

use super::condition::ConditionedView;
use super::engine::Engine;
use super::lack_of_fit::assess_engine;
use super::solve::{self, LastSolve};
use super::FitError;
use crate::effects::{EffectInstance, ParamKind};
use crate::freeform::{fit_freeform, FreeformFit};
use crate::geometry::Cuboid;
use crate::lack_of_fit::AfterRecord;

/// Most rounds of net fit and effect refit.
pub const MAX_ROUNDS: usize = 4;

/// The correspondence gate of the net's points, mm, where the fit's is narrower: out-of-family
/// fields of a few tenths of a mm are seen whole (the simulator's outliers lie farther out;
/// those within are down-weighted by the net's Huber weights).
pub const NET_GATE: f64 = 0.5;

/// What the stage leaves: the nets (one per freeform cuboid, in order; also the last of the
/// engine's effects), the test after them, and the last solve.
pub(super) struct NetStage {
    pub(super) nets: Vec<FreeformFit>,
    pub(super) after: Option<AfterRecord>,
    pub(super) last: LastSolve,
    pub(super) rounds: usize,
}

/// Rounds of net fits and effect refits (module doc) for nets on `cuboids`. The
/// engine holds every point of `views` and the fitted effects; on return the nets are the
/// last of its effects, frozen (no parameters).
pub(super) fn fit_nets(
    eng: &mut Engine,
    views: &[ConditionedView],
    bounds: &Cuboid,
    cuboids: &[Cuboid],
    sigma: f64,
    final_outer: usize,
) -> Result<NetStage, FitError> {
    let n_effects = eng.effects.len();
    let mut fits: Vec<Option<FreeformFit>> = vec![None; cuboids.len()];
    let mut last = None;
    let mut rounds = 0;
    for _ in 0..MAX_ROUNDS {
        rounds += 1;
        let before: Vec<Vec<f64>> = eng.effects[..n_effects]
            .iter()
            .map(|e| e.params().to_vec())
            .collect();
        for (k, cuboid) in cuboids.iter().enumerate() {
            let a = assess_engine(eng, bounds, sigma, NET_GATE)
                .map_err(|e| FitError::Solver(format!("freeform: {e}")))?;
            let parametric: Vec<EffectInstance> = eng.effects[..n_effects].to_vec();
            let present = eng.effects.get(n_effects + k).cloned();
            let fitted = fit_freeform(
                &a,
                cuboid,
                &parametric,
                eng.views.len(),
                eng.pivot,
                present.as_ref(),
            )
            .map_err(|e| FitError::Solver(e.to_string()))?;
            let merged = match &fits[k] {
                // the residual of the effects alone before any net: the first round's
                None => fitted,
                Some(old) => FreeformFit {
                    rms_before: old.rms_before,
                    ..fitted
                },
            };
            let slot = n_effects + k;
            if eng.effects.len() > slot {
                eng.effects[slot] = merged.instance.clone();
            } else {
                eng.effects.push(merged.instance.clone());
                eng.free.push(vec![]);
            }
            fits[k] = Some(merged);
        }
        last = Some(solve::on_every_point(eng, views, sigma, final_outer)?);
        let moved = eng.effects[..n_effects]
            .iter()
            .zip(&before)
            .flat_map(|(e, b)| {
                e.params()
                    .iter()
                    .zip(b)
                    .zip(e.effect().params())
                    .map(|((x, y), spec)| (x - y).abs() / tolerance(spec.kind))
            })
            .fold(0.0, f64::max);
        if rounds > 1 && moved < 0.1 {
            break;
        }
    }
    let mut nets: Vec<FreeformFit> = fits.into_iter().flatten().collect();
    for ff in &mut nets {
        ff.max_displacement = ff
            .instance
            .ffd()
            .displacements()
            .iter()
            .map(|d| d.norm())
            .fold(0.0, f64::max);
    }
    // the test once more, on the residual of the whole model
    let after = assess_engine(eng, bounds, sigma, 0.0).ok().map(|a| {
        for ff in &mut nets {
            ff.rms_after = a.lack_of_fit.rms_mm;
        }
        AfterRecord {
            significant: a.lack_of_fit.significant,
            rms_mm: a.lack_of_fit.rms_mm,
            structured_rms_mm: a.lack_of_fit.structured_rms_mm,
            z: a.lack_of_fit.test.z,
        }
    });
    Ok(NetStage {
        nets,
        after,
        last: last.ok_or_else(|| FitError::Solver("freeform: no round".into()))?,
        rounds,
    })
}

/// The fit tolerance of a parameter of this kind (issue 3): heights 0.005 mm, break-points
/// 0.3 mm, ratios 0.05, strains 0.0002.
fn tolerance(kind: ParamKind) -> f64 {
    match kind {
        ParamKind::Amplitude => 0.005,
        ParamKind::Breakpoint => 0.3,
        ParamKind::BreakpointRatio => 0.05,
        ParamKind::Strain => 0.0002,
    }
}
