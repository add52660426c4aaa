//! Several parts in one scan (a build job, INTERFACE.md "Regions"): the bodies of the CAD
//! ([`crate::model::regions::bodies`]) lie loose on the table, each in its own pose, so each is
//! found in every view, registered on its own and fitted with its regions' effects. This
//! module sits above the single-part fit ([`super::fit_effects`]) and leaves its stages
//! alone:
//!
//! 1. every view is segmented once against the sizes of all bodies
//!    ([`crate::scan::segment::segment`]: the table, fixtures and other objects left out, N
//!    clusters given to N bodies);
//! 2. each body's points of every view, the body's own mesh (CAD frame) and the effects of
//!    its regions go to the single-part fit, which registers and fits that body alone;
//! 3. the fit file ([`BodiesFit::fit_file`], made by [`crate::fit::report`]) lists `bodies`, one record per body, and at the
//!    top level every body's effects in the order of the regions file (so it stays one
//!    recipe for the whole job) with body 0's registration.
//!
//! A CAD of one body is the single-part fit unchanged. CAD frame, mm.

use super::spec::{on_regions, EffectSpec};
use super::{fit_effects, Fit, FitError, FitOptions, LeftOut, View};

use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Point3};
use crate::io::PointWeights;
use crate::model::regions::{bodies, Body, ResolvedRegion};
use crate::progress::Progress;
use crate::scan::segment::{BodySize, SegmentOptions, Segmentation};

/// The fit of one body of the job.
#[derive(Clone, Debug)]
pub struct BodyFit {
    /// The body's index (INTERFACE.md numbering).
    pub index: usize,
    /// Its bounding box, CAD frame, mm.
    pub bounds: Cuboid,
    /// The body's own mesh (CAD frame), what it was fitted against.
    pub mesh: TriMesh,
    /// Its views' registrations (scan → CAD frame), effects and figures.
    pub fit: Fit,
    /// For each of `fit.effects`, its place in the regions file's order of effects.
    pub order: Vec<usize>,
}

/// The fit of every body of a job, in body order.
#[derive(Clone, Debug)]
pub struct BodiesFit {
    pub bodies: Vec<BodyFit>,
}

/// Progress of one body's fit as a share of the whole: body `k` of `n` advances its own
/// slice of a bar of `n · SLICE` steps.
struct Slice<'a> {
    inner: &'a dyn Progress,
    len: std::sync::atomic::AtomicU64,
    done: std::sync::atomic::AtomicU64,
}

const SLICE: u64 = 1000;

impl Progress for Slice<'_> {
    fn set_length(&self, len: u64) {
        self.len
            .store(len.max(1), std::sync::atomic::Ordering::Relaxed);
    }
    fn inc(&self, delta: u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let len = self.len.load(Relaxed).max(1);
        let before = self.done.fetch_add(delta, Relaxed);
        let after = (before + delta).min(len);
        let steps = |d: u64| d.min(len) * SLICE / len;
        self.inner.inc(steps(after) - steps(before));
    }
}

