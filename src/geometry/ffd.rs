//! The trivariate B-spline free-form deformation of the paper's eq. (1):
//!
//! `FFD(x) = Σ_ijk P_ijk N_i(x) N_j(y) N_k(z)`, with `P_ijk = ξ_ijk + ΔP_ijk`,
//!
//! where `ξ_ijk` are the Greville abscissae (the identity FFD, EFFECTS.md "Conventions") and
//! `ΔP_ijk` the control-point displacements. Because the identity part reproduces `x`
//! exactly, `FFD(x) = x + u(x)` with the displacement field `u(x) = Σ ΔP_ijk N_i N_j N_k`;
//! this module stores `ΔP` and evaluates `u`, which keeps full precision for displacements
//! of micrometres on parts of decimetres.
//!
//! Frame: the frame of the definition cuboid (the CAD/printer frame for the reference parts).
//! Units: mm. Outside the cuboid, coordinates are clamped into it.
//!
//! Control points are indexed `i + n_x (j + n_y k)`.

use rayon::prelude::*;

use crate::error::ModelError;
use crate::geometry::bspline::{BSplineBasis, MAX_ORDER};
use crate::geometry::{Cuboid, Matrix3, Point3, Vector3};

/// Calls the method `$kernel::<KX, KY, KZ>(args)` of `$on` for the order triples of the
/// effects of EFFECTS.md (curling and blocked shrinkage 3·2·2, pincushion 3·3·3, shrinkage
/// 2·2·2, trapezoid 2·2·3), which have unrolled kernels, and evaluates `$general` for any
/// other orders. The one list of those triples, for every kernel family.
macro_rules! dispatch_orders {
    ($orders:expr, $on:ident . $kernel:ident ( $($arg:expr),* ), $general:expr) => {
        match $orders {
            [3, 2, 2] => $on.$kernel::<3, 2, 2>($($arg),*),
            [3, 3, 3] => $on.$kernel::<3, 3, 3>($($arg),*),
            [2, 2, 2] => $on.$kernel::<2, 2, 2>($($arg),*),
            [2, 2, 3] => $on.$kernel::<2, 2, 3>($($arg),*),
            _ => $general,
        }
    };
}
pub(crate) use dispatch_orders;

/// Points per parallel task: large enough to amortise scheduling, small enough to balance.
pub const BATCH_CHUNK: usize = 8192;

/// A displacement field `u` in mm: one FFD, or several superposed (a recipe).
pub trait DisplacementField: Sync {
    /// `u(p)`.
    fn displacement(&self, p: &Point3) -> Vector3;
    /// `∂u/∂p` (3×3, row = component of `u`, column = coordinate).
    fn displacement_jacobian(&self, p: &Point3) -> Matrix3;

    /// The mapped point `p + u(p)`.
    fn map(&self, p: &Point3) -> Point3 {
        p + self.displacement(p)
    }

    /// `u` at many points, in parallel; the result does not depend on the thread count.
    fn displacement_batch(&self, points: &[Point3]) -> Vec<Vector3> {
        let mut out = vec![Vector3::zeros(); points.len()];
        out.par_chunks_mut(BATCH_CHUNK)
            .zip(points.par_chunks(BATCH_CHUNK))
            .for_each(|(o, p)| {
                for (oi, pi) in o.iter_mut().zip(p) {
                    *oi = self.displacement(pi);
                }
            });
        out
    }

    /// The exact inverse of `x ↦ x + u(x)`: the `x` with `x + u(x) = y`, by Newton's method
    /// from `x₀ = y − u(y)`. Converged when `|x + u(x) − y| ≤ opts.tolerance` (mm).
    fn inverse(&self, y: &Point3, opts: &InverseOptions) -> Result<Point3, ModelError> {
        newton_inverse(self, y, opts, |f, x| f.displacement(x))
    }
}

