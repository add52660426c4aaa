use super::*;
use crate::geometry::Cuboid;
use crate::model::composites::union_of_boxes;
use crate::produce::regression::curve::{CurveShape, KnotCurve};
use crate::produce::regression::synth::{generate, trends, Design, MATERIALS};
use crate::produce::regression::{regress, Setting};

fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
    Cuboid { min, max }
}

#[test]
fn settings_parse_and_bad_ones_say_what_is_wrong() {
    let s = Settings::parse("material=PolyDens, binder_entry_pct=17.5,orientation_deg=3").unwrap();
    assert_eq!(s.material, "PolyDens");
    assert_eq!(
        (s.binder_entry_pct, s.orientation_deg, s.scale),
        (17.5, 3.0, None)
    );
    let s =
        Settings::parse("material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=2").unwrap();
    assert_eq!(s.scale, Some(2.0));
    for (text, want) in [
        (
            "binder_entry_pct=15,orientation_deg=0",
            "material is missing",
        ),
        (
            "material=PolyPor,orientation_deg=0",
            "binder_entry_pct is missing",
        ),
        (
            "material=PolyPor,binder_entry_pct=x,orientation_deg=0",
            "'x' is not a finite number",
        ),
        (
            "material=PolyPor,binder_entry_pct=15,orientation_deg=0,speed=3",
            "unknown factor 'speed'",
        ),
        ("material=PolyPor,material=PolyDens", "given twice"),
        (
            "material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=0",
            "must be positive",
        ),
        ("material", "is not NAME=VALUE"),
    ] {
        let e = Settings::parse(text).unwrap_err().to_string();
        assert!(e.contains(want), "{text}: {e}");
    }
}

/// The production parts of the oracle: a long bar, a big cube and a wide frame, one body
/// each, at sizes the study never printed.
fn parts() -> TriMesh {
    union_of_boxes(&[
        c([0.0; 3], [150.0, 25.0, 10.0]),
        c([200.0, 0.0, 0.0], [270.0, 70.0, 70.0]),
        // a frame 90 × 32 × 12 with 3 mm walls
        c([300.0, 0.0, 0.0], [390.0, 3.0, 12.0]),
        c([300.0, 29.0, 0.0], [390.0, 32.0, 12.0]),
        c([300.0, 3.0, 0.0], [303.0, 29.0, 12.0]),
        c([387.0, 3.0, 0.0], [390.0, 29.0, 12.0]),
    ])
    .unwrap()
}

/// A recipe at unstudied settings and sizes lies within 10 % of the trend that made the
/// study (the truth of `regression::synth`), for every parameter the model predicts.
#[test]
fn a_recipe_at_an_unstudied_setting_and_size_follows_the_planted_trend() {
    let seed = 20_251;
    let trends = trends();
    let model = regress(&generate(&Design::sample(), &trends, seed)).unwrap();
    let cad = parts();
    let mut checked = 0;
    // worst error with one factor off, and with all three off
    let mut worst = [0.0f64; 2];
    let mut worst_at = [String::new(), String::new()];
    // binder entry or orientation off the study's levels, or all three at once, and every
    // size: within 10 % (the issue's target)
    for (material, b, o) in [
        ("PolyPor", 18.3, 0.0),
        ("PolyDens", 22.7, 0.0),
        ("PolyPor", 12.1, 0.0),
        ("PolyPor", 15.0, 37.0),
        ("PolyDens", 15.0, 62.0),
        ("PolyDens", 22.7, 37.0),
        ("PolyPor", 12.1, 52.0),
    ] {
        let settings = Settings {
            material: material.into(),
            binder_entry_pct: b,
            orientation_deg: o,
            scale: None,
        };
        let r = production_recipe(&model, &cad, None, &settings, None).unwrap();
        assert!(!r.extrapolated, "{:?}", r.warnings);
        let m = MATERIALS.iter().position(|x| *x == material).unwrap();
        for e in &r.fit.effects {
            let scale = e.extra["scale"].as_f64().unwrap();
            let longest = e.region.extent().iter().cloned().fold(0.0, f64::max);
            let reference = crate::model::effects::effect_by_name(&e.effect)
                .unwrap()
                .reference_part();
            if let Some((_, l)) = reference {
                assert!(
                    (scale - longest / l).abs() < 1e-12,
                    "{}: scale {scale}",
                    e.effect
                );
            }
            assert!(e.name.is_some() && e.body.is_some());
            for (p, v) in &e.params {
                let src = e.extra["source"][p].as_str().unwrap();
                let stood = crate::model::effects::effect_by_name(&e.effect)
                    .unwrap()
                    .stand_in(p);
                let param = if src == "model" {
                    p.as_str()
                } else if src.starts_with("model,") {
                    stood.unwrap()
                } else {
                    continue;
                };
                let t = trends
                    .iter()
                    .find(|t| t.effect == e.effect && t.param == param)
                    .unwrap();
                let truth = t
                    .value(&Setting {
                        material: material.into(),
                        binder_entry_pct: b,
                        orientation_deg: o,
                        scale,
                    })
                    .unwrap();
                let v = v.unwrap();
                let err = (v - truth).abs() / truth.abs().max(0.1 * t.base[m].abs());
                let at = format!(
                    "{} {}.{p} at {material} {b} % {o}° scale {scale:.3}: {v} vs trend {truth} ({:.1} %)",
                    e.name.as_deref().unwrap_or(""),
                    e.effect,
                    100.0 * err
                );
                let all_off = usize::from(b != 15.0 && o != 0.0);
                if err > worst[all_off] {
                    worst[all_off] = err;
                    worst_at[all_off] = at.clone();
                }
                assert!(err <= 0.10, "seed {seed}: {at}");
                let iv = e.extra["interval_90"][p].as_array().unwrap();
                assert!(iv[0].as_f64().unwrap() <= v && v <= iv[1].as_f64().unwrap());
                checked += 1;
            }
        }
    }
    eprintln!(
        "{checked} parameters; worst with one factor and the size off the study: {}; with all three off: {}",
        worst_at[0], worst_at[1]
    );
    assert!(checked >= 30, "{checked}");
}

