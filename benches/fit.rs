//! The joint fit of a 1,000,000-point scan of a curled, shrunk tensile bar (95 × 20 × 8 mm;
//! the truth of `scans/bar-curl-shrink`: curling d = 27.5 mm, h1 = 0.419, h2 = 0.244 mm and
//! shrinkage 0.34 / 0.38 / 0.52 %), against two baselines measured in the same process:
//! - one correspondence pass: `MeshDistance::closest_batch` of every point (CAD frame, true
//!   pose) on the nominal bar, the unit of work the fit repeats;
//! - a plain robust point-to-plane ICP (`registration::icp_point_to_plane`, default options)
//!   started from the true pose, the Open3D-like registration the issue compares with.
//!
//! Also timed alone: the global coarse registration (`registration::coarse_register`), the
//! fit's first stage, so that its share of the fit is known.
//!
//! The scan is all round (an upright and an upside-down simulated scan merged into one
//! scanner frame, as the sample scans' "all" coverage), σ = 0.015 mm, 0.5 % outliers, turned
//! 30° with a small tilt. Also timed: the whole `warpfit fit` command on that scan written as
//! a binary PLY (read, fit, fit file and plots), with its peak memory polled from
//! `/proc/PID/status` (VmHWM). The peak memory of this process is reset
//! (`/proc/self/clear_refs`, 5) before the library fit, so its VmHWM after it is the fit's.
//!
//! Run: `cargo bench --bench fit`. Times on a shared machine are noisy; the ratios to the
//! baselines of the same run are the figures.

use std::path::Path;
use std::time::{Duration, Instant};

use warpfit::fit::fitting::{fit, FitOptions, View};
use warpfit::fit::registration::{coarse_register, icp_point_to_plane, IcpOptions};
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::{Isometry3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::recipe::Recipe;
use warpfit::progress::NoProgress;
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

const SEED: u64 = 2026;
/// Profile spacing (mm) that gives about 10⁶ points for the two merged scans.
const SPACING: f64 = 0.31;

/// `VmHWM` (peak resident set) of a process, MB.
fn peak_rss_mb(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resets this process's peak resident set to the current one (Linux ≥ 4.0).
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", b"5").is_ok()
}

/// CPU seconds of this process (utime + stime, all threads) and of its waited-for children
/// (cutime + cstime), from `/proc/self/stat` in USER_HZ = 100 ticks per second (the Linux
/// ABI's fixed unit).
fn cpu_s() -> (f64, f64) {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return (f64::NAN, f64::NAN);
    };
    // fields after the parenthesised name: state is field 3, utime 14, stime 15, cutime 16,
    // cstime 17
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN))
        .collect();
    let get = |field: usize| f.get(field - 3).copied().unwrap_or(f64::NAN) / 100.0;
    (get(14) + get(15), get(16) + get(17))
}

/// Wall and CPU seconds of `f` (this process's threads).
fn timed<T>(f: impl FnOnce() -> T) -> (f64, f64, T) {
    let c = cpu_s().0;
    let t = Instant::now();
    let out = std::hint::black_box(f());
    (t.elapsed().as_secs_f64(), cpu_s().0 - c, out)
}

/// The truth: curling and shrinkage on the bar's bounding box.
fn truth(cad: &warpfit::geometry::mesh::TriMesh) -> Recipe {
    let bbox = cad.bounding_box();
    let inst = |name: &str, p: Vec<f64>| {
        EffectInstance::new(effect_by_name(name).expect("known effect"), bbox, p)
            .expect("valid parameters")
    };
    Recipe::new(vec![
        inst("curling", vec![27.5019, 0.41916, 0.24392]),
        inst("shrinkage", vec![0.003351, 0.003801, 0.005241]),
    ])
}

