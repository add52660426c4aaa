//! E57 scans (ASTM E2807, the laser-scanning exchange format), through the `e57` crate.
//!
//! Every point cloud (`data3D`) of the file is read, in file order, each with its own pose
//! applied (`p_file = R(q) · p_cloud + t`): the clouds then share the file's frame, as the
//! scanner's software registered them. [`read_e57_clouds`] keeps them apart (the scan
//! layer returns them as views, or merges them: `--e57 views|merged`). Spherical records
//! are converted to Cartesian by the crate; records flagged invalid (no coordinates, or a
//! direction only) are dropped and counted; a NaN or infinite coordinate is an error naming
//! the cloud and the point (0-based). E57 stores metres (E2807 §8.4): [`read_e57_clouds`]
//! returns the file's metres, [`read_e57`] all clouds merged in **mm**.

use std::path::Path;

use crate::error::IoError;
use crate::geometry::Point3;

use super::stl::one_line;

/// Millimetres per metre: E57 coordinates are metres.
pub const MM_PER_M: f64 = 1000.0;

/// One point cloud of an E57 file, in the file's frame, metres.
#[derive(Clone, Debug)]
pub struct E57Cloud {
    /// The cloud's name in the file, else its GUID, else `data3D K` (0-based).
    pub name: String,
    pub points: Vec<Point3>,
    /// Records flagged invalid (no Cartesian coordinates), dropped.
    pub dropped_invalid: usize,
}

/// Reads all point clouds of an E57 file as one scan in mm (see the module doc).
pub fn read_e57(path: &Path) -> Result<Vec<Point3>, IoError> {
    let clouds = read_e57_clouds(path)?;
    Ok(clouds
        .into_iter()
        .flat_map(|c| c.points)
        .map(|p| Point3::from(p.coords * MM_PER_M))
        .collect())
}

/// Reads every point cloud of an E57 file that holds valid points, each posed into the
/// file's frame, in metres. An error if no cloud holds a valid point.
pub fn read_e57_clouds(path: &Path) -> Result<Vec<E57Cloud>, IoError> {
    let size = std::fs::metadata(path)
        .map_err(|e| IoError::io(path, e))?
        .len();
    if size == 0 {
        return Err(IoError::format(
            path,
            "empty file (0 bytes), not an E57 scan",
        ));
    }
    let fail = |m: String| IoError::format(path, m);
    let mut reader = ::e57::E57Reader::from_file(path).map_err(|e| fail(e57_text(&e)))?;
    let clouds = reader.pointclouds();
    if clouds.is_empty() {
        return Err(fail("the E57 file holds no point clouds".into()));
    }
    let mut out = Vec::with_capacity(clouds.len());
    for (c, cloud) in clouds.iter().enumerate() {
        let mut iter = reader
            .pointcloud_simple(cloud)
            .map_err(|e| fail(format!("point cloud {c}: {}", e57_text(&e))))?;
        iter.apply_pose(true);
        iter.spherical_to_cartesian(true);
        let mut points = Vec::new();
        let mut dropped_invalid = 0;
        for (i, p) in iter.enumerate() {
            let p = p.map_err(|e| fail(format!("point cloud {c}, point {i}: {}", e57_text(&e))))?;
            let ::e57::CartesianCoordinate::Valid { x, y, z } = p.cartesian else {
                dropped_invalid += 1;
                continue;
            };
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                return Err(fail(format!(
                    "point cloud {c}, point {i} has a non-finite coordinate ({x}, {y}, {z})"
                )));
            }
            points.push(Point3::new(x, y, z));
        }
        if points.is_empty() {
            continue;
        }
        let name = [&cloud.name, &cloud.guid]
            .into_iter()
            .flatten()
            .find(|n| !n.trim().is_empty())
            .cloned()
            .unwrap_or_else(|| format!("data3D {c}"));
        out.push(E57Cloud {
            name,
            points,
            dropped_invalid,
        });
    }
    if out.is_empty() {
        return Err(fail(format!(
            "the E57 file holds no valid Cartesian points ({} point clouds)",
            clouds.len()
        )));
    }
    Ok(out)
}

