//! Pincushion effect — `pincushion(b, t_xneg, t_xpos, t_yneg, t_ypos, t_zneg, t_zpos)`,
//! part effect (EFFECTS.md §4, paper §3.4, Fig. 7).
//!
//! Order 3 on every axis with inner break-points `lo+b`, `hi−b` (5 functions each): 125
//! control points. Each face's layer of control points (index 0 for `neg`, 4 for `pos` on
//! the face's axis), restricted to indices 1…3 on the other axes, moves inward by the face's
//! `t`. Positive `t` is a subsidence.

use super::{with_values, Effect, EffectClass, ParamKind, ParamSpec, ValidRange};
use crate::geometry::{Cuboid, Point3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct Pincushion;

const fn depth(name: &'static str, meaning: &'static str) -> ParamSpec {
    ParamSpec {
        name,
        unit: "mm",
        meaning,
        kind: ParamKind::Amplitude,
    }
}

const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "b",
        unit: "mm",
        meaning: "width of the transition from the face's edges (and depth into the part)",
        kind: ParamKind::Breakpoint,
    },
    depth("t_xneg", "subsidence of the face at x0"),
    depth("t_xpos", "subsidence of the face at x1"),
    depth("t_yneg", "subsidence of the face at y0"),
    depth("t_ypos", "subsidence of the face at y1"),
    depth("t_zneg", "subsidence of the down skin (z0)"),
    depth("t_zpos", "subsidence of the top face (z1)"),
];

impl Effect for Pincushion {
    fn name(&self) -> &'static str {
        "pincushion"
    }
    fn class(&self) -> EffectClass {
        EffectClass::Part
    }
    fn description(&self) -> &'static str {
        "the faces of a massive part sink in their middle, fading towards the edges"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn orders(&self) -> [usize; 3] {
        [3, 3, 3]
    }
    fn ranges(&self, c: &Cuboid) -> Vec<ValidRange> {
        let e = c.extent();
        let mut r = vec![ValidRange {
            lo: 0.0,
            hi: e[0].min(e[1]).min(e[2]) / 2.0,
        }];
        r.extend(std::iter::repeat_n(ValidRange::ANY, 6));
        r
    }
    fn inner_breakpoints(&self, c: &Cuboid, t: &[f64]) -> [Vec<f64>; 3] {
        let b = t[0];
        std::array::from_fn(|a| vec![c.min[a] + b, c.max[a] - b])
    }
    fn breakpoint_rates(&self, _c: &Cuboid, _t: &[f64], m: usize) -> [Vec<f64>; 3] {
        let r = if m == 0 {
            vec![1.0, -1.0]
        } else {
            vec![0.0, 0.0]
        };
        [r.clone(), r.clone(), r]
    }
    fn control_displacements(
        &self,
        _c: &Cuboid,
        t: &[f64],
        n: [usize; 3],
        _id: &[Point3],
    ) -> Vec<Vector3> {
        let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let idx = [i, j, k];
                    let mut d = Vector3::zeros();
                    for a in 0..3 {
                        let (o1, o2) = ((a + 1) % 3, (a + 2) % 3);
                        let interior = |b: usize| idx[b] >= 1 && idx[b] + 1 < n[b];
                        if !(interior(o1) && interior(o2)) {
                            continue;
                        }
                        if idx[a] == 0 {
                            d[a] += t[1 + 2 * a];
                        } else if idx[a] == n[a] - 1 {
                            d[a] -= t[2 + 2 * a];
                        }
                    }
                    out.push(d);
                }
            }
        }
        out
    }
    fn breakpoint_text(&self) -> [&'static str; 3] {
        ["x0+b, x1-b", "y0+b, y1-b", "z0+b, z1-b"]
    }
    fn control_point_count(&self) -> usize {
        125
    }
    fn start(&self, c: &Cuboid) -> Vec<f64> {
        let e = c.extent();
        let m = e[0].min(e[1]).min(e[2]);
        vec![0.28 * m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    }
    fn start_grid(&self, c: &Cuboid, base: &[f64]) -> Vec<Vec<f64>> {
        let [l, w, h] = c.extent();
        let m = l.min(w).min(h) / 2.0;
        [0.15, 0.3, 0.45, 0.6, 0.8]
            .iter()
            .map(|f| with_values(base, &[(0, f * m)]))
            .collect()
    }
    /// The pincushion sinks the faces in: `Σ t > 0`.
    fn plausibility(&self, theta: &[f64]) -> f64 {
        theta[1..].iter().sum()
    }
    fn sign_convention(&self) -> Option<&'static str> {
        Some("EFFECTS.md §4: positive t is a subsidence")
    }
    fn example(&self, c: &Cuboid) -> Vec<f64> {
        let e = c.extent();
        let m = e[0].min(e[1]).min(e[2]);
        vec![0.25 * m, 0.2, 0.2, 0.2, 0.2, 0.1, 0.1]
    }
    fn reference_part(&self) -> Option<(&'static str, f64)> {
        Some(("cube", 50.0))
    }
    /// EFFECTS.md §4: the side faces sink alike (about twice the top and bottom), so one
    /// side face stands for the others, and the top for the bottom.
    fn stand_in(&self, param: &str) -> Option<&'static str> {
        match param {
            "t_xneg" | "t_xpos" | "t_yneg" | "t_ypos" => Some("t_ypos"),
            "t_zneg" | "t_zpos" => Some("t_zpos"),
            _ => None,
        }
    }
}
