//! Stage 7 of the fit, when `freeform` is asked for: the net fitted to what the effects
//! leave ([`crate::fit::freeform`]), alternated with the effects to a joint fixed point (CAD
//! frame, mm).
//!
//! A round fits the net afresh to what the effects alone leave at their present values
//! (the residual of the whole model plus the present net's prediction), jointly with a
//! linearised step of the effects and poses, its prediction orthogonal to every effect
//! parameter's and the rigid directions over the part's seen nominal surface (by area), with
//! Huber weights from the residual of the whole model; then it refits the effects and poses
//! on every point with the net in place as a fixed field, within a gate set from the whole
//! model's residual (the new net in place).
//!
//! Why rounds, and why afresh: fitted first, the effects see the out-of-family field, and
//! it leaks into them through what is not a plain linear projection — the correspondence
//! gate and the robust weights cut the points where that field is large (a twisted bar's
//! corners, up one side and down the other), and the fit settles where the points it keeps
//! agree with it. A net fitted orthogonal to the effects in that biased metric would hold
//! the leak, and refitting the effects against it would keep them where they are; so would
//! the scanned points unweighted, which sample the part unevenly (on the twisted bar of
//! `tests/freeform.rs` the planted twist, orthogonal to the curl over the whole surface,
//! projects on the scanned points onto the curl's `d` by −1.0 mm and `h2` by −0.030 mm).
//! Hence the metric of the seen nominal surface for the constraint, and the joint step, which
//! gives the effects' present error to them rather than to the net. The refit, with the net in place, then sees every
//! point, and the gate and weights of the whole model's residual. Rounds stop when, after
//! the second, no effect parameter moves by more than a tenth of its fit tolerance, or
//! after [`MAX_ROUNDS`], or when new nets fit the scan worse than those they replace (the
//! whole model's robust scale up by more than 2 %): the previous state is then kept.

