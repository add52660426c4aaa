//! ASCII STL as other tools read it: every `solid … endsolid` block of the file (a file may
//! hold several bodies), keywords in any case (`SOLID`, `Facet Normal`, `ENDSOLID`), LF or
//! CRLF line ends, any solid name (UTF-8 or not) and a missing final `endsolid`.
//!
//! The grammar per facet is `facet normal nx ny nz / outer loop / vertex x y z ×3 /
//! endloop / endfacet`; the normal is read and ignored (the winding defines the outside).
//! Coordinates are parsed as `f64` from their decimal text. Errors name the line (1-based)
//! and the facet (0-based, counted over all solids), one line each.

use crate::geometry::Point3;

/// Where the parser is in the grammar.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Between solids (before the first one, or after an `endsolid`).
    Outside,
    /// Inside a solid, between facets.
    Solid,
    /// After `facet normal`, before `outer loop`.
    Facet,
    /// Inside `outer loop`, with this many vertices read.
    Loop(usize),
    /// After `endloop`, before `endfacet`.
    LoopDone,
}

/// The triangles of an ASCII STL, all solids in file order; the error is the message.
pub(crate) fn parse_ascii(bytes: &[u8]) -> Result<Vec<[Point3; 3]>, String> {
    let mut soup = Vec::new();
    let mut state = State::Outside;
    let mut corners = [Point3::origin(); 3];
    let mut solids = 0usize;
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = i + 1;
        let mut tokens = raw
            .split(|b| b.is_ascii_whitespace())
            .filter(|t| !t.is_empty());
        let Some(first) = tokens.next() else {
            continue;
        };
        let key = first.to_ascii_lowercase();
        let facet = soup.len();
        let unexpected = |what: &str| {
            format!(
                "ASCII STL, line {line}: unexpected '{}' {what}",
                String::from_utf8_lossy(first)
            )
        };
        state = match (state, key.as_slice()) {
            // the rest of the line is the solid's name: anything goes
            (State::Outside, b"solid") => {
                solids += 1;
                State::Solid
            }
            (State::Solid, b"facet") => {
                expect_word(&mut tokens, b"normal", line)?;
                for _ in 0..3 {
                    number(tokens.next(), line, "normal component")?;
                }
                State::Facet
            }
            (State::Solid, b"endsolid") => State::Outside,
            (State::Facet, b"outer") => {
                expect_word(&mut tokens, b"loop", line)?;
                State::Loop(0)
            }
            (State::Loop(k), b"vertex") if k < 3 => {
                let mut xyz = [0.0; 3];
                for (a, v) in xyz.iter_mut().enumerate() {
                    *v = number(tokens.next(), line, ["x", "y", "z"][a])
                        .map_err(|e| format!("{e} (facet {facet}, corner {k})"))?;
                }
                corners[k] = Point3::new(xyz[0], xyz[1], xyz[2]);
                State::Loop(k + 1)
            }
            (State::Loop(k), b"vertex") => {
                return Err(format!(
                    "ASCII STL, line {line}: facet {facet} has more than 3 vertices (after {k})"
                ))
            }
            (State::Loop(3), b"endloop") => State::LoopDone,
            (State::Loop(k), b"endloop") => {
                return Err(format!(
                    "ASCII STL, line {line}: facet {facet} has {k} vertices, a triangle needs 3"
                ))
            }
            (State::LoopDone, b"endfacet") => {
                soup.push(corners);
                State::Solid
            }
            (State::Outside, _) => return Err(unexpected("outside a solid (expected 'solid')")),
            (State::Solid, _) => return Err(unexpected("(expected 'facet' or 'endsolid')")),
            (State::Facet, _) => return Err(unexpected("(expected 'outer loop')")),
            (State::Loop(_), _) => return Err(unexpected("(expected 'vertex' or 'endloop')")),
            (State::LoopDone, _) => return Err(unexpected("(expected 'endfacet')")),
        };
    }
    match state {
        // a missing final `endsolid` loses nothing: numpy-stl and trimesh accept it too
        State::Outside | State::Solid if solids > 0 => Ok(soup),
        State::Outside | State::Solid => Err("ASCII STL without a 'solid' line".into()),
        _ => Err(format!(
            "ASCII STL ends inside facet {} (truncated file)",
            soup.len()
        )),
    }
}

