//! Student-t quantiles for the prediction intervals.
//!
//! `P(T ≤ t) = 1 − ½ I_x(ν/2, ½)` for `t > 0`, with `x = ν / (ν + t²)` and `I_x(a, b)` the
//! regularised incomplete beta function, evaluated by its continued fraction (modified Lentz;
//! Press et al., *Numerical Recipes*, §6.4). The quantile is found by bisection on the CDF,
//! which is monotone, so it cannot fail to converge.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; relative error below 1e-14).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Γ(x) Γ(1 − x) = π / sin(πx)
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// One step of the modified Lentz method with the coefficient `aa`: updates `c` and `d`
/// (kept away from zero) and returns the factor `c·d` of the fraction's value.
fn lentz_step(aa: f64, c: &mut f64, d: &mut f64) -> f64 {
    const FPMIN: f64 = 1e-300;
    *d = 1.0 + aa * *d;
    if d.abs() < FPMIN {
        *d = FPMIN;
    }
    *c = 1.0 + aa / *c;
    if c.abs() < FPMIN {
        *c = FPMIN;
    }
    *d = 1.0 / *d;
    *d * *c
}

/// The continued fraction of the incomplete beta function (modified Lentz).
fn beta_continued_fraction(a: f64, b: f64, x: f64) -> f64 {
    const FPMIN: f64 = 1e-300;
    const EPS: f64 = 1e-15;
    let qab = a + b;
    let qap = a + 1.0;
    let qam = a - 1.0;
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < FPMIN {
        d = FPMIN;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=500 {
        let m = m as f64;
        let m2 = 2.0 * m;
        // the even and the odd step of the fraction
        h *= lentz_step(m * (b - m) * x / ((qam + m2) * (a + m2)), &mut c, &mut d);
        let del = lentz_step(
            -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)),
            &mut c,
            &mut d,
        );
        h *= del;
        if (del - 1.0).abs() < EPS {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function `I_x(a, b)`, `a, b > 0`, `0 ≤ x ≤ 1`.
pub fn regularized_incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_continued_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_continued_fraction(b, a, 1.0 - x) / b
    }
}

/// `P(T ≤ t)` for Student's t with `nu > 0` degrees of freedom.
pub fn student_t_cdf(t: f64, nu: f64) -> f64 {
    let x = nu / (nu + t * t);
    let tail = 0.5 * regularized_incomplete_beta(0.5 * nu, 0.5, x);
    if t > 0.0 {
        1.0 - tail
    } else {
        tail
    }
}

/// The `p`-quantile of Student's t with `nu` degrees of freedom (`0 < p < 1`; `nu` is
/// clamped to at least 1, and values above 1e7 behave as the normal distribution).
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    let nu = nu.clamp(1.0, 1e7);
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    if p == 0.5 {
        return 0.0;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, nu);
    }
    let mut hi = 2.0;
    while student_t_cdf(hi, nu) < p && hi < 1e300 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, nu) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi.max(1.0) {
            break;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_gamma_matches_factorials_and_half_integers() {
        // Γ(n) = (n−1)!, Γ(½) = √π, Γ(3/2) = √π / 2
        let mut fact = 1.0f64;
        for n in 1..20 {
            if n > 1 {
                fact *= (n - 1) as f64;
            }
            let got = ln_gamma(n as f64);
            assert!(
                (got - fact.ln()).abs() < 1e-12 * fact.ln().abs().max(1.0),
                "n = {n}"
            );
        }
        let sqrt_pi = std::f64::consts::PI.sqrt();
        assert!((ln_gamma(0.5) - sqrt_pi.ln()).abs() < 1e-13);
        assert!((ln_gamma(1.5) - (sqrt_pi / 2.0).ln()).abs() < 1e-13);
    }

    #[test]
    fn t_quantile_matches_closed_forms() {
        // ν = 1 (Cauchy): t_p = tan(π (p − ½)); ν = 2: t_p = (2p − 1) / √(2 p (1 − p))
        for &p in &[0.6, 0.75, 0.9, 0.95, 0.975, 0.995] {
            let cauchy = (std::f64::consts::PI * (p - 0.5)).tan();
            let got = student_t_quantile(p, 1.0);
            assert!(
                (got - cauchy).abs() < 1e-9 * cauchy.max(1.0),
                "p = {p}: {got} vs {cauchy}"
            );
            let two = (2.0 * p - 1.0) / (2.0 * p * (1.0 - p)).sqrt();
            let got = student_t_quantile(p, 2.0);
            assert!(
                (got - two).abs() < 1e-9 * two.max(1.0),
                "p = {p}: {got} vs {two}"
            );
        }
    }

    #[test]
    fn t_quantile_matches_tables_and_the_normal_limit() {
        // published table values (e.g. NIST/SEMATECH e-Handbook, table 1.3.6.7.2)
        let table = [
            (0.95, 5.0, 2.015_048),
            (0.95, 10.0, 1.812_461),
            (0.95, 30.0, 1.697_261),
            (0.975, 10.0, 2.228_139),
            (0.95, 100.0, 1.660_234),
        ];
        for (p, nu, t) in table {
            let got = student_t_quantile(p, nu);
            assert!((got - t).abs() < 2e-6, "p = {p}, ν = {nu}: {got} vs {t}");
        }
        let z95 = 1.644_853_626_951_472_2;
        assert!((student_t_quantile(0.95, 1e7) - z95).abs() < 1e-5);
        assert!((student_t_quantile(0.05, 10.0) + 1.812_461).abs() < 2e-6);
    }
}
