//! What to fit: a list of effect specifications — an effect placed on a cuboid of the CAD
//! frame, in a frame (the CAD's, or turned), optionally named after the region it covers —
//! and their instances at the effects' start values ([`crate::model::effects::Effect::start`]).
//! `warpfit fit --effects LIST` is every listed effect on the CAD's bounding box.

use super::FitError;
use crate::geometry::mesh::TriMesh;
use crate::geometry::Cuboid;
use crate::model::effects::{effect_by_name, EffectInstance, Frame, DEFAULT_MARGIN};
use crate::model::regions::{material_boxes, ResolvedRegion};

/// One effect to fit.
#[derive(Clone, Debug, PartialEq)]
pub struct EffectSpec {
    /// The effect's name (`--effects` names of INTERFACE.md).
    pub effect: String,
    /// Its definition cuboid in the CAD frame (mm).
    pub cuboid: Cuboid,
    pub frame: Frame,
    /// The region it covers, where the fit has regions.
    pub region: Option<String>,
    /// The body (connected component of the CAD) the region lies in, where the fit has
    /// regions.
    pub body: Option<usize>,
    /// mm around the cuboid within which the effect applies.
    pub margin: f64,
}

impl EffectSpec {
    /// `effect` on `cuboid` in the CAD frame, no region.
    pub fn on(effect: &str, cuboid: &Cuboid) -> EffectSpec {
        EffectSpec {
            effect: effect.to_string(),
            cuboid: *cuboid,
            frame: Frame::Cad,
            region: None,
            body: None,
            margin: DEFAULT_MARGIN,
        }
    }
}

/// One specification per effect of each region placed on the CAD
/// ([`crate::model::regions::Regions::resolve`]): on its cuboid, in its frame, with its margin,
/// named after it and its body.
pub fn on_regions(regions: &[ResolvedRegion]) -> Vec<EffectSpec> {
    regions
        .iter()
        .flat_map(|r| {
            r.effects.iter().map(move |e| EffectSpec {
                effect: e.name().to_string(),
                cuboid: r.cuboid,
                frame: r.frame,
                region: Some(r.name.clone()),
                body: Some(r.body),
                margin: r.margin,
            })
        })
        .collect()
}

/// Every listed effect on `bbox` (the CAD's bounding box), in the CAD frame.
pub fn on_bounding_box(names: &[String], bbox: &Cuboid) -> Vec<EffectSpec> {
    names.iter().map(|n| EffectSpec::on(n, bbox)).collect()
}

/// Instances of the specifications at their effects' start values (no warpage, break-points
/// at a middle value). An effect may appear once per cuboid, frame and region.
pub fn start_instances(specs: &[EffectSpec]) -> Result<Vec<EffectInstance>, FitError> {
    if specs.is_empty() {
        return Err(FitError::NoEffects);
    }
    let mut out = Vec::new();
    for (i, s) in specs.iter().enumerate() {
        if specs[..i].contains(s) {
            return Err(match &s.region {
                None => FitError::DuplicateEffect(s.effect.clone()),
                Some(r) => FitError::DuplicateEffectOnRegion {
                    effect: s.effect.clone(),
                    region: r.clone(),
                },
            });
        }
        let e = effect_by_name(&s.effect)?;
        let p = e.start(&s.frame.local_cuboid(&s.cuboid));
        out.push(EffectInstance::with_frame(
            e, s.cuboid, s.frame, s.margin, p,
        )?);
    }
    Ok(out)
}

/// The instances of a fit on regions blended into the material of `cad`
/// ([`EffectInstance::blended_into`]): where a region's margin reaches into a neighbouring
/// feature its field fades out, as `simulate` and `compensate` apply it, so the fit models
/// the field they use. Without regions (`--effects`: every effect on the bounding box) the
/// instances are returned as they are.
pub fn blended(
    cad: &TriMesh,
    specs: &[EffectSpec],
    effects: Vec<EffectInstance>,
) -> Vec<EffectInstance> {
    if specs.iter().all(|s| s.region.is_none()) {
        return effects;
    }
    let material = material_boxes(cad);
    effects
        .into_iter()
        .map(|e| e.blended_into(&material))
        .collect()
}

