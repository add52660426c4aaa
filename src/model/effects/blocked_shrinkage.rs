//! Blocked shrinkage — `blocked_shrinkage(h, d1, d2, λ)`, part effect (EFFECTS.md §3,
//! paper §3.3, Fig. 6).
//!
//! X: order 3 with eight inner break-points `x0+d1/2, x0+d1, x0+d1+λd2, x0+d1+d2` and their
//! mirrors (11 functions); Y, Z: order 2: 44 control points.
//! `ΔP_ijk = (0, σ_j h c_i, 0)`, `σ = (−1, +1)`, `c = (0,0,0,0,1,1,1,0,0,0,0)`.
//! Closed form: `u_y = h (2η − 1) g(s)` with `s = min(x−x0, x1−x) − d1` and `g` rising from
//! 0 at `s = 0` to 1 at `s = d2` with its inflection at `λ d2`.

use super::{with_values, Effect, EffectClass, ParamKind, ParamSpec, ValidRange};
use crate::error::ModelError;
use crate::geometry::{Cuboid, Point3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct BlockedShrinkage;

const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "h",
        unit: "mm",
        meaning: "outward bulge of both long walls between the transition zones",
        kind: ParamKind::Amplitude,
    },
    ParamSpec {
        name: "d1",
        unit: "mm",
        meaning: "distance from the edge at which the warpage begins",
        kind: ParamKind::Breakpoint,
    },
    ParamSpec {
        name: "d2",
        unit: "mm",
        meaning: "width of the transition region, from d1",
        kind: ParamKind::Breakpoint,
    },
    ParamSpec {
        name: "lambda",
        unit: "1",
        meaning: "relative position of the inflection point within d2",
        kind: ParamKind::BreakpointRatio,
    },
];

impl Effect for BlockedShrinkage {
    fn name(&self) -> &'static str {
        "blocked_shrinkage"
    }
    fn class(&self) -> EffectClass {
        EffectClass::Part
    }
    fn description(&self) -> &'static str {
        "powder held in a cavity blocks the shrinkage: the long walls along X bulge outward in Y"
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
            ValidRange::ANY,
            ValidRange {
                lo: 0.0,
                hi: l / 2.0,
            },
            ValidRange {
                lo: 0.0,
                hi: l / 2.0,
            },
            ValidRange { lo: 0.0, hi: 1.0 },
        ]
    }
    fn check_coupled(&self, c: &Cuboid, t: &[f64]) -> Result<(), ModelError> {
        let half = c.extent()[0] / 2.0;
        if t[1] + t[2] >= half {
            return Err(ModelError::ParamRange {
                effect: "blocked_shrinkage".into(),
                param: "d2".into(),
                value: t[2],
                range: format!(
                    "(0, L/2 − d1 = {}) (d1 + d2 < L/2 is required)",
                    half - t[1]
                ),
            });
        }
        Ok(())
    }
    fn inner_breakpoints(&self, c: &Cuboid, t: &[f64]) -> [Vec<f64>; 3] {
        let (x0, x1) = (c.min[0], c.max[0]);
        let (d1, d2, l) = (t[1], t[2], t[3]);
        let x = vec![
            x0 + d1 / 2.0,
            x0 + d1,
            x0 + d1 + l * d2,
            x0 + d1 + d2,
            x1 - d1 - d2,
            x1 - d1 - l * d2,
            x1 - d1,
            x1 - d1 / 2.0,
        ];
        [x, vec![], vec![]]
    }
    fn breakpoint_rates(&self, _c: &Cuboid, t: &[f64], m: usize) -> [Vec<f64>; 3] {
        let (d2, l) = (t[2], t[3]);
        let x = match m {
            1 => vec![0.5, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -0.5],
            2 => vec![0.0, 0.0, l, 1.0, -1.0, -l, 0.0, 0.0],
            3 => vec![0.0, 0.0, d2, 0.0, 0.0, -d2, 0.0, 0.0],
            _ => vec![0.0; 8],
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
        let c = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        let sigma = [-1.0, 1.0];
        let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
        for _k in 0..n[2] {
            for sj in sigma {
                for ci in c {
                    out.push(Vector3::new(0.0, sj * t[0] * ci, 0.0));
                }
            }
        }
        out
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        [
            "x0+d1/2, x0+d1, x0+d1+lambda*d2, x0+d1+d2 and mirrors x1-d1-d2, x1-d1-lambda*d2, x1-d1, x1-d1/2",
            "none",
            "none",
        ]
    }
    fn control_point_count(&self) -> usize {
        44
    }
    fn start(&self, c: &Cuboid) -> Vec<f64> {
        let l = c.extent()[0];
        vec![0.0, 0.125 * l, 0.26 * l, 0.39]
    }
    fn start_grid(&self, c: &Cuboid, base: &[f64]) -> Vec<Vec<f64>> {
        let l = c.extent()[0];
        let mut out = Vec::new();
        for d1 in [0.04, 0.1, 0.16, 0.24] {
            for d2 in [0.1, 0.2, 0.3] {
                if d1 + d2 < 0.48 {
                    for lam in [0.35, 0.65] {
                        out.push(with_values(base, &[(1, d1 * l), (2, d2 * l), (3, lam)]));
                    }
                }
            }
        }
        out
    }
    /// Blocked shrinkage bulges the walls out: `h > 0`.
    fn plausibility(&self, theta: &[f64]) -> f64 {
        theta[0]
    }
    fn sign_convention(&self) -> Option<&'static str> {
        Some("EFFECTS.md §3: positive h is an outward bulge of both walls")
    }
    fn example(&self, c: &Cuboid) -> Vec<f64> {
        let l = c.extent()[0];
        vec![0.3, 0.1 * l, 0.25 * l, 0.5]
    }
    fn reference_part(&self) -> Option<(&'static str, f64)> {
        Some(("frame", 60.0))
    }
}
