//! Simulated scenes: what a shop-floor scanner sees besides the part. The parts (each warped
//! by its recipe, lying on any of its faces or turned anyhow), a clamp block and other parts
//! are laid loose on a table plate side by side, and the whole scene is scanned by the
//! laser-line simulator of [`crate::scan::simulate`] at once, so that objects shadow each other
//! and the table is seen around them. Objects may instead lie [`Against`] a side of the first
//! part at a gap (0: touching): a clamp block or a stop, or a second copy of the part — the
//! part and what touches it are then one object to the segmentation. A handheld scan has no
//! table: the part is turned by any rotation and seen from two opposite sides, the second only
//! in part.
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

/// A side of the first part as it lies, before its turn: the scene's −X, +X, −Y or +Y.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    XNeg,
    XPos,
    YNeg,
    YPos,
}

impl Side {
    pub const ALL: [Side; 4] = [Side::XNeg, Side::XPos, Side::YNeg, Side::YPos];

    /// `-x`, `+x`, `-y`, `+y`.
    pub fn parse(s: &str) -> Option<Side> {
        Side::ALL.into_iter().find(|f| f.name() == s)
    }

    pub fn name(self) -> &'static str {
        match self {
            Side::XNeg => "-x",
            Side::XPos => "+x",
            Side::YNeg => "-y",
            Side::YPos => "+y",
        }
    }

    fn axis(self) -> usize {
        match self {
            Side::XNeg | Side::XPos => 0,
            Side::YNeg | Side::YPos => 1,
        }
    }

    fn positive(self) -> bool {
        matches!(self, Side::XPos | Side::YPos)
    }
}

/// What lies against the first part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Toucher {
    /// A block (a clamp, a stop) of these extents, X, Y, Z mm, square to the scene.
    Block([f64; 3]),
    /// A second copy of the first part, warped and lying as it does.
    Copy,
}

/// An object laid against a side of the first part, `gap_mm` from its box (0: touching) and
/// centred along that side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Against {
    pub object: Toucher,
    pub side: Side,
    pub gap_mm: f64,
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
    /// Objects laid against the first part instead of beside it (see [`Against`]); copies of
    /// the part are parts too (labelled and posed after the given parts), blocks are
    /// [`SceneLabel::Fixture`]s.
    pub against: Vec<Against>,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions {
            scan: ScanOptions::default(),
            table_margin_mm: Some(30.0),
            clamp_mm: None,
            others: vec![],
            gap_mm: 15.0,
            against: vec![],
        }
    }
}

/// What a point of a scene is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneLabel {
    Part(u16),
    Clamp,
    Other(u16),
    /// Block `i` of the blocks among [`SceneOptions::against`].
    Fixture(u16),
    Table,
    Outlier,
}

/// A scanned scene.
#[derive(Clone, Debug)]
pub struct SceneScan {
    /// Scene frame (table top at z = 0), mm.
    pub points: Vec<Point3>,
    /// True `p_cad = scan_to_cad[i] · p_scene` of part `i` (the given parts, then the copies
    /// of the first lying against it).
    pub scan_to_cad: Vec<Isometry3>,
    /// What each point is (truth).
    pub label: Vec<SceneLabel>,
    /// Laser ray of each point (scene frame; zero for outliers).
    pub ray_dirs: Vec<Vector3>,
    /// Range-image index of each point (see [`crate::scan::simulate::SimulatedScan::image`]; the
    /// second view of a handheld scan has its passes after the first's).
    pub image: Vec<[u32; 3]>,
    /// Bounding box of each object in the scene frame, in the order parts (copies of the first
    /// last), clamp, others, fixtures.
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

/// An object of the scene in its own frame: what it is, its mesh, its rotation (the turn
/// included), and for those lying against the first part, how.
struct Item {
    label: SceneLabel,
    mesh: TriMesh,
    rotation: UnitQuaternion<f64>,
    against: Option<Against>,
}

fn option_error(name: &'static str, message: String) -> SimError {
    SimError::Option { name, message }
}

/// The objects of the scene in the order parts (copies of the first last), clamp, others,
/// fixtures; the options checked.
fn scene_items(parts: &[ScenePart], opts: &SceneOptions) -> Result<Vec<Item>, SimError> {
    if parts.is_empty() {
        return Err(option_error("scene", "no part to scan".into()));
    }
    if !(opts.gap_mm.is_finite() && opts.gap_mm >= 0.0) {
        return Err(option_error(
            "gap",
            format!("{} is not a length", opts.gap_mm),
        ));
    }
    check_against(&opts.against)?;
    let mut items: Vec<Item> = Vec::new();
    for (i, p) in parts.iter().enumerate() {
        let (_, warped) = warped_mesh(
            &p.cad,
            &p.recipe,
            opts.scan.max_edge,
            opts.scan.max_triangles,
        )?;
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p.turn_deg.to_radians());
        items.push(Item {
            label: SceneLabel::Part(i as u16),
            mesh: warped,
            rotation: turn * p.rotation,
            against: None,
        });
    }
    for a in opts.against.iter().filter(|a| a.object == Toucher::Copy) {
        items.push(Item {
            label: SceneLabel::Part(items.len() as u16),
            mesh: items[0].mesh.clone(),
            rotation: items[0].rotation,
            against: Some(*a),
        });
    }
    if let Some(e) = opts.clamp_mm {
        if !e.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(option_error(
                "clamp",
                "the block's extents must be positive".into(),
            ));
        }
        items.push(block_item(SceneLabel::Clamp, e, None));
    }
    for (i, m) in opts.others.iter().enumerate() {
        items.push(Item {
            label: SceneLabel::Other(i as u16),
            mesh: m.clone(),
            rotation: UnitQuaternion::identity(),
            against: None,
        });
    }
    let blocks = opts.against.iter().filter_map(|a| match a.object {
        Toucher::Block(e) => Some((e, *a)),
        Toucher::Copy => None,
    });
    for (k, (e, a)) in blocks.enumerate() {
        items.push(block_item(SceneLabel::Fixture(k as u16), e, Some(a)));
    }
    Ok(items)
}

