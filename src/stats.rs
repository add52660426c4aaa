//! Median and quantiles of samples — the one definition the crate uses.
//!
//! **Definition.** The `q`-quantile of `n` values sorted as `x₀ ≤ … ≤ x₍ₙ₋₁₎` is the linear
//! interpolation between order statistics at position `h = q (n − 1)`:
//! `Q(q) = x⌊h⌋ + (h − ⌊h⌋) (x⌊h⌋₊₁ − x⌊h⌋)` — Hyndman & Fan's type 7, the default of R,
//! NumPy and Julia. `Q(0)` is the minimum, `Q(1)` the maximum, and `Q(0.5)` the usual median
//! (the middle value, or the mean of the two middle values for even `n`).
//!
//! **NaN.** NaN values are left out: they are not data. A sample with no value left (empty,
//! or all NaN) has no quantile (`None`). Infinite values are ordinary values. `q` is clamped
//! to `[0, 1]`; a NaN `q` gives `None`.
//!
//! Three entry points for three situations: [`quantile`] / [`median`] copy the values (small
//! samples, the caller keeps its order); [`quantile_in_place`] reorders the caller's buffer
//! and runs in `O(n)` by selection (large clouds); [`quantile_sorted`] reads an already sorted
//! NaN-free slice, for several quantiles of one sample.

/// Position of the `q`-quantile among `n ≥ 1` sorted values: the lower order statistic's
/// index and the interpolation weight of the next one.
fn position(n: usize, q: f64) -> (usize, f64) {
    let h = q.clamp(0.0, 1.0) * (n - 1) as f64;
    let i = (h.floor() as usize).min(n - 1);
    (i, h - i as f64)
}

/// Interpolates between the order statistics `lo ≤ hi` with weight `f` on `hi`. An infinite
/// end dominates the interpolation (`−∞` to `+∞` is read as the nearer one).
fn interpolate(lo: f64, hi: f64, f: f64) -> f64 {
    if f == 0.0 || lo == hi {
        lo
    } else if lo == f64::NEG_INFINITY && hi == f64::INFINITY {
        if f < 0.5 {
            lo
        } else {
            hi
        }
    } else if lo.is_infinite() {
        lo
    } else if hi.is_infinite() {
        hi
    } else {
        lo + f * (hi - lo)
    }
}

/// The `q`-quantile (type 7, see the module doc) of `sorted`, which must be sorted ascending
/// and free of NaN (e.g. by `sort_by(f64::total_cmp)` after leaving NaN out). `None` when empty
/// or `q` is NaN.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() || q.is_nan() {
        return None;
    }
    let (i, f) = position(sorted.len(), q);
    let hi = sorted.get(i + 1).copied().unwrap_or(sorted[i]);
    Some(interpolate(sorted[i], hi, f))
}

/// The `q`-quantile (type 7) of `values`, NaN left out. The order of `values` is kept.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    quantile_in_place(&mut v, q)
}

/// The median of `values` (the type-7 0.5-quantile), NaN left out.
pub fn median(values: &[f64]) -> Option<f64> {
    quantile(values, 0.5)
}

