//! The joint fit: rigid pose of every view *and* the effect parameters, by robust nonlinear
//! least squares (CAD frame, mm). A plain ICP followed by a fit of the effects biases both,
//! because the ICP tilts and shifts the part to hide its warpage; fitting them together makes
//! the numbers right.
//!
//! Stages:
//! 1. Coarse registration of each view without a hint ([`crate::registration`]): every
//!    symmetric candidate, upright and upside down, ranked by a robust ICP.
//! 2. Start values of the effects: for a grid of break-point parameters, the heights and
//!    depths (which enter the field linearly once the break-points are fixed) and the pose
//!    corrections are solved linearly — variable projection; the best few grid points start
//!    a full nonlinear fit each (multi-start), on a subsample.
//! 3. Outer iterations: correspondences (see [`model`]) are recomputed, and argmin's trust
//!    region minimises the Huber cost at fixed correspondences ([`solver`]). Candidates of
//!    the views that tie (a symmetric box seen from one side) are told apart here: by the
//!    cost, and where the cost cannot tell (curling seen on one face looks the same upside
//!    down with the sign turned), by the physical sign of the warpage (curling lifts ends).
//! 4. The final outer iterations use every point.
//! 5. Uncertainty: `Cov = σ̂² (JᵀWJ)⁻¹` with `σ̂² = Σ wᵢ rᵢ² / (N − p)` over the inliers
//!    (Huber weights `w`, `N` inliers, `p` free parameters), at the solution. A parameter
//!    whose standard error exceeds what could be called a measurement (0.02 mm for heights
//!    and depths, 3 mm for break-point distances, 0.2 for λ, 0.001 for strains) is not
//!    determined by the scan: it is frozen, reported `null` with the reason, and the rest is
//!    fitted again. A face the scan did not see is named in the reason.

pub mod edges;
pub mod model;
pub mod solver;

use indicatif::ProgressBar;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::distance::MeshDistance;
use crate::effects::{effect_by_name, EffectInstance, ParamKind};
use crate::error::ModelError;
use crate::ffd::DisplacementField;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::mesh::TriMesh;
use crate::registration::{self, increment, RegistrationError};
use model::{apply, Corr, JointModel, Layout};
pub use solver::Termination;
use solver::{minimize, SolveOptions};

/// Errors of the fit.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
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
    #[error("no effects to fit: list at least one of curling, trapezoid, blocked_shrinkage, pincushion, shrinkage")]
    NoEffects,
    #[error("effect '{0}' is listed twice")]
    DuplicateEffect(String),
    #[error("solver: {0}")]
    Solver(String),
    #[error("view {view}: only {inliers} of {points} points lie on the part after the fit ({pct:.1} %): the scan does not match the CAD (wrong part, or mostly outliers)")]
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
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            subsample: 40_000,
            max_outer: 25,
            final_outer: 3,
            huber_k: 1.345,
            starts: 3,
        }
    }
}

/// A fitted effect: the instance at the fitted values, and per parameter its standard error
/// and, where the scan cannot determine it, the reason.
#[derive(Clone, Debug)]
pub struct FittedEffect {
    pub instance: EffectInstance,
    pub std_error: Vec<Option<f64>>,
    pub null_reason: Vec<Option<String>>,
}

/// Per-view registration and statistics.
#[derive(Clone, Debug)]
pub struct ViewFit {
    pub name: String,
    pub scan_to_cad: Isometry3,
    pub upside_down: bool,
    pub n_points: usize,
    pub n_inliers: usize,
    pub rms: f64,
    /// Inliers whose nominal face normal points along −X, +X, −Y, +Y, −Z, +Z.
    pub face_coverage: [usize; 6],
}

/// A residual of one point, for plots (CAD frame, mm).
#[derive(Clone, Copy, Debug)]
pub struct ResidualSample {
    /// Foot point on the nominal surface.
    pub foot: Point3,
    pub face_normal: Vector3,
    /// Signed deviation from the nominal surface (rigid registration only).
    pub deviation: f64,
    /// Signed residual against the fitted, warped surface.
    pub residual: f64,
}

/// The outcome of [`fit`].
#[derive(Clone, Debug)]
pub struct Fit {
    pub views: Vec<ViewFit>,
    pub effects: Vec<FittedEffect>,
    /// Names (`effect.param`) of the free effect parameters, in the order of `correlation`.
    pub param_names: Vec<String>,
    pub correlation: DMatrix<f64>,
    pub termination: Termination,
    pub outer_iterations: usize,
    /// RMS of the inliers' deviations from the nominal surface after a plain robust ICP.
    pub rms_rigid: f64,
    pub rms: f64,
    /// Robust residual scale σ̂ (mm).
    pub sigma: f64,
    pub n_points: usize,
    pub n_inliers: usize,
    /// A subsample of residuals for plots.
    pub samples: Vec<ResidualSample>,
}

/// Share of a view's points (%) that must lie on the fitted surface for the fit to count.
pub const MIN_INLIER_PCT: f64 = 80.0;

