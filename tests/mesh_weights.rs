//! A scanned mesh read as measurements (issue 21 item 3): its vertices are the points, each
//! weighted by its share of the area (`warpfit::io::surface`), and the standard errors count
//! vertices. Planted truth throughout:
//!
//! - a mesh of the warped bar meshed densely over one half and sparsely over the other fits
//!   like a uniform mesh of it (within the standard errors), where the same vertices
//!   unweighted are pulled towards the dense half;
//! - the case, a structured-light-like mesh of the curled bar at ~1 mm (the
//!   simulator's range image triangulated, `warpfit simulate --mesh`), over 20 seeds: `d`
//!   within its tolerance on every seed, and its reported standard error covers the scatter
//!   (about 68 % of the seeds within one, 95 % within two).

mod common;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use warpfit::fit::fitting::{fit, Fit, FitOptions, View};
use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Isometry3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::parts::reference_part;
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::scan_mesh::{write_scan, MeshOptions};
use warpfit::scan::simulate::{simulate_scan, ScanOptions, SensorModel, TablePose};

fn curling(region: Cuboid, p: [f64; 3]) -> EffectInstance {
    EffectInstance::new(effect_by_name("curling").unwrap(), region, p.to_vec()).unwrap()
}

/// The bar's six faces as separate sheets, each half (x below or above 47.5 mm) gridded at
/// its own spacing, every vertex moved by `truth` and by Gaussian noise of `noise` mm along
/// its face's normal (seeded).
fn bar_mesh(spacing: [f64; 2], truth: &Recipe, noise: f64, seed: u64) -> TriMesh {
    let bar = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
    let mid = 47.5;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut vertices, mut triangles) = (Vec::new(), Vec::new());
    for face in 0..6 {
        let (axis, positive) = (face / 2, face % 2 == 1);
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        for (half, &h) in spacing.iter().enumerate() {
            let (mut lo, mut hi) = (bar.min, bar.max);
            if axis == 0 {
                // an end face lies in one half
                if (half == 0) == positive {
                    continue;
                }
            } else {
                lo[0] = if half == 0 { 0.0 } else { mid };
                hi[0] = if half == 0 { mid } else { 95.0 };
            }
            let na = ((hi[a] - lo[a]) / h).ceil() as usize;
            let nb = ((hi[b] - lo[b]) / h).ceil() as usize;
            let first = vertices.len() as u32;
            for i in 0..=na {
                for j in 0..=nb {
                    let mut p = Point3::origin();
                    p[axis] = if positive {
                        bar.max[axis]
                    } else {
                        bar.min[axis]
                    };
                    p[a] = lo[a] + (hi[a] - lo[a]) * i as f64 / na as f64;
                    p[b] = lo[b] + (hi[b] - lo[b]) * j as f64 / nb as f64;
                    let mut n = Vector3::zeros();
                    n[axis] = if positive { 1.0 } else { -1.0 };
                    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
                    let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    vertices.push(p + truth.displacement(&p) + n * (noise * g));
                }
            }
            let at = |i: usize, j: usize| first + (i * (nb + 1) + j) as u32;
            for i in 0..na {
                for j in 0..nb {
                    triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                    triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
                }
            }
        }
    }
    TriMesh::new(vertices, triangles).unwrap()
}

