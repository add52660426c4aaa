//! A scan that sees a thin band of a tall part (issue 21, item 6): a structured-light scan of
//! a 152 mm tall machined part that sees 7 mm of its height. The fit must keep the good pose
//! it starts from, say that the band cannot show the shrinkage along the height (`sz` trades
//! with a shift along Z over the points seen: `null` with that reason, decided before the
//! solve), fit what it can show, and write the fit file even when the residual is far above
//! the scanner's noise (the lack-of-fit stage then says so, with its share).
//!
//! The parts are made here: a block 80 × 50 × 152 mm and a turned shaft (Ø 60 mm below a
//! shoulder at z = 100 mm, Ø 50 mm above), both with 1 mm chamfers. The scans are sampled
//! from the warped surface by area (a fused structured-light scan: every face that looks up
//! or sideways), the points of a 7 mm band kept, noise along the normal, outliers, and
//! optionally a scanner's smooth calibration error; then moved into a random scanner frame.

mod common;

use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};
use warpfit::fit::fitting::{fit, Fit, FitOptions, View};
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Isometry3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::warped_mesh;

/// A closed solid of revolution-like rings: `rings` are (z, inset) from the bottom up, each
/// the outline `outline(inset)` (counter-clockwise) at height z; the bottom and top rings are
/// capped by fans about their centre.
fn ring_stack(rings: &[(f64, f64)], outline: &dyn Fn(f64) -> Vec<[f64; 2]>) -> TriMesh {
    // rings of equal inset more than 10 mm apart get rings between them, so that no face is
    // long (the simulator refines every triangle as often as the longest needs)
    let mut fine: Vec<(f64, f64)> = vec![rings[0]];
    for w in rings.windows(2) {
        let (a, b) = (w[0], w[1]);
        let steps = if a.1 == b.1 {
            ((b.0 - a.0) / 10.0).ceil().max(1.0) as usize
        } else {
            1
        };
        for s in 1..=steps {
            fine.push((a.0 + (b.0 - a.0) * s as f64 / steps as f64, b.1));
        }
    }
    let rings = &fine[..];
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    let n = outline(rings[0].1).len() as u32;
    for (z, inset) in rings {
        let o = outline(*inset);
        assert_eq!(o.len() as u32, n);
        vertices.extend(o.iter().map(|p| Point3::new(p[0], p[1], *z)));
    }
    for k in 0..rings.len() as u32 - 1 {
        for j in 0..n {
            let (a, b) = (k * n + j, k * n + (j + 1) % n);
            let (c, d) = (b + n, a + n);
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    let centre = |k: usize| {
        let o = outline(rings[k].1);
        let (sx, sy) = o.iter().fold((0.0, 0.0), |s, p| (s.0 + p[0], s.1 + p[1]));
        Point3::new(sx / o.len() as f64, sy / o.len() as f64, rings[k].0)
    };
    let last = rings.len() - 1;
    let (bottom, top) = (vertices.len() as u32, vertices.len() as u32 + 1);
    vertices.push(centre(0));
    vertices.push(centre(last));
    let l = last as u32 * n;
    for j in 0..n {
        triangles.push([(j + 1) % n, j, bottom]);
        triangles.push([l + j, l + (j + 1) % n, top]);
    }
    let mesh = TriMesh::new(vertices, triangles).unwrap();
    assert!(mesh.is_closed() && mesh.signed_volume() > 0.0);
    mesh
}

/// The block: 80 × 50 × 152 mm, a 1 mm chamfer round the top (the bottom's edges sharp, so
/// that its top band cannot pass for its bottom turned over).
fn block() -> TriMesh {
    let rect = |i: f64| {
        let (a, b) = (40.0 - i, 25.0 - i);
        vec![[a, -b], [a, b], [-a, b], [-a, -b]]
    };
    ring_stack(&[(0.0, 0.0), (151.0, 0.0), (152.0, 1.0)], &rect)
}

/// The turned shaft: Ø 60 mm up to a shoulder at z = 100 mm, Ø 50 mm above it to 152 mm;
/// 1 mm chamfers at both ends and 0.5 mm at the shoulder's edge; 120 facets round.
fn shaft() -> TriMesh {
    let circle = |r: f64| {
        (0..120)
            .map(|j| {
                let t = std::f64::consts::TAU * j as f64 / 120.0;
                [r * t.cos(), r * t.sin()]
            })
            .collect::<Vec<_>>()
    };
    // the inset is here the radius
    ring_stack(
        &[
            (0.0, 29.0),
            (1.0, 30.0),
            (99.5, 30.0),
            (100.0, 29.5),
            (100.0, 25.0),
            (151.0, 25.0),
            (152.0, 24.0),
        ],
        &circle,
    )
}

fn recipe(cad: &TriMesh, effects: &[(&str, Vec<f64>)]) -> Recipe {
    let bbox = cad.bounding_box();
    Recipe::new(
        effects
            .iter()
            .map(|(name, p)| EffectInstance::new(effect_by_name(name).unwrap(), bbox, p.clone()))
            .collect::<Result<_, _>>()
            .unwrap(),
    )
}

/// A smooth systematic error of amplitude `a` mm (as `tests/registration.rs`): what a
/// scanner's calibration leaves on a real scan.
fn bias(p: &Point3, a: f64) -> Vector3 {
    let tau = std::f64::consts::TAU;
    Vector3::new(
        (tau * p.y / 47.0 + 0.3).sin(),
        (tau * p.z / 53.0 + 1.1).sin(),
        (tau * p.x / 41.0 + 2.0).sin(),
    ) * (a / 3f64.sqrt())
}

/// How the band is scanned.
#[derive(Clone, Copy, Debug)]
struct Band {
    /// The band's heights (CAD frame), mm.
    z: [f64; 2],
    points: usize,
    noise: f64,
    bias: f64,
    outliers: f64,
    seed: u64,
    /// Longest edge of the warped surface the points are drawn from, mm (a linear field,
    /// shrinkage, is exact on any triangle).
    max_edge: f64,
}

/// The scan of `band` of `cad` warped by `truth`: its points in a random scanner frame and
/// the true `scan_to_cad`.
fn band_scan(cad: &TriMesh, truth: &Recipe, band: &Band) -> (Vec<Point3>, Isometry3) {
    let (_, warped) = warped_mesh(cad, truth, band.max_edge, 2_000_000).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(band.seed);
    // the triangles of the band that a fused structured-light scan sees (not the down skin),
    // drawn by area
    let tris: Vec<(usize, f64)> = (0..warped.triangles().len())
        .filter(|t| {
            let [a, b, c] = warped.triangle(*t);
            let zs = [a.z, b.z, c.z];
            let (lo, hi) = (
                zs.iter().cloned().fold(f64::MAX, f64::min),
                zs.iter().cloned().fold(f64::MIN, f64::max),
            );
            warped.normal(*t).z > -0.3 && hi >= band.z[0] && lo <= band.z[1]
        })
        .map(|t| (t, warped.area(t)))
        .collect();
    let total: f64 = tris.iter().map(|t| t.1).sum();
    let cumulative: Vec<f64> = tris
        .iter()
        .scan(0.0, |s, t| {
            *s += t.1 / total;
            Some(*s)
        })
        .collect();
    let normal = Normal::new(0.0, band.noise).unwrap();
    let mut points = Vec::with_capacity(band.points);
    let mut lo = Point3::new(f64::MAX, f64::MAX, f64::MAX);
    let mut hi = Point3::new(f64::MIN, f64::MIN, f64::MIN);
    while points.len() < band.points {
        let u: f64 = rng.random();
        let k = cumulative.partition_point(|c| *c < u).min(tris.len() - 1);
        let t = tris[k].0;
        let [a, b, c] = warped.triangle(t);
        let (mut s, mut r): (f64, f64) = (rng.random(), rng.random());
        if s + r > 1.0 {
            (s, r) = (1.0 - s, 1.0 - r);
        }
        let p = a + (b - a) * s + (c - a) * r;
        if p.z < band.z[0] || p.z > band.z[1] {
            continue;
        }
        let q = p + warped.normal(t) * normal.sample(&mut rng) + bias(&p, band.bias);
        for i in 0..3 {
            lo[i] = lo[i].min(q[i]);
            hi[i] = hi[i].max(q[i]);
        }
        points.push(q);
    }
    // outliers in the band's box grown by 3 mm
    let n_out = (band.outliers * band.points as f64) as usize;
    for _ in 0..n_out {
        let i = rng.random_range(0..points.len());
        points[i] = Point3::new(
            rng.random_range(lo.x - 3.0..hi.x + 3.0),
            rng.random_range(lo.y - 3.0..hi.y + 3.0),
            rng.random_range(lo.z - 3.0..hi.z + 3.0),
        );
    }
    let axis: [f64; 3] = UnitSphere.sample(&mut rng);
    let angle = rng.random_range(0.0..std::f64::consts::PI);
    let cad_to_scan = Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-300.0..300.0),
            rng.random_range(-300.0..300.0),
            rng.random_range(-300.0..300.0),
        ),
        UnitQuaternion::from_scaled_axis(Vector3::from(axis) * angle),
    );
    let scan = points.iter().map(|p| cad_to_scan * p).collect();
    (scan, cad_to_scan.inverse())
}

