//! Crack-free refinement of a triangle mesh, by splitting edges at midpoints shared by both
//! sides (the mesh stays closed), in `geometry` so that every command that refines a CAD
//! shares it: to a longest edge ([`split_to_edge`]: `warp`, the simulator, the surface samples
//! of the freeform net and of the correction shares; see [`mod@split`]), and adaptively to a
//! chordal tolerance under a point map `M` ([`refine`]: compensation, EFFECTS.md §6: "a curved
//! field cannot be carried by large flat triangles"; `warp --tolerance`). The rest of this
//! page is the chordal refinement.
//!
//! Every vertex carries its nominal position `x` (on the input surface, mm) and its mapped
//! position `M(x)`. The output surface is the flat triangle through the mapped corners; the
//! *mapped surface* is `M` applied to the nominal triangle. The chordal error of a triangle is
//! estimated at sample points with barycentric weights `w`:
//!
//! `e(w) = | n̂ · (M(Σ wᵢ xᵢ) − Σ wᵢ M(xᵢ)) |`,
//!
//! with `n̂` the unit normal of the mapped triangle: the distance of the mapped surface point
//! from the plane of the output triangle. Tangential differences are left out on purpose —
//! they slide the surface within itself and change no geometry (a field that varies along a
//! face, like shrinkage on the top face, needs no refinement).
//!
//! Samples: a barycentric grid of `n` steps per edge (`n` even, at least 2, so that the edge
//! midpoint is on the grid; `n ≈ longest edge / sample_spacing`, capped at [`MAX_STEPS`]),
//! plus the centroid when `n = 2`. The spacing comes from the field's finest feature (the
//! shortest knot span of the effects), so that a bump narrower than a big CAD triangle is
//! not missed between samples. On a triangle smaller than the spacing the map is close to
//! quadratic, and for a quadratic map the interpolation error at barycentric `w` is
//! `−Σ_{i<j} wᵢwⱼ Q_ij` (`Q_ij` the quadratic form on edge `ij`): the centroid error is then
//! `4/9` of the sum of the signed edge-midpoint errors, and is taken from them instead of
//! being mapped. Each edge midpoint is mapped once for both of its triangles. Samples go
//! through [`PointMap::sample_point`] (for `invert`, a cheaper fixed-point solve to 1e-3 of
//! the tolerance); vertices, and the midpoints that become vertices, through
//! [`PointMap::map_point`] at full accuracy.
//!
//! Refinement splits *edges*, never triangles alone, so neighbours always agree (no
//! T-junctions, no cracks). Per pass:
//! 1. every new triangle is evaluated; an edge whose samples exceed the tolerance is marked,
//!    and if only the interior does, the triangle's longest edge is marked;
//! 2. closure (Rivara's longest-edge rule): a triangle with any marked edge gets its longest
//!    edge marked too, propagated to neighbours until nothing changes — this keeps the angles
//!    bounded under repeated splitting;
//! 3. every marked edge gets one midpoint vertex `(x_a + x_b)/2`, mapped once (shared by both
//!    sides); each triangle is split by one of the four longest-edge bisection patterns
//!    (1, 2, 3 or 4 children, orientation kept).
//!
//! A triangle whose longest nominal edge is shorter than `min_edge` is not split on its own
//! account (it may still be split for a neighbour): this bounds the work where the field is
//! discontinuous (an effect's margin boundary), and such triangles are counted as
//! *unresolved*. Untouched triangles are never re-evaluated: a flat region keeps its big
//! triangles.
//!
//! Evaluations run in parallel per edge and per triangle; results are collected in index
//! order and every decision is made sequentially, so the output does not depend on the number
//! of threads.

use rayon::prelude::*;

mod chordal;
pub mod split;
mod table;

pub use split::{refined_within, split_count, split_to_edge};

use crate::error::ModelError;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::Point3;
use chordal::{evaluate, TriangleEval};
use table::{close_longest_edge, longest_edge, split, EdgeTable};

/// Largest number of grid steps per edge of one triangle's error samples.
pub const MAX_STEPS: usize = 64;

/// Default limit on the triangles of a refined mesh (`compensate` and `warp`).
pub const DEFAULT_MAX_TRIANGLES: usize = 20_000_000;