/// Fits curling to one view of `points` (CAD frame: the pose is given).
fn fit_curl(cad: &TriMesh, points: Vec<Point3>, weights: Option<warpfit::io::PointWeights>) -> Fit {
    let views = vec![View {
        name: "bar mesh".into(),
        points,
        weights,
        initial: Some(Isometry3::identity()),
    }];
    fit(
        cad,
        &views,
        &["curling".to_string()],
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap()
}

/// `(value, standard error)` of curling's parameter `m`.
fn param(f: &Fit, m: usize) -> (f64, f64) {
    let e = &f.effects[0];
    (e.instance.params()[m], e.std_error[m].unwrap())
}

/// The bar curls more at its +X end than the model can say (a second curl on that half):
/// the symmetric curl the fit finds is a compromise between the ends, the one of the
/// surface when each part of it counts by its area. Meshed 9 times as densely (per area) over
/// the −X half as over the +X half, the area-weighted vertices give the uniform mesh's curl
/// within the standard errors (3 σ of the difference); unweighted, the same vertices give
/// the −X half's, more than 3 σ away.
#[test]
fn a_dense_and_a_sparse_half_fit_like_a_uniform_mesh_when_weighted_by_area() {
    let cad = reference_part("tensile-bar").unwrap();
    let bbox = cad.bounding_box();
    let plus_x = Cuboid::new([47.5, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap();
    let truth = Recipe::new(vec![
        curling(bbox, [23.69, 0.35, 0.30]),
        curling(plus_x, [12.0, 0.08, 0.08]),
    ]);
    let uniform = bar_mesh([0.6, 0.6], &truth, 0.02, 1);
    let uneven = bar_mesh([0.4, 1.2], &truth, 0.02, 2);
    let (pu, wu) = warpfit::io::surface::mesh_points(&uniform, 0);
    let (pn, wn) = warpfit::io::surface::mesh_points(&uneven, 0);
    for w in [&wu, &wn] {
        let m = w.mesh.unwrap();
        assert_eq!((m.coarse_triangles, m.vertices_left_out), (0, 0), "{m:?}");
    }
    let f_uniform = fit_curl(&cad, pu, Some(wu));
    let f_weighted = fit_curl(&cad, pn.clone(), Some(wn));
    let f_plain = fit_curl(&cad, pn, None);
    let mut report = String::new();
    let mut ok = true;
    for (m, name) in [(0, "d"), (2, "h2")] {
        let (u, su) = param(&f_uniform, m);
        let (w, sw) = param(&f_weighted, m);
        let (p, sp) = param(&f_plain, m);
        let sd_w = (su * su + sw * sw).sqrt();
        let sd_p = (su * su + sp * sp).sqrt();
        report.push_str(&format!(
            "{name}: uniform {u:.5} ± {su:.5}, uneven area-weighted {w:.5} ± {sw:.5} ({:+.2} σ), unweighted {p:.5} ± {sp:.5} ({:+.2} σ)\n",
            (w - u) / sd_w,
            (p - u) / sd_p
        ));
        ok &= (w - u).abs() <= 3.0 * sd_w && (p - u).abs() > 3.0 * sd_p;
    }
    eprint!("{report}");
    assert!(ok, "{report}");
}

/// One seed of the case: the curled bar on the table (top and sides seen), its range
/// image at 1 mm between profiles and ~1 mm between the sensor's columns, triangulated and
/// written as a PLY mesh, read back and fitted. Returns `d` and its standard error.
fn structured_light_seed(
    cad: &TriMesh,
    truth: &Recipe,
    seed: u64,
    dir: &std::path::Path,
) -> (f64, f64, usize) {
    let spacing = 1.0;
    // the laser line is 23.4–29.3 mm long: 26 columns are ~1 mm apart
    let sensor = SensorModel {
        points: 26,
        ..SensorModel::default()
    };
    let opts = ScanOptions {
        noise_sigma: 0.02,
        outlier_fraction: 0.0,
        seed,
        spacing,
        max_edge: 1.0,
        sensor,
        pose: Some(TablePose {
            turn_deg: -33.0 + 7.0 * seed as f64,
            tilt_deg: [0.7, 1.8],
            offset: Vector3::new(25.0, 140.0, 2.0),
            upside_down: false,
        }),
        ..ScanOptions::default()
    };
    let scan = simulate_scan(cad, truth, &opts).unwrap();
    let path = dir.join(format!("bar{seed}.ply"));
    let mesh_opts = MeshOptions::for_spacing(spacing);
    write_scan(
        &path,
        &scan.points,
        &scan.ray_dirs,
        &scan.image,
        Some(&mesh_opts),
    )
    .unwrap();
    let read = warpfit::io::read_scan_with(&path, &Default::default())
        .unwrap()
        .merged_view();
    let views = vec![View {
        name: read.name,
        points: read.points,
        weights: read.weights,
        initial: None,
    }];
    let f = fit(
        cad,
        &views,
        &["curling".to_string()],
        &FitOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let (d, se) = param(&f, 0);
    let measured = f.views[0].mesh.map_or(0, |m| m.measurements);
    (d, se, measured)
}

/// The case over 20 seeds (module doc): every `d` within 0.3 mm of the truth (issue
/// 3's tolerance), between 50 % and 85 % of the seeds within one reported standard error and
/// at least 85 % within two.
#[test]
fn the_standard_error_of_a_structured_light_mesh_covers_the_scatter_over_20_seeds() {
    let cad = reference_part("tensile-bar").unwrap();
    let truth = Recipe::new(vec![curling(cad.bounding_box(), [23.69, 0.35, 0.30])]);
    let dir = tempfile::tempdir().unwrap();
    let d_true = 23.69;
    let tol = common::tolerance(
        "curling",
        "d",
        warpfit::model::effects::ParamKind::Breakpoint,
    );
    let rows: Vec<(u64, f64, f64, usize)> = (0..20)
        .map(|seed| {
            let (d, se, n) = structured_light_seed(&cad, &truth, seed, dir.path());
            (seed, d, se, n)
        })
        .collect();
    let mut table = String::from("seed        d       SE    (d − truth)/SE  measured vertices\n");
    for (seed, d, se, n) in &rows {
        table.push_str(&format!(
            "{seed:4} {d:9.4} {se:8.4} {:+8.2} {n:8}\n",
            (d - d_true) / se
        ));
    }
    let z: Vec<f64> = rows.iter().map(|r| ((r.1 - d_true) / r.2).abs()).collect();
    let within = |k: f64| z.iter().filter(|x| **x <= k).count() as f64 / z.len() as f64;
    let (one, two) = (within(1.0), within(2.0));
    let bias = rows.iter().map(|r| r.1 - d_true).sum::<f64>() / rows.len() as f64;
    let worst = rows
        .iter()
        .map(|r| (r.1 - d_true).abs())
        .fold(0.0, f64::max);
    table.push_str(&format!(
        "mean d − truth {bias:+.4} mm, worst |d − truth| {worst:.4} mm (tolerance {tol}); within 1 SE {:.0} %, within 2 SE {:.0} %\n",
        100.0 * one,
        100.0 * two
    ));
    eprint!("{table}");
    assert!(worst <= tol, "{table}");
    assert!((0.5..=0.85).contains(&one) && two >= 0.85, "{table}");
}
