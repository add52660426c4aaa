//! Oracle tests of the regression: studies generated from known trends ([`super::synth`]),
//! predictions judged at settings the study does not contain.

use super::curve::{CurveShape, KnotCurve};
use super::model::RELATIVE_FLOOR;
use super::synth::{generate, probe_settings, trends, Design, MATERIALS};
use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Relative error with the floor of [`RELATIVE_FLOOR`] × the material's true base value.
fn rel_err(pred: f64, truth: f64, base: f64) -> f64 {
    (pred - truth).abs() / truth.abs().max(RELATIVE_FLOOR * base.abs())
}

/// The `q`-quantile of the errors ([`crate::stats`]; there is at least one).
fn quantile(v: &[f64], q: f64) -> f64 {
    crate::stats::quantile(v, q).unwrap_or(f64::NAN)
}

#[test]
fn planted_trends_are_predicted_at_unstudied_settings() {
    let seed = std::env::var("WARPFIT_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_251);
    let trends = trends();
    let study = generate(&Design::sample(), &trends, seed);
    let model = regress(&study).unwrap();
    for l in summary_lines(&model) {
        eprintln!("{l}");
    }
    let probes = probe_settings(240, seed + 1);
    let idx = model_index(&model);
    let mut errs = Vec::new();
    let mut covered = 0usize;
    let mut new_covered = 0usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 2);
    let mut n = 0usize;
    for t in &trends {
        let pm = &model.models[idx[&(t.effect.to_string(), t.param.to_string())]];
        let mut e_param = Vec::new();
        let mut cov_param = 0;
        for s in &probes {
            let truth = t.value(s).unwrap();
            let m = MATERIALS.iter().position(|x| *x == s.material).unwrap();
            let p = pm.predict(s).unwrap();
            assert!(p.extrapolated.is_empty(), "seed {seed}: {s:?} flagged");
            let e = rel_err(p.value, truth, t.base[m]);
            if e > 0.25 {
                eprintln!(
                    "  worst {}.{} {:?}: truth {truth:.5} pred {:.5} [{:.5}, {:.5}] err {:.1} %",
                    t.effect,
                    t.param,
                    s,
                    p.value,
                    p.lo,
                    p.hi,
                    100.0 * e
                );
            }
            e_param.push(e);
            if p.lo <= truth && truth <= p.hi {
                cov_param += 1;
            }
            // a new print at this setting, scattered as the study's prints are
            let e1: f64 = StandardNormal.sample(&mut rng);
            let e2: f64 = StandardNormal.sample(&mut rng);
            let se = 0.025 * truth.abs() + 0.003 * t.base[m].abs();
            let y_new = truth * (1.0 + t.kappa * e1) + se * e2;
            if p.lo <= y_new && y_new <= p.hi {
                new_covered += 1;
            }
        }
        covered += cov_param;
        n += probes.len();
        let ep = &e_param;
        eprintln!(
            "{}.{}: median {:.2} %, p90 {:.2} %, max {:.2} %, coverage {:.1} %",
            t.effect,
            t.param,
            100.0 * quantile(ep, 0.5),
            100.0 * quantile(ep, 0.9),
            100.0 * quantile(ep, 1.0),
            100.0 * cov_param as f64 / probes.len() as f64
        );
        errs.extend(e_param);
    }
    // the pincushion depth turns negative at high binder entry: so must the prediction
    let pin = &model.models[idx[&("pincushion".to_string(), "t_ypos".to_string())]];
    for material in MATERIALS {
        for b in [32.0, 34.0] {
            let s = Setting {
                material: material.into(),
                binder_entry_pct: b,
                orientation_deg: 20.0,
                scale: 2.0,
            };
            let p = pin.predict(&s).unwrap();
            assert!(p.value < 0.0 && p.hi < 0.0, "seed {seed}: {s:?}: {p:?}");
        }
    }
    let med = quantile(&errs, 0.5);
    let p90 = quantile(&errs, 0.9);
    let coverage = covered as f64 / n as f64;
    let new_coverage = new_covered as f64 / n as f64;
    eprintln!(
        "all: median {:.2} %, p90 {:.2} %, coverage of the truth {:.1} %, of new prints {:.1} % ({n} predictions)",
        100.0 * med,
        100.0 * p90,
        100.0 * coverage,
        100.0 * new_coverage
    );
    assert!(med <= 0.06, "seed {seed}: median relative error {med}");
    if seed == 20_251 {
        // GUIDE.md's figures ("a median error of 1.5 % and a 90th percentile of 5.4 %,
        // … cover the truth 98 % of the time") are this seed's
        assert!(
            (0.0135..=0.0165).contains(&med),
            "seed {seed}: median {med}, GUIDE.md says 1.5 %"
        );
        assert!(
            (0.050..=0.058).contains(&p90),
            "seed {seed}: 90th percentile {p90}, GUIDE.md says 5.4 %"
        );
        assert!(
            (0.97..=0.99).contains(&coverage),
            "seed {seed}: coverage {coverage}, GUIDE.md says 98 %"
        );
    }
    assert!(p90 <= 0.15, "seed {seed}: 90th percentile {p90}");
    assert!(coverage >= 0.80, "seed {seed}: coverage {coverage}");
    // as prediction intervals for a new print they are calibrated: neither too narrow nor
    // uselessly wide (nominal 90 %)
    assert!(
        (0.82..=0.97).contains(&new_coverage),
        "seed {seed}: coverage of new prints {new_coverage}"
    );
}

