//! A body built from axis-aligned boxes, as those boxes, and its cavities. CAD frame, mm.
//!
//! 1. **Faces.** Every triangle must face along ±X, ±Y or ±Z (within 1e-6 of the axis); its
//!    plane's coordinate joins that axis' planes (merged within 1e-6 of the body's size).
//!    A triangle that does not is a curved or slanted surface: the body is not a union of
//!    axis-aligned boxes ([`NotBoxes::Slanted`]).
//! 2. **Cells.** The planes cut the bounding box into a grid of cells; a cell is material
//!    when the winding number of the mesh's Z faces above a point inside it is one. The
//!    cells' volume must equal the mesh's volume, or the mesh is not a closed solid of boxes.
//! 3. **Boxes.** The material cells are covered by boxes, greedily, the best remaining box
//!    first, under three orders of "best": largest volume; longest side, then volume; largest
//!    footprint (X·Y), then volume. The partition with the fewest boxes wins, then the one
//!    with the largest sum of squared volumes (the fewer, bigger pieces a designer would
//!    name). A bar with a tower on it is the bar and the tower, whatever the tower's height.
//! 4. **Cavities.** Empty cells within the bounding box that are enclosed within their
//!    layer (not connected to the box's sides through empty cells of the same layer) hold
//!    loose powder that the part cannot shrink onto; connected (6-neighbour) groups of them
//!    are the cavities, each with the boxes that bound it.

use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Point3};

/// Most planes per axis the decomposition handles (a CAD of boxes has a few).
pub const MAX_PLANES: usize = 40;

/// Why a body is not decomposed into boxes.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum NotBoxes {
    #[error("triangle {triangle} faces ({nx:.3}, {ny:.3}, {nz:.3}), not along an axis: the surface is curved or slanted")]
    Slanted {
        triangle: usize,
        nx: f64,
        ny: f64,
        nz: f64,
    },
    #[error("{planes} distinct face planes across {axis} (at most {MAX_PLANES} are decomposed)")]
    TooManyPlanes { axis: &'static str, planes: usize },
    #[error("the body is not a valid mesh: {0}")]
    Mesh(String),
    #[error("the faces do not close a solid of boxes (cells hold {cells:.3} mm³, the mesh {mesh:.3} mm³)")]
    NotSolid { cells: f64, mesh: f64 },
}

/// A laterally enclosed pocket of empty cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Cavity {
    pub bounds: Cuboid,
    /// Its volume, mm³.
    pub volume: f64,
    /// Whether it runs through the body from bottom to top (a frame's cavity).
    pub through_z: bool,
    /// The boxes (indices into [`Decomposition::boxes`]) that touch it across X or Y.
    pub walls: Vec<usize>,
}

/// A body as boxes and cavities.
#[derive(Clone, Debug, PartialEq)]
pub struct Decomposition {
    pub boxes: Vec<Cuboid>,
    pub cavities: Vec<Cavity>,
    pub bounds: Cuboid,
}

/// The cell grid of a body.
struct Grid {
    planes: [Vec<f64>; 3],
    n: [usize; 3],
    material: Vec<bool>,
}

impl Grid {
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }
    fn cuboid(&self, lo: [usize; 3], hi: [usize; 3]) -> Cuboid {
        Cuboid {
            min: std::array::from_fn(|a| self.planes[a][lo[a]]),
            max: std::array::from_fn(|a| self.planes[a][hi[a]]),
        }
    }
    fn cell_volume(&self, i: usize, j: usize, k: usize) -> f64 {
        let p = &self.planes;
        (p[0][i + 1] - p[0][i]) * (p[1][j + 1] - p[1][j]) * (p[2][k + 1] - p[2][k])
    }
}

/// Decomposes one body (a closed mesh) into boxes and cavities.
pub fn decompose(body: &TriMesh) -> Result<Decomposition, NotBoxes> {
    let grid = grid(body)?;
    let boxes = best_partition(&grid);
    let cavities = cavities(&grid, &boxes);
    Ok(Decomposition {
        boxes: boxes.iter().map(|(lo, hi)| grid.cuboid(*lo, *hi)).collect(),
        cavities,
        bounds: body.bounding_box(),
    })
}

