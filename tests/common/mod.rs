//! Shared oracle checks of the fit tests: a fit against a known truth (planted parameters and
//! poses), with the tolerances of issue 3.
#![allow(dead_code)]

use warpfit::effects::ParamKind;
use warpfit::fitting::Fit;
use warpfit::geometry::{Cuboid, Isometry3, Point3};
use warpfit::recipe::Recipe;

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

/// The truth parameter that a fitted one corresponds to when the fitted pose is turned 180°
/// about Z: the faces at x0 and x1 (y0 and y1) swap.
fn turned_name(param: &str) -> &str {
    match param {
        "t_xneg" => "t_xpos",
        "t_xpos" => "t_xneg",
        "t_yneg" => "t_ypos",
        "t_ypos" => "t_yneg",
        p => p,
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
    let mut report = String::new();
    let mut failed = false;
    for (fe, te) in fit.effects.iter().zip(&truth.items) {
        let effect = fe.instance.effect();
        assert_eq!(effect.name(), te.instance.effect().name());
        for (m, spec) in effect.params().iter().enumerate() {
            let truth_name = if turned {
                turned_name(spec.name)
            } else {
                spec.name
            };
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
