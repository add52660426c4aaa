//! Adaptive, crack-free refinement of a triangle mesh under a point map `M` (EFFECTS.md §6:
//! "a curved field cannot be carried by large flat triangles").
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

use super::CompensationError;
use crate::error::ModelError;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Point3, Vector3};

/// Largest number of grid steps per edge of one triangle's error samples.
pub const MAX_STEPS: usize = 64;

/// A point map `x ↦ M(x)` (mm → mm), e.g. the compensation map.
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

/// Maps every vertex of `mesh` and refines until every output triangle's chordal error is at
/// most `opts.tolerance` (or its edges are below `opts.min_edge`). The topology of `mesh` is
/// kept: a closed, consistently oriented input gives a closed, consistently oriented output.
pub fn refine(
    mesh: &TriMesh,
    map: &impl PointMap,
    opts: &RefineOptions,
) -> Result<Refined, CompensationError> {
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return Err(CompensationError::Tolerance(opts.tolerance));
    }
    let spacing = if opts.sample_spacing.is_finite() && opts.sample_spacing > 0.0 {
        opts.sample_spacing
    } else {
        f64::INFINITY
    };
    let nominal = mesh.vertices().to_vec();
    let mapped: Vec<Point3> = map_all(map, &nominal, false)
        .map_err(|(vertex, source)| CompensationError::Vertex { vertex, source })?;
    let n_triangles = mesh.triangles().len();
    let mut state = Refinement {
        evaluations: nominal.len(),
        nominal,
        mapped,
        triangles: mesh.triangles().to_vec(),
        fresh: vec![true; n_triangles],
        error: vec![0.0f64; n_triangles],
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
    passes: usize,
}

