//! Ties between poses (CAD frame, mm): the candidate poses of a symmetric part that explain
//! the scan equally well, what the tie changes, and how it is broken.
//!
//! The coarse stage ([`super::coarse`]) fits every combination of the views' candidate poses
//! briefly. The combinations whose cost lies within [`TIE_WINDOW`] of the best are *tied*:
//! for a symmetric part they differ by symmetries of its box (a bar turned end for end, a
//! cube turned onto another face), and the scan alone cannot tell them apart. [`resolve`]
//! looks at what the tie changes, in this order:
//!
//! 1. the hint: with `--rest FACE` only poses that put that face of the CAD on the table
//!    were compared (the table's normal from the segmentation, or the scanner's +Z when the
//!    scan holds no table);
//! 2. the sign conventions of EFFECTS.md: where a symmetry turns the sign of an effect
//!    (curling seen upside down sinks the ends), the poses whose effects have the defined
//!    sign ([`crate::model::effects::Effect::plausibility`]) win; a sign counts only where
//!    it is beyond twice its standard error;
//! 3. what is left is compared parameter by parameter, each pose's parameters being those of
//!    the CAD frame it puts the part in: a parameter fitted in one pose and not seen in
//!    another, or two values further apart than [`AGREE_K`] combined standard errors, is a
//!    difference. Without differences the tie is harmless: the pose lying as printed, then
//!    the one turned least from the scanner's axes, is reported, and the fit file says that
//!    the others were equal. With differences and no hint, no choice is right: the fit
//!    stops with [`FitError::PoseTie`], one line naming the tie and how to break it. With a
//!    hint it goes on, and the fit file lists what the tie still changes.
//!
//! The record ([`PoseTie`]) goes into the fit file as `pose_tie` (docs/INTERFACE.md).

use indexmap::IndexMap;
use serde::Serialize;

use super::FitError;
use crate::fit::registration::candidates::box_symmetries;
use crate::fit::registration::verify::pose_distance;
use crate::geometry::{Cuboid, Isometry3, Vector3};
use crate::model::effects::EffectInstance;

/// Combinations whose cost is within this share of the best are tied.
pub const TIE_WINDOW: f64 = 0.003;
/// Two fitted values agree when they are at most this many combined standard errors apart.
pub const AGREE_K: f64 = 4.0;
/// A sign counts when the quantity is beyond this many of its standard errors.
pub const SIGN_K: f64 = 2.0;

/// A face of the CAD's bounding box, named by its outward normal (`-x`, `+x`, …, `+z`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Face {
    XNeg,
    XPos,
    YNeg,
    YPos,
    ZNeg,
    ZPos,
}

impl Face {
    pub const ALL: [Face; 6] = [
        Face::XNeg,
        Face::XPos,
        Face::YNeg,
        Face::YPos,
        Face::ZNeg,
        Face::ZPos,
    ];

    /// `-x`, `+x`, `-y`, `+y`, `-z`, `+z`.
    pub fn name(self) -> &'static str {
        ["-x", "+x", "-y", "+y", "-z", "+z"][self as usize]
    }

    /// Its outward unit normal (CAD frame).
    pub fn normal(self) -> Vector3 {
        let k = self as usize;
        let mut n = Vector3::zeros();
        n[k / 2] = if k.is_multiple_of(2) { -1.0 } else { 1.0 };
        n
    }

    /// A face from `-x`, `+x`, …, `+z` (case does not matter).
    pub fn parse(text: &str) -> Option<Face> {
        let t = text.trim().to_ascii_lowercase();
        Face::ALL.into_iter().find(|f| f.name() == t)
    }

    /// The face whose outward normal lies within 35° of `d` (CAD frame), if any.
    pub fn facing(d: &Vector3) -> Option<Face> {
        let n = d.norm();
        if !(n.is_finite() && n > 0.0) {
            return None;
        }
        Face::ALL
            .into_iter()
            .map(|f| (f, f.normal().dot(d) / n))
            .filter(|(_, c)| *c > 35f64.to_radians().cos())
            .map(|(f, _)| f)
            .next()
    }
}