/// Standard error above which a parameter is not determined by the scan.
fn undetermined_threshold(kind: ParamKind) -> f64 {
    match kind {
        ParamKind::Amplitude => 0.02,
        ParamKind::Breakpoint => 3.0,
        ParamKind::BreakpointRatio => 0.2,
        ParamKind::Strain => 0.001,
    }
}

#[derive(Clone)]
struct Engine<'a> {
    target: &'a MeshDistance,
    edges: &'a edges::SharpEdges,
    /// Points whose foot lies closer than this to a sharp edge are left out (mm).
    edge_margin: f64,
    pivot: Point3,
    radius: f64,
    views: Vec<Vec<Point3>>,
    poses: Vec<Isometry3>,
    effects: Vec<EffectInstance>,
    free: Vec<Vec<bool>>,
    huber_k: f64,
}

/// Correspondences and the robust scale at the current state.
struct CorrSet {
    corr: Vec<Corr>,
    sigma: f64,
    n_points: Vec<usize>,
    /// Points left out because their foot lies at a sharp edge.
    edge_excluded: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let k = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *m
}

impl Engine<'_> {
    fn field(&self, p: &Point3) -> (Vector3, nalgebra::Matrix3<f64>) {
        let mut u = Vector3::zeros();
        let mut j = nalgebra::Matrix3::zeros();
        for e in &self.effects {
            if e.applies_at(p) {
                let (ue, je) = e.displacement_and_jacobian(p);
                u += ue;
                j += je;
            }
        }
        (u, j)
    }

    /// Correspondences of every point within `gate` mm (distance from the pulled-back point
    /// to the nominal surface).
    fn correspondences(&self, gate: f64) -> CorrSet {
        let mut corr = Vec::new();
        let mut abs_r = Vec::new();
        let mut n_points = Vec::new();
        let mut edge_excluded = 0;
        for (v, pts) in self.views.iter().enumerate() {
            n_points.push(pts.len());
            let pose = self.poses[v];
            // per chunk: the correspondences within the gate, their |r|, and the number of
            // points at a sharp edge (chunks are concatenated in order)
            let found: Vec<(Vec<Corr>, Vec<f64>, usize)> = pts
                .par_chunks(model::CHUNK)
                .map(|chunk| {
                    let mut cs = Vec::with_capacity(chunk.len());
                    let mut rs = Vec::with_capacity(chunk.len());
                    let mut at_edge = 0;
                    for p in chunk {
                        let q = pose * p;
                        let pulled = q - self.displacement(&q);
                        let c = self.target.closest(&pulled);
                        if (pulled - c.point).norm() > gate {
                            continue;
                        }
                        if self.edges.distance(&c.point) < self.edge_margin {
                            at_edge += 1;
                            continue;
                        }
                        let (u, ju) = self.field(&c.point);
                        let normal = model::warped_normal(&c.normal, &ju);
                        rs.push(normal.dot(&(q - c.point - u)).abs());
                        cs.push(Corr {
                            view: v as u32,
                            q,
                            foot: c.point,
                            normal,
                            face_normal: c.normal,
                        });
                    }
                    (cs, rs, at_edge)
                })
                .collect();
            let total: usize = found.iter().map(|f| f.0.len()).sum();
            corr.reserve(total);
            abs_r.reserve(total);
            for (cs, rs, at_edge) in found {
                corr.extend_from_slice(&cs);
                abs_r.extend_from_slice(&rs);
                edge_excluded += at_edge;
            }
        }
        let sigma = (1.4826 * median(abs_r)).max(1e-4);
        CorrSet {
            corr,
            sigma,
            n_points,
            edge_excluded,
        }
    }

    fn displacement(&self, p: &Point3) -> Vector3 {
        let mut u = Vector3::zeros();
        for e in &self.effects {
            u += e.displacement(p);
        }
        u
    }

    fn layout(&self) -> Layout {
        Layout::new(self.views.len(), &self.effects, &self.free, self.radius)
    }

    /// Folds a solved increment into the poses and effects.
    fn commit(&mut self, layout: &Layout, z: &DVector<f64>) -> Result<f64, FitError> {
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
    fn outer(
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
        if std::env::var_os("WARPFIT_DEBUG").is_some() {
            let params: Vec<String> = self
                .effects
                .iter()
                .map(|e| format!("{}{:?}", e.effect().name(), e.params()))
                .collect();
            eprintln!(
                "outer: corr {t_corr:.3} s, total {:.3} s; n={} gate={gate:.3} sigma={:.4} cost={cost:.6e} motion={motion:.2e} {:?} it={} {}",
                t_start.elapsed().as_secs_f64(),
                cs.corr.len(),
                cs.sigma,
                rep.termination,
                rep.iterations,
                params.join(" ")
            );
        }
        Ok((motion, cost, rep.termination, cs))
    }

    /// Outer iterations until the motion is below `tol` (mm) or `max` iterations. Returns
    /// the iterations, the cost per point, why the last inner solve stopped and the robust
    /// residual scale σ̂ (mm).
    fn run(
        &mut self,
        max: usize,
        tol: f64,
        bar: &ProgressBar,
    ) -> Result<(usize, f64, Termination, f64), FitError> {
        let mut gate = 2.0;
        let mut last = (0, f64::INFINITY, Termination::MaxIterations, f64::NAN);
        for it in 0..max {
            let (motion, cost, term, cs) = self.outer(gate, 8)?;
            bar.inc(1);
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

    /// RMS of the residuals within `gate` at the current state (mm).
    fn rms(&self, gate: f64) -> f64 {
        let cs = self.correspondences(gate);
        let ss: f64 = cs
            .corr
            .iter()
            .map(|c| {
                let (u, _) = self.field(&c.foot);
                c.normal.dot(&(c.q - c.foot - u)).powi(2)
            })
            .sum();
        (ss / cs.corr.len().max(1) as f64).sqrt()
    }

    /// The robust cost per point at the current state (correspondences included).
    fn cost(&self, gate: f64) -> f64 {
        let cs = self.correspondences(gate);
        let layout = self.layout();
        // a fixed Huber threshold so that candidates compare on one scale
        let k = 0.05;
        let applied = apply(&layout, &self.effects, &DVector::zeros(layout.len()))
            .expect("zero step is feasible");
        let total: f64 = cs
            .corr
            .par_chunks(model::CHUNK)
            .map(|chunk| {
                let mut rates = Vec::new();
                let mut row = Vec::new();
                chunk
                    .iter()
                    .map(|c| {
                        model::huber(
                            model::residual_row(
                                c,
                                &applied,
                                &layout,
                                &self.pivot,
                                &mut rates,
                                &mut row,
                            ),
                            k,
                        )
                        .0
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<_>>()
            .iter()
            .sum();
        // points beyond the gate count as at the gate; points at sharp edges do not count
        let n: usize = cs.n_points.iter().sum::<usize>() - cs.edge_excluded;
        let missing = n.saturating_sub(cs.corr.len()) as f64;
        if std::env::var_os("WARPFIT_DEBUG").is_some() {
            eprintln!(
                "cost: n={n} matched={} missing={missing} edge={} sigma={:.4} effects={:?}",
                cs.corr.len(),
                cs.edge_excluded,
                cs.sigma,
                self.effects
                    .iter()
                    .map(|e| e.params().to_vec())
                    .collect::<Vec<_>>()
            );
        }
        (total + missing * (k * gate - 0.5 * k * k)) / n.max(1) as f64
    }
}

/// Grid of start values for the break-point parameters of one effect on its cuboid.
fn breakpoint_grid(inst: &EffectInstance) -> Vec<Vec<f64>> {
    let c = inst.region();
    let [l, w, h] = c.extent();
    let base = inst.params().to_vec();
    let with = |vals: &[(usize, f64)]| {
        let mut p = base.clone();
        for (i, v) in vals {
            p[*i] = *v;
        }
        p
    };
    match inst.effect().name() {
        "curling" => [0.08, 0.15, 0.22, 0.3, 0.38, 0.45]
            .iter()
            .map(|f| with(&[(0, f * l)]))
            .collect(),
        "trapezoid" => {
            let hmax = h.min(l / 2.0);
            [0.2, 0.4, 0.6, 0.8, 0.95]
                .iter()
                .map(|f| with(&[(1, f * hmax), (0, 0.05 * f * hmax)]))
                .collect()
        }
        "blocked_shrinkage" => {
            let mut out = Vec::new();
            for d1 in [0.04, 0.1, 0.16, 0.24] {
                for d2 in [0.1, 0.2, 0.3] {
                    if d1 + d2 < 0.48 {
                        for lam in [0.35, 0.65] {
                            out.push(with(&[(1, d1 * l), (2, d2 * l), (3, lam)]));
                        }
                    }
                }
            }
            out
        }
        "pincushion" => {
            let m = l.min(w).min(h) / 2.0;
            [0.15, 0.3, 0.45, 0.6, 0.8]
                .iter()
                .map(|f| with(&[(0, f * m)]))
                .collect()
        }
        _ => vec![base],
    }
}

/// Physical sign of the warpage, to tell an upside-down view from an upright one where the
/// cost cannot (curling lifts the ends, the trapezoid narrows the down skin, blocked
/// shrinkage bulges out, the pincushion sinks in, shrinkage shrinks).
fn plausibility(effects: &[EffectInstance], free: &[Vec<bool>]) -> f64 {
    effects
        .iter()
        .zip(free)
        .map(|(e, f)| {
            let p: Vec<f64> = e
                .params()
                .iter()
                .zip(f)
                .map(|(v, free)| if *free { *v } else { 0.0 })
                .collect();
            let s = match e.effect().name() {
                "curling" => p[1] + p[2],
                "trapezoid" => p[0],
                "blocked_shrinkage" => p[0],
                "pincushion" => p[1..].iter().sum(),
                _ => p.iter().sum(),
            };
            s.signum()
        })
        .sum()
}

/// Instances of the listed effects on the CAD's bounding box, at their example values with
/// zero amplitudes.
pub fn initial_effects(names: &[String], cad: &Cuboid) -> Result<Vec<EffectInstance>, FitError> {
    if names.is_empty() {
        return Err(FitError::NoEffects);
    }
    let mut out = Vec::new();
    for (i, n) in names.iter().enumerate() {
        if names[..i].contains(n) {
            return Err(FitError::DuplicateEffect(n.clone()));
        }
        let e = effect_by_name(n)?;
        let mut p = e.example(cad);
        for (v, spec) in p.iter_mut().zip(e.params()) {
            if matches!(spec.kind, ParamKind::Amplitude | ParamKind::Strain) {
                *v = 0.0;
            }
        }
        if e.name() == "trapezoid" {
            p[0] = 0.05 * p[1];
        }
        out.push(EffectInstance::new(e, *cad, p)?);
    }
    Ok(out)
}

/// Registers the views to the CAD and fits the effects jointly. `bar` shows progress (pass
/// `ProgressBar::hidden()` where nobody watches).
pub fn fit(
    cad: &TriMesh,
    views: &[View],
    effect_names: &[String],
    opts: &FitOptions,
    bar: &ProgressBar,
) -> Result<Fit, FitError> {
    let target = MeshDistance::new(cad).map_err(|e| FitError::Mesh(e.to_string()))?;
    let sharp = edges::SharpEdges::new(cad);
    let bbox = cad.bounding_box();
    let effects0 = initial_effects(effect_names, &bbox)?;
    bar.set_length((2 + opts.max_outer + opts.final_outer) as u64);

    // 1. coarse registration of every view
    let mut candidates: Vec<Vec<(Isometry3, bool)>> = Vec::new();
    for v in views {
        if let Some(init) = v.initial {
            candidates.push(vec![(init, (init.rotation * Vector3::z()).z < 0.0)]);
            continue;
        }
        let ranked =
            registration::coarse_register(&v.points, &target, &bbox).map_err(|source| {
                FitError::Registration {
                    view: v.name.clone(),
                    source,
                }
            })?;
        let best = ranked[0].icp.trimmed_cost;
        candidates.push(
            ranked
                .iter()
                .filter(|s| s.icp.trimmed_cost <= 1.5 * best + 1e-4)
                .take(4)
                .map(|s| (s.icp.scan_to_cad, s.flipped))
                .collect(),
        );
    }
    bar.inc(1);

    // combinations of tied candidates across views (at most 16)
    let mut combos: Vec<Vec<usize>> = vec![vec![]];
    for c in &candidates {
        let mut next = Vec::new();
        for combo in &combos {
            for i in 0..c.len() {
                let mut k = combo.clone();
                k.push(i);
                next.push(k);
            }
        }
        combos = next;
        combos.truncate(16);
    }

    let sub_views: Vec<Vec<Point3>> = views
        .iter()
        .map(|v| registration::subsample(&v.points, opts.subsample))
        .collect();
    let cad_radius = 0.5 * bbox.diagonal();
    let all_free: Vec<Vec<bool>> = effects0
        .iter()
        .map(|e| vec![true; e.params().len()])
        .collect();

    let t0 = std::time::Instant::now();
    let debug = std::env::var_os("WARPFIT_DEBUG").is_some();
    let stage = |name: &str| {
        if debug {
            eprintln!(
                "stage {name}: {:.2} s wall, {:.2} CPU s",
                t0.elapsed().as_secs_f64(),
                process_cpu_s()
            );
        }
    };
    stage("coarse registration done");
    // 2. every combination of tied candidates, on a small subsample: rigid refinement,
    // the best variable-projection start, a short fit, and what the views cannot determine
    let small_views: Vec<Vec<Point3>> = views
        .iter()
        .map(|v| registration::subsample(&v.points, opts.subsample / 4))
        .collect();
    // the state every stage starts from: nominal effects, no views yet
    let start_engine = Engine {
        target: &target,
        edges: &sharp,
        edge_margin: 0.3,
        pivot: bbox.center(),
        radius: cad_radius,
        views: vec![],
        poses: vec![],
        effects: effects0.clone(),
        free: vec![],
        huber_k: opts.huber_k,
    };
    // the combinations are independent: refined in parallel, compared in their order
    let refined: Vec<(f64, f64, Vec<Isometry3>, f64)> = combos
        .par_iter()
        .map(
            |combo| -> Result<(f64, f64, Vec<Isometry3>, f64), FitError> {
                let poses: Vec<Isometry3> = combo
                    .iter()
                    .enumerate()
                    .map(|(v, i)| candidates[v][*i].0)
                    .collect();
                let mut base = Engine {
                    views: small_views.clone(),
                    poses,
                    ..start_engine.clone()
                };
                // a rigid refinement first, with the effects frozen at zero
                base.free = effects0
                    .iter()
                    .map(|e| vec![false; e.params().len()])
                    .collect();
                base.run(4, 1e-3, &ProgressBar::hidden())?;
                let rigid = base.rms(0.5);
                base.free = all_free.clone();
                let rigid_poses = base.poses.clone();
                let start = variable_projection_starts(&base, 1)?
                    .into_iter()
                    .next()
                    .unwrap_or_else(|| base.effects.clone());
                base.effects = start;
                let sigma = base.run(8, 1e-4, &ProgressBar::hidden())?.3;
                settle(&mut base, 2, (6.0 * sigma).max(0.05), None)?;
                // freezing moves the part (a strain taken isotropic shifts it): converge again
                base.run(4, 1e-4, &ProgressBar::hidden())?;
                let cost = base.cost(0.5);
                let plaus = plausibility(&base.effects, &base.free);
                Ok((cost, plaus, rigid_poses, rigid))
            },
        )
        .collect::<Result<_, _>>()?;
    let mut best: Option<(f64, f64, f64, Vec<Isometry3>, f64)> = None;
    for (combo, (cost, plaus, rigid_poses, rigid)) in combos.iter().zip(refined) {
        // ties (a symmetric part) go to the physical sign of the warpage, then to the
        // views lying as printed
        if debug {
            eprintln!("candidate {combo:?}: cost {cost:.5e} plausibility {plaus}");
        }
        // fewer views upside down first; among as many, the earlier views upright (the
        // first --scan lies as printed, the usual order of a two-view scan): view v turned
        // over costs 1 + 2^−(v+1), and those fractions sum to less than 1
        let upright = -combo
            .iter()
            .enumerate()
            .filter(|(v, i)| candidates[*v][**i].1)
            .map(|(v, _)| 1.0 + 0.5f64.powi(v as i32 + 1))
            .sum::<f64>();
        let better = match &best {
            None => true,
            Some((bc, bp, bu, ..)) => {
                if (cost - bc).abs() <= 0.003 * bc {
                    plaus > *bp || (plaus == *bp && upright > *bu)
                } else {
                    cost < *bc
                }
            }
        };
        if better {
            best = Some((cost, plaus, upright, rigid_poses, rigid));
        }
    }
    let (_, _, _, poses, rms_rigid) =
        best.ok_or_else(|| FitError::Solver("no candidate pose could be refined".into()))?;
    bar.inc(1);

    stage("candidates compared");
    // 3. the chosen poses on the larger subsample: multi-start over the break-point grid
    let mut base = Engine {
        views: sub_views,
        poses,
        free: all_free.clone(),
        ..start_engine
    };
    // every start a few outer iterations, in parallel and compared in their order; the best
    // one to convergence
    let started: Vec<(f64, Engine)> = variable_projection_starts(&base, opts.starts)?
        .into_par_iter()
        .map(|start| -> Result<(f64, Engine), FitError> {
            let mut eng = Engine {
                effects: start,
                poses: base.poses.clone(),
                views: base.views.clone(),
                free: base.free.clone(),
                ..base
            };
            eng.run(4, 2e-5, &ProgressBar::hidden())?;
            Ok((eng.cost(0.5), eng))
        })
        .collect::<Result<_, _>>()?;
    let mut best: Option<(f64, Engine)> = None;
    for (cost, eng) in started {
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, eng));
        }
    }
    base.views = vec![];
    let (_, mut eng) = best.ok_or_else(|| FitError::Solver("no start converged".into()))?;
    let sigma = eng.run(opts.max_outer, 2e-5, &ProgressBar::hidden())?.3;
    let reasons_sub = settle(&mut eng, 2, (6.0 * sigma).max(0.05), None)?.reasons;
    bar.inc(opts.max_outer as u64);

    stage("subsample fitted");
    // 4. every point; parameters frozen on the subsample stay frozen
    eng.views = views.iter().map(|v| v.points.clone()).collect();
    eng.edge_margin = (5.0 * sigma).clamp(0.05, 0.3);
    let gate = (6.0 * sigma).max(0.05);
    let mut termination = Termination::MaxIterations;
    let mut outer_iterations = 0;
    // the correspondences of an outer iteration that did not move anything are those of the
    // final state: settle starts from them instead of a pass of its own
    let mut unmoved: Option<CorrSet> = None;
    for k in 0..opts.final_outer {
        let (motion, _, term, cs) = eng.outer(gate, if k == 0 { 4 } else { 2 })?;
        termination = term;
        outer_iterations += 1;
        if motion == 0.0 {
            unmoved = Some(cs);
        }
        if motion < 1e-4 {
            break;
        }
    }
    stage("all points: outer iterations done");
    let Settled {
        reasons: more,
        cs: final_cs,
        layout,
        cov,
        view_stats,
    } = settle(&mut eng, 1, gate, unmoved)?;
    stage("all points: settled");
    let reasons: Vec<Vec<Option<String>>> = reasons_sub
        .into_iter()
        .zip(more)
        .map(|(a, b)| a.into_iter().zip(b).map(|(x, y)| x.or(y)).collect())
        .collect();
    bar.inc(opts.final_outer as u64);
    stage("all points fitted");

    // results
    let mut views_out = Vec::new();
    let (mut n_in_total, mut sum_sq) = (0, 0.0);
    for (v, view) in views.iter().enumerate() {
        let ViewStat {
            n: n_in,
            sum_sq: ss,
            faces: cov_faces,
        } = view_stats[v];
        n_in_total += n_in;
        sum_sq += ss;
        let pct = 100.0 * n_in as f64 / view.points.len().max(1) as f64;
        // good fits keep 97–99.5 % of the points (outliers and sharp-edge points aside); a
        // part of a similar footprint but another shape keeps about half
        if pct < MIN_INLIER_PCT {
            return Err(FitError::PoorFit {
                view: view.name.clone(),
                inliers: n_in,
                points: view.points.len(),
                pct,
            });
        }
        let up = eng.poses[v].rotation * Vector3::z();
        views_out.push(ViewFit {
            name: view.name.clone(),
            scan_to_cad: eng.poses[v],
            upside_down: up.z < 0.0,
            n_points: view.points.len(),
            n_inliers: n_in,
            rms: if n_in > 0 {
                (ss / n_in as f64).sqrt()
            } else {
                f64::NAN
            },
            face_coverage: cov_faces,
        });
    }

    // standard errors and correlation of the free effect parameters
    let mut param_names = Vec::new();
    let mut idx = Vec::new();
    let mut effects_out = Vec::new();
    for (e, inst) in eng.effects.iter().enumerate() {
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
        effects_out.push(FittedEffect {
            instance: inst.clone(),
            std_error: se,
            null_reason: reasons[e].clone(),
        });
    }
    let k = idx.len();
    let correlation = DMatrix::from_fn(k, k, |a, b| {
        let (i, j) = (idx[a], idx[b]);
        cov[(i, j)] / (cov[(i, i)] * cov[(j, j)]).sqrt()
    });

    // residual samples for plots: the fitted residual, and the deviation from the nominal
    // surface at the fitted pose
    let samples = residual_samples(&eng, &final_cs, 200_000);
    let n_points: usize = views.iter().map(|v| v.points.len()).sum();
    Ok(Fit {
        views: views_out,
        effects: effects_out,
        param_names,
        correlation,
        termination,
        outer_iterations,
        rms_rigid,
        rms: if n_in_total > 0 {
            (sum_sq / n_in_total as f64).sqrt()
        } else {
            f64::NAN
        },
        sigma: final_cs.sigma,
        n_points,
        n_inliers: n_in_total,
        samples,
    })
}

/// CPU seconds of this process so far (utime + stime of all threads, Linux
/// `/proc/self/stat`, 100 ticks per second); NaN elsewhere. For `WARPFIT_DEBUG` only.
fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN))
        .collect();
    // fields after the name start at 3: utime is field 14, stime 15
    (f.get(11).copied().unwrap_or(f64::NAN) + f.get(12).copied().unwrap_or(f64::NAN)) / 100.0
}