/// The largest distance (mm) at the corners of the band's box between two poses, allowing
/// the half turn about the part's vertical centre line (the block looks the same turned so,
/// and so do the effects fitted here).
fn band_error(cad: &TriMesh, z: [f64; 2], fitted: &Isometry3, truth: &Isometry3) -> f64 {
    let b = cad.bounding_box();
    let c = b.center();
    let err = |turned: bool| {
        let mut worst: f64 = 0.0;
        for i in 0..8 {
            let p = Point3::new(
                if i & 1 == 0 { b.min[0] } else { b.max[0] },
                if i & 2 == 0 { b.min[1] } else { b.max[1] },
                if i & 4 == 0 { z[0] } else { z[1] },
            );
            let mut q = truth * (fitted.inverse() * p);
            if turned {
                q = Point3::new(2.0 * c.x - q.x, 2.0 * c.y - q.y, q.z);
            }
            worst = worst.max((q - p).norm());
        }
        worst
    };
    err(false).min(err(true))
}

/// [`band_error`] for a body of revolution about the Z axis, whose turn about it no scan can
/// tell: the largest change of radius and height of the band's corners, and of the axis'
/// position at the band's ends.
fn band_error_about_z(cad: &TriMesh, z: [f64; 2], fitted: &Isometry3, truth: &Isometry3) -> f64 {
    let b = cad.bounding_box();
    let d = truth * fitted.inverse();
    let mut worst: f64 = 0.0;
    for i in 0..8 {
        let p = Point3::new(
            if i & 1 == 0 { b.min[0] } else { b.max[0] },
            if i & 2 == 0 { b.min[1] } else { b.max[1] },
            if i & 4 == 0 { z[0] } else { z[1] },
        );
        let q = d * p;
        let radial = q.coords.xy().norm() - p.coords.xy().norm();
        worst = worst.max(radial.hypot(q.z - p.z));
    }
    for h in z {
        let q = d * Point3::new(0.0, 0.0, h);
        worst = worst.max(q.coords.xy().norm());
    }
    worst
}

