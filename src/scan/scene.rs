//! Simulated scenes: what a shop-floor scanner sees besides the part. The parts (each warped
//! by its recipe, lying on any of its faces or turned anyhow), a clamp block and other parts
//! are laid loose on a table plate side by side, and the whole scene is scanned by the
//! laser-line simulator of [`crate::scan::simulate`] at once, so that objects shadow each other
//! and the table is seen around them. A handheld scan has no table: the part is turned by any
//! rotation and seen from two opposite sides, the second only in part.
//!
//! Frames: each part's CAD frame, and the scene frame (the scanner's), whose table top is
//! `z = 0`. [`SceneScan::scan_to_cad`] holds the true `p_cad = R p_scene + t` of each part.
//! The warp is baked into the refined part mesh before it is placed (edges of at most
//! `max_edge` mm, whose chord error under the smooth warps is far below the sensor noise),
//! and the scene is scanned with an empty recipe.

use nalgebra::{Translation3, UnitQuaternion};

use crate::geometry::distance::MeshDistance;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::model::recipe::Recipe;
use crate::scan::simulate::{simulate_scan, warped_mesh, ScanOptions, ScanStats, SimError};

/// On which face a part lies on the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rest {
    /// As printed (its −Z face down).
    Flat,
    /// Turned over (its +Z face down).
    UpsideDown,
    /// On its side: turned 90° about X (a Y face down).
    Side,
    /// On its end: turned 90° about Y (an X face down).
    End,
}

impl Rest {
    /// The rotation (CAD frame) that brings the part onto that face.
    pub fn rotation(self) -> UnitQuaternion<f64> {
        use std::f64::consts::{FRAC_PI_2, PI};
        match self {
            Rest::Flat => UnitQuaternion::identity(),
            Rest::UpsideDown => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
            Rest::Side => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
            Rest::End => UnitQuaternion::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2),
        }
    }

    pub fn parse(s: &str) -> Option<Rest> {
        match s {
            "flat" => Some(Rest::Flat),
            "upside-down" => Some(Rest::UpsideDown),
            "side" => Some(Rest::Side),
            "end" => Some(Rest::End),
            _ => None,
        }
    }
}

/// A part of the scene: one body, its warp, how it lies.
#[derive(Clone, Debug)]
pub struct ScenePart {
    /// The nominal body, CAD frame.
    pub cad: TriMesh,
    pub recipe: Recipe,
    /// Rotation of the part (CAD frame) before it is laid down: [`Rest::rotation`] or any.
    pub rotation: UnitQuaternion<f64>,
    /// Turn about the table's normal after laying it down, degrees.
    pub turn_deg: f64,
}

/// Options of [`simulate_scene`].
#[derive(Clone, Debug)]
pub struct SceneOptions {
    /// The scanner; its `pose` is ignored (the scene places the parts).
    pub scan: ScanOptions,
    /// A table plate reaching this far beyond the objects on every side, mm (None: no table).
    pub table_margin_mm: Option<f64>,
    /// A clamp block of these extents (X, Y, Z mm) beside the parts.
    pub clamp_mm: Option<[f64; 3]>,
    /// Other objects (nominal, unwarped) beside them.
    pub others: Vec<TriMesh>,
    /// Gap between neighbouring objects on the table, mm.
    pub gap_mm: f64,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions {
            scan: ScanOptions::default(),
            table_margin_mm: Some(30.0),
            clamp_mm: None,
            others: vec![],
            gap_mm: 15.0,
        }
    }
}

/// What a point of a scene is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneLabel {
    Part(u16),
    Clamp,
    Other(u16),
    Table,
    Outlier,
}

/// A scanned scene.
#[derive(Clone, Debug)]
pub struct SceneScan {
    /// Scene frame (table top at z = 0), mm.
    pub points: Vec<Point3>,
    /// True `p_cad = scan_to_cad[i] · p_scene` of part `i`.
    pub scan_to_cad: Vec<Isometry3>,
    /// What each point is (truth).
    pub label: Vec<SceneLabel>,
    /// Laser ray of each point (scene frame; zero for outliers).
    pub ray_dirs: Vec<Vector3>,
    /// Range-image index of each point (see [`crate::scan::simulate::SimulatedScan::image`]; the
    /// second view of a handheld scan has its passes after the first's).
    pub image: Vec<[u32; 3]>,
    /// Bounding box of each object in the scene frame, in the order parts, clamp, others.
    pub objects: Vec<(SceneLabel, Cuboid)>,
    pub stats: ScanStats,
}

/// Bounding box of points.
fn bbox(pts: &[Point3]) -> Cuboid {
    Cuboid::bounding(pts).unwrap_or(Cuboid {
        min: [0.0; 3],
        max: [0.0; 3],
    })
}

/// The mesh `m` turned by `rot` and laid on z = 0 with its box centre at (`x`, `y`): the
/// placement `mesh frame → scene frame`.
fn lay(m: &TriMesh, rot: &UnitQuaternion<f64>, at: [f64; 2]) -> Isometry3 {
    let turned: Vec<Point3> = m.vertices().iter().map(|p| rot * p).collect();
    let b = bbox(&turned);
    let c = b.center();
    Isometry3::from_parts(Translation3::new(at[0] - c.x, at[1] - c.y, -b.min[2]), *rot)
}

