//! Refinement to a longest edge `h` (mm), counted before anything is allocated.
//!
//! A CAD export is made of slivers — a SolidWorks STL has triangles 94 mm long and a tenth
//! of a millimetre wide, fans across whole faces, cylinders of 100:1 strips. Splitting every
//! edge of such a mesh uniformly into `n²` (`n` from the longest edge) makes billions of
//! triangles; longest-edge bisection alone makes `3` children per halving of a sliver, about
//! `(ℓ/h)^1.6` triangles for a sliver of length `ℓ`. Here:
//!
//! - **every edge** of the mesh, and of what it is split into, is halved at its midpoint
//!   `(a + b)/2` (the same bits from either side) until no piece is longer than
//!   `θ = 0.9 h`. An edge's points depend only on its two ends, so two triangles that share
//!   an edge split it alike: the mesh stays closed, and no vertex leaves the input surface;
//! - a **sliver** — a triangle whose height over its longest edge `AB` is at most `0.43 h` —
//!   becomes one strip between the points of `AB` and those of `A → C → B`, zipped in the
//!   order of their feet on `AB`: `n + m − 2` triangles for `n` and `m` pieces, about
//!   `4 ℓ / h`. A rung of the strip spans at most one piece along `AB` (`≤ θ`) and the height
//!   (`≤ 0.43 h`), so it is at most `√(0.9² + 0.43²) h = 0.9975 h`;
//! - any other triangle with an edge longer than `θ` is split by longest-edge bisection (the
//!   patterns of [`super::refine`], every edge longer than `θ` at once), and its children
//!   again, slivers among them as slivers.
//!
//! So no output edge is longer than `h`, and every input triangle is refined on its own: the
//! count of the output is the sum over the input triangles, known without building anything
//! ([`split_count`]: the same recursion with a counter that stops just past the limit). New
//! vertices are welded by their bits and the edge (or, inside a triangle, the triangle) they
//! lie on; the input's vertices keep their indices and come first. Sequential, so the output
//! does not depend on the number of threads.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use super::table::{longest_edge, split};
use super::RefineError;
use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

/// Pieces of an edge are at most this times `h`.
const PIECE: f64 = 0.9;
/// A triangle whose height over its longest edge is at most this times `h` is a sliver.
const SLIVER: f64 = 0.43;
/// The longest edge may not be shorter than this times the largest coordinate: below it the
/// midpoints of an edge run out of bits.
const RESOLUTION: f64 = 1e-9;

/// The triangles [`split_to_edge`] makes of `mesh` for edges of at most `max_edge` (mm),
/// counted up to `limit + 1`: a result above `limit` means "more than `limit`" (and so does
/// a `max_edge` below the resolution of the coordinates, see [`split_to_edge`]). Work
/// `O(min(count, limit))`, memory a few dozen triangles.
pub fn split_count(mesh: &TriMesh, max_edge: f64, limit: usize) -> usize {
    let mut counter = Counter {
        count: 0,
        stop: limit.saturating_add(1),
    };
    if !resolvable(mesh, max_edge) {
        return counter.stop;
    }
    Splitter::new(max_edge).run(mesh, &mut counter);
    counter.count
}

/// Whether edges of `max_edge` can be made of `mesh`: positive, and above a billionth of its
/// largest coordinate (below, halving an edge runs out of bits). Infinity is: nothing is
/// split.
fn resolvable(mesh: &TriMesh, max_edge: f64) -> bool {
    let scale = mesh
        .vertices()
        .iter()
        .map(|p| p.coords.amax())
        .fold(1.0, f64::max);
    max_edge > RESOLUTION * scale
}

/// `mesh` with no edge longer than `max_edge` (mm), every long edge split at shared midpoints
/// (see the module doc): closed stays closed, the surface is the input's. Refused before
/// anything is allocated when that needs more than `max_triangles` triangles.
pub fn split_to_edge(
    mesh: &TriMesh,
    max_edge: f64,
    max_triangles: usize,
) -> Result<TriMesh, RefineError> {
    if !(max_edge.is_finite() && resolvable(mesh, max_edge)) {
        return Err(RefineError::MaxEdge(max_edge));
    }
    let needed = split_count(mesh, max_edge, max_triangles);
    if needed > max_triangles {
        return Err(RefineError::TooManyTriangles {
            limit: max_triangles,
            input: mesh.triangles().len(),
            max_edge,
            tolerance: f64::INFINITY,
        });
    }
    let mut builder = Builder {
        vertices: mesh.vertices().to_vec(),
        triangles: Vec::with_capacity(needed),
        on_edges: HashMap::default(),
        inside: HashMap::default(),
    };
    Splitter::new(max_edge).run(mesh, &mut builder);
    Ok(TriMesh::new(builder.vertices, builder.triangles)?)
}

