//! Compensation of a 1,000,000-triangle CAD mesh (a uniformly refined tensile bar) with
//! curling + shrinkage (the truth of `scans/bar-curl-shrink`), against the baseline of only
//! mapping its vertices through the same map. Run: `cargo bench --bench compensate`.
//!
//! Times on a shared machine are noise; the ratio to the baseline, measured in the same
//! process, is the figure.

use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use warpfit::geometry::Point3;
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;
use warpfit::produce::compensation::{
    compensate, predict, CompensateOptions, CompensationMap, Method, PredictOptions,
};

/// Median wall time of `runs` calls, seconds.
fn median_time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut times = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let t = Instant::now();
        last = Some(std::hint::black_box(f()));
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[runs / 2], last.expect("runs > 0"))
}

fn main() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scans/bar-curl-shrink.truth.json");
    let fit = FitFile::read(&path).expect("truth file");
    let recipe = Recipe::from_fit(&fit, &path).expect("complete truth recipe");
    let bar = warpfit::model::parts::reference_part("tensile-bar").expect("reference part");
    // 12 n² triangles with n = 289: 1,002,252
    let diagonal = (95.0f64.powi(2) + 20.0f64.powi(2)).sqrt();
    let cad = bar.refined_uniform(diagonal / 289.0 * 1.0000001);
    println!(
        "mesh: {} triangles, {} vertices; recipe: curling + shrinkage; {} threads",
        cad.triangles().len(),
        cad.vertices().len(),
        rayon::current_num_threads()
    );
    let runs = 3;
    for method in [Method::Invert, Method::Negate] {
        let map = CompensationMap::new(&recipe, method);
        let (t_base, mapped) = median_time(runs, || {
            cad.vertices()
                .par_iter()
                .map(|x| map.compensate_point(x).expect("converges"))
                .collect::<Vec<Point3>>()
        });
        let opts = CompensateOptions {
            method,
            ..Default::default()
        };
        let (t_comp, c) = median_time(runs, || {
            compensate(&cad, &recipe, &opts).expect("compensates")
        });
        assert_eq!(
            c.mesh.vertices().len(),
            mapped.len().max(c.mesh.vertices().len())
        );
        println!(
            "{method}: map the vertices {t_base:.3} s; compensate (refinement check, {} → {} triangles, {} map evaluations) {t_comp:.3} s; ratio {:.2}",
            c.stats.input_triangles,
            c.stats.output_triangles,
            c.stats.map_evaluations,
            t_comp / t_base
        );
        if method == Method::Invert {
            let (t_pred, p) = median_time(1, || {
                predict(&cad, &c, &recipe, &PredictOptions::default()).expect("predicts")
            });
            println!(
                "predicted loop ({} samples): {t_pred:.3} s, ratio to the baseline {:.2}; RMS {:.4} → {:.6} mm",
                p.samples,
                t_pred / t_base,
                p.before.surface.rms,
                p.after.surface.rms
            );
        }
    }
}
