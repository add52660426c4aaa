//! The joint fit: rigid pose of every view *and* the effect parameters, by robust nonlinear
//! least squares (CAD frame, mm). A plain ICP followed by a fit of the effects biases both,
//! because the ICP tilts and shifts the part to hide its warpage; fitting them together makes
//! the numbers right.
//!
//! [`fit_effects`] is a pipeline of named stages, one module each:
//! 1. [`condition`] — input conditioning: the points of each view the fit uses, and a record
//!    of those it leaves out; a part that touches a fixture or another part is found inside
//!    their common cluster by [`touching`].
//! 2. [`coarse`] — coarse registration of each view ([`crate::fit::registration`]) and the choice
//!    among tied candidate poses, by a short joint fit of each combination; what a tie
//!    changes and how it is broken is [`tie`].
//! 3. [`start`] — start values of the effects: variable projection over the effects' grids
//!    of break-point parameters, the best few refined (multi-start), on a subsample.
//! 4. [`solve`] — the joint solve: outer iterations (correspondences, then argmin's trust
//!    region at fixed correspondences, [`solver`]) to convergence on the subsample, then a
//!    few on every point. The state they move is the [`engine`]; the residual model is
//!    [`model`].
//! 5. [`observe`] — observability: parameters the views cannot determine are frozen, `null`
//!    with the reason, and the rest refitted.
//! 6. [`lack_of_fit`] — the model check: structure in the residual beyond the scanner's
//!    noise ([`crate::fit::lack_of_fit`]), in every fit, of the effects alone.
//! 7. [`freeform`] — only when `freeform` is among the specs: the net fitted to what the
//!    effects leave, in rounds with the effects ([`crate::fit::freeform`]); observability
//!    (5) then runs again with the net in place.
//! 8. [`uncertainty`] — covariance, standard errors and correlation.
//! 9. [`outcome`] — the [`Fit`]: views, effects, figures, residual samples; and, when
//!    [`FitOptions::cloud`] asks, every point's deviation and residual ([`cloud`]).
//!
//! What to fit is a list of [`EffectSpec`]s (an effect on a cuboid of the CAD frame); [`fit`]
//! takes effect names and places each on the CAD's bounding box.
//!
//! A view's points may carry weights ([`View::weights`]: a scanned mesh's vertices weighted
//! by area). The fit is then weighted least squares in every stage that solves or measures
//! (scale, cost, normal equations, RMS, observability), and the covariance the sandwich that
//! counts the measured vertices ([`uncertainty`]); the model check and the nets see the points
//! unweighted.

pub mod bodies;
pub mod carve;
pub mod cloud;
pub mod coarse;
pub mod condition;
mod engine;
mod freeform;
pub mod lack_of_fit;
pub mod model;
pub mod observe;
pub mod outcome;
mod presolve;
mod solve;
pub mod solver;
pub mod spec;
pub mod start;
#[cfg(test)]
mod testkit;
pub mod tie;
pub mod touching;
mod trace;
pub mod uncertainty;

use crate::error::ModelError;
use crate::fit::registration::RegistrationError;
use crate::geometry::distance::MeshDistance;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Isometry3, Point3};
use crate::io::PointWeights;
use crate::progress::Progress;

pub use cloud::CloudPoint;
pub use condition::LeftOut;
pub use lack_of_fit::ModelCheck;
pub use outcome::{Fit, FittedEffect, MeshFit, ResidualSample, ViewFit, MIN_INLIER_PCT};
pub use solver::Termination;
pub use spec::{initial_effects, on_bounding_box, start_instances, EffectSpec};
pub use tie::{Face, PoseTie};

