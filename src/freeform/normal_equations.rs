//! The weighted normal equations of the free-form net and of the directions it must not
//! take (CAD frame, mm).
//!
//! For residual point `i` (foot `x̂_i`, warped normal `n_i`, residual `r_i`, weight `w_i`)
//! the net predicts `a_iᵀ c = n_i · Σ_j B_j(x̂_i) c_j`; the *nuisance* directions `g_i` are
//! those the fit already owns: `n_i · ∂u_e/∂θ_m(x̂_i)` for every effect parameter, and
//! `((q_i − o) × n_i, n_i)` for the rotation and translation of the point's view. Sums
//! `AᵀWA`, `AᵀWG`, `GᵀWG`, `AᵀWr`, `GᵀWr`, `rᵀWr` are taken over a fixed number of chunks,
//! reduced in chunk order: the same bits on any number of threads.
//!
//! The residual `r` of a converged fit is already W-orthogonal to the nuisance directions
//! (`GᵀWr ≈ 0`); the net's prediction is kept so too ([`constrain`]), so subtracting it
//! leaves the effects and poses at their optimum (to first order).

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::effects::EffectInstance;
use crate::ffd::Ffd;
use crate::geometry::{Point3, Vector3};
use crate::lack_of_fit::ResidualPoint;

/// Fixed number of chunks of the sums.
const CHUNKS: usize = 8;

/// The sums.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    pub k: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub g: DMatrix<f64>,
    pub b: DVector<f64>,
    pub gr: DVector<f64>,
    pub rr: f64,
    /// Σ w.
    pub weight: f64,
    pub n: usize,
}

/// The nuisance directions of a point: its effects' parameter rates and its view's pose.
pub struct Nuisance<'a> {
    pub effects: &'a [EffectInstance],
    pub n_views: usize,
    /// Pivot of the rotations (any point; the span does not depend on it).
    pub pivot: Point3,
}

impl Nuisance<'_> {
    pub fn len(&self) -> usize {
        6 * self.n_views + self.effects.iter().map(|e| e.params().len()).sum::<usize>()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn row(&self, p: &ResidualPoint, out: &mut [f64], rates: &mut Vec<Vector3>) {
        out.iter_mut().for_each(|v| *v = 0.0);
        let v = p.view as usize;
        let arm = (p.q - self.pivot).cross(&p.normal);
        for a in 0..3 {
            out[6 * v + a] = arm[a];
            out[6 * v + 3 + a] = p.normal[a];
        }
        let mut col = 6 * self.n_views;
        for e in self.effects {
            rates.resize(e.params().len(), Vector3::zeros());
            e.displacement_and_rates(&p.foot, rates);
            for r in rates.iter() {
                out[col] = p.normal.dot(r);
                col += 1;
            }
        }
    }
}

/// Accumulates the sums for the net's lattice `net` (its displacements are not used).
pub fn accumulate(
    net: &Ffd,
    points: &[ResidualPoint],
    values: &[f64],
    weights: &[f64],
    nuisance: &Nuisance,
) -> NormalEquations {
    let dim = 3 * net.control_point_count();
    let p = nuisance.len();
    let per = points.len().div_ceil(CHUNKS).max(1);
    let parts: Vec<NormalEquations> = (0..CHUNKS)
        .into_par_iter()
        .map(|ch| {
            let lo = (ch * per).min(points.len());
            let hi = ((ch + 1) * per).min(points.len());
            let mut s = NormalEquations {
                k: DMatrix::zeros(dim, dim),
                c: DMatrix::zeros(dim, p),
                g: DMatrix::zeros(p, p),
                b: DVector::zeros(dim),
                gr: DVector::zeros(p),
                rr: 0.0,
                weight: 0.0,
                n: 0,
            };
            let mut g = vec![0.0; p];
            let mut rates = Vec::new();
            let mut a: Vec<(usize, f64)> = Vec::with_capacity(3 * 216);
            for i in lo..hi {
                let pt = &points[i];
                let (w, r) = (weights[i], values[i]);
                if w <= 0.0 {
                    continue;
                }
                let cw = net.control_weights(&pt.foot);
                a.clear();
                for (j, bj) in cw.indices.iter().zip(&cw.weights) {
                    for comp in 0..3 {
                        let v = bj * pt.normal[comp];
                        if v != 0.0 {
                            a.push((3 * j + comp, v));
                        }
                    }
                }
                nuisance.row(pt, &mut g, &mut rates);
                for &(ia, va) in &a {
                    let wa = w * va;
                    for &(ib, vb) in &a {
                        if ib >= ia {
                            s.k[(ia, ib)] += wa * vb;
                        }
                    }
                    for (m, gm) in g.iter().enumerate() {
                        s.c[(ia, m)] += wa * gm;
                    }
                    s.b[ia] += wa * r;
                }
                for m in 0..p {
                    let wg = w * g[m];
                    for (l, gl) in g.iter().enumerate().take(p).skip(m) {
                        s.g[(m, l)] += wg * gl;
                    }
                    s.gr[m] += wg * r;
                }
                s.rr += w * r * r;
                s.weight += w;
                s.n += 1;
            }
            s
        })
        .collect();
    let mut it = parts.into_iter();
    let mut total = it.next().expect("CHUNKS > 0");
    for s in it {
        total.k += s.k;
        total.c += s.c;
        total.g += s.g;
        total.b += s.b;
        total.gr += s.gr;
        total.rr += s.rr;
        total.weight += s.weight;
        total.n += s.n;
    }
    symmetrise(&mut total.k);
    symmetrise(&mut total.g);
    total
}

/// Copies the upper triangle into the lower.
fn symmetrise(m: &mut DMatrix<f64>) {
    for i in 0..m.nrows() {
        for j in 0..i {
            m[(i, j)] = m[(j, i)];
        }
    }
}

/// The net restricted to predictions W-orthogonal to every nuisance direction: the
/// constraint `Cᵀ c = 0` (`C = AᵀWG`, i.e. `GᵀW (A c) = 0`) by the null-space method. Returns
/// `Z` (an orthonormal basis of the null space of `Cᵀ`, from the eigenvectors of `C Cᵀ`
/// whose eigenvalues are below `10⁻¹⁰` of the largest; directions no point informs drop
/// out of `C`), `Zᵀ K Z` and `Zᵀ b`. The net is then `c = Z y`.
pub fn constrain(ne: &NormalEquations) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let dim = ne.k.nrows();
    if ne.c.ncols() == 0 {
        return (DMatrix::identity(dim, dim), ne.k.clone(), ne.b.clone());
    }
    let cct = &ne.c * ne.c.transpose();
    let eig = nalgebra::SymmetricEigen::new(cct);
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..dim)
        .filter(|&i| eig.eigenvalues[i] <= 1e-10 * top)
        .collect();
    let z = DMatrix::from_fn(dim, keep.len(), |r, c| eig.eigenvectors[(r, keep[c])]);
    let mut kz = z.transpose() * &ne.k * &z;
    symmetrise_mean(&mut kz);
    let bz = z.transpose() * &ne.b;
    (z, kz, bz)
}

fn symmetrise_mean(m: &mut DMatrix<f64>) {
    for i in 0..m.nrows() {
        for j in 0..i {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}