fn grid(body: &TriMesh) -> Result<Grid, NotBoxes> {
    let bounds = body.bounding_box();
    let eps = 1e-6 * bounds.diagonal().max(1.0);
    let mut coords: [Vec<f64>; 3] = Default::default();
    let mut z_faces: Vec<usize> = Vec::new();
    for t in 0..body.triangles().len() {
        let n = body.normal(t);
        let Some(a) = (0..3).find(|&a| n[a].abs() > 1.0 - 1e-6) else {
            return Err(NotBoxes::Slanted {
                triangle: t,
                nx: n.x,
                ny: n.y,
                nz: n.z,
            });
        };
        let tri = body.triangle(t);
        coords[a].push((tri[0][a] + tri[1][a] + tri[2][a]) / 3.0);
        if a == 2 {
            z_faces.push(t);
        }
    }
    let planes: [Vec<f64>; 3] = std::array::from_fn(|a| {
        let mut c = std::mem::take(&mut coords[a]);
        c.push(bounds.min[a]);
        c.push(bounds.max[a]);
        c.sort_by(f64::total_cmp);
        let mut out: Vec<f64> = Vec::new();
        for v in c {
            match out.last() {
                Some(&l) if v - l <= eps => {}
                _ => out.push(v),
            }
        }
        // the outermost planes are the bounds exactly
        if let Some(f) = out.first_mut() {
            *f = bounds.min[a];
        }
        if let Some(l) = out.last_mut() {
            *l = bounds.max[a];
        }
        out
    });
    for (a, p) in planes.iter().enumerate() {
        if p.len() > MAX_PLANES {
            return Err(NotBoxes::TooManyPlanes {
                axis: ["X", "Y", "Z"][a],
                planes: p.len(),
            });
        }
    }
    let n = [0, 1, 2].map(|a| planes[a].len() - 1);
    let mut g = Grid {
        planes,
        n,
        material: vec![false; n[0] * n[1] * n[2]],
    };
    fill_cells(&mut g, body, &z_faces);
    let cells: f64 = (0..n[2])
        .flat_map(|k| (0..n[1]).flat_map(move |j| (0..n[0]).map(move |i| (i, j, k))))
        .filter(|&(i, j, k)| g.material[g.index(i, j, k)])
        .map(|(i, j, k)| g.cell_volume(i, j, k))
        .sum();
    let mesh = body.signed_volume();
    if (cells - mesh).abs() > 1e-6 * mesh.abs().max(1.0) {
        return Err(NotBoxes::NotSolid { cells, mesh });
    }
    Ok(g)
}

/// Points inside a cell (fractions of its sides) where the winding is taken: the first
/// that lies on no edge of a Z face's projection (a face split along a diagonal would
/// otherwise count twice or not at all).
const PROBES: [(f64, f64); 4] = [
    (0.5123457, 0.5377219),
    (0.3119, 0.6791),
    (0.6952, 0.2241),
    (0.4187, 0.1733),
];

/// Marks the material cells: per column of cells, the signed crossings of the Z faces above
/// a probe point (+1 leaving upward, −1 entering); a cell is material where one more face
/// leaves than enters above it.
fn fill_cells(g: &mut Grid, body: &TriMesh, z_faces: &[usize]) {
    let [nx, ny, nz] = g.n;
    let (px, py, pz) = (&g.planes[0], &g.planes[1], &g.planes[2]);
    let at = |p: &[f64], i: usize, f: f64| p[i] + f * (p[i + 1] - p[i]);
    let mut in_column: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    for &t in z_faces {
        let tri = body.triangle(t);
        let lo = |a: usize| tri.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min);
        let hi = |a: usize| tri.iter().map(|p| p[a]).fold(f64::NEG_INFINITY, f64::max);
        let (x0, x1, y0, y1) = (lo(0), hi(0), lo(1), hi(1));
        for j in (0..ny).filter(|&j| py[j + 1] > y0 && py[j] < y1) {
            for i in (0..nx).filter(|&i| px[i + 1] > x0 && px[i] < x1) {
                in_column[i + nx * j].push(t);
            }
        }
    }
    for j in 0..ny {
        for i in 0..nx {
            let mut crossings: Vec<(f64, i32)> = Vec::new();
            for (fx, fy) in PROBES {
                let q = Point3::new(at(px, i, fx), at(py, j, fy), 0.0);
                let scale = (px[i + 1] - px[i]).min(py[j + 1] - py[j]);
                crossings.clear();
                let mut clean = true;
                for &t in &in_column[i + nx * j] {
                    let tri = body.triangle(t);
                    match in_triangle_xy(&q, &tri, 1e-6 * scale) {
                        Some(true) => {
                            let sign = if body.normal(t).z > 0.0 { 1 } else { -1 };
                            crossings.push(((tri[0].z + tri[1].z + tri[2].z) / 3.0, sign));
                        }
                        Some(false) => {}
                        None => clean = false,
                    }
                }
                if clean {
                    break;
                }
            }
            for k in 0..nz {
                let zc = at(pz, k, 0.5);
                let winding: i32 = crossings
                    .iter()
                    .filter(|(z, _)| *z > zc)
                    .map(|(_, s)| s)
                    .sum();
                let idx = g.index(i, j, k);
                g.material[idx] = winding == 1;
            }
        }
    }
}

