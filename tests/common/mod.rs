//! Shared oracle checks of the fit tests: a fit against a known truth (planted parameters and
//! poses), with the tolerances of issue 3.
#![allow(dead_code)]

use warpfit::fit::fitting::Fit;
use warpfit::geometry::{Cuboid, Isometry3, Point3};
use warpfit::model::effects::ParamKind;
use warpfit::model::recipe::Recipe;

/// Tolerance of a fitted parameter against the truth (issue 3 "Done when").
pub fn tolerance(effect: &str, param: &str, kind: ParamKind) -> f64 {
    match (effect, param, kind) {
        ("trapezoid", "b", _) => 0.01,
        ("trapezoid", "h", _) => 0.3,
        (_, _, ParamKind::Amplitude) => 0.005,
        (_, _, ParamKind::Breakpoint) => 0.3,
        (_, _, ParamKind::BreakpointRatio) => 0.05,
        (_, _, ParamKind::Strain) => 0.0002,
    }
}

/// Largest distance (mm) at the corners of `cad` between the fitted and the true pose of a
/// view, allowing the symmetric pose turned 180° about the vertical centre line; and whether
/// the fitted pose is that turned one.
pub fn corner_error(cad: &Cuboid, fitted: &Isometry3, truth: &Isometry3) -> (f64, bool) {
    let c = cad.center();
    let turn = |p: Point3| Point3::new(2.0 * c.x - p.x, 2.0 * c.y - p.y, p.z);
    let err = |sym: bool| {
        cad.corners()
            .iter()
            .map(|x| {
                let q = truth * (fitted.inverse() * x);
                let q = if sym { turn(q) } else { q };
                (q - x).norm()
            })
            .fold(0.0, f64::max)
    };
    let (straight, turned) = (err(false), err(true));
    if turned < straight {
        (turned, true)
    } else {
        (straight, false)
    }
}

/// Rotation by `k` quarter turns about the vertical centre line of `bbox` (CAD frame).
pub fn quarter_turn(bbox: &Cuboid, k: usize) -> Isometry3 {
    let c = bbox.center();
    let r = nalgebra::UnitQuaternion::from_axis_angle(
        &nalgebra::Vector3::z_axis(),
        k as f64 * std::f64::consts::FRAC_PI_2,
    );
    let shift = c.coords - r * c.coords;
    Isometry3::from_parts(nalgebra::Translation3::from(shift), r)
}

/// For a part with a square footprint: the corner error allowing any quarter turn `S_k`
/// about the vertical centre line (`truth · fitted⁻¹ ≈ S_k`), and that `k`.
pub fn corner_error_square(bbox: &Cuboid, fitted: &Isometry3, truth: &Isometry3) -> (f64, usize) {
    (0..4)
        .map(|k| {
            let back = quarter_turn(bbox, k).inverse();
            let e = bbox
                .corners()
                .iter()
                .map(|x| (back * (truth * (fitted.inverse() * x)) - x).norm())
                .fold(0.0, f64::max);
            (e, k)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap()
}

/// The truth parameter that a fitted one corresponds to when the fitted CAD frame is the true
/// one turned by `k` quarter turns about Z (`truth · fitted⁻¹ = S_k`, see
/// [`corner_error_square`]): the fitted face with outward normal `n` is the true face with
/// normal `S_k n` (a half turn swaps x0 with x1 and y0 with y1).
fn turned_name(param: &str, k: usize) -> &str {
    // the side faces in counter-clockwise order of their outward normals
    const SIDES: [&str; 4] = ["t_xpos", "t_ypos", "t_xneg", "t_yneg"];
    match SIDES.iter().position(|s| *s == param) {
        Some(i) => SIDES[(i + k) % 4],
        None => param,
    }
}

/// Checks every parameter of `fit` against `truth` (same effects, same order): within
/// tolerance, or `null` exactly where `unobservable` says (`effect.param`). `skip` lists
/// parameters not to compare. Returns a report of every comparison for the failure message.
/// With `turned`, the fitted pose is the symmetric one and face parameters are compared with
/// their turned counterparts; `skip` and `unobservable` name truth parameters.
pub fn check_params(
    fit: &Fit,
    truth: &Recipe,
    unobservable: &[String],
    skip: &[&str],
    turned: bool,
) -> Result<String, String> {
    check_params_turned(fit, truth, unobservable, skip, if turned { 2 } else { 0 })
}

/// [`check_params`] for a fitted CAD frame that is the true one turned by `k` quarter turns
/// about Z (a part with a square footprint, [`corner_error_square`]).
pub fn check_params_turned(
    fit: &Fit,
    truth: &Recipe,
    unobservable: &[String],
    skip: &[&str],
    k: usize,
) -> Result<String, String> {
    let mut report = String::new();
    let mut failed = false;
    for (fe, te) in fit.effects.iter().zip(&truth.items) {
        let effect = fe.instance.effect();
        assert_eq!(effect.name(), te.instance.effect().name());
        for (m, spec) in effect.params().iter().enumerate() {
            let truth_name = turned_name(spec.name, k);
            let key = format!("{}.{}", effect.name(), truth_name);
            if skip.contains(&key.as_str()) {
                continue;
            }
            let tm = effect
                .params()
                .iter()
                .position(|s| s.name == truth_name)
                .unwrap_or(m);
            let truth_v = te.instance.params()[tm];
            let null = fe.null_reason[m].is_some();
            let should_be_null = unobservable.contains(&key);
            let fitted = fe.instance.params()[m];
            let ok = if should_be_null {
                null
            } else {
                !null && (fitted - truth_v).abs() <= tolerance(effect.name(), spec.name, spec.kind)
            };
            report.push_str(&format!(
                "{key} (fitted {}): truth {truth_v:.6} fitted {} ± {:?}{}\n",
                spec.name,
                if null {
                    "null".to_string()
                } else {
                    format!("{fitted:.6}")
                },
                fe.std_error[m],
                if ok { "" } else { "   <-- FAIL" }
            ));
            failed |= !ok;
        }
    }
    if failed {
        Err(report)
    } else {
        Ok(report)
    }
}

/// Runs the `warpfit` binary of this build with `args`.
pub fn warpfit(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .output()
        .expect("the warpfit binary runs")
}

/// Runs `warpfit args`, which must succeed; its standard output.
pub fn ok(args: &[&str]) -> String {
    let res = warpfit(args);
    assert!(
        res.status.success(),
        "warpfit {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&res.stderr)
    );
    String::from_utf8_lossy(&res.stdout).into_owned()
}
pub mod planted;
pub mod ply;
pub mod slivers;