fn block_item(label: SceneLabel, e: [f64; 3], against: Option<Against>) -> Item {
    Item {
        label,
        mesh: TriMesh::cuboid(&Cuboid {
            min: [0.0; 3],
            max: e,
        }),
        rotation: UnitQuaternion::identity(),
        against,
    }
}

/// Gaps are lengths, blocks have positive extents, one object a side.
fn check_against(against: &[Against]) -> Result<(), SimError> {
    for (k, a) in against.iter().enumerate() {
        if !(a.gap_mm.is_finite() && a.gap_mm >= 0.0) {
            return Err(option_error(
                "against",
                format!("the gap {} mm is not a length", a.gap_mm),
            ));
        }
        if let Toucher::Block(e) = a.object {
            if !e.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(option_error(
                    "against",
                    "the block's extents must be positive".into(),
                ));
            }
        }
        if against[..k].iter().any(|b| b.side == a.side) {
            return Err(option_error(
                "against",
                format!("two objects against the part's {} side", a.side.name()),
            ));
        }
    }
    Ok(())
}

/// Placements (mesh frame → scene frame) of the items: side by side along X, centred on
/// y = 0, `gap` apart; the first part and what lies against it as one group.
fn place_items(items: &[Item], turn_deg: f64, gap: f64) -> Vec<Isometry3> {
    let mut placements = vec![Isometry3::identity(); items.len()];
    let mut cursor = 0.0;
    let mut group_done = false;
    for (k, it) in items.iter().enumerate() {
        let in_group = k == 0 || it.against.is_some();
        if in_group && items.iter().any(|i| i.against.is_some()) {
            if !group_done {
                cursor += place_group(items, turn_deg, cursor, &mut placements) + gap;
                group_done = true;
            }
            continue;
        }
        let w = width_x(&it.mesh, &it.rotation);
        placements[k] = lay(&it.mesh, &it.rotation, [cursor + 0.5 * w, 0.0]);
        cursor += w + gap;
    }
    placements
}

/// The first part and the items against it: each laid on z = 0 against its side of the part
/// as the part lies before its turn (its box `gap_mm` from the part's, centred along that
/// side), the group then turned by `turn_deg` about the part's centre and shifted to start at
/// x = `cursor`. Fills their placements; returns the group's width along X.
fn place_group(items: &[Item], turn_deg: f64, cursor: f64, placements: &mut [Isometry3]) -> f64 {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_deg.to_radians());
    let unturn = |r: &UnitQuaternion<f64>| turn.inverse() * r;
    let part = lay(&items[0].mesh, &unturn(&items[0].rotation), [0.0, 0.0]);
    let pb = items[0].mesh.transformed(&part).bounding_box();
    let mut local: Vec<(usize, Isometry3)> = vec![(0, part)];
    for (k, it) in items.iter().enumerate() {
        let Some(a) = it.against else { continue };
        let rot = unturn(&it.rotation);
        let iso = lay(&it.mesh, &rot, [0.0, 0.0]);
        let b = it.mesh.transformed(&iso).bounding_box();
        let ax = a.side.axis();
        let shift = if a.side.positive() {
            pb.max[ax] + a.gap_mm - b.min[ax]
        } else {
            pb.min[ax] - a.gap_mm - b.max[ax]
        };
        let mut t = Vector3::zeros();
        t[ax] = shift;
        local.push((k, Translation3::from(t) * iso));
    }
    let turned: Vec<(usize, Isometry3)> = local
        .into_iter()
        .map(|(k, iso)| {
            (
                k,
                Isometry3::from_parts(Translation3::identity(), turn) * iso,
            )
        })
        .collect();
    let all: Vec<Point3> = turned
        .iter()
        .flat_map(|(k, iso)| items[*k].mesh.vertices().iter().map(move |p| iso * p))
        .collect();
    let b = bbox(&all);
    let shift = Translation3::new(cursor - b.min[0], 0.0, 0.0);
    for (k, iso) in turned {
        placements[k] = shift * iso;
    }
    b.extent()[0]
}

/// Lays the parts, the clamp block and the other objects side by side along X on a table
/// (what lies against the first part, against it) and scans the scene (see the module doc).
pub fn simulate_scene(parts: &[ScenePart], opts: &SceneOptions) -> Result<SceneScan, SimError> {
    let items = scene_items(parts, opts)?;
    let placements = place_items(&items, parts[0].turn_deg, opts.gap_mm);
    let placed: Vec<TriMesh> = items
        .iter()
        .zip(&placements)
        .map(|(it, iso)| it.mesh.transformed(iso))
        .collect();
    let objects: Vec<(SceneLabel, Cuboid)> = items
        .iter()
        .zip(&placed)
        .map(|(it, m)| (it.label, m.bounding_box()))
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
    let n_parts = items
        .iter()
        .filter(|it| matches!(it.label, SceneLabel::Part(_)))
        .count();
    let scan_to_cad = placements[..n_parts].iter().map(|p| p.inverse()).collect();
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
