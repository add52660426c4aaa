//! Coarse registration and the choice among tied candidates (scan frame → CAD frame, mm).
//!
//! Every view without an initial pose is registered from any pose by
//! [`crate::fit::registration::coarse_register`], on the points the input conditioning kept (the
//! table and other objects already left out): a global search (FPFH-like features matched
//! and solved by RANSAC, principal-axis and extent alignments, the box's symmetries), each
//! hypothesis verified by the robust ICP over what the scan saw. Of its distinct candidates
//! those within 1.5× the best cost are kept (at most 4 a view). Candidates of the views that
//! tie (a symmetric box seen from one side) are told apart by a short joint fit of each
//! combination on a small subsample: by the cost, and where the cost cannot tell (curling
//! seen on one face looks the same upside down with the sign turned), by the physical sign
//! of the warpage ([`crate::model::effects::Effect::plausibility`]), then by the views lying as
//! printed (fewer views with the scanner's +Z on the CAD's −Z half, the earlier ones
//! upright), then by the poses turned least from the scanners' frames (so that which of a
//! symmetric part's poses is reported does not depend on the order the search found them
//! in).

use rayon::prelude::*;

use super::condition::ConditionedView;
use super::engine::Engine;
use super::observe::settle;
use super::start::variable_projection_starts;
use super::FitError;
use crate::fit::registration;
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::model::effects::EffectInstance;

/// A candidate pose of one view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub scan_to_cad: Isometry3,
    /// The view lies upside down (its scan frame's +Z points down in the CAD frame).
    pub upside_down: bool,
}

/// Combinations of candidates the fit compares, at most this many.
pub const MAX_COMBINATIONS: usize = 16;

/// The candidate poses of every view: the user's initial pose where given, else the tied
/// results of the coarse registration, best first.
pub(super) fn candidates(
    views: &[ConditionedView],
    target: &MeshDistance,
    bbox: &Cuboid,
) -> Result<Vec<Vec<Candidate>>, FitError> {
    let mut out = Vec::new();
    for v in views {
        if let Some(init) = v.initial {
            out.push(vec![Candidate {
                scan_to_cad: init,
                upside_down: (init.rotation * Vector3::z()).z < 0.0,
            }]);
            continue;
        }
        let _view = tracing::debug_span!("registration", view = %v.name).entered();
        let ranked = registration::coarse_register(&v.points, target, bbox).map_err(|source| {
            FitError::Registration {
                view: v.name.clone(),
                source,
            }
        })?;
        let best = ranked[0].icp.trimmed_cost;
        out.push(
            ranked
                .iter()
                .filter(|s| s.icp.trimmed_cost <= 1.5 * best + 1e-4)
                .take(4)
                .map(|s| Candidate {
                    scan_to_cad: s.icp.scan_to_cad,
                    upside_down: s.flipped,
                })
                .collect(),
        );
    }
    Ok(out)
}

/// Combinations of the views' candidates (an index per view), in lexicographic order, at
/// most [`MAX_COMBINATIONS`].
pub(super) fn combinations(candidates: &[Vec<Candidate>]) -> Vec<Vec<usize>> {
    let mut combos: Vec<Vec<usize>> = vec![vec![]];
    for c in candidates {
        let mut next = Vec::new();
        for combo in &combos {
            for i in 0..c.len() {
                let mut k = combo.clone();
                k.push(i);
                next.push(k);
            }
        }
        combos = next;
        combos.truncate(MAX_COMBINATIONS);
    }
    combos
}

/// The chosen combination: the poses after a rigid refinement (effects at zero), a plain
/// robust ICP.
#[derive(Clone, Debug)]
pub(super) struct Chosen {
    pub(super) rigid_poses: Vec<Isometry3>,
}

/// How one combination fared.
struct Trial {
    cost: f64,
    plausibility: f64,
    rigid_poses: Vec<Isometry3>,
}

/// A combination on the small subsample: rigid refinement, the best variable-projection
/// start, a short fit, and what the views cannot determine.
fn try_combination(
    start: &Engine,
    poses: Vec<Isometry3>,
    small_views: &[Vec<Point3>],
) -> Result<Trial, FitError> {
    let mut base = Engine {
        views: small_views.to_vec(),
        poses,
        ..start.clone()
    };
    // a rigid refinement first, with the effects frozen at zero
    base.free = base.all(false);
    base.run(4, 1e-3)?;
    base.free = base.all(true);
    let rigid_poses = base.poses.clone();
    let first = variable_projection_starts(&base, 1)?
        .into_iter()
        .next()
        .unwrap_or_else(|| base.effects.clone());
    base.effects = first;
    let sigma = base.run(8, 1e-4)?.3;
    settle(&mut base, 2, (6.0 * sigma).max(0.05), None)?;
    // freezing moves the part (a strain taken isotropic shifts it): converge again
    base.run(4, 1e-4)?;
    Ok(Trial {
        cost: base.cost(0.5),
        plausibility: plausibility(&base.effects, &base.free),
        rigid_poses,
    })
}