/// `mesh` split to the finest edge `max_edge · 2ᵏ` (k = 0, 1, …) whose refinement stays within
/// `max_triangles`, with that edge; once the edge reaches the mesh's longest, the mesh itself
/// (whatever its size: it is the input's). For samples of a surface, whose number must not
/// grow with a large part beyond what memory allows: a coarser edge samples it all the same.
pub fn refined_within(
    mesh: &TriMesh,
    max_edge: f64,
    max_triangles: usize,
) -> Result<(TriMesh, f64), RefineError> {
    if !(max_edge > 0.0 && max_edge.is_finite()) {
        return Err(RefineError::MaxEdge(max_edge));
    }
    let longest = (0..mesh.triangles().len())
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            (b - a).norm().max((c - b).norm()).max((a - c).norm())
        })
        .fold(0.0, f64::max);
    let mut edge = max_edge;
    while edge < longest {
        if split_count(mesh, edge, max_triangles) <= max_triangles {
            return Ok((split_to_edge(mesh, edge, max_triangles)?, edge));
        }
        edge *= 2.0;
    }
    Ok((mesh.clone(), edge))
}

/// Which vertex a point is, for welding: an input vertex, a point on input edge `(lo, hi)`,
/// or a point inside the input triangle being split (with the point's bits).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Key {
    Input(u32),
    Edge(u32, u32, [u64; 3]),
    Inside([u64; 3]),
}

/// What an edge of a piece lies on: an input edge `(lo, hi)`, or the inside of the input
/// triangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Support {
    Edge(u32, u32),
    Inside,
}

#[derive(Clone, Copy, Debug)]
struct Vtx {
    p: Point3,
    key: Key,
}

/// A piece of an input triangle: its corners (in the input's winding) and what its edges
/// (corner `i` → `i + 1`) lie on.
#[derive(Clone, Copy, Debug)]
struct Piece {
    v: [Vtx; 3],
    s: [Support; 3],
}

/// Where the pieces go: counted, or welded into the output.
trait Sink {
    /// `n` more triangles; `false` to stop (over the limit).
    fn add(&mut self, n: usize) -> bool;
    /// How many more triangles may come (the counter stops past it).
    fn room(&self) -> usize;
    /// Whether the triangles themselves are wanted (else only [`Sink::add`] is called).
    fn wants_triangles(&self) -> bool;
    fn triangle(&mut self, t: [Vtx; 3]);
    /// The triangles `tris` of `points` (a strip: each point looked up once).
    fn triangles(&mut self, points: &[Vtx], tris: &[[u32; 3]]);
    /// The next pieces belong to another input triangle.
    fn next_input(&mut self) {}
}

struct Counter {
    count: usize,
    stop: usize,
}

impl Sink for Counter {
    fn add(&mut self, n: usize) -> bool {
        self.count = self.count.saturating_add(n).min(self.stop);
        self.count < self.stop
    }
    fn room(&self) -> usize {
        self.stop - self.count
    }
    fn wants_triangles(&self) -> bool {
        false
    }
    fn triangle(&mut self, _t: [Vtx; 3]) {}
    fn triangles(&mut self, _points: &[Vtx], _tris: &[[u32; 3]]) {}
}

/// The output: the input's vertices, then each new one where it first appears. Points on
/// input edges are found again by edge and bits; points inside an input triangle only
/// while that triangle is being split (the index is emptied after it).
struct Builder {
    vertices: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    on_edges: HashMap<(u32, u32, [u64; 3]), u32, BuildHasherDefault<WordHasher>>,
    inside: HashMap<[u64; 3], u32, BuildHasherDefault<WordHasher>>,
}

/// A multiply-rotate hash of whole words (that of rustc's `FxHasher`): the keys are the
/// mesh's own indices and coordinates, so no flooding to guard against, and it is several
/// times cheaper than SipHash, which the welding of millions of vertices spends most on.
#[derive(Default)]
struct WordHasher(u64);

impl WordHasher {
    fn add(&mut self, word: u64) {
        self.0 = (self.0.rotate_left(5) ^ word).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

impl Hasher for WordHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.add(u64::from_le_bytes(word));
        }
    }
    fn write_u32(&mut self, i: u32) {
        self.add(u64::from(i));
    }
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

