use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::model::composites::{composite_part, union_of_boxes};

fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
    Cuboid { min, max }
}

fn sorted(mut b: Vec<Cuboid>) -> Vec<Cuboid> {
    b.sort_by(|p, q| {
        p.min
            .iter()
            .chain(&p.max)
            .zip(q.min.iter().chain(&q.max))
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    b
}

#[test]
fn a_box_is_one_box_and_the_frame_is_four_walls_around_a_through_cavity() {
    let bar = crate::model::parts::reference_part("tensile-bar").unwrap();
    let d = decompose(&bar).unwrap();
    assert_eq!(d.boxes, vec![c([0.0; 3], [95.0, 20.0, 8.0])]);
    assert!(d.cavities.is_empty());

    let frame = crate::model::parts::reference_part("frame").unwrap();
    let d = decompose(&frame).unwrap();
    assert_eq!(
        sorted(d.boxes.clone()),
        sorted(vec![
            c([0.0; 3], [60.0, 2.0, 10.0]),
            c([0.0, 22.0, 0.0], [60.0, 24.0, 10.0]),
            c([0.0, 2.0, 0.0], [2.0, 22.0, 10.0]),
            c([58.0, 2.0, 0.0], [60.0, 22.0, 10.0]),
        ])
    );
    assert_eq!(d.cavities.len(), 1);
    let cav = &d.cavities[0];
    assert_eq!(cav.bounds, c([2.0, 2.0, 0.0], [58.0, 22.0, 10.0]));
    assert!(cav.through_z);
    assert_eq!(cav.walls, vec![0, 1, 2, 3]);
    assert!((cav.volume - 56.0 * 20.0 * 10.0).abs() < 1e-9);
}

#[test]
fn a_bar_with_a_tower_is_the_bar_and_the_tower_whatever_the_height() {
    for top in [30.0, 60.0, 120.0] {
        let boxes = vec![
            c([0.0; 3], [95.0, 20.0, 8.0]),
            c([25.0, 0.0, 8.0], [50.0, 20.0, top]),
        ];
        let m = union_of_boxes(&boxes).unwrap();
        let d = decompose(&m).unwrap();
        assert_eq!(sorted(d.boxes), sorted(boxes), "tower to z = {top}");
        assert!(d.cavities.is_empty());
        // the same from a finely refined export of the part
        let fine = m.refined_uniform(3.0);
        assert!(fine.triangles().len() > 20 * m.triangles().len());
        let d = decompose(&fine).unwrap();
        assert_eq!(d.boxes.len(), 2);
    }
}

#[test]
fn bracket_and_benchmark_come_apart_into_their_pieces() {
    let d = decompose(&composite_part("l-bracket").unwrap().unwrap()).unwrap();
    assert_eq!(d.boxes.len(), 2);
    let vol: f64 = d
        .boxes
        .iter()
        .map(|b| b.extent().iter().product::<f64>())
        .sum();
    assert!((vol - (60.0 * 30.0 * 5.0 + 5.0 * 30.0 * 45.0)).abs() < 1e-9);

    let d = decompose(&composite_part("benchmark").unwrap().unwrap()).unwrap();
    assert_eq!(
        sorted(d.boxes.clone()),
        sorted(crate::model::composites::composite_boxes("benchmark").unwrap())
    );
    assert_eq!(d.cavities.len(), 1);
    assert_eq!(d.cavities[0].bounds, c([10.0, 6.0, 0.0], [90.0, 34.0, 8.0]));
    assert_eq!(d.cavities[0].walls.len(), 4);
    let cube = d.boxes.iter().position(|b| b.min[0] == 100.0).unwrap();
    assert!(!d.cavities[0].walls.contains(&cube));
}

#[test]
fn a_blind_pocket_is_a_cavity_that_does_not_run_through() {
    // a 40 × 40 × 20 block with a 20 × 20 pocket 10 deep from the top
    let m = union_of_boxes(&[
        c([0.0; 3], [40.0, 40.0, 10.0]),
        c([0.0, 0.0, 10.0], [10.0, 40.0, 20.0]),
        c([30.0, 0.0, 10.0], [40.0, 40.0, 20.0]),
        c([10.0, 0.0, 10.0], [30.0, 10.0, 20.0]),
        c([10.0, 30.0, 10.0], [30.0, 40.0, 20.0]),
    ])
    .unwrap();
    let d = decompose(&m).unwrap();
    assert_eq!(d.cavities.len(), 1);
    assert_eq!(
        d.cavities[0].bounds,
        c([10.0, 10.0, 10.0], [30.0, 30.0, 20.0])
    );
    assert!(!d.cavities[0].through_z);
    // a notch open to the side is no cavity
    let notch = union_of_boxes(&[
        c([0.0; 3], [40.0, 10.0, 10.0]),
        c([0.0, 10.0, 0.0], [10.0, 30.0, 10.0]),
        c([30.0, 10.0, 0.0], [40.0, 30.0, 10.0]),
    ])
    .unwrap();
    assert!(decompose(&notch).unwrap().cavities.is_empty());
}

#[test]
fn curved_and_slanted_parts_are_refused_with_the_triangle() {
    // a turned cylinder: 24 facets around Z
    let n = 24;
    let mut v = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, 10.0)];
    for i in 0..n {
        let a = std::f64::consts::TAU * i as f64 / n as f64;
        v.push(Point3::new(20.0 * a.cos(), 20.0 * a.sin(), 0.0));
        v.push(Point3::new(20.0 * a.cos(), 20.0 * a.sin(), 10.0));
    }
    let mut t = Vec::new();
    for i in 0..n as u32 {
        let (b0, t0, b1, t1) = (
            2 + 2 * i,
            3 + 2 * i,
            2 + 2 * ((i + 1) % n as u32),
            3 + 2 * ((i + 1) % n as u32),
        );
        t.push([0, b1, b0]);
        t.push([1, t0, t1]);
        t.push([b0, b1, t1]);
        t.push([b0, t1, t0]);
    }
    let cyl = TriMesh::new(v, t).unwrap();
    assert!(cyl.is_closed() && cyl.signed_volume() > 0.0);
    let e = decompose(&cyl).unwrap_err();
    assert!(matches!(e, NotBoxes::Slanted { .. }), "{e}");
    assert!(e.to_string().contains("not along an axis"), "{e}");
    // a box turned by 10° about Z
    let turned = crate::model::parts::reference_part("cube")
        .unwrap()
        .transformed(&crate::geometry::Isometry3::rotation(
            crate::geometry::Vector3::new(0.0, 0.0, 10f64.to_radians()),
        ));
    assert!(matches!(decompose(&turned), Err(NotBoxes::Slanted { .. })));
}