/// Whether `q` lies inside the XY projection of `t`; None when it lies within `tol` (mm) of
/// an edge.
fn in_triangle_xy(q: &Point3, t: &[Point3; 3], tol: f64) -> Option<bool> {
    let mut signs = [0.0; 3];
    for e in 0..3 {
        let (a, b) = (&t[e], &t[(e + 1) % 3]);
        let len = ((b.x - a.x).powi(2) + (b.y - a.y).powi(2)).sqrt();
        // signed distance of q from the edge's line
        let d =
            ((b.x - a.x) * (q.y - a.y) - (b.y - a.y) * (q.x - a.x)) / len.max(f64::MIN_POSITIVE);
        if d.abs() <= tol {
            // on the line: on the edge itself only between its ends
            let along = ((q.x - a.x) * (b.x - a.x) + (q.y - a.y) * (b.y - a.y))
                / (len * len).max(f64::MIN_POSITIVE);
            if (-1e-9..=1.0 + 1e-9).contains(&along) {
                return None;
            }
        }
        signs[e] = d;
    }
    Some(signs.iter().all(|&d| d > 0.0) || signs.iter().all(|&d| d < 0.0))
}

type CellBox = ([usize; 3], [usize; 3]);

/// How a greedy order ranks a candidate box (by its extents, mm); larger is better.
type Rank = fn([f64; 3]) -> (f64, f64);

const ORDERS: [Rank; 3] = [
    |e| (e[0] * e[1] * e[2], 0.0),
    |e| (e[0].max(e[1]).max(e[2]), e[0] * e[1] * e[2]),
    |e| (e[0] * e[1], e[0] * e[1] * e[2]),
];

fn best_partition(g: &Grid) -> Vec<CellBox> {
    let mut best: Option<(Vec<CellBox>, f64)> = None;
    for rank in ORDERS {
        let boxes = greedy(g, rank);
        let sq: f64 = boxes
            .iter()
            .map(|(lo, hi)| {
                let e = g.cuboid(*lo, *hi).extent();
                (e[0] * e[1] * e[2]).powi(2)
            })
            .sum();
        let better = match &best {
            None => true,
            Some((b, s)) => {
                boxes.len() < b.len() || (boxes.len() == b.len() && sq > *s * (1.0 + 1e-12))
            }
        };
        if better {
            best = Some((boxes, sq));
        }
    }
    best.map(|b| b.0).unwrap_or_default()
}

/// Covers the material cells by boxes, the best-ranked remaining box first.
fn greedy(g: &Grid, rank: Rank) -> Vec<CellBox> {
    let mut free = g.material.clone();
    let mut out = Vec::new();
    while let Some(b) = best_box(g, &free, rank) {
        let (lo, hi) = b;
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                for i in lo[0]..hi[0] {
                    free[g.index(i, j, k)] = false;
                }
            }
        }
        out.push(b);
    }
    out
}