/// Errors of the fit.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("view {view}: {source}")]
    Clutter {
        view: String,
        #[source]
        source: Box<crate::scan::segment::SegmentError>,
    },
    #[error("view {view}: {source}")]
    Registration {
        view: String,
        #[source]
        source: RegistrationError,
    },
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error("CAD mesh: {0}")]
    Mesh(String),
    #[error("view {view}: point weights: {message}")]
    Weights { view: String, message: String },
    #[error("no effects to fit: list at least one of curling, trapezoid, blocked_shrinkage, pincushion, shrinkage")]
    NoEffects,
    #[error("effect '{0}' is listed twice")]
    DuplicateEffect(String),
    #[error("effect '{effect}' is listed twice on region '{region}'")]
    DuplicateEffectOnRegion { effect: String, region: String },
    #[error("body {body}: {source}")]
    Body {
        body: usize,
        #[source]
        source: Box<FitError>,
    },
    #[error("the CAD has {bodies} bodies and body {body} ({bounds}) has no region: give it one (`\"body\": {body}` and its effects)")]
    BodyWithoutRegion {
        bodies: usize,
        body: usize,
        /// Its bounding box, `[min]–[max]` mm.
        bounds: String,
    },
    #[error("the CAD has {0} bodies, each found in the scan by the segmentation, which is off (do not keep the clutter)")]
    BodiesNeedSegmentation(usize),
    #[error("the CAD has {0} bodies, each lying in its own pose: an initial registration of the views does not apply (each body's is searched)")]
    BodiesWithInitialPose(usize),
    #[error(
        "view {view}: the segmentation found no separate cluster for each of the {bodies} bodies"
    )]
    BodiesNotSeparated { view: String, bodies: usize },
    #[error("solver: {0}")]
    Solver(String),
    /// Poses that differ by a symmetry of the CAD explain the scan equally well and give
    /// different parameters, and no hint breaks the tie (the one line of [`tie`]).
    #[error("{0}")]
    PoseTie(String),
    #[error("{view}: --rest {face}: the scan saw that face ({seen} of its {inliers} points on the part), so it did not lie on the table: leave --rest out for this view, or give --init")]
    RestSeen {
        view: String,
        face: String,
        seen: usize,
        inliers: usize,
    },
    #[error("{view}: --rest {face}: no pose that explains the scan puts the CAD's {face} face on the table (the poses found put {found} there)")]
    RestNotFound {
        view: String,
        face: String,
        found: String,
    },
    #[error("view {view}: only {inliers} of {points} points lie on the part after the fit ({pct:.1} %): the scan does not match the CAD (wrong part, or mostly outliers), or the part is warped in a way the effects cannot describe (add freeform to the effects)")]
    PoorFit {
        view: String,
        inliers: usize,
        points: usize,
        pct: f64,
    },
}

/// A view: the points of one scan, in its scanner frame.
#[derive(Clone, Debug)]
pub struct View {
    pub name: String,
    pub points: Vec<Point3>,
    /// The points' weights (a scanned mesh's area weights, [`crate::io::surface`]): the fit is
    /// weighted least squares with them, and its standard errors count the measurements they
    /// name. `None`: every point weighs 1 and is a measurement of its own.
    pub weights: Option<PointWeights>,
    /// A user's initial `scan_to_cad`, if given: no search then.
    pub initial: Option<Isometry3>,
}

/// Options of [`fit`].
#[derive(Clone, Debug)]
pub struct FitOptions {
    /// Points per view used until the last stage.
    pub subsample: usize,
    pub max_outer: usize,
    /// Outer iterations on every point at the end.
    pub final_outer: usize,
    /// Huber threshold in units of the robust residual scale.
    pub huber_k: f64,
    /// Number of grid starts that get a full nonlinear fit.
    pub starts: usize,
    /// Clutter removal in input conditioning (table planes, other objects); None: every
    /// finite point is the part's.
    pub segment: Option<crate::scan::segment::SegmentOptions>,
    /// Per view, the face of the CAD that lay on the table (`--rest`): only poses that put
    /// it down are compared (down: against the table's normal the segmentation found, else
    /// the scanner's −Z). Views beyond the list, and `None`, are free.
    pub rest: Vec<Option<Face>>,
    /// Keep the fit's points with their deviation and residual ([`Fit::cloud`]): at most
    /// this many, an even stride over the views' points in order. `None`: not kept.
    pub cloud: Option<usize>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            subsample: 40_000,
            max_outer: 25,
            final_outer: 3,
            huber_k: 1.345,
            starts: 3,
            segment: Some(crate::scan::segment::SegmentOptions::default()),
            rest: Vec::new(),
            cloud: None,
        }
    }
}

