//! Observability before the solve (CAD frame, mm): which effect parameters the points seen
//! cannot tell from the pose of a view. Over a band of a tall part the shrinkage along its
//! height moves the band's upward faces like a shift along the height; a solve that holds
//! such a parameter free drifts along the direction the pair leaves flat, and a freeze after
//! it moves the part by the drift (issue 21: `sz` at 0.35, no point on the part). So before
//! the start values and the solve, at the coarse poses, each height, depth and strain whose
//! effect on the residual the views' rigid motions mimic over the points seen — all but
//! [`POSE_MIMIC_SHARE`] of it, in the least-squares sense — is frozen and reported `null`
//! with that reason ([`super::observe`] judges the rest after the solve, as before).
//!
//! A strain frozen here is taken, once the subsample is solved, equal to the mean of its
//! effect's determined strains, as [`super::observe`] does after the solve ([`retie`]): the
//! part is taken to shrink isotropically where the scan cannot tell, and the poses follow.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::engine::Engine;
use super::model::{self, apply, Corr, JointModel, Layout, Slot};
use super::observe::{freeze, seen_faces_clause};
use super::solver::LeastSquaresModel;
use super::FitError;
use crate::model::effects::ParamKind;

/// The share (RMS, of a parameter's effect over the points seen) that the views' rigid
/// motions must leave unexplained for the parameter to be fitted: below it the parameter is
/// frozen before the solve. The band of the issue leaves 0.1 %; the parameters of the sample
/// scans and the simulated fits at least 10 % (`RUST_LOG=warpfit::fit=debug` prints each).
pub(super) const POSE_MIMIC_SHARE: f64 = 0.02;

/// Per effect parameter: the share of its effect that the poses cannot mimic (None: not a
/// height, depth or strain, frozen, or seen by no more than a handful of points), and the
/// pose slot that mimics most of it.
///
/// The share is `‖j − P j‖ / ‖j‖` over the points (each with its weight), `j` the parameter's column of the
/// Jacobian and `P j` its least-squares fit by the poses' columns (plain least squares at
/// the present state), without the [`min_support`] points where `j − P j` is largest: a few
/// outliers near a face the scanner never saw must not make a parameter look determined.
fn unexplained_shares(eng: &Engine, gate: f64) -> Vec<Vec<Option<(f64, usize)>>> {
    let mut out: Vec<Vec<Option<(f64, usize)>>> = eng
        .effects
        .iter()
        .map(|e| vec![None; e.params().len()])
        .collect();
    let cs = eng.correspondences(gate);
    let layout = eng.layout();
    let m = JointModel {
        corr: &cs.corr,
        layout: &layout,
        effects: &eng.effects,
        pivot: eng.pivot,
        huber: f64::INFINITY,
    };
    let Some(ev) = m.evaluate(&DVector::zeros(layout.len())) else {
        return out;
    };
    let h = ev.hessian;
    let poses: Vec<usize> = (0..layout.len())
        .filter(|i| matches!(layout.slots[*i], Slot::Pose { .. }))
        .collect();
    let k = poses.len();
    let mut a = DMatrix::from_fn(k, k, |r, c| h[(poses[r], poses[c])]);
    // a whisper of ridge: a symmetric part leaves a pose direction without effect (a
    // cylinder's turn about its axis), which mimics nothing
    for d in 0..k {
        a[(d, d)] += 1e-12 * (1.0 + a[(d, d)]);
    }
    let Some(ch) = a.cholesky() else {
        return out;
    };
    let largest = h.diagonal().max();
    // the candidates: (slot, β over the pose slots, the pose slot that mimics most)
    let candidates: Vec<(usize, DVector<f64>, usize)> = layout
        .slots
        .iter()
        .enumerate()
        .filter_map(|(i, slot)| {
            let Slot::Effect { effect, param } = *slot else {
                return None;
            };
            let kind = eng.effects[effect].effect().params()[param].kind;
            let hii = h[(i, i)];
            let linear = matches!(kind, ParamKind::Amplitude | ParamKind::Strain);
            if !linear || !hii.is_finite() || hii <= 1e-14 * largest {
                return None;
            }
            let beta = ch.solve(&DVector::from_fn(k, |r, _| h[(poses[r], i)]));
            // the pose slot whose part of the mimicking motion is largest (RMS)
            let size = |j: usize| beta[j].abs() * h[(poses[j], poses[j])].sqrt();
            let main = (0..k).max_by(|x, y| size(*x).total_cmp(&size(*y)));
            Some((i, beta, main.map_or(0, |j| poses[j])))
        })
        .collect();
    let trim = min_support(cs.corr.len());
    for (c, (i, _, main)) in candidates.iter().enumerate() {
        let mut rows = projected_rows(eng, &cs.corr, &layout, &candidates, &poses, c);
        rows.sort_by(|x, y| y.0.total_cmp(&x.0));
        let (num, den) = rows
            .iter()
            .skip(trim)
            .fold((0.0, 0.0), |s, r| (s.0 + r.0, s.1 + r.1));
        if den > 0.0 && den.is_finite() {
            if let Slot::Effect { effect, param } = layout.slots[*i] {
                out[effect][param] = Some(((num / den).sqrt(), *main));
            }
        }
    }
    out
}

