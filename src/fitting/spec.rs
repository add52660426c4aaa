//! What to fit: a list of effect specifications — an effect placed on a cuboid of the CAD
//! frame, in a frame (the CAD's, or turned), optionally named after the region it covers —
//! and their instances at the effects' start values ([`crate::effects::Effect::start`]).
//! `warpfit fit --effects LIST` is every listed effect on the CAD's bounding box.

use super::FitError;
use crate::effects::{effect_by_name, EffectInstance, Frame, DEFAULT_MARGIN};
use crate::geometry::Cuboid;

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
}

impl EffectSpec {
    /// `effect` on `cuboid` in the CAD frame, no region.
    pub fn on(effect: &str, cuboid: &Cuboid) -> EffectSpec {
        EffectSpec {
            effect: effect.to_string(),
            cuboid: *cuboid,
            frame: Frame::Cad,
            region: None,
        }
    }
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
            e,
            s.cuboid,
            s.frame,
            DEFAULT_MARGIN,
            p,
        )?);
    }
    Ok(out)
}

/// Instances of the listed effects on the CAD's bounding box `cad`, at their start values.
pub fn initial_effects(names: &[String], cad: &Cuboid) -> Result<Vec<EffectInstance>, FitError> {
    start_instances(&on_bounding_box(names, cad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::{catalogue, ParamKind};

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
}
