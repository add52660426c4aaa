//! The commands the validation notebooks call (`notebooks/`), end to end through the binary,
//! against closed forms: `distance` (signed distances to a cube), `field` (curling's closed
//! form of EFFECTS.md §1 and its knot vector), `warp` (uniform shrinkage scales the bounding
//! box) and `register` (a simulated, unwarped scan registered to its true pose). Bad input
//! exits 1 with one line naming the file and leaves no output.

mod common;

use common::warpfit;

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

fn ok(args: &[&str]) -> String {
    let out = warpfit(args);
    assert!(
        out.status.success(),
        "warpfit {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// Rows of a CSV with a header line, as numbers.
fn read_csv(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).expect("the CSV is written");
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().expect("a number")).collect())
        .collect()
}

fn write_xyz(path: &Path, points: &[[f64; 3]]) {
    let text: String = points
        .iter()
        .map(|p| format!("{:?} {:?} {:?}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(path, text).expect("writes the points");
}

/// A one-effect recipe on the tensile bar's box 95 × 20 × 8 mm.
fn recipe(dir: &Path, effect: &str, params: Value) -> std::path::PathBuf {
    let path = dir.join(format!("{effect}.json"));
    let r = serde_json::json!({
        "schema": "warpfit.fit/1",
        "effects": [{"effect": effect, "region": {"min": [0.0, 0.0, 0.0], "max": [95.0, 20.0, 8.0]},
                     "params": params}],
    });
    std::fs::write(&path, r.to_string()).expect("writes the recipe");
    path
}

#[test]
fn distance_to_a_cube_is_the_closed_form_with_sign() {
    let dir = tempfile::tempdir().unwrap();
    let cube = dir.path().join("cube.stl");
    ok(&["part", "cube", "-o", s(&cube)]); // [0, 50]³
    let seed = 61;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pts: Vec<[f64; 3]> = (0..2000)
        .map(|_| std::array::from_fn(|_| rng.random_range(-20.0..70.0)))
        .collect();
    let xyz = dir.path().join("p.xyz");
    write_xyz(&xyz, &pts);
    let out = dir.path().join("d.csv");
    ok(&[
        "distance",
        "--mesh",
        s(&cube),
        "--points",
        s(&xyz),
        "-o",
        s(&out),
    ]);
    let rows = read_csv(&out);
    assert_eq!(rows.len(), pts.len());
    for (p, r) in pts.iter().zip(&rows) {
        // box SDF: outside, the distance to the clamped point; inside, minus the nearest face
        let q: Vec<f64> = p.iter().map(|v| v.clamp(0.0, 50.0)).collect();
        let outside = p
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let truth = if outside > 0.0 {
            outside
        } else {
            -p.iter()
                .map(|v| v.min(50.0 - v))
                .fold(f64::INFINITY, f64::min)
        };
        assert!(
            (r[0] - truth).abs() < 1e-9,
            "seed {seed}: point {p:?}: signed distance {} (closed form {truth})",
            r[0]
        );
        let foot = [r[1], r[2], r[3]];
        let reach = p
            .iter()
            .zip(&foot)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            (reach - truth.abs()).abs() < 1e-9,
            "seed {seed}: {p:?}: foot {foot:?}"
        );
    }
}

#[test]
fn field_is_curlings_closed_form_and_its_net_has_the_spec_knots() {
    let dir = tempfile::tempdir().unwrap();
    let (d, h1, h2) = (27.5, 0.42, 0.24);
    let r = recipe(
        dir.path(),
        "curling",
        serde_json::json!({"d": d, "h1": h1, "h2": h2}),
    );
    let seed = 62;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pts: Vec<[f64; 3]> = (0..2000)
        .map(|_| {
            [
                rng.random_range(0.0..95.0),
                rng.random_range(0.0..20.0),
                rng.random_range(0.0..8.0),
            ]
        })
        .collect();
    let xyz = dir.path().join("p.xyz");
    write_xyz(&xyz, &pts);
    let u_csv = dir.path().join("u.csv");
    let net = dir.path().join("net.json");
    ok(&[
        "field",
        "--recipe",
        s(&r),
        "--points",
        s(&xyz),
        "-o",
        s(&u_csv),
        "--net",
        s(&net),
    ]);
    for (p, u) in pts.iter().zip(read_csv(&u_csv)) {
        let sd = p[0].min(95.0 - p[0]);
        let zeta = p[2] / 8.0;
        let uz = if sd < d {
            (h1 * (1.0 - zeta) + h2 * zeta) * (1.0 - sd / d).powi(2)
        } else {
            0.0
        };
        assert!(
            u[0] == 0.0 && u[1] == 0.0 && (u[2] - uz).abs() < 1e-13,
            "seed {seed}: {p:?}: u {u:?}, closed form uz {uz}"
        );
    }
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&net).unwrap()).unwrap();
    let e = &v["effects"][0];
    assert_eq!(e["counts"], serde_json::json!([5, 2, 2]));
    assert_eq!(e["orders"], serde_json::json!([3, 2, 2]));
    assert_eq!(
        e["knots"][0],
        serde_json::json!([0.0, 0.0, 0.0, d, 95.0 - d, 95.0, 95.0, 95.0])
    );
    assert_eq!(e["displacements"].as_array().map(|a| a.len()), Some(20));
    assert_eq!(e["displacements"][0], serde_json::json!([0.0, 0.0, h1]));
    assert_eq!(e["displacements"][19], serde_json::json!([0.0, 0.0, h2]));
}

