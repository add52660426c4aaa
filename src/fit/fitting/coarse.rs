//! Coarse registration and the choice among tied candidates (scan frame → CAD frame, mm).
//!
//! Every view without an initial pose is registered from any pose by
//! [`crate::fit::registration::coarse_register`], on the points the input conditioning kept (the
//! table and other objects already left out): a global search (FPFH-like features matched
//! and solved by RANSAC, principal-axis and extent alignments, the box's symmetries), each
//! hypothesis verified by the robust ICP over what the scan saw. Of its distinct candidates
//! those within 1.5× the best cost are kept (at most 4 a view); with `--rest FACE`, those and
//! their box symmetries that put that face of the CAD on the table instead. Every
//! combination of the views' candidates gets a short joint fit on a small subsample; those
//! that tie in cost (a symmetric part) go to [`super::tie::resolve`], which looks at what the
//! tie changes: harmless ties go to the views lying as printed, then to the poses turned
//! least from the scanners' frames (so that which of a symmetric part's poses is reported
//! does not depend on the order the search found them in); ties the sign conventions of
//! EFFECTS.md break go to the defined sign; ties that change parameters stop the fit unless
//! a hint was given.

use rayon::prelude::*;

use super::condition::{ConditionedView, Points};
use super::engine::Engine;
use super::observe::settle;
use super::start::variable_projection_starts;
use super::tie::{self, Face, Param, PoseTie, TrialOutcome};
use super::uncertainty::uncertainty;
use super::FitError;
use crate::fit::registration;
use crate::fit::registration::candidates::box_symmetries;
use crate::fit::registration::verify::{pose_distance, upside_down};
use crate::geometry::distance::MeshDistance;
use crate::geometry::{Cuboid, Isometry3, Vector3};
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
/// results of the coarse registration, best first; with a `rest` face for the view, those
/// and their box symmetries that put that face down (see [`on_face`]).
pub(super) fn candidates(
    views: &[ConditionedView],
    target: &MeshDistance,
    bbox: &Cuboid,
    rest: &[Option<Face>],
) -> Result<Vec<Vec<Candidate>>, FitError> {
    let mut out = Vec::new();
    for (k, v) in views.iter().enumerate() {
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
        let window: Vec<Candidate> = ranked
            .iter()
            .filter(|s| s.icp.trimmed_cost <= 1.5 * best + 1e-4)
            .map(|s| Candidate {
                scan_to_cad: s.icp.scan_to_cad,
                upside_down: s.flipped,
            })
            .collect();
        match rest.get(k).copied().flatten() {
            None => out.push(window.into_iter().take(4).collect()),
            Some(face) => out.push(on_face(&window, face, &v.up(), bbox).map_err(|found| {
                FitError::RestNotFound {
                    view: v.name.clone(),
                    face: face.name().to_string(),
                    found,
                }
            })?),
        }
    }
    Ok(out)
}

