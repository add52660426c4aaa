//! The smoothness penalty of the free-form net: second differences of the control-point
//! displacements along each axis (a P-spline penalty, Eilers & Marx 1996), each scaled by
//! `1/h_a⁴` like `∫ (∂²u/∂x_a²)²` (`h_a` the control-point spacing, mm); plus a small
//! first-difference term (`1 %` at the part's length), so that parts of the net no scan
//! point sees follow the seen ones instead of drifting (the down skin of a
//! bar scanned from above takes the top's displacement rather than an arbitrary slope);
//! and the mixed second differences of each pair of axes, scaled by `2/(h_a² h_b²)` (the
//! thin-plate energy's `2 (∂²u/∂x_a∂x_b)²`), so that only affine nets are (nearly) free:
//! a multilinear net would turn what one view saw against what another saw at no cost, the
//! same as a change of the views' relative pose, which the scan cannot tell from it.
//! Unknowns are ordered `3·(i + n_x (j + n_y k)) + component`; the penalty is the same for
//! each component.

use nalgebra::DMatrix;

/// The penalty matrix for a lattice of `counts` control points with spacings `h` (mm) on
/// a part whose longest side is `length` (mm).
pub fn penalty(counts: [usize; 3], h: [f64; 3], length: f64) -> DMatrix<f64> {
    let m = counts[0] * counts[1] * counts[2];
    let mut r = DMatrix::zeros(3 * m, 3 * m);
    let index = |i: usize, j: usize, k: usize| i + counts[0] * (j + counts[1] * k);
    let first = 1e-2 / (length * length).max(1e-9);
    let mut add = |stencil: &[(usize, f64)], weight: f64| {
        for &(a, wa) in stencil {
            for &(b, wb) in stencil {
                for comp in 0..3 {
                    r[(3 * a + comp, 3 * b + comp)] += weight * wa * wb;
                }
            }
        }
    };
    for axis in 0..3 {
        let step = |i: usize, j: usize, k: usize, d: usize| match axis {
            0 => index(i + d, j, k),
            1 => index(i, j + d, k),
            _ => index(i, j, k + d),
        };
        let mut lens = counts;
        lens[axis] = 1;
        let n = counts[axis];
        for k in 0..lens[2] {
            for j in 0..lens[1] {
                for i in 0..lens[0] {
                    for s in 0..n.saturating_sub(2) {
                        let st = [
                            (step(i, j, k, s), 1.0),
                            (step(i, j, k, s + 1), -2.0),
                            (step(i, j, k, s + 2), 1.0),
                        ];
                        add(&st, 1.0 / h[axis].powi(4));
                    }
                    for s in 0..n.saturating_sub(1) {
                        let st = [(step(i, j, k, s), -1.0), (step(i, j, k, s + 1), 1.0)];
                        add(&st, first / h[axis].powi(2));
                    }
                }
            }
        }
    }
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        mixed(counts, a, b, 2.0 / (h[a] * h[a] * h[b] * h[b]), &mut add);
    }
    r
}

/// The mixed second differences along axes `a` and `b` (`a < b`), `Δ_a Δ_b c` on every
/// cell of the lattice, each added with `weight` (the `2 (∂²u/∂x_a∂x_b)²` of the thin-plate
/// energy). Without them a multilinear net (the down skin turned against the upper one,
/// `u ∝ (x − x_c)(z − z_c)`) would be free, and it trades with the views' relative pose.
fn mixed(
    counts: [usize; 3],
    a: usize,
    b: usize,
    weight: f64,
    add: &mut impl FnMut(&[(usize, f64)], f64),
) {
    let index = |i: [usize; 3]| i[0] + counts[0] * (i[1] + counts[1] * i[2]);
    let mut lens = counts;
    lens[a] = lens[a].saturating_sub(1);
    lens[b] = lens[b].saturating_sub(1);
    for k in 0..lens[2] {
        for j in 0..lens[1] {
            for i in 0..lens[0] {
                let at = |da: usize, db: usize| {
                    let mut p = [i, j, k];
                    p[a] += da;
                    p[b] += db;
                    index(p)
                };
                let st = [
                    (at(0, 0), 1.0),
                    (at(1, 0), -1.0),
                    (at(0, 1), -1.0),
                    (at(1, 1), 1.0),
                ];
                add(&st, weight);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    /// A net that is affine in the control indices along every axis has no second
    /// differences: its penalty is the first-difference and ridge terms alone, far below that
    /// of a zig-zag of the same size.
    #[test]
    fn affine_nets_are_nearly_free_and_zig_zags_are_not() {
        let counts = [6, 4, 4];
        let h = [15.0, 6.0, 3.0];
        let r = penalty(counts, h, 90.0);
        let m = counts.iter().product::<usize>();
        let mut lin = DVector::zeros(3 * m);
        let mut zig = DVector::zeros(3 * m);
        for k in 0..4 {
            for j in 0..4 {
                for i in 0..6 {
                    let idx = i + 6 * (j + 4 * k);
                    lin[3 * idx + 2] = 0.1 * (i as f64 / 5.0) - 0.05 * (j as f64 / 3.0);
                    zig[3 * idx + 2] = if (i + j + k) % 2 == 0 { 0.1 } else { -0.1 };
                }
            }
        }
        let p_lin = (lin.transpose() * &r * &lin)[(0, 0)];
        let p_zig = (zig.transpose() * &r * &zig)[(0, 0)];
        assert!(p_lin > 0.0 && p_lin < 1e-3 * p_zig, "{p_lin} vs {p_zig}");
        // a bilinear net (the down skin turned against the upper, 0.1 mm at the corners)
        // has no pure second differences, but the mixed ones charge it: exactly its
        // 2 Σ (Δ_x Δ_z c)² / (h_x² h_z²) above the affine terms
        let mut bil = DVector::zeros(3 * m);
        for k in 0..4 {
            for j in 0..4 {
                for i in 0..6 {
                    let idx = i + 6 * (j + 4 * k);
                    bil[3 * idx + 2] = 0.1 * (i as f64 / 5.0 - 0.5) * (k as f64 / 3.0 - 0.5);
                }
            }
        }
        let p_bil = (bil.transpose() * &r * &bil)[(0, 0)];
        let cells = (5 * 4 * 3) as f64;
        let want = cells * 2.0 * (0.1 / 15.0_f64).powi(2) / (h[0] * h[0] * h[2] * h[2]);
        assert!(p_bil > 100.0 * p_lin, "{p_bil} vs {p_lin}");
        assert!(
            (p_bil - want).abs() < 0.01 * want + 2.0 * p_lin,
            "{p_bil} vs {want}"
        );
        // symmetric, and its null space is the constants only
        assert!((&r - r.transpose()).abs().max() == 0.0);
        let eig = r.clone().symmetric_eigen();
        let zero = eig.eigenvalues.iter().filter(|v| v.abs() < 1e-12).count();
        assert_eq!(zero, 3, "one constant per component");
    }
}