/// X extent of `m` turned by `rot`, mm.
fn width_x(m: &TriMesh, rot: &UnitQuaternion<f64>) -> f64 {
    let turned: Vec<Point3> = m.vertices().iter().map(|p| rot * p).collect();
    bbox(&turned).extent()[0]
}

/// One mesh of several (no shared vertices).
fn combine(meshes: &[TriMesh]) -> Result<TriMesh, SimError> {
    let mut v = Vec::new();
    let mut t = Vec::new();
    for m in meshes {
        let base = v.len() as u32;
        v.extend_from_slice(m.vertices());
        t.extend(
            m.triangles()
                .iter()
                .map(|[a, b, c]| [a + base, b + base, c + base]),
        );
    }
    TriMesh::new(v, t).map_err(SimError::Warp)
}

/// The scanner of `opts` over already placed geometry (no refinement, no warp).
fn scan_as_is(
    scene: &TriMesh,
    opts: &ScanOptions,
) -> Result<crate::scan::simulate::SimulatedScan, SimError> {
    let flat = ScanOptions {
        pose: None,
        max_edge: 1e9,
        ..opts.clone()
    };
    simulate_scan(scene, &Recipe::new(vec![]), &flat)
}

/// Lays the parts, the clamp block and the other objects side by side along X on a table and
/// scans the scene (see the module doc).
pub fn simulate_scene(parts: &[ScenePart], opts: &SceneOptions) -> Result<SceneScan, SimError> {
    if parts.is_empty() {
        return Err(SimError::Option {
            name: "scene",
            message: "no part to scan".into(),
        });
    }
    if !(opts.gap_mm.is_finite() && opts.gap_mm >= 0.0) {
        return Err(SimError::Option {
            name: "gap",
            message: format!("{} is not a length", opts.gap_mm),
        });
    }
    // the objects as meshes in their own frames, with their rotations
    let mut items: Vec<(SceneLabel, TriMesh, UnitQuaternion<f64>)> = Vec::new();
    for (i, p) in parts.iter().enumerate() {
        let (_, warped) = warped_mesh(
            &p.cad,
            &p.recipe,
            opts.scan.max_edge,
            opts.scan.max_triangles,
        )?;
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p.turn_deg.to_radians());
        items.push((SceneLabel::Part(i as u16), warped, turn * p.rotation));
    }
    if let Some(e) = opts.clamp_mm {
        if !e.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(SimError::Option {
                name: "clamp",
                message: "the block's extents must be positive".into(),
            });
        }
        let block = TriMesh::cuboid(&Cuboid {
            min: [0.0; 3],
            max: e,
        });
        items.push((SceneLabel::Clamp, block, UnitQuaternion::identity()));
    }
    for (i, m) in opts.others.iter().enumerate() {
        items.push((
            SceneLabel::Other(i as u16),
            m.clone(),
            UnitQuaternion::identity(),
        ));
    }
    // side by side along X, centred on y = 0
    let mut cursor = 0.0;
    let mut placed = Vec::new();
    let mut placements = Vec::new();
    for (_, m, rot) in &items {
        let w = width_x(m, rot);
        let iso = lay(m, rot, [cursor + 0.5 * w, 0.0]);
        cursor += w + opts.gap_mm;
        placed.push(m.transformed(&iso));
        placements.push(iso);
    }
    let objects: Vec<(SceneLabel, Cuboid)> = items
        .iter()
        .zip(&placed)
        .map(|((l, _, _), m)| (*l, m.bounding_box()))
        .collect();
    let mut meshes = placed.clone();
    let table = match opts.table_margin_mm {
        Some(margin) => {
            let all: Vec<Point3> = placed
                .iter()
                .flat_map(|m| m.vertices().iter().copied())
                .collect();
            let b = bbox(&all);
            let plate = Cuboid {
                min: [b.min[0] - margin, b.min[1] - margin, -3.0],
                max: [b.max[0] + margin, b.max[1] + margin, 0.0],
            };
            meshes.push(TriMesh::cuboid(&plate));
            Some(plate)
        }
        None => None,
    };
    let scene = combine(&meshes)?;
    let scan = scan_as_is(&scene, &opts.scan)?;
    let label = label_points(
        &scan.points,
        &scan.outlier,
        &objects,
        &placed,
        table.as_ref(),
    )?;
    let scan_to_cad = placements[..parts.len()]
        .iter()
        .map(|p| p.inverse())
        .collect();
    Ok(SceneScan {
        points: scan.points,
        scan_to_cad,
        label,
        ray_dirs: scan.ray_dirs,
        image: scan.image,
        objects,
        stats: scan.stats,
    })
}