/// Random unions of boxes on a 2 mm lattice (seeded): the boxes are disjoint, lie in the
/// material, and fill it (volume), checked by brute force on the lattice.
#[test]
fn random_unions_of_boxes_are_covered_exactly() {
    let seed = 12;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for case in 0..40 {
        let k = rng.random_range(1..5);
        let boxes: Vec<Cuboid> = (0..k)
            .map(|_| {
                let lo: [f64; 3] = std::array::from_fn(|_| 2.0 * rng.random_range(0..5) as f64);
                let hi: [f64; 3] =
                    std::array::from_fn(|a| lo[a] + 2.0 * rng.random_range(1..5) as f64);
                c(lo, hi)
            })
            .collect();
        let m = union_of_boxes(&boxes).unwrap();
        // unions with an edge-only contact are not manifold: skip them
        if !m.is_closed() {
            continue;
        }
        let parts = crate::model::regions::bodies(&m);
        for body in parts {
            let bm = body.mesh(&m).unwrap();
            let d = match decompose(&bm) {
                Ok(d) => d,
                Err(e) => panic!("seed {seed} case {case}: {e} ({boxes:?})"),
            };
            let inside =
                |p: [f64; 3], b: &Cuboid| (0..3).all(|a| p[a] > b.min[a] && p[a] < b.max[a]);
            let bb = body.bounds;
            let mut x = bb.min[0] + 0.5;
            while x < bb.max[0] {
                let mut y = bb.min[1] + 0.5;
                while y < bb.max[1] {
                    let mut z = bb.min[2] + 0.5;
                    while z < bb.max[2] {
                        let p = [x, y, z];
                        let material = boxes.iter().any(|b| inside(p, b));
                        let covering = d.boxes.iter().filter(|b| inside(p, b)).count();
                        assert_eq!(
                            covering, material as usize,
                            "seed {seed} case {case} at {p:?}: {boxes:?} → {:?}",
                            d.boxes
                        );
                        z += 1.0;
                    }
                    y += 1.0;
                }
                x += 1.0;
            }
        }
    }
}
