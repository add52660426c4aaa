//! Putative correspondences between scan samples (scan frame) and reference samples (CAD
//! frame): nearest neighbours in descriptor space ([`super::features`]).
//!
//! The descriptors have 33 dimensions, where a k-d tree prunes nothing (kiddo's own docs: it
//! is meant for fewer than about ten), and the global search works on a few thousand samples
//! a side, so the search is brute force over the reference, in parallel over the scan and
//! exact. A correspondence is *mutual* when the scan sample is also the nearest to its
//! reference sample; the estimator draws from the mutual ones (the usual TEASER++ / FGR
//! filter) when there are enough of them, else from all.

use rayon::prelude::*;

use super::features::Descriptor;

/// A scan sample and the reference sample whose descriptor is nearest to its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub scan: usize,
    pub reference: usize,
    /// Squared descriptor distance.
    pub dist_sq: f64,
    pub mutual: bool,
}

fn dist_sq(a: &Descriptor, b: &Descriptor) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Index and squared distance of the nearest of `set` to `q` (the first of equals).
fn nearest(q: &Descriptor, set: &[Descriptor]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (i, d) in set.iter().enumerate() {
        let e = dist_sq(q, d);
        if best.is_none_or(|b| e < b.1) {
            best = Some((i, e));
        }
    }
    best
}

/// For every scan descriptor with a non-empty histogram, its nearest reference descriptor,
/// marked mutual or not. Deterministic (ties go to the lower index).
pub fn match_features(scan: &[Descriptor], reference: &[Descriptor]) -> Vec<Correspondence> {
    let empty = |d: &Descriptor| d.iter().all(|x| *x == 0.0);
    let forward: Vec<Option<(usize, f64)>> = scan
        .par_iter()
        .map(|d| {
            if empty(d) {
                None
            } else {
                nearest(d, reference)
            }
        })
        .collect();
    let backward: Vec<Option<(usize, f64)>> = reference
        .par_iter()
        .map(|d| if empty(d) { None } else { nearest(d, scan) })
        .collect();
    forward
        .iter()
        .enumerate()
        .filter_map(|(s, f)| {
            let (r, e) = (*f)?;
            Some(Correspondence {
                scan: s,
                reference: r,
                dist_sq: e,
                mutual: backward[r].is_some_and(|(b, _)| b == s),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::registration::features::DIM;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matching_finds_the_planted_permutation_and_marks_it_mutual() {
        const SEED: u64 = 21;
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let reference: Vec<Descriptor> = (0..300)
            .map(|_| std::array::from_fn(|_| rng.random::<f64>() * 10.0))
            .collect();
        // the scan: every third reference descriptor, slightly perturbed, in reverse order
        let picked: Vec<usize> = (0..300).step_by(3).rev().collect();
        let scan: Vec<Descriptor> = picked
            .iter()
            .map(|&i| {
                let mut d = reference[i];
                for v in d.iter_mut() {
                    *v += 0.01 * (rng.random::<f64>() - 0.5);
                }
                d
            })
            .collect();
        let m = match_features(&scan, &reference);
        assert_eq!(m.len(), scan.len());
        for c in &m {
            assert_eq!(c.reference, picked[c.scan], "seed {SEED}");
            assert!(c.mutual, "seed {SEED}");
            // the brute-force distance is the one reported
            let want: f64 = (0..DIM)
                .map(|k| (scan[c.scan][k] - reference[c.reference][k]).powi(2))
                .sum();
            assert_eq!(c.dist_sq, want);
        }
    }
}
