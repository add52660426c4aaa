//! The third-party format corpus (`tests/data/formats/`, 150 files from public
//! repositories): every row of its `MANIFEST.tsv` goes through the readers and must come out as the
//! manifest says.
//!
//! - `points N`: the scan reader gives N valid points (a point cloud), or the file holds N
//!   vertices and its faces make it a scanned mesh that is sampled (PLY with faces);
//! - `triangles N`: the mesh reader gives N triangles (every solid), and the file also
//!   reads as a scanned mesh;
//! - `reject`: a one-line error that names the file;
//! - `grid RxC`: without pitches an error that says "height grid of RxC" and names
//!   `--grid-pitch`; with pitches a grid of R rows and C columns whose valid and dropped
//!   cells add up to R·C;
//! - `any`: a count or a one-line error, never a panic.

use std::path::{Path, PathBuf};

use warpfit::io::{read_mesh, read_scan_with, E57Mode, GridSpec, ScanOptions, ScanSource};

fn corpus() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/formats")
}

struct Row {
    file: String,
    expect: String,
}

fn manifest() -> Vec<Row> {
    let text = std::fs::read_to_string(corpus().join("MANIFEST.tsv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines
            .next()
            .unwrap()
            .split('\t')
            .take(2)
            .collect::<Vec<_>>(),
        ["file", "expect"]
    );
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut f = l.split('\t');
            Row {
                file: f.next().unwrap().to_string(),
                expect: f.next().unwrap().to_string(),
            }
        })
        .collect()
}

fn one_line_naming(e: &str, path: &Path) -> Result<(), String> {
    let name = path.display().to_string();
    if e.lines().count() != 1 || !e.contains(&name) {
        return Err(format!("not a one-line error naming the file: {e:?}"));
    }
    Ok(())
}

fn check(row: &Row) -> Result<(), String> {
    let path = corpus().join(&row.file);
    let is_stl = row.file.to_ascii_lowercase().ends_with(".stl");
    let mut words = row.expect.split_whitespace();
    let kind = words.next().unwrap_or("");
    let arg = words.next().unwrap_or("");
    let scan = read_scan_with(&path, &ScanOptions::default());
    match kind {
        "points" => {
            let n: usize = arg.parse().unwrap();
            let r = scan.map_err(|e| e.to_string())?;
            let got = match &r.source {
                ScanSource::Mesh { .. } => r.file_points,
                _ => r.point_count(),
            };
            if got != n {
                return Err(format!("{got} points, the manifest says {n}"));
            }
            if r.point_count() == 0
                || r.views.iter().any(|v| {
                    v.points
                        .iter()
                        .any(|p| !p.coords.iter().all(|c| c.is_finite()))
                })
            {
                return Err("no points, or a non-finite one".into());
            }
            if r.format == warpfit::io::ScanFormat::E57 {
                let views = read_scan_with(
                    &path,
                    &ScanOptions {
                        e57: E57Mode::Views,
                        ..ScanOptions::default()
                    },
                )
                .map_err(|e| e.to_string())?;
                if views.point_count() != r.point_count() {
                    return Err("E57 views and merged differ in points".into());
                }
            }
            Ok(())
        }
        "triangles" => {
            let n: usize = arg.parse().unwrap();
            let m = read_mesh(&path).map_err(|e| e.to_string())?;
            if m.mesh.triangles().len() != n {
                return Err(format!(
                    "{} triangles, the manifest says {n}",
                    m.mesh.triangles().len()
                ));
            }
            let r = scan.map_err(|e| format!("as a scan: {e}"))?;
            if !matches!(r.source, ScanSource::Mesh { .. }) || r.point_count() == 0 {
                return Err("as a scan it is not a sampled mesh".into());
            }
            Ok(())
        }
        "reject" => {
            let e = if is_stl {
                read_mesh(&path).err().map(|e| e.to_string())
            } else {
                scan.err().map(|e| e.to_string())
            };
            let e = e.ok_or("read, but the manifest says reject")?;
            one_line_naming(&e, &path)
        }
        "grid" => {
            let (r, c) = arg.split_once('x').unwrap();
            let (r, c): (usize, usize) = (r.parse().unwrap(), c.parse().unwrap());
            let e = scan.err().ok_or("read without --grid-pitch")?.to_string();
            one_line_naming(&e, &path)?;
            if !(e.contains(&format!("height grid of {r}×{c}")) && e.contains("--grid-pitch")) {
                return Err(format!("the error does not say it is a {r}×{c} grid: {e}"));
            }
            let opts = ScanOptions {
                grid: Some(GridSpec::new(0.05, 0.1, 1e-4).unwrap()),
                ..ScanOptions::default()
            };
            let g = read_scan_with(&path, &opts).map_err(|e| e.to_string())?;
            match g.source {
                ScanSource::Grid { rows, columns } if (rows, columns) == (r, c) => {}
                other => return Err(format!("with pitches: {other:?}")),
            }
            if g.point_count() + g.dropped_invalid != r * c || g.point_count() < r * c / 2 {
                return Err(format!(
                    "with pitches: {} points and {} dropped of {r}×{c}",
                    g.point_count(),
                    g.dropped_invalid
                ));
            }
            Ok(())
        }
        "any" => match scan {
            Ok(r) if r.point_count() > 0 => Ok(()),
            Ok(_) => Err("read with no points".into()),
            Err(e) => one_line_naming(&e.to_string(), &path),
        },
        other => Err(format!("unknown expectation '{other}'")),
    }
}

