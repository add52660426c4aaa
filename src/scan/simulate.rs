//! A laser-line scanner simulator: a synthetic scan of a part warped by a recipe, as a
//! Micro-Epsilon scanCONTROL 2700-25 on a linear axis would deliver it.
//!
//! **The part.** A copy of the CAD refined to edges of at most `max_edge` mm (every longer
//! edge split at shared midpoints, a sliver of a CAD export zipped into one strip:
//! [`crate::geometry::refine::split`]; the count is checked against `max_triangles` before
//! anything is allocated) is mapped vertex by vertex through the recipe,
//! `x' = x + Σ f_e u_e(x)` (CAD frame). The refined mesh is only the index for ray casting
//! and occlusion: every hit is then moved onto the *exactly* warped surface by Newton's method
//! on `W(a + β₁ e₁ + β₂ e₂) = o + s·u` (`a, e₁, e₂` the nominal triangle, `o + s·u` the ray,
//! unknowns `β₁, β₂, s`), so the points carry no chord error of the refinement.
//!
//! **The pose.** With a [`TablePose`] the warped part is turned over 180° about X (when
//! `upside_down`), tilted about the scanner's X and Y axes, turned about Z, laid on the table
//! `z = 0` with its lowest point and its bounding-box centre at `x = y = 0`, and shifted by
//! `offset`: `p_scan = R p_cad + t`. The points come out in that scanner frame, and
//! [`SimulatedScan::scan_to_cad`] is the inverse (`p_cad = Rᵀ (p_scan − t)`). Without a pose
//! the scanner frame is the CAD frame and the table lies at the warped part's lowest Z.
//!
//! **The sensor** ([`SensorModel`]; data-sheet values of the scanCONTROL 2700-25, rounded).
//! The laser fans out in the sensor's Y–Z plane from a virtual apex behind the sensor, so the
//! line is `width_start` wide at the start of the measuring range and `width_end` at its end;
//! it holds `points` rays spaced evenly across the line. The sensor looks down −Z, pitched
//! about Y by ±`pitch_deg` (two sweeps, one each way, so that both end faces of a part are
//! lit; one vertical sweep for a pitch of 0), and moves along X in steps of `spacing` mm.
//! Lanes side by side in Y cover parts wider than the line, levels one above the other
//! cover parts taller than the measuring range. A ray gives a point when:
//! - its first hit on the part lies within the measuring range (depth along the sensor axis
//!   in `[range_start, range_end]` mm) and above the table;
//! - the laser meets the face at an incidence below `max_incidence_deg`;
//! - the camera, `range_mid · tan(triangulation_deg)` mm beside the laser along X, sees the
//!   same side of the face at an angle below `max_incidence_deg`, and the line of sight from
//!   the point to it is not blocked by the part (triangulation needs both rays free).
//!
//! The underside of a part resting on the table faces away from every laser ray, so it is
//! never seen. **Noise** is Gaussian along the laser ray (σ = `noise_sigma`, mm);
//! **outliers** (a fraction `outlier_fraction` of the output) are spread uniformly over the
//! part's bounding box grown by [`OUTLIER_MARGIN`] and mixed into the point order.
//!
//! Reproducible: every profile draws from its own ChaCha8 stream of `seed`, and profiles are
//! gathered in order, so a seed gives the same points whatever the thread count.

use nalgebra::{Matrix3 as NMatrix3, Rotation3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::geometry::distance::{DistanceError, MeshDistance};
use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::geometry::refine::{split_to_edge, RefineError};
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::progress::{NoProgress, Progress};

/// mm around the part's bounding box within which outliers are spread.
pub const OUTLIER_MARGIN: f64 = 2.0;

/// The range-image index of a point that is not in the image (an outlier).
pub const NOT_IN_IMAGE: [u32; 3] = [u32::MAX; 3];

/// Stream of the random generator that places the outliers (profiles use 0, 1, 2, …).
const OUTLIER_STREAM: u64 = u64::MAX;

/// The optical model of the line sensor. Lengths in mm, angles in degrees.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorModel {
    /// Points per profile (camera columns).
    pub points: usize,
    /// Start and end of the measuring range: depth along the sensor axis, mm.
    pub range_start: f64,
    pub range_end: f64,
    /// Length of the laser line at the start and at the end of the range, mm.
    pub width_start: f64,
    pub width_end: f64,
    /// Angle between the laser and the camera's line of sight at mid-range.
    pub triangulation_deg: f64,
    /// Pitch of the sensor about Y for the sweeps (0: one vertical sweep).
    pub pitch_deg: f64,
    /// Steepest incidence (from the face normal) at which laser and camera still work.
    pub max_incidence_deg: f64,
}

impl Default for SensorModel {
    /// scanCONTROL 2700-25: 640 points, range 53.5–78.5 mm, line 23.4–29.3 mm; the
    /// triangulation angle and the pitch are this simulator's assumptions.
    fn default() -> Self {
        SensorModel {
            points: 640,
            range_start: 53.5,
            range_end: 78.5,
            width_start: 23.4,
            width_end: 29.3,
            triangulation_deg: 25.0,
            pitch_deg: 20.0,
            max_incidence_deg: 85.0,
        }
    }
}

impl SensorModel {
    /// Mid-range depth, mm.
    pub fn range_mid(&self) -> f64 {
        0.5 * (self.range_start + self.range_end)
    }
    /// Distance between laser and camera along the sensor's X axis, mm.
    pub fn baseline(&self) -> f64 {
        self.range_mid() * self.triangulation_deg.to_radians().tan()
    }
    /// Line width per mm of depth (the fan's full opening, `2 tan α_max`).
    fn fan_slope(&self) -> f64 {
        (self.width_end - self.width_start) / (self.range_end - self.range_start)
    }
    /// Distance of the fan's virtual apex behind the sensor's reference point, mm.
    fn apex_back(&self) -> f64 {
        self.width_start / self.fan_slope() - self.range_start
    }
}

