//! The `freeform` effect: a smooth general displacement beyond the paper's five models
//! (INTERFACE.md `--effects … ,freeform`), fitted to what they leave ([`crate::fit::freeform`]).
//!
//! A cubic (order 4 on every axis) trivariate B-spline on the part's (or region's) cuboid,
//! with uniform inner break-points: `round(L / 15 mm)` spans along an axis of length `L`
//! (at least one), so control points lie about 10–20 mm apart (the tensile bar 95×20×8:
//! 6·1·1 spans, 9·4·4 = 144 control points). It has no parameters of its own: its
//! control-point displacements *are* its values, carried in the fit file's `net`
//! ([`crate::model::fitfile::NetRecord`]) and placed by [`super::EffectInstance::with_net`]. The
//! lattice of a stored net is read from the file (orders and counts), not re-derived, so a
//! recipe keeps its meaning if the sizing rule changes.

use super::{Effect, EffectClass, ParamSpec, ValidRange};
use crate::geometry::{Cuboid, Point3, Vector3};

/// The `--effects` name.
pub const FREEFORM: &str = "freeform";

/// Order (degree + 1) on every axis: cubic, so the field and its first two derivatives are
/// continuous (C²) and a smoothness penalty on second differences is meaningful.
pub const FREEFORM_ORDER: usize = 4;

/// Target control-point spacing, mm.
pub const FREEFORM_SPACING: f64 = 15.0;

#[derive(Debug, Clone, Copy)]
pub struct Freeform;

/// Spans of the lattice along an axis of length `len` mm: `round(len / 15)`, at least 1.
pub fn lattice_spans(len: f64) -> usize {
    if !len.is_finite() || len <= 0.0 {
        return 1;
    }
    ((len / FREEFORM_SPACING).round() as usize).clamp(1, 64)
}

/// The uniform inner break-points of `spans` spans on `[a, b]`.
pub fn uniform_breakpoints(a: f64, b: f64, spans: usize) -> Vec<f64> {
    (1..spans)
        .map(|i| a + (b - a) * i as f64 / spans as f64)
        .collect()
}

impl Effect for Freeform {
    fn name(&self) -> &'static str {
        FREEFORM
    }
    fn class(&self) -> EffectClass {
        EffectClass::Part
    }
    fn description(&self) -> &'static str {
        "smooth general displacement (cubic B-spline net, control points ~15 mm apart) fitted to what the paper's effects leave"
    }
    fn params(&self) -> &'static [ParamSpec] {
        &[]
    }
    fn orders(&self) -> [usize; 3] {
        [FREEFORM_ORDER; 3]
    }
    fn ranges(&self, _c: &Cuboid) -> Vec<ValidRange> {
        vec![]
    }
    fn inner_breakpoints(&self, c: &Cuboid, _theta: &[f64]) -> [Vec<f64>; 3] {
        std::array::from_fn(|a| {
            uniform_breakpoints(c.min[a], c.max[a], lattice_spans(c.max[a] - c.min[a]))
        })
    }
    fn breakpoint_rates(&self, c: &Cuboid, theta: &[f64], _m: usize) -> [Vec<f64>; 3] {
        let inner = self.inner_breakpoints(c, theta);
        std::array::from_fn(|a| vec![0.0; inner[a].len()])
    }
    /// Without a net the field is zero: the displacements come from a fit
    /// ([`super::EffectInstance::with_net`]).
    fn control_displacements(
        &self,
        _c: &Cuboid,
        _theta: &[f64],
        _counts: [usize; 3],
        identity: &[Point3],
    ) -> Vec<Vector3> {
        vec![Vector3::zeros(); identity.len()]
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        ["uniform, round(L/15 mm) spans"; 3]
    }
    /// On the tensile bar (95×20×8): 9·4·4.
    fn control_point_count(&self) -> usize {
        144
    }
    fn example(&self, _c: &Cuboid) -> Vec<f64> {
        vec![]
    }
    fn start(&self, _c: &Cuboid) -> Vec<f64> {
        vec![]
    }
}
