//! The planted warpage of the freeform and two-view tests: the curled 95 mm tensile bar with
//! an analytic field outside the effects' family on top, its simulated table views, and the
//! closed-loop measures of a compensation (best rigid alignment to the nominal, as a printed
//! part is inspected).

use nalgebra::{Matrix6, Vector6};
use warpfit::fit::fitting::{fit, Fit, FitOptions, View};
use warpfit::fit::lack_of_fit::cells::FACE_NAMES;
use warpfit::fit::lack_of_fit::noise::face_of;
use warpfit::geometry::distance::MeshDistance;
use warpfit::geometry::ffd::DisplacementField;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Isometry3, Matrix3, Point3, Vector3};
use warpfit::model::effects::{effect_by_name, EffectInstance};
use warpfit::model::recipe::Recipe;
use warpfit::scan::simulate::{simulate_scan, ScanOptions, TablePose};

pub const CURL: [f64; 3] = [25.0, 0.3, 0.2];

/// The true warpage: a recipe plus an analytic field (its Jacobian by central differences).
pub struct Planted {
    pub recipe: Recipe,
    pub extra: fn(&Point3) -> Vector3,
}

impl DisplacementField for Planted {
    fn displacement(&self, p: &Point3) -> Vector3 {
        self.recipe.displacement(p) + (self.extra)(p)
    }
    fn displacement_jacobian(&self, p: &Point3) -> Matrix3 {
        let h = 1e-4;
        let mut j = self.recipe.displacement_jacobian(p);
        for a in 0..3 {
            let mut d = Vector3::zeros();
            d[a] = h;
            let col = ((self.extra)(&(p + d)) - (self.extra)(&(p - d))) / (2.0 * h);
            for r in 0..3 {
                j[(r, a)] += col[r];
            }
        }
        j
    }
}

// the bar: [0, 95] × [0, 20] × [0, 8]
pub const XC: f64 = 47.5;
pub const YC: f64 = 10.0;
pub const ZC: f64 = 4.0;

/// Twist about the long axis: the cross-section turns by φ(x) = α (x − xc)/(L/2), α such
/// that the long edges move by 0.15 mm at the ends.
pub fn twist(p: &Point3) -> Vector3 {
    let phi = (0.15 / YC) * (p.x - XC) / XC;
    Vector3::new(0.0, -phi * (p.z - ZC), phi * (p.y - YC))
}

/// An antisymmetric S-bend of 0.15 mm: `w = A sin(2π (x − xc)/L)` with the cross-sections
/// turning with the bent axis (beam kinematics, `u_x = −(z − zc) w'`).
pub fn s_bend(p: &Point3) -> Vector3 {
    let k = 2.0 * std::f64::consts::PI / 95.0;
    let w = 0.15 * (k * (p.x - XC)).sin();
    let dw = 0.15 * k * (k * (p.x - XC)).cos();
    Vector3::new(-(p.z - ZC) * dw, 0.0, w)
}

/// A saddle of 0.12 mm across the width against the length: `w = A (η² − ξ²)` with ξ, η
/// the centred coordinates scaled to ±1.
pub fn saddle(p: &Point3) -> Vector3 {
    let (xi, eta) = ((p.x - XC) / XC, (p.y - YC) / YC);
    Vector3::new(0.0, 0.0, 0.12 * (eta * eta - xi * xi))
}

/// Held out (not looked at while the method was built): a sideways bow (camber) of 0.15 mm,
/// `v = A (1 − ξ²)` across the width, the cross-sections turning with the bent axis in the
/// plane of the bar (`u_x = −(y − yc) v'`).
pub fn camber(p: &Point3) -> Vector3 {
    let xi = (p.x - XC) / XC;
    let v = 0.15 * (1.0 - xi * xi);
    let dv = -0.3 * xi / XC;
    Vector3::new(-(p.y - YC) * dv, v, 0.0)
}

pub fn none(_: &Point3) -> Vector3 {
    Vector3::zeros()
}

pub fn curl(cad: &TriMesh) -> Recipe {
    Recipe::new(vec![EffectInstance::new(
        effect_by_name("curling").unwrap(),
        cad.bounding_box(),
        CURL.to_vec(),
    )
    .unwrap()])
}

/// Two views, as printed and upside down (so that the down skin is seen too), turned on
/// the table.
pub fn fit_planted(cad: &TriMesh, truth: &Planted, seed: u64) -> Fit {
    let views: Vec<(String, Vec<Point3>)> = [(35.0, false), (-70.0, true)]
        .iter()
        .enumerate()
        .map(|(i, (turn, down))| {
            let pts = table_scan(cad, truth, table(*turn, *down), seed + 100 * i as u64).0;
            (format!("seed{seed}.view{i}"), pts)
        })
        .collect();
    fit_clouds(cad, views)
}

/// The pose on the table of [`fit_planted`]'s views: turned by `turn` degrees, slightly
/// tilted, upside down or not.
pub fn table(turn: f64, upside_down: bool) -> TablePose {
    TablePose {
        turn_deg: turn,
        tilt_deg: [0.8, -0.5],
        offset: Vector3::new(120.0, -35.0, 4.0),
        upside_down,
    }
}

/// A simulated scan of the planted part in `pose` (profiles 0.4 mm apart), and its true
/// `scan_to_cad`.
pub fn table_scan(
    cad: &TriMesh,
    truth: &Planted,
    pose: TablePose,
    seed: u64,
) -> (Vec<Point3>, Isometry3) {
    let opts = ScanOptions {
        seed,
        spacing: 0.4,
        max_edge: 1.0,
        pose: Some(pose),
        ..ScanOptions::default()
    };
    let s = simulate_scan(cad, truth, &opts).unwrap();
    (s.points, s.scan_to_cad)
}