/// Refines every combination of the candidates (in parallel, compared in their order) and
/// chooses one.
pub(super) fn choose(
    start: &Engine,
    candidates: &[Vec<Candidate>],
    small_views: &[Vec<Point3>],
) -> Result<Chosen, FitError> {
    let combos = combinations(candidates);
    let trials: Vec<Trial> = combos
        .par_iter()
        .map(|combo| {
            let poses = combo
                .iter()
                .enumerate()
                .map(|(v, i)| candidates[v][*i].scan_to_cad)
                .collect();
            try_combination(start, poses, small_views)
        })
        .collect::<Result<_, _>>()?;
    // (upright score, turn) of the best so far, and its trial
    let mut best: Option<((f64, f64), Trial)> = None;
    for (combo, trial) in combos.iter().zip(trials) {
        tracing::debug!(
            ?combo,
            cost = trial.cost,
            plausibility = trial.plausibility,
            "candidate combination"
        );
        let upright = upright_score(combo, candidates);
        let turn = turn_angle(combo, candidates);
        // ties (a symmetric part) go to the physical sign of the warpage, then to the
        // views lying as printed, then to the poses turned least from the scanners' frames
        let better = match &best {
            None => true,
            Some(((bu, bt), b)) => {
                if (trial.cost - b.cost).abs() <= 0.003 * b.cost {
                    trial.plausibility > b.plausibility
                        || (trial.plausibility == b.plausibility
                            && (upright > *bu || (upright == *bu && turn < bt - TURN_TIE)))
                } else {
                    trial.cost < b.cost
                }
            }
        };
        if better {
            best = Some(((upright, turn), trial));
        }
    }
    let (_, trial) =
        best.ok_or_else(|| FitError::Solver("no candidate pose could be refined".into()))?;
    Ok(Chosen {
        rigid_poses: trial.rigid_poses,
    })
}

/// How far each view lies from as printed: 0 upright, 1 on a side, 2 upside down (by where
/// the scanner's +Z points in the CAD frame, [`registration::verify::lie`]), view v weighted
/// by 1 + 2^−(v+1), so that fewer and lesser turns rank first and, among as many, the earlier
/// views upright (the first `--scan` lies as printed, the usual order of a two-view scan).
/// Higher is better.
fn upright_score(combo: &[usize], candidates: &[Vec<Candidate>]) -> f64 {
    -combo
        .iter()
        .enumerate()
        .map(|(v, i)| {
            let away = match registration::verify::lie(&candidates[v][*i].scan_to_cad) {
                0 => 0.0,
                1 => 2.0,
                _ => 1.0,
            };
            away * (1.0 + 0.5f64.powi(v as i32 + 1))
        })
        .sum::<f64>()
}

/// Rotation angles (radians) that count as the same in the last tie-break: symmetric poses
/// differ by a quarter turn or more.
const TURN_TIE: f64 = 0.1;

/// The views' rotation angles summed (radians): how far the combination turns the scanners'
/// frames. The last tie-break, so that which of a symmetric part's poses is reported does
/// not depend on the order the search found them in.
fn turn_angle(combo: &[usize], candidates: &[Vec<Candidate>]) -> f64 {
    combo
        .iter()
        .enumerate()
        .map(|(v, i)| candidates[v][*i].scan_to_cad.rotation.angle())
        .sum()
}

