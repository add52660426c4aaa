use super::*;

/// One field of a test file: name, SIZE, TYPE, COUNT.
type Def = (&'static str, usize, char, usize);

/// A point cloud whose fields are in an odd order, with padding, an integer field and a
/// double coordinate: `intensity, z (I2), _ , x (F8), normal_x, y (F4)`.
const DEFS: [Def; 6] = [
    ("intensity", 4, 'F', 1),
    ("z", 2, 'I', 1),
    ("_", 1, 'U', 3),
    ("x", 8, 'F', 1),
    ("normal_x", 4, 'F', 1),
    ("y", 4, 'F', 1),
];

/// Per record: x, y, z, normal_x (z is an integer field).
fn records() -> Vec<[f64; 4]> {
    vec![
        [0.1, 1.5, -3.0, 0.0],
        [f64::NAN, 2.0, 4.0, 1.0],         // a pixel without a point
        [1.0 / 3.0, -0.25, 7.0, f64::NAN], // no normal: dropped too
        [-2.0, 8.0, -32768.0, 0.5],
        [5.0, f64::INFINITY, 1.0, 0.0],
        [6.0, 0.125, 2.0, -1.0],
    ]
}

fn header(data: &str, width: usize, height: usize, extra: &str) -> String {
    let col = |f: &dyn Fn(&Def) -> String| DEFS.iter().map(f).collect::<Vec<_>>().join(" ");
    format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {width}\nHEIGHT {height}\n{extra}POINTS {}\nDATA {data}\n",
        col(&|d| d.0.to_string()),
        col(&|d| d.1.to_string()),
        col(&|d| d.2.to_string()),
        col(&|d| d.3.to_string()),
        width * height
    )
}

/// The bytes of field `f` of record `r`.
fn field_bytes(f: usize, r: &[f64; 4]) -> Vec<u8> {
    match DEFS[f].0 {
        "intensity" => 9.5f32.to_le_bytes().to_vec(),
        "z" => (r[2] as i16).to_le_bytes().to_vec(),
        "_" => vec![0xff; 3],
        "x" => r[0].to_le_bytes().to_vec(),
        "normal_x" => (r[3] as f32).to_le_bytes().to_vec(),
        _ => (r[1] as f32).to_le_bytes().to_vec(),
    }
}

fn ascii_file() -> Vec<u8> {
    let mut s = header("ascii", 3, 2, "VIEWPOINT 0 0 0 1 0 0 0\n");
    for r in records() {
        let y = f64::from(r[1] as f32);
        let n = f64::from(r[3] as f32);
        s.push_str(&format!("9.5 {} 0 0 0 {:?} {n} {y}\n", r[2], r[0]));
    }
    s.into_bytes()
}

fn binary_file() -> Vec<u8> {
    let mut b = header("binary", 3, 2, "").into_bytes();
    for r in records() {
        for f in 0..DEFS.len() {
            b.extend(field_bytes(f, &r));
        }
    }
    b
}

/// Valid LZF of only literal runs.
fn lzf_literals(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for chunk in data.chunks(32) {
        out.push((chunk.len() - 1) as u8);
        out.extend_from_slice(chunk);
    }
    out
}

fn compressed_file() -> Vec<u8> {
    let mut raw = Vec::new();
    for f in 0..DEFS.len() {
        for r in records() {
            raw.extend(field_bytes(f, &r));
        }
    }
    let lzf = lzf_literals(&raw);
    let mut b = header("binary_compressed", 3, 2, "").into_bytes();
    b.extend((lzf.len() as u32).to_le_bytes());
    b.extend((raw.len() as u32).to_le_bytes());
    b.extend(lzf);
    b
}

fn expected() -> Vec<Point3> {
    vec![
        Point3::new(0.1, 1.5, -3.0),
        Point3::new(-2.0, 8.0, -32768.0),
        Point3::new(6.0, 0.125, 2.0),
    ]
}