#[test]
fn extrapolation_clamping_calibration_and_unknown_effects_are_reported() {
    let model = regress(&generate(&Design::sample(), &trends(), 7)).unwrap();
    let cad = union_of_boxes(&[c([0.0; 3], [95.0, 20.0, 8.0])]).unwrap();
    let text = r#"{"regions": [
        {"name": "bar", "effects": ["curling", "shrinkage"]},
        {"name": "end", "min": [0, 0, 0], "max": [20, 20, 8], "effects": ["curling"]}
    ]}"#;
    let regions = Regions::parse(std::path::Path::new("R.json"), text).unwrap();
    let calib: Calibration = serde_json::from_str(
        r#"{"factors": {"curling": {"factor": 2.2, "std_error": 0.1, "gain": 0.45, "gain_std_error": 0.02, "rows": 2}}}"#,
    )
    .unwrap();
    let settings = Settings {
        material: "PolyPor".into(),
        binder_entry_pct: 15.0,
        orientation_deg: 0.0,
        scale: Some(8.0),
    };
    let r = production_recipe(&model, &cad, Some(&regions), &settings, Some(&calib)).unwrap();
    assert!(r.extrapolated);
    assert!(
        r.warnings[0].starts_with("extrapolated: scale = 8"),
        "{:?}",
        r.warnings
    );
    assert!(
        r.warnings
            .iter()
            .any(|w| w.contains("'bar': shrinkage: the model has no study")),
        "{:?}",
        r.warnings
    );
    assert_eq!(r.fit.effects.len(), 2);
    assert!(r
        .fit
        .effects
        .iter()
        .all(|e| e.factor == Some(2.2) && e.effect == "curling"));
    // scale 8 makes d ≈ 70 mm: more than half of either region, so brought inside
    let end = &r.fit.effects[1];
    assert_eq!(end.name.as_deref(), Some("end"));
    let d = end.params["d"].unwrap();
    assert!(d < 10.0 && d > 9.0, "{d}");
    assert!(
        end.reasons["d"].contains("outside its valid range"),
        "{:?}",
        end.reasons
    );
    assert_eq!(r.fit.extra["recipe"]["extrapolated"], true);
    // the recipe is a fit file: it reads back and becomes instances
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("recipe.json");
    r.fit.write(&path).unwrap();
    let back = FitFile::read(&path).unwrap();
    assert_eq!(back, r.fit);
    let recipe = crate::model::recipe::Recipe::from_fit(&back, &path).unwrap();
    assert_eq!(recipe.items.len(), 2);
    assert_eq!(recipe.items[0].factor, 2.2);
    // a material the model does not know is an error
    let e = production_recipe(
        &model,
        &cad,
        Some(&regions),
        &Settings {
            material: "Gold".into(),
            ..settings
        },
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unknown material 'Gold'"), "{e}");
}

