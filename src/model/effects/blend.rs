//! Where an instance's margin reaches into other material (composite parts, issue 12): the
//! field fades out over the margin there instead of stopping at the margin's edge. CAD frame,
//! mm.
//!
//! EFFECTS.md lets an instance act within its cuboid `C` grown by the margin `m`, with the
//! field outside `C` that of the nearest point of `C`. On a part of one feature the grown
//! cuboid holds only the feature's own warped and pre-deformed surface, and the field there
//! is EFFECTS.md's. On a composite it also holds a strip of the neighbouring features (the
//! cuboid under a bar's curled end, the rod beside a block's trapezoid face), and the
//! clamped field ends on that strip with a step: the warped part would tear, and no closed
//! mesh can pre-deform it away. So, with `O` the material outside `C` (the bodies' boxes
//! less `C`), `r` the distance from `C` and `δ` that from `O`, and `s(t) = 3t² − 2t³` on
//! `[0, 1]`:
//!
//! `w(x) = 1 − s(r/m) · (1 − s((δ/m − n)/(1 − n)))`,  `u_blended(x) = w(x) · u(x)`.
//!
//! `w` is 1 in `C` and wherever `O` is farther than the margin (every part of one feature,
//! and the free space around a composite's own faces, keep EFFECTS.md's field bit for bit),
//! falls to 0 at the grown cuboid's edge in and near `O` (continuous with "no others"), and
//! is continuous everywhere in between. `n = NEAR` (½): the neighbour's warped and
//! pre-deformed surfaces lie within `n·m` of it, where the fade reaches nought at the grown
//! edge; only between `n·m` and `m` from `O`, in free space, a step `1 − s(…)` is left at that
//! edge.

use crate::geometry::{Cuboid, Point3, Vector3};

/// Within this fraction of the margin from the other material, the field is nought at the
/// margin's edge (the warped and pre-deformed surfaces of the neighbour lie there).
pub const NEAR: f64 = 0.5;

/// Pieces of material thinner than this (mm) are rounding between a region and its body's
/// bounds (a region given to 0.1 mm), not a neighbour.
pub const MIN_PIECE: f64 = 0.1;

/// The other material near an instance's cuboid, and its margin.
#[derive(Clone, Debug, PartialEq)]
pub struct Blend {
    /// Boxes of material outside the cuboid (CAD frame, mm), within reach of the margin.
    pub neighbours: Vec<Cuboid>,
    pub margin: f64,
}

/// `s(t) = 3t² − 2t³` on `[0, 1]` (0 below, 1 above) and its derivative.
#[inline]
fn smoothstep(t: f64) -> (f64, f64) {
    if t <= 0.0 {
        (0.0, 0.0)
    } else if t >= 1.0 {
        (1.0, 0.0)
    } else {
        (t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t))
    }
}

/// The distance from `p` to `c` and its gradient (zero inside).
#[inline]
fn distance(c: &Cuboid, p: &Point3) -> (f64, Vector3) {
    let d = Vector3::new(
        p.x - p.x.clamp(c.min[0], c.max[0]),
        p.y - p.y.clamp(c.min[1], c.max[1]),
        p.z - p.z.clamp(c.min[2], c.max[2]),
    );
    let r = d.norm();
    if r > 0.0 {
        (r, d / r)
    } else {
        (0.0, Vector3::zeros())
    }
}

/// `a \ b` as at most six disjoint boxes (slabs across X, then Y, then Z).
pub fn difference(a: &Cuboid, b: &Cuboid) -> Vec<Cuboid> {
    if (0..3).any(|k| b.max[k] <= a.min[k] || b.min[k] >= a.max[k]) {
        return vec![*a];
    }
    let mut out = Vec::new();
    let mut rest = *a;
    for k in 0..3 {
        if b.min[k] > rest.min[k] {
            let mut s = rest;
            s.max[k] = b.min[k];
            out.push(s);
            rest.min[k] = b.min[k];
        }
        if b.max[k] < rest.max[k] {
            let mut s = rest;
            s.min[k] = b.max[k];
            out.push(s);
            rest.max[k] = b.max[k];
        }
    }
    out
}