/// A point map `x ↦ M(x)` (mm → mm), e.g. the compensation map or a recipe's warp.
pub trait PointMap: Sync {
    /// `M(x)`, to full accuracy: used for every vertex of the output.
    fn map_point(&self, x: &Point3) -> Result<Point3, ModelError>;
    /// `M(x)` at an error sample: may be cheaper, but must agree with [`PointMap::map_point`]
    /// to far below the tolerance. Default: `map_point`.
    fn sample_point(&self, x: &Point3) -> Result<Point3, ModelError> {
        self.map_point(x)
    }
}

impl<F: Fn(&Point3) -> Result<Point3, ModelError> + Sync> PointMap for F {
    fn map_point(&self, x: &Point3) -> Result<Point3, ModelError> {
        self(x)
    }
}

/// Stopping rules and sampling of [`refine`].
#[derive(Clone, Copy, Debug)]
pub struct RefineOptions {
    /// Largest chordal error (mm) of an output triangle against the mapped surface.
    pub tolerance: f64,
    /// Triangles with a longest nominal edge below this (mm) are not split on their own.
    pub min_edge: f64,
    /// The refinement fails rather than produce more triangles than this.
    pub max_triangles: usize,
    /// Target distance (mm) between error samples on a big triangle.
    pub sample_spacing: f64,
}

/// What the refinement did.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RefineStats {
    pub input_triangles: usize,
    pub output_triangles: usize,
    pub output_vertices: usize,
    /// Splitting passes made.
    pub passes: usize,
    /// Largest estimated chordal error (mm) of an output triangle.
    pub max_chordal_error: f64,
    /// Output triangles still above the tolerance (below `min_edge`, not split further).
    pub unresolved_triangles: usize,
    /// Point-map evaluations spent (vertices, midpoints and samples).
    pub map_evaluations: usize,
}

/// The refined mesh: nominal and mapped positions of every vertex, one topology.
#[derive(Clone, Debug)]
pub struct Refined {
    pub nominal: Vec<Point3>,
    pub mapped: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
    pub stats: RefineStats,
}

/// Why a mesh could not be refined. Each names the vertex or triangle concerned, or the
/// limit and the criterion that exceeds it.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    #[error("mapping vertex {vertex} of the mesh: {source}")]
    Vertex {
        vertex: usize,
        #[source]
        source: ModelError,
    },
    /// A point inside a triangle of the mesh being refined (`triangle` indexes the mesh after
    /// `pass` splitting passes; pass 0 is the input itself).
    #[error("mapping a point on triangle {triangle} of the mesh after {pass} refinement passes: {source}")]
    Sample {
        triangle: usize,
        pass: usize,
        #[source]
        source: ModelError,
    },
    #[error("the refined mesh is not valid: {0}")]
    Mesh(#[from] MeshError),
    #[error("tolerance {0} mm must be a positive, finite length")]
    Tolerance(f64),
    #[error("longest edge {0} mm must be a positive, finite length, above a millionth of the part's coordinates")]
    MaxEdge(f64),
    /// More than `limit` triangles needed, refining to edges of `max_edge` or to the chordal
    /// error `tolerance` (the other infinite); `input`: the triangles of the input mesh.
    #[error("{}", too_many(*.limit, *.input, *.max_edge, *.tolerance))]
    TooManyTriangles {
        limit: usize,
        input: usize,
        max_edge: f64,
        tolerance: f64,
    },
}

fn too_many(limit: usize, input: usize, max_edge: f64, tolerance: f64) -> String {
    if input > limit {
        return format!("the mesh has {input} triangles, more than the limit of {limit}");
    }
    let criterion = if max_edge.is_finite() {
        format!("edges of at most {max_edge} mm")
    } else {
        format!("a chordal error of {tolerance} mm")
    };
    format!(
        "refining the mesh of {input} triangles to {criterion} needs more than {limit} triangles"
    )
}

