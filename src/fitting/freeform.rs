//! Stage 9 of the fit, when `freeform` is asked for: the net fitted to what the effects
//! leave ([`crate::freeform`]), alternated with the effects to a joint fixed point (CAD
//! frame, mm).
//!
//! A round fits a net increment to the residual of the present model (effects + net), its
//! prediction W-orthogonal to every effect parameter's and pose's direction, and then
//! refits the effects and poses on every point with the net in place as a fixed field.
//! Why rounds: fitted first, the effects see the out-of-family field, and it leaks into
//! them through everything that is not a plain linear projection — the robust weights and
//! the correspondence gate cut the points where that field is large (a twisted bar's
//! corners), and the views see the part unevenly. With the net in place those points come
//! back and the weights even out; the effects then see only what they can describe, and
//! the next increment takes what is left. Rounds stop when no effect parameter moves by
//! more than a tenth of its fit tolerance, or after [`MAX_ROUNDS`].

use super::condition::ConditionedView;
use super::engine::Engine;
use super::lack_of_fit::assess_engine;
use super::solve::{self, LastSolve};
use super::FitError;
use crate::effects::{EffectInstance, ParamKind};
use crate::ffd::Ffd;
use crate::freeform::{fit_freeform, FreeformFit};
use crate::geometry::{Cuboid, Vector3};
use crate::lack_of_fit::AfterRecord;

/// Most rounds of net increment and effect refit.
pub const MAX_ROUNDS: usize = 4;

/// What the stage leaves: the nets (one per freeform cuboid, in order; also the last of the
/// engine's effects), the test after them, and the last solve.
pub(super) struct NetStage {
    pub(super) nets: Vec<FreeformFit>,
    pub(super) after: Option<AfterRecord>,
    pub(super) last: LastSolve,
    pub(super) rounds: usize,
}

/// `a + b` on the same lattice.
fn add_nets(a: &Ffd, b: &Ffd) -> Result<Ffd, FitError> {
    let d: Vec<Vector3> = a
        .displacements()
        .iter()
        .zip(b.displacements())
        .map(|(x, y)| x + y)
        .collect();
    Ok(Ffd::new(*a.cuboid(), a.bases().clone(), d)?)
}

/// Rounds of net increments and effect refits (module doc) for nets on `cuboids`. The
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
            let a = assess_engine(eng, bounds, sigma)
                .map_err(|e| FitError::Solver(format!("freeform: {e}")))?;
            let parametric: Vec<EffectInstance> = eng.effects[..n_effects].to_vec();
            let inc = fit_freeform(&a, cuboid, &parametric, eng.views.len(), eng.pivot)
                .map_err(|e| FitError::Solver(e.to_string()))?;
            let merged = match &fits[k] {
                None => inc,
                Some(old) => {
                    let ffd = add_nets(old.instance.ffd(), inc.instance.ffd())?;
                    let instance = EffectInstance::with_net(
                        old.instance.effect(),
                        *cuboid,
                        old.instance.frame(),
                        old.instance.margin(),
                        ffd,
                    )?;
                    FreeformFit {
                        instance,
                        rms_before: old.rms_before,
                        max_displacement: 0.0,
                        ..inc
                    }
                }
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
        if moved < 0.1 {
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
    let after = assess_engine(eng, bounds, sigma).ok().map(|a| {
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