#[test]
fn warp_by_uniform_shrinkage_scales_the_box() {
    let dir = tempfile::tempdir().unwrap();
    let bar = dir.path().join("bar.stl");
    ok(&["part", "tensile-bar", "-o", s(&bar)]);
    let (sx, sy, sz) = (0.004, 0.005, 0.006);
    let r = recipe(
        dir.path(),
        "shrinkage",
        serde_json::json!({"sx": sx, "sy": sy, "sz": sz}),
    );
    let out = dir.path().join("warped.stl");
    ok(&[
        "warp",
        "--cad",
        s(&bar),
        "--recipe",
        s(&r),
        "-o",
        s(&out),
        "--max-edge",
        "4",
    ]);
    let info: Value = serde_json::from_str(&ok(&["info", "--json", s(&out)])).unwrap();
    let size: Vec<f64> = (0..3).map(|a| info["size"][a].as_f64().unwrap()).collect();
    for (a, (l, strain)) in [(95.0, sx), (20.0, sy), (8.0, sz)].iter().enumerate() {
        // float32 STL vertices: ~1e-5 mm
        assert!(
            (size[a] - l * (1.0 - strain)).abs() < 2e-5,
            "axis {a}: size {size:?}"
        );
    }
    assert_eq!(info["closed"], true);
}

#[test]
fn register_finds_the_true_pose_of_an_unwarped_scan() {
    let dir = tempfile::tempdir().unwrap();
    let slab = dir.path().join("slab.stl");
    ok(&["part", "slab", "-o", s(&slab)]);
    let r = dir.path().join("none.json");
    std::fs::write(
        &r,
        r#"{"schema": "warpfit.fit/1", "effects": [{"effect": "shrinkage",
            "region": {"min": [0, 0, 0], "max": [120, 30, 6]}, "params": {"sx": 0, "sy": 0, "sz": 0}}]}"#,
    )
    .unwrap();
    let scan = dir.path().join("scan.ply");
    let truth = dir.path().join("truth.json");
    ok(&[
        "simulate",
        "--cad",
        s(&slab),
        "--recipe",
        s(&r),
        "-o",
        s(&scan),
        "--seed",
        "63",
        "--spacing",
        "0.4",
        "--turn-deg",
        "40",
        "--offset",
        "120,-30,0",
        "--truth",
        s(&truth),
    ]);
    let reg = dir.path().join("reg.json");
    ok(&[
        "register",
        "--cad",
        s(&slab),
        "--scan",
        s(&scan),
        "-o",
        s(&reg),
    ]);
    let read = |p: &Path| {
        warpfit::model::fitfile::FitFile::read(p)
            .unwrap()
            .registration
            .to_isometry()
            .unwrap()
    };
    let (est, tru) = (read(&reg), read(&truth));
    // the slab's corners, under the box symmetry (a 180° turn about an axis through the
    // centre) that is closest: a rigid registration cannot tell those poses apart
    let cad = warpfit::geometry::Cuboid::new([0.0; 3], [120.0, 30.0, 6.0]).unwrap();
    let turns: [[bool; 3]; 4] = [
        [false, false, false],
        [true, true, false],
        [false, true, true],
        [true, false, true],
    ];
    let err = |flip: &[bool; 3]| {
        cad.corners()
            .iter()
            .map(|x| {
                let q = tru * (est.inverse() * x);
                let c: Vec<f64> = (0..3)
                    .map(|a| if flip[a] { cad.max[a] - q[a] } else { q[a] })
                    .collect();
                let q = warpfit::geometry::Point3::new(c[0], c[1], c[2]);
                (q - x).norm()
            })
            .fold(0.0, f64::max)
    };
    let e = turns.iter().map(err).fold(f64::INFINITY, f64::min);
    assert!(e < 0.01, "seed 63: corner error {e} mm");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&reg).unwrap()).unwrap();
    assert_eq!(v["effects"], serde_json::json!([]));
    assert!(v["icp"]["fitness"].as_f64().unwrap() > 0.95, "{}", v["icp"]);
    assert!(v["coarse_registration"]["rotation"].is_array());
}

#[test]
fn bad_input_is_one_line_naming_the_file_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let cube = dir.path().join("cube.stl");
    ok(&["part", "cube", "-o", s(&cube)]);
    let bad = dir.path().join("bad.xyz");
    std::fs::write(&bad, "1 2 3\n4 five 6\n").unwrap();
    let missing = dir.path().join("missing.json");
    let out = dir.path().join("out.csv");
    let cases: Vec<(Vec<&str>, &Path)> = vec![
        (
            vec![
                "distance",
                "--mesh",
                s(&cube),
                "--points",
                s(&bad),
                "-o",
                s(&out),
            ],
            &bad,
        ),
        (
            vec!["field", "--recipe", s(&missing), "--net", s(&out)],
            &missing,
        ),
        (
            vec![
                "warp",
                "--cad",
                s(&cube),
                "--recipe",
                s(&missing),
                "-o",
                s(&out),
            ],
            &missing,
        ),
        (
            vec![
                "register",
                "--cad",
                s(&cube),
                "--scan",
                s(&bad),
                "-o",
                s(&out),
            ],
            &bad,
        ),
    ];
    for (args, named) in cases {
        let o = warpfit(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(s(named)), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} left {}", out.display());
    }
}
