use super::*;
use crate::model::composites::composite_part;
use crate::model::fitfile::EffectRecord;
use crate::model::recipe::RecipeItem;
use crate::model::regions::propose;
use crate::produce::compensation::{compensate, predict, CompensateOptions, Method};

/// The true warpage of a composite: every proposed region's effects with the catalogue's
/// example values, superposed; and the recipe as a fit file.
fn truth(cad: &TriMesh) -> (Recipe, FitFile) {
    let regions = propose(cad).regions.resolve(cad).unwrap();
    let mut items = Vec::new();
    let mut records: Vec<EffectRecord> = Vec::new();
    for r in &regions {
        for inst in r.example_instances().unwrap() {
            records.push(r.record(&inst));
            items.push(RecipeItem {
                instance: inst,
                factor: 1.0,
            });
        }
    }
    (
        crate::model::regions::blend_recipe(cad, &Recipe { items }),
        FitFile::new(records),
    )
}

/// Planted truth on the three composites, two bodies in one file and a held-out part (a
/// frame with a rib and a block on its end, which the proposer and the blend were not tuned
/// on): the compensated composite, printed through the true warpage, deviates by at most 5 %
/// RMS and 10 % max of the uncompensated print, over the part and over each region; the
/// output is closed. The truth is blended into the material (effects fade out over their
/// margin where it reaches into a neighbouring feature), as `compensate` models it.
#[test]
fn compensated_composites_print_within_five_percent_rms_and_ten_percent_max() {
    let b = |min: [f64; 3], max: [f64; 3]| Cuboid { min, max };
    let union = |boxes: &[Cuboid]| crate::model::composites::union_of_boxes(boxes).unwrap();
    let two_bodies = union(&[
        b([0.0; 3], [95.0, 20.0, 8.0]),
        b([120.0, 0.0, 0.0], [170.0, 50.0, 50.0]),
    ]);
    // held out: a frame 110 × 50 × 8 with walls 8 mm, a rib across its middle, and a block
    // 25 × 30 × 25 on its end
    let held_out = union(&[
        b([0.0; 3], [110.0, 8.0, 8.0]),
        b([0.0, 42.0, 0.0], [110.0, 50.0, 8.0]),
        b([0.0, 8.0, 0.0], [8.0, 42.0, 8.0]),
        b([102.0, 8.0, 0.0], [110.0, 42.0, 8.0]),
        b([51.0, 8.0, 0.0], [59.0, 42.0, 8.0]),
        b([110.0, 10.0, 0.0], [135.0, 40.0, 25.0]),
    ]);
    let named = |n: &str| composite_part(n).unwrap().unwrap();
    for (name, cad) in [
        ("bar-with-tower", named("bar-with-tower")),
        ("l-bracket", named("l-bracket")),
        ("benchmark", named("benchmark")),
        ("two bodies", two_bodies),
        ("frame with a rib and a block", held_out),
    ] {
        let (recipe, fit) = truth(&cad);
        assert!(recipe.items.len() >= 2, "{name}");
        let fits = vec![(PathBuf::from(format!("{name}.json")), fit)];
        let regions = check_regions(&cad, &fits).unwrap();
        let comp = compensate(
            &cad,
            &recipe,
            &CompensateOptions {
                method: Method::Invert,
                ..CompensateOptions::default()
            },
        )
        .unwrap();
        assert!(comp.mesh.is_closed(), "{name}");
        let opts = PredictOptions::default();
        let whole = predict(&cad, &comp, &recipe, &opts).unwrap();
        let (rms, max) = whole.ratios();
        eprintln!(
            "{name}: before RMS {:.4} max {:.4} mm; after {:.5} / {:.5} mm ({:.2} %, {:.2} %)",
            whole.before.surface.rms,
            whole.before.surface.max,
            whole.after.surface.rms,
            whole.after.surface.max,
            100.0 * rms,
            100.0 * max
        );
        assert!(rms <= 0.05 && max <= 0.10, "{name}: {rms} {max}");
        let per = predict_regions(&cad, &comp, &recipe, &regions, &opts).unwrap();
        assert_eq!(per.len(), regions.len());
        for r in &per {
            let (rms, max) = r.ratios();
            eprintln!(
                "  {}: {} samples, before {:.4}/{:.4}, after {:.5}/{:.5} mm",
                r.name, r.samples, r.before.rms, r.before.max, r.after.rms, r.after.max
            );
            assert!(r.samples > 100, "{name} {}", r.name);
            assert!(r.before.max > 0.0);
            assert!(rms <= 0.05 && max <= 0.10, "{name} {}: {rms} {max}", r.name);
        }
    }
}

#[test]
fn a_region_outside_the_cad_is_an_error_naming_it() {
    let cad = composite_part("bar-with-tower").unwrap().unwrap();
    let (_, mut fit) = truth(&cad);
    let path = PathBuf::from("R.json");
    fit.effects[1].region.max[2] = 40.0;
    let name = fit.effects[1].name.clone().unwrap();
    let e = check_regions(&cad, &[(path.clone(), fit.clone())])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("R.json: effect 1 ("), "{e}");
    assert!(
        e.contains(&format!("region '{name}'")) && e.contains("outside body 0"),
        "{e}"
    );
    fit.effects[1].body = None;
    fit.effects[1].region.min[2] = 35.0;
    let e = check_regions(&cad, &[(path.clone(), fit.clone())])
        .unwrap_err()
        .to_string();
    assert!(e.contains("lies outside the CAD"), "{e}");
    fit.effects[1].body = Some(3);
    let e = check_regions(&cad, &[(path, fit)]).unwrap_err().to_string();
    assert!(e.contains("is on body 3, but the CAD has 1"), "{e}");
}

/// A part of one feature, and each body alone, keep EFFECTS.md's field: blending a recipe
/// into their CAD changes nothing, and on a composite only the instances whose margin meets
/// another feature fade.
#[test]
fn blending_leaves_single_features_alone() {
    for name in crate::model::parts::PART_NAMES {
        let cad = crate::model::parts::reference_part(name).unwrap();
        let (recipe, _) = truth(&cad);
        assert!(!recipe.items.is_empty());
        assert!(
            recipe.items.iter().all(|it| it.instance.blend().is_none()),
            "{name}"
        );
    }
    let cad = composite_part("bar-with-tower").unwrap().unwrap();
    let (recipe, _) = truth(&cad);
    let blended: Vec<&str> = recipe
        .items
        .iter()
        .filter(|it| it.instance.blend().is_some())
        .map(|it| it.instance.effect().name())
        .collect();
    // the bar's curl and the tower's effects meet each other; the body's shrinkage meets
    // nothing
    assert!(
        blended.contains(&"curling") && blended.contains(&"trapezoid"),
        "{blended:?}"
    );
    assert!(!blended.contains(&"shrinkage"), "{blended:?}");
}