/// What [`settle`] leaves: the reasons per effect and parameter, and the correspondences,
/// layout and covariance of the final state.
struct Settled {
    reasons: Vec<Vec<Option<String>>>,
    cs: CorrSet,
    layout: Layout,
    cov: DMatrix<f64>,
    /// Residual statistics per view of `cs` at the final state.
    view_stats: ViewStats,
}

/// Freezes, one at a time, the parameters the views cannot determine, refitting the rest
/// with `refit` outer iterations after each (correspondences within `gate` mm; `current`:
/// those of the present state, when the caller has them).
fn settle(
    eng: &mut Engine,
    refit: usize,
    gate: f64,
    mut current: Option<CorrSet>,
) -> Result<Settled, FitError> {
    let mut reasons: Vec<Vec<Option<String>>> = eng
        .effects
        .iter()
        .map(|e| vec![None; e.params().len()])
        .collect();
    loop {
        let cs = match current.take() {
            Some(cs) => cs,
            None => eng.correspondences(gate),
        };
        let layout = eng.layout();
        let (cov, hess) = covariance(eng, &cs, &layout)?;
        let (support, view_stats) = support_counts(eng, &cs, &layout, &hess);
        let min_support = (0.001 * cs.corr.len() as f64).max(30.0) as usize;
        let mut worst: Option<(usize, usize, f64, f64)> = None;
        for (e, inst) in eng.effects.iter().enumerate() {
            for (m, spec) in inst.effect().params().iter().enumerate() {
                let Some(i) = layout.effect_index[e][m] else {
                    continue;
                };
                let se = cov[(i, i)].sqrt() * layout.scales[i];
                let mut ratio = se / undetermined_threshold(spec.kind);
                if !ratio.is_finite() {
                    ratio = f64::MAX;
                }
                if let Some(n) = support[i] {
                    if n < min_support {
                        ratio = ratio.max(1e6 * (1.0 + (min_support - n) as f64));
                    }
                }
                if ratio > 1.0 && worst.is_none_or(|w| ratio > w.2) {
                    worst = Some((e, m, ratio, se));
                }
            }
        }
        let Some((e, m, _, se)) = worst else {
            return Ok(Settled {
                reasons,
                cs,
                layout,
                cov,
                view_stats,
            });
        };
        let i = layout.effect_index[e][m].unwrap_or(0);
        reasons[e][m] = Some(null_reason(eng, &cs, e, m, se, support[i], min_support));
        freeze(eng, e, m)?;
        // freezing can move the warped surface by more than the gate (a strain that drifted
        // along an undetermined direction, taken isotropic, shifts a face by tenths of a
        // mm): re-acquire the points with wide gates first, as a fresh run does
        for wide in [2.0, 0.5] {
            if wide > gate {
                eng.outer(wide, 6)?;
            }
        }
        for _ in 0..refit {
            eng.outer(gate, 6)?;
        }
    }
}

