//! The penalised solve and its weight by generalised cross-validation (Craven & Wahba
//! 1979). For `min_c ‖r − A c‖²_W + λ cᵀ R c` (nuisance already projected out, so `K = AᵀWA`
//! and `b = AᵀWr` are projected), one diagonalisation serves every λ: with a tiny ridge
//! `K' = K + ε I` (`ε = 10⁻⁹ max diag K`, so that controls no point sees are still
//! determined — by the penalty), `K' = L Lᵀ` (Cholesky) and `L⁻¹ R L⁻ᵀ = V Σ Vᵀ`,
//! `β = Vᵀ L⁻¹ b`:
//!
//! `c(λ) = L⁻ᵀ V (I + λΣ)⁻¹ β`, `edf(λ) = Σ 1/(1 + λσ_i)`,
//! `RSS(λ) = rᵀWr − Σ β_i² (1 + 2λσ_i)/(1 + λσ_i)²`,
//! `GCV(λ) = N · RSS(λ) / (N − edf(λ))²`,
//!
//! minimised over a log grid of λ (`10⁻⁸ … 10⁴` times `tr K / tr R`, 8 per decade), then
//! refined by golden-section search on `log λ` within the best grid interval. (Factoring the
//! data side rather than the penalty keeps the eigenvalues that matter accurate: the
//! penalty's near-null directions would otherwise swamp them.)

use nalgebra::{DMatrix, DVector};

/// The chosen solution.
#[derive(Clone, Debug)]
pub struct GcvSolution {
    pub coefficients: DVector<f64>,
    pub lambda: f64,
    pub edf: f64,
    pub gcv: f64,
    pub rss: f64,
}

/// Why the penalised solve failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum GcvError {
    #[error(
        "freeform: the normal equations are not positive definite (no scan point on the net?)"
    )]
    Singular,
    #[error("freeform: {0} residual points are too few for a net of {1} unknowns")]
    TooFew(usize, usize),
}

struct Diagonal {
    l: DMatrix<f64>,
    v: DMatrix<f64>,
    sig: Vec<f64>,
    beta: Vec<f64>,
    rr: f64,
    n: f64,
}

impl Diagonal {
    fn edf(&self, lambda: f64) -> f64 {
        self.sig.iter().map(|s| 1.0 / (1.0 + lambda * s)).sum()
    }
    fn rss(&self, lambda: f64) -> f64 {
        let drop: f64 = self
            .sig
            .iter()
            .zip(&self.beta)
            .map(|(s, b)| b * b * (1.0 + 2.0 * lambda * s) / (1.0 + lambda * s).powi(2))
            .sum();
        (self.rr - drop).max(0.0)
    }
    fn gcv(&self, lambda: f64) -> f64 {
        let d = self.n - self.edf(lambda);
        if d <= 0.0 {
            return f64::INFINITY;
        }
        self.n * self.rss(lambda) / (d * d)
    }
    fn coefficients(&self, lambda: f64) -> DVector<f64> {
        let scaled = DVector::from_iterator(
            self.sig.len(),
            self.sig
                .iter()
                .zip(&self.beta)
                .map(|(s, b)| b / (1.0 + lambda * s)),
        );
        let y = &self.v * scaled;
        self.l
            .transpose()
            .solve_upper_triangular(&y)
            .unwrap_or_else(|| DVector::zeros(y.len()))
    }
}