fn fit_band(cad: &TriMesh, scan: &[Point3], init: Option<Isometry3>, names: &[&str]) -> Fit {
    // RUST_LOG=warpfit::fit=debug shows the stages and the outer iterations
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    let views = vec![View {
        name: "band".into(),
        points: scan.to_vec(),
        weights: None,
        initial: init,
    }];
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    fit(cad, &views, &names, &FitOptions::default(), &NoProgress).unwrap_or_else(|e| panic!("{e}"))
}

/// The pose a registration that "places it right" hands over: the truth off by 0.15 mm and
/// 0.05° (seeded direction).
fn near(truth: &Isometry3, seed: u64) -> Isometry3 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let shift: [f64; 3] = UnitSphere.sample(&mut rng);
    let axis: [f64; 3] = UnitSphere.sample(&mut rng);
    let off = Isometry3::from_parts(
        Translation3::from(Vector3::from(shift) * 0.15),
        UnitQuaternion::from_scaled_axis(Vector3::from(axis) * 0.05f64.to_radians()),
    );
    off * truth
}

/// What one case planted and how the fit came out: a line for the failure message, and
/// whether every check held.
struct Outcome {
    line: String,
    ok: bool,
}

/// Fits `names` to the band scan of `cad` warped by `truth` (from a pose near the truth) and
/// checks: the pose kept (the band's corners within `pose_tol` mm; with `round`, up to a
/// turn about the part's axis), `sz` null with the reason that names the shift and the band, every
/// other parameter of `expect` within its tolerance or four standard errors, whichever is
/// larger (`None`: must be null).
fn check_band(
    cad: &TriMesh,
    truth: &[(&str, Vec<f64>)],
    band: &Band,
    names: &[&str],
    expect: &[(&str, &str, Option<f64>)],
    pose_tol: f64,
    round: bool,
) -> (Outcome, Fit) {
    let recipe = recipe(cad, truth);
    let (scan, to_cad) = band_scan(cad, &recipe, band);
    let f = fit_band(cad, &scan, Some(near(&to_cad, band.seed)), names);
    let e = if round {
        band_error_about_z(cad, band.z, &f.views[0].scan_to_cad, &to_cad)
    } else {
        band_error(cad, band.z, &f.views[0].scan_to_cad, &to_cad)
    };
    let inliers = f.n_inliers as f64 / f.n_points as f64;
    let mut ok = e <= pose_tol;
    let mut line = format!(
        "seed {} {band:?} {names:?}: band corners {e:.4} mm (≤ {pose_tol}), inliers {:.1} %, rms {:.4} (rigid {:.4}) mm;",
        band.seed,
        100.0 * inliers,
        f.rms,
        f.rms_rigid
    );
    let sz = param(&f, "shrinkage", "sz");
    let sz_ok =
        sz.1.is_some_and(|r| r.contains("a shift along Z") && r.contains("the scan sees only z"));
    if names.contains(&"shrinkage") {
        ok &= sz_ok;
        line.push_str(&format!(
            " sz {:?};",
            sz.1.map(|_| "null").unwrap_or("FITTED")
        ));
    }
    for (effect, name, want) in expect {
        let (value, reason, se) = param(&f, effect, name);
        let good = match want {
            None => reason.is_some(),
            Some(t) => {
                let kind = effect_by_name(effect)
                    .unwrap()
                    .params()
                    .iter()
                    .find(|s| s.name == *name)
                    .unwrap()
                    .kind;
                let tol = common::tolerance(effect, name, kind).max(4.0 * se.unwrap_or(0.0));
                reason.is_none() && (value - t).abs() <= tol
            }
        };
        ok &= good;
        line.push_str(&format!(
            " {effect}.{name} {} (truth {want:?}, se {se:.2e}){};",
            if reason.is_some() {
                "null".to_string()
            } else {
                format!("{value:.6}")
            },
            if good { "" } else { " <-- FAIL" },
            se = se.unwrap_or(f64::NAN)
        ));
    }
    (Outcome { line, ok }, f)
}

