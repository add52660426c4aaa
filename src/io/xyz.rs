//! Plain-text point clouds (`.xyz`, `.txt`, `.csv`, `.asc`): one point per line, mm,
//! scanner frame.
//!
//! A line holds `x y z` separated by blanks, or by commas (then blanks around a field are
//! allowed and an empty field is an error); further columns (normals, intensity) are
//! ignored. Everything from `#` to the end of a line is a comment; blank lines are skipped.
//! One header line `x y z` (any case, any separator) is allowed before the first point, as
//! spreadsheet exports write it. Errors name the line (1-based) and the offending token.

use std::io::{BufRead, BufReader};
use std::path::Path;

use crate::error::IoError;
use crate::geometry::Point3;

/// Reads a plain-text point cloud (see the module doc).
pub fn read_xyz(path: &Path) -> Result<Vec<Point3>, IoError> {
    let file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    read_xyz_from(BufReader::new(file)).map_err(|m| match m {
        XyzFailure::Io(e) => IoError::io(path, e),
        XyzFailure::Format(m) => IoError::format(path, m),
    })
}

/// Reads a plain-text point cloud held in memory; the error is the message.
pub(crate) fn read_xyz_bytes(bytes: &[u8]) -> Result<Vec<Point3>, String> {
    read_xyz_from(bytes).map_err(|m| match m {
        XyzFailure::Io(e) => e.to_string(),
        XyzFailure::Format(m) => m,
    })
}

enum XyzFailure {
    Io(std::io::Error),
    Format(String),
}

fn read_xyz_from(mut source: impl BufRead) -> Result<Vec<Point3>, XyzFailure> {
    let mut points = Vec::new();
    let mut raw = Vec::new();
    let mut line_no = 0usize;
    let mut bytes_seen = 0usize;
    loop {
        raw.clear();
        let n = source.read_until(b'\n', &mut raw).map_err(XyzFailure::Io)?;
        if n == 0 {
            break;
        }
        bytes_seen += n;
        line_no += 1;
        let text = std::str::from_utf8(&raw).map_err(|_| {
            XyzFailure::Format(format!(
                "line {line_no}: not text (invalid UTF-8); a point cloud file is one 'x y z' per line"
            ))
        })?;
        let content = text.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let tokens: Vec<&str> = if content.contains(',') {
            content.split(',').map(str::trim).collect()
        } else {
            content.split_ascii_whitespace().collect()
        };
        if points.is_empty() && is_header(&tokens) {
            continue;
        }
        points.push(parse_point(line_no, &tokens).map_err(XyzFailure::Format)?);
    }
    if points.is_empty() {
        return Err(XyzFailure::Format(if bytes_seen == 0 {
            "empty file (0 bytes), not a point cloud".to_string()
        } else {
            format!("no points in {line_no} lines (only comments, blank lines or a header)")
        }));
    }
    Ok(points)
}

fn is_header(tokens: &[&str]) -> bool {
    let name = |t: &str| t.trim_matches('"').to_ascii_lowercase();
    tokens.len() >= 3 && name(tokens[0]) == "x" && name(tokens[1]) == "y" && name(tokens[2]) == "z"
}

fn parse_point(line_no: usize, tokens: &[&str]) -> Result<Point3, String> {
    if tokens.len() < 3 {
        return Err(format!(
            "line {line_no}: expected at least 3 numbers (x y z), found {} ('{}')",
            tokens.len(),
            tokens.join(" ")
        ));
    }
    let mut xyz = [0.0; 3];
    for (a, (out, token)) in xyz.iter_mut().zip(tokens).enumerate() {
        let axis = ["x", "y", "z"][a];
        if token.is_empty() {
            return Err(format!("line {line_no}: {axis} is an empty field"));
        }
        let v: f64 = token
            .parse()
            .map_err(|_| format!("line {line_no}: {axis} = '{token}' is not a number"))?;
        if !v.is_finite() {
            return Err(format!(
                "line {line_no}: {axis} = '{token}' is not a finite coordinate"
            ));
        }
        *out = v;
    }
    Ok(Point3::new(xyz[0], xyz[1], xyz[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(s: &str) -> Result<Vec<Point3>, String> {
        read_xyz_from(s.as_bytes()).map_err(|e| match e {
            XyzFailure::Io(e) => e.to_string(),
            XyzFailure::Format(m) => m,
        })
    }

    #[test]
    fn separators_comments_extra_columns_and_a_header() {
        let s = "# a scan\nX, Y, Z, intensity\n1 2 3\n\n  4\t5   6 0.1 0.2 # note\r\n7,8 , 9,x\n-1e-3,2.5E2,+0\n";
        let p = read(s).unwrap();
        assert_eq!(
            p,
            vec![
                Point3::new(1.0, 2.0, 3.0),
                Point3::new(4.0, 5.0, 6.0),
                Point3::new(7.0, 8.0, 9.0),
                Point3::new(-1e-3, 250.0, 0.0)
            ]
        );
    }

    #[test]
    fn errors_name_the_line_and_the_token() {
        let e = read("1 2 3\n# c\n4 5 six\n").unwrap_err();
        assert_eq!(e, "line 3: z = 'six' is not a number");
        let e = read("1 2 3\n4 NaN 6\n").unwrap_err();
        assert_eq!(e, "line 2: y = 'NaN' is not a finite coordinate");
        let e = read("1 2 3\n4 5\n").unwrap_err();
        assert!(e.starts_with("line 2: expected at least 3"), "{e}");
        let e = read("1,,3\n").unwrap_err();
        assert_eq!(e, "line 1: y is an empty field");
        // a header is only allowed before the first point
        let e = read("1 2 3\nx y z\n").unwrap_err();
        assert!(e.starts_with("line 2: x = 'x'"), "{e}");
        assert!(read("").unwrap_err().contains("empty file"));
        assert!(read("# only\n\n")
            .unwrap_err()
            .contains("no points in 2 lines"));
        let e = read_xyz_from(&b"1 2 3\n\xff\xfe 1 2\n"[..]).err().unwrap();
        assert!(matches!(e, XyzFailure::Format(m) if m.starts_with("line 2: not text")));
    }
}