fn expect_word<'a>(
    tokens: &mut impl Iterator<Item = &'a [u8]>,
    word: &[u8],
    line: usize,
) -> Result<(), String> {
    match tokens.next() {
        Some(t) if t.eq_ignore_ascii_case(word) => Ok(()),
        Some(t) => Err(format!(
            "ASCII STL, line {line}: expected '{}', found '{}'",
            String::from_utf8_lossy(word),
            String::from_utf8_lossy(t)
        )),
        None => Err(format!(
            "ASCII STL, line {line}: expected '{}' at the end of the line",
            String::from_utf8_lossy(word)
        )),
    }
}

fn number(token: Option<&[u8]>, line: usize, what: &str) -> Result<f64, String> {
    let Some(t) = token else {
        return Err(format!("ASCII STL, line {line}: {what} is missing"));
    };
    let text = String::from_utf8_lossy(t);
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!(
            "ASCII STL, line {line}: {what} = '{text}' is not finite"
        )),
        Err(_) => Err(format!(
            "ASCII STL, line {line}: {what} = '{text}' is not a number"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FACET: &str = "facet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\n endloop\nendfacet\n";

    #[test]
    fn every_solid_any_case_and_crlf() {
        let upper = FACET.to_ascii_uppercase().replace("VERTEX 1", "VERTEX 2");
        let text = format!(
            "solid a\r\n{}endsolid a\r\n\r\nSOLID B \u{6708}\n{upper}ENDSOLID B\n",
            FACET.replace('\n', "\r\n")
        );
        let soup = parse_ascii(text.as_bytes()).unwrap();
        assert_eq!(soup.len(), 2);
        assert_eq!(soup[0][1], Point3::new(1.0, 0.0, 0.0));
        assert_eq!(soup[1][1], Point3::new(2.0, 0.0, 0.0));
    }

    #[test]
    fn decimals_are_read_as_f64() {
        let text = format!(
            "solid\n{}",
            FACET.replace("vertex 1 0 0", "vertex 0.1 -2.5e-3 7")
        );
        let soup = parse_ascii(text.as_bytes()).unwrap();
        assert_eq!(soup[0][1], Point3::new(0.1, -2.5e-3, 7.0));
    }

    #[test]
    fn errors_name_the_line_and_the_facet() {
        let two = format!("solid x\n{FACET}{FACET}endsolid\n");
        let bad = two.replacen("vertex 0 1 0", "vertex 0 one 0", 2);
        let bad = bad.replacen("vertex 0 one 0", "vertex 0 1 0", 1);
        let e = parse_ascii(bad.as_bytes()).unwrap_err();
        assert_eq!(
            e,
            "ASCII STL, line 13: y = 'one' is not a number (facet 1, corner 2)"
        );
        let e = parse_ascii(two.replacen("endloop", "endlop", 1).as_bytes()).unwrap_err();
        assert!(e.contains("line 7") && e.contains("'endlop'"), "{e}");
        let cut = &two[..two.find("endloop").unwrap()];
        let e = parse_ascii(cut.as_bytes()).unwrap_err();
        assert!(e.contains("ends inside facet 0"), "{e}");
        let e = parse_ascii(b"hello\n").unwrap_err();
        assert!(e.contains("outside a solid"), "{e}");
        let e = parse_ascii(FACET.replace("solid", "").as_bytes()).unwrap_err();
        assert!(e.contains("line 1"), "{e}");
        let four = format!(
            "solid\n{}",
            FACET.replace("endloop", "vertex 1 1 0\nendloop")
        );
        assert!(parse_ascii(four.as_bytes())
            .unwrap_err()
            .contains("more than 3"));
        let nan = format!("solid\n{}", FACET.replace("vertex 1 0 0", "vertex nan 0 0"));
        assert!(parse_ascii(nan.as_bytes())
            .unwrap_err()
            .contains("not finite"));
    }

    #[test]
    fn a_missing_endsolid_is_accepted_but_no_solid_is_not() {
        let soup = parse_ascii(format!("solid t\n{FACET}").as_bytes()).unwrap();
        assert_eq!(soup.len(), 1);
        assert!(parse_ascii(b"\n\n")
            .unwrap_err()
            .contains("without a 'solid'"));
        assert!(parse_ascii(b"solid e\nendsolid e\n").unwrap().is_empty());
    }
}
