//! A simulated scan written as a scanned mesh, the way a structured-light or laser scanner's
//! software exports one: the range image triangulated. Each pass of the simulator is a range
//! image of profiles (rows) × sensor columns; neighbouring points of two neighbouring
//! profiles make a quad, split into two triangles (one when a corner is missing). A triangle
//! is dropped when it spans a depth jump — the shadow behind an edge, the step from a part's
//! top face down to the table — which shows as a triangle seen at grazing incidence (its
//! normal more than `max_incidence_deg` from the laser ray; the simulator measures no surface
//! steeper than that) or as an edge longer than `max_edge_mm`. Outliers are not in the image
//! and do not become vertices. Triangles face the scanner (their normal against the ray).
//! Passes overlap: the mesh is a union of sheets, as a merged multi-sweep export is.
//!
//! Frame: the scan's (scanner frame), mm.

use std::path::Path;

use crate::error::IoError;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::{Point3, Vector3};
use crate::scan::simulate::NOT_IN_IMAGE;

/// What counts as a depth jump.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshOptions {
    /// Steepest incidence of a triangle (its normal against the ray), degrees.
    pub max_incidence_deg: f64,
    /// Longest edge of a triangle, mm.
    pub max_edge_mm: f64,
}

impl MeshOptions {
    /// For a scan of profile spacing `spacing` mm: edges up to `1 mm + 5 × spacing` (a face
    /// at 80° incidence stretches the spacing sixfold), incidence up to 85° (the simulator's).
    pub fn for_spacing(spacing: f64) -> MeshOptions {
        MeshOptions {
            max_incidence_deg: 85.0,
            max_edge_mm: 1.0 + 5.0 * spacing,
        }
    }
}

/// Why a scan could not be meshed or written.
#[derive(Debug, thiserror::Error)]
pub enum ScanMeshError {
    #[error("scanned mesh: the points, ray directions and range-image indices differ in number ({points}, {rays}, {image})")]
    Lengths {
        points: usize,
        rays: usize,
        image: usize,
    },
    #[error(
        "scanned mesh: no triangle survives (the range image has no two neighbouring profiles)"
    )]
    Empty,
    #[error("scanned mesh: {0}")]
    Mesh(#[from] MeshError),
    #[error(transparent)]
    Io(#[from] IoError),
}

/// The triangulated range image of a scan (see the module doc): `image[i]` is point `i`'s
/// `[pass, profile, column]` ([`NOT_IN_IMAGE`] for outliers), `ray_dirs[i]` its laser ray.
pub fn triangulate(
    points: &[Point3],
    ray_dirs: &[Vector3],
    image: &[[u32; 3]],
    opts: &MeshOptions,
) -> Result<TriMesh, ScanMeshError> {
    if points.len() != ray_dirs.len() || points.len() != image.len() {
        return Err(ScanMeshError::Lengths {
            points: points.len(),
            rays: ray_dirs.len(),
            image: image.len(),
        });
    }
    let mut order: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| image[i as usize] != NOT_IN_IMAGE)
        .collect();
    order.sort_by_key(|&i| (image[i as usize], i));
    // rows: runs of one (pass, profile), columns ascending
    let mut rows: Vec<&[u32]> = Vec::new();
    let mut start = 0;
    for k in 1..=order.len() {
        let row = |j: usize| {
            let [p, r, _] = image[order[j] as usize];
            (p, r)
        };
        if k == order.len() || row(k) != row(start) {
            rows.push(&order[start..k]);
            start = k;
        }
    }
    let cos_max = opts.max_incidence_deg.to_radians().cos();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut keep = |t: [u32; 3]| {
        let [a, b, c] = t.map(|i| points[i as usize]);
        let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
        // NaN fails both tests: such a triangle goes too
        if longest.is_nan() || longest > opts.max_edge_mm {
            return;
        }
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        if len.is_nan() || len <= 0.0 {
            return;
        }
        let u = ray_dirs[t[0] as usize];
        let facing = n.dot(&u) / len;
        if facing.abs() < cos_max {
            return;
        }
        tris.push(if facing > 0.0 { [t[0], t[2], t[1]] } else { t });
    };
    let col = |i: u32| image[i as usize][2];
    for w in rows.windows(2) {
        let (r0, r1) = (w[0], w[1]);
        let [p0, k0, _] = image[r0[0] as usize];
        let [p1, k1, _] = image[r1[0] as usize];
        if p0 != p1 || k1 != k0 + 1 {
            continue;
        }
        let at = |r: &[u32], c: u32| r.binary_search_by_key(&c, |&i| col(i)).ok().map(|k| r[k]);
        // every quad (c, c + 1) that a point of either row opens
        let mut cols: Vec<u32> = r0.iter().chain(r1).map(|&i| col(i)).collect();
        cols.sort_unstable();
        cols.dedup();
        for &c in &cols {
            // corners in cycle order around the quad
            let cycle = [at(r0, c), at(r0, c + 1), at(r1, c + 1), at(r1, c)];
            let present: Vec<u32> = cycle.iter().flatten().copied().collect();
            match present.len() {
                4 => {
                    keep([present[0], present[1], present[3]]);
                    keep([present[1], present[2], present[3]]);
                }
                3 => keep([present[0], present[1], present[2]]),
                _ => {}
            }
        }
    }
    if tris.is_empty() {
        return Err(ScanMeshError::Empty);
    }
    // only the points that a triangle uses become vertices, in point order
    let mut vertex_of = vec![u32::MAX; points.len()];
    for t in &tris {
        for &i in t {
            vertex_of[i as usize] = 0;
        }
    }
    let mut vertices = Vec::new();
    for (i, v) in vertex_of.iter_mut().enumerate() {
        if *v == 0 {
            *v = vertices.len() as u32;
            vertices.push(points[i]);
        }
    }
    let tris = tris
        .into_iter()
        .map(|t| t.map(|i| vertex_of[i as usize]))
        .collect();
    Ok(TriMesh::new(vertices, tris)?)
}