impl std::fmt::Display for Face {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The faces `--rest` takes, for messages.
pub const FACE_NAMES: &str = "-x, +x, -y, +y, -z, +z";

/// A parameter as a short fit of one combination leaves it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Param {
    /// Not determined by the views (frozen with a reason).
    Unseen,
    /// Fitted, with its standard error (`None`: fixed by the spec, not fitted).
    Fitted(f64, Option<f64>),
}

/// What the coarse stage's short fit of one combination left.
#[derive(Clone, Debug)]
pub struct TrialOutcome {
    /// Robust cost on the small subsample.
    pub cost: f64,
    /// Per effect: +1 or −1 where the effect's defined sign is clear, 0 where it is not.
    pub signs: Vec<f64>,
    /// Per effect and parameter.
    pub params: Vec<Vec<Param>>,
}

/// One of the poses of a tie, as the fit file lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TiedPose {
    /// Per view: the symmetry of the CAD that takes the chosen pose to this one (CAD frame).
    pub symmetry: Vec<String>,
    /// Per view: the CAD face on the table (or towards the scanner's −Z), where one is.
    pub down: Vec<Option<String>>,
    /// Its cost over the chosen one's (1 for an exact tie).
    pub relative_cost: f64,
    /// `chosen`, `equal` (changes no parameter), `differs`, or what ruled it out.
    pub outcome: String,
    /// `effect.param` → the short fit's value (`null`: not seen in this pose).
    pub params: IndexMap<String, Option<f64>>,
    /// `effect.param` → its standard error on the short fit's subsample.
    pub std_error: IndexMap<String, Option<f64>>,
}

/// A tie between poses and how it was broken (the fit file's `pose_tie`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoseTie {
    /// How many combinations of poses explained the scan equally well.
    pub poses: usize,
    /// Whether what was left after the hint and the sign conventions changes no parameter.
    pub harmless: bool,
    /// The rules that chose, in the order they were applied.
    pub broken_by: Vec<String>,
    /// The parameters (`effect.param`) the poses left still disagree on (empty if harmless).
    pub differs: Vec<String>,
    /// The `--rest` face of each view, where given.
    pub rest: Vec<Option<String>>,
    /// Every tied pose, the chosen first.
    pub candidates: Vec<TiedPose>,
}

impl PoseTie {
    /// One line for the terminal.
    pub fn summary(&self) -> String {
        let others = self.poses.saturating_sub(1);
        if self.harmless {
            format!(
                "pose tie: {} poses explain the scan equally well and give the same parameters (chosen by {})",
                self.poses,
                self.broken_by.join(", then ")
            )
        } else {
            format!(
                "pose tie: {others} other pose(s) explain the scan as well and change {}; chosen by {} (--init fixes the pose)",
                self.differs.join(", "),
                self.broken_by.join(", then ")
            )
        }
    }
}

/// What [`resolve`] needs besides the trials.
pub struct TieInput<'a> {
    /// Per combination, the pose (scan → CAD) of each view.
    pub poses: &'a [Vec<Isometry3>],
    /// Per view: the scan frame's up (the table's normal, or the scanner's +Z).
    pub ups: &'a [Vector3],
    pub rest: &'a [Option<Face>],
    pub effects: &'a [EffectInstance],
    pub bbox: &'a Cuboid,
    /// Per combination: (upright score, turn), higher and lower better.
    pub order: &'a [(f64, f64)],
}

/// A face on the table is not seen: more than this share of a view's inliers on its `--rest`
/// face (and more than [`REST_SEEN_MIN`] points) say the hint is wrong.
pub const REST_SEEN_SHARE: f64 = 0.02;
pub const REST_SEEN_MIN: usize = 100;

/// What [`check_rest_unseen`] reads of a fitted view: its name, its inliers per face of the
/// CAD (−X, +X, −Y, +Y, −Z, +Z) and its inliers.
pub type ViewCoverage<'a> = (&'a str, [usize; 6], usize);