/// The setting of `material` at binder entry `b` %, orientation `o`° and scale `s`.
fn at(material: &str, b: f64, o: f64, s: f64) -> Setting {
    Setting {
        material: material.into(),
        binder_entry_pct: b,
        orientation_deg: o,
        scale: s,
    }
}

/// How a recipe with all three factors off the study follows the trend, and why the abrupt
/// loss of curl between 0° and 5° is not followed (GUIDE.md, "What `warpfit recipe`
/// predicts"):
///
/// - the model is a product `A · F_b · F_o · F_s` and so is the trend, with no interaction
///   (checked here to 1e-9): the error of a setting off on every factor is exactly the
///   product of the one-factor errors, `(1+e_b)(1+e_o)(1+e_s)/(1+e_0)² − 1`. Interaction
///   terms would fit nothing that is there (and the study has three mixed settings to fit
///   them from); the compound error is that of the one-factor curves between their levels,
///   within 10 % since `F_o` of `trapezoid.b` is a natural spline;
/// - the study has no setting between 0° and 5° (the next test): `F_o` is a straight line
///   there, while the trend has lost most of its drop by 3°. A hinge placed inside the gap
///   would be placed from the oracle, not from the data.
#[test]
fn off_study_errors_compound_from_the_one_factor_curves_and_the_gap_at_five_degrees_is_unseen() {
    let seed = 20_251;
    let trends = trends();
    let model = regress(&generate(&Design::sample(), &trends, seed)).unwrap();
    let mut worst = (0.0f64, String::new());
    let mut checked = 0;
    for (material, b, o, s) in [
        ("PolyDens", 22.7, 37.0, 1.579),
        ("PolyPor", 12.1, 52.0, 1.4),
    ] {
        let m = MATERIALS.iter().position(|x| *x == material).unwrap();
        for pm in &model.models {
            let Some(t) = trends
                .iter()
                .find(|t| t.effect == pm.effect && t.param == pm.param)
            else {
                continue;
            };
            let p = |x: &Setting| pm.predict(x).unwrap().value;
            let truth = |x: &Setting| t.value(x).unwrap();
            let (all, base) = (at(material, b, o, s), at(material, 15.0, 0.0, 1.0));
            let one = [
                at(material, b, 0.0, 1.0),
                at(material, 15.0, o, 1.0),
                at(material, 15.0, 0.0, s),
            ];
            if [&all, &base, &one[0], &one[1], &one[2]]
                .iter()
                .any(|x| truth(x).abs() < 0.1 * t.base[m].abs())
            {
                continue; // near a zero crossing relative errors say nothing
            }
            // the model has no interaction: its value off on all three is the product
            let product = p(&one[0]) * p(&one[1]) * p(&one[2]) / (p(&base) * p(&base));
            assert!(
                (p(&all) - product).abs() <= 1e-9 * p(&all).abs(),
                "{}.{}: {} vs {product}",
                pm.effect,
                pm.param,
                p(&all)
            );
            let e = |x: &Setting| p(x) / truth(x) - 1.0;
            let compound = (1.0 + e(&one[0])) * (1.0 + e(&one[1])) * (1.0 + e(&one[2]))
                / (1.0 + e(&base)).powi(2)
                - 1.0;
            assert!((compound - e(&all)).abs() < 1e-9, "{compound} {}", e(&all));
            if e(&all).abs() > worst.0 {
                worst = (
                    e(&all).abs(),
                    format!(
                        "{}.{} at {material} {b} % {o}° scale {s}: {:+.1} % = binder {:+.1} %, orientation {:+.1} %, size {:+.1} %, base {:+.1} %",
                        pm.effect,
                        pm.param,
                        100.0 * e(&all),
                        100.0 * e(&one[0]),
                        100.0 * e(&one[1]),
                        100.0 * e(&one[2]),
                        100.0 * e(&base)
                    ),
                );
            }
            checked += 1;
        }
    }
    eprintln!("worst compound: {}", worst.1);
    assert!(checked >= 8, "{checked}");
    // the compound too is within 10 % (it was 12.1 % while F_o was piecewise linear)
    eprintln!("worst compound: {:.2} %", 100.0 * worst.0);
    assert!(worst.0 <= 0.10, "{}", worst.1);
}

