//! Uniform shrinkage — `shrinkage(sx, sy, sz)` (EFFECTS.md §5).
//!
//! Order 2 on every axis, no inner break-points: 8 control points.
//! `ΔP = −s ⊙ (P_identity − c)` with `c` the cuboid's centre, so `u = −s ⊙ (x − c)`.
//! `s` are fractions (0.005 = 0.5 %); positive values shrink.

use super::{Effect, EffectClass, ParamKind, ParamSpec, ValidRange};
use crate::geometry::{Cuboid, Point3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct Shrinkage;

const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "sx",
        unit: "1",
        meaning: "shrinkage along X as a fraction (0.005 = 0.5 %)",
        kind: ParamKind::Strain,
    },
    ParamSpec {
        name: "sy",
        unit: "1",
        meaning: "shrinkage along Y as a fraction",
        kind: ParamKind::Strain,
    },
    ParamSpec {
        name: "sz",
        unit: "1",
        meaning: "shrinkage along Z as a fraction",
        kind: ParamKind::Strain,
    },
];

impl Effect for Shrinkage {
    fn name(&self) -> &'static str {
        "shrinkage"
    }
    fn class(&self) -> EffectClass {
        EffectClass::Uniform
    }
    fn description(&self) -> &'static str {
        "homogeneous shrinkage towards the centre of the cuboid"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn orders(&self) -> [usize; 3] {
        [2, 2, 2]
    }
    fn ranges(&self, _c: &Cuboid) -> Vec<ValidRange> {
        // a part that shrinks to nothing or grows to twice its size is not a print
        vec![ValidRange { lo: -0.5, hi: 0.5 }; 3]
    }
    fn inner_breakpoints(&self, _c: &Cuboid, _t: &[f64]) -> [Vec<f64>; 3] {
        [vec![], vec![], vec![]]
    }
    fn breakpoint_rates(&self, _c: &Cuboid, _t: &[f64], _m: usize) -> [Vec<f64>; 3] {
        [vec![], vec![], vec![]]
    }
    fn control_displacements(
        &self,
        c: &Cuboid,
        t: &[f64],
        _n: [usize; 3],
        id: &[Point3],
    ) -> Vec<Vector3> {
        let cc = c.center();
        id.iter()
            .map(|p| {
                Vector3::new(
                    -t[0] * (p.x - cc.x),
                    -t[1] * (p.y - cc.y),
                    -t[2] * (p.z - cc.z),
                )
            })
            .collect()
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        ["none", "none", "none"]
    }
    fn control_point_count(&self) -> usize {
        8
    }
    fn sign_convention(&self) -> Option<&'static str> {
        Some("EFFECTS.md §5: positive values shrink")
    }
    fn start(&self, _c: &Cuboid) -> Vec<f64> {
        vec![0.0; 3]
    }
    fn example(&self, _c: &Cuboid) -> Vec<f64> {
        vec![0.004, 0.004, 0.006]
    }
}