/// The best-ranked box of free cells: every Z range and Y range, and the maximal runs
/// along X of the cells free over both.
fn best_box(g: &Grid, free: &[bool], rank: Rank) -> Option<CellBox> {
    let [nx, ny, nz] = g.n;
    let width = |a: usize, lo: usize, hi: usize| g.planes[a][hi] - g.planes[a][lo];
    let mut best: Option<(CellBox, (f64, f64))> = None;
    let mut zmask = vec![false; nx * ny];
    let mut ymask = vec![false; nx];
    for k0 in 0..nz {
        zmask.iter_mut().for_each(|m| *m = true);
        for k1 in k0 + 1..=nz {
            let mut any = false;
            for j in 0..ny {
                for i in 0..nx {
                    let m = &mut zmask[i + nx * j];
                    *m = *m && free[g.index(i, j, k1 - 1)];
                    any |= *m;
                }
            }
            if !any {
                break;
            }
            for j0 in 0..ny {
                ymask.copy_from_slice(&zmask[nx * j0..nx * (j0 + 1)]);
                for j1 in j0 + 1..=ny {
                    if j1 > j0 + 1 {
                        for i in 0..nx {
                            ymask[i] = ymask[i] && zmask[i + nx * (j1 - 1)];
                        }
                    }
                    let mut i = 0;
                    let mut found = false;
                    while i < nx {
                        if !ymask[i] {
                            i += 1;
                            continue;
                        }
                        let start = i;
                        while i < nx && ymask[i] {
                            i += 1;
                        }
                        found = true;
                        let e = [width(0, start, i), width(1, j0, j1), width(2, k0, k1)];
                        let r = rank(e);
                        if best.as_ref().is_none_or(|(_, b)| r > *b) {
                            best = Some((([start, j0, k0], [i, j1, k1]), r));
                        }
                    }
                    if !found {
                        break;
                    }
                }
            }
        }
    }
    best.map(|b| b.0)
}

/// The laterally enclosed empty cells, grouped into cavities.
fn cavities(g: &Grid, boxes: &[CellBox]) -> Vec<Cavity> {
    let [nx, ny, nz] = g.n;
    let mut outside = vec![false; g.material.len()];
    // flood fill within each layer from the empty cells on the box's sides
    for k in 0..nz {
        let mut stack: Vec<(usize, usize)> = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                if (i == 0 || j == 0 || i == nx - 1 || j == ny - 1) && !g.material[g.index(i, j, k)]
                {
                    stack.push((i, j));
                }
            }
        }
        while let Some((i, j)) = stack.pop() {
            let idx = g.index(i, j, k);
            if outside[idx] || g.material[idx] {
                continue;
            }
            outside[idx] = true;
            if i > 0 {
                stack.push((i - 1, j));
            }
            if i + 1 < nx {
                stack.push((i + 1, j));
            }
            if j > 0 {
                stack.push((i, j - 1));
            }
            if j + 1 < ny {
                stack.push((i, j + 1));
            }
        }
    }
    let owner = |i: usize, j: usize, k: usize| {
        boxes.iter().position(|(lo, hi)| {
            (lo[0]..hi[0]).contains(&i)
                && (lo[1]..hi[1]).contains(&j)
                && (lo[2]..hi[2]).contains(&k)
        })
    };
    let mut seen = vec![false; g.material.len()];
    let mut out = Vec::new();
    for k0 in 0..nz {
        for j0 in 0..ny {
            for i0 in 0..nx {
                let start = g.index(i0, j0, k0);
                if seen[start] || g.material[start] || outside[start] {
                    continue;
                }
                let (mut lo, mut hi) = ([i0, j0, k0], [i0 + 1, j0 + 1, k0 + 1]);
                let mut volume = 0.0;
                let mut walls: Vec<usize> = Vec::new();
                let mut stack = vec![[i0, j0, k0]];
                seen[start] = true;
                while let Some(c) = stack.pop() {
                    volume += g.cell_volume(c[0], c[1], c[2]);
                    for a in 0..3 {
                        lo[a] = lo[a].min(c[a]);
                        hi[a] = hi[a].max(c[a] + 1);
                    }
                    for a in 0..3 {
                        for up in [false, true] {
                            let mut d = c;
                            if up {
                                if c[a] + 1 >= g.n[a] {
                                    continue;
                                }
                                d[a] += 1;
                            } else {
                                if c[a] == 0 {
                                    continue;
                                }
                                d[a] -= 1;
                            }
                            let idx = g.index(d[0], d[1], d[2]);
                            if g.material[idx] {
                                if a < 2 {
                                    if let Some(b) = owner(d[0], d[1], d[2]) {
                                        if !walls.contains(&b) {
                                            walls.push(b);
                                        }
                                    }
                                }
                            } else if !outside[idx] && !seen[idx] {
                                seen[idx] = true;
                                stack.push(d);
                            }
                        }
                    }
                }
                walls.sort_unstable();
                out.push(Cavity {
                    bounds: g.cuboid(lo, hi),
                    volume,
                    through_z: lo[2] == 0 && hi[2] == nz,
                    walls,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests;