/// The all-round scan (scanner frame) and its true `scan_to_cad`.
fn all_round_scan(
    cad: &warpfit::geometry::mesh::TriMesh,
    recipe: &Recipe,
) -> (Vec<Point3>, Isometry3) {
    let scan = |upside_down: bool, seed: u64| {
        let opts = ScanOptions {
            seed,
            spacing: SPACING,
            max_edge: 1.0,
            pose: Some(TablePose {
                turn_deg: 30.0,
                tilt_deg: [0.8, -1.2],
                offset: Vector3::new(-150.0, 40.0, 2.0),
                upside_down,
            }),
            ..ScanOptions::default()
        };
        let s = simulate_scan(cad, recipe, &opts).expect("simulates");
        (s.points, s.scan_to_cad)
    };
    let (mut points, to_cad) = scan(false, SEED);
    let (second, second_to_cad) = scan(true, SEED + 1);
    let into_first = to_cad.inverse() * second_to_cad;
    points.extend(second.iter().map(|p| into_first * p));
    (points, to_cad)
}

/// Runs `warpfit fit` on the files; wall time, CPU time and the child's peak RSS (polled
/// VmHWM), MB.
fn run_cli(cad: &Path, scan: &Path, out: &Path) -> (f64, f64, Option<f64>) {
    let c = cpu_s().1;
    let t = Instant::now();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(["fit", "--cad"])
        .arg(cad)
        .arg("--scan")
        .arg(scan)
        .args(["--effects", "curling,shrinkage", "--quiet", "-o"])
        .arg(out)
        .spawn()
        .expect("the warpfit binary runs");
    let pid = child.id().to_string();
    let mut peak = None::<f64>;
    loop {
        if let Some(mb) = peak_rss_mb(&pid) {
            peak = Some(peak.map_or(mb, |p: f64| p.max(mb)));
        }
        match child.try_wait().expect("waits") {
            Some(status) => {
                assert!(status.success(), "warpfit fit failed: {status}");
                break;
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    }
    (t.elapsed().as_secs_f64(), cpu_s().1 - c, peak)
}

fn main() {
    let cad = warpfit::model::parts::reference_part("tensile-bar").expect("reference part");
    let recipe = truth(&cad);
    let (t_sim, _, (points, scan_to_cad)) = timed(|| all_round_scan(&cad, &recipe));
    println!(
        "scan: {} points (all round, seed {SEED}), simulated in {t_sim:.1} s; {} threads",
        points.len(),
        rayon::current_num_threads()
    );

    // baseline 1: one correspondence pass on the nominal mesh
    let target = MeshDistance::new(&cad).expect("closed CAD");
    let in_cad: Vec<Point3> = points.iter().map(|p| scan_to_cad * p).collect();
    let _ = target.closest_batch(&in_cad); // warm-up
    let (t_corr, c_corr, corr) = timed(|| target.closest_batch(&in_cad));
    let mean_abs = corr
        .iter()
        .map(|c| c.signed_distance.abs())
        .filter(|d| *d < 1.0)
        .sum::<f64>()
        / corr.len() as f64;
    drop((corr, in_cad));

    // baseline 2: plain robust point-to-plane ICP from the true pose
    let (t_icp, c_icp, icp) =
        timed(|| icp_point_to_plane(&points, &target, &scan_to_cad, &IcpOptions::default()));

    // the global search alone (the fit's coarse registration stage, part of the fit below)
    let (t_reg, c_reg, ranked) =
        timed(|| coarse_register(&points, &target, &cad.bounding_box()).expect("registers"));

    // the joint fit (library), after a warm-up on a tenth of the scan
    let names = vec!["curling".to_string(), "shrinkage".to_string()];
    let view = |pts: Vec<Point3>| View {
        name: "bar".into(),
        points: pts,
        weights: None,
        initial: None,
    };
    let warm: Vec<Point3> = points.iter().step_by(10).copied().collect();
    let _ = fit(
        &cad,
        &[view(warm)],
        &names,
        &FitOptions::default(),
        &NoProgress,
    )
    .expect("warm-up fit");
    let rss_before = peak_rss_mb("self");
    let reset = reset_peak_rss();
    let views = [view(points.clone())];
    let (t_fit, c_fit, f) =
        timed(|| fit(&cad, &views, &names, &FitOptions::default(), &NoProgress).expect("fits"));
    let rss_fit = peak_rss_mb("self");
    drop(views);

    // the whole command on the scan written as binary PLY
    // WARPFIT_BENCH_DIR keeps the files (for profiling, and for `benches/run` to reuse)
    let dir = tempfile::tempdir().expect("a temporary folder");
    let keep = std::env::var_os("WARPFIT_BENCH_DIR").map(std::path::PathBuf::from);
    let out_dir = keep.as_deref().unwrap_or(dir.path());
    std::fs::create_dir_all(out_dir).expect("creates WARPFIT_BENCH_DIR");
    let (cad_path, scan_path) = (out_dir.join("bar.stl"), out_dir.join("bar.ply"));
    warpfit::io::write_stl(&cad_path, &cad).expect("writes the CAD");
    warpfit::io::write_ply(&scan_path, &points, true).expect("writes the scan");
    let (t_cli, c_cli, rss_cli) = run_cli(&cad_path, &scan_path, &out_dir.join("fit.json"));

    // the fit's numbers against the truth, so that the times belong to a right answer
    for (fe, te) in f.effects.iter().zip(&recipe.items) {
        for (m, spec) in fe.instance.effect().params().iter().enumerate() {
            let fitted = match &fe.null_reason[m] {
                Some(_) => "null".to_string(),
                None => format!("{:.6}", fe.instance.params()[m]),
            };
            println!(
                "  {}.{}: truth {:.6}, fitted {fitted} ± {:.2e}",
                fe.instance.effect().name(),
                spec.name,
                te.instance.params()[m],
                fe.std_error[m].unwrap_or(f64::NAN)
            );
        }
    }
    // largest distance at the bar's corners between a pose and the truth, allowing the
    // pose turned 180° about the vertical centre line
    let corner_error = |pose: &Isometry3| {
        let bbox = cad.bounding_box();
        let c = bbox.center();
        let (straight, turned) = bbox
            .corners()
            .iter()
            .map(|x| {
                let q = scan_to_cad * (pose.inverse() * x);
                let turned = Point3::new(2.0 * c.x - q.x, 2.0 * c.y - q.y, q.z);
                ((q - x).norm(), (turned - x).norm())
            })
            .fold((0.0f64, 0.0f64), |a, b| (a.0.max(b.0), a.1.max(b.1)));
        straight.min(turned)
    };
    println!(
        "  registration: fit corner error {:.5} mm, ICP corner error {:.4} mm (allowing the 180° turn); fit rms {:.4} mm, {} of {} inliers; ICP: fitness {:.4}, inlier RMSE {:.4} mm, {} iterations{}",
        corner_error(&f.views[0].scan_to_cad),
        corner_error(&icp.scan_to_cad),
        f.rms,
        f.n_inliers,
        f.n_points,
        icp.fitness,
        icp.inlier_rmse,
        icp.iterations,
        if icp.converged { "" } else { " (not converged)" }
    );
    println!("  one correspondence pass: mean |distance| {mean_abs:.4} mm");
    println!(
        "  coarse registration: {} candidates, the best {:.4} mm from the truth at the corners (allowing the 180° turn) before the fit",
        ranked.len(),
        corner_error(&ranked[0].icp.scan_to_cad)
    );

    let mb = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.0} MB"));
    println!();
    println!("| step | wall s | CPU s | fit / step (wall) | fit / step (CPU) |");
    println!("|---|---|---|---|---|");
    let row = |name: &str, wall: f64, cpu: f64| {
        println!(
            "| {name} | {wall:.3} | {cpu:.2} | {:.2} | {:.2} |",
            t_fit / wall,
            c_fit / cpu
        );
    };
    row(
        &format!(
            "one correspondence pass (closest_batch, {} points)",
            points.len()
        ),
        t_corr,
        c_corr,
    );
    row("point-to-plane ICP from the true pose", t_icp, c_icp);
    row(
        "coarse registration (registration::coarse_register, part of the fit)",
        t_reg,
        c_reg,
    );
    row("joint fit (fitting::fit)", t_fit, c_fit);
    row(
        "`warpfit fit` command (PLY read, fit, fit file, plots)",
        t_cli,
        c_cli,
    );
    println!();
    println!(
        "peak RSS: library fit {} ({}; process before it {}), `warpfit fit` command {}",
        mb(rss_fit),
        if reset {
            "peak reset before the fit"
        } else {
            "peak NOT reset: includes the simulation"
        },
        mb(rss_before),
        mb(rss_cli)
    );
}