impl Builder {
    fn vertex(&mut self, v: &Vtx) -> u32 {
        let next = self.vertices.len() as u32;
        let id = match v.key {
            Key::Input(i) => return i,
            Key::Edge(lo, hi, b) => *self.on_edges.entry((lo, hi, b)).or_insert(next),
            Key::Inside(b) => *self.inside.entry(b).or_insert(next),
        };
        if id == next {
            self.vertices.push(v.p);
        }
        id
    }
}

impl Sink for Builder {
    fn add(&mut self, _n: usize) -> bool {
        true
    }
    fn room(&self) -> usize {
        usize::MAX
    }
    fn wants_triangles(&self) -> bool {
        true
    }
    fn triangle(&mut self, t: [Vtx; 3]) {
        let ids = t.map(|v| self.vertex(&v));
        self.triangles.push(ids);
    }
    fn triangles(&mut self, points: &[Vtx], tris: &[[u32; 3]]) {
        let ids: Vec<u32> = points.iter().map(|v| self.vertex(v)).collect();
        self.triangles
            .extend(tris.iter().map(|t| t.map(|k| ids[k as usize])));
    }
    fn next_input(&mut self) {
        // clearing costs the capacity: a map grown by one large triangle is dropped instead,
        // so that the many small ones after it do not each pay for it
        if self.inside.capacity() > 4 * self.inside.len().max(256) {
            self.inside = HashMap::default();
        } else if !self.inside.is_empty() {
            self.inside.clear();
        }
    }
}

fn bits(p: &Point3) -> [u64; 3] {
    // +0.0 and −0.0 are the same point
    [
        (p.x + 0.0).to_bits(),
        (p.y + 0.0).to_bits(),
        (p.z + 0.0).to_bits(),
    ]
}

/// The recursion of the module doc, for one `h`.
struct Splitter {
    /// Longest piece of an edge, `PIECE · h`.
    theta: f64,
    /// Height of a sliver, `SLIVER · h`.
    sliver: f64,
}

impl Splitter {
    fn new(h: f64) -> Splitter {
        Splitter {
            theta: PIECE * h,
            sliver: SLIVER * h,
        }
    }

    /// Every input triangle, in order, into `sink`, until the sink stops.
    fn run(&self, mesh: &TriMesh, sink: &mut impl Sink) {
        let mut stack: Vec<Piece> = Vec::new();
        for tri in mesh.triangles() {
            sink.next_input();
            let v = tri.map(|i| Vtx {
                p: mesh.vertices()[i as usize],
                key: Key::Input(i),
            });
            let s = std::array::from_fn(|i| {
                let (a, b) = (tri[i], tri[(i + 1) % 3]);
                Support::Edge(a.min(b), a.max(b))
            });
            stack.push(Piece { v, s });
            while let Some(piece) = stack.pop() {
                if !self.piece(&piece, sink, &mut stack) {
                    return;
                }
            }
        }
    }

    /// One piece: kept, zipped into a strip, or bisected (its children onto `stack`).
    fn piece(&self, pc: &Piece, sink: &mut impl Sink, stack: &mut Vec<Piece>) -> bool {
        let p = pc.v.map(|v| v.p);
        let long: [bool; 3] = std::array::from_fn(|i| (p[(i + 1) % 3] - p[i]).norm() > self.theta);
        if !long.iter().any(|l| *l) {
            sink.triangle(pc.v);
            return sink.add(1);
        }
        let l = longest_edge(&[0, 1, 2], &p);
        let base = p[(l + 1) % 3] - p[l];
        let height = base.cross(&(p[(l + 2) % 3] - p[l])).norm() / base.norm();
        if height <= self.sliver {
            return self.strip(pc, l, sink);
        }
        // local vertices: the corners 0, 1, 2 and the midpoint 3 + i of each long edge i
        let mut v = [pc.v[0], pc.v[1], pc.v[2], pc.v[0], pc.v[0], pc.v[0]];
        let mut mids = [u32::MAX; 3];
        for i in 0..3 {
            if long[i] {
                v[3 + i] = midpoint(&pc.v[i], &pc.v[(i + 1) % 3], pc.s[i]);
                mids[i] = 3 + i as u32;
            }
        }
        // what a child's edge x → y lies on: the piece's edge i when both ends are its
        // corners or midpoint, else the inside
        let support = |x: u32, y: u32| -> Support {
            (0..3)
                .find(|&i| {
                    let on = |z: u32| z == i as u32 || z == ((i + 1) % 3) as u32 || z == mids[i];
                    on(x) && on(y)
                })
                .map_or(Support::Inside, |i| pc.s[i])
        };
        let (children, n) = split(&[0, 1, 2], &mids, l);
        for c in children[..n].iter().rev() {
            stack.push(Piece {
                v: c.map(|i| v[i as usize]),
                s: std::array::from_fn(|i| support(c[i], c[(i + 1) % 3])),
            });
        }
        true
    }