/// For heights, depths and strains: how many points see the parameter clearly, i.e. have
/// `|∂r/∂θ| ≥ 0.1` (per mm of height) or `≥ 0.5 mm` (per unit strain). Outliers that land
/// near a face the scanner never saw must not be taken for a measurement of it.
fn support_counts(
    eng: &Engine,
    cs: &CorrSet,
    layout: &Layout,
    hess: &DMatrix<f64>,
) -> (Vec<Option<usize>>, ViewStats) {
    let applied =
        apply(layout, &eng.effects, &DVector::zeros(layout.len())).expect("zero step is feasible");
    let n = layout.len();
    let thresholds: Vec<Option<f64>> = layout
        .slots
        .iter()
        .zip(&layout.scales)
        .map(|(s, sc)| match s {
            model::Slot::Effect { effect, param } => {
                match eng.effects[*effect].effect().params()[*param].kind {
                    ParamKind::Amplitude => Some(0.1 * sc),
                    ParamKind::Strain => Some(0.5 * sc),
                    _ => None,
                }
            }
            _ => None,
        })
        .collect();
    // the part of each column that the other parameters cannot mimic: j_i − Σ_o β_o j_o with
    // β = A_oo⁻¹ A_oi (A = JᵀWJ), so that a parameter collinear with the pose (shrinkage in Z
    // seen from the top only is a shift in Z) has no support either
    let hess = Some(hess);
    let betas: Vec<Option<DVector<f64>>> = (0..n)
        .map(|i| {
            thresholds[i]?;
            let h = hess.as_ref()?;
            let others: Vec<usize> = (0..n).filter(|o| *o != i).collect();
            let k = others.len();
            let mut a = DMatrix::from_fn(k, k, |r, c| h[(others[r], others[c])]);
            for d in 0..k {
                a[(d, d)] += 1e-12 * (1.0 + a[(d, d)]);
            }
            let b = DVector::from_fn(k, |r, _| h[(others[r], i)]);
            let sol = a.cholesky()?.solve(&b);
            let mut full = DVector::zeros(n);
            for (r, o) in others.iter().enumerate() {
                full[*o] = sol[r];
            }
            Some(full)
        })
        .collect();
    let counts: Vec<(Vec<usize>, ViewStats)> = cs
        .corr
        .par_chunks(model::CHUNK)
        .map(|chunk| {
            let mut c = vec![0usize; n];
            let mut stats = vec![ViewStat::default(); eng.views.len()];
            let mut rates = Vec::new();
            let mut row = Vec::new();
            let mut dense = vec![0.0; n];
            for p in chunk {
                let r = model::residual_row(p, &applied, layout, &eng.pivot, &mut rates, &mut row);
                stats[p.view as usize].add(p, r);
                dense.iter_mut().for_each(|d| *d = 0.0);
                for &(i, j) in &row {
                    dense[i] += j;
                }
                for i in 0..n {
                    let Some(t) = thresholds[i] else { continue };
                    let resid = match &betas[i] {
                        Some(b) => dense[i] - (0..n).map(|o| b[o] * dense[o]).sum::<f64>(),
                        None => dense[i],
                    };
                    if resid.abs() >= t {
                        c[i] += 1;
                    }
                }
            }
            (c, stats)
        })
        .collect();
    let support = (0..n)
        .map(|i| thresholds[i].map(|_| counts.iter().map(|c| c.0[i]).sum()))
        .collect();
    let mut stats = vec![ViewStat::default(); eng.views.len()];
    for (_, chunk) in &counts {
        for (s, c) in stats.iter_mut().zip(chunk) {
            s.merge(c);
        }
    }
    (support, stats)
}