use super::condition::ConditionedView;
use super::engine::Engine;
use super::lack_of_fit::assess_engine;
use super::observe::Reasons;
use super::solve::{self, LastSolve};
use super::FitError;
use crate::fit::freeform::trade::{
    column_shares, trade_advice, trade_faces, trade_holds, Trade, PARAM_TRADE_SHARE,
};
use crate::fit::freeform::{fit_freeform, FreeformFit, Surface};
use crate::fit::lack_of_fit::AfterRecord;
use crate::geometry::Cuboid;
use crate::model::effects::{EffectInstance, ParamKind};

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
    surface: &Surface,
    cuboids: &[Cuboid],
    sigma: f64,
    final_outer: usize,
) -> Result<NetStage, FitError> {
    let n_effects = eng.effects.len();
    let mut fits: Vec<Option<FreeformFit>> = vec![None; cuboids.len()];
    let mut last = None;
    let mut rounds = 0;
    let mut scale = sigma;
    for _ in 0..MAX_ROUNDS {
        rounds += 1;
        let _round = tracing::debug_span!("freeform_round", round = rounds).entered();
        let before: Vec<Vec<f64>> = eng.effects[..n_effects]
            .iter()
            .map(|e| e.params().to_vec())
            .collect();
        // the present state, to go back to if the new nets fit worse
        let kept = (eng.effects.clone(), fits.clone());
        let scale_before = if rounds > 1 {
            eng.correspondences(NET_GATE).sigma
        } else {
            f64::INFINITY
        };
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
                surface,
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
        // the gate of the refit from the whole model's residual, the new net in place (not
        // from the effects alone, whose gate cut the points the net now describes)
        let scale_new = eng.correspondences(NET_GATE).sigma;
        // a round is to bring the whole model closer to the scan: new nets that fit worse
        // than those they replace (beyond 2 %, the jitter of the scale between passes) end
        // the rounds, the previous state kept (seen on a held-out camber, where the rounds
        // run away from the second on)
        if scale_new > 1.02 * scale_before {
            tracing::debug!(
                round = rounds,
                scale_before,
                scale_new,
                "the new nets fit worse: previous state kept"
            );
            (eng.effects, fits) = kept;
            rounds -= 1;
            break;
        }
        scale = scale_new;
        let solved = solve::on_every_point(eng, views, scale, final_outer)?;
        if tracing::enabled!(tracing::Level::DEBUG) {
            debug_round(eng, n_effects, rounds, scale, &solved);
        }
        last = Some(solved);
        let moved = largest_move(&eng.effects[..n_effects], &before);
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
    let after = assess_engine(eng, bounds, scale, 0.0).ok().map(|a| {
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

/// Diagnostics of a round (a debug event): the whole model's scale with the new net,
/// the refit's gate, each view's share within it, and the effect parameters.
fn debug_round(eng: &Engine, n_effects: usize, rounds: usize, scale: f64, solved: &LastSolve) {
    let cs = eng.correspondences(solved.gate);
    let within: Vec<String> = cs
        .n_points
        .iter()
        .enumerate()
        .map(|(v, n)| {
            let k = cs.corr.iter().filter(|c| c.view as usize == v).count();
            format!("{:.1} %", 100.0 * k as f64 / (*n).max(1) as f64)
        })
        .collect();
    let params: Vec<String> = eng.effects[..n_effects]
        .iter()
        .map(|e| format!("{}{:?}", e.effect().name(), e.params()))
        .collect();
    tracing::debug!(
        round = rounds,
        scale,
        gate = solved.gate,
        within = %within.join(", "),
        sigma = cs.sigma,
        params = %params.join(" "),
        "freeform round"
    );
}

/// The largest move of an effect parameter from `before`, in units of its fit tolerance.
fn largest_move(effects: &[EffectInstance], before: &[Vec<f64>]) -> f64 {
    effects
        .iter()
        .zip(before)
        .flat_map(|(e, b)| {
            e.params()
                .iter()
                .zip(b)
                .zip(e.effect().params())
                .map(|((x, y), spec)| (x - y).abs() / tolerance(spec.kind))
        })
        .fold(0.0, f64::max)
}

/// The effect parameters that trade with the net's traded directions (module doc of
/// [`crate::fit::freeform::trade`]): with the net holding something there, those whose column the
/// views' poses, the other free parameters and the traded directions leave less than
/// [`PARAM_TRADE_SHARE`] unexplained while the poses and the other parameters alone leave
/// more; their reasons (per effect of the engine and parameter), and the sentence of the mark.
pub(super) fn trade_reasons(
    eng: &Engine,
    trade: &Trade,
    sigma: f64,
    names: &[String],
) -> (Reasons, String) {
    let mut reasons: Reasons = eng
        .effects
        .iter()
        .map(|e| vec![None; e.params().len()])
        .collect();
    let p = trade.gram.nrows() - trade.traded;
    let mut cols: Vec<usize> = (0..6 * trade.views).collect();
    let mut index = Vec::new();
    let mut col = 6 * trade.views;
    for (e, inst) in eng.effects.iter().enumerate().filter(|(_, i)| !i.is_net()) {
        for m in 0..inst.params().len() {
            if eng.free[e].get(m).copied().unwrap_or(false) {
                cols.push(col);
                index.push((e, m, cols.len() - 1));
            }
            col += 1;
        }
    }
    let without = column_shares(&trade.gram, &cols);
    cols.extend(p..trade.gram.nrows());
    let with = column_shares(&trade.gram, &cols);
    let views = names.join(", ");
    let faces = trade_faces(trade).join(", ");
    let mark = format!(
        "the {} views ({views}) are posed freely, and over the points they saw their relative pose and the effects mimic {} of the net's directions (on {faces}) to within {:.1} % (RMS); the net holds {:.4} mm RMS in them: how much of it is the part's the scan cannot tell; {}",
        trade.views,
        trade.traded,
        100.0 * trade.shares.first().copied().unwrap_or(0.0),
        trade.net_rms_mm,
        trade_advice(trade)
    );
    if !trade_holds(trade, sigma) {
        return (reasons, mark);
    }
    for (e, m, k) in index {
        let spec = eng.effects[e].effect().params()[m];
        tracing::debug!(
            param = %format!("{}.{}", eng.effects[e].effect().name(), spec.name),
            without = without[k],
            with = with[k],
            "trade with the views' relative pose"
        );
        if with[k] < PARAM_TRADE_SHARE && without[k] >= PARAM_TRADE_SHARE {
            reasons[e][m] = Some(format!(
                "{}.{} is not determined by the scan: {mark} (with those directions free, the share of its effect nothing else explains falls from {:.1} % to {:.2} %)",
                eng.effects[e].effect().name(),
                spec.name,
                100.0 * without[k],
                100.0 * with[k],
            ));
        }
    }
    (reasons, mark)
}
