//! Unit tests of the refinement: the chordal criterion against dense oracles, the length
//! criterion against its closed forms, and the budget against the refinement itself.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::geometry::{Cuboid, Vector3};

/// A closed, outward-oriented box of 12 triangles (as a CAD system exports it).
fn box_mesh(min: [f64; 3], max: [f64; 3]) -> TriMesh {
    TriMesh::cuboid(&Cuboid::new(min, max).unwrap())
}

/// Barycentric weights of an `n`-step grid over a triangle, corners left out.
fn grid(n: usize) -> Vec<[f64; 3]> {
    let mut w = Vec::new();
    for i in 0..=n {
        for j in 0..=(n - i) {
            let (a, b) = (i as f64 / n as f64, j as f64 / n as f64);
            if i + j > 0 && i < n && j < n {
                w.push([1.0 - a - b, b, a]);
            }
        }
    }
    w
}

fn opts(tolerance: f64) -> RefineOptions {
    RefineOptions {
        tolerance,
        min_edge: tolerance,
        max_triangles: 1_000_000,
        sample_spacing: 5.0,
    }
}

/// `|n̂ · (M(X) − L)|` at many points of every output triangle, the oracle of the estimator.
fn dense_chordal_error(r: &Refined, map: &impl PointMap) -> f64 {
    let mut worst = 0.0f64;
    for tri in &r.triangles {
        let x: Vec<Point3> = tri.iter().map(|&v| r.nominal[v as usize]).collect();
        let y: Vec<Point3> = tri.iter().map(|&v| r.mapped[v as usize]).collect();
        let n = (y[1] - y[0]).cross(&(y[2] - y[0])).normalize();
        let mut ws: Vec<[f64; 3]> = grid(6);
        for k in 1..12 {
            let t = k as f64 / 12.0;
            ws.extend([[1.0 - t, t, 0.0], [0.0, 1.0 - t, t], [t, 0.0, 1.0 - t]]);
        }
        for w in ws {
            let p = Point3::from(x[0].coords * w[0] + x[1].coords * w[1] + x[2].coords * w[2]);
            let l = y[0].coords * w[0] + y[1].coords * w[1] + y[2].coords * w[2];
            let e = n.dot(&(map.map_point(&p).unwrap().coords - l)).abs();
            worst = worst.max(e);
        }
    }
    worst
}

fn on_box_surface(p: &Point3, min: [f64; 3], max: [f64; 3]) -> bool {
    let inside = (0..3).all(|a| p[a] >= min[a] - 1e-12 && p[a] <= max[a] + 1e-12);
    let on_face = (0..3).any(|a| (p[a] - min[a]).abs() < 1e-12 || (p[a] - max[a]).abs() < 1e-12);
    inside && on_face
}

#[test]
fn a_quadratic_bend_is_refined_to_the_tolerance_without_cracks() {
    let (min, max) = ([0.0; 3], [100.0, 20.0, 10.0]);
    let cad = box_mesh(min, max);
    // bends the top and bottom faces: z += κ/2 (x − 50)², κ = 1e-3 /mm (1.25 mm at the ends)
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        Ok(p + Vector3::new(0.0, 0.0, 0.5e-3 * (p.x - 50.0).powi(2)))
    };
    let r = refine(&cad, &map, &opts(0.005)).unwrap();
    let out = TriMesh::new(r.mapped.clone(), r.triangles.clone()).unwrap();
    let nominal = TriMesh::new(r.nominal.clone(), r.triangles.clone()).unwrap();
    assert!(out.is_closed(), "{} open edges", out.open_edge_count());
    assert!(nominal.is_closed());
    assert!((nominal.signed_volume() - 20_000.0).abs() < 1e-8);
    assert!((nominal.total_area() - cad.total_area()).abs() < 1e-8);
    assert!(r.nominal.iter().all(|p| on_box_surface(p, min, max)));
    // the estimator is exact for a field quadratic along one axis (edge midpoints hold the max)
    let dense = dense_chordal_error(&r, &map);
    assert!(dense <= 0.005 * (1.0 + 1e-9), "dense chordal error {dense}");
    assert!(r.stats.max_chordal_error <= 0.005);
    assert_eq!(r.stats.unresolved_triangles, 0);
    assert_eq!(r.stats.output_triangles, r.triangles.len());
    // κℓ²/8 ≤ tol asks for x-steps ≤ 6.3 mm; longest-edge bisection stays within a few times
    // the ideal count (2 faces × 100×20 mm of right triangles with 6.3 mm legs ≈ 200)
    assert!(r.stats.output_triangles < 3000, "{:?}", r.stats);
    // every output triangle keeps the orientation of its nominal face
    for t in 0..out.triangles().len() {
        assert!(out.normal(t).dot(&nominal.normal(t)) > 0.99);
    }
}

