//! Small geometric types shared by every stage. Millimetres; the frame is named where a
//! value is used (CAD frame unless said otherwise).

pub mod bspline;
pub mod distance;
pub mod edges;
pub mod ffd;
pub mod mesh;
pub mod refine;

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

pub type Point3 = nalgebra::Point3<f64>;
pub type Vector3 = nalgebra::Vector3<f64>;
pub type Matrix3 = nalgebra::Matrix3<f64>;
pub type Isometry3 = nalgebra::Isometry3<f64>;

/// An axis-aligned box `[x0,x1]×[y0,y1]×[z0,z1]` in mm: an effect's definition cuboid or a
/// bounding box. Serialised as `{"min": [..], "max": [..]}` (INTERFACE.md `region`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cuboid {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Cuboid {
    /// A cuboid with positive extent on every axis, or an error that says which axis is not.
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Result<Self, ModelError> {
        let c = Cuboid { min, max };
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        for a in 0..3 {
            if !(self.min[a].is_finite() && self.max[a].is_finite()) {
                return Err(ModelError::Cuboid(format!(
                    "has a non-finite bound on axis {}",
                    axis_name(a)
                )));
            }
            if self.max[a] <= self.min[a] {
                return Err(ModelError::Cuboid(format!(
                    "is empty along {}: [{}, {}]",
                    axis_name(a),
                    self.min[a],
                    self.max[a]
                )));
            }
        }
        Ok(())
    }

    /// The bounding box of points (None for an empty set).
    pub fn bounding<'a>(points: impl IntoIterator<Item = &'a Point3>) -> Option<Cuboid> {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        let mut any = false;
        for p in points {
            any = true;
            for a in 0..3 {
                min[a] = min[a].min(p[a]);
                max[a] = max[a].max(p[a]);
            }
        }
        any.then_some(Cuboid { min, max })
    }

    pub fn extent(&self) -> [f64; 3] {
        [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ]
    }
    pub fn center(&self) -> Point3 {
        Point3::new(
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
            0.5 * (self.min[2] + self.max[2]),
        )
    }
    pub fn diagonal(&self) -> f64 {
        let e = self.extent();
        (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
    }
    /// Grown by `margin` on every side.
    pub fn grown(&self, margin: f64) -> Cuboid {
        Cuboid {
            min: [
                self.min[0] - margin,
                self.min[1] - margin,
                self.min[2] - margin,
            ],
            max: [
                self.max[0] + margin,
                self.max[1] + margin,
                self.max[2] + margin,
            ],
        }
    }
    pub fn contains(&self, p: &Point3) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }
    /// The eight corners, x fastest.
    pub fn corners(&self) -> [Point3; 8] {
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            *c = Point3::new(
                if i & 1 == 0 { self.min[0] } else { self.max[0] },
                if i & 2 == 0 { self.min[1] } else { self.max[1] },
                if i & 4 == 0 { self.min[2] } else { self.max[2] },
            );
        }
        out
    }
}

pub fn axis_name(a: usize) -> &'static str {
    ["X", "Y", "Z"][a]
}
