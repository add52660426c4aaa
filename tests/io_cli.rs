//! `warpfit info` and `warpfit part` end to end: the sample scans load with the point counts
//! of their truth files, every kind of bad input gets a one-line error naming the file and
//! a non-zero exit, PLY variants written by hand read back exactly, and `part` writes
//! closed meshes or nothing.

mod common;

use common::warpfit;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn info_json(path: &Path) -> serde_json::Value {
    let out = warpfit(&["info", "--json", path.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "info {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("info --json prints JSON")
}

fn scans_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scans")
}

#[test]
fn sample_scans_load_with_the_point_counts_of_their_truth_files() {
    let dir = scans_dir();
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        let Some(case) = name.strip_suffix(".truth.json") else {
            continue;
        };
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        // every view's scan with its count; the single-view files also state `points`
        let mut views: Vec<(String, u64)> = truth["views"]
            .as_array()
            .map(|v| {
                v.iter()
                    .map(|v| {
                        (
                            v["scan"].as_str().unwrap().to_string(),
                            v["points"].as_u64().unwrap(),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        if let (Some(scan), Some(points)) = (truth["scan"].as_str(), truth["points"].as_u64()) {
            if !views.iter().any(|(s, _)| s == scan) {
                views.push((scan.to_string(), points));
            }
        }
        assert!(!views.is_empty(), "{case}: no scan in the truth file");
        for (scan, points) in views {
            let info = info_json(&dir.join(&scan));
            assert_eq!(info["points"].as_u64(), Some(points), "{scan}");
            let (min, max) = (&info["min"], &info["max"]);
            for a in 0..3 {
                assert!(
                    min[a].as_f64().unwrap() < max[a].as_f64().unwrap(),
                    "{scan}"
                );
            }
            checked += 1;
        }
        let cad = info_json(&dir.join(truth["cad"].as_str().unwrap()));
        assert_eq!(cad["closed"], true, "{case}");
        assert_eq!(cad["min"], serde_json::json!([0.0, 0.0, 0.0]), "{case}");
    }
    assert_eq!(checked, 7, "six cases, one of them with two views");
    let xyz = info_json(&dir.join("bar-curl.xyz"));
    assert_eq!(xyz["points"], 50_000);
}

/// A binary little-endian PLY header for `n` float vertices.
fn ply_header(format: &str, n: usize, props: &str) -> Vec<u8> {
    format!("ply\nformat {format} 1.0\nelement vertex {n}\n{props}end_header\n").into_bytes()
}

const FLOAT_XYZ: &str = "property float x\nproperty float y\nproperty float z\n";

fn binary_stl(n_announced: u32, triangles: &[[[f32; 3]; 3]]) -> Vec<u8> {
    let mut b = vec![0u8; 80];
    b.extend_from_slice(&n_announced.to_le_bytes());
    for t in triangles {
        b.extend_from_slice(&[0u8; 12]);
        for c in t {
            for x in c {
                b.extend_from_slice(&x.to_le_bytes());
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    b
}

#[test]
fn bad_inputs_get_one_line_naming_the_file_and_a_nonzero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let tri = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let mut truncated_stl = binary_stl(3, &[tri, tri, tri]);
    truncated_stl.truncate(84 + 50 * 2 + 10);
    let mut truncated_ply = ply_header("binary_little_endian", 100, FLOAT_XYZ);
    truncated_ply.extend(std::iter::repeat_n(0u8, 12 * 40 + 5));
    let mut nan_ply = ply_header("binary_little_endian", 3, FLOAT_XYZ);
    for v in [1.0f32, 2.0, 3.0, 4.0, f32::NAN, 6.0, 7.0, 8.0, 9.0] {
        nan_ply.extend_from_slice(&v.to_le_bytes());
    }
    let mut short_ascii_ply = ply_header("ascii", 10, FLOAT_XYZ);
    short_ascii_ply.extend_from_slice(b"1 2 3\n4 5 6\n7 8 9\n");
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty.stl", vec![], "empty file"),
        ("empty.ply", vec![], "empty file"),
        ("empty.xyz", vec![], "empty file"),
        ("truncated.stl", truncated_stl, "3 triangles (234 bytes)"),
        (
            "truncated.ply",
            truncated_ply,
            "promises 100 'vertex' elements",
        ),
        ("nan.ply", nan_ply, "vertex 1 has a non-finite coordinate"),
        ("nan.xyz", b"1 2 3\n4 nan 6\n".to_vec(), "line 2: y = 'nan'"),
        ("short.ply", short_ascii_ply, "ends after 3"),
        ("none.stl", binary_stl(0, &[]), "no triangles"),
        (
            "ascii-none.stl",
            b"solid empty\nendsolid empty\n".to_vec(),
            "no triangles",
        ),
        (
            "garbage.xyz",
            b"# scan\n1 2 3\n4 5 6\n7 8 @!\n".to_vec(),
            "line 4: z = '@!' is not a number",
        ),
        (
            "flat.stl",
            binary_stl(1, &[[tri[0], tri[1], [2.0, 0.0, 0.0]]]),
            "degenerate",
        ),
        (
            "noz.ply",
            [
                ply_header("ascii", 1, "property float x\nproperty float y\n"),
                b"1 2\n".to_vec(),
            ]
            .concat(),
            "no property 'z'",
        ),
    ];
    for (name, bytes, expect) in &cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        check_failure(&["info", path.to_str().unwrap()], name, expect);
        check_failure(&["info", "--json", path.to_str().unwrap()], name, expect);
    }
    let missing = dir.path().join("missing.ply");
    check_failure(
        &["info", missing.to_str().unwrap()],
        "missing.ply",
        "No such file",
    );
    let missing = dir.path().join("missing.stl");
    check_failure(
        &["info", missing.to_str().unwrap()],
        "missing.stl",
        "No such file",
    );
}

fn check_failure(args: &[&str], file: &str, expect: &str) {
    let out = warpfit(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert_eq!(stderr.lines().count(), 1, "{args:?}: stderr {stderr:?}");
    assert!(
        stderr.contains(file),
        "{args:?}: {stderr:?} does not name {file}"
    );
    assert!(
        stderr.contains(expect),
        "{args:?}: {stderr:?} lacks {expect:?}"
    );
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr:?}");
    assert!(out.stdout.is_empty(), "{args:?}: printed {:?}", out.stdout);
}

/// Points with values that f32 cannot hold exactly, to see that doubles stay doubles.
fn planted_points() -> Vec<[f64; 3]> {
    vec![
        [0.1, -250.123456789012, 1e-9],
        [1.0 / 3.0, 2.0 / 3.0, -7.25],
        [123456.789, 0.0, -0.0],
    ]
}

#[test]
fn ply_variants_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let pts = planted_points();
    // ASCII with extra properties before and after, and a face element
    let mut ascii = b"ply\nformat ascii 1.0\ncomment hand-made\nelement vertex 3\n\
        property uchar red\nproperty double x\nproperty double y\nproperty double z\n\
        property float confidence\nelement face 0\nproperty list uchar int vertex_indices\n\
        end_header\n"
        .to_vec();
    for p in &pts {
        ascii.extend(format!("200 {:?} {:?} {:?} 0.5\n", p[0], p[1], p[2]).bytes());
    }
    // binary big-endian doubles with a normal in between
    let mut be = ply_header(
        "binary_big_endian",
        3,
        "property double x\nproperty float nx\nproperty double y\nproperty double z\n",
    );
    for p in &pts {
        be.extend_from_slice(&p[0].to_be_bytes());
        be.extend_from_slice(&0.5f32.to_be_bytes());
        be.extend_from_slice(&p[1].to_be_bytes());
        be.extend_from_slice(&p[2].to_be_bytes());
    }
    // binary little-endian doubles
    let mut le = ply_header(
        "binary_little_endian",
        3,
        "property double x\nproperty double y\nproperty double z\n",
    );
    for p in &pts {
        for c in p {
            le.extend_from_slice(&c.to_le_bytes());
        }
    }
    for (name, bytes) in [("ascii.ply", ascii), ("be.ply", be), ("le.ply", le)] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let back = warpfit::io::read_scan(&path).unwrap();
        let got: Vec<[f64; 3]> = back.iter().map(|p| [p.x, p.y, p.z]).collect();
        assert_eq!(got, pts, "{name}");
        let info = info_json(&path);
        assert_eq!(info["points"], 3, "{name}");
        assert_eq!(info["max"][0].as_f64(), Some(123456.789), "{name}");
        assert_eq!(info["min"][1].as_f64(), Some(-250.123456789012), "{name}");
    }
    // float big-endian: exact at f32
    let mut bef = ply_header("binary_big_endian", 3, FLOAT_XYZ);
    for p in &pts {
        for c in p {
            bef.extend_from_slice(&(*c as f32).to_be_bytes());
        }
    }
    let path = dir.path().join("bef.ply");
    std::fs::write(&path, bef).unwrap();
    let back = warpfit::io::read_scan(&path).unwrap();
    for (b, p) in back.iter().zip(&pts) {
        for a in 0..3 {
            assert_eq!(b[a], f64::from(p[a] as f32));
        }
    }
}

#[test]
fn an_e57_scan_loads_through_info_in_mm() {
    use e57::{E57Writer, Record, RecordValue};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scan.e57");
    let mut w = E57Writer::from_file(&path, "io-cli-test").unwrap();
    for (k, n) in [(0, 40usize), (1, 25)] {
        let proto = vec![
            Record::CARTESIAN_X_F64,
            Record::CARTESIAN_Y_F64,
            Record::CARTESIAN_Z_F64,
        ];
        let mut pc = w.add_pointcloud(&format!("view-{k}"), proto).unwrap();
        for i in 0..n {
            // metres in the file
            let x = 0.001 * i as f64 + 0.5 * k as f64;
            pc.add_point(vec![
                RecordValue::Double(x),
                RecordValue::Double(0.02),
                RecordValue::Double(-0.003),
            ])
            .unwrap();
        }
        pc.finalize().unwrap();
    }
    w.finalize().unwrap();
    drop(w);
    let info = info_json(&path);
    assert_eq!(info["points"], 65);
    assert_eq!(info["format"], "E57");
    let (min, max) = (&info["min"], &info["max"]);
    assert!((min[0].as_f64().unwrap() - 0.0).abs() < 1e-9, "{info}");
    assert!((max[0].as_f64().unwrap() - 524.0).abs() < 1e-9, "{info}");
    assert!((max[1].as_f64().unwrap() - 20.0).abs() < 1e-9, "{info}");
    assert!((min[2].as_f64().unwrap() + 3.0).abs() < 1e-9, "{info}");
}

#[test]
fn part_writes_closed_meshes_and_nothing_on_failure() {
    let dir = tempfile::tempdir().unwrap();
    for (name, size, triangles) in [
        ("tensile-bar", [95.0, 20.0, 8.0], 12),
        ("frame", [60.0, 24.0, 10.0], 32),
        ("cube", [50.0, 50.0, 50.0], 12),
        ("trapezoid-box", [100.0, 20.0, 10.0], 12),
        ("slab", [120.0, 30.0, 6.0], 12),
    ] {
        let out = dir.path().join(format!("{name}.stl"));
        let run = warpfit(&["part", name, "-o", out.to_str().unwrap()]);
        assert!(
            run.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let info = info_json(&out);
        assert_eq!(info["closed"], true, "{name}");
        assert_eq!(info["triangles"], triangles, "{name}");
        assert_eq!(info["min"], serde_json::json!([0.0, 0.0, 0.0]), "{name}");
        assert_eq!(info["max"], serde_json::json!(size), "{name}");
        assert_eq!(info["dropped_degenerate"], 0, "{name}");
    }
    let out = dir.path().join("gear.stl");
    check_failure(
        &["part", "gear", "-o", out.to_str().unwrap()],
        "gear",
        "tensile-bar, frame",
    );
    assert!(!out.exists());
    let out = dir.path().join("no-such-dir").join("cube.stl");
    check_failure(
        &["part", "cube", "-o", out.to_str().unwrap()],
        "cube.stl",
        "No such file",
    );
    assert!(!out.exists());
    // nothing else was left behind (no temporary files)
    let mut left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(
        left,
        [
            "cube.stl",
            "frame.stl",
            "slab.stl",
            "tensile-bar.stl",
            "trapezoid-box.stl"
        ]
    );
}

/// Runs warpfit with its standard output on a pipe into `head -c1` that has already read its
/// byte and exited, so that the first line warpfit writes meets the closed pipe (with a
/// live pipe the race with `head` would decide whether the test tests anything).
fn into_closed_head(args: &[&str]) -> Output {
    use std::io::Write;
    use std::process::Stdio;
    let (reader, mut writer) = std::io::pipe().unwrap();
    let head = Command::new("head")
        .arg("-c1")
        .stdin(reader)
        .stdout(Stdio::piped())
        .spawn()
        .expect("head runs");
    writer.write_all(b"x").unwrap();
    let seen = head.wait_with_output().unwrap();
    assert_eq!(seen.stdout, b"x", "head read its byte");
    Command::new(env!("CARGO_BIN_EXE_warpfit"))
        .args(args)
        .stdout(writer)
        .output()
        .expect("the warpfit binary runs")
}

#[test]
fn commands_piped_into_head_stop_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let scan = scans_dir().join("bar-curl.ply");
    let stl = dir.path().join("cube.stl");
    let cases: Vec<Vec<&str>> = vec![
        vec!["info", scan.to_str().unwrap()],
        vec!["info", "--json", scan.to_str().unwrap()],
        vec!["effects"],
        vec!["part", "cube", "-o", stl.to_str().unwrap()],
    ];
    for args in &cases {
        let out = into_closed_head(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() && stderr.is_empty(),
            "warpfit {} | head -c1: {:?}, stderr {stderr}",
            args.join(" "),
            out.status
        );
    }
    // the part was written before the report line met the closed pipe
    assert!(stl.exists());
    // other write errors are errors: /dev/full refuses every byte
    if let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") {
        let out = Command::new(env!("CARGO_BIN_EXE_warpfit"))
            .arg("effects")
            .stdout(full)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && stderr.contains("writing to standard output"),
            "{:?}: {stderr}",
            out.status
        );
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
    }
}