#[test]
fn a_flat_region_keeps_its_large_triangles() {
    let (min, max) = ([0.0; 3], [95.0, 20.0, 8.0]);
    let cad = box_mesh(min, max);
    // curl-like lift of the left end only: z += 0.4 (1 − x/25)² for x < 25
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        let s = (1.0 - p.x / 25.0).max(0.0);
        Ok(p + Vector3::new(0.0, 0.0, 0.4 * s * s))
    };
    let r = refine(&cad, &map, &opts(0.005)).unwrap();
    let nominal = TriMesh::new(r.nominal.clone(), r.triangles.clone()).unwrap();
    let (mut far_area, mut near_area) = (0.0f64, f64::INFINITY);
    for t in 0..nominal.triangles().len() {
        let [a, b, c] = nominal.triangle(t);
        let xmin = a.x.min(b.x).min(c.x);
        let xmax = a.x.max(b.x).max(c.x);
        let horizontal = nominal.normal(t).z.abs() > 0.5;
        if horizontal && xmin >= 30.0 {
            far_area = far_area.max(nominal.area(t));
        }
        if horizontal && xmax <= 10.0 {
            near_area = near_area.min(nominal.area(t));
        }
    }
    assert!(
        far_area > 100.0,
        "largest flat-region triangle {far_area} mm²"
    );
    assert!(
        near_area < 10.0,
        "smallest curled-region triangle {near_area} mm²"
    );
    assert!(dense_chordal_error(&r, &map) <= 0.005 * 1.05);
}

#[test]
fn an_affine_map_needs_no_refinement() {
    let cad = box_mesh([0.0; 3], [95.0, 20.0, 8.0]);
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        Ok(Point3::new(
            1.003 * p.x + 0.01 * p.z,
            1.004 * p.y,
            0.995 * p.z - 0.02 * p.x,
        ))
    };
    let r = refine(&cad, &map, &opts(0.005)).unwrap();
    assert_eq!(r.triangles, cad.triangles());
    assert_eq!(r.stats.passes, 0);
    assert!(r.stats.max_chordal_error < 1e-12);
}

#[test]
fn refinement_does_not_depend_on_the_thread_count() {
    let cad = box_mesh([0.0; 3], [60.0, 24.0, 10.0]);
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        Ok(p + Vector3::new(
            0.002 * (p.z * 0.3).sin(),
            0.3 * (p.x / 20.0).sin() * (p.y / 24.0 - 0.5),
            0.2 * (p.x / 15.0).cos(),
        ))
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| refine(&cad, &map, &opts(0.002)).unwrap())
    };
    let (a, b) = (run(1), run(2));
    assert!(a.triangles.len() > 100);
    assert_eq!(a.triangles, b.triangles);
    assert_eq!(a.mapped, b.mapped);
    assert_eq!(a.stats, b.stats);
}

