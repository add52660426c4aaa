//! The lead on real scans (issue 21, item 7): `warpfit register` against Open3D's global
//! registration (FPFH + RANSAC, refined by point-to-plane ICP) on the real partial scans the
//! project holds with a reference surface, both in this run, scan by scan.
//!
//! The scans are the Stanford bunny's range scans that `tests/registration.rs` registers,
//! against the bunny's zipper reconstruction (`ply/tinyply_bunny.ply`, an open mesh), all in
//! `tests/data/formats/` and read in m, written here in mm:
//!
//! - `bun045`: MeshLab's re-export of the 45° range scan (40,097 points), truth Stanford's
//!   `bun.conf`;
//! - `bun0`: PCL's 397-point subsample of the 0° view, which lies in the reconstruction's
//!   frame (truth: the identity);
//! - `bun4`: PCL's 361-point subsample of the 45° view (truth: `bun.conf`'s bun045 line).
//!
//! Not here: `pcd/pcl_bunny.pcd` is `bun0` again (the same 397 points to 10⁻⁸ m), the E57
//! bunnies are points of the reconstruction itself (90 % within 1 µm of it: not a scan),
//! and the other range scans of the bunny and its structured-light Pawn are not in
//! the project's data.
//!
//! Both sides read the same files: the reconstruction as an STL and each scan as a PLY of
//! points, mm. Per run and scan, in turn:
//!
//! - warpfit: the command `warpfit register --cad CAD.stl --scan SCAN.ply -o REG.json -q` as
//!   a subprocess (the binary cargo builds for this bench: `target/release/warpfit`, or
//!   under `CARGO_TARGET_DIR`), wall time from spawn to exit;
//! - Open3D: `benches/open3d_global.py` in the notebooks' virtual environment
//!   (`notebooks/.venv`, made by `NOTEBOOKS_SETUP_ONLY=1 notebooks/run` when missing), the
//!   time it measures from reading the files to the refined pose (its interpreter's start
//!   and `import open3d` not counted), its random generator seeded by the run.
//!
//! Each pose is compared with the truth by the largest distance a corner of the
//! reconstruction's bounding box moves (`pose_distance`). The bench fails (non-zero exit)
//! when a warpfit pose is wrong: more than 1 mm from the truth, fitness under 0.9 or inlier
//! RMSE over 0.5 mm (the bounds of `tests/registration.rs`); a wrong Open3D pose is counted
//! in the table. A lost lead (warpfit's median not below Open3D's) prints FAIL but does not
//! fail the bench: timings on 2 shared cores are noisy.
//!
//! Run: `cargo bench --bench real`. `WARPFIT_BENCH_RUNS=N` (default 5, at least 3) sets the
//! runs per side; `WARPFIT_BENCH_DIR=DIR` keeps the files.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use warpfit::fit::registration::verify::pose_distance;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Cuboid, Isometry3, Point3, Vector3};

/// Pose bounds of `tests/registration.rs`: mm at the corners, fitness, inlier RMSE (mm).
const MAX_POSE_ERROR: f64 = 1.0;
const MIN_FITNESS: f64 = 0.9;
const MAX_RMSE: f64 = 0.5;

fn formats() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/formats")
}

/// `bun.conf`: "bmesh bun045.ply tx ty tz qx qy qz qw" (m); p_recon = R p_scan + t with R
/// the rotation of the conjugate quaternion (scanalyze's convention), in mm.
fn bun045_conf() -> Isometry3 {
    Isometry3::from_parts(
        Translation3::new(-0.0520211e3, -0.000383981e3, -0.0109223e3),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            0.955586,
            -0.00548449,
            0.294635,
            0.0038555,
        )),
    )
}

/// One real scan with its truth, written in mm.
struct Case {
    name: &'static str,
    source: &'static str,
    points: usize,
    path: PathBuf,
    truth: Isometry3,
}

