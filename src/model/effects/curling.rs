//! Curling — `curling(d, h1, h2)`, position dependent (EFFECTS.md §1, paper §3.1, Fig. 4).
//!
//! X: order 3, inner break-points `x0+d`, `x1−d` (5 functions); Y, Z: order 2 (2 each):
//! 20 control points. `ΔP_ijk = (0, 0, w_i · (k = 0 ? h1 : h2))`, `w = (1, 0, 0, 0, 1)`.
//! Closed form: `u_z = (h1(1−ζ) + h2 ζ)(1 − s/d)²` for `s = min(x−x0, x1−x) < d`.

use super::{with_values, Effect, EffectClass, ParamKind, ParamSpec, ValidRange};
use crate::geometry::{Cuboid, Point3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct Curling;

const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "d",
        unit: "mm",
        meaning: "distance from the end at which the curl vanishes",
        kind: ParamKind::Breakpoint,
    },
    ParamSpec {
        name: "h1",
        unit: "mm",
        meaning: "rise of the down-skin edge at the part's ends (+Z lifts)",
        kind: ParamKind::Amplitude,
    },
    ParamSpec {
        name: "h2",
        unit: "mm",
        meaning: "rise of the upper-skin edge at the part's ends (+Z lifts)",
        kind: ParamKind::Amplitude,
    },
];

impl Effect for Curling {
    fn name(&self) -> &'static str {
        "curling"
    }
    fn class(&self) -> EffectClass {
        EffectClass::PositionDependent
    }
    fn description(&self) -> &'static str {
        "the ends of a long part bend up in Z along X, more at the down skin than at the top"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn orders(&self) -> [usize; 3] {
        [3, 2, 2]
    }
    fn ranges(&self, c: &Cuboid) -> Vec<ValidRange> {
        let l = c.extent()[0];
        vec![
            ValidRange {
                lo: 0.0,
                hi: l / 2.0,
            },
            ValidRange::ANY,
            ValidRange::ANY,
        ]
    }
    fn inner_breakpoints(&self, c: &Cuboid, t: &[f64]) -> [Vec<f64>; 3] {
        [vec![c.min[0] + t[0], c.max[0] - t[0]], vec![], vec![]]
    }
    fn breakpoint_rates(&self, _c: &Cuboid, _t: &[f64], m: usize) -> [Vec<f64>; 3] {
        let x = if m == 0 {
            vec![1.0, -1.0]
        } else {
            vec![0.0, 0.0]
        };
        [x, vec![], vec![]]
    }
    fn control_displacements(
        &self,
        _c: &Cuboid,
        t: &[f64],
        n: [usize; 3],
        _id: &[Point3],
    ) -> Vec<Vector3> {
        let w = [1.0, 0.0, 0.0, 0.0, 1.0];
        let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
        for k in 0..n[2] {
            for _j in 0..n[1] {
                for wi in w {
                    let h = if k == 0 { t[1] } else { t[2] };
                    out.push(Vector3::new(0.0, 0.0, wi * h));
                }
            }
        }
        out
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        ["x0+d, x1-d", "none", "none"]
    }
    fn control_point_count(&self) -> usize {
        20
    }
    fn start(&self, c: &Cuboid) -> Vec<f64> {
        vec![0.29 * c.extent()[0], 0.0, 0.0]
    }
    fn start_grid(&self, c: &Cuboid, base: &[f64]) -> Vec<Vec<f64>> {
        let l = c.extent()[0];
        [0.08, 0.15, 0.22, 0.3, 0.38, 0.45]
            .iter()
            .map(|f| with_values(base, &[(0, f * l)]))
            .collect()
    }
    /// Curling lifts the ends: `h1 + h2 > 0`.
    fn plausibility(&self, theta: &[f64]) -> f64 {
        theta[1] + theta[2]
    }
    fn sign_convention(&self) -> Option<&'static str> {
        Some("EFFECTS.md §1: positive h1, h2 lift the ends (+Z)")
    }
    fn example(&self, c: &Cuboid) -> Vec<f64> {
        vec![0.25 * c.extent()[0], 0.3, 0.2]
    }
    fn reference_part(&self) -> Option<(&'static str, f64)> {
        Some(("tensile-bar", 95.0))
    }
}
