//! How much of a compensation's correction each effect makes: over sample points of the
//! nominal surface (the CAD refined to 2 mm edges), effect `e`'s share is
//! `Σ_x (f_e u_e(x)) · U(x) / Σ_x |U(x)|²` with `U = Σ_e f_e u_e` the whole correction —
//! the projection of its part on the whole, so the shares add up to 1. CAD frame, mm.

use crate::ffd::DisplacementField;
use crate::mesh::TriMesh;
use crate::recipe::Recipe;

/// `(effect name, share)` per item of the compensation recipe, in its order; empty when
/// the recipe corrects nothing.
pub fn correction_shares(cad: &TriMesh, compensation: &Recipe) -> Vec<(String, f64)> {
    let samples = cad.refined_uniform(2.0).vertices().to_vec();
    let total = compensation.displacement_batch(&samples);
    let energy: f64 = total.iter().map(|u| u.norm_squared()).sum();
    if !(energy > 0.0) {
        return vec![];
    }
    compensation
        .items
        .iter()
        .map(|it| {
            let dot: f64 = samples
                .iter()
                .zip(&total)
                .map(|(p, u)| (it.instance.displacement(p) * it.factor).dot(u))
                .sum();
            (it.instance.effect().name().to_string(), dot / energy)
        })
        .collect()
}
