//! What a box or a cavity of a part is, and the effects the paper ties to that shape
//! (sections 2, 3 and 6; EFFECTS.md). CAD (= printer) frame, mm: X and Y horizontal, Z up.
//!
//! A box with extents `L` (X), `W` (Y), `H` (Z), `long = max(L, W)`, `short = min(L, W)`:
//!
//! | feature | rule (first that holds) | effects |
//! |---|---|---|
//! | block | longest side ≤ 2 × shortest | `pincushion` ("subsidence of side planes in massive areas", §2) and `trapezoid` ("all side surfaces of voluminous geometries", §3.2), the latter twice: on the faces across X, and turned 90° for the faces across Y |
//! | bar | `long ≥ 3 · max(short, H)` | `curling` along `long` (§3.1: "longish, horizontally orientated"), turned when `long` is along Y; and `trapezoid` on its ends when `H ≥ 10` and `short ≥ 10` mm (the trapezoid box, 100 × 20 × 10) |
//! | pillar | `H ≥ 3 · long` | none: curling "disappears almost completely" upright (§3.1) |
//! | plate | `H ≤ short / 2` | `curling` along `long` (the slab), and `trapezoid` as for a bar |
//! | wall | otherwise (thin across X or Y, standing) | none of its own; it shrinks with its body |
//!
//! The trapezoid across an axis is left out where one of the box's faces on that axis
//! continues a touching neighbour's face (a tower flush with the bar it stands on): its
//! margin would dent the neighbour's face.
//!
//! A cavity (loose powder enclosed within a layer, [`super::decompose`]) makes a **frame**:
//! the bounding box of the boxes around it carries `blocked_shrinkage` (§2: "enclosed powder
//! causes a resistance against the contraction"), turned when the cavity is longer across Y
//! than across X (EFFECTS.md §3 bulges the walls along X), and `curling` when that box is a
//! bar or a plate (the paper's benchmark rods curl; joined into a frame they curl together).
//! The boxes around a cavity get no regions of their own. Every body carries `shrinkage` on
//! its bounding box ("part of every real scan"). The rules are a proposal: the user edits
//! the file.

use crate::geometry::Cuboid;

use super::decompose::Cavity;
use super::file::RegionFrame;

/// What the proposer takes a region for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    Body,
    Bar,
    Plate,
    Wall,
    Pillar,
    Block,
    Frame,
}

impl FeatureKind {
    pub fn name(self) -> &'static str {
        match self {
            FeatureKind::Body => "body",
            FeatureKind::Bar => "bar",
            FeatureKind::Plate => "plate",
            FeatureKind::Wall => "wall",
            FeatureKind::Pillar => "pillar",
            FeatureKind::Block => "block",
            FeatureKind::Frame => "frame",
        }
    }
}

/// One region the proposer suggests: a feature's cuboid, frame and effects, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Suggestion {
    pub frame: RegionFrame,
    pub effects: Vec<&'static str>,
    pub why: String,
}

/// A classified feature: its cuboid and the regions it suggests (none, one, or two for a
/// block's two trapezoid frames).
#[derive(Clone, Debug, PartialEq)]
pub struct Feature {
    pub kind: FeatureKind,
    pub cuboid: Cuboid,
    pub suggestions: Vec<Suggestion>,
}

/// Sides from which the trapezoid is proposed on a bar or plate, mm.
pub const TRAPEZOID_MIN_SIDE: f64 = 10.0;

fn fmt(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Whether the box's faces across X (0) and Y (1) are its own: a face that continues a
/// touching neighbour's face (same plane, same side) is not, and a trapezoid there would
/// dent the neighbour's face within its margin.
pub fn own_faces(c: &Cuboid, others: &[Cuboid]) -> [bool; 2] {
    let touches = |o: &Cuboid| (0..3).all(|a| o.min[a] <= c.max[a] && o.max[a] >= c.min[a]);
    [0, 1].map(|a| {
        !others
            .iter()
            .filter(|o| *o != c && touches(o))
            .any(|o| o.min[a] == c.min[a] || o.max[a] == c.max[a])
    })
}

/// Classifies one box of a part; `others` are the body's other boxes.
pub fn classify_box(c: &Cuboid, others: &[Cuboid]) -> Feature {
    let own = own_faces(c, others);
    let [l, w, h] = c.extent();
    let (long, short) = (l.max(w), l.min(w));
    let along = if l >= w {
        RegionFrame::Cad
    } else {
        RegionFrame::Turned
    };
    let axis = if l >= w { "X" } else { "Y" };
    let size = format!("{} × {} × {} mm", fmt(l), fmt(w), fmt(h));
    let sides = [l, w, h];
    let (big, small) = (
        sides.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        sides.iter().cloned().fold(f64::INFINITY, f64::min),
    );
    let one = |frame, effects: Vec<&'static str>, why: String| Suggestion {
        frame,
        effects,
        why,
    };
    if big <= 2.0 * small {
        let mut first = one(
            RegionFrame::Cad,
            vec!["pincushion"],
            format!("block {size} (longest side ≤ 2 × shortest): massive, so pincushion"),
        );
        if own[0] {
            first.effects.push("trapezoid");
            first
                .why
                .push_str("; voluminous, so trapezoid on the faces across X");
        }
        let mut suggestions = vec![first];
        if own[1] {
            suggestions.push(one(
                RegionFrame::Turned,
                vec!["trapezoid"],
                "the block's trapezoid on the faces across Y (frame turned 90° about Z)".into(),
            ));
        }
        return Feature {
            kind: FeatureKind::Block,
            cuboid: *c,
            suggestions,
        };
    }
    let trapezoid =
        h >= TRAPEZOID_MIN_SIDE && short >= TRAPEZOID_MIN_SIDE && own[if l >= w { 0 } else { 1 }];
    let slender = |kind: FeatureKind, what: &str| {
        let mut effects = vec!["curling"];
        let mut why = format!("{what} {size}: curling along {axis}");
        if trapezoid {
            effects.push("trapezoid");
            why.push_str(&format!(
                ", trapezoid on its ends (height and width ≥ {TRAPEZOID_MIN_SIDE} mm)"
            ));
        }
        Feature {
            kind,
            cuboid: *c,
            suggestions: vec![one(along, effects, why)],
        }
    };
    if long >= 3.0 * short.max(h) {
        return slender(FeatureKind::Bar, "slender horizontal bar");
    }
    if h >= 3.0 * long {
        return Feature {
            kind: FeatureKind::Pillar,
            cuboid: *c,
            suggestions: vec![],
        };
    }
    if h <= short / 2.0 {
        return slender(FeatureKind::Plate, "flat plate");
    }
    Feature {
        kind: FeatureKind::Wall,
        cuboid: *c,
        suggestions: vec![],
    }
}