/// The points that must see a parameter for it to count as seen: 0.1 % of them, at least 30
/// (as [`super::observe`] counts them).
fn min_support(n: usize) -> usize {
    (0.001 * n as f64).max(30.0) as usize
}

/// Per point, for candidate `c` of [`unexplained_shares`]: the square of its column less
/// the poses' fit of it, and the square of its column (in the points' order).
fn projected_rows(
    eng: &Engine,
    corr: &[Corr],
    layout: &Layout,
    candidates: &[(usize, DVector<f64>, usize)],
    poses: &[usize],
    c: usize,
) -> Vec<(f64, f64)> {
    let (i, beta, _) = &candidates[c];
    let applied =
        apply(layout, &eng.effects, &DVector::zeros(layout.len())).expect("zero step is feasible");
    let chunks: Vec<Vec<(f64, f64)>> = corr
        .par_chunks(model::CHUNK)
        .map(|chunk| {
            let (mut rates, mut row) = (Vec::new(), Vec::new());
            let mut dense = vec![0.0; layout.len()];
            chunk
                .iter()
                .map(|p| {
                    model::residual_row(p, &applied, layout, &eng.pivot, &mut rates, &mut row);
                    dense.iter_mut().for_each(|d| *d = 0.0);
                    for &(s, j) in &row {
                        dense[s] += j;
                    }
                    let fit: f64 = poses
                        .iter()
                        .zip(beta.iter())
                        .map(|(s, b)| b * dense[*s])
                        .sum();
                    let w = p.weight;
                    (w * (dense[*i] - fit).powi(2), w * dense[*i].powi(2))
                })
                .collect()
        })
        .collect();
    chunks.concat()
}