/// Instances of the listed effects on the CAD's bounding box `cad`, at their start values.
pub fn initial_effects(names: &[String], cad: &Cuboid) -> Result<Vec<EffectInstance>, FitError> {
    start_instances(&on_bounding_box(names, cad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::effects::{catalogue, ParamKind};

    fn bar() -> Cuboid {
        Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap()
    }

    /// Every effect starts valid with no warpage: the field vanishes (trapezoid: a 5 % `b`).
    #[test]
    fn start_instances_are_valid_and_nearly_flat() {
        let names: Vec<String> = catalogue().iter().map(|e| e.name().to_string()).collect();
        let inst = initial_effects(&names, &bar()).unwrap();
        assert_eq!(inst.len(), 5);
        for e in &inst {
            for (v, spec) in e.params().iter().zip(e.effect().params()) {
                let amplitude = matches!(spec.kind, ParamKind::Amplitude | ParamKind::Strain);
                if amplitude && e.effect().name() != "trapezoid" {
                    assert_eq!(*v, 0.0, "{}.{}", e.effect().name(), spec.name);
                }
            }
        }
        let trap = &inst[1];
        assert_eq!(trap.effect().name(), "trapezoid");
        let h = 0.65 * 8.0_f64.min(95.0 / 2.0);
        assert_eq!(trap.params(), &[0.05 * h, h]);
    }

    /// Empty lists, duplicates and unknown names are errors naming the problem.
    #[test]
    fn bad_lists_are_rejected() {
        assert!(matches!(
            initial_effects(&[], &bar()),
            Err(FitError::NoEffects)
        ));
        let twice = vec!["curling".to_string(), "curling".to_string()];
        let e = initial_effects(&twice, &bar()).unwrap_err();
        assert!(e.to_string().contains("'curling' is listed twice"), "{e}");
        let e = initial_effects(&["curl".to_string()], &bar()).unwrap_err();
        assert!(e.to_string().contains("curl"), "{e}");
    }

    /// The same effect on two regions is two instances; twice on one region is an error
    /// naming it; a turned trapezoid starts from its own frame's extents.
    #[test]
    fn effects_on_regions() {
        let left = Cuboid::new([0.0; 3], [40.0, 20.0, 8.0]).unwrap();
        let right = Cuboid::new([55.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap();
        let mut a = EffectSpec::on("curling", &left);
        a.region = Some("left".into());
        let mut b = EffectSpec::on("curling", &right);
        b.region = Some("right".into());
        let inst = start_instances(&[a.clone(), b]).unwrap();
        assert_eq!(inst[0].params()[0], 0.29 * 40.0);
        assert_eq!(inst[1].region(), &right);
        let e = start_instances(&[a.clone(), a]).unwrap_err();
        assert!(e.to_string().contains("'left'"), "{e}");
        let tall = Cuboid::new([0.0; 3], [95.0, 20.0, 30.0]).unwrap();
        let mut t = EffectSpec::on("trapezoid", &tall);
        t.frame = Frame::TurnedZ90;
        let inst = start_instances(&[t.clone()]).unwrap();
        // local X is the CAD's Y (20 mm): h = 0.65 min(30, 20/2), not 0.65 min(30, 95/2)
        assert_eq!(inst[0].params()[1], 0.65 * 10.0);
        assert_eq!(inst[0].frame(), Frame::TurnedZ90);
        t.frame = Frame::Cad;
        assert_eq!(start_instances(&[t]).unwrap()[0].params()[1], 0.65 * 30.0);
    }

    /// A fit on regions models the field where regions meet as `simulate` and `compensate`
    /// apply it: the bar's curl, whose margin reaches into the tower, fades there; a fit
    /// without regions keeps EFFECTS.md's field, and so does a region no other material is
    /// near (the bar alone).
    #[test]
    fn regions_are_blended_into_the_cad_and_the_bounding_box_is_not() {
        let cad = crate::model::composites::composite_part("bar-with-tower")
            .unwrap()
            .unwrap();
        let bbox = cad.bounding_box();
        let bar = Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap();
        let mut spec = EffectSpec::on("curling", &bar);
        let plain = blended(
            &cad,
            &[spec.clone()],
            start_instances(&[spec.clone()]).unwrap(),
        );
        assert!(plain[0].blend().is_none());
        spec.region = Some("bar".into());
        let specs = [spec];
        let on_regions = blended(&cad, &specs, start_instances(&specs).unwrap());
        assert!(on_regions[0].blend().is_some());
        // the same parameters evaluate alike inside the bar and differ in the tower's strip
        let p = vec![27.0, 0.4, 0.25];
        let (a, b) = (
            plain[0].with_params(p.clone()).unwrap(),
            on_regions[0].with_params(p).unwrap(),
        );
        let (mut ra, mut rb) = (
            vec![crate::geometry::Vector3::zeros(); 3],
            vec![crate::geometry::Vector3::zeros(); 3],
        );
        let inside = crate::geometry::Point3::new(90.0, 10.0, 4.0);
        assert_eq!(
            a.displacement_and_rates(&inside, &mut ra),
            b.displacement_and_rates(&inside, &mut rb)
        );
        assert!(bbox.max[2] > 9.5);
        // 1.5 mm above the bar, inside the tower (x 25…50): faded to a sixth of the field
        let mut faded = 0;
        for i in 0..=50 {
            let strip = crate::geometry::Point3::new(25.5 + 0.48 * i as f64, 10.0, 9.5);
            let ua = a.displacement_and_rates(&strip, &mut ra);
            let ub = b.displacement_and_rates(&strip, &mut rb);
            assert!(
                ub.norm() <= 0.2 * ua.norm() + 1e-12,
                "{strip:?}: {ua:?} {ub:?}"
            );
            faded += usize::from(ua.norm() > 1e-4);
        }
        assert!(faded > 0, "the curl vanishes under the whole tower");
        let alone = crate::model::parts::reference_part("tensile-bar").unwrap();
        let b = blended(&alone, &specs, start_instances(&specs).unwrap());
        assert!(b[0].blend().is_none());
    }
}