/// The `q`-quantile (type 7) of `values`, NaN left out, by selection in `O(n)`. `values` is
/// reordered (NaN moved to the end, the rest partitioned around the quantile).
pub fn quantile_in_place(values: &mut [f64], q: f64) -> Option<f64> {
    if q.is_nan() {
        return None;
    }
    // move NaN to the end, keep the numbers in front
    let mut n = 0;
    for k in 0..values.len() {
        if !values[k].is_nan() {
            values.swap(n, k);
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let v = &mut values[..n];
    let (i, f) = position(n, q);
    let (_, lo, upper) = v.select_nth_unstable_by(i, f64::total_cmp);
    let lo = *lo;
    let hi = if f > 0.0 {
        upper.iter().copied().fold(f64::INFINITY, f64::min)
    } else {
        lo
    };
    Some(interpolate(lo, hi, f))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded values in [-50, 50) with repeats (a small LCG: no dependency for a test).
    fn sample(seed: u64, n: usize) -> Vec<f64> {
        let mut s = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                // a coarse grid so that ties occur
                ((s >> 40) % 400) as f64 * 0.25 - 50.0
            })
            .collect()
    }

    /// Brute force from the definition: sort, then interpolate between ranks by hand.
    fn brute(values: &[f64], q: f64) -> Option<f64> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let h = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
        let lo = h.floor() as usize;
        let hi = h.ceil() as usize;
        Some(v[lo] + (h - lo as f64) * (v[hi] - v[lo]))
    }

    #[test]
    fn quantiles_match_the_sorted_brute_force() {
        let seed = 14;
        for n in [1, 2, 3, 4, 5, 10, 11, 100, 101, 1000] {
            let v = sample(seed + n as u64, n);
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            for q in [
                0.0,
                0.01,
                0.1,
                0.25,
                1.0 / 3.0,
                0.5,
                0.75,
                0.9,
                0.975,
                0.99,
                1.0,
            ] {
                let want = brute(&v, q).unwrap();
                let got = quantile(&v, q).unwrap();
                assert!((got - want).abs() <= 1e-12, "n {n}, q {q}: {got} vs {want}");
                let mut buf = v.clone();
                let in_place = quantile_in_place(&mut buf, q).unwrap();
                assert!((in_place - want).abs() <= 1e-12, "in place, n {n}, q {q}");
                let s = quantile_sorted(&sorted, q).unwrap();
                assert!((s - want).abs() <= 1e-12, "sorted, n {n}, q {q}");
                // the buffer is a permutation of the input
                buf.sort_by(f64::total_cmp);
                assert_eq!(buf, sorted);
            }
        }
    }

    #[test]
    fn median_is_the_middle_value_or_the_mean_of_the_two() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[7.0]), Some(7.0));
        assert_eq!(median(&[-1.0, 1.0]), Some(0.0));
        // ends and clamping
        let v = [5.0, -2.0, 9.0, 0.5];
        assert_eq!(quantile(&v, 0.0), Some(-2.0));
        assert_eq!(quantile(&v, 1.0), Some(9.0));
        assert_eq!(quantile(&v, -3.0), Some(-2.0));
        assert_eq!(quantile(&v, 7.0), Some(9.0));
        // h = 0.25 · 3 = 0.75 between −2 and 0.5
        assert_eq!(quantile(&v, 0.25), Some(-2.0 + 0.75 * 2.5));
        // the caller's order is kept
        assert_eq!(v, [5.0, -2.0, 9.0, 0.5]);
    }

    #[test]
    fn nan_values_are_left_out_and_empty_samples_have_no_quantile() {
        let with_nan = [f64::NAN, 3.0, 1.0, f64::NAN, 2.0, -f64::NAN];
        assert_eq!(median(&with_nan), Some(2.0));
        assert_eq!(quantile(&with_nan, 1.0), Some(3.0));
        let mut buf = with_nan;
        assert_eq!(quantile_in_place(&mut buf, 0.5), Some(2.0));
        assert!(
            buf[3..].iter().all(|x| x.is_nan()),
            "NaN moved to the end: {buf:?}"
        );
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[f64::NAN, f64::NAN]), None);
        assert_eq!(quantile_in_place(&mut [], 0.3), None);
        assert_eq!(quantile_sorted(&[], 0.3), None);
        assert_eq!(quantile(&[1.0, 2.0], f64::NAN), None);
        // infinities are values
        assert_eq!(median(&[f64::INFINITY, 1.0, f64::NEG_INFINITY]), Some(1.0));
        assert_eq!(quantile(&[f64::INFINITY, 1.0], 1.0), Some(f64::INFINITY));
        assert_eq!(quantile(&[f64::INFINITY, 1.0], 0.5), Some(f64::INFINITY));
        assert_eq!(median(&[f64::NEG_INFINITY, 1.0]), Some(f64::NEG_INFINITY));
        assert_eq!(
            quantile(&[f64::NEG_INFINITY, f64::INFINITY], 0.75),
            Some(f64::INFINITY)
        );
    }

    #[test]
    fn quantiles_are_monotone_in_q() {
        let v = sample(99, 257);
        let mut last = f64::NEG_INFINITY;
        for k in 0..=200 {
            let q = quantile(&v, k as f64 / 200.0).unwrap();
            assert!(q >= last, "q {}: {q} < {last}", k as f64 / 200.0);
            last = q;
        }
    }
}