/// Writes a scan: as a scanned mesh ([`triangulate`]) when `as_mesh` — binary STL when the
/// path ends in `.stl`, else a binary PLY with faces — or else as a PLY point cloud. Returns
/// the triangles written (None for a cloud).
pub fn write_scan(
    path: &Path,
    points: &[Point3],
    ray_dirs: &[Vector3],
    image: &[[u32; 3]],
    as_mesh: Option<&MeshOptions>,
) -> Result<Option<usize>, ScanMeshError> {
    let Some(opts) = as_mesh else {
        crate::io::write_ply(path, points, true)?;
        return Ok(None);
    };
    let mesh = triangulate(points, ray_dirs, image, opts)?;
    let stl = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("stl"));
    if stl {
        crate::io::stl::write_stl(path, &mesh)?;
    } else {
        crate::io::ply::write_ply_mesh(path, &mesh)?;
    }
    Ok(Some(mesh.triangles().len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A range image of one pass: a flat face z = 8 over columns 0..10 and a table z = 0
    /// over columns 10..20 (a depth jump between columns 9 and 10), 6 profiles 0.2 mm apart,
    /// rays straight down; point 5 an outlier.
    fn step_image() -> (Vec<Point3>, Vec<Vector3>, Vec<[u32; 3]>) {
        let (mut p, mut u, mut im) = (vec![], vec![], vec![]);
        for k in 0..6u32 {
            for c in 0..20u32 {
                let z = if c < 10 { 8.0 } else { 0.0 };
                p.push(Point3::new(0.2 * k as f64, 0.1 * c as f64, z));
                u.push(-Vector3::z());
                im.push([0, k, c]);
            }
        }
        p.insert(5, Point3::new(50.0, 50.0, 50.0));
        u.insert(5, Vector3::zeros());
        im.insert(5, NOT_IN_IMAGE);
        (p, u, im)
    }

    #[test]
    fn a_grid_becomes_two_triangles_per_quad_and_the_jump_is_dropped() {
        let (p, u, im) = step_image();
        let m = triangulate(&p, &u, &im, &MeshOptions::for_spacing(0.2)).unwrap();
        // 5 profile pairs × (9 + 9) quads on the two levels, 2 triangles each; the quads
        // across the jump (column 9 → 10) are seen edge-on and go
        assert_eq!(m.triangles().len(), 5 * 18 * 2);
        // area: the two levels, 1.0 × 0.9 mm each
        assert!((m.total_area() - 2.0 * 1.0 * 0.9).abs() < 1e-9);
        // the outlier is no vertex; every triangle faces the scanner (+z)
        assert_eq!(m.vertices().len(), 6 * 20);
        assert!((0..m.triangles().len()).all(|t| m.normal(t).z > 0.999));
    }

    #[test]
    fn a_missing_point_leaves_one_triangle_and_far_profiles_are_not_joined() {
        let (p, u, mut im) = step_image();
        // drop point (profile 2, column 3) from the image: its four quads lose a corner
        let i = im.iter().position(|x| *x == [0, 2, 3]).unwrap();
        im[i] = NOT_IN_IMAGE;
        let m = triangulate(&p, &u, &im, &MeshOptions::for_spacing(0.2)).unwrap();
        assert_eq!(m.triangles().len(), 5 * 18 * 2 - 4);
        // profiles 3.. in another pass: no triangles between pass 0 and pass 1
        for x in im.iter_mut().filter(|x| **x != NOT_IN_IMAGE && x[1] >= 3) {
            x[0] = 1;
        }
        let m = triangulate(&p, &u, &im, &MeshOptions::for_spacing(0.2)).unwrap();
        // the missing point now touches the quads of one profile pair only
        assert_eq!(m.triangles().len(), 4 * 18 * 2 - 2);
        let bad = triangulate(&p, &u[1..], &im, &MeshOptions::for_spacing(0.2));
        assert!(matches!(bad, Err(ScanMeshError::Lengths { .. })));
    }

    #[test]
    fn a_long_edge_is_a_jump_even_when_the_triangle_faces_the_ray() {
        let (mut p, u, im) = step_image();
        // profile 5 is 5 mm further on: its quads with profile 4 have 5 mm edges
        for (q, x) in p.iter_mut().zip(&im) {
            if *x != NOT_IN_IMAGE && x[1] == 5 {
                q.x += 5.0;
            }
        }
        let m = triangulate(&p, &u, &im, &MeshOptions::for_spacing(0.2)).unwrap();
        assert_eq!(m.triangles().len(), 4 * 18 * 2);
    }
}
