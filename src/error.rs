//! Typed errors of the library. Every error that input can cause names the file and the
//! place (line, triangle, vertex, parameter) and what is wrong, in one line.

use std::path::PathBuf;

/// Errors of the models themselves: bases, FFDs, effect parameters.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    #[error("B-spline basis: {0}")]
    Basis(String),
    #[error("{effect}: parameter {param} = {value} is outside its valid range {range}")]
    ParamRange {
        effect: String,
        param: String,
        value: f64,
        range: String,
    },
    #[error("{effect}: expected {expected} parameters, got {got}")]
    ParamCount {
        effect: String,
        expected: usize,
        got: usize,
    },
    #[error("unknown effect '{0}' (known: curling, trapezoid, blocked_shrinkage, pincushion, shrinkage, freeform)")]
    UnknownEffect(String),
    #[error("{effect}: unknown parameter '{param}'")]
    UnknownParam { effect: String, param: String },
    #[error("{effect}: parameter '{param}' is missing")]
    MissingParam { effect: String, param: String },
    #[error("definition cuboid {0}")]
    Cuboid(String),
    #[error("FFD inverse did not converge at ({x:.6}, {y:.6}, {z:.6}) mm after {iterations} Newton steps (residual {residual:.3e} mm, tolerance {tolerance:.1e} mm)")]
    InverseNoConvergence {
        x: f64,
        y: f64,
        z: f64,
        iterations: usize,
        residual: f64,
        tolerance: f64,
    },
}

/// Errors of reading and writing files.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl IoError {
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        IoError::Format {
            path: path.into(),
            message: message.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.into(),
            source,
        }
    }
}

/// An error and its sources on one line, outermost first, joined by `": "`, as `warpfit`
/// prints it and the service returns it. A source whose text the line already holds (a
/// wrapper that formats its source into its own message, as [`IoError::Io`] does) is left
/// out, and line breaks inside messages become spaces.
pub fn one_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !line.contains(text.as_str()) {
            line.push_str(": ");
            line.push_str(&text);
        }
        source = s.source();
    }
    line.replace("\r\n", " ").replace(['\n', '\r'], " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error with a message and an optional source, to build chains.
    #[derive(Debug)]
    struct Link(String, Option<Box<Link>>);

    impl std::fmt::Display for Link {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(&self.0)
        }
    }

    impl std::error::Error for Link {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1
                .as_deref()
                .map(|l| l as &(dyn std::error::Error + 'static))
        }
    }

    fn chain(texts: &[&str]) -> Link {
        texts
            .iter()
            .rev()
            .fold(None, |inner, t| {
                Some(Link(t.to_string(), inner.map(Box::new)))
            })
            .unwrap()
    }

    #[test]
    fn a_chain_becomes_one_line_outermost_first() {
        let e = chain(&[
            "reading the scan",
            "part.ply: line 7",
            "'x' is not a number",
        ]);
        assert_eq!(
            one_line(&e),
            "reading the scan: part.ply: line 7: 'x' is not a number"
        );
        assert_eq!(one_line(&chain(&["alone"])), "alone");
    }

    #[test]
    fn sources_already_in_the_line_are_left_out_and_breaks_become_spaces() {
        let io = IoError::io(
            "cad.stl",
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        );
        // IoError::Io prints its source itself: it is not repeated
        assert_eq!(one_line(&io), "cad.stl: no such file");
        let e = chain(&["fit failed", "solver: step\nrejected", "rejected"]);
        assert_eq!(one_line(&e), "fit failed: solver: step rejected");
        let e = chain(&["a\r\nb", "c\rd"]);
        assert_eq!(one_line(&e), "a b: c d");
    }
}