/// Maps every vertex of `mesh` and refines until every output triangle's chordal error is at
/// most `opts.tolerance` (or its edges are below `opts.min_edge`). The topology of `mesh` is
/// kept: a closed, consistently oriented input gives a closed, consistently oriented output.
pub fn refine(
    mesh: &TriMesh,
    map: &impl PointMap,
    opts: &RefineOptions,
) -> Result<Refined, RefineError> {
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return Err(RefineError::Tolerance(opts.tolerance));
    }
    let spacing = if opts.sample_spacing.is_finite() && opts.sample_spacing > 0.0 {
        opts.sample_spacing
    } else {
        f64::INFINITY
    };
    let nominal = mesh.vertices().to_vec();
    let mapped: Vec<Point3> = map_all(map, &nominal, false)
        .map_err(|(vertex, source)| RefineError::Vertex { vertex, source })?;
    let n_triangles = mesh.triangles().len();
    let mut state = Refinement {
        evaluations: nominal.len(),
        nominal,
        mapped,
        triangles: mesh.triangles().to_vec(),
        fresh: vec![true; n_triangles],
        error: vec![0.0f64; n_triangles],
        input_triangles: n_triangles,
        passes: 0,
    };
    loop {
        let edges = EdgeTable::build(&state.triangles, state.nominal.len());
        let edge_mid = state.sample_midpoints(&edges, map)?;
        let mut edge_marked = state.evaluate_fresh(&edges, &edge_mid, map, opts, spacing)?;
        if !edge_marked.iter().any(|m| *m) {
            break;
        }
        state.passes += 1;
        close_longest_edge(&state.triangles, &state.nominal, &edges, &mut edge_marked);
        state.split_marked(&edges, &edge_marked, map, opts)?;
    }
    let error = &state.error;
    let max_chordal_error = error.iter().copied().fold(0.0, f64::max);
    let unresolved_triangles = error.iter().filter(|e| **e > opts.tolerance).count();
    Ok(Refined {
        stats: RefineStats {
            input_triangles: n_triangles,
            output_triangles: state.triangles.len(),
            output_vertices: state.nominal.len(),
            passes: state.passes,
            max_chordal_error,
            unresolved_triangles,
            map_evaluations: state.evaluations,
        },
        nominal: state.nominal,
        mapped: state.mapped,
        triangles: state.triangles,
    })
}

/// The mesh being refined: vertices (nominal and mapped), triangles, which triangles are new
/// since the last evaluation and each one's estimated chordal error.
struct Refinement {
    nominal: Vec<Point3>,
    mapped: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    fresh: Vec<bool>,
    error: Vec<f64>,
    evaluations: usize,
    input_triangles: usize,
    passes: usize,
}

impl Refinement {
    /// The mapped midpoints of the edges of new triangles (samples now, vertices if the edge
    /// splits), per edge; `None` for the edges of untouched triangles.
    fn sample_midpoints(
        &mut self,
        edges: &EdgeTable,
        map: &impl PointMap,
    ) -> Result<Vec<Option<Point3>>, RefineError> {
        let wanted: Vec<u32> = (0..edges.len() as u32)
            .filter(|&e| {
                edges
                    .half_edges(e)
                    .iter()
                    .any(|&h| self.fresh[(h / 3) as usize])
            })
            .collect();
        let wanted_points: Vec<Point3> = wanted
            .iter()
            .map(|&e| edges.midpoint(e, &self.nominal))
            .collect();
        let wanted_mapped =
            map_all(map, &wanted_points, true).map_err(|(i, source)| RefineError::Sample {
                triangle: edges.first_triangle(wanted[i]),
                pass: self.passes,
                source,
            })?;
        self.evaluations += wanted.len();
        let mut edge_mid: Vec<Option<Point3>> = vec![None; edges.len()];
        for (e, m) in wanted.iter().zip(wanted_mapped) {
            edge_mid[*e as usize] = Some(m);
        }
        Ok(edge_mid)
    }

    /// Evaluates every new triangle (in parallel, gathered in index order) and returns the
    /// edges to split.
    fn evaluate_fresh(
        &mut self,
        edges: &EdgeTable,
        edge_mid: &[Option<Point3>],
        map: &impl PointMap,
        opts: &RefineOptions,
        spacing: f64,
    ) -> Result<Vec<bool>, RefineError> {
        let todo: Vec<usize> = (0..self.triangles.len())
            .filter(|&t| self.fresh[t])
            .collect();
        let (nominal, mapped, triangles) = (&self.nominal, &self.mapped, &self.triangles);
        let passes = self.passes;
        let evals: Vec<Result<TriangleEval, RefineError>> = todo
            .par_iter()
            .map(|&t| {
                let tri = triangles[t];
                let mids = std::array::from_fn(|i| {
                    let e = edges.edge_of(3 * t + i);
                    edge_mid[e as usize]
                });
                evaluate(&tri, nominal, mapped, &mids, map, opts, spacing).map_err(|source| {
                    RefineError::Sample {
                        triangle: t,
                        pass: passes,
                        source,
                    }
                })
            })
            .collect();
        let mut edge_marked = vec![false; edges.len()];
        for (&t, ev) in todo.iter().zip(evals) {
            let ev = ev?;
            self.evaluations += ev.evaluations;
            self.error[t] = ev.error;
            self.fresh[t] = false;
            for (i, marked) in ev.marks.iter().enumerate() {
                if *marked {
                    edge_marked[edges.edge_of(3 * t + i) as usize] = true;
                }
            }
        }
        Ok(edge_marked)
    }