/// [`FitError::RestSeen`] when a view saw the face its `--rest` put on the table (a hint
/// that does not fit the scan: a handheld scan, or the wrong face).
pub fn check_rest_unseen(views: &[ViewCoverage], rest: &[Option<Face>]) -> Result<(), FitError> {
    for ((name, faces, inliers), face) in views.iter().zip(rest) {
        let Some(face) = face else { continue };
        let seen = faces[*face as usize];
        if seen > REST_SEEN_MIN && seen as f64 > REST_SEEN_SHARE * *inliers as f64 {
            return Err(FitError::RestSeen {
                view: name.to_string(),
                face: face.name().to_string(),
                seen,
                inliers: *inliers,
            });
        }
    }
    Ok(())
}

/// The CAD face view `v` puts down at `pose` (scan → CAD), by the scan's up `up`.
pub fn down_face(pose: &Isometry3, up: &Vector3) -> Option<Face> {
    Face::facing(&(pose.rotation * (-up)))
}

/// `effect.param` names of every parameter, in order.
fn param_names(effects: &[EffectInstance]) -> Vec<Vec<String>> {
    effects
        .iter()
        .map(|e| {
            e.effect()
                .params()
                .iter()
                .map(|p| format!("{}.{}", e.effect().name(), p.name))
                .collect()
        })
        .collect()
}

/// The parameters on which `a` and `b` disagree (see the module doc).
pub fn differences(names: &[Vec<String>], a: &TrialOutcome, b: &TrialOutcome) -> Vec<String> {
    let mut out = Vec::new();
    for (e, (pa, pb)) in a.params.iter().zip(&b.params).enumerate() {
        for (m, (x, y)) in pa.iter().zip(pb).enumerate() {
            let differ = match (x, y) {
                (Param::Unseen, Param::Unseen) => false,
                (Param::Unseen, _) | (_, Param::Unseen) => true,
                (Param::Fitted(u, su), Param::Fitted(v, sv)) => {
                    let s = (su.unwrap_or(0.0).powi(2) + sv.unwrap_or(0.0).powi(2)).sqrt();
                    (u - v).abs() > AGREE_K * s + 1e-9 * (1.0 + u.abs())
                }
            };
            if differ {
                out.push(names[e][m].clone());
            }
        }
    }
    out
}

/// Names a rigid motion of the CAD frame: "a half turn about Z", "a quarter turn about −X",
/// "a third of a turn about (+1, −1, +1)", "the identity", or its angle and axis.
pub fn describe_motion(m: &Isometry3) -> String {
    let Some((axis, angle)) = m.rotation.axis_angle() else {
        return "the identity".into();
    };
    let deg = angle.to_degrees();
    if deg < 1.0 {
        return "the identity".into();
    }
    let a = axis.into_inner();
    let turn = [
        (90.0, "a quarter turn"),
        (120.0, "a third of a turn"),
        (180.0, "a half turn"),
    ]
    .into_iter()
    .find(|(d, _)| (deg - d).abs() < 3.0)
    .map(|(_, t)| t);
    // the axis: a CAD axis, or a diagonal of the box's directions
    let mut snapped = a.map(|c| if c.abs() < 0.2 { 0.0 } else { c.signum() });
    // a half turn is the same about either direction of its axis: the first sign +
    let first = snapped.iter().copied().find(|c| *c != 0.0).unwrap_or(1.0);
    let half = deg > 170.0;
    if half && first < 0.0 {
        snapped = -snapped;
    }
    let a = if half && first < 0.0 { -a } else { a };
    let on_axis = snapped.norm() > 0.5 && (snapped.normalize() - a).norm() < 0.05;
    match (turn, on_axis) {
        (Some(t), true) => {
            let nonzero: Vec<usize> = (0..3).filter(|&k| snapped[k] != 0.0).collect();
            if let [k] = nonzero.as_slice() {
                let name = ["X", "Y", "Z"][*k];
                if half {
                    format!("{t} about {name}")
                } else {
                    let sign = if snapped[*k] > 0.0 { "+" } else { "−" };
                    format!("{t} about {sign}{name}")
                }
            } else {
                let sign = |c: f64| match c {
                    c if c > 0.0 => "+1",
                    c if c < 0.0 => "−1",
                    _ => "0",
                };
                format!(
                    "{t} about ({}, {}, {})",
                    sign(snapped[0]),
                    sign(snapped[1]),
                    sign(snapped[2])
                )
            }
        }
        _ => format!(
            "a turn of {deg:.1}° about ({:.2}, {:.2}, {:.2})",
            a.x, a.y, a.z
        ),
    }
}

