//! The in-plane outline of a plane patch: the cells of an in-plane grid that its points
//! occupy, and its **holes** — empty cells that no path of empty cells joins to the outside
//! of the patch (found by a flood fill from the grid's border). What stands on a table lies
//! in its holes (a table is not seen under the objects on it, nor in their shadows); what
//! lies behind a face of the part lies outside it, or on its rim. The outline (occupied cells and holes,
//! grown by one cell for the table's own edge faces) is where "below the table" can be: a
//! table hides what is beneath it, and only that. Frame: the plane's basis `u`, `v` (scan
//! frame), mm.

use crate::geometry::{Point3, Vector3};

const EMPTY: u8 = 0;
const OCCUPIED: u8 = 1;
const OUTSIDE: u8 = 2;

/// Most cells of the grid; a coarser cell is used beyond.
const MAX_CELLS: usize = 20_000_000;

/// A patch's outline on an in-plane grid.
#[derive(Clone, Debug)]
pub struct Footprint {
    u: Vector3,
    v: Vector3,
    /// Cell edge, mm.
    cell: f64,
    /// Grid origin (cell indices of the first column and row).
    i0: i64,
    j0: i64,
    width: usize,
    height: usize,
    /// Per cell: EMPTY (after the fill: a hole), OCCUPIED or OUTSIDE.
    state: Vec<u8>,
}

