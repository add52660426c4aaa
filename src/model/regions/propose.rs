//! The regions file `warpfit regions` proposes for a CAD (CAD frame, mm): for each body, a
//! region `part` (or `bodyN`) with uniform shrinkage on its bounding box; then its features
//! ([`super::decompose`], [`super::features`]) with the effects the paper ties to them. A
//! body that is not a union of axis-aligned boxes gets its bounding box, classified as one
//! box, and a note that says so.

use crate::geometry::mesh::TriMesh;
use crate::geometry::Cuboid;

use super::bodies::{bodies, Body};
use super::decompose::{decompose, Decomposition, NotBoxes};
use super::features::{classify_box, frame_feature, Feature, FeatureKind};
use super::file::{RegionFrame, RegionSpec, Regions};

/// One body and what the proposer made of it.
#[derive(Clone, Debug)]
pub struct BodyProposal {
    pub body: Body,
    /// The boxes and cavities, or why there are none.
    pub decomposition: Result<Decomposition, NotBoxes>,
    pub features: Vec<Feature>,
}

/// The proposal: the regions file, the bodies it came from, and what the user should know.
#[derive(Clone, Debug)]
pub struct Proposal {
    pub regions: Regions,
    pub bodies: Vec<BodyProposal>,
    /// One line per thing worth saying (a body not decomposed, a feature left without
    /// effects).
    pub notes: Vec<String>,
    /// The kind of each region, in the order of `regions`.
    pub kinds: Vec<FeatureKind>,
}

fn fmt3(v: [f64; 3]) -> String {
    let f = |x: f64| {
        let s = format!("{x:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    format!("[{}, {}, {}]", f(v[0]), f(v[1]), f(v[2]))
}

/// Proposes regions for `cad`.
pub fn propose(cad: &TriMesh) -> Proposal {
    let found = bodies(cad);
    let several = found.len() > 1;
    let mut specs: Vec<RegionSpec> = Vec::new();
    let mut kinds = Vec::new();
    let mut notes = Vec::new();
    let mut out_bodies = Vec::new();
    for body in found {
        let i = body.index;
        let prefix = if several {
            format!("body{i}.")
        } else {
            String::new()
        };
        specs.push(RegionSpec {
            name: if several {
                format!("body{i}")
            } else {
                "part".into()
            },
            body: several.then_some(i),
            min: None,
            max: None,
            effects: vec!["shrinkage".into()],
            frame: RegionFrame::Cad,
            margin: None,
            feature: Some("body".into()),
            why: Some("every print shrinks: uniform shrinkage on the body's bounding box".into()),
        });
        kinds.push(FeatureKind::Body);
        let decomposition = match body.mesh(cad) {
            Ok(m) => decompose(&m),
            Err(e) => Err(NotBoxes::Mesh(e.to_string())),
        };
        let features: Vec<Feature> = match &decomposition {
            Ok(d) => {
                let mut f: Vec<Feature> = Vec::new();
                for c in &d.cavities {
                    // cavities walled in by the same boxes' bounds (a frame with a rib) are
                    // one frame: its effects act once
                    let frame = frame_feature(c, &d.boxes);
                    if !f.iter().any(|g| g.cuboid == frame.cuboid) {
                        f.push(frame);
                    }
                }
                let walls: Vec<usize> = d.cavities.iter().flat_map(|c| c.walls.clone()).collect();
                for (b, c) in d.boxes.iter().enumerate() {
                    if !walls.contains(&b) {
                        f.push(classify_box(c, &d.boxes));
                    }
                }
                f
            }
            Err(why) => {
                notes.push(format!(
                    "body {i} is not a union of axis-aligned boxes ({why}): proposed its bounding box {}–{}, classified as one box",
                    fmt3(body.bounds.min),
                    fmt3(body.bounds.max)
                ));
                vec![classify_box(&body.bounds, &[])]
            }
        };
        let mut counts: Vec<(FeatureKind, usize)> = Vec::new();
        for f in &features {
            let n = match counts.iter_mut().find(|(k, _)| *k == f.kind) {
                Some(c) => {
                    c.1 += 1;
                    c.1
                }
                None => {
                    counts.push((f.kind, 1));
                    1
                }
            };
            let name = format!("{prefix}{}{n}", f.kind.name());
            if f.suggestions.is_empty() {
                notes.push(format!(
                    "{name} ({} {}–{}): no effect of the paper is tied to this shape; it shrinks with its body",
                    f.kind.name(),
                    fmt3(f.cuboid.min),
                    fmt3(f.cuboid.max)
                ));
            }
            for (s_i, s) in f.suggestions.iter().enumerate() {
                specs.push(RegionSpec {
                    name: if s_i == 0 {
                        name.clone()
                    } else {
                        format!("{name}.y")
                    },
                    body: several.then_some(i),
                    min: Some(f.cuboid.min),
                    max: Some(f.cuboid.max),
                    effects: s.effects.iter().map(|e| e.to_string()).collect(),
                    frame: s.frame,
                    margin: None,
                    feature: Some(f.kind.name().into()),
                    why: Some(s.why.clone()),
                });
                kinds.push(f.kind);
            }
        }
        out_bodies.push(BodyProposal {
            body,
            decomposition,
            features,
        });
    }
    Proposal {
        regions: Regions {
            regions: specs,
            source: None,
        },
        bodies: out_bodies,
        notes,
        kinds,
    }
}

impl Proposal {
    /// The proposed cuboid of every region (bodies' bounds for the body regions).
    pub fn cuboids(&self) -> Vec<Cuboid> {
        self.regions
            .regions
            .iter()
            .map(|r| {
                r.cuboid().unwrap_or_else(|| {
                    let b = r.body.unwrap_or(0);
                    self.bodies.get(b).map(|p| p.body.bounds).unwrap_or(Cuboid {
                        min: [0.0; 3],
                        max: [0.0; 3],
                    })
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