    /// A sliver with longest edge `l` (corner `l` = A → `l + 1` = B, C the third) as one strip
    /// between the points of AB and those of A → C → B.
    fn strip(&self, pc: &Piece, l: usize, sink: &mut impl Sink) -> bool {
        let (a, b, c) = (pc.v[l], pc.v[(l + 1) % 3], pc.v[(l + 2) % 3]);
        let (s_ab, s_bc, s_ca) = (pc.s[l], pc.s[(l + 1) % 3], pc.s[(l + 2) % 3]);
        if !sink.wants_triangles() {
            // each count stops just past the room left: a strip has at least as many
            // triangles as pieces on any one of its sides
            let cap = sink.room().saturating_add(2);
            let n = self.pieces(&a.p, &b.p, cap);
            let m = self.pieces(&a.p, &c.p, cap) + self.pieces(&c.p, &b.p, cap);
            return sink.add(n + m - 2);
        }
        let side = self.points(&a, &b, s_ab);
        let mut other = self.points(&a, &c, s_ca);
        other.pop();
        other.extend(self.points(&c, &b, s_bc));
        let ab = b.p - a.p;
        let foot = |v: &Vtx| (v.p - a.p).dot(&ab) / ab.norm_squared();
        let (n, m) = (side.len() - 1, other.len() - 1);
        // the triangles as indices into side ++ other: side[i] is i, other[j] is n + 1 + j
        let o = |j: usize| (n + 1 + j) as u32;
        let mut tris: Vec<[u32; 3]> = Vec::with_capacity(n + m - 2);
        tris.push([0, 1, o(1)]);
        let (mut i, mut j) = (1, 1);
        while i < n - 1 || j < m - 1 {
            let along_side = j == m - 1 || (i < n - 1 && foot(&side[i + 1]) <= foot(&other[j + 1]));
            if along_side {
                tris.push([i as u32, i as u32 + 1, o(j)]);
                i += 1;
            } else {
                tris.push([i as u32, o(j + 1), o(j)]);
                j += 1;
            }
        }
        tris.push([n as u32 - 1, n as u32, o(m - 1)]);
        let mut points = side;
        points.extend(other);
        sink.triangles(&points, &tris);
        sink.add(tris.len())
    }

    /// The pieces the edge `a`–`b` is halved into, counted up to `cap`.
    fn pieces(&self, a: &Point3, b: &Point3, cap: usize) -> usize {
        let mut count = 0;
        let mut stack = vec![(*a, *b)];
        while let Some((x, y)) = stack.pop() {
            if (y - x).norm() <= self.theta {
                count += 1;
                if count >= cap {
                    return count;
                }
            } else {
                let m = Point3::from((x.coords + y.coords) * 0.5);
                stack.push((m, y));
                stack.push((x, m));
            }
        }
        count
    }

    /// The points of the edge `a`–`b` halved to pieces of at most θ, from `a` to `b`.
    fn points(&self, a: &Vtx, b: &Vtx, s: Support) -> Vec<Vtx> {
        let mut out = vec![*a];
        let mut stack = vec![(*a, *b)];
        while let Some((x, y)) = stack.pop() {
            if (y.p - x.p).norm() <= self.theta {
                out.push(y);
            } else {
                let m = midpoint(&x, &y, s);
                stack.push((m, y));
                stack.push((x, m));
            }
        }
        out
    }
}

/// The midpoint of `a`–`b` (the same bits in either order), on what the edge lies on.
fn midpoint(a: &Vtx, b: &Vtx, s: Support) -> Vtx {
    let p = Point3::from((a.p.coords + b.p.coords) * 0.5);
    let key = match s {
        Support::Edge(lo, hi) => Key::Edge(lo, hi, bits(&p)),
        Support::Inside => Key::Inside(bits(&p)),
    };
    Vtx { p, key }
}