impl Blend {
    /// The blend of an instance on `region` with `margin`, given the material's boxes
    /// (`None` when no material outside `region` lies within reach: the field is EFFECTS.md's
    /// unchanged).
    pub fn new(region: &Cuboid, margin: f64, material: &[Cuboid]) -> Option<Blend> {
        if margin <= 0.0 {
            return None;
        }
        let reach = region.grown(2.0 * margin);
        let neighbours: Vec<Cuboid> = material
            .iter()
            .flat_map(|m| difference(m, region))
            .filter(|piece| {
                (0..3).all(|k| piece.max[k] >= reach.min[k] && piece.min[k] <= reach.max[k])
                    && (0..3).all(|k| piece.max[k] - piece.min[k] > MIN_PIECE)
            })
            .collect();
        (!neighbours.is_empty()).then_some(Blend { neighbours, margin })
    }

    /// `w(p)` and `∇w(p)` for the instance on `region` (see the module doc).
    pub fn weight(&self, region: &Cuboid, p: &Point3) -> (f64, Vector3) {
        let m = self.margin;
        let (r, dr) = distance(region, p);
        if r == 0.0 {
            return (1.0, Vector3::zeros());
        }
        let (mut delta, mut dd) = (f64::INFINITY, Vector3::zeros());
        for n in &self.neighbours {
            let (d, g) = distance(n, p);
            if d < delta {
                (delta, dd) = (d, g);
            }
        }
        let (sd, sd1) = smoothstep((delta / m - NEAR) / (1.0 - NEAR));
        let sd1 = sd1 / (1.0 - NEAR);
        let inside = 1.0 - sd;
        if inside == 0.0 {
            return (1.0, Vector3::zeros());
        }
        let (sr, sr1) = smoothstep(r / m);
        let w = 1.0 - sr * inside;
        let grad = -(dr * (sr1 / m) * inside) + dd * (sr * sd1 / m);
        (w, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
        Cuboid { min, max }
    }

    #[test]
    fn difference_covers_exactly_the_points_of_a_outside_b() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let a = c([0.0; 3], [10.0, 6.0, 4.0]);
        for b in [
            c([2.0, -1.0, 1.0], [5.0, 3.0, 9.0]),
            c([-1.0; 3], [11.0, 7.0, 5.0]),
            c([20.0; 3], [21.0; 3]),
            c([3.0, 2.0, 1.0], [4.0, 3.0, 2.0]),
        ] {
            let pieces = difference(&a, &b);
            let vol = |x: &Cuboid| x.extent().iter().product::<f64>();
            for _ in 0..2000 {
                let p = Point3::new(
                    rng.random_range(-2.0..12.0),
                    rng.random_range(-2.0..8.0),
                    rng.random_range(-2.0..6.0),
                );
                let strictly = |x: &Cuboid| (0..3).all(|k| p[k] > x.min[k] && p[k] < x.max[k]);
                let n = pieces.iter().filter(|x| strictly(x)).count();
                let want = strictly(&a) && !(0..3).all(|k| p[k] >= b.min[k] && p[k] <= b.max[k]);
                assert_eq!(n, usize::from(want), "{p:?} {b:?}");
            }
            assert!(pieces.iter().map(vol).sum::<f64>() <= vol(&a) + 1e-12);
        }
    }

    #[test]
    fn weight_is_one_inside_and_far_from_material_nought_at_the_edge_in_it() {
        let region = c([0.0; 3], [10.0, 10.0, 4.0]);
        let material = [region, c([10.0, 0.0, 0.0], [20.0, 10.0, 20.0])];
        let b = Blend::new(&region, 2.0, &material).unwrap();
        assert_eq!(b.neighbours.len(), 1);
        let w = |x: f64, y: f64, z: f64| b.weight(&region, &Point3::new(x, y, z)).0;
        assert_eq!(w(5.0, 5.0, 2.0), 1.0);
        assert_eq!(w(10.0, 5.0, 2.0), 1.0);
        // free space around the region's own faces, far from the neighbour: EFFECTS.md's
        assert_eq!(w(-1.5, 5.0, 2.0), 1.0);
        assert_eq!(w(5.0, 5.0, 5.5), 1.0);
        // in the neighbour: from 1 at the face to 0 at the margin's edge, halfway at 1 mm
        assert!((w(11.0, 5.0, 2.0) - 0.5).abs() < 1e-12);
        assert!(w(12.0, 5.0, 2.0).abs() < 1e-12);
        assert!(w(10.0, 5.0, 5.9).abs() < 0.01);
        // near the neighbour, in free space: nought at the grown edge too
        assert!(w(12.0, -0.9, 2.0).abs() < 1e-12);
        assert!(w(12.0, -1.5, 2.0) > 0.1 && w(12.0, -1.5, 2.0) < 1.0);
        // no neighbour within reach: no blend
        assert!(Blend::new(&region, 2.0, &[region]).is_none());
        assert!(Blend::new(&region, 0.0, &material).is_none());
        // a region short of its body by rounding has no neighbour
        assert!(Blend::new(&c([0.0; 3], [10.0, 10.0, 3.95]), 2.0, &[region]).is_none());
    }