#[test]
fn ascii_binary_and_compressed_give_the_same_points_fields_in_any_order() {
    for (name, bytes) in [
        ("ascii", ascii_file()),
        ("binary", binary_file()),
        ("binary_compressed", compressed_file()),
    ] {
        let c = parse_pcd(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(c.points, expected(), "{name}");
        assert_eq!(c.dropped_invalid, 3, "{name}");
        assert_eq!((c.width, c.height), (3, 2), "{name}");
        assert!(c.warnings.is_empty(), "{name}");
    }
}

#[test]
fn the_viewpoint_is_applied() {
    // a quarter turn about Z (qw = qz = √½), then a shift of (10, 20, 30)
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let s = format!(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 10 20 30 {h} 0 0 {h}\nPOINTS 2\nDATA ascii\n1 0 0\n0 2 5\n"
    );
    let c = parse_pcd(s.as_bytes()).unwrap();
    let want = [Point3::new(10.0, 21.0, 30.0), Point3::new(8.0, 20.0, 35.0)];
    for (g, w) in c.points.iter().zip(want) {
        assert!((g - w).norm() < 1e-12, "{g} vs {w}");
    }
    // PCL's 180° about X (qw 0, qx 1): y and z change sign
    let s = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 0 1 0 0\nPOINTS 1\nDATA ascii\n1 2 3\n";
    let c = parse_pcd(s.as_bytes()).unwrap();
    assert!((c.points[0] - Point3::new(1.0, -2.0, -3.0)).norm() < 1e-12);
}

#[test]
fn version_5_headers_and_trailing_bytes() {
    let s = "# .PCD v.5\nVERSION .5\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n\n4 5 6\n";
    assert_eq!(parse_pcd(s.as_bytes()).unwrap().points.len(), 2);
    let mut b = binary_file();
    b.extend([0u8; 7]);
    let c = parse_pcd(&b).unwrap();
    assert_eq!(c.points, expected());
    assert_eq!(
        c.warnings,
        vec!["7 bytes after the 6 points; ignored".to_string()]
    );
}

#[test]
fn bad_files_are_one_line_errors_never_panics() {
    let err = |b: &[u8]| parse_pcd(b).unwrap_err();
    let b = binary_file();
    let e = err(&b[..b.len() - 1]);
    assert!(e.contains("promises 6 points of 25 bytes"), "{e}");
    let s = String::from_utf8(ascii_file()).unwrap();
    let e = err(s.replace("POINTS 6", "POINTS 5").as_bytes());
    assert!(e.contains("POINTS 5 is not WIDTH × HEIGHT = 3 × 2"), "{e}");
    let e = err(s
        .replace("HEIGHT 2", "HEIGHT 3")
        .replace("POINTS 6", "POINTS 9")
        .as_bytes());
    assert!(e.contains("promises 9 points, the data end after 6"), "{e}");
    let e = err(s.replacen(" 0 0 0 0.1 ", " 0 0 0 zero ", 1).as_bytes());
    assert!(e.contains("line 12: x = 'zero'"), "{e}");
    let e = err(s
        .replace("FIELDS intensity z", "FIELDS intensity w")
        .as_bytes());
    assert!(e.contains("no field 'z'"), "{e}");
    let e = err(s.replace("VERSION 0.7", "VERSION 2").as_bytes());
    assert!(e.contains("VERSION 2"), "{e}");
    let e = err(s.replace("SIZE 4 2", "SIZE 4 3").as_bytes());
    assert!(e.contains("cannot have SIZE 3"), "{e}");
    let e = err(s.replace("SIZE 4 2 1 8 4 4", "SIZE 4 2 1 8 4").as_bytes());
    assert!(e.contains("SIZE has 5 entries for 6 fields"), "{e}");
    assert!(err(b"").contains("empty file"));
    assert!(err(b"hello\nworld\n").contains("no 'DATA' line"));
    let e = err(s
        .replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 0 0 0 0")
        .as_bytes());
    assert!(e.contains("no direction"), "{e}");
    let all_nan = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\nnan nan nan\n";
    assert!(err(all_nan.as_bytes()).contains("all 1 records are NaN"));
    let c = compressed_file();
    let at = c
        .windows(22)
        .position(|w| w == b"DATA binary_compressed")
        .unwrap()
        + 23;
    let mut big = c.clone();
    big[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(err(&big).contains("compressed bytes announced"));
    let mut wrong = c.clone();
    wrong[at + 4..at + 8].copy_from_slice(&1000u32.to_le_bytes());
    assert!(err(&wrong).contains("decompress to 1000 bytes"));
    let more = String::from_utf8_lossy(&c)
        .replace("WIDTH 3", "WIDTH 300")
        .replace("POINTS 6", "POINTS 600");
    let head_len = more.find("DATA binary_compressed\n").unwrap() + 23;
    let more_b = [more.as_bytes()[..head_len].to_vec(), c[at..].to_vec()].concat();
    assert!(err(&more_b).contains("need"));
    for n in 0..c.len() {
        let _ = parse_pcd(&c[..n]);
        let _ = parse_pcd(&b[..n.min(b.len())]);
    }
}