#[test]
fn a_jump_is_refined_down_to_the_shortest_edge_and_reported() {
    let cad = box_mesh([0.0; 3], [100.0, 20.0, 10.0]);
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        Ok(p + Vector3::new(0.0, 0.0, if p.x > 50.3 { 0.1 } else { 0.0 }))
    };
    let o = RefineOptions {
        min_edge: 0.5,
        ..opts(0.005)
    };
    let r = refine(&cad, &map, &o).unwrap();
    let out = TriMesh::new(r.mapped.clone(), r.triangles.clone()).unwrap();
    assert!(out.is_closed());
    assert!(r.stats.unresolved_triangles > 0);
    assert!(r.stats.max_chordal_error > 0.005);
    // only triangles that can no longer be split on their own stay above the tolerance
    let nominal = TriMesh::new(r.nominal.clone(), r.triangles.clone()).unwrap();
    for t in 0..nominal.triangles().len() {
        let [a, b, c] = nominal.triangle(t);
        let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
        let x = [a.x, b.x, c.x];
        let straddles = x.iter().any(|v| *v > 50.3) && x.iter().any(|v| *v <= 50.3);
        if straddles && nominal.normal(t).z.abs() > 0.5 {
            assert!(
                longest < 0.5,
                "triangle {t} straddles the jump with edge {longest}"
            );
        }
    }
}

#[test]
fn the_triangle_limit_is_an_error_not_a_hang() {
    let cad = box_mesh([0.0; 3], [100.0, 20.0, 10.0]);
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        Ok(p + Vector3::new(0.0, 0.0, 0.5e-3 * (p.x - 50.0).powi(2)))
    };
    let o = RefineOptions {
        max_triangles: 100,
        ..opts(0.005)
    };
    assert!(matches!(
        refine(&cad, &map, &o),
        Err(RefineError::TooManyTriangles { limit: 100, .. })
    ));
    let o = RefineOptions {
        tolerance: 0.0,
        ..opts(0.005)
    };
    assert!(matches!(
        refine(&cad, &map, &o),
        Err(RefineError::Tolerance(_))
    ));
}

#[test]
fn a_map_failure_names_the_vertex() {
    let cad = box_mesh([0.0; 3], [100.0, 20.0, 10.0]);
    let map = |p: &Point3| -> Result<Point3, ModelError> {
        if p.x > 90.0 && p.y > 10.0 {
            Err(ModelError::Basis("test failure".into()))
        } else {
            Ok(*p)
        }
    };
    let first = cad
        .vertices()
        .iter()
        .position(|p| p.x > 90.0 && p.y > 10.0)
        .unwrap();
    match refine(&cad, &map, &opts(0.005)) {
        Err(e @ RefineError::Vertex { vertex, .. }) => {
            assert_eq!(vertex, first);
            assert!(e.to_string().contains(&format!("vertex {first}")), "{e}");
        }
        other => panic!("expected a vertex error, got {other:?}"),
    }
}

/// The box with every face cut into slivers as exporters write them: each face a fan from
/// one corner over points `n` to an edge on the two far edges (the six edges that touch
/// neither the corner at `min` nor the one at `max`), so its triangles run across the face.
fn fan_box(min: [f64; 3], max: [f64; 3], n: usize) -> TriMesh {
    let c = Cuboid::new(min, max).unwrap();
    let corners = c.corners();
    let mut vertices: Vec<Point3> = corners.to_vec();
    // corners x fastest: 0 = min, 7 = max; each face (apex, c1, c2, c3) counter-clockwise
    // seen from outside, its far edges c1–c2 and c2–c3
    let faces: [[usize; 4]; 6] = [
        [0, 2, 3, 1],
        [0, 1, 5, 4],
        [0, 4, 6, 2],
        [7, 5, 1, 3],
        [7, 3, 2, 6],
        [7, 6, 4, 5],
    ];
    let mut edge_points: std::collections::HashMap<(usize, usize), Vec<u32>> = Default::default();
    let mut triangles = Vec::new();
    for f in faces {
        let mut ring = vec![f[1] as u32];
        for (a, b) in [(f[1], f[2]), (f[2], f[3])] {
            let inner: Vec<u32> = match edge_points.get(&(b, a)) {
                Some(p) => p.iter().rev().copied().collect(),
                None => {
                    let p: Vec<u32> = (1..n)
                        .map(|k| {
                            vertices.push(
                                corners[a] + (corners[b] - corners[a]) * (k as f64 / n as f64),
                            );
                            (vertices.len() - 1) as u32
                        })
                        .collect();
                    edge_points.insert((a, b), p.clone());
                    p
                }
            };
            ring.extend(inner);
            ring.push(b as u32);
        }
        for w in ring.windows(2) {
            triangles.push([f[0] as u32, w[0], w[1]]);
        }
    }
    TriMesh::new(vertices, triangles).unwrap()
}