    /// `∇w` against central differences, and `w` continuous (no step larger than its
    /// gradient allows) along random segments through the margin.
    #[test]
    fn gradient_matches_finite_differences_and_the_weight_is_continuous() {
        let region = c([0.0; 3], [10.0, 10.0, 4.0]);
        let material = [
            region,
            c([10.0, 2.0, 0.0], [20.0, 8.0, 20.0]),
            c([-5.0, 0.0, 4.0], [3.0, 10.0, 9.0]),
        ];
        let b = Blend::new(&region, 2.0, &material).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let h = 1e-6;
        let mut checked = 0;
        for _ in 0..4000 {
            let p = Point3::new(
                rng.random_range(-3.0..13.0),
                rng.random_range(-3.0..13.0),
                rng.random_range(-3.0..7.0),
            );
            let (w, g) = b.weight(&region, &p);
            assert!((0.0..=1.0).contains(&w));
            let mut fd = Vector3::zeros();
            for k in 0..3 {
                let mut a = p;
                let mut z = p;
                a[k] += h;
                z[k] -= h;
                fd[k] = (b.weight(&region, &a).0 - b.weight(&region, &z).0) / (2.0 * h);
            }
            // skip the kinks (the medial planes of the min over boxes, the cuboids' edges)
            if (fd - g).norm() < 1e-4 {
                checked += 1;
            } else {
                assert!((fd - g).norm() < 3.0, "{p:?}: {g:?} vs {fd:?}");
            }
            let q = p + Vector3::new(1e-4, -1e-4, 1e-4);
            let inside = region.grown(2.0).contains(&p) && region.grown(2.0).contains(&q);
            if inside {
                assert!((b.weight(&region, &q).0 - w).abs() < 1e-3, "{p:?}");
            }
        }
        assert!(checked > 3900, "{checked}");
    }

    /// A blended instance: its Jacobian (product rule) against central differences of its
    /// displacement, and its parameter rates the unblended rates times the weight.
    #[test]
    fn a_blended_instance_has_the_jacobian_and_rates_of_the_weighted_field() {
        use crate::geometry::ffd::DisplacementField;
        use crate::model::effects::{Curling, Effect, EffectInstance};
        let bar = c([0.0; 3], [95.0, 20.0, 8.0]);
        let material = [bar, c([95.0, -5.0, 0.0], [125.0, 25.0, 30.0])];
        let plain = EffectInstance::new(&Curling, bar, Curling.example(&bar)).unwrap();
        let blended = plain.clone().blended_into(&material);
        assert!(blended.blend().is_some());
        let same = blended.with_params(Curling.example(&bar)).unwrap();
        assert!(same.blend().is_some());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut ra, mut rb) = (vec![Vector3::zeros(); 3], vec![Vector3::zeros(); 3]);
        let h = 1e-6;
        let mut faded = 0;
        for _ in 0..3000 {
            let p = Point3::new(
                rng.random_range(90.0..98.0),
                rng.random_range(-3.0..23.0),
                rng.random_range(-2.0..11.0),
            );
            let w = blended.blend().unwrap().weight(&bar, &p).0;
            let u = blended.displacement(&p);
            assert!((u - plain.displacement(&p) * w).norm() < 1e-12);
            let ub = blended.displacement_and_rates(&p, &mut rb);
            let ua = plain.displacement_and_rates(&p, &mut ra);
            assert!((ub - ua * w).norm() < 1e-12);
            for (a, b) in ra.iter().zip(&rb) {
                assert!((b - a * w).norm() < 1e-12);
            }
            let (_, j) = blended.displacement_and_jacobian(&p);
            let mut fd = crate::geometry::Matrix3::zeros();
            for k in 0..3 {
                let (mut a, mut z) = (p, p);
                a[k] += h;
                z[k] -= h;
                let col = (blended.displacement(&a) - blended.displacement(&z)) / (2.0 * h);
                fd.set_column(k, &col);
            }
            if (fd - j).norm() < 1e-5 {
                faded += usize::from(w < 1.0 && w > 0.0);
            } else {
                // only at the kinks: the cuboid's and the knots' edges
                assert!((fd - j).norm() < 1.0, "{p:?}: {j:?} vs {fd:?}");
            }
        }
        assert!(faded > 300, "{faded}");
    }
}
