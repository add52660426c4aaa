//! Unit tests of compensation: refinement against dense oracles, the two maps, recipe
//! planning and the predicted loop.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::predict::sub_centroids;
use super::*;
use crate::geometry::Cuboid;
use crate::model::effects::{effect_by_name, EffectInstance};
use crate::model::fitfile::{EffectRecord, FitFile};

/// A closed, outward-oriented box of 12 triangles (as a CAD system exports it).
fn box_mesh(min: [f64; 3], max: [f64; 3]) -> TriMesh {
    TriMesh::cuboid(&Cuboid::new(min, max).unwrap())
}

fn curl_shrink_recipe(factor: f64) -> Recipe {
    let c = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
    let curl = EffectInstance::new(
        effect_by_name("curling").unwrap(),
        c,
        vec![27.5, 0.42, 0.24],
    )
    .unwrap();
    let shrink = EffectInstance::new(
        effect_by_name("shrinkage").unwrap(),
        c,
        vec![0.0034, 0.0038, 0.0052],
    )
    .unwrap();
    let mut r = Recipe::new(vec![curl, shrink]);
    for it in &mut r.items {
        it.factor = factor;
    }
    r
}

#[test]
fn invert_is_undone_by_the_forward_model_and_negate_subtracts() {
    let seed = 11;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let forward = curl_shrink_recipe(1.0);
    let inv = CompensationMap::new(&forward, Method::Invert);
    let neg = CompensationMap::new(&forward, Method::Negate);
    let scaled = curl_shrink_recipe(2.2);
    let inv_scaled = CompensationMap::new(&scaled, Method::Invert);
    for _ in 0..2000 {
        let x = Point3::new(
            rng.random_range(0.0..95.0),
            rng.random_range(0.0..20.0),
            rng.random_range(0.0..8.0),
        );
        let y = inv.compensate_point(&x).unwrap();
        assert!((forward.map(&y) - x).norm() < 1e-8, "seed {seed}: {x}");
        let y = inv_scaled.compensate_point(&x).unwrap();
        assert!((scaled.map(&y) - x).norm() < 1e-8, "seed {seed}: {x}");
        let y = neg.compensate_point(&x).unwrap();
        assert_eq!(y, x - forward.displacement(&x));
        // negate leaves the second-order residual −J u (small against u)
        let residual = (forward.map(&y) - x).norm();
        assert!(
            residual <= 0.05 * forward.displacement(&x).norm() + 1e-12,
            "seed {seed}: {x}"
        );
    }
}