/// Registers and fits every body of `cad` with the effects of its regions (see the module
/// doc). `regions` come from [`crate::model::regions::Regions::resolve`] on the same CAD. With
/// several bodies every body needs a region, the views need the segmentation
/// (`opts.segment`) and no initial registration (each body has its own pose).
pub fn fit_bodies(
    cad: &TriMesh,
    views: &[View],
    regions: &[ResolvedRegion],
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<BodiesFit, FitError> {
    let found = bodies(cad);
    let specs = on_regions(regions);
    if found.len() <= 1 {
        let fit = fit_effects(cad, views, &specs, opts, progress)?;
        return Ok(BodiesFit::single(cad, fit));
    }
    let seg_opts = check_job(&found, &specs, views, opts)?;
    let meshes = found
        .iter()
        .map(|b| b.mesh(cad).map_err(|e| FitError::Mesh(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    let sizes: Vec<BodySize> = meshes.iter().map(BodySize::of_mesh).collect();
    let split = views
        .iter()
        .map(|v| split_view(v, &sizes, seg_opts))
        .collect::<Result<Vec<_>, _>>()?;
    progress.set_length(SLICE * found.len() as u64);
    let single = FitOptions {
        segment: None,
        ..opts.clone()
    };
    let mut out = Vec::with_capacity(found.len());
    for (body, mesh) in found.iter().zip(meshes) {
        let b = body.index;
        let order: Vec<usize> = (0..specs.len())
            .filter(|&k| specs[k].body == Some(b))
            .collect();
        let body_specs: Vec<EffectSpec> = order.iter().map(|&k| specs[k].clone()).collect();
        let body_views: Vec<View> = split
            .iter()
            .map(|s| View {
                name: s.name.clone(),
                points: s.points[b].clone(),
                weights: s.weights[b].clone(),
                initial: None,
            })
            .collect();
        let slice = Slice {
            inner: progress,
            len: 1.into(),
            done: 0.into(),
        };
        let mut fit =
            fit_effects(&mesh, &body_views, &body_specs, &single, &slice).map_err(|source| {
                FitError::Body {
                    body: b,
                    source: Box::new(source),
                }
            })?;
        for (vf, s) in fit.views.iter_mut().zip(&split) {
            let mut left = s.left_out(b);
            left.append(&mut vf.left_out);
            vf.left_out = left;
        }
        out.push(BodyFit {
            index: b,
            bounds: body.bounds,
            mesh,
            fit,
            order,
        });
    }
    Ok(BodiesFit { bodies: out })
}

/// The checks of a job before any work: every body has a region, the views carry no
/// initial pose, the segmentation is on (it returns its options).
fn check_job<'a>(
    found: &[Body],
    specs: &[EffectSpec],
    views: &[View],
    opts: &'a FitOptions,
) -> Result<&'a SegmentOptions, FitError> {
    for b in found {
        if !specs.iter().any(|s| s.body == Some(b.index)) {
            return Err(FitError::BodyWithoutRegion {
                bodies: found.len(),
                body: b.index,
                bounds: crate::model::regions::resolve::describe(&b.bounds),
            });
        }
    }
    if views.iter().any(|v| v.initial.is_some()) {
        return Err(FitError::BodiesWithInitialPose(found.len()));
    }
    opts.segment
        .as_ref()
        .ok_or(FitError::BodiesNeedSegmentation(found.len()))
}

/// A view split into the bodies' points, with what was left out.
struct SplitView {
    name: String,
    /// Per body, its points (scan frame) and their weights.
    points: Vec<Vec<Point3>>,
    weights: Vec<Option<PointWeights>>,
    segmentation: Segmentation,
    non_finite: usize,
}

impl SplitView {
    /// What the fit of body `b` left out of this view before it began: the clutter, and the
    /// other bodies' points.
    fn left_out(&self, b: usize) -> Vec<LeftOut> {
        let mut out = Vec::new();
        if self.non_finite > 0 {
            out.push(LeftOut {
                count: self.non_finite,
                reason: "a coordinate is not a finite number".into(),
            });
        }
        out.extend(self.segmentation.left_out.iter().map(|l| LeftOut {
            count: l.points,
            reason: l.reason_text(),
        }));
        for (k, pts) in self.points.iter().enumerate() {
            if k != b && !pts.is_empty() {
                out.push(LeftOut {
                    count: pts.len(),
                    reason: format!("body {k}"),
                });
            }
        }
        out
    }
}

fn split_view(
    view: &View,
    sizes: &[BodySize],
    opts: &SegmentOptions,
) -> Result<SplitView, FitError> {
    let is_finite: Vec<bool> = (view.points.iter())
        .map(|p| p.iter().all(|c| c.is_finite()))
        .collect();
    let finite: Vec<Point3> = (view.points.iter().zip(&is_finite))
        .filter(|(_, f)| **f)
        .map(|(p, _)| *p)
        .collect();
    let finite_weights = view.weights.as_ref().map(|w| w.select(&is_finite));
    let seg = crate::scan::segment::segment(&finite, sizes, opts).map_err(|source| {
        FitError::Clutter {
            view: view.name.clone(),
            source: Box::new(source),
        }
    })?;
    if seg.unchanged {
        // nothing to separate: the bodies' points cannot be told apart
        return Err(FitError::BodiesNotSeparated {
            view: view.name.clone(),
            bodies: sizes.len(),
        });
    }
    let points = (0..sizes.len())
        .map(|b| seg.body_points(&finite, b))
        .collect();
    let weights = (0..sizes.len())
        .map(|b| (finite_weights.as_ref()).map(|w| w.select(&seg.body_mask(finite.len(), b))))
        .collect();
    Ok(SplitView {
        name: view.name.clone(),
        points,
        weights,
        non_finite: view.points.len() - finite.len(),
        segmentation: seg,
    })
}

impl BodiesFit {
    /// The fit of a part of one body (`cad`) as a job.
    pub fn single(cad: &TriMesh, fit: Fit) -> BodiesFit {
        BodiesFit {
            bodies: vec![BodyFit {
                index: 0,
                bounds: cad.bounding_box(),
                mesh: cad.clone(),
                order: (0..fit.effects.len()).collect(),
                fit,
            }],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::Counter;

    /// Each body's fit advances its own slice of the bar: whatever length it sets, its end
    /// is `SLICE` steps on, and overshooting its length moves nothing further.
    #[test]
    fn a_body_advances_its_slice_of_the_bar() {
        let bar = Counter::new();
        bar.set_length(2 * SLICE);
        for len in [7u64, 1234] {
            let s = Slice {
                inner: &bar,
                len: 1.into(),
                done: 0.into(),
            };
            s.set_length(len);
            for _ in 0..len + 5 {
                s.inc(1);
            }
        }
        assert_eq!(bar.position(), 2 * SLICE);
        assert_eq!(bar.fraction(), 1.0);
    }
}
