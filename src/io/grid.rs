//! Laser-profiler height grids (e.g. a Keyence LJ-X export): text, one profile per row,
//! one height per column, separated by commas, semicolons, tabs or blanks; `#` comments.
//!
//! A grid carries no coordinates, only heights: it is read only when told its pitches
//! (`--grid-pitch DX,DY[,DZ]`). The cell in row `r` (the profile's index along the scan),
//! column `c` (the point along the laser line) becomes the point
//! `(c · DX, r · DY, h · DZ)`: DX and DY are lengths in the scan's units, DZ scales the
//! raw height value into them (default 1). A cell is dropped when it is empty, not a
//! number (`nan`, `-`, `----`, `inf`), or one of the profiler's sentinel values for "no
//! height" (default `0`, what the raw Keyence export writes where the laser saw nothing;
//! `--grid-invalid` changes the list). Rows of different lengths are an error naming the
//! line: a profile has a fixed number of points.
//!
//! A text file whose first data row has [`GRID_MIN_COLUMNS`] values or more is taken for a
//! grid: without pitches it is an error that says so (a point list has `x y z` and a few
//! attributes, never dozens of columns), never a silent misread.

use std::str::FromStr;

use crate::geometry::Point3;

/// A text file whose first row has at least this many values looks like a height grid.
pub const GRID_MIN_COLUMNS: usize = 16;

/// How to read a height grid: the pitches and the values that mean "no height".
#[derive(Clone, Debug, PartialEq)]
pub struct GridSpec {
    /// Spacing of the points along a profile (columns), scan units.
    pub dx: f64,
    /// Spacing of the profiles (rows), scan units.
    pub dy: f64,
    /// Factor from a raw height to scan units.
    pub dz: f64,
    /// Raw values that mark a cell without a height (compared exactly).
    pub invalid: Vec<f64>,
}

impl GridSpec {
    /// The profiler's "no height" values unless told otherwise.
    pub const DEFAULT_INVALID: [f64; 1] = [0.0];

    pub fn new(dx: f64, dy: f64, dz: f64) -> Result<GridSpec, String> {
        for (name, v) in [("DX", dx), ("DY", dy), ("DZ", dz)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "--grid-pitch: {name} = {v} must be a positive number"
                ));
            }
        }
        Ok(GridSpec {
            dx,
            dy,
            dz,
            invalid: GridSpec::DEFAULT_INVALID.to_vec(),
        })
    }
}

impl FromStr for GridSpec {
    type Err = String;
    /// `DX,DY` or `DX,DY,DZ`.
    fn from_str(s: &str) -> Result<GridSpec, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if !(2..=3).contains(&parts.len()) {
            return Err(format!("--grid-pitch '{s}': expected DX,DY or DX,DY,DZ"));
        }
        let mut v = [1.0; 3];
        for (k, p) in parts.iter().enumerate() {
            v[k] = p
                .parse()
                .map_err(|_| format!("--grid-pitch '{s}': '{p}' is not a number"))?;
        }
        GridSpec::new(v[0], v[1], v[2])
    }
}

/// A grid read into points.
#[derive(Clone, Debug)]
pub struct GridRead {
    /// The valid cells as points, row by row, in the file's units.
    pub points: Vec<Point3>,
    pub rows: usize,
    pub columns: usize,
    /// Cells dropped (empty, not a number, or a sentinel).
    pub dropped_invalid: usize,
}

/// The cells of a data row (comments stripped); `None` for a blank or comment line.
fn cells(line: &str) -> Option<Vec<&str>> {
    let content = line.split('#').next().unwrap_or("").trim();
    if content.is_empty() {
        return None;
    }
    let sep = [',', ';', '\t'].into_iter().find(|&c| content.contains(c));
    Some(match sep {
        Some(c) => content.split(c).map(str::trim).collect(),
        None => content.split_ascii_whitespace().collect(),
    })
}