/// Physical sign of the warpage summed over the effects, from their free parameters (see
/// [`crate::model::effects::Effect::plausibility`]).
pub(super) fn plausibility(effects: &[EffectInstance], free: &[Vec<bool>]) -> f64 {
    effects
        .iter()
        .zip(free)
        .map(|(e, f)| {
            let p: Vec<f64> = e
                .params()
                .iter()
                .zip(f)
                .map(|(v, free)| if *free { *v } else { 0.0 })
                .collect();
            e.effect().plausibility(&p).signum()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, instance, nominal};
    use super::*;

    fn cand(upside_down: bool) -> Candidate {
        let half = if upside_down {
            std::f64::consts::PI
        } else {
            0.0
        };
        Candidate {
            scan_to_cad: Isometry3::new(Vector3::zeros(), Vector3::new(half, 0.0, 0.0)),
            upside_down,
        }
    }

    /// A view on its side (turned 90° about X).
    fn on_side() -> Candidate {
        Candidate {
            scan_to_cad: Isometry3::new(
                Vector3::zeros(),
                Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
            ),
            upside_down: false,
        }
    }

    /// Combinations in lexicographic order, capped at 16 (2 × 3 × 4 = 24 possible).
    #[test]
    fn combinations_are_lexicographic_and_capped() {
        let c = vec![
            vec![cand(false); 2],
            vec![cand(false); 3],
            vec![cand(false); 4],
        ];
        let k = combinations(&c);
        assert_eq!(k.len(), MAX_COMBINATIONS);
        assert_eq!(k[0], vec![0, 0, 0]);
        assert_eq!(k[1], vec![0, 0, 1]);
        assert_eq!(k[4], vec![0, 1, 0]);
        assert_eq!(k[15], vec![1, 0, 3]);
        assert_eq!(combinations(&[vec![cand(false)]]), vec![vec![0]]);
    }

    /// Fewer views upside down rank higher; among as many, the earlier views upright; a view
    /// on its side ranks between upright and upside down.
    #[test]
    fn upright_views_rank_first() {
        let c = vec![vec![cand(false), cand(true)], vec![cand(false), cand(true)]];
        let s = |k: &[usize]| upright_score(k, &c);
        assert!(s(&[0, 0]) > s(&[0, 1]));
        assert!(s(&[0, 1]) > s(&[1, 0]));
        assert!(s(&[1, 0]) > s(&[1, 1]));
        // on a side is between: upright and upside down beat both on their sides, and the
        // truth of a two-view scan (the first upright) beats the first on its side
        let c = vec![
            vec![cand(false), on_side(), cand(true)],
            vec![cand(true), on_side(), cand(false)],
        ];
        let s = |k: &[usize]| upright_score(k, &c);
        assert!(s(&[0, 0]) > s(&[1, 1]));
        assert!(s(&[1, 1]) > s(&[2, 2]));
        assert!(s(&[0, 1]) > s(&[1, 0]));
        assert!(s(&[1, 2]) > s(&[2, 2]));
    }

    /// The turn of a combination is the sum of its views' rotation angles.
    #[test]
    fn the_turn_sums_the_views_rotation_angles() {
        let turned = |deg: f64| Candidate {
            scan_to_cad: Isometry3::new(
                Vector3::new(5.0, -3.0, 1.0),
                Vector3::new(0.0, 0.0, deg.to_radians()),
            ),
            upside_down: false,
        };
        let c = vec![
            vec![turned(170.0), turned(-10.0)],
            vec![turned(90.0), turned(0.0)],
        ];
        let deg = |k: &[usize]| turn_angle(k, &c).to_degrees();
        assert!((deg(&[0, 0]) - 260.0).abs() < 1e-9);
        assert!((deg(&[1, 1]) - 10.0).abs() < 1e-9);
        assert!((deg(&[1, 0]) - 100.0).abs() < 1e-9);
    }

    /// The physical sign per effect, from the free parameters only: a curl that lifts the
    /// ends counts +1, one that sinks them −1, and a frozen height does not count.
    #[test]
    fn plausibility_counts_the_sign_of_each_effect() {
        let c = bar();
        let up = instance("curling", &c, &[25.0, 0.4, 0.2]);
        let down = instance("curling", &c, &[25.0, -0.4, -0.2]);
        let shrink = instance("shrinkage", &c, &[0.004, 0.004, 0.006]);
        let all = |e: &EffectInstance| vec![true; e.params().len()];
        let f = vec![all(&up), all(&shrink)];
        assert_eq!(plausibility(&[up.clone(), shrink.clone()], &f), 2.0);
        assert_eq!(plausibility(&[down.clone(), shrink], &f), 0.0);
        // only h1 free, and it is positive: +1 although h1 + h2 of all would be negative
        let mixed = instance("curling", &c, &[25.0, 0.1, -0.4]);
        assert_eq!(plausibility(&[mixed], &[vec![true, true, false]]), 1.0);
    }

    /// A view with an initial pose is not searched: its one candidate is that pose.
    #[test]
    fn an_initial_pose_is_the_only_candidate() {
        let c = bar();
        let (target, _) = nominal(&c);
        let turned = Isometry3::new(
            crate::geometry::Vector3::new(1.0, 2.0, 3.0),
            crate::geometry::Vector3::new(std::f64::consts::PI, 0.0, 0.0),
        );
        let v = ConditionedView {
            name: "v".into(),
            points: vec![],
            initial: Some(turned),
            left_out: vec![],
        };
        let k = candidates(&[v], target, &c).unwrap();
        assert_eq!(
            k,
            vec![vec![Candidate {
                scan_to_cad: turned,
                upside_down: true,
            }]]
        );
    }
}