/// Newton's method for `x + s·u(x) = y` (`s` folded into `field`).
fn newton_inverse<F: DisplacementField + ?Sized>(
    field: &F,
    y: &Point3,
    opts: &InverseOptions,
    u: impl Fn(&F, &Point3) -> Vector3,
) -> Result<Point3, ModelError> {
    let mut x = y - u(field, y);
    let mut residual = f64::INFINITY;
    for _ in 0..opts.max_iterations {
        let r = x + u(field, &x) - y;
        residual = r.norm();
        if residual <= opts.tolerance {
            return Ok(x);
        }
        let j = Matrix3::identity() + field.displacement_jacobian(&x);
        let Some(step) = j.lu().solve(&r) else {
            break;
        };
        x -= step;
    }
    let r = x + u(field, &x) - y;
    if r.norm() <= opts.tolerance {
        return Ok(x);
    }
    residual = residual.min(r.norm());
    Err(ModelError::InverseNoConvergence {
        x: y.x,
        y: y.y,
        z: y.z,
        iterations: opts.max_iterations,
        residual,
        tolerance: opts.tolerance,
    })
}

/// Stopping rule of [`DisplacementField::inverse`].
#[derive(Clone, Copy, Debug)]
pub struct InverseOptions {
    /// mm; default 1e-9 (a nanometre).
    pub tolerance: f64,
    pub max_iterations: usize,
}

impl Default for InverseOptions {
    fn default() -> Self {
        InverseOptions {
            tolerance: 1e-9,
            max_iterations: 50,
        }
    }
}

/// A trivariate B-spline FFD over a definition cuboid, stored as control-point
/// displacements from the identity.
#[derive(Clone, Debug)]
pub struct Ffd {
    cuboid: Cuboid,
    bases: [BSplineBasis; 3],
    displacements: Vec<Vector3>,
}

/// The non-zero tensor-product weights at one point: `N_i(x) N_j(y) N_k(z)` for the
/// `order_x × order_y × order_z` control points around it — the derivative of the mapped
/// point with respect to each of those control points.
#[derive(Clone, Debug)]
pub struct ControlWeights {
    pub indices: Vec<usize>,
    pub weights: Vec<f64>,
}

impl Ffd {
    /// An FFD with the given bases (whose intervals must be the cuboid's) and control-point
    /// displacements (`n_x·n_y·n_z` of them).
    pub fn new(
        cuboid: Cuboid,
        bases: [BSplineBasis; 3],
        displacements: Vec<Vector3>,
    ) -> Result<Self, ModelError> {
        cuboid.validate()?;
        for (a, b) in bases.iter().enumerate() {
            if b.start() != cuboid.min[a] || b.end() != cuboid.max[a] {
                return Err(ModelError::Basis(format!(
                    "basis {a} spans [{}, {}] but the cuboid spans [{}, {}]",
                    b.start(),
                    b.end(),
                    cuboid.min[a],
                    cuboid.max[a]
                )));
            }
        }
        let n = bases[0].len() * bases[1].len() * bases[2].len();
        if displacements.len() != n {
            return Err(ModelError::Basis(format!(
                "{} control-point displacements for {n} control points",
                displacements.len()
            )));
        }
        Ok(Ffd {
            cuboid,
            bases,
            displacements,
        })
    }

    /// The identity FFD (all displacements zero) of the given bases.
    pub fn identity(cuboid: Cuboid, bases: [BSplineBasis; 3]) -> Result<Self, ModelError> {
        let n = bases[0].len() * bases[1].len() * bases[2].len();
        Ffd::new(cuboid, bases, vec![Vector3::zeros(); n])
    }

