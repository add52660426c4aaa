use std::path::Path;

use super::*;
use crate::geometry::Point3;
use crate::model::composites::{composite_part, union_of_boxes};

fn region<'a>(p: &'a Proposal, name: &str) -> &'a RegionSpec {
    p.regions
        .regions
        .iter()
        .find(|r| r.name == name)
        .unwrap_or_else(|| panic!("no region {name} in {:?}", names(p)))
}

fn names(p: &Proposal) -> Vec<String> {
    p.regions.regions.iter().map(|r| r.name.clone()).collect()
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
}

/// Every proposal is a valid regions file that resolves on its CAD, and every region's
/// effects can be placed on it with the catalogue's example values.
fn check_valid(p: &Proposal, cad: &TriMesh) {
    let text = p.regions.to_json();
    let back = Regions::parse(Path::new("proposed.json"), &text).unwrap();
    let resolved = back.resolve(cad).unwrap();
    assert_eq!(resolved.len(), p.regions.regions.len());
    for r in &resolved {
        r.example_instances()
            .unwrap_or_else(|e| panic!("region {}: {e}", r.name));
    }
    assert_eq!(p.kinds.len(), p.regions.regions.len());
}

#[test]
fn a_bar_with_a_tower_gets_the_bar_and_the_tower_within_half_a_millimetre() {
    let cad = composite_part("bar-with-tower").unwrap().unwrap();
    let p = propose(&cad);
    check_valid(&p, &cad);
    assert_eq!(names(&p), ["part", "bar1", "block1"]);
    assert_eq!(region(&p, "part").effects, ["shrinkage"]);
    let bar = region(&p, "bar1");
    assert!(
        close(bar.min.unwrap(), [0.0; 3], 0.5) && close(bar.max.unwrap(), [95.0, 20.0, 8.0], 0.5)
    );
    assert_eq!(bar.effects, ["curling"]);
    let tower = region(&p, "block1");
    assert!(close(tower.min.unwrap(), [25.0, 0.0, 8.0], 0.5));
    assert!(close(tower.max.unwrap(), [50.0, 20.0, 30.0], 0.5));
    // its faces across Y continue the bar's: no trapezoid there
    assert_eq!(tower.effects, ["pincushion", "trapezoid"]);
    assert!(p.notes.is_empty(), "{:?}", p.notes);
}

#[test]
fn the_frame_and_the_benchmark_part_get_their_frames() {
    let frame = crate::model::parts::reference_part("frame").unwrap();
    let p = propose(&frame);
    check_valid(&p, &frame);
    let f = region(&p, "frame1");
    assert_eq!(
        (f.min.unwrap(), f.max.unwrap()),
        ([0.0; 3], [60.0, 24.0, 10.0])
    );
    // 60 × 24 × 10 is a plate: the walls curl together; they get no regions of their own
    assert_eq!(f.effects, ["blocked_shrinkage", "curling"]);
    assert_eq!(f.frame, RegionFrame::Cad);
    assert_eq!(names(&p), ["part", "frame1"]);

    let bench = composite_part("benchmark").unwrap().unwrap();
    let p = propose(&bench);
    check_valid(&p, &bench);
    let f = region(&p, "frame1");
    assert_eq!(
        (f.min.unwrap(), f.max.unwrap()),
        ([0.0; 3], [100.0, 40.0, 8.0])
    );
    // rods 1 and 2 curl and block, as one frame; cuboid 3 takes the trapezoid and the
    // pincushion (paper §6)
    assert_eq!(f.effects, ["blocked_shrinkage", "curling"]);
    assert_eq!(names(&p), ["part", "frame1", "block1", "block1.y"]);
    let cube = region(&p, "block1");
    assert_eq!(
        (cube.min.unwrap(), cube.max.unwrap()),
        ([100.0, 5.0, 0.0], [130.0, 35.0, 30.0])
    );
    assert_eq!(cube.effects, ["pincushion", "trapezoid"]);
    assert_eq!(region(&p, "block1.y").frame, RegionFrame::Turned);

    // a frame with a rib: two cavities walled in by the same bounds are one frame (its
    // effects act once, not twice)
    let c = |min: [f64; 3], max: [f64; 3]| crate::geometry::Cuboid { min, max };
    let ribbed = union_of_boxes(&[
        c([0.0; 3], [110.0, 8.0, 8.0]),
        c([0.0, 42.0, 0.0], [110.0, 50.0, 8.0]),
        c([0.0, 8.0, 0.0], [8.0, 42.0, 8.0]),
        c([102.0, 8.0, 0.0], [110.0, 42.0, 8.0]),
        c([51.0, 8.0, 0.0], [59.0, 42.0, 8.0]),
    ])
    .unwrap();
    let p = propose(&ribbed);
    check_valid(&p, &ribbed);
    assert_eq!(
        p.bodies[0].decomposition.as_ref().unwrap().cavities.len(),
        2
    );
    assert_eq!(names(&p), ["part", "frame1"]);
}

#[test]
fn two_bodies_in_one_file_are_proposed_each_with_its_body() {
    let cad = union_of_boxes(&[
        crate::geometry::Cuboid {
            min: [0.0; 3],
            max: [95.0, 20.0, 8.0],
        },
        crate::geometry::Cuboid {
            min: [120.0, 0.0, 0.0],
            max: [170.0, 50.0, 50.0],
        },
    ])
    .unwrap();
    let p = propose(&cad);
    check_valid(&p, &cad);
    assert_eq!(
        names(&p),
        [
            "body0",
            "body0.bar1",
            "body1",
            "body1.block1",
            "body1.block1.y"
        ]
    );
    assert_eq!(region(&p, "body1").body, Some(1));
    assert_eq!(region(&p, "body1.block1").body, Some(1));
    assert_eq!(region(&p, "body0.bar1").effects, ["curling"]);
    // an L-bracket: its plate curls, its standing wall has no effect of its own
    let l = composite_part("l-bracket").unwrap().unwrap();
    let p = propose(&l);
    check_valid(&p, &l);
    assert_eq!(region(&p, "plate1").effects, ["curling"]);
}

#[test]
fn a_part_that_is_not_made_of_boxes_gets_its_bounding_box_and_a_note() {
    // an octahedron-like solid: slanted faces only
    let v = vec![
        Point3::new(30.0, 0.0, 0.0),
        Point3::new(0.0, 30.0, 0.0),
        Point3::new(-30.0, 0.0, 0.0),
        Point3::new(0.0, -30.0, 0.0),
        Point3::new(0.0, 0.0, 30.0),
        Point3::new(0.0, 0.0, -30.0),
    ];
    let t = vec![
        [0, 1, 4],
        [1, 2, 4],
        [2, 3, 4],
        [3, 0, 4],
        [1, 0, 5],
        [2, 1, 5],
        [3, 2, 5],
        [0, 3, 5],
    ];
    let cad = TriMesh::new(v, t).unwrap();
    assert!(cad.is_closed() && cad.signed_volume() > 0.0);
    let p = propose(&cad);
    check_valid(&p, &cad);
    assert_eq!(p.notes.len(), 1);
    assert!(
        p.notes[0].contains("not a union of axis-aligned boxes")
            && p.notes[0].contains("bounding box"),
        "{}",
        p.notes[0]
    );
    let b = region(&p, "block1");
    assert_eq!((b.min.unwrap(), b.max.unwrap()), ([-30.0; 3], [30.0; 3]));
}
