//! Compensation of composite parts (issue 12): fits and recipes whose effects act on regions
//! of any layout on the given CAD (not only the scanned reference part), and the predicted
//! print reported per region. CAD frame, mm.
//!
//! - [`check_regions`]: every effect's region must lie in the CAD — within the bounding box
//!   of its `body`, or of some body — up to [`REGION_TOLERANCE`]; one that does not is an
//!   error naming the file, the effect and the region.
//! - [`predict_regions`]: the surface deviation of the uncompensated and the compensated
//!   print (the same simulated print as [`super::predict`]: area-systematic samples of the
//!   refined nominal surface, printed through the forward model) over the samples whose
//!   nominal point lies in each region's cuboid.
//! - [`blend_plan`]: both recipes of a plan blended into the CAD's material
//!   ([`crate::model::effects::blend`]: where an effect's margin reaches into a neighbouring
//!   feature, its field fades out over the margin), so that the warped and the compensated
//!   composite stay whole.

use std::path::PathBuf;

use rayon::prelude::*;

use super::plan::Plan;
use super::predict::{samples_per_triangle, sub_centroids, DeviationStats, PredictOptions};
use super::{Compensated, CompensationError};
use crate::geometry::distance::MeshDistance;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Point3};
use crate::model::fitfile::FitFile;
use crate::model::recipe::Recipe;
use crate::model::regions::resolve::{describe, holding_body, overreach};
use crate::model::regions::{blend_recipe, bodies, REGION_TOLERANCE};

/// `plan` with its compensation and forward recipes blended into the material of `cad`
/// ([`blend_recipe`]; a part of one feature is unchanged).
pub fn blend_plan(cad: &TriMesh, mut plan: Plan) -> Plan {
    plan.compensation = blend_recipe(cad, &plan.compensation);
    plan.forward = blend_recipe(cad, &plan.forward);
    plan
}

/// A region of the compensated part: its name and cuboid (CAD frame, mm).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct NamedRegion {
    pub name: String,
    pub region: Cuboid,
    /// The effects acting on it.
    pub effects: Vec<String>,
}

/// Checks every effect's region against the CAD's bodies, and returns the regions (by name;
/// an effect without one is named `EFFECT #INDEX` of its file), in order of appearance.
pub fn check_regions(
    cad: &TriMesh,
    fits: &[(PathBuf, FitFile)],
) -> Result<Vec<NamedRegion>, CompensationError> {
    let found = bodies(cad);
    let mut out: Vec<NamedRegion> = Vec::new();
    for (path, fit) in fits {
        for (index, e) in fit.effects.iter().enumerate() {
            let fail = |message: String| CompensationError::Fit {
                path: path.clone(),
                index,
                effect: e.effect.clone(),
                message,
            };
            let label = match &e.name {
                Some(n) => format!("region '{n}'"),
                None => "region".to_string(),
            };
            match e.body {
                Some(b) if b >= found.len() => {
                    return Err(fail(format!(
                        "{label} is on body {b}, but the CAD has {} (numbered from 0)",
                        found.len()
                    )))
                }
                Some(b) => {
                    if let Some(why) = overreach(&e.region, &found[b].bounds) {
                        return Err(fail(format!(
                            "{label} {} lies outside body {b} {} of the CAD: it {why} (tolerance {REGION_TOLERANCE} mm)",
                            describe(&e.region),
                            describe(&found[b].bounds)
                        )));
                    }
                }
                None => {
                    holding_body(&e.region, &found).map_err(|m| fail(format!("{label} {m}")))?;
                }
            }
            let name = e
                .name
                .clone()
                .unwrap_or_else(|| format!("{} #{index}", e.effect));
            match out.iter_mut().find(|r| r.name == name) {
                Some(r) => {
                    if !r.effects.contains(&e.effect) {
                        r.effects.push(e.effect.clone());
                    }
                }
                None => out.push(NamedRegion {
                    name,
                    region: e.region,
                    effects: vec![e.effect.clone()],
                }),
            }
        }
    }
    Ok(out)
}

