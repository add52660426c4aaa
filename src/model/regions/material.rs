//! The material of a CAD as boxes, and recipes blended into it ([`crate::model::effects::blend`]):
//! where an effect's margin reaches into the material of a neighbouring feature, its field
//! fades out over the margin. CAD frame, mm.

use crate::geometry::mesh::TriMesh;
use crate::geometry::Cuboid;
use crate::model::recipe::{Recipe, RecipeItem};

use super::bodies;
use super::decompose::decompose;

/// The material of every body of `cad` as boxes: its decomposition where it is a union of
/// axis-aligned boxes, else its bounding box (the material is then taken to fill it).
pub fn material_boxes(cad: &TriMesh) -> Vec<Cuboid> {
    let mut out = Vec::new();
    for body in bodies(cad) {
        match body.mesh(cad).ok().and_then(|m| decompose(&m).ok()) {
            Some(d) => out.extend(d.boxes),
            None => out.push(body.bounds),
        }
    }
    out
}

/// `recipe` with every instance blended into the material of `cad` (instances whose margin
/// meets no other material keep EFFECTS.md's field bit for bit).
pub fn blend_recipe(cad: &TriMesh, recipe: &Recipe) -> Recipe {
    let material = material_boxes(cad);
    Recipe {
        items: recipe
            .items
            .iter()
            .map(|it| RecipeItem {
                instance: it.instance.clone().blended_into(&material),
                factor: it.factor,
            })
            .collect(),
    }
}