/// A fitted parameter: its value, its null reason and its standard error.
fn param<'a>(f: &'a Fit, effect: &str, name: &str) -> (f64, Option<&'a str>, Option<f64>) {
    let Some(fe) = f
        .effects
        .iter()
        .find(|e| e.instance.effect().name() == effect)
    else {
        return (f64::NAN, None, None);
    };
    let m = fe
        .instance
        .effect()
        .params()
        .iter()
        .position(|s| s.name == name)
        .unwrap();
    (
        fe.instance.params()[m],
        fe.null_reason[m].as_deref(),
        fe.std_error[m],
    )
}

fn report(outcomes: &[Outcome]) {
    let text: Vec<&str> = outcomes.iter().map(|o| o.line.as_str()).collect();
    println!("{}", text.join("\n"));
    assert!(outcomes.iter().all(|o| o.ok), "{}", text.join("\n"));
}

/// A band without warpage (the tall block's top 7 mm: top face, chamfer, sides) at noise
/// levels from 0.015 to 0.3 mm, shrinkage fitted from a pose near the truth: the pose is
/// kept, sz is null with its reason (decided before the solve), sx and sy near zero.
#[test]
fn a_band_without_warpage_keeps_its_pose_at_every_noise_level() {
    const SEED: u64 = 2110;
    let cad = block();
    let mut outcomes = Vec::new();
    for (k, noise) in [0.015, 0.1, 0.3].into_iter().enumerate() {
        let band = Band {
            z: [145.0, 152.5],
            points: 60_000,
            noise,
            bias: 0.0,
            outliers: 0.005,
            seed: SEED + k as u64,
            max_edge: 2.0,
        };
        let (o, _) = check_band(
            &cad,
            &[("shrinkage", vec![0.0, 0.0, 0.0])],
            &band,
            &["shrinkage"],
            &[
                ("shrinkage", "sx", Some(0.0)),
                ("shrinkage", "sy", Some(0.0)),
            ],
            0.02_f64.max(noise / 5.0),
            false,
        );
        outcomes.push(o);
    }
    report(&outcomes);
}