/// Writes the reconstruction as an STL and the scans as PLY files, all in mm, into `dir`.
fn prepare(dir: &Path) -> (PathBuf, Cuboid, Vec<Case>) {
    let ply = warpfit::io::ply::read_ply_mesh(&formats().join("ply/tinyply_bunny.ply"))
        .expect("reads the reconstruction");
    let vertices = ply.vertices.iter().map(|p| p * 1000.0).collect();
    let triangles = ply
        .triangles
        .into_iter()
        .filter(|[a, b, c]| a != b && b != c && a != c)
        .collect();
    let mesh = TriMesh::new(vertices, triangles).expect("a valid mesh");
    let cad = dir.join("bun_zipper.stl");
    warpfit::io::write_stl(&cad, &mesh).expect("writes the STL");
    let bbox = warpfit::io::read_mesh(&cad)
        .expect("reads the STL back")
        .mesh
        .bounding_box();
    let cases = [
        (
            "bun045",
            "ply/minisal_bunny045_meshlab_vcg_reexport.ply",
            bun045_conf(),
        ),
        ("bun0", "pcd/pcl_bun0.pcd", Isometry3::identity()),
        ("bun4", "pcd/pcl_bun4.pcd", bun045_conf()),
    ];
    let cases = cases
        .into_iter()
        .map(|(name, source, truth)| {
            // the range scan's vertices are its measurements (`read_scan` would sample the
            // interiors of its long triangles too)
            let file = formats().join(source);
            let read = if source.ends_with(".ply") {
                warpfit::io::ply::read_ply(&file)
            } else {
                warpfit::io::read_scan(&file)
            };
            let points: Vec<Point3> = read
                .expect("reads the scan")
                .iter()
                .map(|p| Point3::from(p.coords * 1000.0))
                .collect();
            let path = dir.join(format!("{name}.ply"));
            warpfit::io::write_ply(&path, &points, true).expect("writes the scan");
            Case {
                name,
                source,
                points: points.len(),
                path,
                truth,
            }
        })
        .collect();
    (cad, bbox, cases)
}

/// One registration's outcome: seconds, the pose, the pose's distance from the truth (mm),
/// and for warpfit its fitness and inlier RMSE.
struct Outcome {
    seconds: f64,
    error: f64,
    fitness: f64,
    rmse: f64,
}

fn pose_of(rotation: &serde_json::Value, translation: &serde_json::Value) -> Isometry3 {
    let m = |i: usize, j: usize| rotation[i][j].as_f64().expect("a rotation entry");
    let r = Matrix3::from_fn(m);
    let t = Vector3::from_fn(|i, _| translation[i].as_f64().expect("a translation entry"));
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
    )
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).expect("reads the JSON output");
    serde_json::from_str(&text).expect("valid JSON")
}

fn run_checked(cmd: &mut Command, what: &str) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn warpfit_register(cad: &Path, case: &Case, out: &Path, bbox: &Cuboid) -> Outcome {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_warpfit"));
    cmd.args(["-q", "register", "--cad"])
        .arg(cad)
        .arg("--scan")
        .arg(&case.path)
        .arg("-o")
        .arg(out);
    let t = Instant::now();
    run_checked(&mut cmd, "warpfit register");
    let seconds = t.elapsed().as_secs_f64();
    let reg = read_json(out);
    let pose = pose_of(
        &reg["registration"]["rotation"],
        &reg["registration"]["translation"],
    );
    Outcome {
        seconds,
        error: pose_distance(&pose, &case.truth, bbox),
        fitness: reg["icp"]["fitness"].as_f64().unwrap_or(f64::NAN),
        rmse: reg["icp"]["inlier_rmse"].as_f64().unwrap_or(f64::NAN),
    }
}

/// Open3D's run through `benches/open3d_global.py`; also its version.
fn open3d_register(
    python: &Path,
    cad: &Path,
    case: &Case,
    out: &Path,
    bbox: &Cuboid,
    seed: usize,
) -> (Outcome, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/open3d_global.py");
    let mut cmd = Command::new(python);
    cmd.arg(script)
        .arg("--cad")
        .arg(cad)
        .arg("--scan")
        .arg(&case.path)
        .args(["--seed", &seed.to_string(), "-o"])
        .arg(out);
    run_checked(&mut cmd, "benches/open3d_global.py");
    let res = read_json(out);
    let run = &res["runs"][0];
    let t = &run["transformation"];
    let rotation = serde_json::json!([
        [t[0][0], t[0][1], t[0][2]],
        [t[1][0], t[1][1], t[1][2]],
        [t[2][0], t[2][1], t[2][2]]
    ]);
    let translation = serde_json::json!([t[0][3], t[1][3], t[2][3]]);
    let pose = pose_of(&rotation, &translation);
    let outcome = Outcome {
        seconds: run["seconds"].as_f64().expect("seconds"),
        error: pose_distance(&pose, &case.truth, bbox),
        fitness: run["fitness"].as_f64().unwrap_or(f64::NAN),
        rmse: run["inlier_rmse"].as_f64().unwrap_or(f64::NAN),
    };
    (outcome, res["open3d"].as_str().unwrap_or("?").to_string())
}

/// The notebooks' Python, the environment made first when it is missing.
fn python() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = root.join("notebooks/.venv/bin/python");
    if !py.exists() {
        println!("making the notebooks' environment: NOTEBOOKS_SETUP_ONLY=1 notebooks/run");
        run_checked(
            Command::new(root.join("notebooks/run"))
                .env("NOTEBOOKS_SETUP_ONLY", "1")
                .current_dir(root),
            "NOTEBOOKS_SETUP_ONLY=1 notebooks/run",
        );
    }
    py
}

/// (min, median, max).
fn spread(values: &[f64]) -> (f64, f64, f64) {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    (v[0], median, v[n - 1])
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "?".into())
}