/// The symmetry of the box `bbox` that takes pose `from` to pose `to` (both scan → CAD):
/// named by [`describe_motion`] after snapping to the nearest box symmetry when within 2 %
/// of the box's diagonal, with the shift when it is not one.
pub fn describe_symmetry(from: &Isometry3, to: &Isometry3, bbox: &Cuboid) -> String {
    let motion = to * from.inverse();
    let nearest = box_symmetries(bbox, 0.02)
        .into_iter()
        .map(|s| (pose_distance(&s, &motion, bbox), s))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    match nearest {
        Some((d, s)) if d <= 0.02 * bbox.diagonal() => describe_motion(&s),
        _ => {
            let shift = (motion * bbox.center() - bbox.center()).norm();
            format!("{}, centre moved {shift:.1} mm", describe_motion(&motion))
        }
    }
}

/// The sign conventions of the effects whose sign differs between the tied `trials`.
fn sign_rules(effects: &[EffectInstance], trials: &[&TrialOutcome]) -> Vec<String> {
    (0..effects.len())
        .filter(|&e| {
            let s: Vec<f64> = trials.iter().map(|t| t.signs[e]).collect();
            s.iter().any(|&x| x > 0.0) && s.iter().any(|&x| x < 0.0)
        })
        .map(|e| {
            let eff = effects[e].effect();
            format!(
                "the sign of {} ({})",
                eff.name(),
                eff.sign_convention().unwrap_or("EFFECTS.md")
            )
        })
        .collect()
}

/// The tied combinations and the chosen one (see the module doc): the index of the chosen
/// combination and the record, `None` when nothing tied; [`FitError::PoseTie`] when the tie
/// changes parameters and no hint breaks it.
pub fn resolve(
    trials: &[TrialOutcome],
    input: &TieInput,
    view_names: &[String],
) -> Result<(usize, Option<PoseTie>), FitError> {
    let best = (0..trials.len())
        .min_by(|&a, &b| trials[a].cost.total_cmp(&trials[b].cost))
        .ok_or_else(|| FitError::Solver("no candidate pose could be refined".into()))?;
    let c0 = trials[best].cost;
    let tied: Vec<usize> = (0..trials.len())
        .filter(|&i| trials[i].cost <= c0 + TIE_WINDOW * c0.abs())
        .collect();
    if tied.len() == 1 {
        return Ok((tied[0], None));
    }
    let mut broken_by = Vec::new();
    let hinted = input.rest.iter().any(Option::is_some);
    if hinted {
        let faces: Vec<String> = input
            .rest
            .iter()
            .map(|r| r.map_or("any".into(), |f| f.name().to_string()))
            .collect();
        broken_by.push(format!("--rest {}", faces.join(",")));
    }
    // 2. the sign conventions
    let score = |i: usize| trials[i].signs.iter().sum::<f64>();
    let top = tied.iter().map(|&i| score(i)).fold(f64::MIN, f64::max);
    let kept: Vec<usize> = tied.iter().copied().filter(|&i| score(i) == top).collect();
    let tied_refs: Vec<&TrialOutcome> = tied.iter().map(|&i| &trials[i]).collect();
    let signs = sign_rules(input.effects, &tied_refs);
    if kept.len() < tied.len() {
        broken_by.extend(signs.iter().cloned());
    }
    // among those, the pose lying as printed, then the one turned least (in their order)
    let mut chosen = kept[0];
    for &i in &kept[1..] {
        let ((u, t), (bu, bt)) = (input.order[i], input.order[chosen]);
        if u > bu || (u == bu && t < bt - TURN_TIE) {
            chosen = i;
        }
    }
    let names = param_names(input.effects);
    let differs_of = |i: usize| differences(&names, &trials[chosen], &trials[i]);
    let mut differs: Vec<String> = Vec::new();
    for &i in kept.iter().filter(|&&i| i != chosen) {
        for d in differs_of(i) {
            if !differs.contains(&d) {
                differs.push(d);
            }
        }
    }
    if kept.len() > 1 {
        broken_by.push(if hinted {
            "the pose turned least from the scanner's axes".into()
        } else {
            "the pose lying as printed (the scanner's +Z on the CAD's +Z), then the one turned least from the scanner's axes".into()
        });
    }
    let record = record(trials, input, &tied, &kept, chosen, &names, &signs);
    let tie = PoseTie {
        poses: tied.len(),
        harmless: differs.is_empty(),
        broken_by,
        differs,
        rest: input
            .rest
            .iter()
            .map(|r| r.map(|f| f.name().to_string()))
            .collect(),
        candidates: record,
    };
    if !tie.harmless && !hinted {
        return Err(FitError::PoseTie(tie_message(&tie, view_names)));
    }
    Ok((chosen, Some(tie)))
}