fn longest(m: &TriMesh) -> f64 {
    (0..m.triangles().len())
        .map(|t| {
            let [a, b, c] = m.triangle(t);
            (b - a).norm().max((c - b).norm()).max((a - c).norm())
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_fan_box_is_a_closed_box_of_slivers() {
    let m = fan_box([0.0; 3], [90.0, 69.0, 21.0], 40);
    assert!(m.is_closed(), "{} open edges", m.open_edge_count());
    assert_eq!(m.triangles().len(), 6 * 2 * 40);
    assert!((m.signed_volume() - 90.0 * 69.0 * 21.0).abs() < 1e-6);
    assert!((m.total_area() - 2.0 * (90.0 * 69.0 + 90.0 * 21.0 + 69.0 * 21.0)).abs() < 1e-6);
    assert!(longest(&m) > 100.0);
}

/// The pieces an edge of length `l` is halved into for pieces of at most `theta`: `2ᵏ`, the
/// least with `l / 2ᵏ ≤ theta` (closed form of the halving).
fn dyadic_pieces(l: f64, theta: f64) -> usize {
    let mut k = 0;
    while l / 2f64.powi(k) > theta {
        k += 1;
    }
    1 << k
}

#[test]
fn splitting_to_an_edge_keeps_the_surface_and_bounds_every_edge() {
    let seed = 0x5eed_0001u64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..6 {
        let size = [
            rng.random_range(5.0..90.0),
            rng.random_range(5.0..70.0),
            rng.random_range(2.0..20.0),
        ];
        let n = rng.random_range(1..30);
        let h = rng.random_range(0.7..6.0);
        let cad = fan_box([0.0; 3], size, n);
        let out = split_to_edge(&cad, h, 10_000_000).unwrap();
        let ctx = format!("seed {seed:#x}: box {size:?}, fan {n}, max edge {h}");
        assert!(
            out.is_closed(),
            "{ctx}: {} open edges",
            out.open_edge_count()
        );
        assert!(longest(&out) <= h, "{ctx}: {}", longest(&out));
        let volume = size[0] * size[1] * size[2];
        assert!(
            (out.signed_volume() - volume).abs() < 1e-9 * volume,
            "{ctx}"
        );
        assert!(
            (out.total_area() - cad.total_area()).abs() < 1e-9 * cad.total_area(),
            "{ctx}"
        );
        for p in out.vertices() {
            assert!(on_box_surface(p, [0.0; 3], size), "{ctx}: {p}");
        }
        // the input's vertices first, unmoved
        assert_eq!(
            &out.vertices()[..cad.vertices().len()],
            cad.vertices(),
            "{ctx}"
        );
        // the count made before allocating is the count made
        assert_eq!(
            split_count(&cad, h, usize::MAX - 1),
            out.triangles().len(),
            "{ctx}"
        );
    }
}

#[test]
fn a_mesh_of_slivers_becomes_strips_counted_by_its_edges_alone() {
    // every triangle of a fan box is a sliver for h large enough: it becomes one strip, no
    // point inside, so the output's vertices are the input's plus the inner points of the
    // halved edges, and its triangles 2V − 4 (Euler, closed genus 0)
    let seed = 0x5eed_0002u64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..4 {
        let size = [
            rng.random_range(40.0..100.0),
            rng.random_range(30.0..70.0),
            rng.random_range(5.0..25.0),
        ];
        let n = rng.random_range(40..120);
        let cad = fan_box([0.0; 3], size, n);
        let height = (0..cad.triangles().len())
            .map(|t| {
                let [a, b, c] = cad.triangle(t);
                let l = (b - a).norm().max((c - b).norm()).max((a - c).norm());
                2.0 * cad.area(t) / l
            })
            .fold(0.0, f64::max);
        let h = (height / 0.43).max(0.2) * rng.random_range(1.01..1.5);
        let theta = 0.9 * h;
        let mut edges: std::collections::BTreeSet<(u32, u32)> = Default::default();
        for t in cad.triangles() {
            for i in 0..3 {
                let (a, b) = (t[i], t[(i + 1) % 3]);
                edges.insert((a.min(b), a.max(b)));
            }
        }
        let inner: usize = edges
            .iter()
            .map(|&(a, b)| {
                let l = (cad.vertices()[b as usize] - cad.vertices()[a as usize]).norm();
                dyadic_pieces(l, theta) - 1
            })
            .sum();
        let v = cad.vertices().len() + inner;
        let ctx = format!("seed {seed:#x}: box {size:?}, fan {n}, max edge {h}");
        assert_eq!(split_count(&cad, h, usize::MAX - 1), 2 * v - 4, "{ctx}");
        let out = split_to_edge(&cad, h, 10_000_000).unwrap();
        assert_eq!(out.vertices().len(), v, "{ctx}");
        assert!(longest(&out) <= h, "{ctx}");
        assert!(out.is_closed(), "{ctx}");
    }
}

#[test]
fn a_sliver_costs_its_length_not_its_square() {
    // one sliver AB C, C anywhere above AB at a height up to 0.43 h: one strip, as many
    // triangles as its three edges have pieces, minus two — about 4ℓ/h, where a uniform
    // split into n² makes (ℓ/h)² and bisection alone 3 per halving, (ℓ/h)^1.6
    let seed = 0x5eed_0003u64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..20 {
        let h = rng.random_range(0.2..3.0);
        let l = rng.random_range(20.0..120.0);
        let c = Point3::new(
            rng.random_range(0.05..0.95) * l,
            rng.random_range(0.001..0.43) * h,
            0.0,
        );
        let (a, b) = (Point3::origin(), Point3::new(l, 0.0, 0.0));
        let sliver = TriMesh::new(vec![a, b, c], vec![[0, 1, 2]]).unwrap();
        let theta = 0.9 * h;
        let expected = dyadic_pieces(l, theta)
            + dyadic_pieces((c - a).norm(), theta)
            + dyadic_pieces((b - c).norm(), theta)
            - 2;
        let ctx = format!("seed {seed:#x}: ℓ {l}, C {c}, h {h}");
        assert_eq!(split_count(&sliver, h, usize::MAX - 1), expected, "{ctx}");
        let out = split_to_edge(&sliver, h, 1_000_000).unwrap();
        assert_eq!(out.triangles().len(), expected, "{ctx}");
        // the rungs too are at most h
        assert!(longest(&out) <= h, "{ctx}: {}", longest(&out));
        assert!(
            (out.total_area() - sliver.total_area()).abs() < 1e-9 * l * h,
            "{ctx}"
        );
        for t in 0..out.triangles().len() {
            assert!(out.normal(t).z > 0.999, "{ctx}: triangle {t} turned over");
        }
        assert!(expected as f64 <= 4.0 * 2.0 * l / theta, "{ctx}");
        assert!((expected as f64) < (l / h).powi(2) / 4.0, "{ctx}");
    }
}

#[test]
fn well_shaped_triangles_are_bisected_to_the_edge() {
    // a box of 12 right triangles: no sliver; every edge at most h, within a few times the
    // count of equilateral triangles of side h over the area
    let (min, max) = ([0.0; 3], [40.0, 30.0, 20.0]);
    let cad = box_mesh(min, max);
    for h in [0.8, 2.5, 7.0] {
        let out = split_to_edge(&cad, h, 10_000_000).unwrap();
        assert!(out.is_closed());
        assert!(longest(&out) <= h);
        assert!(out.vertices().iter().all(|p| on_box_surface(p, min, max)));
        let ideal = cad.total_area() / (3f64.sqrt() / 4.0 * h * h);
        let n = out.triangles().len() as f64;
        assert!(n > ideal && n < 8.0 * ideal, "h {h}: {n} against {ideal}");
        for t in 0..out.triangles().len() {
            // each keeps the orientation of its face
            let c = out.triangle(t);
            let centroid = Point3::from((c[0].coords + c[1].coords + c[2].coords) / 3.0);
            let face = (0..3)
                .find_map(|a| {
                    if (centroid[a] - min[a]).abs() < 1e-9 {
                        Some(-Vector3::ith(a, 1.0))
                    } else if (centroid[a] - max[a]).abs() < 1e-9 {
                        Some(Vector3::ith(a, 1.0))
                    } else {
                        None
                    }
                })
                .unwrap();
            assert!(out.normal(t).dot(&face) > 0.999, "h {h}: triangle {t}");
        }
    }
}

#[test]
fn the_budget_refuses_before_building_anything() {
    let cad = fan_box([0.0; 3], [90.0, 69.0, 21.0], 50);
    let needed = split_count(&cad, 0.5, usize::MAX - 1);
    match split_to_edge(&cad, 0.5, needed - 1) {
        Err(e @ RefineError::TooManyTriangles { .. }) => {
            let text = e.to_string();
            assert!(text.contains("edges of at most 0.5 mm"), "{text}");
            assert!(
                text.contains(&format!("more than {}", needed - 1)),
                "{text}"
            );
        }
        other => panic!("expected the budget's error, got {other:?}"),
    }
    assert_eq!(
        split_to_edge(&cad, 0.5, needed).unwrap().triangles().len(),
        needed
    );
    // the count stops just past the limit: a budget of 10 costs 11 triangles' work
    assert_eq!(split_count(&cad, 1e-4, 10), 11);
    // an input above the limit is said to be so
    let e = split_to_edge(&cad, 1e3, 10).unwrap_err();
    assert!(
        e.to_string()
            .contains(&format!("the mesh has {} triangles", cad.triangles().len())),
        "{e}"
    );
}

#[test]
fn refining_within_a_budget_coarsens_the_edge_by_halves() {
    let cad = fan_box([0.0; 3], [90.0, 69.0, 21.0], 20);
    let fine = split_count(&cad, 2.0, usize::MAX - 1);
    let (m, edge) = refined_within(&cad, 2.0, fine).unwrap();
    assert_eq!((m.triangles().len(), edge), (fine, 2.0));
    let (m, edge) = refined_within(&cad, 2.0, fine - 1).unwrap();
    assert_eq!(edge, 4.0);
    assert_eq!(m.triangles().len(), split_count(&cad, 4.0, usize::MAX - 1));
    assert!(m.is_closed());
    // a budget below the input's own size: the input itself
    let (m, _) = refined_within(&cad, 2.0, 5).unwrap();
    assert_eq!(m, cad);
}

#[test]
fn bad_lengths_are_errors() {
    let cad = box_mesh([0.0; 3], [1.0; 3]);
    for h in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-12] {
        assert!(
            matches!(split_to_edge(&cad, h, 100), Err(RefineError::MaxEdge(_))),
            "{h}"
        );
    }
    assert_eq!(split_count(&cad, 1e-12, 100), 101);
    assert!(matches!(
        refined_within(&cad, f64::INFINITY, 100),
        Err(RefineError::MaxEdge(_))
    ));
}
