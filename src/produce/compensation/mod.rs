//! Compensation (EFFECTS.md §6, paper section 5): the pre-deformed CAD that, once warped by
//! the print, comes out as the nominal part. CAD (= printer) frame, mm.
//!
//! A *recipe* holds effect instances `u_e` with factors `f_e` (the paper's damping or
//! enhancement factor, default 1). The compensated part is the nominal part mapped by
//!
//! - `negate` (the paper's method): `y = x − Σ_e f_e u_e(x)` (pre-deformed control points
//!   `P_identity − f_e ΔP_e`);
//! - `invert` (default): `y` solves `y + Σ_e f_e u_e(y) = x`, the exact inverse of the scaled
//!   forward model, by Newton's method ([`DisplacementField::inverse`], to 1e-9 mm).
//!
//! With `f_e = 1`, printing `y` through the forward model `x' = y + Σ u_e(y)` gives back `x`
//! exactly with `invert`, and up to `−J_u(x) u(x)` (second order) with `negate`.
//!
//! The map is carried by the mesh ([`crate::geometry::refine`]): a CAD export has few large
//! triangles, and only mapping its corners would carry no curl, so triangles are split where
//! the map bends the surface until the chordal error is below the tolerance (default
//! 0.005 mm).
//! [`plan`] builds the recipes from fit files (factors, dropped effects, several fits of
//! regions of one part, parameters a scan could not determine); [`predict`] runs the
//! compensated mesh through the fitted forward model — a simulated print — and says how far
//! it is predicted to deviate from the nominal, before and after.

pub mod composite;
pub mod plan;
pub mod predict;
pub mod shares;

use std::fmt;
use std::str::FromStr;

use crate::error::ModelError;
use crate::geometry::ffd::{DisplacementField, InverseOptions};
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::refine::{refine, RefineError};
use crate::geometry::Point3;
use crate::model::recipe::Recipe;

pub use crate::geometry::refine::{
    PointMap, RefineOptions, RefineStats, Refined, DEFAULT_MAX_TRIANGLES,
};
pub use composite::{blend_plan, check_regions, predict_regions, NamedRegion, RegionPrediction};
pub use plan::{parse_factor_list, plan, Plan, PlanOptions, PlannedEffect, Uncompensated};
pub use predict::{predict, Deviation, DeviationStats, PredictOptions, Prediction, ProfileBin};

/// Default chordal tolerance of the compensated mesh, mm (EFFECTS.md §6).
pub const DEFAULT_TOLERANCE: f64 = 0.005;
/// Floor of the error-sample spacing, mm.
const MIN_SAMPLE_SPACING: f64 = 0.05;

/// Errors of compensation. Each names the vertex, triangle, file or effect concerned.
#[derive(Debug, thiserror::Error)]
pub enum CompensationError {
    #[error("compensating vertex {vertex} of the CAD mesh: {source}")]
    Vertex {
        vertex: usize,
        #[source]
        source: ModelError,
    },
    /// A point inside a triangle of the mesh being refined (`triangle` indexes the mesh after
    /// `pass` splitting passes; pass 0 is the CAD itself).
    #[error("compensating a point on triangle {triangle} of the CAD mesh after {pass} refinement passes: {source}")]
    Sample {
        triangle: usize,
        pass: usize,
        #[source]
        source: ModelError,
    },
    #[error("the compensated mesh is not valid: {0}")]
    Mesh(#[from] MeshError),
    #[error("tolerance {0} mm must be a positive, finite length")]
    Tolerance(f64),
    #[error("refining to a chordal error of {tolerance} mm needs more than {limit} triangles (raise the tolerance or the triangle limit)")]
    TooManyTriangles { limit: usize, tolerance: f64 },
    #[error("{path}: effect {index} ({effect}): {message}")]
    Fit {
        path: std::path::PathBuf,
        index: usize,
        effect: String,
        message: String,
    },
    /// The fit's views traded with its net (the fit file's `freeform.views_trade`,
    /// `determined: false`): the net's share of the warpage is not known.
    #[error("{path}: {reason}; compensating with its net would apply a split the scan cannot decide: fit a scan as advised, or compensate with --drop freeform (the parameters the fit left null stay uncompensated)")]
    ViewsTrade {
        path: std::path::PathBuf,
        reason: String,
    },
    #[error("predicting the compensated print: {0}")]
    Distance(#[from] crate::geometry::distance::DistanceError),
    #[error("{0}")]
    Option(String),
}

impl From<RefineError> for CompensationError {
    fn from(e: RefineError) -> Self {
        match e {
            RefineError::Vertex { vertex, source } => CompensationError::Vertex { vertex, source },
            RefineError::Sample {
                triangle,
                pass,
                source,
            } => CompensationError::Sample {
                triangle,
                pass,
                source,
            },
            RefineError::Mesh(m) => CompensationError::Mesh(m),
            RefineError::Tolerance(t) => CompensationError::Tolerance(t),
            RefineError::TooManyTriangles {
                limit, tolerance, ..
            } => CompensationError::TooManyTriangles { limit, tolerance },
            e @ RefineError::MaxEdge(_) => CompensationError::Option(e.to_string()),
        }
    }
}

/// How the compensated geometry is computed from the recipe (EFFECTS.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// `y = x − Σ f_e u_e(x)` (the paper's).
    Negate,
    /// `y + Σ f_e u_e(y) = x` (exact inverse).
    #[default]
    Invert,
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Method::Negate => "negate",
            Method::Invert => "invert",
        })
    }
}

