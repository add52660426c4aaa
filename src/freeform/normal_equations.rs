//! The weighted normal equations of the free-form net and of the directions it must not
//! take (CAD frame, mm).
//!
//! For residual point `i` (foot `x̂_i`, warped normal `n_i`, residual `r_i`, weight `w_i`)
//! the net predicts `a_iᵀ c = n_i · Σ_j B_j(x̂_i) c_j`; the *nuisance* directions `g_i` are
//! those the fit already owns: `n_i · ∂u_e/∂θ_m(x̂_i)` for every effect parameter, and
//! `((q_i − o) × n_i, n_i)` for the rotation and translation of the point's view. Sums
//! `AᵀWA`, `AᵀWG`, `GᵀWG`, `AᵀWr`, `GᵀWr`, `rᵀWr` are taken over a fixed number of chunks,
//! reduced in chunk order: the same bits on any number of threads.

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
                    for l in m..p {
                        s.g[(m, l)] += wg * g[l];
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

/// `(K, b, rr)` with the nuisance directions projected out (the Schur complement):
/// `K − C G⁺ Cᵀ`, `b − C G⁺ (Gᵀr)`, `rr − (Gᵀr)ᵀ G⁺ (Gᵀr)`; `G⁺` the pseudo-inverse
/// (directions no point informs — a face the scan did not see — are dropped).
pub fn project_out(ne: &NormalEquations) -> (DMatrix<f64>, DVector<f64>, f64) {
    if ne.g.nrows() == 0 {
        return (ne.k.clone(), ne.b.clone(), ne.rr);
    }
    let eig = nalgebra::SymmetricEigen::new(ne.g.clone());
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let mut inv = DMatrix::zeros(ne.g.nrows(), ne.g.ncols());
    for (i, l) in eig.eigenvalues.iter().enumerate() {
        if *l > 1e-10 * top {
            let v = eig.eigenvectors.column(i);
            inv += v * v.transpose() / *l;
        }
    }
    let cg = &ne.c * &inv;
    let mut k = &ne.k - &cg * ne.c.transpose();
    symmetrise_mean(&mut k);
    let b = &ne.b - &cg * &ne.gr;
    let rr = ne.rr - (ne.gr.transpose() * &inv * &ne.gr)[(0, 0)];
    (k, b, rr.max(0.0))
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
