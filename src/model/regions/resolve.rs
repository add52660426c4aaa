//! Regions placed on a CAD: each region's body, definition cuboid (CAD frame, mm), frame
//! and effects, checked against the bodies (INTERFACE.md, "Regions").
//!
//! - With `body`, the body must exist; without, the region lies in the body whose bounds
//!   hold it (the smallest, when bounds nest), or the only one.
//! - Without `min`/`max`, the cuboid is the bounding box of the body; with several bodies
//!   such a region must name its body.
//! - A cuboid must lie within its body's bounding box, up to [`REGION_TOLERANCE`]: a region
//!   outside the CAD is an error that names it.

use crate::error::ModelError;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{axis_name, Cuboid};
use crate::model::effects::{effect_by_name, Effect, EffectInstance, Frame, DEFAULT_MARGIN};
use crate::model::fitfile::EffectRecord;

use super::bodies::{bodies, Body};
use super::file::Regions;

/// How far (mm) a region may reach beyond its body's bounding box: rounding in a hand-edited
/// file, not a feature.
pub const REGION_TOLERANCE: f64 = 0.1;

/// A region that cannot be placed on the CAD.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("{source_name}: region '{region}': {message}")]
pub struct RegionsError {
    /// The regions file (or what stands for it).
    pub source_name: String,
    pub region: String,
    pub message: String,
}

/// A region on the CAD, ready for the fit, the recipe and the compensation.
#[derive(Clone, Debug)]
pub struct ResolvedRegion {
    pub name: String,
    pub body: usize,
    /// The definition cuboid, CAD frame, mm.
    pub cuboid: Cuboid,
    pub frame: Frame,
    /// mm around the cuboid within which the effects apply.
    pub margin: f64,
    pub effects: Vec<&'static dyn Effect>,
}