/// Bands with warpage, at 0.015 and 0.3 mm of noise: the block's top band shrunk (sx 0.4 %,
/// sy 0.6 %, sz their mean) and curled along X (d 20 mm, h2 0.3 mm on its top; h1, on the
/// down skin, unseen); the turned shaft's band across its shoulder (z 96.5…103.5 mm),
/// shrunk. The poses are kept, sz is null, the rest within tolerance.
#[test]
fn bands_with_warpage_keep_their_pose() {
    const SEED: u64 = 2120;
    let shrink = ("shrinkage", vec![0.004, 0.006, 0.005]);
    let mut outcomes = Vec::new();
    for (k, noise) in [0.015, 0.3].into_iter().enumerate() {
        let seed = SEED + 10 * k as u64;
        let top = Band {
            z: [145.0, 152.5],
            points: 60_000,
            noise,
            bias: 0.0,
            outliers: 0.005,
            seed,
            max_edge: 2.0,
        };
        let block = block();
        let (o, _) = check_band(
            &block,
            &[("curling", vec![20.0, 0.2, 0.3]), shrink.clone()],
            &top,
            &["curling", "shrinkage"],
            &[
                ("curling", "d", Some(20.0)),
                ("curling", "h1", None),
                ("curling", "h2", Some(0.3)),
                ("shrinkage", "sx", Some(0.004)),
                ("shrinkage", "sy", Some(0.006)),
            ],
            0.02_f64.max(noise / 5.0),
            false,
        );
        outcomes.push(o);
        let shoulder = Band {
            z: [96.5, 103.5],
            seed: seed + 1,
            max_edge: 4.0,
            ..top
        };
        let (o, _) = check_band(
            &shaft(),
            std::slice::from_ref(&shrink),
            &shoulder,
            &["shrinkage"],
            &[
                ("shrinkage", "sx", Some(0.004)),
                ("shrinkage", "sy", Some(0.006)),
            ],
            0.02_f64.max(noise / 5.0),
            true,
        );
        outcomes.push(o);
    }
    report(&outcomes);
}

/// The issue's scan: 204,162 points of the block's top band, a structured-light scanner's
/// noise (σ 0.03 mm) and calibration error (a smooth field of 0.5 mm, which leaves about
/// 0.2 mm RMS after a rigid registration), shrinkage fitted from a pose near the truth, then
/// shrinkage and freeform. The pose is kept, sz is null with its reason, sx and sy come out
/// within what the residual allows over the part's width (2 · RMS / width), and the lack of
/// fit says that the residual is far above the noise, with its share.
#[test]
fn the_issues_band_with_a_scanners_calibration_error() {
    let band = Band {
        z: [145.0, 152.5],
        points: 204_162,
        noise: 0.03,
        bias: 0.5,
        outliers: 0.005,
        seed: 2140,
        max_edge: 2.0,
    };
    let cad = block();
    let width = cad.bounding_box().extent();
    let truth = [("shrinkage", vec![0.0, 0.0, 0.0])];
    let mut outcomes = Vec::new();
    for names in [&["shrinkage"][..], &["shrinkage", "freeform"][..]] {
        let (mut o, f) = check_band(&cad, &truth, &band, names, &[], 0.25, false);
        let lof = f.check.lack_of_fit().expect("the lack of fit is assessed");
        let share = 1.0 - (lof.noise_mm / lof.rms_mm).powi(2);
        let sentence = f.check.summary();
        o.ok &= lof.far_above_noise
            && lof.rms_mm >= 2.0 * lof.noise_mm
            && (lof.beyond_noise_share - share).abs() < 1e-12
            && (lof.noise_mm - band.noise).abs() < 0.25 * band.noise
            && sentence.contains("× the noise")
            && sentence.contains(&format!("{:.0} % of it", 100.0 * share));
        for (k, name) in ["sx", "sy"].iter().enumerate() {
            let (v, reason, _) = param(&f, "shrinkage", name);
            let bound = 2.0 * f.rms / width[k];
            o.ok &= reason.is_none() && v.abs() <= bound;
            o.line
                .push_str(&format!(" {name} {v:.6} (|·| ≤ {bound:.6});"));
        }
        if names.contains(&"freeform") {
            let after = lof.after_freeform.as_ref().expect("the net's record");
            o.ok &= after.rms_mm < lof.rms_mm;
            o.line
                .push_str(&format!(" with the net {:.4} mm RMS;", after.rms_mm));
        }
        o.line.push_str(&format!("\n  {}", sentence.trim()));
        outcomes.push(o);
    }
    report(&outcomes);
}