/// Freezes, before the solve, the heights, depths and strains whose effect the poses mimic
/// over the points within `gate` mm (see the module doc); their reasons, per effect and
/// parameter.
pub(super) fn freeze_pose_mimics(
    eng: &mut Engine,
    gate: f64,
) -> Result<Vec<Vec<Option<String>>>, FitError> {
    let shares = unexplained_shares(eng, gate);
    let mut reasons: Vec<Vec<Option<String>>> =
        shares.iter().map(|s| vec![None; s.len()]).collect();
    let cs = eng.correspondences(gate);
    let layout = eng.layout();
    for (e, params) in shares.iter().enumerate() {
        for (m, share) in params.iter().enumerate() {
            let Some((share, slot)) = *share else {
                continue;
            };
            let inst = &eng.effects[e];
            let spec = inst.effect().params()[m];
            tracing::debug!(
                param = %format!("{}.{}", inst.effect().name(), spec.name),
                unexplained_by_the_poses = share,
                "observability before the solve"
            );
            if share >= POSE_MIMIC_SHARE {
                continue;
            }
            let dof = match layout.slots[slot] {
                Slot::Pose { view, k } => {
                    let axis = ["X", "Y", "Z"][k % 3];
                    let what = if k < 3 { "turn about" } else { "shift along" };
                    if eng.views.len() > 1 {
                        format!("a {what} {axis} of view {}", view + 1)
                    } else {
                        format!("a {what} {axis} of the part")
                    }
                }
                Slot::Effect { .. } => "the pose".to_string(),
            };
            let (extent, narrow) = seen_extent(&cs.corr, inst.region());
            let faces = seen_faces_clause(eng, &cs, e);
            let advice = if !narrow.is_empty() {
                format!(
                    "; scan more of the part along {} in one view",
                    narrow.join(" and ")
                )
            } else if !faces.is_empty() {
                "; one view that sees those faces too would show it (a second --scan has a pose of its own, which mimics it as well)".to_string()
            } else {
                String::new()
            };
            let extra = if spec.kind == ParamKind::Strain {
                " (it was taken equal to the mean of the determined shrinkages for the registration)"
            } else {
                ""
            };
            reasons[e][m] = Some(format!(
                "{}.{} is not determined by the scan: over the points seen, {dof} mimics its effect to within {:.2} % (RMS){extent}{faces}{advice}{extra}",
                inst.effect().name(),
                spec.name,
                100.0 * share,
            ));
        }
    }
    for (e, params) in reasons.iter().enumerate() {
        for (m, r) in params.iter().enumerate() {
            if r.is_some() {
                freeze(eng, e, m)?;
            }
        }
    }
    Ok(reasons)
}

/// " (the scan sees only z 145.0…152.0 mm of the region's 0.0…152.0 mm)" for the axes along
/// which the feet of the correspondences (their 0.5 % and 99.5 % quantiles) span less than a
/// quarter of the effect's region, and those axes; empty when none.
fn seen_extent(corr: &[Corr], region: &crate::geometry::Cuboid) -> (String, Vec<&'static str>) {
    if corr.is_empty() {
        return (String::new(), vec![]);
    }
    let mut axes = Vec::new();
    let mut parts = Vec::new();
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        let mut v: Vec<f64> = corr.iter().map(|c| c.foot[a]).collect();
        v.sort_by(f64::total_cmp);
        let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        let (lo, hi) = (q(0.005), q(0.995));
        let (rlo, rhi) = (region.min[a], region.max[a]);
        if hi - lo < 0.25 * (rhi - rlo) {
            axes.push(*name);
            parts.push(format!(
                "{name} {lo:.1}…{hi:.1} mm of the region's {rlo:.1}…{rhi:.1} mm"
            ));
        }
    }
    if parts.is_empty() {
        (String::new(), axes)
    } else {
        (format!(" (the scan sees only {})", parts.join(", ")), axes)
    }
}