/// Rotation angles (radians) that count as the same turn: symmetric poses differ by a
/// quarter turn or more.
pub const TURN_TIE: f64 = 0.1;

/// The tied poses as the fit file lists them, the chosen first.
fn record(
    trials: &[TrialOutcome],
    input: &TieInput,
    tied: &[usize],
    kept: &[usize],
    chosen: usize,
    names: &[Vec<String>],
    signs: &[String],
) -> Vec<TiedPose> {
    let from = &input.poses[chosen];
    let mut order: Vec<usize> = vec![chosen];
    order.extend(tied.iter().copied().filter(|&i| i != chosen));
    order
        .into_iter()
        .map(|i| {
            let to = &input.poses[i];
            let outcome = if i == chosen {
                "chosen".to_string()
            } else if !kept.contains(&i) {
                format!("ruled out by {}", signs.join(" and "))
            } else if differences(names, &trials[chosen], &trials[i]).is_empty() {
                "equal".to_string()
            } else {
                "differs".to_string()
            };
            let mut params = IndexMap::new();
            let mut std_error = IndexMap::new();
            for (e, ps) in trials[i].params.iter().enumerate() {
                for (m, p) in ps.iter().enumerate() {
                    let (v, s) = match p {
                        Param::Unseen => (None, None),
                        Param::Fitted(v, s) => (Some(*v), *s),
                    };
                    params.insert(names[e][m].clone(), v);
                    std_error.insert(names[e][m].clone(), s);
                }
            }
            TiedPose {
                symmetry: from
                    .iter()
                    .zip(to)
                    .map(|(a, b)| describe_symmetry(a, b, input.bbox))
                    .collect(),
                down: to
                    .iter()
                    .zip(input.ups)
                    .map(|(p, up)| down_face(p, up).map(|f| f.name().to_string()))
                    .collect(),
                relative_cost: trials[i].cost / trials[chosen].cost.max(f64::MIN_POSITIVE),
                outcome,
                params,
                std_error,
            }
        })
        .collect()
}

/// The one line of a tie no hint breaks: how many poses, which symmetries, which faces they
/// put down, which parameters they change, and how to break it.
fn tie_message(tie: &PoseTie, view_names: &[String]) -> String {
    let mut syms: Vec<String> = Vec::new();
    let mut downs: Vec<String> = Vec::new();
    for c in &tie.candidates {
        let named = |v: usize, s: &str| match c.symmetry.len() {
            1 => s.to_string(),
            _ => format!("{} {s}", view_names.get(v).map_or("view", |n| n.as_str())),
        };
        let s = c
            .symmetry
            .iter()
            .enumerate()
            .map(|(v, s)| named(v, s))
            .collect::<Vec<_>>()
            .join(" with ");
        if c.outcome != "chosen" && !syms.contains(&s) {
            syms.push(s);
        }
        let d = c
            .down
            .iter()
            .enumerate()
            .map(|(v, d)| named(v, d.as_deref().unwrap_or("no face")))
            .collect::<Vec<_>>()
            .join(" with ");
        if !downs.contains(&d) {
            downs.push(d);
        }
    }
    let scans = match view_names {
        [one] => one.clone(),
        many => format!("the views {}", many.join(", ")),
    };
    format!(
        "{scans}: {} poses of the part explain the scan equally well (they differ by {}; they put {} down) but give different {}: the scan cannot tell which face is which; give --rest FACE (the CAD face that lay on the table: {FACE_NAMES}; one per --scan) or --init FIT.json",
        tie.poses,
        syms.join("; "),
        downs.join(" or "),
        grouped(&tie.differs)
    )
}