impl FromStr for Method {
    type Err = CompensationError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "negate" => Ok(Method::Negate),
            "invert" => Ok(Method::Invert),
            other => Err(CompensationError::Option(format!(
                "unknown compensation method '{other}' (known: negate, invert)"
            ))),
        }
    }
}

/// Fixed-point steps of `invert` where Newton's method fails, and how closely (mm) their
/// best iterate must solve the equation to be kept.
const FALLBACK_FIXED_POINT_STEPS: usize = 200;
const FALLBACK_ACCURACY: f64 = 1e-6;

/// Fixed-point steps tried for an error sample of `invert` before falling back to Newton.
const SAMPLE_FIXED_POINT_STEPS: usize = 12;

/// The compensation map `x ↦ y` of a recipe (factors included) and a method.
#[derive(Clone, Copy, Debug)]
pub struct CompensationMap<'a> {
    recipe: &'a Recipe,
    method: Method,
    inverse: InverseOptions,
    /// mm: how closely an error sample of `invert` must solve its equation.
    sample_accuracy: f64,
}

impl<'a> CompensationMap<'a> {
    pub fn new(recipe: &'a Recipe, method: Method) -> Self {
        CompensationMap {
            recipe,
            method,
            inverse: InverseOptions::default(),
            sample_accuracy: 1e-6,
        }
    }

    /// The same map with error samples of `invert` solved to `mm` (vertices stay at 1e-9).
    pub fn with_sample_accuracy(mut self, mm: f64) -> Self {
        self.sample_accuracy = mm;
        self
    }

    /// The pre-deformed position of the nominal point `x` (CAD frame, mm).
    ///
    /// Where regions meet, the superposed field can jump (an effect applies within its
    /// cuboid grown by a margin, and nowhere else: EFFECTS.md "Conventions"), and Newton's
    /// method may fail, or `x` may have no pre-image at all (it lies in the gap the jump
    /// opens). `invert` then tries the fixed-point iteration `y ← x − Σ f u(y)` and keeps its
    /// best iterate when that solves the equation to 1e-6 mm; failing that, `x` takes the
    /// paper's `negate` position `x − Σ f u(x)`. Such points lie within a jump's height of a
    /// margin's edge; the predicted print shows what they cost.
    pub fn compensate_point(&self, x: &Point3) -> Result<Point3, ModelError> {
        match self.method {
            Method::Negate => Ok(x - self.recipe.displacement(x)),
            Method::Invert => match self.recipe.inverse(x, &self.inverse) {
                Ok(y) => Ok(y),
                Err(ModelError::InverseNoConvergence { .. }) => Ok(self.fixed_point_or_negate(x)),
                Err(e) => Err(e),
            },
        }
    }

    /// See [`CompensationMap::compensate_point`].
    fn fixed_point_or_negate(&self, x: &Point3) -> Point3 {
        let negate = x - self.recipe.displacement(x);
        let residual = |y: &Point3| (y + self.recipe.displacement(y) - x).norm();
        let (mut y, mut best, mut best_r) = (negate, negate, residual(&negate));
        for _ in 0..FALLBACK_FIXED_POINT_STEPS {
            y = x - self.recipe.displacement(&y);
            let r = residual(&y);
            if r < best_r {
                (best, best_r) = (y, r);
            }
            if best_r <= self.inverse.tolerance {
                break;
            }
        }
        if best_r <= FALLBACK_ACCURACY {
            best
        } else {
            negate
        }
    }
}