/// Strains frozen before the solve (`reasons`) taken equal to the mean of their effect's
/// determined strains, and the rest refitted from the wide gates of a fresh start when that
/// moved them (the poses follow: along a band of a tall part, a change of the height's
/// shrinkage is a shift). `gate`: the correspondence gate of the refit (mm).
pub(super) fn retie(
    eng: &mut Engine,
    reasons: &[Vec<Option<String>>],
    gate: f64,
) -> Result<(), FitError> {
    let mut moved = false;
    for (e, params) in reasons.iter().enumerate() {
        let inst = &eng.effects[e];
        let specs = inst.effect().params();
        let mut p = inst.params().to_vec();
        let free: Vec<f64> = (0..p.len())
            .filter(|i| eng.free[e][*i] && specs[*i].kind == ParamKind::Strain)
            .map(|i| p[i])
            .collect();
        if free.is_empty() {
            continue;
        }
        let mean = free.iter().sum::<f64>() / free.len() as f64;
        for (m, r) in params.iter().enumerate() {
            if r.is_some() && specs[m].kind == ParamKind::Strain && p[m] != mean {
                p[m] = mean;
                moved = true;
            }
        }
        eng.effects[e] = inst.with_params(p)?;
    }
    if !moved {
        return Ok(());
    }
    let mut reuse = None;
    for g in [2.0, 0.5, gate, gate] {
        if g >= gate {
            reuse = Some(eng.outer(g, 6, reuse.take())?.into_reuse());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::{Isometry3, Point3, Vector3};

    /// The bar's top face and a 1 mm band of its sides below it (z 7…8 mm of 0…8), shrunk by
    /// `s`, with σ 0.01 mm; and `outliers` points 0.3 mm under the down skin.
    fn top_band(s: [f64; 3], outliers: usize) -> Vec<Point3> {
        let c = bar();
        let mut pts: Vec<Point3> = face_points(
            &c,
            &[0, 1, 2, 3, 5],
            0.25,
            &[instance("shrinkage", &c, &s)],
            0.01,
            21,
        )
        .into_iter()
        .filter(|p| p.z >= 7.0)
        .collect();
        for k in 0..outliers {
            let t = (k as f64 + 0.5) / outliers as f64;
            pts.push(Point3::new(5.0 + 85.0 * t, 3.0 + 14.0 * t, -0.3));
        }
        pts
    }

    /// The share by brute force: the columns of `sz` and of the pose in closed form at the
    /// correspondences (`n_z (z − c_z)`; `n` and `(q − c) × n`), `sz`'s fitted by the pose's
    /// by an SVD least-squares solve, and the points where the fit leaves most dropped (`trim` of them).
    fn share_by_svd(eng: &Engine, gate: f64, trim: usize) -> f64 {
        let cs = eng.correspondences(gate);
        let c = eng.pivot;
        let n = cs.corr.len();
        let pose = DMatrix::from_fn(n, 6, |i, k| {
            let p = &cs.corr[i];
            if k < 3 {
                (p.q - c).cross(&p.normal)[k]
            } else {
                p.normal[k - 3]
            }
        });
        let col = DVector::from_fn(n, |i, _| {
            let p = &cs.corr[i];
            p.normal.z * (p.foot.z - c.z)
        });
        let beta = pose.clone().svd(true, true).solve(&col, 1e-12).unwrap();
        let left = &col - &pose * beta;
        let mut rows: Vec<(f64, f64)> = (0..n)
            .map(|i| (left[i] * left[i], col[i] * col[i]))
            .collect();
        rows.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (num, den) = rows
            .iter()
            .skip(trim)
            .fold((0.0, 0.0), |s, r| (s.0 + r.0, s.1 + r.1));
        (num / den).sqrt()
    }

    /// Over the bar's top band, a shift along Z mimics `sz` (the top face is all it moves):
    /// its share agrees with the brute force and is below the threshold, while `sx` and `sy`
    /// (the end and side faces, pulled apart) are far above it; `sz` is frozen before the
    /// solve with the reason, the others stay free.
    #[test]
    fn a_shift_mimics_sz_over_a_band_and_it_is_frozen() {
        let c = bar();
        let start = instance("shrinkage", &c, &[0.0; 3]);
        let mut eng = engine(
            &c,
            vec![start],
            top_band([0.003, 0.004, 0.005], 0),
            Isometry3::identity(),
        );
        let shares = unexplained_shares(&eng, 0.5);
        let n = eng.correspondences(0.5).corr.len();
        let (sz, slot) = shares[0][2].unwrap();
        let brute = share_by_svd(&eng, 0.5, min_support(n));
        assert!((sz - brute).abs() < 1e-6, "{sz} vs {brute}");
        assert!(sz < POSE_MIMIC_SHARE, "{sz}");
        assert_eq!(eng.layout().slots[slot], Slot::Pose { view: 0, k: 5 });
        for m in [0, 1] {
            assert!(shares[0][m].unwrap().0 > 0.5, "{:?}", shares[0][m]);
        }
        let reasons = freeze_pose_mimics(&mut eng, 0.5).unwrap();
        assert_eq!(eng.free, vec![vec![true, true, false]]);
        let why = reasons[0][2].as_deref().unwrap();
        for part in [
            "shrinkage.sz is not determined",
            "a shift along Z of the part",
            "(the scan sees only z 7.",
            "of the region's 0.0…8.0 mm)",
            "scan more of the part along z in one view",
        ] {
            assert!(why.contains(part), "{why}");
        }
        assert!(reasons[0][0].is_none() && reasons[0][1].is_none());
    }

    /// A few outliers near the down skin, which the scanner never saw, make `sz` look
    /// determined to plain least squares; leaving out the points that carry most of the
    /// unmimicked effect (0.1 %, at least 30) keeps it mimicked. Both figures by brute force.
    #[test]
    fn a_few_outliers_do_not_make_sz_determined() {
        let c = bar();
        let start = instance("shrinkage", &c, &[0.0; 3]);
        let eng = engine(
            &c,
            vec![start],
            top_band([0.0; 3], 25),
            Isometry3::identity(),
        );
        let n = eng.correspondences(0.5).corr.len();
        assert!(share_by_svd(&eng, 0.5, 0) > POSE_MIMIC_SHARE);
        let (sz, _) = unexplained_shares(&eng, 0.5)[0][2].unwrap();
        assert!((sz - share_by_svd(&eng, 0.5, min_support(n))).abs() < 1e-6);
        assert!(sz < POSE_MIMIC_SHARE, "{sz}");
    }

    /// A strain frozen before the solve is taken equal to the mean of the determined ones,
    /// and the pose follows: the planted shrinkage (0.003, 0.004, 0.005) with the true pose
    /// shifted 0.2 mm along Z; after the solve of sx and sy and the retie, sz is 0.0035 and
    /// the top face lies on the warped surface again (the shift along Z that sz − 0.0035
    /// mimics, 4 mm × 0.0015, taken up by the pose).
    #[test]
    fn a_frozen_strain_is_retied_to_the_mean_and_the_pose_follows() {
        let c = bar();
        let pts: Vec<Point3> = top_band([0.003, 0.004, 0.005], 0)
            .into_iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 0.2))
            .collect();
        let start = instance("shrinkage", &c, &[0.0; 3]);
        let mut eng = engine(&c, vec![start], pts, Isometry3::identity());
        let reasons = freeze_pose_mimics(&mut eng, 2.0).unwrap();
        assert!(reasons[0][2].is_some());
        eng.run(15, 1e-6).unwrap();
        let p = eng.effects[0].params().to_vec();
        assert!(
            (p[0] - 0.003).abs() < 5e-5 && (p[1] - 0.004).abs() < 5e-5,
            "{p:?}"
        );
        assert_eq!(p[2], 0.0);
        retie(&mut eng, &reasons, 0.06).unwrap();
        // the mean at the retie (the refit moves sx and sy by the noise's share only)
        let q = eng.effects[0].params();
        assert!(
            (q[2] - 0.5 * (p[0] + p[1])).abs() < 1e-12,
            "{q:?} after {p:?}"
        );
        // the top face: the fitted model puts it on the scan within the noise
        let cs = eng.correspondences(0.06);
        let top: Vec<f64> = cs
            .corr
            .iter()
            .zip(&cs.abs_r)
            .filter(|(k, _)| k.face_normal.z > 0.5)
            .map(|(_, r)| *r)
            .collect();
        let rms = (top.iter().map(|r| r * r).sum::<f64>() / top.len() as f64).sqrt();
        assert!(
            top.len() > 1000 && rms < 0.015,
            "{} points, rms {rms}",
            top.len()
        );
        // the pose took up the shift: 0.2 mm, less what sz = 0.0035 instead of 0.005 moves
        let dz = (eng.poses[0] * Point3::new(47.5, 10.0, 8.0)).z - 8.0;
        assert!((dz + 0.2 - 4.0 * 0.0015).abs() < 2e-3, "{dz}");
    }
}