/// How the part lies on the scanner's table.
#[derive(Clone, Debug, PartialEq)]
pub struct TablePose {
    /// Turn about the scanner's Z axis, degrees.
    pub turn_deg: f64,
    /// Tilt about the scanner's X and Y axes, degrees (applied before the turn).
    pub tilt_deg: [f64; 2],
    /// Shift in the scanner frame after laying the part down, mm.
    pub offset: Vector3,
    /// Turned over 180° about X first: the second view, showing the down skin.
    pub upside_down: bool,
}

impl Default for TablePose {
    fn default() -> Self {
        TablePose {
            turn_deg: 0.0,
            tilt_deg: [0.0, 0.0],
            offset: Vector3::zeros(),
            upside_down: false,
        }
    }
}

/// Options of [`simulate_scan`].
#[derive(Clone, Debug, PartialEq)]
pub struct ScanOptions {
    /// σ of the Gaussian noise along the laser ray, mm.
    pub noise_sigma: f64,
    /// Fraction of the output points that are outliers, in `[0, 1)`.
    pub outlier_fraction: f64,
    pub seed: u64,
    /// Profile spacing along the axis of motion (scanner X), mm.
    pub spacing: f64,
    /// Longest edge of the refined mesh that carries the warp, mm.
    pub max_edge: f64,
    /// Pose on the table; None: the scanner frame is the CAD frame.
    pub pose: Option<TablePose>,
    pub sensor: SensorModel,
    /// Refuse refinements beyond this many triangles (memory: ~0.3 kB each).
    pub max_triangles: usize,
}

/// Default of [`ScanOptions::max_triangles`].
pub const DEFAULT_MAX_TRIANGLES: usize = 6_000_000;

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            noise_sigma: 0.015,
            outlier_fraction: 0.005,
            seed: 0,
            spacing: 0.1,
            max_edge: 0.5,
            pose: None,
            sensor: SensorModel::default(),
            max_triangles: DEFAULT_MAX_TRIANGLES,
        }
    }
}

/// One sweep of the sensor along X: its pitch, lane and height (scanner frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pass {
    pub pitch_deg: f64,
    /// Y of the laser plane's centre line, mm.
    pub lane_y: f64,
    /// Z of the sensor's reference point (depth 0), mm.
    pub sensor_z: f64,
    /// Axis position (scanner X) of the first profile, and the number of profiles.
    pub first_x: f64,
    pub profiles: usize,
}

/// What happened to the rays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScanStats {
    pub warped_triangles: usize,
    pub profiles: usize,
    pub rays: usize,
    /// Rays whose first hit lay on the part.
    pub hits: usize,
    pub out_of_range: usize,
    pub too_oblique: usize,
    pub camera_blocked: usize,
    /// Hits kept on the mesh because the exact-surface Newton step did not converge.
    pub not_refined: usize,
    pub surface_points: usize,
    pub outliers: usize,
}

/// A simulated scan.
#[derive(Clone, Debug)]
pub struct SimulatedScan {
    /// The points, scanner frame (the CAD frame without a pose), mm.
    pub points: Vec<Point3>,
    /// `p_cad = scan_to_cad · p_scan`.
    pub scan_to_cad: Isometry3,
    /// Which points are outliers.
    pub outlier: Vec<bool>,
    /// Unit direction of the laser ray of each point (scanner frame; zero for outliers).
    pub ray_dirs: Vec<Vector3>,
    /// Where each point lies in the range image: `[pass, profile, column]` (the pass of
    /// [`SimulatedScan::passes`], the profile within it, the sensor column), or
    /// [`NOT_IN_IMAGE`] for outliers. What [`crate::scan::scan_mesh`] triangulates.
    pub image: Vec<[u32; 3]>,
    /// Lowest Z of the part in the scanner frame, where the table is, mm.
    pub table_z: f64,
    pub passes: Vec<Pass>,
    pub stats: ScanStats,
}