    pub fn cuboid(&self) -> &Cuboid {
        &self.cuboid
    }
    pub fn bases(&self) -> &[BSplineBasis; 3] {
        &self.bases
    }
    pub fn counts(&self) -> [usize; 3] {
        [
            self.bases[0].len(),
            self.bases[1].len(),
            self.bases[2].len(),
        ]
    }
    pub fn control_point_count(&self) -> usize {
        self.displacements.len()
    }
    pub fn displacements(&self) -> &[Vector3] {
        &self.displacements
    }
    #[inline(always)]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        let [nx, ny, _] = self.counts();
        i + nx * (j + ny * k)
    }

    /// The control points of the identity FFD: Greville abscissae on each axis.
    pub fn identity_control_points(&self) -> Vec<Point3> {
        let g = [
            self.bases[0].greville(),
            self.bases[1].greville(),
            self.bases[2].greville(),
        ];
        let mut out = Vec::with_capacity(self.displacements.len());
        for z in &g[2] {
            for y in &g[1] {
                for x in &g[0] {
                    out.push(Point3::new(*x, *y, *z));
                }
            }
        }
        out
    }

    /// The control points `P = ξ + ΔP` of this FFD.
    pub fn control_points(&self) -> Vec<Point3> {
        self.identity_control_points()
            .into_iter()
            .zip(&self.displacements)
            .map(|(p, d)| p + d)
            .collect()
    }

    /// Tensor-product weights at `p`.
    pub fn control_weights(&self, p: &Point3) -> ControlWeights {
        let bx = self.bases[0].eval(p.x);
        let by = self.bases[1].eval(p.y);
        let bz = self.bases[2].eval(p.z);
        let (kx, ky, kz) = (
            self.bases[0].order(),
            self.bases[1].order(),
            self.bases[2].order(),
        );
        let mut indices = Vec::with_capacity(kx * ky * kz);
        let mut weights = Vec::with_capacity(kx * ky * kz);
        for c in 0..kz {
            for b in 0..ky {
                for a in 0..kx {
                    indices.push(self.index(bx.first + a, by.first + b, bz.first + c));
                    weights.push(bx.values[a] * by.values[b] * bz.values[c]);
                }
            }
        }
        ControlWeights { indices, weights }
    }

    /// `u(p)` by the plain Cox–de Boor recursion over every control point: the naive
    /// per-point baseline of the benchmark and an oracle in tests.
    pub fn displacement_naive(&self, p: &Point3) -> Vector3 {
        let nx = self.bases[0].eval_all_naive(p.x);
        let ny = self.bases[1].eval_all_naive(p.y);
        let nz = self.bases[2].eval_all_naive(p.z);
        let mut u = Vector3::zeros();
        for (k, wz) in nz.iter().enumerate() {
            for (j, wy) in ny.iter().enumerate() {
                for (i, wx) in nx.iter().enumerate() {
                    u += self.displacements[self.index(i, j, k)] * (wx * wy * wz);
                }
            }
        }
        u
    }

    /// Sum over the non-zero tensor product with per-axis weights `wx, wy, wz`.
    #[inline(always)]
    fn contract(
        &self,
        first: [usize; 3],
        wx: &[f64; MAX_ORDER],
        wy: &[f64; MAX_ORDER],
        wz: &[f64; MAX_ORDER],
    ) -> Vector3 {
        let [nx, ny, _] = self.counts();
        let (kx, ky, kz) = (
            self.bases[0].order(),
            self.bases[1].order(),
            self.bases[2].order(),
        );
        let mut u = Vector3::zeros();
        for (c, &wzc) in wz.iter().enumerate().take(kz) {
            for (b, &wyb) in wy.iter().enumerate().take(ky) {
                let wyz = wyb * wzc;
                let row = nx * (first[1] + b + ny * (first[2] + c)) + first[0];
                let mut acc = Vector3::zeros();
                for (a, w) in wx.iter().enumerate().take(kx) {
                    acc += self.displacements[row + a] * *w;
                }
                u += acc * wyz;
            }
        }
        u
    }
}

