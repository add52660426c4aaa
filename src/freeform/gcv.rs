//! The penalised solve and its weight by generalised cross-validation (Craven & Wahba
//! 1979). For `min_c ‖r − A c‖²_W + λ cᵀ R c` (nuisance already projected out, so `K = AᵀWA`
//! and `b = AᵀWr` are projected), `R = L Lᵀ` (Cholesky) and `L⁻¹ K L⁻ᵀ = V Λ Vᵀ` diagonalise
//! the problem for every λ at once: with `β = Vᵀ L⁻¹ b`,
//!
//! `c(λ) = L⁻ᵀ V (Λ + λ)⁻¹ β`, `edf(λ) = Σ Λ_i/(Λ_i + λ)`,
//! `RSS(λ) = rᵀWr − Σ β_i² (Λ_i + 2λ)/(Λ_i + λ)²`,
//! `GCV(λ) = N · RSS(λ) / (N − edf(λ))²`,
//!
//! minimised over a log grid of λ (`10⁻⁸ … 10⁴` times `tr K / tr R`, 8 per decade), then
//! refined by golden-section search on `log λ` within the best grid interval.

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
    #[error("freeform: the smoothness penalty is not positive definite")]
    Penalty,
    #[error("freeform: {0} residual points are too few for a net of {1} unknowns")]
    TooFew(usize, usize),
}

struct Diagonal {
    l: DMatrix<f64>,
    v: DMatrix<f64>,
    lam: Vec<f64>,
    beta: Vec<f64>,
    rr: f64,
    n: f64,
}

impl Diagonal {
    fn edf(&self, lambda: f64) -> f64 {
        self.lam.iter().map(|l| l / (l + lambda)).sum()
    }
    fn rss(&self, lambda: f64) -> f64 {
        let drop: f64 = self
            .lam
            .iter()
            .zip(&self.beta)
            .map(|(l, b)| b * b * (l + 2.0 * lambda) / (l + lambda).powi(2))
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
            self.lam.len(),
            self.lam
                .iter()
                .zip(&self.beta)
                .map(|(l, b)| b / (l + lambda)),
        );
        let y = &self.v * scaled;
        self.l
            .transpose()
            .solve_upper_triangular(&y)
            .unwrap_or_else(|| DVector::zeros(y.len()))
    }
}

/// Solves with the GCV weight. `k`, `b`, `rr` are the projected normal equations, `r` the
/// penalty, `n` the number of points.
pub fn solve(
    k: &DMatrix<f64>,
    b: &DVector<f64>,
    rr: f64,
    r: &DMatrix<f64>,
    n: usize,
) -> Result<GcvSolution, GcvError> {
    let dim = k.nrows();
    if n <= dim / 4 + 10 {
        return Err(GcvError::TooFew(n, dim));
    }
    let chol = r.clone().cholesky().ok_or(GcvError::Penalty)?;
    let l = chol.l();
    let li_k = l.solve_lower_triangular(k).ok_or(GcvError::Penalty)?;
    let m = l
        .solve_lower_triangular(&li_k.transpose())
        .ok_or(GcvError::Penalty)?;
    let m = (&m + m.transpose()) * 0.5;
    let eig = nalgebra::SymmetricEigen::new(m);
    let li_b = l.solve_lower_triangular(b).ok_or(GcvError::Penalty)?;
    let beta = eig.eigenvectors.transpose() * li_b;
    let d = Diagonal {
        l,
        v: eig.eigenvectors,
        lam: eig.eigenvalues.iter().map(|v| v.max(0.0)).collect(),
        beta: beta.iter().copied().collect(),
        rr,
        n: n as f64,
    };
    let scale = (k.trace() / r.trace()).max(1e-300);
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
            r[(i, i)] += 1e-9;
        }
        let k = DMatrix::identity(n, n);
        let rr = y.dot(&y);
        let sol = solve(&k, &y, rr, &r, n).unwrap();
        let direct = |lambda: f64| {
            let a = &k + &r * lambda;
            let inv = a.clone().try_inverse().unwrap();
            let c = &inv * &y;
            let edf = (&inv * &k).trace();
            let res = &y - &c;
            let rss = res.dot(&res);
            (c, edf, rss, n as f64 * rss / (n as f64 - edf).powi(2))
        };
        let (c, edf, rss, gcv) = direct(sol.lambda);
        assert!((&c - &sol.coefficients).abs().max() < 1e-8, "seed {SEED}");
        assert!((edf - sol.edf).abs() < 1e-8 && (rss - sol.rss).abs() < 1e-8);
        assert!((gcv - sol.gcv).abs() < 1e-10);
        for e in -60..=40 {
            let l = 10f64.powf(e as f64 / 10.0);
            assert!(
                direct(l).3 >= gcv - 1e-12,
                "λ = {l}: GCV below the chosen one"
            );
        }
        assert!(sol.edf > 3.0 && sol.edf < 30.0, "edf {}", sol.edf);
    }
}
