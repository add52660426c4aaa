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
//! The net is fitted *jointly* with a linearised step `δ` of the nuisance (effects and
//! poses): `min ‖r − Gδ − Ac‖²_W + λ cᵀRc`; eliminating `δ` ([`profile`]) leaves the net's
//! equations with the nuisance's weighted least-squares part taken out, so whatever the
//! effects can still describe in `r` (their error at the present values) goes to `δ`, not to
//! the net. Which net is the net is then fixed by a constraint in the metric of the part's
//! seen nominal surface ([`constrain`]): its prediction is orthogonal to every nuisance direction
//! integrated over the surface by area, not over the scanned points with the fit's robust
//! weights, which are those of a fit (the points a biased fit cuts where an out-of-family
//! field is large) and of a scanner (where it saw the part, how densely), and would make the
//! split between the effects and the net depend on both.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::fit::lack_of_fit::ResidualPoint;
use crate::geometry::ffd::Ffd;
use crate::geometry::{Point3, Vector3};
use crate::model::effects::EffectInstance;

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

/// The net's equations with the nuisance step eliminated (the profile of the joint
/// problem over `δ`): `K − C G⁺ Cᵀ`, `b − C G⁺ (Gᵀ W r)`, `rᵀWr − (GᵀWr)ᵀ G⁺ (GᵀWr)`, with
/// `G⁺` the pseudo-inverse of `GᵀWG` (eigenvalues below `10⁻¹²` of the largest dropped:
/// directions no point informs).
pub fn profile(ne: &NormalEquations) -> (DMatrix<f64>, DVector<f64>, f64) {
    if ne.g.nrows() == 0 {
        return (ne.k.clone(), ne.b.clone(), ne.rr);
    }
    let eig = nalgebra::SymmetricEigen::new(ne.g.clone());
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let inv = DVector::from_iterator(
        eig.eigenvalues.len(),
        eig.eigenvalues
            .iter()
            .map(|&v| if v > 1e-12 * top { 1.0 / v } else { 0.0 }),
    );
    let pinv = &eig.eigenvectors * DMatrix::from_diagonal(&inv) * eig.eigenvectors.transpose();
    let cp = &ne.c * &pinv;
    let mut k = &ne.k - &cp * ne.c.transpose();
    symmetrise_mean(&mut k);
    let b = &ne.b - &cp * &ne.gr;
    let rr = ne.rr - ne.gr.dot(&(&pinv * &ne.gr));
    (k, b, rr.max(0.0))
}