/// Per view: inliers, sum of squared residuals (mm²) and inliers by nominal face direction
/// (−X, +X, −Y, +Y, −Z, +Z).
#[derive(Clone, Copy, Debug, Default)]
struct ViewStat {
    n: usize,
    sum_sq: f64,
    faces: [usize; 6],
}
type ViewStats = Vec<ViewStat>;

impl ViewStat {
    fn add(&mut self, c: &Corr, r: f64) {
        self.n += 1;
        self.sum_sq += r * r;
        let f = c.face_normal;
        let a = (0..3)
            .max_by(|i, j| f[*i].abs().total_cmp(&f[*j].abs()))
            .unwrap_or(2);
        self.faces[2 * a + usize::from(f[a] > 0.0)] += 1;
    }
    fn merge(&mut self, o: &ViewStat) {
        self.n += o.n;
        self.sum_sq += o.sum_sq;
        for f in 0..6 {
            self.faces[f] += o.faces[f];
        }
    }
}

/// The best `k` start values over the break-point grid, by the cost reduction that the
/// linear solve for heights, depths and poses predicts (variable projection).
fn variable_projection_starts(
    base: &Engine,
    k: usize,
) -> Result<Vec<Vec<EffectInstance>>, FitError> {
    let grids: Vec<Vec<Vec<f64>>> = base.effects.iter().map(breakpoint_grid).collect();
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
            if inst.effect().name() == "trapezoid" {
                p[0] = p[0].clamp(0.01 * p[1], 0.9 * p[1]);
            }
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

/// `σ̂² (JᵀWJ)⁻¹` in scaled units at the current state, and `JᵀWJ` itself.
fn covariance(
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
    // weighted residual variance
    let (sw, n) = (ev.weighted_ss, cs.corr.len());
    let p = layout.len();
    let s2 = sw / (n.saturating_sub(p)).max(1) as f64;
    let mut a = ev.hessian.clone();
    let tr = a.trace().abs().max(1e-300) / p as f64;
    for i in 0..p {
        a[(i, i)] += 1e-13 * tr;
    }
    let inv = a
        .clone()
        .cholesky()
        .map(|c| c.inverse())
        .or_else(|| a.try_inverse())
        .ok_or_else(|| FitError::Solver("the normal matrix is singular".into()))?;
    Ok((inv * s2, ev.hessian))
}

/// Freezes parameter `m` of effect `e`: heights, depths and strains at zero (a strain at the
/// mean of the effect's determined strains: the part is taken to shrink isotropically where
/// the scan cannot tell), break-point parameters where they are.
fn freeze(eng: &mut Engine, e: usize, m: usize) -> Result<(), FitError> {
    let inst = &eng.effects[e];
    let spec = inst.effect().params()[m];
    let mut p = inst.params().to_vec();
    match spec.kind {
        ParamKind::Amplitude => p[m] = 0.0,
        ParamKind::Strain => {
            let others: Vec<f64> = (0..p.len())
                .filter(|i| *i != m && eng.free[e][*i])
                .map(|i| p[i])
                .collect();
            p[m] = if others.is_empty() {
                0.0
            } else {
                others.iter().sum::<f64>() / others.len() as f64
            };
        }
        _ => {}
    }
    if inst.effect().name() == "trapezoid" && m == 0 {
        p[0] = 1e-6 * p[1];
    }
    eng.effects[e] = inst.with_params(p)?;
    eng.free[e][m] = false;
    Ok(())
}

/// Why parameter `m` of effect `e` is not determined, with advice.
fn null_reason(
    eng: &Engine,
    cs: &CorrSet,
    e: usize,
    m: usize,
    se: f64,
    support: Option<usize>,
    min_support: usize,
) -> String {
    let inst = &eng.effects[e];
    let spec = inst.effect().params()[m];
    let mut faces = [0usize; 6];
    for c in &cs.corr {
        let n = c.face_normal;
        let a = (0..3)
            .max_by(|i, j| n[*i].abs().total_cmp(&n[*j].abs()))
            .unwrap_or(2);
        faces[2 * a + usize::from(n[a] > 0.0)] += 1;
    }
    let names = [
        "−X end face",
        "+X end face",
        "−Y side face",
        "+Y side face",
        "down skin (−Z)",
        "top face (+Z)",
    ];
    let total: usize = faces.iter().sum();
    let unseen: Vec<&str> = faces
        .iter()
        .zip(names)
        .filter(|(n, _)| (**n as f64) < 0.002 * total as f64)
        .map(|(_, s)| s)
        .collect();
    let what = match support {
        Some(n) if n < min_support => format!(
            "{}.{} is not determined by the scan (only {n} points see it, fewer than {min_support})",
            inst.effect().name(),
            spec.name
        ),
        _ => format!(
            "{}.{} is not determined by the scan (standard error {:.3e} {} exceeds {} {})",
            inst.effect().name(),
            spec.name,
            se,
            spec.unit,
            undetermined_threshold(spec.kind),
            spec.unit
        ),
    };
    let amp_zero = matches!(
        spec.kind,
        ParamKind::Breakpoint | ParamKind::BreakpointRatio
    );
    if !unseen.is_empty() {
        let flip = if unseen.iter().any(|s| s.contains("down skin"))
            || unseen.iter().any(|s| s.contains("top"))
        {
            "; scan the other side too (the part turned upside down) and pass it as a second --scan"
        } else {
            "; scan the unseen faces as another view (--scan)"
        };
        let extra = if spec.kind == ParamKind::Strain {
            " (it was taken equal to the mean of the determined shrinkages for the registration)"
        } else {
            ""
        };
        format!(
            "{what}: the scan did not see the {}{flip}{extra}",
            unseen.join(", ")
        )
    } else if amp_zero {
        format!("{what}: the effect's height is indistinguishable from zero, so where it starts cannot be told")
    } else {
        format!("{what}: its influence on the scanned surfaces cannot be told from the part's pose or the other parameters")
    }
}

fn residual_samples(eng: &Engine, cs: &CorrSet, max: usize) -> Vec<ResidualSample> {
    let step = cs.corr.len().div_ceil(max.max(1)).max(1);
    let layout = eng.layout();
    let applied =
        apply(&layout, &eng.effects, &DVector::zeros(layout.len())).expect("zero step is feasible");
    cs.corr
        .iter()
        .step_by(step)
        .map(|c| {
            let mut rates = Vec::new();
            let mut row = Vec::new();
            let r = model::residual_row(c, &applied, &layout, &eng.pivot, &mut rates, &mut row);
            ResidualSample {
                foot: c.foot,
                face_normal: c.face_normal,
                deviation: c.face_normal.dot(&(c.q - c.foot)),
                residual: r,
            }
        })
        .collect()
}