/// The gap at 5° of `off_study_errors_compound…`: the curl between 0° and 5°, and what the
/// spline and the PCHIP through the same fitted levels would do there (cross-validation
/// offers both and keeps the line: no setting lies inside the gap, so no fold can tell them
/// apart there).
#[test]
fn off_study_curl_between_0_and_5_degrees_is_the_line_and_a_spline_would_ring() {
    let seed = 20_251;
    let trends = trends();
    let model = regress(&generate(&Design::sample(), &trends, seed)).unwrap();
    // between 0° and 5° the curl model is the straight line through the two levels
    let mut worst: f64 = 0.0;
    for material in MATERIALS {
        for param in ["h1", "h2"] {
            let pm = model
                .models
                .iter()
                .find(|m| m.effect == "curling" && m.param == param)
                .unwrap();
            let t = trends
                .iter()
                .find(|t| t.effect == "curling" && t.param == param)
                .unwrap();
            let o = |deg: f64| at(material, 15.0, deg, 1.0);
            let p = |deg: f64| pm.predict(&o(deg)).unwrap().value;
            let line = 0.4 * p(0.0) + 0.6 * p(5.0);
            let shape = pm.complexity.orientation_shape;
            if shape == CurveShape::Linear {
                assert!(
                    (p(3.0) - line).abs() < 1e-9 * line.abs(),
                    "{} vs {line}",
                    p(3.0)
                );
            }
            let truth = |deg: f64| t.value(&o(deg)).unwrap();
            let share = (truth(0.0) - truth(3.0)) / (truth(0.0) - truth(5.0));
            let err = p(3.0) / truth(3.0) - 1.0;
            eprintln!(
                "curling.{param} at {material} 15 % 3°: the trend has lost {:.0} % of its 0–5° drop, the model ({}) {:.0} %: {:+.1} % off",
                100.0 * share,
                shape.describe(),
                100.0 * (p(0.0) - p(3.0)) / (p(0.0) - p(5.0)),
                100.0 * err
            );
            assert!(share > 0.75, "{share}");
            worst = worst.max(err.abs());
            if shape == CurveShape::Linear {
                // what the natural spline through the same fitted level values would say
                let group = if pm.complexity.per_material_orientation {
                    material
                } else {
                    "all"
                };
                let pts = &pm.coefficients.orientation_curve[group];
                let knots: Vec<f64> = pts.iter().map(|k| k[0]).collect();
                let v: Vec<f64> = pts.iter().skip(1).map(|k| k[1]).collect();
                let sp = KnotCurve::with_shape(knots, 0.0, CurveShape::Spline).unwrap();
                let s = |deg: f64| p(0.0) * sp.eval(&v, deg);
                let off = |deg: f64, v: f64| 100.0 * (v / truth(deg) - 1.0);
                eprintln!(
                    "  the spline through the same level values: 3° {:+.1} %, 10° {:+.1} % (the line {:+.1} %), lowest on 5–15° {:.4} vs {:.4} at 15°",
                    off(3.0, s(3.0)),
                    off(10.0, s(10.0)),
                    off(10.0, p(10.0)),
                    (0..=100).map(|i| s(5.0 + 0.1 * i as f64)).fold(f64::INFINITY, f64::min),
                    p(15.0)
                );
                // and the PCHIP, its slopes frozen at those values
                let kv: Vec<f64> = pts.iter().map(|k| k[1]).collect();
                let knots: Vec<f64> = pts.iter().map(|k| k[0]).collect();
                let pc = KnotCurve::with_shape(knots, 0.0, CurveShape::Pchip)
                    .unwrap()
                    .frozen_at(&[kv]);
                let q = |deg: f64| p(0.0) * pc.eval(&v, deg);
                eprintln!(
                    "  the PCHIP through the same level values: 3° {:+.1} %, 10° {:+.1} %",
                    off(3.0, q(3.0)),
                    off(10.0, q(10.0)),
                );
            }
        }
    }
    eprintln!("worst at 3°: {:.1} %", 100.0 * worst);
    // GUIDE.md: "`h1` … up to 11.4 % (PolyDens)"
    assert!((0.105..=0.125).contains(&worst), "{worst}");
}
