//! How much of a compensation's correction each effect makes: over sample points of the
//! nominal surface (the centroids of the CAD refined to 2 mm edges — every longer edge split
//! at its midpoint, the edge doubled until at most [`MAX_SAMPLES`] — with their face
//! normals `n`), effect `e`'s share is `Σ_x (n · f_e u_e(x)) (n · U(x)) / Σ_x (n · U(x))²`
//! with `U = Σ_e f_e u_e` the whole correction — the projection of its part on the whole,
//! so the shares add up to 1. Only the normal component counts: it is what changes the
//! shape (a net's sliding along its own surface is not seen by a scan, nor by the print).
//! CAD frame, mm.

use crate::geometry::ffd::DisplacementField;
use crate::geometry::mesh::TriMesh;
use crate::geometry::refine::{refined_within, RefineError};
use crate::geometry::{Point3, Vector3};
use crate::model::recipe::Recipe;

/// Most sample points of the shares.
pub const MAX_SAMPLES: usize = 2_000_000;

/// `(effect name, share)` per item of the compensation recipe, in its order; empty when
/// the recipe corrects nothing. Fails only when the CAD's refinement makes a degenerate
/// triangle (a sliver of almost no area split further).
pub fn correction_shares(
    cad: &TriMesh,
    compensation: &Recipe,
) -> Result<Vec<(String, f64)>, RefineError> {
    let (refined, _) = refined_within(cad, 2.0, MAX_SAMPLES)?;
    let (samples, normals): (Vec<Point3>, Vec<Vector3>) = (0..refined.triangles().len())
        .filter_map(|t| {
            let [a, b, c] = refined.triangle(t);
            let n = (b - a).cross(&(c - a));
            let len = n.norm();
            (len > 0.0).then(|| {
                (
                    Point3::from((a.coords + b.coords + c.coords) / 3.0),
                    n / len,
                )
            })
        })
        .unzip();
    let total: Vec<f64> = compensation
        .displacement_batch(&samples)
        .iter()
        .zip(&normals)
        .map(|(u, n)| n.dot(u))
        .collect();
    let energy: f64 = total.iter().map(|u| u * u).sum();
    if energy.is_nan() || energy <= 0.0 {
        return Ok(vec![]);
    }
    Ok(compensation
        .items
        .iter()
        .map(|it| {
            let dot: f64 = samples
                .iter()
                .zip(&normals)
                .zip(&total)
                .map(|((p, n), u)| n.dot(&(it.instance.displacement(p) * it.factor)) * u)
                .sum();
            (it.instance.effect().name().to_string(), dot / energy)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::effects::{effect_by_name, EffectInstance};

    /// One effect makes the whole correction; the same effect twice at factors 1 and 3
    /// shares it 1 : 3 (brute force of the definition).
    #[test]
    fn shares_add_up_and_scale_with_the_factors() {
        let cad = crate::model::parts::reference_part("tensile-bar").unwrap();
        let bbox = cad.bounding_box();
        let curl = EffectInstance::new(
            effect_by_name("curling").unwrap(),
            bbox,
            vec![25.0, 0.3, 0.2],
        )
        .unwrap();
        let one = Recipe::new(vec![curl.clone()]);
        let s = correction_shares(&cad, &one).unwrap();
        assert_eq!(s.len(), 1);
        assert!((s[0].1 - 1.0).abs() < 1e-12, "{s:?}");
        let mut two = Recipe::new(vec![curl.clone(), curl]);
        two.items[1].factor = 3.0;
        let s = correction_shares(&cad, &two).unwrap();
        assert!(
            (s[0].1 - 0.25).abs() < 1e-12 && (s[1].1 - 0.75).abs() < 1e-12,
            "{s:?}"
        );
    }
}
