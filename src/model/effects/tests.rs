//! Oracle tests of the effect models: the paper's control-point counts, the closed forms of
//! EFFECTS.md against the B-spline evaluation, analytic parameter derivatives against
//! finite differences, and parameter validation.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bar() -> Cuboid {
    Cuboid::new([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap()
}

fn cuboid_for(name: &str) -> Cuboid {
    match name {
        "pincushion" => Cuboid::new([-5.0, 2.0, 1.0], [45.0, 52.0, 51.0]).unwrap(),
        "blocked_shrinkage" => Cuboid::new([10.0, -4.0, 0.0], [70.0, 20.0, 10.0]).unwrap(),
        "trapezoid" => Cuboid::new([0.0, 0.0, 0.0], [100.0, 20.0, 10.0]).unwrap(),
        _ => bar(),
    }
}

/// Random valid parameters for an effect on a cuboid.
fn random_params(e: &dyn Effect, c: &Cuboid, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let [l, w, h] = c.extent();
    match e.name() {
        "curling" => vec![
            rng.random_range(2.0..l / 2.0 - 1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ],
        "trapezoid" => {
            let hh = rng.random_range(1.0..h.min(l / 2.0) - 0.5);
            vec![rng.random_range(0.05..hh * 0.9), hh]
        }
        "blocked_shrinkage" => {
            let d1 = rng.random_range(1.0..l / 5.0);
            let d2 = rng.random_range(1.0..l / 2.0 - d1 - 1.0);
            vec![
                rng.random_range(-0.5..0.5),
                d1,
                d2,
                rng.random_range(0.1..0.9),
            ]
        }
        "pincushion" => {
            let m = l.min(w).min(h);
            let mut t = vec![rng.random_range(1.0..m / 2.0 - 1.0)];
            t.extend((0..6).map(|_| rng.random_range(-0.5..0.5)));
            t
        }
        "shrinkage" => (0..3).map(|_| rng.random_range(-0.01..0.01)).collect(),
        other => panic!("no generator for {other}"),
    }
}

fn random_point(c: &Cuboid, rng: &mut ChaCha8Rng) -> Point3 {
    Point3::new(
        rng.random_range(c.min[0]..=c.max[0]),
        rng.random_range(c.min[1]..=c.max[1]),
        rng.random_range(c.min[2]..=c.max[2]),
    )
}

#[test]
fn control_point_counts_are_the_papers() {
    let expected = [
        ("curling", 20),
        ("trapezoid", 40),
        ("blocked_shrinkage", 44),
        ("pincushion", 125),
        ("shrinkage", 8),
    ];
    for (name, n) in expected {
        let e = effect_by_name(name).unwrap();
        let c = cuboid_for(name);
        let inst = EffectInstance::new(e, c, e.example(&c)).unwrap();
        assert_eq!(inst.ffd().control_point_count(), n, "{name}");
        assert_eq!(e.control_point_count(), n, "{name}");
    }
}

#[test]
fn closed_forms_match_the_bspline_evaluation() {
    let seed = 21;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for e in catalogue() {
        let c = cuboid_for(e.name());
        for _ in 0..20 {
            let t = random_params(e, &c, &mut rng);
            let inst = EffectInstance::new(e, c, t.clone()).unwrap();
            for _ in 0..500 {
                // include points outside the cuboid but within the margin (clamped)
                let p = random_point(&c.grown(1.5), &mut rng);
                let a = inst.displacement(&p);
                let b = inst.closed_form(&p).unwrap();
                assert!(
                    (a - b).norm() < 1e-12,
                    "seed {seed} {} {t:?} at {p}: {a} vs {b}",
                    e.name()
                );
            }
        }
    }
}

#[test]
fn identity_when_amplitudes_are_zero_and_no_effect_beyond_the_margin() {
    let c = bar();
    let inst = EffectInstance::new(&Curling, c, vec![20.0, 0.0, 0.0]).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for _ in 0..1000 {
        let p = random_point(&c, &mut rng);
        assert_eq!(inst.map(&p), p);
    }
    let inst = EffectInstance::new(&Curling, c, vec![20.0, 1.0, 1.0]).unwrap();
    assert_eq!(
        inst.displacement(&Point3::new(-2.5, 10.0, 0.0)),
        Vector3::zeros()
    );
    assert!(inst.displacement(&Point3::new(-1.5, 10.0, 0.0)).z > 0.99);
}

#[test]
fn documented_values_hold() {
    // curling: the down-skin edge at the ends rises by h1, the top edge by h2
    let c = bar();
    let cu = EffectInstance::new(&Curling, c, vec![27.5, 0.42, 0.24]).unwrap();
    assert!((cu.displacement(&Point3::new(0.0, 5.0, 0.0)).z - 0.42).abs() < 1e-14);
    assert!((cu.displacement(&Point3::new(95.0, 5.0, 8.0)).z - 0.24).abs() < 1e-14);
    assert_eq!(cu.displacement(&Point3::new(47.5, 5.0, 0.0)).z, 0.0);
    // trapezoid: the X end faces move inward by b at the down skin, by b/4 at h/2, 0 at h
    let c = cuboid_for("trapezoid");
    let tr = EffectInstance::new(&Trapezoid, c, vec![0.4, 6.0]).unwrap();
    assert!((tr.displacement(&Point3::new(0.0, 3.0, 0.0)).x - 0.4).abs() < 1e-14);
    assert!((tr.displacement(&Point3::new(100.0, 3.0, 0.0)).x + 0.4).abs() < 1e-14);
    assert!((tr.displacement(&Point3::new(0.0, 3.0, 3.0)).x - 0.1).abs() < 1e-14);
    assert!(tr.displacement(&Point3::new(0.0, 3.0, 6.0)).x.abs() < 1e-15);
    // blocked shrinkage: both long walls bulge outward by h in the middle
    let c = cuboid_for("blocked_shrinkage");
    let bl = EffectInstance::new(&BlockedShrinkage, c, vec![0.3, 7.0, 15.0, 0.4]).unwrap();
    assert!((bl.displacement(&Point3::new(40.0, -4.0, 5.0)).y + 0.3).abs() < 1e-14);
    assert!((bl.displacement(&Point3::new(40.0, 20.0, 5.0)).y - 0.3).abs() < 1e-14);
    // pincushion: the middle of each face sinks inward by its t
    let c = cuboid_for("pincushion");
    let pc = EffectInstance::new(&Pincushion, c, vec![10.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]).unwrap();
    let m = c.center();
    let faces = [
        (Point3::new(c.min[0], m.y, m.z), Vector3::new(0.1, 0.0, 0.0)),
        (
            Point3::new(c.max[0], m.y, m.z),
            Vector3::new(-0.2, 0.0, 0.0),
        ),
        (Point3::new(m.x, c.min[1], m.z), Vector3::new(0.0, 0.3, 0.0)),
        (
            Point3::new(m.x, c.max[1], m.z),
            Vector3::new(0.0, -0.4, 0.0),
        ),
        (Point3::new(m.x, m.y, c.min[2]), Vector3::new(0.0, 0.0, 0.5)),
        (
            Point3::new(m.x, m.y, c.max[2]),
            Vector3::new(0.0, 0.0, -0.6),
        ),
    ];
    for (p, u) in faces {
        assert!((pc.displacement(&p) - u).norm() < 1e-14, "{p}");
    }
    assert!(pc.displacement(&c.corners()[0]).norm() < 1e-15);
    // shrinkage: u = −s ⊙ (x − c)
    let c = bar();
    let sh = EffectInstance::new(&Shrinkage, c, vec![0.01, 0.02, 0.03]).unwrap();
    let u = sh.displacement(&Point3::new(95.0, 0.0, 8.0));
    assert!((u - Vector3::new(-0.475, 0.2, -0.12)).norm() < 1e-14);
}

#[test]
fn parameter_derivatives_match_finite_differences() {
    let seed = 23;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for e in catalogue() {
        let c = cuboid_for(e.name());
        for _ in 0..10 {
            let t = random_params(e, &c, &mut rng);
            let inst = EffectInstance::new(e, c, t.clone()).unwrap();
            let mut rates = vec![Vector3::zeros(); t.len()];
            for _ in 0..100 {
                let p = random_point(&c.grown(1.0), &mut rng);
                let u = inst.displacement_and_rates(&p, &mut rates);
                assert!((u - inst.displacement(&p)).norm() < 1e-14);
                for m in 0..t.len() {
                    let h = 1e-6 * (1.0 + t[m].abs());
                    let mut tp = t.clone();
                    let mut tm = t.clone();
                    tp[m] += h;
                    tm[m] -= h;
                    let (Ok(ip), Ok(im)) = (inst.with_params(tp), inst.with_params(tm)) else {
                        continue;
                    };
                    let fd = (ip.displacement(&p) - im.displacement(&p)) / (2.0 * h);
                    // near a knot the derivative of an order-2 basis jumps; skip those abscissae
                    let near_knot = (0..3).any(|a| {
                        let q = [p.x, p.y, p.z][a];
                        inst.ffd().bases()[a]
                            .knots()
                            .iter()
                            .any(|k| (k - q).abs() < 1e-4)
                    });
                    if near_knot {
                        continue;
                    }
                    let tol = 1e-6 * (1.0 + fd.norm());
                    assert!(
                        (fd - rates[m]).norm() < tol,
                        "seed {seed} {} param {} at {p} θ={t:?}: fd {fd} vs {}",
                        e.name(),
                        e.params()[m].name,
                        rates[m]
                    );
                }
            }
        }
    }
}

#[test]
fn invalid_parameters_are_rejected_with_name_and_range() {
    let c = bar();
    let err = EffectInstance::new(&Curling, c, vec![50.0, 0.1, 0.1])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("curling") && err.contains(" d ") && err.contains("(0, 47.5)"),
        "{err}"
    );
    let err = EffectInstance::new(&Curling, c, vec![f64::NAN, 0.1, 0.1])
        .unwrap_err()
        .to_string();
    assert!(err.contains(" d "), "{err}");
    let err = EffectInstance::new(&Curling, c, vec![10.0, f64::INFINITY, 0.1])
        .unwrap_err()
        .to_string();
    assert!(err.contains("h1"), "{err}");
    let err = EffectInstance::new(&Trapezoid, c, vec![3.0, 2.0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("b < h"), "{err}");
    let err = EffectInstance::new(&Trapezoid, c, vec![0.3, 9.0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("param") && err.contains(" h "), "{err}");
    let err = EffectInstance::new(&BlockedShrinkage, c, vec![0.3, 20.0, 30.0, 0.5])
        .unwrap_err()
        .to_string();
    assert!(err.contains("d1 + d2 < L/2"), "{err}");
    let err = EffectInstance::new(&BlockedShrinkage, c, vec![0.3, 10.0, 20.0, 1.0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("lambda") && err.contains("(0, 1)"), "{err}");
    let err = EffectInstance::new(&Pincushion, c, vec![4.5, 0., 0., 0., 0., 0., 0.])
        .unwrap_err()
        .to_string();
    assert!(err.contains(" b ") && err.contains("(0, 4)"), "{err}");
    let err = EffectInstance::new(&Shrinkage, c, vec![0.1, 0.1])
        .unwrap_err()
        .to_string();
    assert!(err.contains("expected 3"), "{err}");
    assert!(effect_by_name("warp").is_err());
}

#[test]
fn turned_frame_moves_the_y_faces() {
    let c = Cuboid::new([0.0, 0.0, 0.0], [40.0, 30.0, 10.0]).unwrap();
    let tr =
        EffectInstance::with_frame(&Trapezoid, c, Frame::TurnedZ90, 2.0, vec![0.4, 6.0]).unwrap();
    // the y0 face moves inward (+Y) by b at the down skin, the y1 face by −b
    let u0 = tr.displacement(&Point3::new(20.0, 0.0, 0.0));
    let u1 = tr.displacement(&Point3::new(20.0, 30.0, 0.0));
    assert!((u0 - Vector3::new(0.0, 0.4, 0.0)).norm() < 1e-14, "{u0}");
    assert!((u1 - Vector3::new(0.0, -0.4, 0.0)).norm() < 1e-14, "{u1}");
    // Jacobian in the CAD frame against finite differences
    let p = Point3::new(3.0, 2.0, 1.0);
    let j = tr.displacement_jacobian(&p);
    for a in 0..3 {
        let mut pp = p;
        let mut pm = p;
        pp[a] += 1e-6;
        pm[a] -= 1e-6;
        let fd = (tr.displacement(&pp) - tr.displacement(&pm)) / 2e-6;
        assert!((fd - j.column(a)).norm() < 1e-6);
    }
    let closed = tr.closed_form(&p).unwrap();
    assert!((closed - tr.displacement(&p)).norm() < 1e-13);
}

/// The unrolled rate kernels (every effect's orders are dispatched) against the general
/// triangular path, in both frames, inside the cuboid and in its margin.
#[test]
fn fixed_order_rates_match_the_general_path() {
    let seed = 77;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for e in catalogue() {
        let c = cuboid_for(e.name());
        for frame in [Frame::Cad, Frame::TurnedZ90] {
            for _ in 0..5 {
                let params = random_params(e, &c, &mut rng);
                let Ok(inst) = EffectInstance::with_frame(e, c, frame, 0.5, params) else {
                    continue; // the turned frame swaps L and W: some draws are invalid there
                };
                let n = inst.params().len();
                let (mut fast, mut general) =
                    (vec![Vector3::zeros(); n], vec![Vector3::zeros(); n]);
                for _ in 0..200 {
                    let p = random_point(&c.grown(0.4), &mut rng);
                    let u = inst.displacement_and_rates(&p, &mut fast);
                    let q = inst.frame.to_local(&p);
                    let u0 = inst.rates_any_order(&q, &mut general);
                    let u0 = if inst.applies_at(&p) {
                        u0
                    } else {
                        Vector3::zeros()
                    };
                    assert!(
                        (u - u0).norm() < 1e-13,
                        "seed {seed} {} {frame:?} p={p}: u {u} vs {u0}",
                        e.name()
                    );
                    if !inst.applies_at(&p) {
                        continue;
                    }
                    for m in 0..n {
                        assert!(
                            (fast[m] - general[m]).norm() < 1e-11 * (1.0 + general[m].norm()),
                            "seed {seed} {} {frame:?} p={p} param {m}: {} vs {}",
                            e.name(),
                            fast[m],
                            general[m]
                        );
                    }
                }
            }
        }
    }
}

/// The fit's start values: valid on the sample shapes, no warpage (zero heights and strains,
/// the trapezoid's `b` aside, which must stay positive); every grid point valid; the
/// examples are valid and warp the way parts do (positive physical sign); a clamped start
/// and a frozen amplitude stay valid.
#[test]
fn start_values_grids_and_signs() {
    let shapes = [
        Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap(),
        Cuboid::new([0.0; 3], [60.0, 30.0, 20.0]).unwrap(),
        Cuboid::new([0.0; 3], [40.0, 40.0, 40.0]).unwrap(),
        Cuboid::new([-10.0, 5.0, 1.0], [110.0, 45.0, 6.0]).unwrap(),
    ];
    for c in &shapes {
        for e in catalogue() {
            let start = e.start(c);
            validate_params(e, c, &start).unwrap_or_else(|err| panic!("{}: {err}", e.name()));
            for (v, spec) in start.iter().zip(e.params()) {
                let flat = matches!(spec.kind, ParamKind::Amplitude | ParamKind::Strain);
                if flat && e.name() != "trapezoid" {
                    assert_eq!(*v, 0.0, "{}.{}", e.name(), spec.name);
                }
            }
            let grid = e.start_grid(c, &start);
            assert!(!grid.is_empty());
            for g in &grid {
                validate_params(e, c, g).unwrap_or_else(|err| panic!("{} {g:?}: {err}", e.name()));
            }
            let ex = e.example(c);
            validate_params(e, c, &ex).unwrap();
            assert!(e.plausibility(&ex) > 0.0, "{}", e.name());
            let mut clamped = ex.clone();
            e.clamp_start(&mut clamped);
            validate_params(e, c, &clamped).unwrap();
            for (m, spec) in e.params().iter().enumerate() {
                if spec.kind == ParamKind::Amplitude {
                    let mut frozen = ex.clone();
                    frozen[m] = e.frozen_amplitude(&ex, m);
                    validate_params(e, c, &frozen)
                        .unwrap_or_else(|err| panic!("{}.{}: {err}", e.name(), spec.name));
                }
            }
        }
    }
}