/// Registers the views to the CAD and fits the listed effects jointly, each on the CAD's
/// bounding box ([`fit_effects`] for effects on other cuboids). `progress` is advanced as
/// the stages finish ([`crate::progress::NoProgress`] where nobody watches).
pub fn fit(
    cad: &TriMesh,
    views: &[View],
    effect_names: &[String],
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<Fit, FitError> {
    let specs = on_bounding_box(effect_names, &cad.bounding_box());
    fit_effects(cad, views, &specs, opts, progress)
}

/// Registers the views to the CAD and fits the effects of `specs` jointly: the stages of
/// the module doc, in order.
pub fn fit_effects(
    cad: &TriMesh,
    views: &[View],
    specs: &[EffectSpec],
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<Fit, FitError> {
    // `freeform` specs are nets of stage 7, not parametric effects
    let (net_specs, specs): (Vec<EffectSpec>, Vec<EffectSpec>) = specs
        .iter()
        .cloned()
        .partition(|s| s.effect == crate::model::effects::FREEFORM);
    let effects = spec::blended(cad, &specs, start_instances(&specs)?);
    let target = MeshDistance::new(cad).map_err(|e| FitError::Mesh(e.to_string()))?;
    let sharp = crate::geometry::edges::SharpEdges::new(cad);
    let bbox = cad.bounding_box();
    progress.set_length((2 + opts.max_outer + opts.final_outer) as u64);
    let _fit = tracing::debug_span!("fit", views = views.len(), effects = specs.len()).entered();
    let trace = trace::Trace::start();

    // 1. input conditioning
    let views = condition::condition_scene(views, cad, &target, opts.segment.as_ref())?;
    // 2. coarse registration, and the choice among tied candidates
    let candidates = coarse::candidates(&views, &target, &bbox, &opts.rest)?;
    progress.inc(1);
    trace.stage("coarse registration done");
    let start_state = engine::Engine::new(&target, &sharp, &bbox, effects, opts.huber_k);
    let chosen = coarse::choose(
        &start_state,
        &candidates,
        &condition::subsample(&views, opts.subsample / 4),
        &views,
        &opts.rest,
        &bbox,
    )?;
    progress.inc(1);
    trace.stage("candidates compared");
    // 3.–5. start values and the joint solve on the subsample
    let rigid_poses = chosen.rigid_poses;
    let (mut eng, sigma, frozen_sub) = on_the_subsample(
        &start_state,
        condition::subsample(&views, opts.subsample),
        &rigid_poses,
        opts,
    )?;
    progress.inc(opts.max_outer as u64);
    trace.stage("subsample fitted");
    // 4. on every point; parameters frozen on the subsample stay frozen
    let mut last = solve::on_every_point(&mut eng, &views, sigma, opts.final_outer)?;
    trace.stage("all points: outer iterations done");
    // 5. observability
    let settled = observe::settle(&mut eng, 1, last.gate, last.current.take())?;
    let reasons = observe::merge_reasons(frozen_sub, settled.reasons.clone());
    progress.inc(opts.final_outer as u64);
    trace.stage("all points fitted");
    // 6. lack of fit of the effects (before the nets: the view checks of the outcome apply to
    // the whole model, the part outside the effects' family included)
    let check = lack_of_fit::check(&eng, &bbox, settled.cs.sigma);
    trace.stage("lack of fit assessed");
    if net_specs.is_empty() {
        // 8.–9. uncertainty and the outcome
        let points = opts.cloud.map(|max| cloud::cloud(&eng, &settled.cs, max));
        let mut fit = assemble(&eng, &views, &specs, settled, reasons, &last, &rigid_poses)?;
        fit.cloud = points.unwrap_or_default();
        fit.check = check;
        fit.tie = chosen.tie;
        check_rest(&fit, &opts.rest)?;
        return Ok(fit);
    }
    // 7. the freeform nets, then 5., 8. and 9. with them in place
    let cuboids: Vec<_> = net_specs.iter().map(|s| s.cuboid).collect();
    let effects_alone = eng.effects.clone();
    let surface = crate::fit::freeform::Surface::of(cad)
        .map_err(|e| FitError::Mesh(format!("the surface samples of the freeform net: {e}")))?;
    let mut nets = freeform::fit_nets(
        &mut eng,
        &views,
        &bbox,
        &surface,
        &cuboids,
        sigma,
        opts.final_outer,
    )?;
    trace.stage(&format!("freeform: {} rounds", nets.rounds));
    let settled = observe::settle(&mut eng, 1, nets.last.gate, nets.last.current.take())?;
    let mut first = reasons;
    first.resize(eng.effects.len(), vec![]);
    let reasons = observe::merge_reasons(first, settled.reasons.clone());
    let reasons = mark_trade(&eng, &mut nets, settled.cs.sigma, &views, reasons);
    nets.last.outer_iterations += last.outer_iterations;
    // the nets follow the parametric effects in the engine, in the order of their specs
    let all_specs: Vec<EffectSpec> = specs.iter().chain(&net_specs).cloned().collect();
    let points = opts.cloud.map(|max| cloud::cloud(&eng, &settled.cs, max));
    let mut fit = assemble(
        &eng,
        &views,
        &all_specs,
        settled,
        reasons,
        &nets.last,
        &rigid_poses,
    )?;
    fit.cloud = points.unwrap_or_default();
    fit.check = check;
    if let Some(a) = fit.check.assessment.as_mut() {
        a.lack_of_fit.after_freeform = nets.after;
    }
    fit.check.freeform = nets.nets.into_iter().next();
    fit.check.effects_alone = effects_alone;
    fit.tie = chosen.tie;
    check_rest(&fit, &opts.rest)?;
    Ok(fit)
}

/// What two views cannot tell (`crate::fit::freeform::trade`): the net's trade, if any, gets
/// its sentence and whether it holds, and its reasons join `reasons`.
fn mark_trade(
    eng: &engine::Engine,
    nets: &mut freeform::NetStage,
    sigma: f64,
    views: &[condition::ConditionedView],
    reasons: Vec<Vec<Option<String>>>,
) -> Vec<Vec<Option<String>>> {
    let Some(trade) = nets.nets.first_mut().and_then(|n| n.trade.as_mut()) else {
        return reasons;
    };
    let names: Vec<String> = views.iter().map(|v| v.name.clone()).collect();
    let (traded, mark) = freeform::trade_reasons(eng, trade, sigma, &names);
    trade.holds = crate::fit::freeform::trade::trade_holds(trade, sigma);
    if trade.holds {
        tracing::warn!("{mark}");
    }
    trade.sentence = mark;
    observe::merge_reasons(reasons, traded)
}

/// Stages 3 to 5 on the subsample: the start values from the chosen poses, what the poses
/// mimic over the points seen frozen before the solve, the joint solve, and what it cannot
/// determine frozen. Returns the engine, the noise it settled at and the frozen reasons.
fn on_the_subsample<'a>(
    start_state: &engine::Engine<'a>,
    (sub_views, sub_weights): condition::Points,
    rigid_poses: &[Isometry3],
    opts: &FitOptions,
) -> Result<(engine::Engine<'a>, f64, observe::Reasons), FitError> {
    let mut base = engine::Engine {
        views: sub_views,
        weights: sub_weights,
        poses: rigid_poses.to_vec(),
        ..start_state.clone()
    };
    base.free = base.all(true);
    // 5. (first part) what the poses mimic over the points seen is frozen before the solve
    let mimicked = presolve::freeze_pose_mimics(&mut base, 2.0)?;
    let mut eng = start::multi_start(&base, opts.starts)?;
    // 4. the joint solve on the subsample, what it cannot determine frozen (5.)
    let sigma = solve::converge(&mut eng, opts.max_outer)?;
    presolve::retie(&mut eng, &mimicked, solve::gate_for(sigma))?;
    let frozen_sub = observe::merge_reasons(
        mimicked,
        observe::settle(&mut eng, 2, solve::gate_for(sigma), None)?.reasons,
    );
    Ok((eng, sigma, frozen_sub))
}

/// A `--rest` face the fitted views saw is refused ([`tie::check_rest_unseen`]).
fn check_rest(fit: &Fit, rest: &[Option<Face>]) -> Result<(), FitError> {
    let seen: Vec<tie::ViewCoverage> = fit
        .views
        .iter()
        .map(|v| (v.name.as_str(), v.face_coverage, v.n_inliers))
        .collect();
    tie::check_rest_unseen(&seen, rest)
}

/// Stages 6 and 7: the uncertainty and the [`Fit`] at the engine's settled state.
fn assemble(
    eng: &engine::Engine,
    views: &[condition::ConditionedView],
    specs: &[EffectSpec],
    settled: observe::Settled,
    reasons: Vec<Vec<Option<String>>>,
    last: &solve::LastSolve,
    rigid_poses: &[Isometry3],
) -> Result<Fit, FitError> {
    let unc = uncertainty::uncertainty(&eng.effects, &settled.layout, &settled.cov);
    let measured = uncertainty::measurements(eng, &settled.cs);
    let (view_fits, n_inliers, weight, sum_sq) =
        outcome::view_fits(eng, views, &settled.view_stats, &measured)?;
    Ok(Fit {
        views: view_fits,
        effects: outcome::fitted_effects(&eng.effects, specs, unc.std_errors, reasons),
        param_names: unc.param_names,
        correlation: unc.correlation,
        termination: last.termination,
        outer_iterations: last.outer_iterations,
        rms_rigid: outcome::rms_rigid(eng, rigid_poses, &settled.cs),
        rms: outcome::rms(sum_sq, weight),
        sigma: settled.cs.sigma,
        n_points: views.iter().map(|v| v.points.len()).sum(),
        n_inliers,
        samples: outcome::residual_samples(eng, &settled.cs, 200_000),
        cloud: Vec::new(),
        check: ModelCheck::default(),
        tie: None,
    })
}
