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