/// `effect.a, effect.b, other.c` as `effect a, b; other c`.
fn grouped(names: &[String]) -> String {
    let mut groups: Vec<(String, Vec<String>)> = Vec::new();
    for n in names {
        let (e, p) = n.split_once('.').unwrap_or(("", n.as_str()));
        match groups.iter_mut().find(|(g, _)| g == e) {
            Some((_, ps)) => ps.push(p.to_string()),
            None => groups.push((e.to_string(), vec![p.to_string()])),
        }
    }
    groups
        .into_iter()
        .map(|(e, ps)| format!("{e} {}", ps.join(", ")))
        .collect::<Vec<_>>()
        .join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_parse_and_name_their_normals() {
        for f in Face::ALL {
            assert_eq!(Face::parse(f.name()), Some(f));
            assert_eq!(Face::facing(&f.normal()), Some(f));
            assert_eq!(Face::facing(&(2.5 * f.normal())), Some(f));
        }
        assert_eq!(Face::parse(" +Z "), Some(Face::ZPos));
        assert_eq!(Face::parse("z"), None);
        assert_eq!(Face::parse("top"), None);
        // 30° off the axis is still that face, 40° is none
        let t = |deg: f64| {
            let a = deg.to_radians();
            Vector3::new(a.sin(), 0.0, -a.cos())
        };
        assert_eq!(Face::facing(&t(30.0)), Some(Face::ZNeg));
        assert_eq!(Face::facing(&t(40.0)), None);
        assert_eq!(Face::facing(&Vector3::zeros()), None);
    }

    #[test]
    fn motions_are_named_by_their_turn_and_axis() {
        use std::f64::consts::{FRAC_PI_2, PI};
        let rot = |axis: Vector3, angle: f64| {
            Isometry3::from_parts(
                nalgebra::Translation3::new(3.0, -1.0, 2.0),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Unit::new_normalize(axis),
                    angle,
                ),
            )
        };
        let z = Vector3::z();
        assert_eq!(describe_motion(&rot(z, PI)), "a half turn about Z");
        assert_eq!(describe_motion(&rot(-z, PI)), "a half turn about Z");
        assert_eq!(
            describe_motion(&rot(z, FRAC_PI_2)),
            "a quarter turn about +Z"
        );
        assert_eq!(
            describe_motion(&rot(z, -FRAC_PI_2)),
            "a quarter turn about −Z"
        );
        assert_eq!(
            describe_motion(&rot(Vector3::new(1.0, -1.0, 1.0), 2.0 * PI / 3.0)),
            "a third of a turn about (+1, −1, +1)"
        );
        assert_eq!(
            describe_motion(&rot(Vector3::new(1.0, 1.0, 0.0), PI)),
            "a half turn about (+1, +1, 0)"
        );
        assert_eq!(describe_motion(&Isometry3::identity()), "the identity");
        assert!(describe_motion(&rot(Vector3::x(), 0.6)).starts_with("a turn of 34.4° about (1.00"));
    }

    /// The cube's box symmetries are named as such whatever pose they act on; a motion that
    /// is not one says how far the centre moved.
    #[test]
    fn symmetries_between_poses_are_named_in_the_cad_frame() {
        let bbox = Cuboid::new([0.0; 3], [50.0; 3]).unwrap();
        let pose = Isometry3::new(
            Vector3::new(-120.0, 30.0, 4.0),
            Vector3::new(0.1, -0.2, 2.0),
        );
        let names: Vec<String> = box_symmetries(&bbox, 0.02)
            .iter()
            .map(|s| describe_symmetry(&pose, &(s * pose), &bbox))
            .collect();
        assert_eq!(names.len(), 24);
        assert_eq!(names[0], "the identity");
        assert_eq!(
            names
                .iter()
                .filter(|n| n.starts_with("a half turn about"))
                .count(),
            9
        );
        assert_eq!(
            names
                .iter()
                .filter(|n| n.starts_with("a quarter turn"))
                .count(),
            6
        );
        assert_eq!(names.iter().filter(|n| n.starts_with("a third")).count(), 8);
        let slid = Isometry3::translation(5.0, 0.0, 0.0) * pose;
        assert!(describe_symmetry(&pose, &slid, &bbox).ends_with("centre moved 5.0 mm"));
    }

    fn outcome(cost: f64, signs: Vec<f64>, params: Vec<Param>) -> TrialOutcome {
        TrialOutcome {
            cost,
            signs,
            params: vec![params],
        }
    }

    /// Unseen against fitted differs; two values differ beyond AGREE_K combined standard
    /// errors and not within.
    #[test]
    fn parameters_differ_beyond_their_standard_errors() {
        let names = vec![vec!["e.a".to_string(), "e.b".to_string()]];
        let a = outcome(
            1.0,
            vec![1.0],
            vec![Param::Fitted(0.30, Some(0.003)), Param::Unseen],
        );
        let b = outcome(
            1.0,
            vec![1.0],
            vec![Param::Fitted(0.31, Some(0.004)), Param::Unseen],
        );
        assert!(differences(&names, &a, &b).is_empty());
        let c = outcome(
            1.0,
            vec![1.0],
            vec![Param::Fitted(0.33, Some(0.004)), Param::Unseen],
        );
        assert_eq!(differences(&names, &a, &c), vec!["e.a"]);
        let d = outcome(
            1.0,
            vec![1.0],
            vec![
                Param::Fitted(0.30, Some(0.003)),
                Param::Fitted(0.0, Some(0.001)),
            ],
        );
        assert_eq!(differences(&names, &a, &d), vec!["e.b"]);
    }

    /// Four combinations of a bar's poses on a flat table (up +Z): the identity, a half turn
    /// about Z (the same curl), and two turned over (the curl's sign turned).
    fn bar_input<'a>(
        poses: &'a [Vec<Isometry3>],
        effects: &'a [EffectInstance],
        (rest, ups): (&'a [Option<Face>], &'a [Vector3]),
        bbox: &'a Cuboid,
        order: &'a [(f64, f64)],
    ) -> TieInput<'a> {
        TieInput {
            poses,
            ups,
            rest,
            effects,
            bbox,
            order,
        }
    }

    fn curl(v: &[(f64, f64)], unseen: &[usize]) -> Vec<Param> {
        v.iter()
            .enumerate()
            .map(|(m, (x, s))| {
                if unseen.contains(&m) {
                    Param::Unseen
                } else {
                    Param::Fitted(*x, Some(*s))
                }
            })
            .collect()
    }

    /// The rules on planted trials: the sign of curling rules the turned-over poses out, the
    /// half turn left changes nothing (harmless, the upright one chosen); poses that give
    /// different curls stop the fit without a hint (one line naming the tie and --rest) and
    /// go on with one (the record says what differs); a cost beyond the window is no tie.
    #[test]
    fn ties_are_broken_by_sign_then_judged_by_what_they_change() {
        use std::f64::consts::PI;
        let bbox = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
        let effects = vec![EffectInstance::new(
            crate::model::effects::effect_by_name("curling").unwrap(),
            bbox,
            vec![25.0, 0.3, 0.2],
        )
        .unwrap()];
        let c = bbox.center().coords;
        let about = |axis: Vector3, angle: f64| {
            let r = nalgebra::UnitQuaternion::from_scaled_axis(axis * angle);
            Isometry3::from_parts((c - r * c).into(), r)
        };
        let poses = vec![
            vec![Isometry3::identity()],
            vec![about(Vector3::z(), PI)],
            vec![about(Vector3::x(), PI)],
            vec![about(Vector3::y(), PI)],
        ];
        let order = [(0.0, 0.0), (0.0, PI), (-4.0, PI), (-4.0, PI)];
        let up = curl(&[(25.0, 0.3), (0.0, 0.0), (0.24, 0.001)], &[1]);
        let down = curl(&[(25.0, 0.3), (-0.24, 0.001), (0.0, 0.0)], &[2]);
        let trial = |cost: f64, sign: f64, p: &Vec<Param>| TrialOutcome {
            cost,
            signs: vec![sign],
            params: vec![p.clone()],
        };
        let names = vec!["bar.ply".to_string()];
        let none = [None];
        let ups = [Vector3::z()];
        let input = bar_input(&poses, &effects, (&none, &ups), &bbox, &order);
        let trials = vec![
            trial(1.0, 1.0, &up),
            trial(1.0 + 1e-12, 1.0, &up),
            trial(1.0, -1.0, &down),
            trial(1.0, -1.0, &down),
        ];
        let (k, tie) = resolve(&trials, &input, &names).unwrap();
        let tie = tie.unwrap();
        assert_eq!((k, tie.poses, tie.harmless), (0, 4, true));
        assert!(
            tie.broken_by[0].contains("the sign of curling (EFFECTS.md §1"),
            "{tie:?}"
        );
        let outcomes: Vec<&str> = tie.candidates.iter().map(|c| c.outcome.as_str()).collect();
        assert_eq!(outcomes[..2], ["chosen", "equal"]);
        assert!(outcomes[2].starts_with("ruled out by the sign of curling"));
        assert_eq!(tie.candidates[1].symmetry, vec!["a half turn about Z"]);
        assert_eq!(tie.candidates[2].down, vec![Some("+z".to_string())]);
        // no sign to go by (both within their errors): the curls differ, and no hint
        let trials = vec![trial(1.0, 0.0, &up), trial(1.0, 0.0, &down)];
        let two = &poses[..2];
        let input = bar_input(two, &effects, (&none, &ups), &bbox, &order[..2]);
        match resolve(&trials, &input, &names) {
            Err(FitError::PoseTie(line)) => {
                assert!(!line.contains('\n'));
                for want in [
                    "bar.ply: 2 poses",
                    "curling h1, h2",
                    "--rest FACE",
                    "half turn about Z",
                ] {
                    assert!(line.contains(want), "{want}: {line}");
                }
            }
            other => panic!("{other:?}"),
        }
        // with a hint the fit goes on, and the record says what the tie still changes
        let rest = [Some(Face::ZNeg)];
        let input = bar_input(two, &effects, (&rest, &ups), &bbox, &order[..2]);
        let (k, tie) = resolve(&trials, &input, &names).unwrap();
        let tie = tie.unwrap();
        assert_eq!((k, tie.harmless), (0, false));
        assert_eq!(tie.differs, vec!["curling.h1", "curling.h2"]);
        assert_eq!(tie.broken_by[0], "--rest -z");
        // a cost beyond the window: no tie, the cheaper one
        let trials = vec![
            trial(1.0, 0.0, &up),
            trial(1.0 - 2.0 * TIE_WINDOW, 0.0, &down),
        ];
        let input = bar_input(two, &effects, (&none, &ups), &bbox, &order[..2]);
        assert_eq!(resolve(&trials, &input, &names).unwrap(), (1, None));
    }

    /// A `--rest` face with more than 2 % of a view's inliers (and over 100 points) was seen:
    /// the hint is refused; at or under either bound, or without a hint, it passes.
    #[test]
    fn a_rest_face_the_scan_saw_is_refused() {
        let view = |on_down_skin: usize| {
            let faces = [2000, 2000, 2000, 2000 - on_down_skin, on_down_skin, 2000];
            ("v.ply", faces, 10_000)
        };
        let rest = [Some(Face::ZNeg)];
        assert!(check_rest_unseen(&[view(0)], &rest).is_ok());
        assert!(check_rest_unseen(&[view(200)], &rest).is_ok());
        assert!(check_rest_unseen(&[view(201)], &[None]).is_ok());
        let e = check_rest_unseen(&[view(201)], &rest)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "v.ply: --rest -z: the scan saw that face (201 of its 10000 points on the part), so it did not lie on the table: leave --rest out for this view, or give --init");
    }
}