/// The predicted print over one region.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RegionPrediction {
    pub name: String,
    pub region: Cuboid,
    pub effects: Vec<String>,
    pub samples: usize,
    /// Surface deviation of the uncompensated print, mm.
    pub before: DeviationStats,
    /// Surface deviation of the compensated print, mm.
    pub after: DeviationStats,
}

impl RegionPrediction {
    /// `after / before` of the RMS and the maximum (0 where nothing deviates before).
    pub fn ratios(&self) -> (f64, f64) {
        let r = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        (
            r(self.after.rms, self.before.rms),
            r(self.after.max, self.before.max),
        )
    }
}

/// Triangles per reduction chunk (fixed: the sums do not depend on the thread count).
const CHUNK: usize = 2048;

/// Per region: weight, Σ w d² and max |d|, before and after.
type Acc = Vec<(f64, [f64; 2], [f64; 2], usize)>;

/// The predicted print of `c` under `forward`, per region (see the module doc).
pub fn predict_regions(
    cad: &TriMesh,
    c: &Compensated,
    forward: &Recipe,
    regions: &[NamedRegion],
    opts: &PredictOptions,
) -> Result<Vec<RegionPrediction>, CompensationError> {
    let index = MeshDistance::new(cad)?;
    let nominal = &c.nominal;
    let (sample_area, per_triangle) = samples_per_triangle(nominal, opts.target_samples);
    let n = regions.len();
    let partial: Vec<Acc> = (0..nominal.triangles().len())
        .collect::<Vec<_>>()
        .par_chunks(CHUNK)
        .map(|chunk| {
            let mut acc: Acc = vec![(0.0, [0.0; 2], [0.0; 2], 0); n];
            for &t in chunk {
                let k_t = per_triangle[t];
                if k_t == 0 {
                    continue;
                }
                let x = nominal.triangle(t);
                let y = c.mesh.triangle(t);
                let steps = ((k_t as f64).sqrt().round() as usize).clamp(1, 256);
                let w = k_t as f64 * sample_area / (steps * steps) as f64;
                for b in sub_centroids(steps) {
                    let at = |p: &[Point3; 3]| {
                        Point3::from(p[0].coords * b[0] + p[1].coords * b[1] + p[2].coords * b[2])
                    };
                    let xp = at(&x);
                    let inside: Vec<usize> = (0..n)
                        .filter(|&r| regions[r].region.contains(&xp))
                        .collect();
                    if inside.is_empty() {
                        continue;
                    }
                    let d = [
                        index.closest(&forward.map(&xp)).signed_distance,
                        index.closest(&forward.map(&at(&y))).signed_distance,
                    ];
                    for r in inside {
                        let a = &mut acc[r];
                        a.0 += w;
                        a.3 += 1;
                        for (k, dk) in d.iter().enumerate() {
                            a.1[k] += w * dk * dk;
                            a.2[k] = a.2[k].max(dk.abs());
                        }
                    }
                }
            }
            acc
        })
        .collect();
    let mut total: Acc = vec![(0.0, [0.0; 2], [0.0; 2], 0); n];
    for p in &partial {
        for (t, a) in total.iter_mut().zip(p) {
            t.0 += a.0;
            t.3 += a.3;
            for k in 0..2 {
                t.1[k] += a.1[k];
                t.2[k] = t.2[k].max(a.2[k]);
            }
        }
    }
    Ok(regions
        .iter()
        .zip(&total)
        .map(|(r, a)| {
            let stats = |k: usize| DeviationStats {
                rms: if a.0 > 0.0 {
                    (a.1[k] / a.0).sqrt()
                } else {
                    0.0
                },
                max: a.2[k],
            };
            RegionPrediction {
                name: r.name.clone(),
                region: r.region,
                effects: r.effects.clone(),
                samples: a.3,
                before: stats(0),
                after: stats(1),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests;