    /// Splits every marked edge at its midpoint (one vertex per edge, in edge order, mapped
    /// to full accuracy) and every triangle by its bisection pattern; refuses before
    /// allocating when the result would exceed `opts.max_triangles`.
    fn split_marked(
        &mut self,
        edges: &EdgeTable,
        edge_marked: &[bool],
        map: &impl PointMap,
        opts: &RefineOptions,
    ) -> Result<(), RefineError> {
        let extra: usize = (0..self.triangles.len())
            .map(|t| {
                (0..3)
                    .filter(|&i| edge_marked[edges.edge_of(3 * t + i) as usize])
                    .count()
            })
            .sum();
        if self.triangles.len() + extra > opts.max_triangles {
            return Err(RefineError::TooManyTriangles {
                limit: opts.max_triangles,
                input: self.input_triangles,
                max_edge: f64::INFINITY,
                tolerance: opts.tolerance,
            });
        }
        let split_edges: Vec<u32> = (0..edges.len() as u32)
            .filter(|&e| edge_marked[e as usize])
            .collect();
        let split_points: Vec<Point3> = split_edges
            .iter()
            .map(|&e| edges.midpoint(e, &self.nominal))
            .collect();
        let split_mapped =
            map_all(map, &split_points, false).map_err(|(i, source)| RefineError::Sample {
                triangle: edges.first_triangle(split_edges[i]),
                pass: self.passes,
                source,
            })?;
        self.evaluations += split_edges.len();
        let mut mid_vertex = vec![u32::MAX; edges.len()];
        for ((e, p), m) in split_edges.iter().zip(split_points).zip(split_mapped) {
            mid_vertex[*e as usize] = self.nominal.len() as u32;
            self.nominal.push(p);
            self.mapped.push(m);
        }

        let mut next = Vec::with_capacity(self.triangles.len() + extra);
        let mut next_fresh = Vec::with_capacity(self.triangles.len() + extra);
        let mut next_error = Vec::with_capacity(self.triangles.len() + extra);
        for (t, tri) in self.triangles.iter().enumerate() {
            let mids: [u32; 3] =
                std::array::from_fn(|i| mid_vertex[edges.edge_of(3 * t + i) as usize]);
            if mids.iter().all(|&m| m == u32::MAX) {
                next.push(*tri);
                next_fresh.push(false);
                next_error.push(self.error[t]);
                continue;
            }
            let l = longest_edge(tri, &self.nominal);
            let (children, count) = split(tri, &mids, l);
            for child in &children[..count] {
                next.push(*child);
                next_fresh.push(true);
                next_error.push(0.0);
            }
        }
        self.triangles = next;
        self.fresh = next_fresh;
        self.error = next_error;
        Ok(())
    }
}

/// Maps `points` in parallel (as error samples when `samples`); the first failure in index
/// order is returned with its index.
fn map_all(
    map: &impl PointMap,
    points: &[Point3],
    samples: bool,
) -> Result<Vec<Point3>, (usize, ModelError)> {
    let one = |p: &Point3| {
        if samples {
            map.sample_point(p)
        } else {
            map.map_point(p)
        }
    };
    match points
        .par_iter()
        .map(one)
        .collect::<Result<Vec<Point3>, ModelError>>()
    {
        Ok(mapped) => Ok(mapped),
        Err(any) => {
            // which failure rayon stopped at is not fixed: report the first one
            for (i, p) in points.iter().enumerate() {
                if let Err(e) = one(p) {
                    return Err((i, e));
                }
            }
            Err((0, any))
        }
    }
}

#[cfg(test)]
mod tests;
