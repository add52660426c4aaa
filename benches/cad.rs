//! A real CAD, not a refined box (issue 21, item 5): what refining a CAD export to 0.5 mm
//! edges costs in time and peak memory, for the commands that refine it. Three CADs as
//! exporters write them: a 26,352-sliver box like the SolidWorks export of an AM benchmark
//! artefact (90×69×21 mm, slivers up to 113 mm long), the corpus's real CAD export (rear case,
//! 18,808 triangles) and a cylinder of 100:1 strips. For each, in this run:
//!
//! - the count before allocating (`split_count`) against what the uniform split into `n²` per
//!   triangle, which `warp` and `simulate` did before, would have made;
//! - the refinement and warp of `warpfit warp` in the library (`split_to_edge`, every vertex
//!   through the recipe), with the peak memory it adds (`VmHWM` after a reset through
//!   `/proc/self/clear_refs`), against two baselines: the compensation of the same CAD with
//!   the same recipe (`warpfit::compensate`, the adaptive refinement at 0.005 mm that handled
//!   such CADs all along), per output triangle, and the floor of only mapping as many
//!   vertices through the recipe;
//! - the commands `warpfit warp` and `warpfit simulate` (`--spacing 0.5`) as subprocesses
//!   with their peak resident set (polled), and `simulate` refusing the artefact (more than
//!   its 6,000,000 triangles) in one line.
//!
//! Targets (asserted; PASS / FAIL lines): a refused CAD peaks under 100 MB; `warp` peaks under
//! 100 MB + 400 bytes per output triangle; the refinement to an edge costs no more per output
//! triangle than the compensation's refinement. Run: `cargo bench --bench cad`.

#[path = "../tests/common/slivers.rs"]
#[allow(dead_code)]
mod slivers;

use std::path::Path;
use std::time::{Duration, Instant};

use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::refine::{split_count, split_to_edge};
use warpfit::geometry::Point3;
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::recipe::Recipe;

const EDGE: f64 = 0.5;

fn peak_rss_mb(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("VmRSS:"))?.to_string();
            line.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", b"5");
}

/// Curling and shrinkage over the part's bounding box.
fn warpage(cad: &TriMesh) -> Recipe {
    let bbox = cad.bounding_box();
    let l = bbox.max[0] - bbox.min[0];
    let inst = |name: &str, p: Vec<f64>| {
        EffectInstance::new(effect_by_name(name).expect("effect"), bbox, p).expect("params")
    };
    Recipe::new(vec![
        inst("curling", vec![0.3 * l, 0.005 * l, 0.003 * l]),
        inst("shrinkage", vec![0.004, 0.005, 0.003]),
    ])
}

fn write_recipe(path: &Path, recipe: &Recipe) {
    let effects: Vec<serde_json::Value> = recipe
        .items
        .iter()
        .map(|it| {
            let e = it.instance.effect();
            let params: serde_json::Map<String, serde_json::Value> = e
                .params()
                .iter()
                .zip(it.instance.params())
                .map(|(spec, v)| (spec.name.to_string(), serde_json::json!(v)))
                .collect();
            serde_json::json!({"effect": e.name(), "region": it.instance.region(), "params": params})
        })
        .collect();
    let text = serde_json::json!({"schema": "warpfit.fit/1", "effects": effects}).to_string();
    std::fs::write(path, text).expect("writes the recipe");
}