#[test]
fn every_file_of_the_manifest_reads_as_it_says() {
    let rows = manifest();
    assert_eq!(rows.len(), 150, "the corpus has 150 files");
    let mut failures = Vec::new();
    for row in &rows {
        if let Err(e) = check(row) {
            failures.push(format!("{} ({}): {e}", row.file, row.expect));
        }
    }
    println!(
        "{} of {} corpus files read as the manifest says",
        rows.len() - failures.len(),
        rows.len()
    );
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// PCD points agree with an independent reader: the first point and the bounding box of
/// four files as `pcd-rs` 0.13 reads them (ascii; binary; LZF compressed; organized
/// 640×480 with NaN and a 180° VIEWPOINT, where pcd-rs does not apply the viewpoint, so
/// y and z change sign here). pcd-rs rounds ascii values to the declared float32; we read
/// their decimals as f64, hence a float32 tolerance for the ascii file and none else.
#[test]
fn pcd_points_agree_with_pcd_rs() {
    // file, first point, bounding box min and max, the sign the viewpoint gives y and z
    type Case = (&'static str, [f64; 3], [f64; 3], [f64; 3], f64);
    let cases: [Case; 4] = [
        (
            "pcd/pcl_bun0.pcd",
            [
                0.005421599838882685,
                0.11349000036716461,
                0.040748998522758484,
            ],
            [
                -0.09393800050020218,
                0.03742000088095665,
                -0.05502599850296974,
            ],
            [
                0.05956200137734413,
                0.18449999392032623,
                0.05780300125479698,
            ],
            1.0,
        ),
        (
            "pcd/pcl_office1_keypoints.pcd",
            [3.6486306190490723, 4.24565315246582, 0.45956555008888245],
            [-10.987968444824219, -8.769999504089355, -1.3615000247955322],
            [10.130500793457031, 5.908333778381348, 2.177833318710327],
            1.0,
        ),
        (
            "pcd/pcl_car6.pcd",
            [-36.63999938964844, -61.93000030517578, -6.340000152587891],
            [-40.16899871826172, -68.55999755859375, -6.989999771118164],
            [-33.95000076293945, -61.880001068115234, -5.429999828338623],
            1.0,
        ),
        (
            "pcd/pcl_table_scene_mug_stereo_textured.pcd",
            [-0.3819099962711334, -0.448199987411499, 2.0257999897003174],
            [
                -0.45642998814582825,
                -0.5107399821281433,
                0.6900100111961365,
            ],
            [0.715179979801178, 0.1792300045490265, 2.5927000045776367],
            -1.0,
        ),
    ];
    for (file, first, lo, hi, flip) in cases {
        let r = read_scan_with(&corpus().join(file), &ScanOptions::default()).unwrap();
        let p = &r.views[0].points;
        let f = |v: [f64; 3]| [v[0], flip * v[1], flip * v[2]];
        let tol = if file.contains("bun0") { 1e-7 } else { 1e-15 };
        let close = |a: f64, b: f64| (a - b).abs() <= tol * (1.0 + b.abs());
        for a in 0..3 {
            assert!(
                close(p[0][a], f(first)[a]),
                "{file}: first {} vs {first:?}",
                p[0]
            );
            let (mut l, mut h) = (f64::INFINITY, f64::NEG_INFINITY);
            for q in p {
                l = l.min(q[a]);
                h = h.max(q[a]);
            }
            let (wl, wh) = if flip < 0.0 && a > 0 {
                (-hi[a], -lo[a])
            } else {
                (lo[a], hi[a])
            };
            assert!(
                close(l, wl) && close(h, wh),
                "{file}: axis {a}: [{l}, {h}] vs [{wl}, {wh}]"
            );
        }
    }
}
