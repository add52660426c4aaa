//! Oracle tests of the regression: studies generated from known trends ([`super::synth`]),
//! predictions judged at settings the study does not contain.

use super::model::RELATIVE_FLOOR;
use super::synth::{generate, probe_settings, trends, Design, MATERIALS};
use super::*;

/// Relative error with the floor of [`RELATIVE_FLOOR`] × the material's true base value.
fn rel_err(pred: f64, truth: f64, base: f64) -> f64 {
    (pred - truth).abs() / truth.abs().max(RELATIVE_FLOOR * base.abs())
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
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
        }
        covered += cov_param;
        n += probes.len();
        let mut ep = e_param.clone();
        eprintln!(
            "{}.{}: median {:.2} %, p90 {:.2} %, max {:.2} %, coverage {:.1} %",
            t.effect,
            t.param,
            100.0 * quantile(&mut ep, 0.5),
            100.0 * quantile(&mut ep, 0.9),
            100.0 * quantile(&mut ep, 1.0),
            100.0 * cov_param as f64 / probes.len() as f64
        );
        errs.extend(e_param);
    }
    let med = quantile(&mut errs, 0.5);
    let p90 = quantile(&mut errs, 0.9);
    let coverage = covered as f64 / n as f64;
    eprintln!(
        "all: median {:.2} %, p90 {:.2} %, coverage {:.1} % ({n} predictions)",
        100.0 * med,
        100.0 * p90,
        100.0 * coverage
    );
    assert!(med <= 0.06, "seed {seed}: median relative error {med}");
    assert!(p90 <= 0.15, "seed {seed}: 90th percentile {p90}");
    assert!(coverage >= 0.80, "seed {seed}: coverage {coverage}");
}

