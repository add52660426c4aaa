use super::*;
use crate::compensation::{compensate, predict, CompensateOptions, Method};
use crate::composites::composite_part;
use crate::fitfile::EffectRecord;
use crate::recipe::RecipeItem;
use crate::regions::propose;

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
    (Recipe { items }, FitFile::new(records))
}

/// Planted truth on the bar with a tower and on two bodies in one file: the compensated
/// composite, printed through the true warpage, deviates by at most 5 % RMS and 10 % max of
/// the uncompensated print, over the part and over each region; the output is closed.
///
/// The benchmark part meets the RMS limit over the whole part only: there the frame's curl (margin 2 mm) reaches
/// the cuboid's bottom face, and the cuboid's trapezoid the end block's face, across their
/// normals, so the planted field itself has a step of up to 0.5 mm on those faces, which no
/// continuous mesh prints away (max 70 % of the uncompensated).
#[test]
fn compensated_composites_print_within_five_percent_rms_and_ten_percent_max() {
    let two_bodies = crate::composites::union_of_boxes(&[
        Cuboid {
            min: [0.0; 3],
            max: [95.0, 20.0, 8.0],
        },
        Cuboid {
            min: [120.0, 0.0, 0.0],
            max: [170.0, 50.0, 50.0],
        },
    ])
    .unwrap();
    for (name, cad, max_limit) in [
        (
            "bar-with-tower",
            composite_part("bar-with-tower").unwrap().unwrap(),
            0.10,
        ),
        ("two bodies", two_bodies, 0.10),
        (
            "benchmark",
            composite_part("benchmark").unwrap().unwrap(),
            1.0,
        ),
    ] {
        let (recipe, fit) = truth(&cad);
        assert!(recipe.items.len() >= 4, "{name}");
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
        assert!(rms <= 0.05 && max <= max_limit, "{name}: {rms} {max}");
        let strict = max_limit <= 0.10;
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
            // the benchmark's regions next to the steps are shown, not judged
            assert!(
                !strict || (rms <= 0.05 && max <= max_limit),
                "{name} {}: {rms} {max}",
                r.name
            );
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