fn fmt3(v: [f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

/// `[min]–[max]` of a cuboid, for messages.
pub fn describe(c: &Cuboid) -> String {
    format!("{}–{}", fmt3(c.min), fmt3(c.max))
}

/// Why `c` is not within `outer` (grown by [`REGION_TOLERANCE`]), or None when it is.
pub fn overreach(c: &Cuboid, outer: &Cuboid) -> Option<String> {
    let mut worst: Option<(f64, String)> = None;
    for a in 0..3 {
        for (by, side) in [
            (outer.min[a] - c.min[a], "below"),
            (c.max[a] - outer.max[a], "above"),
        ] {
            if by > REGION_TOLERANCE && worst.as_ref().is_none_or(|w| by > w.0) {
                worst = Some((
                    by,
                    format!("reaches {by:.3} mm {side} it along {}", axis_name(a)),
                ));
            }
        }
    }
    worst.map(|w| w.1)
}

/// The body whose bounds hold `c` (the smallest, if several), or a message saying that the
/// cuboid lies outside the CAD.
pub fn holding_body(c: &Cuboid, bodies: &[Body]) -> Result<usize, String> {
    let volume = |b: &Cuboid| b.extent().iter().product::<f64>();
    bodies
        .iter()
        .filter(|b| overreach(c, &b.bounds).is_none())
        .min_by(|a, b| volume(&a.bounds).total_cmp(&volume(&b.bounds)))
        .map(|b| b.index)
        .ok_or_else(|| {
            let list: Vec<String> = bodies
                .iter()
                .map(|b| format!("body {} {}", b.index, describe(&b.bounds)))
                .collect();
            format!(
                "{} lies outside the CAD (no body holds it: {})",
                describe(c),
                list.join(", ")
            )
        })
}

impl ResolvedRegion {
    /// The cuboid in the region's own frame (where the effects' parameter ranges hold).
    pub fn local_cuboid(&self) -> Cuboid {
        let c = &self.cuboid;
        match self.frame {
            Frame::Cad => *c,
            Frame::TurnedZ90 => Cuboid {
                min: [c.min[1], -c.max[0], c.min[2]],
                max: [c.max[1], -c.min[0], c.max[2]],
            },
        }
    }

    /// The effect `effect` on this region with parameters `params` (in the order of
    /// [`Effect::params`]).
    pub fn instance(
        &self,
        effect: &'static dyn Effect,
        params: Vec<f64>,
    ) -> Result<EffectInstance, ModelError> {
        EffectInstance::with_frame(effect, self.cuboid, self.frame, self.margin, params)
    }

    /// Every effect of the region with the catalogue's example parameters for its cuboid
    /// (a first guess, e.g. the fit's start).
    pub fn example_instances(&self) -> Result<Vec<EffectInstance>, ModelError> {
        let local = self.local_cuboid();
        self.effects
            .iter()
            .map(|e| self.instance(*e, e.example(&local)))
            .collect()
    }

    /// The fit-file record of an instance on this region: it carries the region's name and
    /// body.
    pub fn record(&self, inst: &EffectInstance) -> EffectRecord {
        let mut r = EffectRecord::from_instance(inst);
        r.name = Some(self.name.clone());
        r.body = Some(self.body);
        r
    }
}

impl Regions {
    /// Places every region on `cad` (see the module doc).
    pub fn resolve(&self, cad: &TriMesh) -> Result<Vec<ResolvedRegion>, RegionsError> {
        self.resolve_on(&bodies(cad))
    }

    /// [`Regions::resolve`] on bodies already found.
    pub fn resolve_on(&self, bodies: &[Body]) -> Result<Vec<ResolvedRegion>, RegionsError> {
        let mut out = Vec::with_capacity(self.regions.len());
        for r in &self.regions {
            let err = |message: String| RegionsError {
                source_name: self.source_name(),
                region: r.name.clone(),
                message,
            };
            if let Some(b) = r.body {
                if b >= bodies.len() {
                    return Err(err(format!(
                        "body {b} does not exist: the CAD has {} {} (numbered from 0)",
                        bodies.len(),
                        if bodies.len() == 1 { "body" } else { "bodies" }
                    )));
                }
            }
            let (body, cuboid) = match (r.cuboid(), r.body) {
                (Some(c), Some(b)) => {
                    if let Some(why) = overreach(&c, &bodies[b].bounds) {
                        return Err(err(format!(
                            "{} lies outside body {b} {}: it {why}",
                            describe(&c),
                            describe(&bodies[b].bounds)
                        )));
                    }
                    (b, c)
                }
                (Some(c), None) => (holding_body(&c, bodies).map_err(err)?, c),
                (None, Some(b)) => (b, bodies[b].bounds),
                (None, None) => {
                    if bodies.len() != 1 {
                        return Err(err(format!(
                            "has no `min`/`max` and no `body`, but the CAD has {} bodies: say which (`\"body\": N`) or give the cuboid",
                            bodies.len()
                        )));
                    }
                    (0, bodies[0].bounds)
                }
            };
            cuboid.validate().map_err(|e| err(e.to_string()))?;
            let effects = r
                .effects
                .iter()
                .map(|e| effect_by_name(e).map_err(|e| err(e.to_string())))
                .collect::<Result<Vec<_>, _>>()?;
            out.push(ResolvedRegion {
                name: r.name.clone(),
                body,
                cuboid,
                frame: r.frame.to_frame(),
                margin: r.margin.unwrap_or(DEFAULT_MARGIN),
                effects,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point3;
    use crate::model::regions::file::RegionSpec;

    fn c(min: [f64; 3], max: [f64; 3]) -> Cuboid {
        Cuboid { min, max }
    }

    fn spec(
        name: &str,
        body: Option<usize>,
        cuboid: Option<Cuboid>,
        effects: &[&str],
    ) -> RegionSpec {
        RegionSpec {
            name: name.into(),
            body,
            min: cuboid.map(|c| c.min),
            max: cuboid.map(|c| c.max),
            effects: effects.iter().map(|s| s.to_string()).collect(),
            frame: Default::default(),
            margin: None,
            feature: None,
            why: None,
        }
    }

    fn two_bodies() -> TriMesh {
        let mut v: Vec<Point3> = Vec::new();
        let mut t: Vec<[u32; 3]> = Vec::new();
        for cb in [
            c([0.0; 3], [95.0, 20.0, 8.0]),
            c([120.0, 0.0, 0.0], [170.0, 50.0, 50.0]),
        ] {
            let m = TriMesh::cuboid(&cb);
            let off = v.len() as u32;
            v.extend_from_slice(m.vertices());
            t.extend(m.triangles().iter().map(|x| x.map(|i| i + off)));
        }
        TriMesh::new(v, t).unwrap()
    }

    #[test]
    fn regions_take_their_body_and_its_bounds() {
        let cad = two_bodies();
        let regions = Regions::new(vec![
            spec(
                "bar",
                None,
                Some(c([0.0; 3], [95.0, 20.0, 8.0])),
                &["curling"],
            ),
            spec("cube", Some(1), None, &["pincushion", "trapezoid"]),
            spec(
                "end",
                None,
                Some(c([150.0, 0.0, 0.0], [170.0, 50.0, 20.0])),
                &["shrinkage"],
            ),
        ])
        .unwrap();
        let r = regions.resolve(&cad).unwrap();
        assert_eq!((r[0].body, r[1].body, r[2].body), (0, 1, 1));
        assert_eq!(r[1].cuboid, c([120.0, 0.0, 0.0], [170.0, 50.0, 50.0]));
        assert_eq!(r[1].effects.len(), 2);
        assert_eq!(r[0].margin, DEFAULT_MARGIN);
        // the instances carry the region; the records its name and body
        let inst = r[1].example_instances().unwrap();
        assert_eq!(inst[0].region(), &r[1].cuboid);
        let rec = r[1].record(&inst[1]);
        assert_eq!(rec.name.as_deref(), Some("cube"));
        assert_eq!(rec.body, Some(1));
        assert_eq!(rec.effect, "trapezoid");
    }

    #[test]
    fn a_turned_region_validates_its_parameters_in_its_own_frame() {
        let cad = TriMesh::cuboid(&c([0.0; 3], [20.0, 95.0, 8.0]));
        let mut s = spec("bar along Y", None, None, &["curling"]);
        s.frame = crate::model::regions::file::RegionFrame::Turned;
        let r = Regions::new(vec![s]).unwrap().resolve(&cad).unwrap();
        assert_eq!(r[0].local_cuboid().extent(), [95.0, 20.0, 8.0]);
        let inst = &r[0].example_instances().unwrap()[0];
        // the example's d is taken along the bar (local X = CAD Y, 95 mm), not across it
        let along = crate::model::effects::effect_by_name("curling")
            .unwrap()
            .example(&r[0].local_cuboid())[0];
        assert!(
            (inst.params()[0] - along).abs() < 1e-12 && along > 20.0,
            "{along}"
        );
        let r0 = crate::geometry::ffd::DisplacementField::displacement(
            inst,
            &Point3::new(10.0, 0.0, 0.0),
        );
        let mid = crate::geometry::ffd::DisplacementField::displacement(
            inst,
            &Point3::new(10.0, 47.5, 0.0),
        );
        assert!(r0.z > 0.25 && mid.z.abs() < 1e-12, "{r0} {mid}");
    }

    #[test]
    fn regions_off_the_cad_are_errors_naming_them() {
        let cad = two_bodies();
        let case = |s: RegionSpec| {
            let mut r = Regions::new(vec![s]).unwrap();
            r.source = Some("R.json".into());
            r.resolve(&cad).unwrap_err().to_string()
        };
        let e = case(spec(
            "ghost",
            None,
            Some(c([0.0, 0.0, 60.0], [10.0, 10.0, 70.0])),
            &["curling"],
        ));
        assert!(e.starts_with("R.json: region 'ghost': "), "{e}");
        assert!(
            e.contains("lies outside the CAD") && e.contains("body 1 [120, 0, 0]–[170, 50, 50]"),
            "{e}"
        );
        let e = case(spec(
            "tall",
            Some(0),
            Some(c([0.0; 3], [95.0, 20.0, 9.0])),
            &["curling"],
        ));
        assert!(
            e.contains("outside body 0") && e.contains("1.000 mm above it along Z"),
            "{e}"
        );
        let e = case(spec("b", Some(2), None, &["curling"]));
        assert!(
            e.contains("body 2 does not exist: the CAD has 2 bodies"),
            "{e}"
        );
        let e = case(spec("all", None, None, &["shrinkage"]));
        assert!(e.contains("the CAD has 2 bodies: say which"), "{e}");
        // within the tolerance is fine
        let cad1 = TriMesh::cuboid(&c([0.0; 3], [95.0, 20.0, 8.0]));
        let r = Regions::new(vec![spec(
            "ok",
            None,
            Some(c([-0.05, 0.0, 0.0], [95.05, 20.0, 8.0])),
            &["curling"],
        )])
        .unwrap()
        .resolve(&cad1)
        .unwrap();
        assert_eq!(r[0].body, 0);
    }
}