impl Ffd {
    /// `u(p)` for orders known at compile time: [`Ffd::contract`] of
    /// [`BSplineBasis::eval`] with the same operations in the same order (bit-identical),
    /// unrolled, one bounds check per row of control points.
    #[inline(always)]
    fn displacement_fixed<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        p: &Point3,
    ) -> Vector3 {
        let (fx, wx) = self.bases[0].eval_fixed::<KX>(p.x);
        let (fy, wy) = self.bases[1].eval_fixed::<KY>(p.y);
        let (fz, wz) = self.bases[2].eval_fixed::<KZ>(p.z);
        let [nx, ny, _] = self.counts();
        let mut u = Vector3::zeros();
        for (c, wzc) in wz.iter().enumerate() {
            for (b, wyb) in wy.iter().enumerate() {
                let wyz = wyb * wzc;
                let row = nx * (fy + b + ny * (fz + c)) + fx;
                let mut acc = Vector3::zeros();
                for (d, w) in self.displacements[row..row + KX].iter().zip(&wx) {
                    acc += d * *w;
                }
                u += acc * wyz;
            }
        }
        u
    }

    /// `u(p)` and `∂u/∂p` together for orders known at compile time, in one sweep over the
    /// non-zero control points (values and x-derivatives of the bases by Horner's scheme).
    #[inline(always)]
    fn displacement_and_jacobian_fixed<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        p: &Point3,
    ) -> (Vector3, Matrix3) {
        let (fx, wx, dx) = self.bases[0].eval_fixed_with_derivative::<KX>(p.x);
        let (fy, wy, dy) = self.bases[1].eval_fixed_with_derivative::<KY>(p.y);
        let (fz, wz, dz) = self.bases[2].eval_fixed_with_derivative::<KZ>(p.z);
        let [nx, ny, _] = self.counts();
        let (mut u, mut gx, mut gy, mut gz) = (
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        for c in 0..KZ {
            for b in 0..KY {
                let row = nx * (fy + b + ny * (fz + c)) + fx;
                let mut acc = Vector3::zeros();
                let mut acc_dx = Vector3::zeros();
                for (a, d) in self.displacements[row..row + KX].iter().enumerate() {
                    acc += d * wx[a];
                    acc_dx += d * dx[a];
                }
                let wyz = wy[b] * wz[c];
                u += acc * wyz;
                gx += acc_dx * wyz;
                gy += acc * (dy[b] * wz[c]);
                gz += acc * (wy[b] * dz[c]);
            }
        }
        (u, Matrix3::from_columns(&[gx, gy, gz]))
    }

    /// `u(p)` and `∂u/∂p` (row = component of `u`, column = coordinate) in one evaluation:
    /// the correspondence step's need (the foot point and the normal carried through the
    /// warpage).
    #[inline]
    pub fn displacement_and_jacobian(&self, p: &Point3) -> (Vector3, Matrix3) {
        let orders = [
            self.bases[0].order(),
            self.bases[1].order(),
            self.bases[2].order(),
        ];
        dispatch_orders!(
            orders,
            self.displacement_and_jacobian_fixed(p),
            (self.displacement_any_order(p), self.jacobian_any_order(p))
        )
    }

    /// `∂u/∂p` for any orders by the dual-number triangular scheme (the general path).
    pub fn jacobian_any_order(&self, p: &Point3) -> Matrix3 {
        let (bx, dx) = self.bases[0].eval_with_derivative(p.x);
        let (by, dy) = self.bases[1].eval_with_derivative(p.y);
        let (bz, dz) = self.bases[2].eval_with_derivative(p.z);
        let first = [bx.first, by.first, bz.first];
        let cx = self.contract(first, &dx, &by.values, &bz.values);
        let cy = self.contract(first, &bx.values, &dy, &bz.values);
        let cz = self.contract(first, &bx.values, &by.values, &dz);
        Matrix3::from_columns(&[cx, cy, cz])
    }

    /// `u(p)` for any orders by the triangular scheme (the general path of
    /// [`DisplacementField::displacement`], and a baseline of the benchmark).
    #[inline]
    pub fn displacement_any_order(&self, p: &Point3) -> Vector3 {
        let bx = self.bases[0].eval(p.x);
        let by = self.bases[1].eval(p.y);
        let bz = self.bases[2].eval(p.z);
        self.contract(
            [bx.first, by.first, bz.first],
            &bx.values,
            &by.values,
            &bz.values,
        )
    }
}