/// Every run of one scan, warpfit and Open3D in turn.
struct Runs {
    warpfit: Vec<Outcome>,
    open3d: Vec<Outcome>,
}

/// The table row and verdicts of one scan; whether warpfit's poses were right.
fn report(case: &Case, runs: &Runs) -> (String, String, bool) {
    let secs = |o: &[Outcome]| o.iter().map(|x| x.seconds).collect::<Vec<_>>();
    let (w_lo, w_med, w_hi) = spread(&secs(&runs.warpfit));
    let (o_lo, o_med, o_hi) = spread(&secs(&runs.open3d));
    let w_err = runs.warpfit.iter().map(|o| o.error).fold(0.0, f64::max);
    let (_, o_err, o_err_max) = spread(&runs.open3d.iter().map(|o| o.error).collect::<Vec<_>>());
    let o_wrong = runs
        .open3d
        .iter()
        .filter(|o| o.error.is_nan() || o.error > MAX_POSE_ERROR)
        .count();
    let w_ok = runs
        .warpfit
        .iter()
        .all(|o| o.error <= MAX_POSE_ERROR && o.fitness >= MIN_FITNESS && o.rmse <= MAX_RMSE);
    let w = &runs.warpfit[0];
    let ratio = w_med / o_med;
    let row = format!(
        "| {} | {} | {w_med:.2} ({w_lo:.2}–{w_hi:.2}) | {o_med:.2} ({o_lo:.2}–{o_hi:.2}) | {ratio:.2} | {w_err:.3} (fitness {:.4}, RMSE {:.3}) | {o_err:.3} (max {o_err_max:.3}; {o_wrong} of {} wrong) |",
        case.name,
        case.points,
        w.fitness,
        w.rmse,
        runs.open3d.len(),
    );
    let lead = if w_med < o_med { "PASS" } else { "FAIL" };
    let mut verdict = format!(
        "{lead}: {}: warpfit's median {w_med:.2} s is {ratio:.2} of Open3D's {o_med:.2} s (target: below 1)",
        case.name
    );
    if !w_ok {
        verdict.push_str(&format!(
            "\nWRONG POSE: {}: warpfit {w_err:.3} mm from the truth (bound {MAX_POSE_ERROR} mm), fitness {:.4} (at least {MIN_FITNESS}), RMSE {:.3} mm (at most {MAX_RMSE})",
            case.name, w.fitness, w.rmse
        ));
    }
    (row, verdict, w_ok)
}

fn main() {
    let runs: usize = std::env::var("WARPFIT_BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
        .max(3);
    let tmp = tempfile::tempdir().expect("a temporary folder");
    let keep = std::env::var_os("WARPFIT_BENCH_DIR").map(PathBuf::from);
    let dir = keep.as_deref().unwrap_or(tmp.path());
    std::fs::create_dir_all(dir).expect("creates the bench folder");
    let python = python();
    let (cad, bbox, cases) = prepare(dir);
    let load_before = load();
    let mut version = String::from("?");
    let mut all = Vec::new();
    for case in &cases {
        let mut r = Runs {
            warpfit: Vec::new(),
            open3d: Vec::new(),
        };
        for k in 0..runs {
            let w = warpfit_register(
                &cad,
                case,
                &dir.join(format!("{}.reg.json", case.name)),
                &bbox,
            );
            let out = dir.join(format!("{}.open3d.json", case.name));
            let (o, v) = open3d_register(&python, &cad, case, &out, &bbox, k + 1);
            println!(
                "{} run {}: warpfit {:.2} s ({:.3} mm), Open3D {:.2} s ({:.3} mm)",
                case.name,
                k + 1,
                w.seconds,
                w.error,
                o.seconds,
                o.error
            );
            version = v;
            r.warpfit.push(w);
            r.open3d.push(o);
        }
        all.push(r);
    }
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "\nmachine: {cpus} CPUs, {}; load average {load_before} before, {} after; Open3D {version}",
        cpu_model(),
        load()
    );
    println!("reference: the bunny's zipper reconstruction (tinyply_bunny.ply), {runs} runs per side, seconds as median (min–max)\n");
    println!("| scan | points | warpfit median s | Open3D median s | warpfit / Open3D | warpfit pose error mm | Open3D pose error mm, median |");
    println!("|---|---|---|---|---|---|---|");
    let mut ok = true;
    let mut verdicts = Vec::new();
    for (case, r) in cases.iter().zip(&all) {
        let (row, verdict, good) = report(case, r);
        println!("{row}");
        verdicts.push(verdict);
        ok &= good;
    }
    println!();
    for (case, v) in cases.iter().zip(&verdicts) {
        println!("{v}   [{}]", case.source);
    }
    assert!(ok, "a warpfit pose is wrong (see the WRONG POSE lines)");
}
