//! Fixtures for the stages' unit tests: a bar's nominal box, points on its faces warped by
//! planted effects, and a fit state on them.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::engine::Engine;
use crate::geometry::distance::MeshDistance;
use crate::geometry::edges::SharpEdges;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::TriMesh;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::model::effects::{effect_by_name, EffectInstance};

/// A 95 × 20 × 8 mm bar (CAD frame).
pub(super) fn bar() -> Cuboid {
    Cuboid::new([0.0; 3], [95.0, 20.0, 8.0]).unwrap()
}

/// `name` on `c` with parameters `p`.
pub(super) fn instance(name: &str, c: &Cuboid, p: &[f64]) -> EffectInstance {
    EffectInstance::new(effect_by_name(name).unwrap(), *c, p.to_vec()).unwrap()
}

/// Points on a grid of `spacing` mm on the faces of `c` whose outward normal's index
/// (−X, +X, −Y, +Y, −Z, +Z = 0…5) is in `faces`, moved by the effects' field and by
/// Gaussian noise of `noise` mm along the face normal (seeded).
pub(super) fn face_points(
    c: &Cuboid,
    faces: &[usize],
    spacing: f64,
    effects: &[EffectInstance],
    noise: f64,
    seed: u64,
) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for &f in faces {
        let (axis, positive) = (f / 2, f % 2 == 1);
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let na = ((c.max[a] - c.min[a]) / spacing).floor() as usize;
        let nb = ((c.max[b] - c.min[b]) / spacing).floor() as usize;
        for i in 0..na {
            for j in 0..nb {
                let mut p = [0.0; 3];
                p[axis] = if positive { c.max[axis] } else { c.min[axis] };
                p[a] = c.min[a] + (i as f64 + 0.5) * spacing;
                p[b] = c.min[b] + (j as f64 + 0.5) * spacing;
                let mut n = Vector3::zeros();
                n[axis] = if positive { 1.0 } else { -1.0 };
                let x = Point3::from(p);
                let u: Vector3 = effects.iter().map(|e| e.displacement(&x)).sum();
                // Box–Muller, so that the fixture needs no distribution crate
                let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
                let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                out.push(x + u + n * (noise * g));
            }
        }
    }
    out
}

/// The nominal mesh of `c`, its distance index and sharp edges (leaked: tests only).
pub(super) fn nominal(c: &Cuboid) -> (&'static MeshDistance, &'static SharpEdges) {
    let mesh = TriMesh::cuboid(c);
    let target = Box::leak(Box::new(MeshDistance::new(&mesh).unwrap()));
    let edges = Box::leak(Box::new(SharpEdges::new(&mesh)));
    (target, edges)
}

/// A fit state on `c`: `effects` (all free) and one view of `points` (CAD frame) at `pose`.
pub(super) fn engine(
    c: &Cuboid,
    effects: Vec<EffectInstance>,
    points: Vec<Point3>,
    pose: Isometry3,
) -> Engine<'static> {
    let (target, edges) = nominal(c);
    let mut eng = Engine::new(target, edges, c, effects, 1.345);
    eng.views = vec![points];
    eng.poses = vec![pose];
    eng.free = eng.all(true);
    eng
}