/// `curling,freeform` fitted to the named clouds, one view each.
pub fn fit_clouds(cad: &TriMesh, clouds: Vec<(String, Vec<Point3>)>) -> Fit {
    let views: Vec<View> = clouds
        .into_iter()
        .map(|(name, points)| View {
            name,
            points,
            weights: None,
            initial: None,
        })
        .collect();
    fit(
        cad,
        &views,
        &["curling".to_string(), "freeform".to_string()],
        &FitOptions::default(),
        &warpfit::progress::NoProgress,
    )
    .unwrap()
}

/// Samples of a mesh: its vertices and triangle centroids.
pub fn samples(m: &TriMesh) -> Vec<Point3> {
    let mut s: Vec<Point3> = m.vertices().to_vec();
    for t in 0..m.triangles().len() {
        let [a, b, c] = m.triangle(t);
        s.push(Point3::from((a.coords + b.coords + c.coords) / 3.0));
    }
    s
}

/// RMS and max distance of `pts` from the nominal after the best rigid alignment
/// (point-to-plane Gauss–Newton, 15 iterations), and without it.
pub fn deviation(pts: &[Point3], nominal: &MeshDistance) -> ((f64, f64), (f64, f64)) {
    let stats = |p: &[Point3]| {
        let d: Vec<f64> = nominal
            .closest_batch(p)
            .iter()
            .map(|c| c.signed_distance.abs())
            .collect();
        let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
        (rms, d.iter().copied().fold(0.0, f64::max))
    };
    let raw = stats(pts);
    let mut cur = pts.to_vec();
    align(&mut cur, nominal);
    (stats(&cur), raw)
}

/// The best rigid alignment of `cur` to the nominal, in place.
pub fn align(cur: &mut [Point3], nominal: &MeshDistance) {
    let c0 = Point3::new(XC, YC, ZC);
    for _ in 0..15 {
        let cl = nominal.closest_batch(cur);
        let (mut h, mut g) = (Matrix6::zeros(), Vector6::zeros());
        for (p, c) in cur.iter().zip(&cl) {
            let n = c.normal;
            let r = n.dot(&(p - c.point));
            let arm = (p - c0).cross(&n);
            let row = Vector6::new(arm.x, arm.y, arm.z, n.x, n.y, n.z);
            h += row * row.transpose();
            g += row * r;
        }
        let Some(step) = h.lu().solve(&g) else { break };
        let rot = nalgebra::Rotation3::new(-Vector3::new(step[0], step[1], step[2]));
        let t = -Vector3::new(step[3], step[4], step[5]);
        for p in cur.iter_mut() {
            *p = c0 + rot * (*p - c0) + t;
        }
    }
}

/// RMS per face direction (−X, +X, −Y, +Y, −Z, +Z) of the distances of `pts` from the
/// nominal after the best rigid alignment: where a deviation lies.
pub fn by_face(pts: &[Point3], nominal: &MeshDistance) -> String {
    let mut cur = pts.to_vec();
    align(&mut cur, nominal);
    let mut acc = [(0.0, 0usize); 6];
    for c in nominal.closest_batch(&cur) {
        let f = face_of(&c.normal);
        acc[f].0 += c.signed_distance.powi(2);
        acc[f].1 += 1;
    }
    (0..6)
        .map(|f| {
            format!(
                "{} {:.4}",
                FACE_NAMES[f],
                (acc[f].0 / acc[f].1.max(1) as f64).sqrt()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The closed loop of a compensation: the part compensated by `fitted` (`invert`) and printed
/// through the truth, against the uncompensated print; RMS and max after the best rigid
/// alignment to the nominal.
pub struct ClosedLoop {
    pub rms0: f64,
    pub max0: f64,
    pub rms1: f64,
    pub max1: f64,
    /// The figures and where the deviations lie, per face.
    pub report: String,
}

pub fn closed_loop(cad: &TriMesh, truth: &Planted, fitted: &Recipe) -> ClosedLoop {
    use warpfit::produce::compensation::{compensate, CompensateOptions};
    let comp = compensate(cad, fitted, &CompensateOptions::default()).unwrap();
    let nominal = MeshDistance::new(cad).unwrap();
    let printed = comp.mesh.map_vertices(|p| truth.map(p)).unwrap();
    let uncompensated = cad
        .refined_uniform(1.0)
        .map_vertices(|p| truth.map(p))
        .unwrap();
    let ((rms0, max0), _) = deviation(&samples(&uncompensated), &nominal);
    let ((rms1, max1), _) = deviation(&samples(&printed), &nominal);
    let fine = samples(&cad.refined_uniform(1.0));
    let first: Vec<Point3> = fine
        .iter()
        .map(|x| x + truth.displacement(x) - fitted.displacement(x))
        .collect();
    let report = format!(
        "closed loop (aligned): uncompensated rms {rms0:.4} max {max0:.4}; compensated rms {rms1:.5} ({:.1} %) max {max1:.5} ({:.1} %)\n  per face (aligned): compensated {}; truth − fitted model {}",
        100.0 * rms1 / rms0,
        100.0 * max1 / max0,
        by_face(&samples(&printed), &nominal),
        by_face(&first, &nominal)
    );
    ClosedLoop {
        rms0,
        max0,
        rms1,
        max1,
        report,
    }
}
