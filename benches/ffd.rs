//! FFD throughput: 1,000,000 points through the curling FFD (tensile bar 95×20×8 mm) and the
//! pincushion FFD (cube 50 mm), with 1 and 2 threads, beside the naive per-point
//! Cox–de Boor baseline (`Ffd::displacement_naive`) in the same run.
//!
//! `cargo bench --bench ffd` (release profile). Each figure is the best of `REPEATS` runs.
//! Methods:
//! - `naive de Boor`: every basis function by the Cox–de Boor recursion, every control point;
//! - `general triangular`: the non-zero functions by the triangular scheme for any order
//!   (`Ffd::displacement_any_order`);
//! - `Ffd batch` / `EffectInstance batch`: `displacement_batch`, which runs the unrolled
//!   fixed-order kernels on the span polynomials (the instance adds its region test and
//!   frame).
//!
//! Besides wall-clock points per second, the table gives points per CPU-second of the
//! process (from `/proc/self/task/*/schedstat`): on a shared machine other jobs stretch the
//! wall clock, not the CPU time. Ratios against the naive baseline of the same run are the
//! figures to compare.

use std::hint::black_box;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::{Cuboid, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};

const POINTS: usize = 1_000_000;
const REPEATS: usize = 7;
const SEED: u64 = 2015;

/// CPU time of each thread of this process so far, ns by thread id (Linux; None elsewhere).
fn cpu_ns() -> Option<std::collections::HashMap<String, u64>> {
    let mut out = std::collections::HashMap::new();
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let task = task.ok()?;
        // a thread may end between listing and reading: skip it
        let Ok(stat) = std::fs::read_to_string(task.path().join("schedstat")) else {
            continue;
        };
        let ns = stat.split_whitespace().next()?.parse::<u64>().ok()?;
        out.insert(task.file_name().to_string_lossy().to_string(), ns);
    }
    Some(out)
}

/// CPU seconds spent between two snapshots by the threads alive at the second.
fn cpu_between(
    a: &std::collections::HashMap<String, u64>,
    b: &std::collections::HashMap<String, u64>,
) -> f64 {
    b.iter()
        .map(|(tid, ns)| ns.saturating_sub(a.get(tid).copied().unwrap_or(0)))
        .sum::<u64>() as f64
        * 1e-9
}

/// Best wall time and best CPU time (s) of `REPEATS` runs, and the last result.
fn best_of(mut f: impl FnMut() -> Vec<Vector3>) -> (f64, Option<f64>, Vec<Vector3>) {
    let (mut wall, mut cpu) = (f64::INFINITY, None::<f64>);
    let mut out = Vec::new();
    for _ in 0..REPEATS {
        let c0 = cpu_ns();
        let t = Instant::now();
        out = black_box(f());
        wall = wall.min(t.elapsed().as_secs_f64());
        if let (Some(a), Some(b)) = (c0, cpu_ns()) {
            let c = cpu_between(&a, &b);
            cpu = Some(cpu.map_or(c, |v: f64| v.min(c)));
        }
    }
    (wall, cpu, out)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
}

fn main() {
    let cases = [
        (
            "curling",
            Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).expect("bar"),
        ),
        (
            "pincushion",
            Cuboid::new([0.0; 3], [50.0; 3]).expect("cube"),
        ),
    ];
    println!("FFD throughput, {POINTS} points (seed {SEED}), best of {REPEATS} runs");
    println!(
        "{:<11} {:<22} {:>3} {:>8} {:>9} {:>8} {:>12}",
        "effect", "method", "thr", "wall ms", "M pts/s", "× naive", "M pts/CPU-s"
    );
    for (name, cuboid) in cases {
        let effect = effect_by_name(name).expect("a catalogue effect");
        let inst = EffectInstance::new(effect, cuboid, effect.example(&cuboid))
            .expect("the example parameters are valid");
        let mut rng = ChaCha8Rng::seed_from_u64(SEED);
        let pts: Vec<Point3> = (0..POINTS)
            .map(|_| {
                Point3::new(
                    rng.random_range(cuboid.min[0]..cuboid.max[0]),
                    rng.random_range(cuboid.min[1]..cuboid.max[1]),
                    rng.random_range(cuboid.min[2]..cuboid.max[2]),
                )
            })
            .collect();
        let ffd = inst.ffd();
        for threads in [1, 2] {
            let pool = pool(threads);
            let per_point = |f: &(dyn Fn(&Point3) -> Vector3 + Sync)| {
                pool.install(|| {
                    best_of(|| {
                        pts.par_iter()
                            .with_min_len(warpfit::geometry::ffd::BATCH_CHUNK)
                            .map(f)
                            .collect()
                    })
                })
            };
            let naive = per_point(&|p| ffd.displacement_naive(p));
            let general = per_point(&|p| ffd.displacement_any_order(p));
            let batch = pool.install(|| best_of(|| ffd.displacement_batch(&pts)));
            let via_inst = pool.install(|| best_of(|| inst.displacement_batch(&pts)));
            // the fast paths agree with the baseline
            let worst = [&general.2, &batch.2, &via_inst.2]
                .iter()
                .flat_map(|r| naive.2.iter().zip(r.iter()))
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-12,
                "{name}: fast and naive differ by {worst:e} mm"
            );
            for (method, (wall, cpu, _)) in [
                ("naive de Boor", &naive),
                ("general triangular", &general),
                ("Ffd batch", &batch),
                ("EffectInstance batch", &via_inst),
            ] {
                let per_cpu = cpu
                    .map(|c| format!("{:.2}", POINTS as f64 / c / 1e6))
                    .unwrap_or_else(|| "-".into());
                println!(
                    "{:<11} {:<22} {:>3} {:>8.1} {:>9.2} {:>8.1} {:>12}",
                    name,
                    method,
                    threads,
                    wall * 1e3,
                    POINTS as f64 / wall / 1e6,
                    naive.0 / wall,
                    per_cpu
                );
            }
        }
    }
}
