//! Trapezoid deformation — `trapezoid(b, h)`, position dependent (EFFECTS.md §2, paper
//! §3.2, Fig. 5).
//!
//! X: order 2, inner `x0+h`, `x1−h` (4); Y: order 2 (2); Z: order 3, inner `z0+h/2`,
//! `z0+h` (5): 40 control points. `ΔP_ijk = (s_i b v_k, 0, 0)`, `s = (+1, 0, 0, −1)`,
//! `v = (1, 1/2, 0, 0, 0)`. The end faces perpendicular to X move inward by `b` at the down
//! skin; evaluated, the shift is `b (1 − (z−z0)/h)²` below `z0+h` (a single parabola: the
//! control values 1, ½, 0 at those knots reproduce it), fading linearly over `h` into the
//! part. The faces perpendicular to Y take a second instance turned 90° about Z.

use super::{with_values, Effect, EffectClass, ParamKind, ParamSpec, ValidRange};
use crate::error::ModelError;
use crate::geometry::{Cuboid, Point3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct Trapezoid;

const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "b",
        unit: "mm",
        meaning: "inward shift of the end faces at the down skin",
        kind: ParamKind::Amplitude,
    },
    ParamSpec {
        name: "h",
        unit: "mm",
        meaning:
            "height above the down skin at which the shift vanishes (also its depth into the part)",
        kind: ParamKind::Breakpoint,
    },
];

impl Effect for Trapezoid {
    fn name(&self) -> &'static str {
        "trapezoid"
    }
    fn class(&self) -> EffectClass {
        EffectClass::PositionDependent
    }
    fn description(&self) -> &'static str {
        "side faces perpendicular to X lean inward towards the down skin, with a rounded lower edge"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn orders(&self) -> [usize; 3] {
        [2, 2, 3]
    }
    fn ranges(&self, c: &Cuboid) -> Vec<ValidRange> {
        let [l, _, h] = c.extent();
        vec![
            ValidRange { lo: 0.0, hi: h },
            ValidRange {
                lo: 0.0,
                hi: h.min(l / 2.0),
            },
        ]
    }
    fn check_coupled(&self, _c: &Cuboid, t: &[f64]) -> Result<(), ModelError> {
        if t[0] >= t[1] {
            return Err(ModelError::ParamRange {
                effect: "trapezoid".into(),
                param: "b".into(),
                value: t[0],
                range: format!("(0, h = {}) (b < h is required)", t[1]),
            });
        }
        Ok(())
    }
    fn inner_breakpoints(&self, c: &Cuboid, t: &[f64]) -> [Vec<f64>; 3] {
        let h = t[1];
        [
            vec![c.min[0] + h, c.max[0] - h],
            vec![],
            vec![c.min[2] + h / 2.0, c.min[2] + h],
        ]
    }
    fn breakpoint_rates(&self, _c: &Cuboid, _t: &[f64], m: usize) -> [Vec<f64>; 3] {
        if m == 1 {
            [vec![1.0, -1.0], vec![], vec![0.5, 1.0]]
        } else {
            [vec![0.0, 0.0], vec![], vec![0.0, 0.0]]
        }
    }
    fn control_displacements(
        &self,
        _c: &Cuboid,
        t: &[f64],
        n: [usize; 3],
        _id: &[Point3],
    ) -> Vec<Vector3> {
        let s = [1.0, 0.0, 0.0, -1.0];
        let v = [1.0, 0.5, 0.0, 0.0, 0.0];
        let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
        for vk in v {
            for _j in 0..n[1] {
                for si in s {
                    out.push(Vector3::new(si * t[0] * vk, 0.0, 0.0));
                }
            }
        }
        out
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        ["x0+h, x1-h", "none", "z0+h/2, z0+h"]
    }
    fn control_point_count(&self) -> usize {
        40
    }
    /// `b` must stay positive: 5 % of `h`, so that the field starts nearly flat.
    fn start(&self, c: &Cuboid) -> Vec<f64> {
        let h = 0.65 * c.extent()[2].min(c.extent()[0] / 2.0);
        vec![0.05 * h, h]
    }
    fn start_grid(&self, c: &Cuboid, base: &[f64]) -> Vec<Vec<f64>> {
        let [l, _, hh] = c.extent();
        let hmax = hh.min(l / 2.0);
        [0.2, 0.4, 0.6, 0.8, 0.95]
            .iter()
            .map(|f| with_values(base, &[(1, f * hmax), (0, 0.05 * f * hmax)]))
            .collect()
    }
    /// `b` within 1 % … 90 % of `h` (valid is `0 < b < h`).
    fn clamp_start(&self, theta: &mut [f64]) {
        theta[0] = theta[0].clamp(0.01 * theta[1], 0.9 * theta[1]);
    }
    /// `b` cannot be zero (`0 < b < h`): a millionth of `h`.
    fn frozen_amplitude(&self, theta: &[f64], m: usize) -> f64 {
        if m == 0 {
            1e-6 * theta[1]
        } else {
            0.0
        }
    }
    /// The trapezoid narrows the down skin: `b > 0`.
    fn plausibility(&self, theta: &[f64]) -> f64 {
        theta[0]
    }
    fn sign_convention(&self) -> Option<&'static str> {
        Some("EFFECTS.md §2: the end faces move inward by b at the down skin")
    }
    fn example(&self, c: &Cuboid) -> Vec<f64> {
        let h = 0.5 * c.extent()[2].min(c.extent()[0] / 2.0);
        vec![0.1 * h, h]
    }
    fn reference_part(&self) -> Option<(&'static str, f64)> {
        Some(("trapezoid-box", 100.0))
    }
}