/// Solves with the GCV weight. `k`, `b`, `rr` are the projected normal equations, `r` the
/// penalty, `n` the number of points. `admissible` judges a solution: when GCV's is not,
/// λ is raised along the grid to the first that is (the largest if none is) — GCV on a
/// scan of 10⁵ points may choose a λ so small that directions the points barely inform
/// take displacements of millimetres.
pub fn solve(
    k: &DMatrix<f64>,
    b: &DVector<f64>,
    rr: f64,
    r: &DMatrix<f64>,
    n: usize,
    admissible: impl Fn(&DVector<f64>) -> bool,
) -> Result<GcvSolution, GcvError> {
    let dim = k.nrows();
    if n <= dim / 4 + 10 {
        return Err(GcvError::TooFew(n, dim));
    }
    let top = (0..dim).map(|i| k[(i, i)]).fold(0.0, f64::max);
    if !(top > 0.0 && top.is_finite()) {
        return Err(GcvError::Singular);
    }
    let mut kr = k.clone();
    for i in 0..dim {
        kr[(i, i)] += 1e-9 * top;
    }
    let l = kr.cholesky().ok_or(GcvError::Singular)?.l();
    let li_r = l.solve_lower_triangular(r).ok_or(GcvError::Singular)?;
    let m = l
        .solve_lower_triangular(&li_r.transpose())
        .ok_or(GcvError::Singular)?;
    let m = (&m + m.transpose()) * 0.5;
    let eig = nalgebra::SymmetricEigen::new(m);
    let li_b = l.solve_lower_triangular(b).ok_or(GcvError::Singular)?;
    let beta = eig.eigenvectors.transpose() * li_b;
    let d = Diagonal {
        l,
        v: eig.eigenvectors,
        sig: eig.eigenvalues.iter().map(|v| v.max(0.0)).collect(),
        beta: beta.iter().copied().collect(),
        rr,
        n: n as f64,
    };
    let scale = (k.trace() / r.trace().max(1e-300)).max(1e-300);
    let grid: Vec<f64> = (0..=96)
        .map(|i| scale * 10f64.powf(-8.0 + i as f64 / 8.0))
        .collect();
    let mut best = 0;
    let mut best_v = f64::INFINITY;
    for (i, l) in grid.iter().enumerate() {
        let v = d.gcv(*l);
        if v < best_v {
            best_v = v;
            best = i;
        }
    }
    // golden section on log λ between the neighbours of the best grid point
    let (mut a, mut c) = (
        grid[best.saturating_sub(1)].ln(),
        grid[(best + 1).min(grid.len() - 1)].ln(),
    );
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..40 {
        let x1 = c - phi * (c - a);
        let x2 = a + phi * (c - a);
        if d.gcv(x1.exp()) <= d.gcv(x2.exp()) {
            c = x2;
        } else {
            a = x1;
        }
    }
    let lambda = (0.5 * (a + c)).exp();
    let lambda = if d.gcv(lambda) <= best_v {
        lambda
    } else {
        grid[best]
    };
    // the smallest admissible λ at or above GCV's: up the grid until the net is admissible
    let lambda = if admissible(&d.coefficients(lambda)) {
        lambda
    } else {
        grid.iter()
            .copied()
            .filter(|l| *l > lambda)
            .find(|l| admissible(&d.coefficients(*l)))
            .unwrap_or(grid[grid.len() - 1])
    };
    Ok(GcvSolution {
        coefficients: d.coefficients(lambda),
        lambda,
        edf: d.edf(lambda),
        gcv: d.gcv(lambda),
        rss: d.rss(lambda),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A 1-D smoothing problem (identity design on a noisy sine, second-difference penalty):
    /// the diagonalised RSS, edf and coefficients agree with a direct solve at the chosen λ,
    /// and GCV's λ is at the minimum of a brute-force scan of the direct GCV.
    #[test]
    fn diagonalised_gcv_agrees_with_direct_solves() {
        const SEED: u64 = 11;
        let n = 60;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let nd = Normal::new(0.0, 0.05).unwrap();
        let y = DVector::from_fn(n, |i, _| (i as f64 / 9.0).sin() + nd.sample(&mut rng));
        let mut r = DMatrix::zeros(n, n);
        for i in 0..n - 2 {
            for (a, wa) in [(i, 1.0), (i + 1, -2.0), (i + 2, 1.0)] {
                for (b, wb) in [(i, 1.0), (i + 1, -2.0), (i + 2, 1.0)] {
                    r[(a, b)] += wa * wb;
                }
            }
        }
        for i in 0..n {
            r[(i, i)] += 1e-6;
        }
        let k = DMatrix::identity(n, n);
        let rr = y.dot(&y);
        let sol = solve(&k, &y, rr, &r, n, |_| true).unwrap();
        let kr = &k + DMatrix::identity(n, n) * 1e-9;
        let direct = |lambda: f64| {
            let a = &kr + &r * lambda;
            let inv = a.clone().try_inverse().unwrap();
            let c = &inv * &y;
            let edf = (&inv * &kr).trace();
            let res = &y - &c;
            let rss = res.dot(&res);
            (c, edf, rss, n as f64 * rss / (n as f64 - edf).powi(2))
        };
        let (c, edf, rss, gcv) = direct(sol.lambda);
        let dc = (&c - &sol.coefficients).abs().max();
        assert!(dc < 1e-7, "seed {SEED}: coefficients differ by {dc}");
        assert!((edf - sol.edf).abs() < 1e-6, "edf {edf} vs {}", sol.edf);
        assert!(
            (rss - sol.rss).abs() < 1e-7 * rr,
            "rss {rss} vs {}",
            sol.rss
        );
        assert!(
            (gcv / sol.gcv - 1.0).abs() < 1e-6,
            "gcv {gcv} vs {}",
            sol.gcv
        );
        for e in -60..=40 {
            let l = 10f64.powf(e as f64 / 10.0);
            assert!(
                direct(l).3 >= gcv * (1.0 - 1e-6),
                "λ = {l}: GCV below the chosen one"
            );
        }
        assert!(sol.edf > 3.0 && sol.edf < 30.0, "edf {}", sol.edf);
        // an admissibility bound GCV's solution breaks raises λ to the first grid λ that
        // meets it (and the direct solve there agrees); the one below it breaks the bound
        let peak = direct(30.0 * sol.lambda).0.amax();
        assert!(peak < sol.coefficients.amax(), "smoother, smaller");
        let bound = |c: &DVector<f64>| c.amax() <= peak;
        let raised = solve(&k, &y, rr, &r, n, bound).unwrap();
        assert!(
            raised.lambda > sol.lambda,
            "{} vs {}",
            raised.lambda,
            sol.lambda
        );
        assert!(bound(&raised.coefficients));
        assert!((direct(raised.lambda).0 - &raised.coefficients).abs().max() < 1e-7);
        assert!(!bound(&direct(raised.lambda / 10f64.powf(1.0 / 8.0)).0));
    }
}