/// The net restricted to predictions orthogonal to every nuisance direction in the metric
/// of `cons` (`Aᵀ S G`, summed over the samples of the part's surface with their areas as
/// `S`, [`super::Surface`]): the constraint `consᵀ c = 0` by the null-space method. Returns
/// `Z` (an orthonormal basis of the null space of `consᵀ`, from the eigenvectors of
/// `cons consᵀ` whose eigenvalues are below `10⁻¹⁰` of the largest; directions no sample
/// informs drop out), `Zᵀ K Z` and `Zᵀ b` for the given `k`, `b` (those of [`profile`]).
/// The net is then `c = Z y`.
pub fn constrain(
    cons: &DMatrix<f64>,
    k: &DMatrix<f64>,
    b: &DVector<f64>,
) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let dim = k.nrows();
    if cons.ncols() == 0 {
        return (DMatrix::identity(dim, dim), k.clone(), b.clone());
    }
    let cct = cons * cons.transpose();
    let eig = nalgebra::SymmetricEigen::new(cct);
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..dim)
        .filter(|&i| eig.eigenvalues[i] <= 1e-10 * top)
        .collect();
    let z = DMatrix::from_fn(dim, keep.len(), |r, c| eig.eigenvectors[(r, keep[c])]);
    let mut kz = z.transpose() * k * &z;
    symmetrise_mean(&mut kz);
    let bz = z.transpose() * b;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A small joint problem, dense: `m` points, net columns `A` (m × d), nuisance `G`
    /// (m × p), weights `w`, values `r`; the sums as [`accumulate`] forms them.
    fn problem() -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>, DVector<f64>) {
        let (m, d, p) = (40, 7, 3);
        // a fixed pseudo-random sequence (no seed dependence)
        let mut s = 0.37_f64;
        let mut next = || {
            s = (s * 997.0 + 0.123).fract();
            s - 0.5
        };
        let a = DMatrix::from_fn(m, d, |_, _| next());
        let g = DMatrix::from_fn(m, p, |_, _| next());
        let w = DVector::from_fn(m, |_, _| 0.2 + (next() + 0.5));
        let r = DVector::from_fn(m, |_, _| next());
        (a, g, w, r)
    }

    fn sums(
        a: &DMatrix<f64>,
        g: &DMatrix<f64>,
        w: &DVector<f64>,
        r: &DVector<f64>,
    ) -> NormalEquations {
        let wm = DMatrix::from_diagonal(w);
        NormalEquations {
            k: a.transpose() * &wm * a,
            c: a.transpose() * &wm * g,
            g: g.transpose() * &wm * g,
            b: a.transpose() * &wm * r,
            gr: g.transpose() * &wm * r,
            rr: r.dot(&(&wm * r)),
            weight: w.sum(),
            n: r.len(),
        }
    }

    /// The profile is the joint cost minimised over the nuisance step: for any net `c`,
    /// `cᵀK'c − 2b'ᵀc + r'` equals `min_δ ‖r − Gδ − Ac‖²_W`, solved directly.
    #[test]
    fn profile_is_the_joint_cost_minimised_over_the_nuisance() {
        let (a, g, w, r) = problem();
        let ne = sums(&a, &g, &w, &r);
        let (kp, bp, rrp) = profile(&ne);
        let wm = DMatrix::from_diagonal(&w);
        for t in 0..3 {
            let c = DVector::from_fn(a.ncols(), |i, _| ((i + 3 * t) as f64 * 0.7).sin());
            let rc = &r - &a * &c;
            let delta = (g.transpose() * &wm * &g)
                .lu()
                .solve(&(g.transpose() * &wm * &rc))
                .unwrap();
            let e = &rc - &g * delta;
            let direct = e.dot(&(&wm * &e));
            let via = c.dot(&(&kp * &c)) - 2.0 * bp.dot(&c) + rrp;
            assert!(
                (direct - via).abs() < 1e-10 * direct.max(1.0),
                "{direct} vs {via}"
            );
        }
    }

    /// The constraint's basis spans the nets whose prediction is orthogonal to every
    /// nuisance direction in the constraint's metric (here unweighted: `Gᵀ A Z = 0`),
    /// orthonormal, of dimension `d − p`; and the reduced sums are `Zᵀ K Z`, `Zᵀ b`.
    #[test]
    fn constraint_is_orthogonality_in_its_own_metric() {
        let (a, g, w, r) = problem();
        let ne = sums(&a, &g, &w, &r);
        let (kp, bp, _) = profile(&ne);
        let (z, kz, bz) = constrain(&(a.transpose() * &g), &kp, &bp);
        assert_eq!(z.ncols(), a.ncols() - g.ncols());
        let ortho = g.transpose() * &a * &z;
        assert!(ortho.amax() < 1e-10, "{ortho}");
        let eye = z.transpose() * &z;
        assert!((eye - DMatrix::identity(z.ncols(), z.ncols())).amax() < 1e-10);
        assert!((kz - z.transpose() * &kp * &z).amax() < 1e-10);
        assert!((bz - z.transpose() * &bp).amax() < 1e-10);
        // not W-orthogonal in general: the weights are uneven
        let wm = DMatrix::from_diagonal(&w);
        assert!((g.transpose() * &wm * &a * &z).amax() > 1e-3);
    }
}