impl PointMap for CompensationMap<'_> {
    fn map_point(&self, x: &Point3) -> Result<Point3, ModelError> {
        self.compensate_point(x)
    }

    /// For `invert`, the fixed-point iteration `y ← x − Σ f u(y)` (a contraction with rate
    /// `L = |J_u|` ≪ 1 for warpage): a few displacement evaluations instead of Newton steps
    /// with Jacobians; stopped when a step is below the sample accuracy (the error is then
    /// below `L/(1−L)` times that), else solved by Newton.
    fn sample_point(&self, x: &Point3) -> Result<Point3, ModelError> {
        if self.method == Method::Negate {
            return self.compensate_point(x);
        }
        let mut y = x - self.recipe.displacement(x);
        for _ in 0..SAMPLE_FIXED_POINT_STEPS {
            let next = x - self.recipe.displacement(&y);
            let step = (next - y).norm();
            y = next;
            if step <= self.sample_accuracy {
                return Ok(y);
            }
        }
        self.compensate_point(x)
    }
}

/// Options of [`compensate`].
#[derive(Clone, Copy, Debug)]
pub struct CompensateOptions {
    pub method: Method,
    /// Chordal tolerance, mm.
    pub tolerance: f64,
    pub max_triangles: usize,
}

impl Default for CompensateOptions {
    fn default() -> Self {
        CompensateOptions {
            method: Method::Invert,
            tolerance: DEFAULT_TOLERANCE,
            max_triangles: DEFAULT_MAX_TRIANGLES,
        }
    }
}

/// A compensated mesh with the nominal position of each of its vertices (one topology: the
/// refined nominal mesh lies on the nominal CAD surface).
#[derive(Clone, Debug)]
pub struct Compensated {
    /// The refined nominal mesh: the material point of every output vertex.
    pub nominal: TriMesh,
    /// The pre-deformed mesh to print.
    pub mesh: TriMesh,
    pub stats: RefineStats,
}

impl Compensated {
    /// Per output vertex, the unit normal of the refined nominal mesh at its material point
    /// ([`TriMesh::vertex_normals`]) and the pre-deformation along it,
    /// `(y − x)·n` (mm, + outward): how far compensation moved the surface there.
    pub fn predisplacement(&self) -> Vec<(crate::geometry::Vector3, f64)> {
        let normals = self.nominal.vertex_normals();
        self.mesh
            .vertices()
            .iter()
            .zip(self.nominal.vertices())
            .zip(normals)
            .map(|((y, x), n)| (n, (y - x).dot(&n)))
            .collect()
    }
}

/// Compensates `cad` with `recipe` (whose factors are the compensation factors) and refines
/// to `opts.tolerance`.
pub fn compensate(
    cad: &TriMesh,
    recipe: &Recipe,
    opts: &CompensateOptions,
) -> Result<Compensated, CompensationError> {
    // error samples need only be far more accurate than the tolerance
    let map = CompensationMap::new(recipe, opts.method).with_sample_accuracy(1e-3 * opts.tolerance);
    let refine_opts = RefineOptions {
        tolerance: opts.tolerance,
        // Any warpage field needs edges far longer than the tolerance to meet it (the
        // chordal error of an edge ℓ is ℓ²κ/8): shorter ones are only reached at a jump.
        min_edge: opts.tolerance,
        max_triangles: opts.max_triangles,
        sample_spacing: sample_spacing(recipe),
    };
    let r = refine(cad, &map, &refine_opts)?;
    let nominal = TriMesh::new(r.nominal, r.triangles.clone())?;
    let mesh = TriMesh::new(r.mapped, r.triangles)?;
    Ok(Compensated {
        nominal,
        mesh,
        stats: r.stats,
    })
}

/// Half the shortest knot span of any effect of the recipe (mm, at least
/// `MIN_SAMPLE_SPACING`): the field is one polynomial per knot cell, so samples at this
/// spacing see every bend. Infinite for an empty recipe.
pub fn sample_spacing(recipe: &Recipe) -> f64 {
    let mut shortest = f64::INFINITY;
    for it in &recipe.items {
        if it.factor == 0.0 {
            continue;
        }
        for basis in it.instance.ffd().bases() {
            for w in basis.knots().windows(2) {
                let span = w[1] - w[0];
                if span > 0.0 {
                    shortest = shortest.min(span);
                }
            }
        }
    }
    (shortest / 2.0).max(MIN_SAMPLE_SPACING)
}

#[cfg(test)]
mod tests;