impl Footprint {
    /// The outline of the patch whose points have in-plane coordinates `uv` (along `u`,
    /// `v`), on a grid of edge `cell` mm (doubled until the grid is small enough).
    pub fn new(uv: &[[f64; 2]], u: Vector3, v: Vector3, cell: f64) -> Footprint {
        let mut cell = cell;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in uv {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if uv.is_empty() {
            (lo, hi) = ([0.0; 2], [0.0; 2]);
        }
        let dims = |cell: f64| {
            let n = |a: usize| ((hi[a] / cell).floor() - (lo[a] / cell).floor()) as usize + 3;
            (n(0), n(1))
        };
        while dims(cell).0.saturating_mul(dims(cell).1) > MAX_CELLS {
            cell *= 2.0;
        }
        let (width, height) = dims(cell);
        let mut fp = Footprint {
            u,
            v,
            cell,
            i0: (lo[0] / cell).floor() as i64 - 1,
            j0: (lo[1] / cell).floor() as i64 - 1,
            width,
            height,
            state: vec![EMPTY; width * height],
        };
        for p in uv {
            if let Some(k) = fp.index_uv(p) {
                fp.state[k] = OCCUPIED;
            }
        }
        fp.fill_outside();
        fp
    }

    fn index_uv(&self, p: &[f64; 2]) -> Option<usize> {
        let i = (p[0] / self.cell).floor() as i64 - self.i0;
        let j = (p[1] / self.cell).floor() as i64 - self.j0;
        self.index(i, j)
    }

    fn index(&self, i: i64, j: i64) -> Option<usize> {
        (i >= 0 && j >= 0 && (i as usize) < self.width && (j as usize) < self.height)
            .then(|| j as usize * self.width + i as usize)
    }

    /// Marks the empty cells reachable from the border (4-neighbourhood) as outside.
    fn fill_outside(&mut self) {
        let (w, h) = (self.width as i64, self.height as i64);
        let mut stack: Vec<(i64, i64)> = Vec::new();
        for i in 0..w {
            stack.push((i, 0));
            stack.push((i, h - 1));
        }
        for j in 0..h {
            stack.push((0, j));
            stack.push((w - 1, j));
        }
        while let Some((i, j)) = stack.pop() {
            let Some(k) = self.index(i, j) else { continue };
            if self.state[k] != EMPTY {
                continue;
            }
            self.state[k] = OUTSIDE;
            stack.extend_from_slice(&[(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)]);
        }
    }

    fn cell_of(&self, p: &Point3) -> (i64, i64) {
        let (a, b) = (self.u.dot(&p.coords), self.v.dot(&p.coords));
        (
            (a / self.cell).floor() as i64 - self.i0,
            (b / self.cell).floor() as i64 - self.j0,
        )
    }

    /// Whether `p` projects deep into a hole of the patch: into a hole cell none of whose
    /// eight neighbours is occupied (so that the walls of whatever stands in the hole,
    /// which project onto its rim, do not count, nor the inner walls of a part's own ring).
    pub fn in_hole(&self, p: &Point3) -> bool {
        let (i, j) = self.cell_of(p);
        let empty = |di: i64, dj: i64| {
            self.index(i + di, j + dj)
                .is_some_and(|k| self.state[k] == EMPTY)
        };
        (-1..=1).all(|di| (-1..=1).all(|dj| empty(di, dj)))
    }

    /// Whether `p` projects within the outline (occupied cells and holes) grown by a cell.
    pub fn covers(&self, p: &Point3) -> bool {
        let (i, j) = self.cell_of(p);
        (-1..=1).any(|di| {
            (-1..=1).any(|dj| {
                self.index(i + di, j + dj)
                    .is_some_and(|k| self.state[k] != OUTSIDE)
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ring: the square [0, 40)² without [10, 30)², sampled every 0.5 mm, in the plane
    /// z = 0 (u = x, v = y).
    fn ring() -> Vec<[f64; 2]> {
        let mut uv = Vec::new();
        for a in 0..80 {
            for b in 0..80 {
                let (x, y) = (a as f64 * 0.5, b as f64 * 0.5);
                let inner = (10.0..30.0).contains(&x) && (10.0..30.0).contains(&y);
                if !inner {
                    uv.push([x, y]);
                }
            }
        }
        uv
    }

    #[test]
    fn the_hole_of_a_ring_is_a_hole_and_its_outside_is_not() {
        let fp = Footprint::new(&ring(), Vector3::x(), Vector3::y(), 1.0);
        let at = |x: f64, y: f64| Point3::new(x, y, 7.0);
        // the hole: every point well inside it (the plane's normal coordinate plays no part)
        for (x, y) in [(20.0, 20.0), (11.5, 28.5), (15.0, 12.0)] {
            assert!(fp.in_hole(&at(x, y)), "({x}, {y})");
            assert!(fp.covers(&at(x, y)));
        }
        // the ring itself is no hole; outside is neither hole nor covered, but one cell
        // beyond the rim is covered (the table's edge)
        assert!(!fp.in_hole(&at(5.0, 5.0)));
        // a hole cell next to the rim is not deep in the hole (walls project there)
        assert!(!fp.in_hole(&at(10.5, 20.0)));
        assert!(fp.covers(&at(10.5, 20.0)));
        assert!(fp.covers(&at(5.0, 5.0)));
        for (x, y) in [(-5.0, 20.0), (45.0, 45.0), (20.0, 60.0)] {
            assert!(
                !fp.in_hole(&at(x, y)) && !fp.covers(&at(x, y)),
                "({x}, {y})"
            );
        }
        assert!(fp.covers(&at(40.5, 20.0)));
        // a solid square has no hole
        let solid: Vec<[f64; 2]> = (0..1600)
            .map(|k| [(k % 40) as f64 * 0.5, (k / 40) as f64 * 0.5])
            .collect();
        let fp = Footprint::new(&solid, Vector3::x(), Vector3::y(), 1.0);
        assert!(!fp.in_hole(&at(10.0, 10.0)));
        // a ring open on one side (a notch, not a hole) has none either
        let notch: Vec<[f64; 2]> = ring()
            .into_iter()
            .filter(|p| !((10.0..30.0).contains(&p[0]) && p[1] >= 30.0))
            .collect();
        let fp = Footprint::new(&notch, Vector3::x(), Vector3::y(), 1.0);
        assert!(!fp.in_hole(&at(20.0, 20.0)));
    }
}