impl Refinement {
    /// The mapped midpoints of the edges of new triangles (samples now, vertices if the edge
    /// splits), per edge; `None` for the edges of untouched triangles.
    fn sample_midpoints(
        &mut self,
        edges: &EdgeTable,
        map: &impl PointMap,
    ) -> Result<Vec<Option<Point3>>, CompensationError> {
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
        let wanted_mapped = map_all(map, &wanted_points, true).map_err(|(i, source)| {
            CompensationError::Sample {
                triangle: edges.first_triangle(wanted[i]),
                pass: self.passes,
                source,
            }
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
    ) -> Result<Vec<bool>, CompensationError> {
        let todo: Vec<usize> = (0..self.triangles.len())
            .filter(|&t| self.fresh[t])
            .collect();
        let (nominal, mapped, triangles) = (&self.nominal, &self.mapped, &self.triangles);
        let passes = self.passes;
        let evals: Vec<Result<TriangleEval, CompensationError>> = todo
            .par_iter()
            .map(|&t| {
                let tri = triangles[t];
                let mids = std::array::from_fn(|i| {
                    let e = edges.edge_of(3 * t + i);
                    edge_mid[e as usize]
                });
                evaluate(&tri, nominal, mapped, &mids, map, opts, spacing).map_err(|source| {
                    CompensationError::Sample {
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
    ) -> Result<(), CompensationError> {
        let extra: usize = (0..self.triangles.len())
            .map(|t| {
                (0..3)
                    .filter(|&i| edge_marked[edges.edge_of(3 * t + i) as usize])
                    .count()
            })
            .sum();
        if self.triangles.len() + extra > opts.max_triangles {
            return Err(CompensationError::TooManyTriangles {
                limit: opts.max_triangles,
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
        let split_mapped = map_all(map, &split_points, false).map_err(|(i, source)| {
            CompensationError::Sample {
                triangle: edges.first_triangle(split_edges[i]),
                pass: self.passes,
                source,
            }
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
            for child in split(tri, &mids, l) {
                next.push(child);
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

/// The undirected edges of a triangle list: half-edge `3t + i` runs from corner `i` to
/// corner `i + 1` of triangle `t`. Edge ids follow the sorted vertex pair `(lo, hi)`.
struct EdgeTable {
    /// Edge id of every half-edge.
    edge_of: Vec<u32>,
    /// Vertex pair `(lo, hi)` of every edge.
    ends: Vec<[u32; 2]>,
    /// Half-edges grouped by edge: those of edge `e` are `grouped[start[e]..start[e+1]]`.
    grouped: Vec<u32>,
    start: Vec<u32>,
}

impl EdgeTable {
    fn build(triangles: &[[u32; 3]], n_vertices: usize) -> EdgeTable {
        let n_half = 3 * triangles.len();
        let ends_of = |h: usize| -> (u32, u32) {
            let tri = &triangles[h / 3];
            let (a, b) = (tri[h % 3], tri[(h + 1) % 3]);
            if a < b {
                (a, b)
            } else {
                (b, a)
            }
        };
        // counting sort of the half-edges by their lower vertex, then a stable sort of each
        // (small) bucket by the upper one: half-edges grouped by (lo, hi), in index order
        let mut bucket = vec![0u32; n_vertices + 1];
        for h in 0..n_half {
            bucket[ends_of(h).0 as usize + 1] += 1;
        }
        for v in 0..n_vertices {
            bucket[v + 1] += bucket[v];
        }
        let mut order = vec![0u32; n_half];
        let mut fill = bucket.clone();
        for h in 0..n_half {
            let lo = ends_of(h).0 as usize;
            order[fill[lo] as usize] = h as u32;
            fill[lo] += 1;
        }
        for v in 0..n_vertices {
            let group = &mut order[bucket[v] as usize..bucket[v + 1] as usize];
            if group.len() > 1 {
                group.sort_by_key(|&h| ends_of(h as usize).1);
            }
        }
        let mut edge_of = vec![0u32; n_half];
        let mut ends: Vec<[u32; 2]> = Vec::with_capacity(n_half / 2 + 1);
        let mut start = Vec::with_capacity(n_half / 2 + 2);
        for (k, &h) in order.iter().enumerate() {
            let (lo, hi) = ends_of(h as usize);
            if ends.last() != Some(&[lo, hi]) {
                start.push(k as u32);
                ends.push([lo, hi]);
            }
            edge_of[h as usize] = (ends.len() - 1) as u32;
        }
        start.push(n_half as u32);
        EdgeTable {
            edge_of,
            ends,
            grouped: order,
            start,
        }
    }
    fn len(&self) -> usize {
        self.ends.len()
    }
    #[inline]
    fn edge_of(&self, half_edge: usize) -> u32 {
        self.edge_of[half_edge]
    }
    /// The first triangle (in index order) that has edge `e`.
    fn first_triangle(&self, e: u32) -> usize {
        self.half_edges(e)
            .iter()
            .map(|&h| (h / 3) as usize)
            .min()
            .unwrap_or(0)
    }
    fn half_edges(&self, e: u32) -> &[u32] {
        let e = e as usize;
        &self.grouped[self.start[e] as usize..self.start[e + 1] as usize]
    }
    /// Nominal midpoint, computed from the ordered pair so both sides get the same bits.
    fn midpoint(&self, e: u32, nominal: &[Point3]) -> Point3 {
        let [lo, hi] = self.ends[e as usize];
        nominal[lo as usize] + (nominal[hi as usize] - nominal[lo as usize]) * 0.5
    }
}

/// Local index `i` of the longest edge (corner `i` → `i + 1`) in nominal coordinates; ties
/// go to the lowest index.
fn longest_edge(tri: &[u32; 3], nominal: &[Point3]) -> usize {
    let len_sq =
        |i: usize| (nominal[tri[(i + 1) % 3] as usize] - nominal[tri[i] as usize]).norm_squared();
    let (l0, l1, l2) = (len_sq(0), len_sq(1), len_sq(2));
    if l0 >= l1 && l0 >= l2 {
        0
    } else if l1 >= l2 {
        1
    } else {
        2
    }
}

/// Rivara's closure: a triangle with a marked edge has its longest edge marked, propagated
/// across neighbours until stable.
fn close_longest_edge(
    triangles: &[[u32; 3]],
    nominal: &[Point3],
    edges: &EdgeTable,
    marked: &mut [bool],
) {
    let has_mark =
        |t: usize, marked: &[bool]| (0..3).any(|i| marked[edges.edge_of(3 * t + i) as usize]);
    let mut stack: Vec<usize> = (0..triangles.len())
        .filter(|&t| has_mark(t, marked))
        .rev()
        .collect();
    while let Some(t) = stack.pop() {
        let l = longest_edge(&triangles[t], nominal);
        let e = edges.edge_of(3 * t + l) as usize;
        if marked[e] || !has_mark(t, marked) {
            continue;
        }
        marked[e] = true;
        for &h in edges.half_edges(e as u32) {
            stack.push((h / 3) as usize);
        }
    }
}

/// The children of `tri` whose edges have midpoint vertices `mids[i]` (`u32::MAX`: not
/// split); the longest edge `l` is split whenever any is. Longest-edge bisection patterns,
/// with the triangle rotated to `(a, b, c)` so that `ab` is the longest edge, `m` its
/// midpoint, `n` that of `bc` and `k` that of `ca`. Orientation is kept.
fn split(tri: &[u32; 3], mids: &[u32; 3], l: usize) -> Vec<[u32; 3]> {
    let a = tri[l];
    let b = tri[(l + 1) % 3];
    let c = tri[(l + 2) % 3];
    let m = mids[l];
    let n = mids[(l + 1) % 3];
    let k = mids[(l + 2) % 3];
    debug_assert_ne!(m, u32::MAX, "closure marks the longest edge");
    match (n != u32::MAX, k != u32::MAX) {
        (false, false) => vec![[a, m, c], [m, b, c]],
        (true, false) => vec![[a, m, c], [m, b, n], [m, n, c]],
        (false, true) => vec![[a, m, k], [k, m, c], [m, b, c]],
        (true, true) => vec![[a, m, k], [k, m, c], [m, b, n], [m, n, c]],
    }
}

/// The error estimate of one triangle and the edges it wants split.
struct TriangleEval {
    marks: [bool; 3],
    error: f64,
    evaluations: usize,
}

/// Estimates the chordal error of `tri` (see the module doc). `mids[i]` is the mapped
/// midpoint of edge `i` where already known.
fn evaluate(
    tri: &[u32; 3],
    nominal: &[Point3],
    mapped: &[Point3],
    mids: &[Option<Point3>; 3],
    map: &impl PointMap,
    opts: &RefineOptions,
    spacing: f64,
) -> Result<TriangleEval, ModelError> {
    let x: [Point3; 3] = std::array::from_fn(|i| nominal[tri[i] as usize]);
    let y: [Point3; 3] = std::array::from_fn(|i| mapped[tri[i] as usize]);
    let normal = (y[1] - y[0]).cross(&(y[2] - y[0]));
    let longest = (0..3)
        .map(|i| (x[(i + 1) % 3] - x[i]).norm())
        .fold(0.0, f64::max);
    let splittable = longest >= opts.min_edge;
    let nn = normal.norm();
    if !(nn > 0.0 && nn.is_finite()) {
        // the map collapsed this triangle: split it if it can be, else the mesh check reports it
        return Ok(TriangleEval {
            marks: [splittable; 3],
            error: f64::INFINITY,
            evaluations: 0,
        });
    }
    let n_hat: Vector3 = normal / nn;
    let steps = if longest / spacing > MAX_STEPS as f64 {
        MAX_STEPS
    } else {
        (2 * ((longest / (2.0 * spacing)).ceil() as usize)).clamp(2, MAX_STEPS)
    };
    let mut evaluations = 0;
    let mut err_at = |w: [f64; 3]| -> Result<f64, ModelError> {
        let p = Point3::from(x[0].coords * w[0] + x[1].coords * w[1] + x[2].coords * w[2]);
        let lin = y[0].coords * w[0] + y[1].coords * w[1] + y[2].coords * w[2];
        evaluations += 1;
        Ok(n_hat.dot(&(map.sample_point(&p)?.coords - lin)))
    };
    let mut edge_err = [0.0f64; 3];
    // signed error at each edge midpoint
    let mut mid_err = [0.0f64; 3];
    for (i, e_err) in edge_err.iter_mut().enumerate() {
        let (ia, ib) = (i, (i + 1) % 3);
        for s in 1..steps {
            let err = if 2 * s == steps {
                let e = match mids[i] {
                    Some(m) => {
                        let lin = (y[ia].coords + y[ib].coords) * 0.5;
                        n_hat.dot(&(m.coords - lin))
                    }
                    None => err_at(edge_weights(ia, ib, 0.5))?,
                };
                mid_err[i] = e;
                e
            } else {
                err_at(edge_weights(ia, ib, s as f64 / steps as f64))?
            };
            *e_err = e_err.max(err.abs());
        }
    }
    let mut interior = 0.0f64;
    if steps == 2 && longest <= spacing {
        // For a map that is quadratic over the triangle, the interpolation error at
        // barycentric w is −Σ_{i<j} wᵢwⱼ Q_ij, so the centroid error is 4/9 of the sum of the
        // three (signed) edge-midpoint errors: no evaluation needed on a small triangle.
        interior = (4.0 / 9.0) * (mid_err[0] + mid_err[1] + mid_err[2]).abs();
    } else if steps == 2 {
        interior = err_at([1.0 / 3.0; 3])?.abs();
    } else {
        let inv = 1.0 / steps as f64;
        for i in 1..steps {
            for j in 1..(steps - i) {
                let (w1, w2) = (j as f64 * inv, i as f64 * inv);
                interior = interior.max(err_at([1.0 - w1 - w2, w1, w2])?.abs());
            }
        }
    }
    let error = interior.max(edge_err[0]).max(edge_err[1]).max(edge_err[2]);
    let mut marks = [false; 3];
    if splittable && error > opts.tolerance {
        for i in 0..3 {
            marks[i] = edge_err[i] > opts.tolerance;
        }
        if !marks.iter().any(|m| *m) {
            marks[longest_edge(&[0, 1, 2], &x)] = true;
        }
    }
    Ok(TriangleEval {
        marks,
        error,
        evaluations,
    })
}

/// Barycentric weights of the point `t` of the way from corner `a` to corner `b`.
fn edge_weights(a: usize, b: usize, t: f64) -> [f64; 3] {
    let mut w = [0.0; 3];
    w[a] = 1.0 - t;
    w[b] = t;
    w
}
