//! The topology of the refinement: the undirected edges of a triangle list, Rivara's
//! longest-edge closure and the four bisection patterns of a triangle.

use crate::geometry::Point3;

/// The undirected edges of a triangle list: half-edge `3t + i` runs from corner `i` to
/// corner `i + 1` of triangle `t`. Edge ids follow the sorted vertex pair `(lo, hi)`.
pub(super) struct EdgeTable {
    /// Edge id of every half-edge.
    edge_of: Vec<u32>,
    /// Vertex pair `(lo, hi)` of every edge.
    ends: Vec<[u32; 2]>,
    /// Half-edges grouped by edge: those of edge `e` are `grouped[start[e]..start[e+1]]`.
    grouped: Vec<u32>,
    start: Vec<u32>,
}

impl EdgeTable {
    pub(super) fn build(triangles: &[[u32; 3]], n_vertices: usize) -> EdgeTable {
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
    pub(super) fn len(&self) -> usize {
        self.ends.len()
    }
    #[inline]
    pub(super) fn edge_of(&self, half_edge: usize) -> u32 {
        self.edge_of[half_edge]
    }
    /// The first triangle (in index order) that has edge `e`.
    pub(super) fn first_triangle(&self, e: u32) -> usize {
        self.half_edges(e)
            .iter()
            .map(|&h| (h / 3) as usize)
            .min()
            .unwrap_or(0)
    }
    pub(super) fn half_edges(&self, e: u32) -> &[u32] {
        let e = e as usize;
        &self.grouped[self.start[e] as usize..self.start[e + 1] as usize]
    }
    /// Nominal midpoint, computed from the ordered pair so both sides get the same bits.
    pub(super) fn midpoint(&self, e: u32, nominal: &[Point3]) -> Point3 {
        let [lo, hi] = self.ends[e as usize];
        nominal[lo as usize] + (nominal[hi as usize] - nominal[lo as usize]) * 0.5
    }
}

/// Local index `i` of the longest edge (corner `i` → `i + 1`) in nominal coordinates; ties
/// go to the lowest index.
pub(super) fn longest_edge(tri: &[u32; 3], nominal: &[Point3]) -> usize {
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
pub(super) fn close_longest_edge(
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
/// midpoint, `n` that of `bc` and `k` that of `ca`. Orientation is kept. The children are
/// the first `count` of the array (no allocation: the budget counts millions of them).
pub(super) fn split(tri: &[u32; 3], mids: &[u32; 3], l: usize) -> ([[u32; 3]; 4], usize) {
    let a = tri[l];
    let b = tri[(l + 1) % 3];
    let c = tri[(l + 2) % 3];
    let m = mids[l];
    let n = mids[(l + 1) % 3];
    let k = mids[(l + 2) % 3];
    debug_assert_ne!(m, u32::MAX, "closure marks the longest edge");
    let none = [0u32; 3];
    match (n != u32::MAX, k != u32::MAX) {
        (false, false) => ([[a, m, c], [m, b, c], none, none], 2),
        (true, false) => ([[a, m, c], [m, b, n], [m, n, c], none], 3),
        (false, true) => ([[a, m, k], [k, m, c], [m, b, c], none], 3),
        (true, true) => ([[a, m, k], [k, m, c], [m, b, n], [m, n, c]], 4),
    }
}