/// Why a scan could not be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("simulate: option {name}: {message}")]
    Option { name: &'static str, message: String },
    /// The CAD refined to `max_edge` needs more than `limit` triangles (`input`: the CAD's).
    #[error("{}", too_fine(*.max_edge, *.input, *.limit))]
    TooFine {
        max_edge: f64,
        input: usize,
        limit: usize,
    },
    #[error("simulate: the recipe folds the refined part: {0}")]
    Warp(#[source] MeshError),
    #[error("simulate: {0}")]
    Refine(#[source] RefineError),
    #[error("simulate: {0}")]
    Distance(#[from] DistanceError),
    #[error("simulate: the scanner saw nothing of the part")]
    NothingSeen,
}

fn too_fine(max_edge: f64, input: usize, limit: usize) -> String {
    if input > limit {
        format!("simulate: the CAD has {input} triangles, more than the limit of {limit} (raise --max-triangles)")
    } else {
        format!("simulate: refining the CAD ({input} triangles) to edges of at most {max_edge} mm needs more than {limit} triangles (raise --max-edge or --max-triangles)")
    }
}

fn option_error(name: &'static str, message: impl Into<String>) -> SimError {
    SimError::Option {
        name,
        message: message.into(),
    }
}

impl ScanOptions {
    fn validate(&self) -> Result<(), SimError> {
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(self.noise_sigma.is_finite() && self.noise_sigma >= 0.0) {
            return Err(option_error(
                "noise",
                format!("{} is not a non-negative length", self.noise_sigma),
            ));
        }
        if !(self.outlier_fraction >= 0.0 && self.outlier_fraction < 1.0) {
            return Err(option_error(
                "outliers",
                format!("{} is not a fraction in [0, 1)", self.outlier_fraction),
            ));
        }
        if !finite_pos(self.spacing) {
            return Err(option_error(
                "spacing",
                format!("{} is not a positive length", self.spacing),
            ));
        }
        if !finite_pos(self.max_edge) {
            return Err(option_error(
                "max-edge",
                format!("{} is not a positive length", self.max_edge),
            ));
        }
        let s = &self.sensor;
        if s.points < 2 {
            return Err(option_error("sensor points", "a profile needs at least 2"));
        }
        if !(finite_pos(s.range_start) && s.range_end.is_finite() && s.range_end > s.range_start) {
            return Err(option_error(
                "sensor range",
                "needs 0 < range_start < range_end",
            ));
        }
        if !(finite_pos(s.width_start) && s.width_end.is_finite() && s.width_end > s.width_start) {
            return Err(option_error(
                "sensor width",
                "needs 0 < width_start < width_end (a fan)",
            ));
        }
        if !(s.triangulation_deg > 0.0 && s.triangulation_deg < 80.0) {
            return Err(option_error(
                "triangulation angle",
                format!("{}° is not in (0°, 80°)", s.triangulation_deg),
            ));
        }
        if s.pitch_deg.is_nan() || s.pitch_deg.abs() >= 60.0 {
            return Err(option_error(
                "pitch-deg",
                format!("{}° is not in (−60°, 60°)", s.pitch_deg),
            ));
        }
        if !(s.max_incidence_deg > 0.0 && s.max_incidence_deg < 90.0) {
            return Err(option_error(
                "max incidence",
                format!("{}° is not in (0°, 90°)", s.max_incidence_deg),
            ));
        }
        if let Some(p) = &self.pose {
            let all = [p.turn_deg, p.tilt_deg[0], p.tilt_deg[1]];
            if !all.iter().chain(p.offset.iter()).all(|v| v.is_finite()) {
                return Err(option_error("pose", "turn, tilt and offset must be finite"));
            }
            if p.tilt_deg.iter().any(|t| t.abs() > 45.0) {
                return Err(option_error(
                    "tilt-deg",
                    "a part lying on the table tilts by less than 45°",
                ));
            }
        }
        Ok(())
    }
}

/// The refined CAD and the refined CAD mapped through the recipe (CAD frame): the index of
/// the exact surface, and the surface that is scanned. Fails (before allocating) when the
/// refinement would exceed `max_triangles`.
pub fn warped_mesh(
    cad: &TriMesh,
    recipe: &dyn DisplacementField,
    max_edge: f64,
    max_triangles: usize,
) -> Result<(TriMesh, TriMesh), SimError> {
    let refined = split_to_edge(cad, max_edge, max_triangles).map_err(|e| match e {
        RefineError::TooManyTriangles { limit, input, .. } => SimError::TooFine {
            max_edge,
            input,
            limit,
        },
        RefineError::MaxEdge(_) => option_error(
            "max-edge",
            format!("{max_edge} is not a positive length above the resolution of the CAD"),
        ),
        other => SimError::Refine(other),
    })?;
    let warped = warp(&refined, recipe)?;
    Ok((refined, warped))
}

fn warp(refined: &TriMesh, recipe: &dyn DisplacementField) -> Result<TriMesh, SimError> {
    let moved: Vec<Point3> = refined
        .vertices()
        .par_iter()
        .with_min_len(4096)
        .map(|p| recipe.map(p))
        .collect();
    TriMesh::new(moved, refined.triangles().to_vec()).map_err(SimError::Warp)
}

/// `cad_to_scan` of a part (its warped vertices given, CAD frame) laid on the table.
pub fn placement(warped_vertices: &[Point3], pose: &TablePose) -> Isometry3 {
    let over = if pose.upside_down {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    } else {
        UnitQuaternion::identity()
    };
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pose.tilt_deg[1].to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pose.tilt_deg[0].to_radians());
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pose.turn_deg.to_radians());
    let rot = turn * tilt * over;
    let rotated: Vec<Point3> = warped_vertices.iter().map(|p| rot * p).collect();
    let bbox = Cuboid::bounding(&rotated).unwrap_or(Cuboid {
        min: [0.0; 3],
        max: [0.0; 3],
    });
    let c = bbox.center();
    let t = Vector3::new(-c.x, -c.y, -bbox.min[2]) + pose.offset;
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// A simulated scan of `cad` warped by `recipe` (see the module doc).
pub fn simulate_scan(
    cad: &TriMesh,
    recipe: &dyn DisplacementField,
    opts: &ScanOptions,
) -> Result<SimulatedScan, SimError> {
    simulate_scan_with_progress(cad, recipe, opts, &NoProgress)
}

/// [`simulate_scan`], advancing `progress` by one per profile (its length is set here).
pub fn simulate_scan_with_progress(
    cad: &TriMesh,
    recipe: &dyn DisplacementField,
    opts: &ScanOptions,
    progress: &dyn Progress,
) -> Result<SimulatedScan, SimError> {
    opts.validate()?;
    let (refined, warped) = warped_mesh(cad, recipe, opts.max_edge, opts.max_triangles)?;
    let cad_to_scan = match &opts.pose {
        Some(pose) => placement(warped.vertices(), pose),
        None => Isometry3::identity(),
    };
    let placed = warped.transformed(&cad_to_scan);
    drop(warped);
    let index = MeshDistance::new(&placed)?;
    let bbox = placed.bounding_box();
    let passes = plan_passes(&bbox, &opts.sensor, opts.spacing);
    let sensor = &opts.sensor;

    // (pass, profile) jobs in a fixed order; each its own random stream
    let jobs: Vec<(usize, usize)> = passes
        .iter()
        .enumerate()
        .flat_map(|(p, pass)| (0..pass.profiles).map(move |k| (p, k)))
        .collect();
    progress.set_length(jobs.len() as u64);
    let scan = Scanner {
        index: &index,
        refined: &refined,
        placed: &placed,
        recipe,
        cad_to_scan,
        scan_to_cad: cad_to_scan.inverse(),
        sensor,
        table_z: bbox.min[2],
        noise: opts.noise_sigma,
        cos_max: sensor.max_incidence_deg.to_radians().cos(),
        apex_back: sensor.apex_back(),
    };
    let profiles: Vec<Profile> = jobs
        .par_iter()
        .enumerate()
        .map(|(stream, &(p, k))| {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
            rng.set_stream(stream as u64);
            let pass = &passes[p];
            let out = scan.profile(pass, pass.first_x + k as f64 * opts.spacing, &mut rng);
            progress.inc(1);
            out
        })
        .collect();

    let mut stats = ScanStats {
        warped_triangles: placed.triangles().len(),
        profiles: profiles.len(),
        ..ScanStats::default()
    };
    let mut surface: Vec<(Point3, Vector3, [u32; 3])> = Vec::new();
    for (pr, &(p, k)) in profiles.into_iter().zip(&jobs) {
        stats.rays += pr.rays;
        stats.hits += pr.hits;
        stats.out_of_range += pr.out_of_range;
        stats.too_oblique += pr.too_oblique;
        stats.camera_blocked += pr.camera_blocked;
        stats.not_refined += pr.not_refined;
        surface.extend(
            pr.points
                .into_iter()
                .map(|(q, u, col)| (q, u, [p as u32, k as u32, col])),
        );
    }
    if surface.is_empty() {
        return Err(SimError::NothingSeen);
    }
    stats.surface_points = surface.len();

    let (points, ray_dirs, image, is_out) = mix_outliers(surface, &bbox, opts, &mut stats);
    Ok(SimulatedScan {
        points,
        scan_to_cad: cad_to_scan.inverse(),
        outlier: is_out,
        ray_dirs,
        image,
        table_z: bbox.min[2],
        passes,
        stats,
    })
}

/// The surface points (with their ray directions) with outliers mixed in at seeded slots: a
/// fraction `opts.outlier_fraction` of the output, uniform over `bbox` (scanner frame) grown
/// by [`OUTLIER_MARGIN`] (ray direction zero, not in the range image). Returns the points,
/// their ray directions, their range-image indices and which are outliers, and counts the
/// outliers in `stats`.
#[allow(clippy::type_complexity)]
fn mix_outliers(
    surface: Vec<(Point3, Vector3, [u32; 3])>,
    bbox: &Cuboid,
    opts: &ScanOptions,
    stats: &mut ScanStats,
) -> (Vec<Point3>, Vec<Vector3>, Vec<[u32; 3]>, Vec<bool>) {
    // outliers: a fraction f of the total, so n_out = f/(1−f) · n_surface
    let f = opts.outlier_fraction;
    let n_out = (f / (1.0 - f) * surface.len() as f64).round() as usize;
    stats.outliers = n_out;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    rng.set_stream(OUTLIER_STREAM);
    let spread = Cuboid {
        min: [
            bbox.min[0] - OUTLIER_MARGIN,
            bbox.min[1] - OUTLIER_MARGIN,
            bbox.min[2],
        ],
        max: [
            bbox.max[0] + OUTLIER_MARGIN,
            bbox.max[1] + OUTLIER_MARGIN,
            bbox.max[2] + OUTLIER_MARGIN,
        ],
    };
    let total = surface.len() + n_out;
    // positions of the outliers in the output: n_out distinct slots of `total`
    let mut is_out = vec![false; total];
    for slot in rand::seq::index::sample(&mut rng, total, n_out) {
        is_out[slot] = true;
    }
    let mut points = Vec::with_capacity(total);
    let mut ray_dirs = Vec::with_capacity(total);
    let mut image = Vec::with_capacity(total);
    let mut next = surface.into_iter();
    for &o in &is_out {
        if o {
            points.push(Point3::new(
                rng.random_range(spread.min[0]..spread.max[0]),
                rng.random_range(spread.min[1]..spread.max[1]),
                rng.random_range(spread.min[2]..spread.max[2]),
            ));
            ray_dirs.push(Vector3::zeros());
            image.push(NOT_IN_IMAGE);
        } else if let Some((p, u, at)) = next.next() {
            points.push(p);
            ray_dirs.push(u);
            image.push(at);
        }
    }
    (points, ray_dirs, image, is_out)
}

/// Lanes, levels and sweeps that cover `bbox` (scanner frame).
fn plan_passes(bbox: &Cuboid, sensor: &SensorModel, spacing: f64) -> Vec<Pass> {
    let pitches: Vec<f64> = if sensor.pitch_deg == 0.0 {
        vec![0.0]
    } else {
        vec![sensor.pitch_deg.abs(), -sensor.pitch_deg.abs()]
    };
    let e = bbox.extent();
    // lanes over the part: the line is narrowest at the start of the range; overlap by 10 %
    let lane_width = 0.9 * sensor.width_start;
    let lanes = ((e[1] / lane_width).ceil() as usize).max(1);
    let mut lane_ys: Vec<f64> = (0..lanes)
        .map(|lane| bbox.min[1] + (lane as f64 + 0.5) * e[1] / lanes as f64)
        .collect();
    // and one lane beyond each side face, whose fan edge lights that face at the least
    // grazing incidence the fan allows (a fan ray at lateral slope m meets a vertical face
    // at incidence atan(1/|m|))
    let half = 0.5 * sensor.fan_slope();
    let m_min = (90.0 - sensor.max_incidence_deg).to_radians().tan();
    if m_min < half {
        let delta = 0.5 * (m_min + half) * (sensor.range_mid() + sensor.apex_back());
        lane_ys.insert(0, bbox.min[1] - delta);
        lane_ys.push(bbox.max[1] + delta);
    }
    let mut passes = Vec::new();
    for &pitch in &pitches {
        let cos_p = pitch.to_radians().cos();
        let tan_p = pitch.to_radians().tan();
        // levels: the vertical depth of field is (range_end − range_start)·cos(pitch), keep
        // 1 mm of it as overlap
        let depth = (sensor.range_end - sensor.range_start) * cos_p;
        let levels = (((e[2] + 1.0) / (depth - 1.0)).ceil() as usize).max(1);
        for &lane_y in &lane_ys {
            for level in 0..levels {
                // centres of the levels spread evenly over the part's height
                let zc = bbox.min[2] + (level as f64 + 0.5) * e[2] / levels as f64;
                let sensor_z = zc + sensor.range_mid() * cos_p;
                // the laser plane at axis position s meets height z at x = s − tan(p)(z_s − z)
                let reach = [
                    tan_p * (sensor_z - bbox.max[2]),
                    tan_p * (sensor_z - bbox.min[2]),
                ];
                let s_lo = bbox.min[0] + reach[0].min(reach[1]) - spacing;
                let s_hi = bbox.max[0] + reach[0].max(reach[1]) + spacing;
                let k0 = (s_lo / spacing).floor();
                let k1 = (s_hi / spacing).ceil();
                passes.push(Pass {
                    pitch_deg: pitch,
                    lane_y,
                    sensor_z,
                    first_x: k0 * spacing,
                    profiles: (k1 - k0) as usize + 1,
                });
            }
        }
    }
    passes
}

/// The points of one profile and what happened to its rays.
#[derive(Default)]
struct Profile {
    /// Point, ray direction, sensor column.
    points: Vec<(Point3, Vector3, u32)>,
    rays: usize,
    hits: usize,
    out_of_range: usize,
    too_oblique: usize,
    camera_blocked: usize,
    not_refined: usize,
}

struct Scanner<'a> {
    index: &'a MeshDistance,
    refined: &'a TriMesh,
    placed: &'a TriMesh,
    recipe: &'a dyn DisplacementField,
    cad_to_scan: Isometry3,
    scan_to_cad: Isometry3,
    sensor: &'a SensorModel,
    table_z: f64,
    noise: f64,
    cos_max: f64,
    apex_back: f64,
}

impl Scanner<'_> {
    fn profile(&self, pass: &Pass, s: f64, rng: &mut ChaCha8Rng) -> Profile {
        let sensor = self.sensor;
        let pitch = Rotation3::from_axis_angle(&Vector3::y_axis(), pass.pitch_deg.to_radians());
        let axis = pitch * Vector3::new(0.0, 0.0, -1.0);
        let reference = Point3::new(s, pass.lane_y, pass.sensor_z);
        let apex = reference - axis * self.apex_back;
        // the camera sits on the side the laser leans away from
        let side = if pass.pitch_deg < 0.0 { -1.0 } else { 1.0 };
        let camera = reference + pitch * Vector3::new(side * sensor.baseline(), 0.0, 0.0);
        let half = 0.5 * sensor.fan_slope();
        let normal = Normal::new(0.0, self.noise.max(f64::MIN_POSITIVE)).ok();
        let mut out = Profile::default();
        for j in 0..sensor.points {
            out.rays += 1;
            let m = (2.0 * j as f64 / (sensor.points - 1) as f64 - 1.0) * half;
            let cos_a = 1.0 / (1.0 + m * m).sqrt();
            let dir = pitch * Vector3::new(0.0, m * cos_a, -cos_a);
            let max_toi = (sensor.range_end + self.apex_back) / cos_a;
            let Some(hit) = self.index.ray_cast(&apex, &dir, max_toi) else {
                continue;
            };
            if hit.point.z < self.table_z {
                continue;
            }
            out.hits += 1;
            let depth = hit.toi * cos_a - self.apex_back;
            if depth < sensor.range_start || depth > sensor.range_end {
                out.out_of_range += 1;
                continue;
            }
            if -dir.dot(&hit.normal) <= self.cos_max {
                out.too_oblique += 1;
                continue;
            }
            let to_cam = camera - hit.point;
            let cam_dist = to_cam.norm();
            let view = to_cam / cam_dist;
            if view.dot(&hit.normal) <= self.cos_max {
                out.too_oblique += 1;
                continue;
            }
            // start the line of sight just off the face, so it does not hit its own triangle
            let from = hit.point + hit.normal * 1e-6;
            if self.index.ray_cast(&from, &view, cam_dist).is_some() {
                out.camera_blocked += 1;
                continue;
            }
            let exact = match self.exact_hit(hit.triangle as usize, &apex, &dir, hit.toi) {
                Some(p) => p,
                None => {
                    out.not_refined += 1;
                    hit.point
                }
            };
            let e = match &normal {
                Some(nd) if self.noise > 0.0 => nd.sample(rng),
                _ => 0.0,
            };
            out.points.push((exact + dir * e, dir, j as u32));
        }
        out
    }

    /// The hit of the ray `origin + s·dir` (scanner frame) on the exactly warped surface near
    /// triangle `t`: Newton on `W(a + β₁e₁ + β₂e₂) = o + s·u` in the CAD frame, from the
    /// mesh hit at `s0`. The point is returned in the scanner frame.
    fn exact_hit(&self, t: usize, origin: &Point3, dir: &Vector3, s0: f64) -> Option<Point3> {
        let [a, b, c] = self.refined.triangle(t);
        let (e1, e2) = (b - a, c - a);
        let o = self.scan_to_cad * origin;
        let u = self.scan_to_cad.rotation * dir;
        // start: barycentric coordinates of the mesh hit on the warped triangle
        let [wa, wb, wc] = self.placed.triangle(t);
        let (f1, f2) = (wb - wa, wc - wa);
        let h = origin + dir * s0 - wa;
        let g = nalgebra::Matrix2::new(f1.dot(&f1), f1.dot(&f2), f1.dot(&f2), f2.dot(&f2));
        let beta = g
            .lu()
            .solve(&nalgebra::Vector2::new(f1.dot(&h), f2.dot(&h)))?;
        let mut x = Vector3::new(beta.x, beta.y, s0);
        for _ in 0..8 {
            let q = a + e1 * x[0] + e2 * x[1];
            let r = self.recipe.map(&q) - (o + u * x[2]);
            if r.norm() < 1e-11 {
                // a point far outside its triangle means the Newton walk went astray
                if x[0] < -0.5 || x[1] < -0.5 || x[0] + x[1] > 1.5 {
                    return None;
                }
                return Some(self.cad_to_scan * self.recipe.map(&q));
            }
            let jw = NMatrix3::identity() + self.recipe.displacement_jacobian(&q);
            let j = NMatrix3::from_columns(&[jw * e1, jw * e2, -u]);
            let step = j.lu().solve(&(-r))?;
            x += step;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ffd::InverseOptions;
    use crate::model::effects::{effect_by_name, EffectInstance};
    use crate::model::recipe::Recipe;

    /// Outward-oriented boxes as one mesh (each 12 triangles).
    fn boxes(cs: &[Cuboid]) -> TriMesh {
        let mut v = Vec::new();
        let mut t = Vec::new();
        for c in cs {
            let o = v.len() as u32;
            v.extend(c.corners());
            for tri in crate::geometry::mesh::CUBOID_TRIANGLES {
                t.push([o + tri[0], o + tri[1], o + tri[2]]);
            }
        }
        TriMesh::new(v, t).unwrap()
    }

    fn bar() -> Cuboid {
        Cuboid::new([0.0, 0.0, 0.0], [95.0, 20.0, 8.0]).unwrap()
    }

    /// Curling and shrinkage on the bar, as in the sample `bar-curl-shrink`.
    fn bar_recipe() -> Recipe {
        let c = bar();
        Recipe::new(vec![
            EffectInstance::new(
                effect_by_name("curling").unwrap(),
                c,
                vec![27.5, 0.42, 0.24],
            )
            .unwrap(),
            EffectInstance::new(
                effect_by_name("shrinkage").unwrap(),
                c,
                effect_by_name("shrinkage").unwrap().example(&c),
            )
            .unwrap(),
        ])
    }

    /// Signed distance to an axis-aligned box and the face (axis, +1/−1) nearest to `p`.
    fn box_distance(c: &Cuboid, p: &Point3) -> (f64, usize, f64) {
        let ctr = c.center();
        let e = c.extent();
        let q: Vec<f64> = (0..3).map(|a| (p[a] - ctr[a]).abs() - 0.5 * e[a]).collect();
        let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
        let inside = q[0].max(q[1]).max(q[2]).min(0.0);
        let axis = (0..3)
            .max_by(|&a, &b| q[a].partial_cmp(&q[b]).unwrap())
            .unwrap();
        let side = if p[axis] > ctr[axis] { 1.0 } else { -1.0 };
        (outside + inside, axis, side)
    }

    fn quick(seed: u64) -> ScanOptions {
        ScanOptions {
            seed,
            spacing: 1.0,
            max_edge: 1.0,
            ..ScanOptions::default()
        }
    }

    /// Nominal (unwarped) CAD position of a scan point.
    fn nominal(scan: &SimulatedScan, recipe: &Recipe, i: usize) -> Point3 {
        let p = scan.scan_to_cad * scan.points[i];
        recipe.inverse(&p, &InverseOptions::default()).unwrap()
    }

    #[test]
    fn noise_free_points_lie_on_the_exactly_warped_surface() {
        let seed = 1;
        let recipe = bar_recipe();
        let opts = ScanOptions {
            noise_sigma: 0.0,
            outlier_fraction: 0.0,
            ..quick(seed)
        };
        let scan = simulate_scan(&boxes(&[bar()]), &recipe, &opts).unwrap();
        assert!(scan.points.len() > 50_000, "seed {seed}: {:?}", scan.stats);
        assert_eq!(scan.stats.not_refined, 0, "{:?}", scan.stats);
        let mut faces = [[0usize; 2]; 3];
        let mut worst: f64 = 0.0;
        for i in 0..scan.points.len() {
            let q = nominal(&scan, &recipe, i);
            let (d, axis, side) = box_distance(&bar(), &q);
            worst = worst.max(d.abs());
            faces[axis][usize::from(side > 0.0)] += 1;
        }
        assert!(worst < 1e-8, "seed {seed}: worst distance {worst:e} mm");
        // top, both ends and both sides are seen; the bottom never
        assert_eq!(faces[2][0], 0, "seed {seed}: bottom points {faces:?}");
        for (axis, f) in faces.iter().enumerate() {
            for (s, n) in f.iter().enumerate() {
                if !(axis == 2 && s == 0) {
                    assert!(
                        *n > 100,
                        "seed {seed}: face {axis}/{s} has {n} points {faces:?}"
                    );
                }
            }
        }
        // the warp is there: the ends of the top are lifted by about h2
        let lifted = (0..scan.points.len())
            .filter(|&i| scan.points[i].x < 1.0 && scan.points[i].z > 8.0 + 0.2)
            .count();
        assert!(lifted > 100, "seed {seed}: {lifted}");
    }

    #[test]
    fn noise_has_the_requested_sigma_along_the_ray_and_no_bias() {
        let seed = 2;
        let sigma = 0.02;
        let recipe = bar_recipe();
        let opts = ScanOptions {
            noise_sigma: sigma,
            outlier_fraction: 0.0,
            spacing: 0.5,
            ..quick(seed)
        };
        let scan = simulate_scan(&boxes(&[bar()]), &recipe, &opts).unwrap();
        // e = d / (n · J⁻¹ u): the distance along the ray, from the nominal signed distance
        let mut errs = Vec::new();
        for i in 0..scan.points.len() {
            let q = nominal(&scan, &recipe, i);
            // near an edge the noise can carry a point over to the other face, which
            // would bias the selection below: leave out a band of 5σ along the edges
            let c = bar();
            let near = (0..3)
                .filter(|&a| (q[a] - c.min[a]).abs().min((q[a] - c.max[a]).abs()) < 5.0 * sigma)
                .count();
            if near >= 2 {
                continue;
            }
            let (d, axis, side) = box_distance(&c, &q);
            let mut n = Vector3::zeros();
            n[axis] = side;
            let j = NMatrix3::identity() + recipe.displacement_jacobian(&q);
            let u = j.try_inverse().unwrap() * (scan.scan_to_cad.rotation * scan.ray_dirs[i]);
            let c = -n.dot(&u);
            if c > 0.5 {
                errs.push(-d / c);
            }
        }
        let n = errs.len() as f64;
        assert!(n > 50_000.0, "seed {seed}: {n}");
        let mean = errs.iter().sum::<f64>() / n;
        let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!(
            (sd / sigma - 1.0).abs() < 0.05,
            "seed {seed}: σ {sd} vs {sigma}"
        );
        assert!(
            mean.abs() < 3.0 * sigma / n.sqrt(),
            "seed {seed}: mean {mean:e} over {n} points"
        );
    }

    #[test]
    fn outliers_are_the_fraction_asked_and_spread_around_the_part() {
        let seed = 3;
        let recipe = bar_recipe();
        let f = 0.02;
        let opts = ScanOptions {
            outlier_fraction: f,
            ..quick(seed)
        };
        let scan = simulate_scan(&boxes(&[bar()]), &recipe, &opts).unwrap();
        let n = scan.points.len();
        let n_out = scan.outlier.iter().filter(|o| **o).count();
        assert_eq!(n_out, scan.stats.outliers);
        assert!(
            (n_out as f64 / n as f64 - f).abs() < 1.0 / n as f64,
            "seed {seed}: {n_out} of {n}"
        );
        // outliers are mixed in, not appended
        assert!(scan.outlier[..n / 2].iter().filter(|o| **o).count() > n_out / 4);
        let mut far = 0;
        for i in 0..n {
            let p = scan.scan_to_cad * scan.points[i];
            // outliers beyond the recipe's margin have no inverse: they are far anyway
            let Ok(q) = recipe.inverse(&p, &InverseOptions::default()) else {
                assert!(scan.outlier[i], "seed {seed}: point {i} has no inverse");
                far += 1;
                continue;
            };
            let (d, _, _) = box_distance(&bar(), &q);
            if scan.outlier[i] {
                if d.abs() > 0.1 {
                    far += 1;
                }
                assert!(d < OUTLIER_MARGIN * 2f64.sqrt() + 0.5, "seed {seed}");
            } else {
                assert!(
                    d.abs() < 6.0 * opts.noise_sigma,
                    "seed {seed}: point {i} at {d}"
                );
                // nothing on the underside (away from its edges, where side-face points end)
                let under = q.z < 0.05 && q.x > 0.1 && q.x < 94.9 && q.y > 0.1 && q.y < 19.9;
                assert!(!under, "seed {seed}: point {i} on the underside at {q}");
            }
        }
        assert!(
            far as f64 > 0.8 * n_out as f64,
            "seed {seed}: {far} of {n_out}"
        );
    }

    #[test]
    fn a_posed_scan_maps_back_onto_the_part() {
        let seed = 4;
        let recipe = bar_recipe();
        let offset = Vector3::new(150.0, -60.0, 12.0);
        let opts = ScanOptions {
            noise_sigma: 0.0,
            pose: Some(TablePose {
                turn_deg: 37.0,
                tilt_deg: [1.5, -2.0],
                offset,
                upside_down: false,
            }),
            ..quick(seed)
        };
        let scan = simulate_scan(&boxes(&[bar()]), &recipe, &opts).unwrap();
        assert!((scan.table_z - offset.z).abs() < 1e-9, "seed {seed}");
        let r = scan.scan_to_cad.rotation.to_rotation_matrix();
        // the part was turned by 37° about Z: the CAD X axis in the scanner frame
        let x_scan = r.inverse() * Vector3::x();
        let turn = x_scan.y.atan2(x_scan.x).to_degrees();
        assert!((turn - 37.0).abs() < 0.2, "seed {seed}: {turn}");
        let mut on = 0;
        for i in 0..scan.points.len() {
            if scan.outlier[i] {
                continue;
            }
            assert!(
                scan.points[i].z >= offset.z - 1e-9,
                "seed {seed}: below the table"
            );
            let (d, axis, side) = box_distance(&bar(), &nominal(&scan, &recipe, i));
            assert!(d.abs() < 1e-8, "seed {seed}: point {i} {d:e}");
            assert!(!(axis == 2 && side < 0.0), "seed {seed}: underside");
            on += 1;
        }
        assert!(on > 30_000, "seed {seed}: {on}");
    }

    #[test]
    fn upside_down_shows_the_down_skin_and_no_top() {
        let seed = 5;
        let recipe = bar_recipe();
        let opts = ScanOptions {
            noise_sigma: 0.0,
            pose: Some(TablePose {
                upside_down: true,
                turn_deg: -120.0,
                ..TablePose::default()
            }),
            ..quick(seed)
        };
        let scan = simulate_scan(&boxes(&[bar()]), &recipe, &opts).unwrap();
        let (mut top, mut bottom) = (0, 0);
        // scanner Z of the down skin at the part's ends and in its middle
        let (mut ends, mut middle) = (Vec::new(), Vec::new());
        for i in 0..scan.points.len() {
            if scan.outlier[i] {
                continue;
            }
            let q = nominal(&scan, &recipe, i);
            let (_, axis, side) = box_distance(&bar(), &q);
            if axis == 2 {
                if side > 0.0 {
                    top += 1;
                } else {
                    bottom += 1;
                    if q.x < 0.5 || q.x > 94.5 {
                        ends.push(scan.points[i].z);
                    } else if (q.x - 47.5).abs() < 5.0 {
                        middle.push(scan.points[i].z);
                    }
                }
            }
        }
        assert_eq!(top, 0, "seed {seed}");
        assert!(bottom > 20_000, "seed {seed}: {bottom}");
        // turned over, the ends that curled up by h1 = 0.42 point down: the down skin's
        // middle stands higher than its ends by about h1
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let rise = mean(&middle) - mean(&ends);
        assert!((rise - 0.42).abs() < 0.03, "seed {seed}: {rise}");
    }

    #[test]
    fn the_same_seed_gives_the_same_scan_whatever_the_thread_count() {
        let recipe = bar_recipe();
        let cad = boxes(&[bar()]);
        let run = |threads: usize, seed: u64| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| simulate_scan(&cad, &recipe, &quick(seed)).unwrap())
        };
        let a = run(1, 6);
        let b = run(2, 6);
        assert_eq!(a.points, b.points);
        assert_eq!(a.outlier, b.outlier);
        let c = run(2, 7);
        assert_ne!(a.points, c.points);
    }

    #[test]
    fn the_camera_cannot_see_behind_a_wall() {
        // a low slab and, 2 mm beyond its +X end, a wall taller than it and wider in Y
        let slab = Cuboid::new([0.0, 0.0, 0.0], [40.0, 20.0, 4.0]).unwrap();
        let wall = Cuboid::new([42.0, -10.0, 0.0], [47.0, 30.0, 20.0]).unwrap();
        let cad = boxes(&[slab, wall]);
        let sensor = SensorModel {
            pitch_deg: 0.0,
            ..SensorModel::default()
        };
        let opts = ScanOptions {
            noise_sigma: 0.0,
            outlier_fraction: 0.0,
            spacing: 0.2,
            max_edge: 2.0,
            sensor: sensor.clone(),
            ..ScanOptions::default()
        };
        let scan = simulate_scan(&cad, &Recipe::default(), &opts).unwrap();
        // the vertical laser plane is never shadowed; the camera, `baseline` mm further +X
        // at the sensor's height, is hidden by the wall's top edge (42, 20) for slab points
        // beyond x* = 42 − 16·B/(z_s − 4)
        let pass = scan.passes[0];
        assert!(scan.passes.iter().all(|p| p.sensor_z == pass.sensor_z));
        let x_star = 42.0 - 16.0 * sensor.baseline() / (pass.sensor_z - 4.0);
        assert!(x_star > 5.0 && x_star < 38.0, "{x_star}");
        let slab_top: Vec<f64> = scan
            .points
            .iter()
            .filter(|p| (p.z - 4.0).abs() < 1e-9 && p.y > 1.0 && p.y < 19.0)
            .map(|p| p.x)
            .collect();
        let seen_beyond = slab_top.iter().filter(|&&x| x > x_star + 0.3).count();
        let seen_before = slab_top
            .iter()
            .filter(|&&x| x < x_star - 0.3 && x > x_star - 5.0)
            .count();
        assert_eq!(seen_beyond, 0, "points on the slab behind the wall");
        assert!(seen_before > 5000, "{seen_before}");
        assert!(scan.stats.camera_blocked > 10_000, "{:?}", scan.stats);
        // the wall's top is seen
        assert!(scan.points.iter().any(|p| (p.z - 20.0).abs() < 1e-9));
    }

    #[test]
    fn bad_options_are_rejected_by_name() {
        let cad = boxes(&[bar()]);
        let r = Recipe::default();
        let bad = |o: ScanOptions| simulate_scan(&cad, &r, &o).unwrap_err().to_string();
        assert!(bad(ScanOptions {
            noise_sigma: -1.0,
            ..ScanOptions::default()
        })
        .contains("noise"));
        assert!(bad(ScanOptions {
            outlier_fraction: 1.0,
            ..ScanOptions::default()
        })
        .contains("outliers"));
        assert!(bad(ScanOptions {
            spacing: 0.0,
            ..ScanOptions::default()
        })
        .contains("spacing"));
        assert!(bad(ScanOptions {
            max_edge: 0.001,
            ..ScanOptions::default()
        })
        .contains("raise --max-edge"));
    }
}
