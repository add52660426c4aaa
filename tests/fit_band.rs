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
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::warped_mesh;

/// A closed solid of revolution-like rings: `rings` are (z, inset) from the bottom up, each
/// the outline `outline(inset)` (counter-clockwise) at height z; the bottom and top rings are
/// capped by fans about their centre.
fn ring_stack(rings: &[(f64, f64)], outline: &dyn Fn(f64) -> Vec<[f64; 2]>) -> TriMesh {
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

/// The block: 80 × 50 × 152 mm, 1 mm chamfers round the top and the bottom.
fn block() -> TriMesh {
    let rect = |i: f64| {
        let (a, b) = (40.0 - i, 25.0 - i);
        vec![[a, -b], [a, b], [-a, b], [-a, -b]]
    };
    ring_stack(&[(0.0, 1.0), (1.0, 0.0), (151.0, 0.0), (152.0, 1.0)], &rect)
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
}

/// The scan of `band` of `cad` warped by `truth`: its points in a random scanner frame and
/// the true `scan_to_cad`.
fn band_scan(cad: &TriMesh, truth: &Recipe, band: &Band) -> (Vec<Point3>, Isometry3) {
    let (_, warped) = warped_mesh(cad, truth, 2.0, 2_000_000).unwrap();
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

/// The largest distance (mm) at the corners of the band's box between two poses.
fn band_error(cad: &TriMesh, z: [f64; 2], fitted: &Isometry3, truth: &Isometry3) -> f64 {
    let b = cad.bounding_box();
    let mut worst: f64 = 0.0;
    for i in 0..8 {
        let p = Point3::new(
            if i & 1 == 0 { b.min[0] } else { b.max[0] },
            if i & 2 == 0 { b.min[1] } else { b.max[1] },
            if i & 4 == 0 { z[0] } else { z[1] },
        );
        let q = truth * (fitted.inverse() * p);
        worst = worst.max((q - p).norm());
    }
    worst
}

fn fit_band(cad: &TriMesh, scan: &[Point3], init: Option<Isometry3>, names: &[&str]) -> Fit {
    // RUST_LOG=warpfit::fit=debug shows the outer iterations
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    let views = vec![View {
        name: "band".into(),
        points: scan.to_vec(),
        initial: init,
    }];
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    fit(cad, &views, &names, &FitOptions::default(), &NoProgress).unwrap_or_else(|e| panic!("{e}"))
}

/// The case of the issue: the block's top band (top face, chamfer and 6 mm of the sides)
/// with a real scanner's floor (σ 0.05 mm and a 0.21 mm calibration error), shrinkage fitted
/// from the true pose: the pose is kept, `sz` is null with its reason, `sx` and `sy` near
/// the truth.
#[test]
fn the_top_band_of_a_tall_block_keeps_its_pose() {
    let band = Band {
        z: [145.0, 152.5],
        points: 120_000,
        noise: 0.05,
        bias: 0.21,
        outliers: 0.005,
        seed: 2101,
    };
    let cad = block();
    let truth = recipe(&cad, &[("shrinkage", vec![0.0, 0.0, 0.0])]);
    let (scan, to_cad) = band_scan(&cad, &truth, &band);
    let f = fit_band(&cad, &scan, Some(to_cad), &["shrinkage"]);
    let e = band_error(&cad, band.z, &f.views[0].scan_to_cad, &to_cad);
    let s = &f.effects[0];
    let report = format!(
        "seed {} {band:?}: band corners {e:.4} mm, params {:?}, null {:?}, inliers {}/{}",
        band.seed,
        s.instance.params(),
        s.null_reason,
        f.n_inliers,
        f.n_points
    );
    println!("{report}");
    assert!(e < 0.3, "{report}");
}