/// Which object each point lies on: the nearest of the objects whose box (grown by 1 mm)
/// holds it, or the table.
fn label_points(
    points: &[Point3],
    outlier: &[bool],
    objects: &[(SceneLabel, Cuboid)],
    placed: &[TriMesh],
    table: Option<&Cuboid>,
) -> Result<Vec<SceneLabel>, SimError> {
    use rayon::prelude::*;
    let index: Vec<MeshDistance> = placed
        .iter()
        .map(MeshDistance::new)
        .collect::<Result<_, _>>()?;
    Ok(points
        .par_iter()
        .zip(outlier)
        .with_min_len(4096)
        .map(|(p, &out)| {
            if out {
                return SceneLabel::Outlier;
            }
            let mut best = (f64::INFINITY, SceneLabel::Outlier);
            if table.is_some_and(|t| t.grown(1.0).contains(p)) {
                best = (p.z.abs(), SceneLabel::Table);
            }
            for (k, (l, b)) in objects.iter().enumerate() {
                if b.grown(1.0).contains(p) {
                    let d = (index[k].closest(p).point - p).norm();
                    if d < best.0 {
                        best = (d, *l);
                    }
                }
            }
            best.1
        })
        .collect())
}

/// A handheld scan of one part turned by `part.rotation` (any rotation), no table: the side
/// that faces the scanner, and of the opposite side the half with scene x below the part's
/// centre, in one frame.
pub fn simulate_handheld(part: &ScenePart, opts: &ScanOptions) -> Result<SceneScan, SimError> {
    let (_, warped) = warped_mesh(&part.cad, &part.recipe, opts.max_edge, opts.max_triangles)?;
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), part.turn_deg.to_radians());
    let rot_a = turn * part.rotation;
    let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let a = lay(&warped, &rot_a, [0.0, 0.0]);
    let b = lay(&warped, &(flip * rot_a), [0.0, 0.0]);
    let scan_a = scan_as_is(&warped.transformed(&a), opts)?;
    let opts_b = ScanOptions {
        seed: opts.seed.wrapping_add(1),
        ..opts.clone()
    };
    let scan_b = scan_as_is(&warped.transformed(&b), &opts_b)?;
    // view b's points into view a's frame: p_a = a · b⁻¹ · p_b
    let b_to_a = a * b.inverse();
    let centre_x = warped.transformed(&a).bounding_box().center().x;
    let mut points = scan_a.points;
    let mut ray_dirs = scan_a.ray_dirs;
    let mut image = scan_a.image;
    let passes_a = scan_a.passes.len() as u32;
    let mut label: Vec<SceneLabel> = scan_a
        .outlier
        .iter()
        .map(|&o| {
            if o {
                SceneLabel::Outlier
            } else {
                SceneLabel::Part(0)
            }
        })
        .collect();
    for (k, (p, &o)) in scan_b.points.iter().zip(&scan_b.outlier).enumerate() {
        let q = b_to_a * p;
        if q.x < centre_x {
            points.push(q);
            ray_dirs.push(b_to_a.rotation * scan_b.ray_dirs[k]);
            let [pass, profile, column] = scan_b.image[k];
            image.push(if o {
                crate::scan::simulate::NOT_IN_IMAGE
            } else {
                [pass + passes_a, profile, column]
            });
            label.push(if o {
                SceneLabel::Outlier
            } else {
                SceneLabel::Part(0)
            });
        }
    }
    let mut stats = scan_a.stats;
    stats.surface_points += scan_b.stats.surface_points;
    stats.outliers += scan_b.stats.outliers;
    let objects = vec![(SceneLabel::Part(0), bbox(&points))];
    Ok(SceneScan {
        points,
        scan_to_cad: vec![a.inverse()],
        label,
        ray_dirs,
        image,
        objects,
        stats,
    })
}

/// The bodies (connected components by shared vertices) of a mesh, in the order of their
/// first triangle, each as its own mesh (CAD frame).
pub fn bodies(mesh: &TriMesh) -> Vec<TriMesh> {
    let n = mesh.vertices().len();
    let mut up: Vec<usize> = (0..n).collect();
    fn root(up: &mut [usize], mut i: usize) -> usize {
        while up[i] != i {
            up[i] = up[up[i]];
            i = up[i];
        }
        i
    }
    for t in mesh.triangles() {
        let r0 = root(&mut up, t[0] as usize);
        for &v in &t[1..] {
            let r = root(&mut up, v as usize);
            if r != r0 {
                up[r] = r0;
            }
        }
    }
    let mut body_of_root: std::collections::HashMap<usize, usize> = Default::default();
    let mut tris: Vec<Vec<[u32; 3]>> = Vec::new();
    for t in mesh.triangles() {
        let r = root(&mut up, t[0] as usize);
        let next = tris.len();
        let b = *body_of_root.entry(r).or_insert(next);
        if b == next {
            tris.push(Vec::new());
        }
        tris[b].push(*t);
    }
    tris.into_iter()
        .filter_map(|ts| {
            let mut map: std::collections::HashMap<u32, u32> = Default::default();
            let mut verts = Vec::new();
            let local: Vec<[u32; 3]> = ts
                .iter()
                .map(|t| {
                    t.map(|v| {
                        *map.entry(v).or_insert_with(|| {
                            verts.push(mesh.vertices()[v as usize]);
                            (verts.len() - 1) as u32
                        })
                    })
                })
                .collect();
            TriMesh::new(verts, local).ok()
        })
        .collect()
}