/// The issue's commands on such a scan: `warpfit register`, then `warpfit fit --init` of that
/// registration with `--effects shrinkage` and with `shrinkage,freeform`: each writes its fit
/// file, with `sz` null and its reason, the lack of fit far above the noise, and says so.
#[test]
fn register_then_fit_from_it_writes_the_fit_file() {
    let band = Band {
        z: [145.0, 152.5],
        points: 100_000,
        noise: 0.03,
        bias: 0.5,
        outliers: 0.005,
        seed: 2150,
        max_edge: 2.0,
    };
    let cad = block();
    let (scan, to_cad) = band_scan(&cad, &recipe(&cad, &[("shrinkage", vec![0.0; 3])]), &band);
    let dir = tempfile::tempdir().unwrap();
    let (cad_path, scan_path) = (dir.path().join("block.stl"), dir.path().join("band.ply"));
    warpfit::io::stl::write_stl(&cad_path, &cad).unwrap();
    warpfit::io::ply::write_ply(&scan_path, &scan, true).unwrap();
    let (c, s) = (cad_path.to_str().unwrap(), scan_path.to_str().unwrap());
    let reg = dir.path().join("reg.json");
    common::ok(&[
        "register",
        "--cad",
        c,
        "--scan",
        s,
        "-o",
        reg.to_str().unwrap(),
    ]);
    let registered = FitFile::read(&reg)
        .unwrap()
        .registration
        .to_isometry()
        .unwrap();
    let e = band_error(&cad, band.z, &registered, &to_cad);
    assert!(
        e < 0.25,
        "seed {}: the registration is {e:.3} mm off",
        band.seed
    );
    for effects in ["shrinkage", "shrinkage,freeform"] {
        let out = dir
            .path()
            .join(format!("{}.json", effects.replace(',', "-")));
        let args = [
            "fit",
            "--cad",
            c,
            "--scan",
            s,
            "--init",
            reg.to_str().unwrap(),
            "--effects",
            effects,
            "--no-plots",
            "-o",
            out.to_str().unwrap(),
        ];
        let res = common::warpfit(&args);
        let (stdout, stderr) = (
            String::from_utf8_lossy(&res.stdout),
            String::from_utf8_lossy(&res.stderr),
        );
        assert!(
            res.status.success(),
            "seed {} {effects}: {stderr}",
            band.seed
        );
        let file = FitFile::read(&out).unwrap();
        let fitted = file.registration.to_isometry().unwrap();
        let e = band_error(&cad, band.z, &fitted, &to_cad);
        let shrink = &file.effects[0];
        let text: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let lof = &text["lack_of_fit"];
        let said = format!("{stdout}{stderr}");
        let ok = e < 0.25
            && shrink.params["sz"].is_none()
            && shrink.reasons["sz"].contains("a shift along Z")
            && shrink.params["sx"].is_some()
            && lof["far_above_noise"] == serde_json::json!(true)
            && lof["beyond_noise_share"].as_f64().is_some_and(|v| v > 0.75)
            && said.contains("× the noise");
        assert!(
            ok,
            "seed {} {effects}: corners {e:.3} mm, sz reason {:?}, lack_of_fit {lof}\n{said}",
            band.seed,
            shrink.reasons.get("sz")
        );
    }
}
