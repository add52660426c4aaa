//! Several parts in one scan (a build job, INTERFACE.md "Regions"): the bodies of the CAD
//! ([`crate::regions::bodies`]) lie loose on the table, each in its own pose, so each is
//! found in every view, registered on its own and fitted with its regions' effects. This
//! module sits above the single-part fit ([`super::fit_effects`]) and leaves its stages
//! alone:
//!
//! 1. every view is segmented once against the sizes of all bodies
//!    ([`crate::segment::segment`]: the table, fixtures and other objects left out, N
//!    clusters given to N bodies);
//! 2. each body's points of every view, the body's own mesh (CAD frame) and the effects of
//!    its regions go to the single-part fit, which registers and fits that body alone;
//! 3. the fit file ([`BodiesFit::fit_file`]) lists `bodies`, one record per body, and at the
//!    top level every body's effects in the order of the regions file (so it stays one
//!    recipe for the whole job) with body 0's registration.
//!
//! A CAD of one body is the single-part fit unchanged. CAD frame, mm.

use indexmap::IndexMap;

use super::spec::{on_regions, EffectSpec};
use super::{fit_effects, Fit, FitError, FitOptions, LeftOut, View};
use crate::fitfile::{BodyRecord, FitFile, ResidualSummary};
use crate::geometry::{Cuboid, Point3};
use crate::mesh::TriMesh;
use crate::progress::Progress;
use crate::regions::{bodies, Body, ResolvedRegion};
use crate::segment::{BodySize, SegmentOptions, Segmentation};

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
/// doc). `regions` come from [`crate::regions::Regions::resolve`] on the same CAD. With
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
                bounds: crate::regions::resolve::describe(&b.bounds),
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
    /// Per body, its points (scan frame).
    points: Vec<Vec<Point3>>,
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
    let finite: Vec<Point3> = view
        .points
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .copied()
        .collect();
    let seg =
        crate::segment::segment(&finite, sizes, opts).map_err(|source| FitError::Clutter {
            view: view.name.clone(),
            source,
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
    Ok(SplitView {
        name: view.name.clone(),
        points,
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

    /// The fit file: with one body, the single-part fit file; with several, the `bodies`
    /// records, every body's effects at the top level in the regions file's order, body 0's
    /// registration and views, and the residual over all bodies.
    pub fn fit_file(
        &self,
        cad_name: &str,
        factors: IndexMap<String, serde_json::Value>,
    ) -> FitFile {
        if let [only] = self.bodies.as_slice() {
            return crate::report::fit_file(&only.fit, cad_name, factors);
        }
        let files: Vec<FitFile> = self
            .bodies
            .iter()
            .map(|b| crate::report::fit_file(&b.fit, cad_name, IndexMap::new()))
            .collect();
        let mut placed: Vec<(usize, crate::fitfile::EffectRecord)> = self
            .bodies
            .iter()
            .zip(&files)
            .flat_map(|(b, f)| b.order.iter().copied().zip(f.effects.iter().cloned()))
            .collect();
        placed.sort_by_key(|(k, _)| *k);
        let mut file = FitFile::new(placed.into_iter().map(|(_, e)| e).collect());
        file.registration = files[0].registration;
        file.views = files[0].views.clone();
        file.residual = Some(joint_residual(&self.bodies));
        file.factors = factors;
        file.extra.insert("cad".into(), serde_json::json!(cad_name));
        file.bodies = self
            .bodies
            .iter()
            .zip(files)
            .map(|(b, f)| {
                let mut extra = f.extra;
                extra.shift_remove("cad");
                BodyRecord {
                    index: b.index,
                    bounds: b.bounds,
                    registration: f.registration,
                    views: f.views,
                    effects: f.effects,
                    residual: f.residual,
                    extra,
                }
            })
            .collect();
        file
    }

    /// The summary on the terminal: each body's, headed by its index.
    pub fn summary(&self, output: &std::path::Path) -> String {
        if let [only] = self.bodies.as_slice() {
            return crate::report::summary(&only.fit, output);
        }
        let mut s = String::new();
        for b in &self.bodies {
            s.push_str(&format!(
                "body {} ({:.1} × {:.1} × {:.1} mm):\n",
                b.index,
                b.bounds.extent()[0],
                b.bounds.extent()[1],
                b.bounds.extent()[2]
            ));
            for line in crate::report::summary(&b.fit, output).lines() {
                if !line.starts_with("wrote ") {
                    s.push_str(&format!("  {line}\n"));
                }
            }
        }
        s.push_str(&format!("wrote {}\n", output.display()));
        s
    }
}

/// The residual over all bodies: points and inliers summed, RMS over all inliers.
fn joint_residual(bodies: &[BodyFit]) -> ResidualSummary {
    let n_inliers: usize = bodies.iter().map(|b| b.fit.n_inliers).sum();
    let mean_sq = |f: &dyn Fn(&Fit) -> f64| {
        let s: f64 = bodies
            .iter()
            .map(|b| f(&b.fit).powi(2) * b.fit.n_inliers as f64)
            .sum();
        (s / n_inliers.max(1) as f64).sqrt()
    };
    ResidualSummary {
        rms: mean_sq(&|f| f.rms),
        n_points: bodies.iter().map(|b| b.fit.n_points).sum(),
        n_inliers,
        rms_before: Some(mean_sq(&|f| f.rms_rigid)),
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