/// Rows × columns of a text file if its first data row has [`GRID_MIN_COLUMNS`] values or
/// more (the number of data rows, and the first row's length).
pub fn grid_shape(text: &str) -> Option<(usize, usize)> {
    let mut rows = text.lines().filter_map(cells);
    let columns = rows.next()?.len();
    (columns >= GRID_MIN_COLUMNS).then(|| (1 + rows.count(), columns))
}

/// Reads a height grid (see the module doc); the error is the message.
pub fn parse_grid(text: &str, spec: &GridSpec) -> Result<GridRead, String> {
    let mut points = Vec::new();
    let (mut rows, mut columns, mut dropped) = (0usize, 0usize, 0usize);
    for (i, line) in text.lines().enumerate() {
        let Some(row) = cells(line) else { continue };
        if rows == 0 {
            columns = row.len();
        } else if row.len() != columns {
            return Err(format!(
                "height grid, line {}: {} values, the first profile has {columns}",
                i + 1,
                row.len()
            ));
        }
        for (c, cell) in row.iter().enumerate() {
            match cell.parse::<f64>() {
                Ok(h) if h.is_finite() && !spec.invalid.contains(&h) => points.push(Point3::new(
                    c as f64 * spec.dx,
                    rows as f64 * spec.dy,
                    h * spec.dz,
                )),
                _ => dropped += 1,
            }
        }
        rows += 1;
    }
    if rows == 0 {
        return Err("the height grid holds no rows".into());
    }
    if points.is_empty() {
        return Err(format!(
            "the height grid of {rows}×{columns} holds no valid height (all empty, not numbers or sentinel values {:?})",
            spec.invalid
        ));
    }
    Ok(GridRead {
        points,
        rows,
        columns,
        dropped_invalid: dropped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pitches_place_the_cells_and_invalid_cells_are_dropped() {
        let text = "# profiles\n0,10,11\n12,,nan\n13;-;15\n";
        let spec: GridSpec = "0.5,2,0.01".parse().unwrap();
        let g = parse_grid(text, &spec).unwrap();
        assert_eq!((g.rows, g.columns, g.dropped_invalid), (3, 3, 4));
        let want = [
            (0.5, 0.0, 0.1),
            (1.0, 0.0, 0.11),
            (0.0, 2.0, 0.12),
            (0.0, 4.0, 0.13),
            (1.0, 4.0, 0.15),
        ];
        assert_eq!(g.points.len(), want.len());
        for (p, w) in g.points.iter().zip(want) {
            assert!((p - Point3::new(w.0, w.1, w.2)).norm() < 1e-15, "{p}");
        }
        let mut keep_zero = spec.clone();
        keep_zero.invalid.clear();
        assert_eq!(parse_grid(text, &keep_zero).unwrap().points.len(), 6);
        let blanks = "1 2 3\n4 5 6\n";
        assert_eq!(parse_grid(blanks, &spec).unwrap().points.len(), 6);
    }

    #[test]
    fn shapes_and_bad_grids() {
        let row = vec!["1"; 20].join(",");
        let text = format!("{row}\n\n{row}\n# c\n{row}\n");
        assert_eq!(grid_shape(&text), Some((3, 20)));
        assert_eq!(grid_shape("1 2 3 4 5 6\n"), None);
        assert_eq!(grid_shape(""), None);
        let spec = GridSpec::new(1.0, 1.0, 1.0).unwrap();
        let e = parse_grid("1,2\n3\n", &spec).unwrap_err();
        assert_eq!(e, "height grid, line 2: 1 values, the first profile has 2");
        assert!(parse_grid("0,0\n0,nan\n", &spec)
            .unwrap_err()
            .contains("no valid height"));
        assert!(parse_grid("# only\n", &spec)
            .unwrap_err()
            .contains("no rows"));
        for bad in ["1", "1,2,3,4", "a,1", "0,1", "1,-2", "1,1,inf"] {
            assert!(bad.parse::<GridSpec>().is_err(), "{bad}");
        }
        assert_eq!("1, 2".parse::<GridSpec>().unwrap().dz, 1.0);
    }
}