#[test]
fn factor_zero_gives_back_the_input_geometry() {
    let cad = box_mesh([0.0; 3], [95.0, 20.0, 8.0]);
    for method in [Method::Invert, Method::Negate] {
        let c = compensate(
            &cad,
            &curl_shrink_recipe(0.0),
            &CompensateOptions {
                method,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(c.mesh, cad, "{method}");
        assert_eq!(c.stats.output_triangles, 12);
    }
}

#[test]
fn sample_spacing_is_half_the_shortest_knot_span() {
    // curling on 95×20×8 with d = 27.5: spans 27.5, 40, 27.5 (X), 20 (Y), 8 (Z)
    assert_eq!(sample_spacing(&curl_shrink_recipe(1.0)), 4.0);
    assert_eq!(sample_spacing(&Recipe::default()), f64::INFINITY);
}

#[test]
fn sub_centroids_split_a_triangle_into_equal_parts() {
    for n in 1..7 {
        let w: Vec<[f64; 3]> = sub_centroids(n).collect();
        assert_eq!(w.len(), n * n);
        let mut mean = [0.0; 3];
        for wi in &w {
            assert!((wi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert!(wi.iter().all(|v| *v > 0.0));
            for k in 0..3 {
                mean[k] += wi[k] / (n * n) as f64;
            }
        }
        // equal parts: their centroids average to the triangle's centroid
        for m in mean {
            assert!((m - 1.0 / 3.0).abs() < 1e-12, "n = {n}: {mean:?}");
        }
    }
}

#[test]
fn factor_lists_parse_and_bad_entries_say_which() {
    let f = parse_factor_list("curling=2.2, blocked_shrinkage=0.7").unwrap();
    assert_eq!(f.get("curling"), Some(&2.2));
    assert_eq!(f.get("blocked_shrinkage"), Some(&0.7));
    for (text, needle) in [
        ("curling", "entry 1"),
        ("curling=2,trapezoid=x", "entry 2"),
        ("warp=1", "names no effect"),
        ("curling=-1", "non-negative"),
        ("curling=1,curling=2", "repeats"),
        ("curling=inf", "finite"),
    ] {
        let e = parse_factor_list(text).unwrap_err().to_string();
        assert!(e.contains(needle), "{text}: {e}");
    }
}

fn record(effect: &str, region: Cuboid, params: &[(&str, Option<f64>)]) -> EffectRecord {
    let inst = EffectInstance::new(
        effect_by_name(effect).unwrap(),
        region,
        effect_by_name(effect).unwrap().example(&region),
    )
    .unwrap();
    let mut r = EffectRecord::from_instance(&inst);
    for (k, v) in params {
        r.params.insert(k.to_string(), *v);
    }
    r
}

#[test]
fn a_plan_applies_factors_drops_and_reports_what_it_leaves_out() {
    let c = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
    let mut curl = record("curling", c, &[("h1", None), ("h2", Some(0.3))]);
    curl.reasons
        .insert("h1".into(), "the down skin was not scanned".into());
    let trap = record("trapezoid", c, &[("h", None)]);
    let mut shrink = record("shrinkage", c, &[]);
    shrink.factor = Some(1.5);
    let a = (
        std::path::PathBuf::from("a.json"),
        FitFile::new(vec![curl, trap]),
    );
    let b = (
        std::path::PathBuf::from("b.json"),
        FitFile::new(vec![shrink]),
    );
    let fits = vec![a, b];
    let mut o = PlanOptions::default();
    o.factors.insert("curling".into(), 2.2);
    let p = plan(&fits, &o).unwrap();
    // curling (h1 zeroed) at 2.2, trapezoid left out (break-point unknown), shrinkage at 1.5
    assert_eq!(p.compensation.items.len(), 2);
    assert_eq!(p.compensation.items[0].factor, 2.2);
    assert_eq!(p.compensation.items[0].instance.params()[1], 0.0);
    assert_eq!(p.compensation.items[1].factor, 1.5);
    assert!(p.forward.items.iter().all(|it| it.factor == 1.0));
    let h1 = p
        .uncompensated
        .iter()
        .find(|u| u.param.as_deref() == Some("h1"))
        .unwrap();
    assert_eq!(h1.reason, "the down skin was not scanned");
    assert!(p
        .uncompensated
        .iter()
        .any(|u| u.effect == "trapezoid" && u.param.is_none()));
    // dropping keeps the effect in the forward model (the print still warps so)
    o.drop.push("shrinkage".into());
    let p = plan(&fits, &o).unwrap();
    assert_eq!(p.compensation.items.len(), 1);
    assert_eq!(p.forward.items.len(), 2);
    assert!(
        !p.effects
            .iter()
            .find(|e| e.effect == "shrinkage")
            .unwrap()
            .compensated
    );
    // names must be known and fitted
    let mut bad = PlanOptions::default();
    bad.factors.insert("pincushion".into(), 1.0);
    let e = plan(&fits, &bad).unwrap_err().to_string();
    assert!(e.contains("no fit contains the effect 'pincushion'"), "{e}");
    let bad = PlanOptions {
        drop: vec!["warp".into()],
        ..Default::default()
    };
    assert!(plan(&fits, &bad)
        .unwrap_err()
        .to_string()
        .contains("unknown effect"));
}

#[test]
fn the_predicted_loop_of_invert_is_near_zero_and_before_matches_the_field() {
    let cad = box_mesh([0.0; 3], [95.0, 20.0, 8.0]);
    let forward = curl_shrink_recipe(1.0);
    let c = compensate(&cad, &forward, &CompensateOptions::default()).unwrap();
    let p = predict(&cad, &c, &forward, &PredictOptions::default()).unwrap();
    // material-point deviation before is |u|, largest at a bottom corner (vertex)
    let corner = cad
        .vertices()
        .iter()
        .map(|v| forward.displacement(v).norm())
        .fold(0.0, f64::max);
    assert!((p.before.material.max - corner).abs() < 1e-12);
    assert!(p.before.surface.max > 0.2, "{:?}", p.before);
    // invert with f = 1: exact at the vertices, chordal error in between
    assert!(p.after.surface.max <= 0.0075, "{:?}", p.after);
    let (rms_ratio, max_ratio) = p.ratios();
    assert!(
        rms_ratio < 0.05 && max_ratio < 0.05,
        "{rms_ratio} {max_ratio}"
    );
    assert_eq!(p.profile.len(), 120);
    assert_eq!(
        p.profile.iter().map(|b| b.samples).sum::<usize>(),
        p.samples
    );
    // the curl is at the ends: uncompensated, the middle slab deviates only by the
    // shrinkage there, largest on the side faces (inward by sy · W/2)
    let mid = &p.profile[60];
    assert!((mid.before_max - 0.0038 * 10.0).abs() < 1e-9, "{mid:?}");
}