impl DisplacementField for Ffd {
    /// Dispatches the orders of the effects of EFFECTS.md to unrolled kernels.
    #[inline]
    fn displacement(&self, p: &Point3) -> Vector3 {
        let orders = [
            self.bases[0].order(),
            self.bases[1].order(),
            self.bases[2].order(),
        ];
        dispatch_orders!(
            orders,
            self.displacement_fixed(p),
            self.displacement_any_order(p)
        )
    }

    fn displacement_jacobian(&self, p: &Point3) -> Matrix3 {
        self.displacement_and_jacobian(p).1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_ffd(seed: u64) -> Ffd {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cuboid = Cuboid::new([0.0, -5.0, 1.0], [95.0, 15.0, 9.0]).unwrap();
        let bases = [
            BSplineBasis::new(3, 0.0, 95.0, &[20.0, 75.0]).unwrap(),
            BSplineBasis::new(2, -5.0, 15.0, &[]).unwrap(),
            BSplineBasis::new(3, 1.0, 9.0, &[4.0]).unwrap(),
        ];
        let n = 5 * 2 * 4;
        let d = (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                )
            })
            .collect();
        Ffd::new(cuboid, bases, d).unwrap()
    }

    fn random_point(rng: &mut ChaCha8Rng, c: &Cuboid, margin: f64) -> Point3 {
        Point3::new(
            rng.random_range(c.min[0] - margin..c.max[0] + margin),
            rng.random_range(c.min[1] - margin..c.max[1] + margin),
            rng.random_range(c.min[2] - margin..c.max[2] + margin),
        )
    }

    #[test]
    fn identity_ffd_maps_every_point_to_itself() {
        let f = random_ffd(1);
        let id = Ffd::identity(*f.cuboid(), f.bases().clone()).unwrap();
        let cps = id.identity_control_points();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..1000 {
            let p = random_point(&mut rng, f.cuboid(), 0.0);
            // evaluate eq. (1) with the identity control points themselves
            let w = id.control_weights(&p);
            let mut q = Vector3::zeros();
            for (i, wi) in w.indices.iter().zip(&w.weights) {
                q += cps[*i].coords * *wi;
            }
            assert!((q - p.coords).norm() < 1e-12, "seed 2: {p} -> {q}");
            assert_eq!(id.map(&p), p);
        }
    }

    #[test]
    fn fast_evaluation_matches_naive_de_boor() {
        let seed = 3;
        let f = random_ffd(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..2000 {
            let p = random_point(&mut rng, f.cuboid(), 3.0);
            let a = f.displacement(&p);
            let b = f.displacement_naive(&p);
            assert!((a - b).norm() < 1e-13, "seed {seed}: {p}: {a} vs {b}");
        }
    }

    #[test]
    fn unrolled_kernels_match_naive_de_boor() {
        // the order combinations of EFFECTS.md, which `displacement` and
        // `displacement_and_jacobian` dispatch to fixed-order kernels, plus one that takes the
        // general path
        let seed = 6;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cuboid = Cuboid::new([0.0, -5.0, 1.0], [95.0, 15.0, 9.0]).unwrap();
        for orders in [[3, 2, 2], [3, 3, 3], [2, 2, 2], [2, 2, 3], [2, 3, 2]] {
            let inner: [&[f64]; 3] = [&[20.0, 75.0], &[0.0, 5.0], &[3.0, 4.0, 7.5]];
            let bases: [BSplineBasis; 3] = std::array::from_fn(|a| {
                BSplineBasis::new(orders[a], cuboid.min[a], cuboid.max[a], inner[a]).unwrap()
            });
            let n = bases.iter().map(|b| b.len()).product();
            let d = (0..n)
                .map(|_| {
                    Vector3::new(
                        rng.random_range(-0.5..0.5),
                        rng.random_range(-0.5..0.5),
                        rng.random_range(-0.5..0.5),
                    )
                })
                .collect();
            let f = Ffd::new(cuboid, bases, d).unwrap();
            for _ in 0..3000 {
                let p = random_point(&mut rng, &cuboid, 3.0);
                let (a, b) = (f.displacement(&p), f.displacement_naive(&p));
                assert!(
                    (a - b).norm() < 1e-13,
                    "seed {seed} orders {orders:?} {p}: {a} vs {b}"
                );
                let c = f.displacement_any_order(&p);
                assert!((a - c).norm() < 1e-14, "seed {seed} orders {orders:?}");
                // u with ∂u/∂p in one sweep against the general dual-number path (outside
                // the cuboid the columns along the clamped axes are zero in both)
                let (u, j) = f.displacement_and_jacobian(&p);
                let j0 = f.jacobian_any_order(&p);
                assert_eq!(u, a, "seed {seed} orders {orders:?} {p}");
                assert!(
                    (j - j0).norm() < 1e-11 * (1.0 + j0.norm()),
                    "seed {seed} orders {orders:?} {p}: J {j} vs {j0}"
                );
            }
        }
    }

    #[test]
    fn batch_equals_single_evaluation_bit_for_bit() {
        let f = random_ffd(4);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let pts: Vec<Point3> = (0..30_000)
            .map(|_| random_point(&mut rng, f.cuboid(), 1.0))
            .collect();
        let batch = f.displacement_batch(&pts);
        for (p, u) in pts.iter().zip(&batch) {
            assert_eq!(*u, f.displacement(p));
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let seed = 5;
        let f = random_ffd(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..500 {
            let p = random_point(&mut rng, &f.cuboid().grown(-0.01), 0.0);
            let j = f.displacement_jacobian(&p);
            let h = 1e-6;
            for a in 0..3 {
                let mut pp = p;
                let mut pm = p;
                pp[a] += h;
                pm[a] -= h;
                let fd = (f.displacement(&pp) - f.displacement(&pm)) / (2.0 * h);
                // order-2 axis (Y) is only C0 at knots, but has no inner knots here
                assert!(
                    (fd - j.column(a)).norm() < 1e-6,
                    "seed {seed} p={p} axis {a}: {fd} vs {}",
                    j.column(a)
                );
            }
        }
    }

    #[test]
    fn control_weights_are_the_derivative_wrt_control_points() {
        let seed = 6;
        let f = random_ffd(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let p = random_point(&mut rng, f.cuboid(), 0.0);
        let w = f.control_weights(&p);
        let total: f64 = w.weights.iter().sum();
        assert!((total - 1.0).abs() < 1e-13);
        for (idx, wt) in w.indices.iter().zip(&w.weights) {
            let mut d = f.displacements().to_vec();
            d[*idx].y += 1e-3;
            let g = Ffd::new(*f.cuboid(), f.bases().clone(), d).unwrap();
            let fd = (g.displacement(&p).y - f.displacement(&p).y) / 1e-3;
            assert!((fd - wt).abs() < 1e-9);
        }
    }

    #[test]
    fn inverse_round_trips_and_reports_failure() {
        let seed = 7;
        let f = random_ffd(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let opts = InverseOptions::default();
        for _ in 0..1000 {
            let x = random_point(&mut rng, f.cuboid(), 1.0);
            let y = f.map(&x);
            let back = f.inverse(&y, &opts).unwrap();
            assert!(
                (back - x).norm() < 1e-8,
                "seed {seed}: {x} -> {y} -> {back}"
            );
        }
        // a fold: a control point pushed far past its neighbours makes the map non-invertible
        let mut d = vec![Vector3::zeros(); f.control_point_count()];
        d[f.index(2, 0, 1)] = Vector3::new(500.0, 0.0, 0.0);
        let folded = Ffd::new(*f.cuboid(), f.bases().clone(), d).unwrap();
        let strict = InverseOptions {
            tolerance: 1e-9,
            max_iterations: 5,
        };
        let bad = (0..200)
            .map(|i| Point3::new(i as f64 * 0.5, 5.0, 5.0))
            .any(|y| folded.inverse(&y, &strict).is_err());
        assert!(bad, "a folded FFD must make some inverse fail");
    }
}