/// The poses among `window` and their box symmetries that put `face` of the CAD down (by the
/// scan's `up`), distinct, at most 4, in the order of `window` (each one's symmetries in the
/// order of [`box_symmetries`], the identity first); else the faces they put down.
fn on_face(
    window: &[Candidate],
    face: Face,
    up: &Vector3,
    bbox: &Cuboid,
) -> Result<Vec<Candidate>, String> {
    let tol = (0.01 * bbox.diagonal()).max(0.5);
    let symmetries = box_symmetries(bbox, 0.02);
    let mut kept: Vec<Candidate> = Vec::new();
    let mut faces: Vec<&str> = Vec::new();
    for c in window {
        for s in &symmetries {
            let pose = s * c.scan_to_cad;
            let down = tie::down_face(&pose, up);
            if let Some(f) = down {
                if !faces.contains(&f.name()) {
                    faces.push(f.name());
                }
            }
            if down == Some(face)
                && kept.len() < 4
                && kept
                    .iter()
                    .all(|k| pose_distance(&k.scan_to_cad, &pose, bbox) > tol)
            {
                kept.push(Candidate {
                    scan_to_cad: pose,
                    upside_down: upside_down(&pose),
                });
            }
        }
    }
    if kept.is_empty() {
        let found = if faces.is_empty() {
            "none of its faces".to_string()
        } else {
            faces.join(" or ")
        };
        return Err(found);
    }
    Ok(kept)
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
/// robust ICP; and the tie it was chosen from, if any.
#[derive(Clone, Debug)]
pub(super) struct Chosen {
    pub(super) rigid_poses: Vec<Isometry3>,
    pub(super) tie: Option<PoseTie>,
}

/// How one combination fared.
struct Trial {
    outcome: TrialOutcome,
    rigid_poses: Vec<Isometry3>,
}

/// A combination on the small subsample: rigid refinement, the best variable-projection
/// start, a short fit, and what the views cannot determine.
fn try_combination(
    start: &Engine,
    poses: Vec<Isometry3>,
    small: &Points,
) -> Result<Trial, FitError> {
    let mut base = Engine {
        views: small.0.clone(),
        weights: small.1.clone(),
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
    let settled = settle(&mut base, 2, (6.0 * sigma).max(0.05), None)?;
    let se = uncertainty(&base.effects, &settled.layout, &settled.cov).std_errors;
    // freezing moves the part (a strain taken isotropic shifts it): converge again
    base.run(4, 1e-4)?;
    let params = base
        .effects
        .iter()
        .enumerate()
        .map(|(e, inst)| {
            inst.params()
                .iter()
                .enumerate()
                .map(|(m, v)| match settled.reasons[e][m] {
                    Some(_) => Param::Unseen,
                    None => Param::Fitted(*v, se[e][m]),
                })
                .collect()
        })
        .collect();
    Ok(Trial {
        outcome: TrialOutcome {
            cost: base.cost(0.5),
            signs: signs(&base.effects, &base.free, &se),
            params,
        },
        rigid_poses,
    })
}

/// Refines every combination of the candidates (in parallel, compared in their order) and
/// chooses one ([`tie::resolve`]); `views` name them and give their up direction, `bbox` is
/// the CAD's box.
pub(super) fn choose(
    start: &Engine,
    candidates: &[Vec<Candidate>],
    small: &Points,
    views: &[ConditionedView],
    rest: &[Option<Face>],
    bbox: &Cuboid,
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
            try_combination(start, poses, small)
        })
        .collect::<Result<_, _>>()?;
    for (combo, trial) in combos.iter().zip(&trials) {
        tracing::debug!(
            ?combo,
            cost = trial.outcome.cost,
            signs = ?trial.outcome.signs,
            "candidate combination"
        );
    }
    let order: Vec<(f64, f64)> = combos
        .iter()
        .map(|c| (upright_score(c, candidates), turn_angle(c, candidates)))
        .collect();
    let ups: Vec<Vector3> = views.iter().map(ConditionedView::up).collect();
    let outcomes: Vec<TrialOutcome> = trials.iter().map(|t| t.outcome.clone()).collect();
    let names: Vec<String> = views.iter().map(|v| v.name.clone()).collect();
    let poses: Vec<Vec<Isometry3>> = combos
        .iter()
        .map(|c| {
            c.iter()
                .enumerate()
                .map(|(v, i)| candidates[v][*i].scan_to_cad)
                .collect()
        })
        .collect();
    let input = tie::TieInput {
        poses: &poses,
        ups: &ups,
        rest,
        effects: &start.effects,
        bbox,
        order: &order,
    };
    let (k, tie) = tie::resolve(&outcomes, &input, &names)?;
    Ok(Chosen {
        rigid_poses: trials[k].rigid_poses.clone(),
        tie,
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

/// The defined sign of each effect ([`crate::model::effects::Effect::plausibility`] of its
/// free parameters, the frozen ones zero): ±1 where it lies beyond [`tie::SIGN_K`] of its
/// standard error (from the parameters' standard errors `se`, correlations left aside),
/// 0 where it does not (a shrinkage near zero has no sign to speak of).
pub(super) fn signs(
    effects: &[EffectInstance],
    free: &[Vec<bool>],
    se: &[Vec<Option<f64>>],
) -> Vec<f64> {
    effects
        .iter()
        .zip(free)
        .zip(se)
        .map(|((e, f), se)| {
            let p: Vec<f64> = e
                .params()
                .iter()
                .zip(f)
                .map(|(v, free)| if *free { *v } else { 0.0 })
                .collect();
            let value = e.effect().plausibility(&p);
            let var: f64 = (0..p.len())
                .filter(|&m| f[m])
                .filter_map(|m| {
                    let s = se.get(m).copied().flatten()?;
                    let mut q = p.clone();
                    q[m] += s;
                    Some((e.effect().plausibility(&q) - value).powi(2))
                })
                .sum();
            if value.abs() > tie::SIGN_K * var.sqrt() {
                value.signum()
            } else {
                0.0
            }
        })
        .collect()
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

    /// The defined sign per effect, from the free parameters only: a curl that lifts the
    /// ends counts +1, one that sinks them −1, a frozen height does not count, and neither
    /// does a sign within twice its standard error.
    #[test]
    fn signs_count_the_defined_sign_of_each_effect_beyond_its_error() {
        let c = bar();
        let up = instance("curling", &c, &[25.0, 0.4, 0.2]);
        let down = instance("curling", &c, &[25.0, -0.4, -0.2]);
        let shrink = instance("shrinkage", &c, &[0.004, 0.004, 0.006]);
        let all = |e: &EffectInstance| vec![true; e.params().len()];
        let f = vec![all(&up), all(&shrink)];
        let se = |n: usize, s: f64| vec![Some(s); n];
        let small = vec![se(3, 0.01), se(3, 1e-4)];
        assert_eq!(
            signs(&[up.clone(), shrink.clone()], &f, &small),
            vec![1.0, 1.0]
        );
        assert_eq!(
            signs(&[down.clone(), shrink.clone()], &f, &small),
            vec![-1.0, 1.0]
        );
        // h1 + h2 = 0.6 against √2 · 0.25: within 2 standard errors, no sign
        let large = vec![se(3, 0.25), se(3, 0.005)];
        assert_eq!(signs(&[down, shrink], &f, &large), vec![0.0, 0.0]);
        // only h1 free, and it is positive: +1 although h1 + h2 of all would be negative
        let mixed = instance("curling", &c, &[25.0, 0.1, -0.4]);
        let one = vec![vec![Some(0.01), Some(0.01), None]];
        assert_eq!(signs(&[mixed], &[vec![true, true, false]], &one), vec![1.0]);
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
            weights: None,
            initial: Some(turned),
            left_out: vec![],
            table_normal: None,
            touching: None,
        };
        let k = candidates(&[v], target, &c, &[Some(Face::XPos)]).unwrap();
        assert_eq!(
            k,
            vec![vec![Candidate {
                scan_to_cad: turned,
                upside_down: true,
            }]]
        );
    }

    /// `--rest`: of a pose and its box symmetries, the distinct ones that put the face down,
    /// brute-forced against every face: four for a cube (the turns about the table's normal),
    /// each with that face down and the others not; a flat bar cannot lie on its end, and the
    /// error names the faces it can lie on.
    #[test]
    fn rest_keeps_the_symmetric_poses_that_put_the_face_down() {
        let pose = Isometry3::new(
            Vector3::new(-80.0, 20.0, 3.0),
            Vector3::new(0.02, -0.01, 0.7),
        );
        let window = [Candidate {
            scan_to_cad: pose,
            upside_down: false,
        }];
        let up = Vector3::z();
        let cube = Cuboid::new([0.0; 3], [50.0; 3]).unwrap();
        for face in Face::ALL {
            let kept = on_face(&window, face, &up, &cube).unwrap();
            assert_eq!(kept.len(), 4, "{face}");
            for (i, k) in kept.iter().enumerate() {
                assert_eq!(tie::down_face(&k.scan_to_cad, &up), Some(face));
                for other in &kept[i + 1..] {
                    assert!(pose_distance(&k.scan_to_cad, &other.scan_to_cad, &cube) > 1.0);
                }
            }
        }
        let bar = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
        assert_eq!(on_face(&window, Face::ZPos, &up, &bar).unwrap().len(), 2);
        assert_eq!(
            on_face(&window, Face::XPos, &up, &bar).unwrap_err(),
            "-z or +z"
        );
    }
}