/// Linear interpolation through `(x, y)` knots (an independent oracle of the model's curves).
fn interp(knots: &[(f64, f64)], x: f64) -> f64 {
    let j = knots
        .windows(2)
        .position(|w| x <= w[1].0)
        .unwrap_or(knots.len() - 2);
    let ((x0, y0), (x1, y1)) = (knots[j], knots[j + 1]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

#[test]
fn a_representable_truth_is_recovered_exactly_with_per_material_curves() {
    // truth = A_m · (per-material binder values at the levels) · (orientation values at the
    // levels, shared) · s^0.6, without noise: the model can represent it exactly, so the
    // cross-validation must find per-material binder curves and the predictions must match.
    // Between the levels the truth is the chosen interpolant of those values: the data show
    // the values at the levels only (the binder values lie on a parabola, so a natural
    // spline through them is as fair a reading as the straight lines)
    let seed = 41;
    let design = Design::sample();
    let binder = [
        design
            .binder_levels
            .iter()
            .map(|b| (*b, 1.0 + 0.05 * (b - 15.0) - 0.004 * (b - 15.0).powi(2)))
            .collect::<Vec<_>>(),
        design
            .binder_levels
            .iter()
            .map(|b| (*b, 1.0 + 0.08 * (b - 15.0) - 0.009 * (b - 15.0).powi(2)))
            .collect::<Vec<_>>(),
    ];
    let orient: Vec<(f64, f64)> = design
        .orientation_levels
        .iter()
        .map(|o| {
            (
                *o,
                if *o == 0.0 {
                    1.0
                } else {
                    0.7 * (1.0 - o / 100.0)
                },
            )
        })
        .collect();
    let amp = [0.3, 1.6];
    // the data: values at the levels (the interpolant does not matter there)
    let at_levels = |s: &Setting| {
        let m = MATERIALS.iter().position(|x| *x == s.material).unwrap();
        amp[m]
            * interp(&binder[m], s.binder_entry_pct)
            * interp(&orient, s.orientation_deg)
            * s.scale.powf(0.6)
    };
    let mut rows = Vec::new();
    for (m, material) in MATERIALS.iter().enumerate() {
        for x in design.settings() {
            let setting = Setting {
                material: material.to_string(),
                binder_entry_pct: x[0],
                orientation_deg: x[1],
                scale: x[2],
            };
            for _ in 0..2 {
                rows.push(StudyRow {
                    line: 0,
                    print_id: None,
                    setting: setting.clone(),
                    effect: "curling".into(),
                    param: "h1".into(),
                    value: at_levels(&setting),
                    std_error: 1e-4 * amp[m],
                });
            }
        }
    }
    let study = Study {
        source: "planted".into(),
        hash: String::new(),
        rows,
    };
    let model = regress(&study).unwrap();
    let pm = &model.models[0];
    assert!(pm.complexity.per_material_binder, "{:?}", pm.complexity);
    assert_eq!(pm.complexity.binder_knots, design.binder_levels.len());
    // the planted values at the levels, joined by the shape the model chose
    let joined = |points: &[(f64, f64)], base: f64, shape: CurveShape, x: f64| match shape {
        CurveShape::Linear => interp(points, x),
        CurveShape::Spline | CurveShape::Pchip => {
            let knots: Vec<f64> = points.iter().map(|p| p.0).collect();
            let values: Vec<f64> = points.iter().map(|p| p.1).collect();
            let c = KnotCurve::with_shape(knots, base, shape).unwrap();
            let c = match shape {
                CurveShape::Pchip => c.frozen_at(&[values]),
                _ => c,
            };
            let v: Vec<f64> = points.iter().filter(|p| p.0 != base).map(|p| p.1).collect();
            c.eval(&v, x)
        }
    };
    eprintln!(
        "binder {}, orientation {}",
        pm.complexity.binder_shape.describe(),
        pm.complexity.orientation_shape.describe()
    );
    let truth = |s: &Setting| {
        let m = MATERIALS.iter().position(|x| *x == s.material).unwrap();
        let b = pm.complexity.binder_shape;
        let o = pm.complexity.orientation_shape;
        amp[m]
            * joined(&binder[m], 15.0, b, s.binder_entry_pct)
            * joined(&orient, 0.0, o, s.orientation_deg)
            * s.scale.powf(0.6)
    };
    for s in probe_settings(200, seed) {
        let p = pm.predict(&s).unwrap();
        let t = truth(&s);
        assert!(
            (p.value - t).abs() < 1e-6 * t.abs().max(0.01),
            "seed {seed}: {s:?}: {} vs {t}",
            p.value
        );
    }
}

#[test]
fn the_model_file_does_not_depend_on_the_thread_count() {
    let seed = 43;
    let trends: Vec<_> = trends()
        .into_iter()
        .filter(|t| t.effect == "curling")
        .collect();
    let study = generate(&Design::sample(), &trends, seed);
    let with = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        let m = pool.install(|| regress(&study)).unwrap();
        serde_json::to_string(&m).unwrap()
    };
    assert!(
        with(1) == with(3),
        "seed {seed}: MODEL.json differs between 1 and 3 threads"
    );
}

#[test]
fn a_model_file_with_a_pchip_curve_reads_back_and_predicts_the_same() {
    let seed = 44;
    let trends: Vec<_> = trends()
        .into_iter()
        .filter(|t| t.effect == "curling")
        .collect();
    let mut model = regress(&generate(&Design::sample(), &trends, seed)).unwrap();
    // the first model's orientation curve made a PCHIP, frozen at its fitted knot values
    let pm = &mut model.models[0];
    let off = pm.structure.offsets();
    let groups = pm.structure.groups(pm.structure.per_material_orientation);
    let c = pm.structure.orientation.clone().unwrap();
    let pchip = KnotCurve {
        shape: CurveShape::Pchip,
        ..c.clone()
    };
    let values: Vec<Vec<f64>> = (0..groups)
        .map(|g| {
            let o = off.orientation + g * off.n_orientation;
            c.knot_values(&pm.theta[o..o + off.n_orientation])
        })
        .collect();
    pm.structure.orientation = Some(pchip.frozen_at(&values));
    pm.complexity.orientation_shape = CurveShape::Pchip;
    pm.validate().unwrap();
    let probes = probe_settings(40, seed);
    let before: Vec<f64> = probes
        .iter()
        .map(|s| model.models[0].predict(s).unwrap().value)
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("MODEL.json");
    model.write(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"pchip\"") && text.contains("\"frozen\""));
    let back = ModelFile::read(&path).unwrap();
    assert_eq!(back.models[0].structure, model.models[0].structure);
    for (s, want) in probes.iter().zip(&before) {
        assert_eq!(back.models[0].predict(s).unwrap().value, *want, "{s:?}");
    }
    // a PCHIP without its frozen weights, or a line with some, does not read
    let mut bad = model.models[0].clone();
    bad.structure.orientation.as_mut().unwrap().frozen.clear();
    assert!(bad.validate().unwrap_err().contains("frozen slope weights"));
    let mut bad = model.models[0].clone();
    bad.structure.orientation.as_mut().unwrap().shape = CurveShape::Linear;
    assert!(bad.validate().is_err());
}