/// The frame around a cavity: the bounds of the boxes that wall it in. It carries blocked
/// shrinkage, and curling when its bounds are those of a bar or a plate: the walls curl
/// together (a curl region per wall would stop short at the joints).
pub fn frame_feature(cavity: &Cavity, boxes: &[Cuboid]) -> Feature {
    let mut bounds = cavity.bounds;
    for &b in &cavity.walls {
        if let Some(w) = boxes.get(b) {
            for a in 0..3 {
                bounds.min[a] = bounds.min[a].min(w.min[a]);
                bounds.max[a] = bounds.max[a].max(w.max[a]);
            }
        }
    }
    let e = cavity.bounds.extent();
    let (frame, along) = if e[0] >= e[1] {
        (RegionFrame::Cad, "X")
    } else {
        (RegionFrame::Turned, "Y")
    };
    let what = if cavity.through_z {
        "through-cavity"
    } else {
        "enclosed cavity"
    };
    let mut suggestions = vec![Suggestion {
        frame,
        effects: vec!["blocked_shrinkage"],
        why: format!(
            "{what} {} × {} × {} mm of loose powder: blocked shrinkage, the walls along {along} bulge",
            fmt(e[0]),
            fmt(e[1]),
            fmt(e[2])
        ),
    }];
    let whole = classify_box(&bounds, &[]);
    if matches!(whole.kind, FeatureKind::Bar | FeatureKind::Plate) {
        if let Some(s) = whole.suggestions.into_iter().next() {
            let curl = Suggestion {
                frame: s.frame,
                effects: vec!["curling"],
                why: format!(
                    "the frame as a whole is a {}: its walls curl together",
                    whole.kind.name()
                ),
            };
            if curl.frame == frame {
                suggestions[0].effects.push("curling");
                suggestions[0].why.push_str(&format!("; {}", curl.why));
            } else {
                suggestions.push(curl);
            }
        }
    }
    Feature {
        kind: FeatureKind::Frame,
        cuboid: bounds,
        suggestions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kind(e: [f64; 3]) -> (FeatureKind, Vec<Vec<&'static str>>, Vec<RegionFrame>) {
        let f = classify_box(
            &Cuboid {
                min: [0.0; 3],
                max: e,
            },
            &[],
        );
        (
            f.kind,
            f.suggestions.iter().map(|s| s.effects.clone()).collect(),
            f.suggestions.iter().map(|s| s.frame).collect(),
        )
    }

    #[test]
    fn the_reference_parts_get_their_effects() {
        use FeatureKind::*;
        use RegionFrame::*;
        assert_eq!(
            kind([95.0, 20.0, 8.0]),
            (Bar, vec![vec!["curling"]], vec![Cad])
        );
        assert_eq!(
            kind([100.0, 20.0, 10.0]),
            (Bar, vec![vec!["curling", "trapezoid"]], vec![Cad])
        );
        assert_eq!(
            kind([120.0, 30.0, 6.0]),
            (Bar, vec![vec!["curling"]], vec![Cad])
        );
        assert_eq!(
            kind([50.0, 50.0, 50.0]),
            (
                Block,
                vec![vec!["pincushion", "trapezoid"], vec!["trapezoid"]],
                vec![Cad, Turned]
            )
        );
        // a bar along Y curls in the turned frame
        assert_eq!(
            kind([20.0, 95.0, 8.0]),
            (Bar, vec![vec!["curling"]], vec![Turned])
        );
        assert_eq!(kind([10.0, 10.0, 80.0]).0, Pillar);
        assert_eq!(
            kind([60.0, 40.0, 5.0]),
            (Plate, vec![vec!["curling"]], vec![Cad])
        );
        assert_eq!(kind([5.0, 30.0, 45.0]).0, Wall);
        assert!(kind([5.0, 30.0, 45.0]).1.is_empty());
    }
}