/// The crate's error with its causes, on one line.
fn e57_text(e: &::e57::Error) -> String {
    one_line(&crate::error::one_line(e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::e57::{E57Writer, Quaternion, Record, RecordValue, Transform, Translation};

    /// One cloud to write: points (m), their invalid states, the pose.
    type Cloud = (Vec<[f64; 3]>, Vec<i64>, Option<Transform>);

    /// Writes clouds of (x, y, z, invalid-state) in metres, each with an optional pose.
    /// (e57 0.11 cannot read back a cloud of fewer than 4 points with an invalid-state
    /// record: its 2-bit values then fill less than a byte. Real scans are larger.)
    fn write_e57(path: &Path, clouds: &[Cloud]) {
        let mut w = E57Writer::from_file(path, "warpfit-test-file").unwrap();
        for (k, (pts, invalid, pose)) in clouds.iter().enumerate() {
            let proto = vec![
                Record::CARTESIAN_X_F64,
                Record::CARTESIAN_Y_F64,
                Record::CARTESIAN_Z_F64,
                Record::CARTESIAN_INVALID_STATE,
            ];
            let mut pc = w.add_pointcloud(&format!("cloud-{k}"), proto).unwrap();
            pc.set_transform(pose.clone());
            for (p, s) in pts.iter().zip(invalid) {
                pc.add_point(vec![
                    RecordValue::Double(p[0]),
                    RecordValue::Double(p[1]),
                    RecordValue::Double(p[2]),
                    RecordValue::Integer(*s),
                ])
                .unwrap();
            }
            pc.finalize().unwrap();
        }
        w.finalize().unwrap();
    }

    #[test]
    fn clouds_are_merged_posed_and_scaled_to_mm_invalid_points_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("two.e57");
        let a = vec![
            [0.001, 0.002, 0.003],
            [9.0, 9.0, 9.0],
            [0.1, 0.0, -0.05],
            [7.0, 7.0, 7.0],
        ];
        // a quarter turn about Z, then a shift of (1, 2, 3) m
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let pose = Transform {
            rotation: Quaternion {
                w: h,
                x: 0.0,
                y: 0.0,
                z: h,
            },
            translation: Translation {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
        };
        let b = vec![
            [0.5, 0.0, 0.0],
            [0.0, 0.25, 0.125],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0],
        ];
        write_e57(
            &path,
            &[
                (a, vec![0, 2, 0, 1], None),
                (b, vec![0, 0, 0, 0], Some(pose)),
            ],
        );
        let clouds = read_e57_clouds(&path).unwrap();
        assert_eq!(clouds.len(), 2);
        assert_eq!(clouds[0].name, "cloud-0");
        assert_eq!((clouds[0].points.len(), clouds[0].dropped_invalid), (2, 2));
        assert_eq!((clouds[1].points.len(), clouds[1].dropped_invalid), (4, 0));
        let p = read_e57(&path).unwrap();
        let want = [
            [1.0, 2.0, 3.0],
            [100.0, 0.0, -50.0],
            [1000.0, 2500.0, 3000.0], // (0.5,0,0) → (0,0.5,0) + t
            [750.0, 2000.0, 3125.0],  // (0,0.25,0.125) → (−0.25,0,0.125) + t
            [1000.0, 2000.0, 3000.0],
            [1000.0, 2000.0, 2000.0],
        ];
        assert_eq!(p.len(), want.len());
        for (g, w) in p.iter().zip(want) {
            for a in 0..3 {
                assert!((g[a] - w[a]).abs() < 1e-9, "{g} vs {w:?}");
            }
        }
    }

    #[test]
    fn bad_e57_files_are_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("e.e57");
        std::fs::write(&empty, b"").unwrap();
        assert!(read_e57(&empty)
            .unwrap_err()
            .to_string()
            .contains("empty file"));
        let junk = dir.path().join("j.e57");
        std::fs::write(&junk, vec![7u8; 3000]).unwrap();
        let e = read_e57(&junk).unwrap_err().to_string();
        assert!(e.contains("j.e57") && !e.contains('\n'), "{e}");
        let nan = dir.path().join("n.e57");
        let pts = vec![[0.0; 3], [f64::NAN, 0.0, 0.0], [1.0; 3], [2.0; 3]];
        write_e57(&nan, &[(pts, vec![0; 4], None)]);
        let e = read_e57(&nan).unwrap_err().to_string();
        assert!(e.contains("point cloud 0, point 1 has a non-finite"), "{e}");
        let none = dir.path().join("none.e57");
        write_e57(&none, &[(vec![[1.0; 3]; 4], vec![2; 4], None)]);
        let e = read_e57(&none).unwrap_err().to_string();
        assert!(e.contains("no valid Cartesian points"), "{e}");
    }
}