/// A `warpfit` subprocess: wall seconds, peak resident set (MB, polled), exit success,
/// standard error.
fn run_cli(args: &[&str]) -> (f64, f64, bool, String) {
    let t = Instant::now();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the warpfit binary runs");
    let pid = child.id().to_string();
    let mut peak = 0.0f64;
    let mut child = child;
    let status = loop {
        if let Some(mb) = peak_rss_mb(&pid) {
            peak = peak.max(mb);
        }
        if let Some(status) = child.try_wait().expect("waits") {
            break status;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    (t.elapsed().as_secs_f64(), peak, status.success(), err)
}

struct Row {
    name: &'static str,
    input: usize,
    output: usize,
    uniform: f64,
    count_s: f64,
    refine_s: f64,
    comp_s: f64,
    comp_output: usize,
    baseline_s: f64,
    lib_mb: f64,
    warp_s: f64,
    warp_mb: f64,
    sim: String,
}

fn case(name: &'static str, cad: &TriMesh, dir: &Path) -> Row {
    let recipe = warpage(cad);
    let longest = slivers::longest_edge(cad);
    let uniform = cad.triangles().len() as f64 * (longest / EDGE).ceil().powi(2);
    let t = Instant::now();
    let output = split_count(cad, EDGE, usize::MAX - 1);
    let count_s = t.elapsed().as_secs_f64();
    // the library's warp: split, map every vertex, one mesh
    let base = rss_mb();
    reset_peak_rss();
    let t = Instant::now();
    let split = split_to_edge(cad, EDGE, 20_000_000).expect("within the default limit");
    let moved: Vec<Point3> = split.vertices().iter().map(|p| recipe.map(p)).collect();
    let warped = TriMesh::new(moved, split.triangles().to_vec()).expect("a valid warp");
    let refine_s = t.elapsed().as_secs_f64();
    let lib_mb = peak_rss_mb("self").unwrap_or(f64::NAN) - base;
    assert_eq!(
        warped.triangles().len(),
        output,
        "{name}: the count is the refinement's"
    );
    // the baseline: the same number of vertices through the recipe alone
    let points: Vec<Point3> = split.vertices().to_vec();
    drop((split, warped));
    let t = Instant::now();
    let moved: Vec<Point3> = points.iter().map(|p| recipe.map(p)).collect();
    std::hint::black_box(moved);
    let baseline_s = t.elapsed().as_secs_f64();
    drop(points);
    // the compensation's refinement of the same CAD
    let t = Instant::now();
    let comp = warpfit::compensate(cad, &recipe, &warpfit::CompensateOptions::default())
        .expect("the compensation");
    let comp_s = t.elapsed().as_secs_f64();
    let comp_output = comp.mesh.triangles().len();
    drop(comp);
    // the commands
    let stl = dir.join(format!("{name}.stl"));
    warpfit::io::write_stl(&stl, cad).expect("writes the CAD");
    let r = dir.join(format!("{name}.recipe.json"));
    write_recipe(&r, &recipe);
    let out = dir.join(format!("{name}.warped.stl"));
    let s = |p: &Path| p.to_str().expect("UTF-8").to_string();
    let (warp_s, warp_mb, ok, err) = run_cli(&[
        "warp",
        "--cad",
        &s(&stl),
        "--recipe",
        &s(&r),
        "-o",
        &s(&out),
    ]);
    assert!(ok, "{name}: warp failed: {err}");
    let _ = std::fs::remove_file(&out);
    let ply = dir.join(format!("{name}.ply"));
    let (sim_s, sim_mb, ok, err) = run_cli(&[
        "simulate",
        "--cad",
        &s(&stl),
        "--recipe",
        &s(&r),
        "-o",
        &s(&ply),
        "--spacing",
        "0.5",
    ]);
    let sim = if ok {
        format!("{sim_s:.1} s, {sim_mb:.0} MB")
    } else {
        assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
        assert!(
            !ply.exists(),
            "{name}: a refused simulate left {}",
            ply.display()
        );
        println!(
            "{name}: simulate refused in {sim_s:.2} s, peak {sim_mb:.0} MB: {}",
            err.trim()
        );
        let pass = sim_mb < 100.0;
        println!(
            "{}: {name}: a refused CAD peaks at {sim_mb:.0} MB (target < 100)",
            verdict(pass)
        );
        assert!(pass, "{name}: the refusal peaked at {sim_mb:.0} MB");
        format!("refused ({sim_s:.2} s, {sim_mb:.0} MB)")
    };
    let _ = std::fs::remove_file(&ply);
    Row {
        name,
        input: cad.triangles().len(),
        output,
        uniform,
        count_s,
        refine_s,
        comp_s,
        comp_output,
        baseline_s,
        lib_mb,
        warp_s,
        warp_mb,
        sim,
    }
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "PASS"
    } else {
        "FAIL"
    }
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn main() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let rear = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/formats/stl/numpystl_stl_binary_rear_case.stl");
    let cases: [(&'static str, TriMesh); 3] = [
        ("artefact", slivers::artefact()),
        (
            "rear-case",
            warpfit::io::read_mesh(&rear).expect("the corpus file").mesh,
        ),
        (
            "cylinder",
            slivers::exported_cylinder([0.0; 3], 10.0, 10.0, 628),
        ),
    ];
    println!("load before {}", load());
    let rows: Vec<Row> = cases
        .iter()
        .map(|(n, cad)| case(n, cad, dir.path()))
        .collect();
    println!("load after {}", load());
    println!(
        "\n| CAD | triangles | at {EDGE} mm | uniform n² would be | count | refine + warp | per triangle | `compensate` (0.005 mm) | per triangle | map as many vertices | added peak | `warpfit warp` | peak | bytes / triangle | `warpfit simulate --spacing 0.5` |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut ok = true;
    for r in &rows {
        let per = r.refine_s * 1e9 / r.output as f64;
        let comp_per = r.comp_s * 1e9 / r.comp_output as f64;
        let per_tri = r.warp_mb * 1024.0 * 1024.0 / r.output as f64;
        println!(
            "| {} | {} | {} | {:.3e} | {:.2} s | {:.2} s | {per:.0} ns | {:.2} s, {} triangles | {comp_per:.0} ns | {:.2} s | {:.0} MB | {:.1} s | {:.0} MB | {:.0} | {} |",
            r.name, r.input, r.output, r.uniform, r.count_s, r.refine_s, r.comp_s, r.comp_output,
            r.baseline_s, r.lib_mb, r.warp_s, r.warp_mb, per_tri, r.sim
        );
        let mem = r.warp_mb < 100.0 + 400.0 * r.output as f64 / (1024.0 * 1024.0);
        let time = per <= comp_per;
        println!(
            "{}: {}: warp peak {:.0} MB for {} triangles (target < 100 MB + 400 B each)",
            verdict(mem),
            r.name,
            r.warp_mb,
            r.output
        );
        println!(
            "{}: {}: {per:.0} ns per triangle against the compensation's {comp_per:.0} (target: at most)",
            verdict(time),
            r.name
        );
        ok &= mem && time;
    }
    assert!(ok, "a target was missed (see the FAIL lines)");
}
