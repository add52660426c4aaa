//! The weights of a scan's points: a scanned mesh's area weights ([`super::surface`]) and,
//! for samples inside its coarse triangles, the measured vertices each interpolates. A point
//! cloud has none.

/// The weights of a scan's points and the measurements each point stands for (a scanned
/// mesh's, [`super::surface`]). A point cloud has none: every point weighs 1 and is a
/// measurement of its own.
#[derive(Clone, Debug, PartialEq)]
pub struct PointWeights {
    /// The weight of each point, mean 1 over the points of the scan as read.
    pub weight: Vec<f64>,
    /// Per point, the measured vertices it interpolates; `None` when every point is a
    /// measured vertex itself (no interior samples).
    pub sources: Option<Vec<Source>>,
    /// The scanned mesh the weights came from.
    pub mesh: Option<MeshSampling>,
}

/// The measured vertices a point interpolates (indices into the mesh's vertices) and its
/// coefficients on them, which sum to 1: a vertex point is its own source.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Source {
    pub vertices: [u32; 3],
    pub coeffs: [f64; 3],
}

impl Source {
    /// The source of measured vertex `v` itself.
    pub fn vertex(v: u32) -> Source {
        Source {
            vertices: [v; 3],
            coeffs: [1.0, 0.0, 0.0],
        }
    }
}

impl PointWeights {
    pub fn len(&self) -> usize {
        self.weight.len()
    }
    pub fn is_empty(&self) -> bool {
        self.weight.is_empty()
    }

    /// The weights of the points `keep` selects (one flag per point), in order; not
    /// normalised again.
    pub fn select(&self, keep: &[bool]) -> PointWeights {
        let pick = |i: usize| keep.get(i).copied().unwrap_or(false);
        PointWeights {
            weight: (self.weight.iter().enumerate())
                .filter(|(i, _)| pick(*i))
                .map(|(_, w)| *w)
                .collect(),
            sources: self.sources.as_ref().map(|s| {
                (s.iter().enumerate())
                    .filter(|(i, _)| pick(*i))
                    .map(|(_, x)| *x)
                    .collect()
            }),
            mesh: self.mesh,
        }
    }

    /// Every `k`-th point's weight from the first (the subsample of
    /// `points.iter().step_by(k)`).
    pub fn step_by(&self, k: usize) -> PointWeights {
        PointWeights {
            weight: self.weight.iter().step_by(k).copied().collect(),
            sources: (self.sources.as_ref()).map(|s| s.iter().step_by(k).copied().collect()),
            mesh: self.mesh,
        }
    }
}

/// What a scanned mesh became as a scan (lengths in mm once read into mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshSampling {
    /// The mesh's vertices and triangles (after welding and dropping degenerate faces).
    pub vertices: usize,
    pub triangles: usize,
    /// The mesh's area, mm².
    pub area_mm2: f64,
    /// The mesh's mean edge length, mm.
    pub mean_edge_mm: f64,
    /// Vertices that are points of the scan (those with a share of a triangle that is not
    /// coarse).
    pub vertex_points: usize,
    /// Vertices in no triangle: left out (no area to weight them by).
    pub vertices_left_out: usize,
    /// The longest edge of a triangle whose interior is not sampled, mm.
    pub coarse_edge_mm: f64,
    /// Triangles longer than that, and the samples in their interiors.
    pub coarse_triangles: usize,
    pub interior_samples: usize,
}

impl MeshSampling {
    /// Every point of the scan: vertex points and interior samples.
    pub fn points(&self) -> usize {
        self.vertex_points + self.interior_samples
    }

    /// With lengths scaled by `k` (units into mm).
    pub fn scaled(self, k: f64) -> MeshSampling {
        MeshSampling {
            area_mm2: self.area_mm2 * k * k,
            mean_edge_mm: self.mean_edge_mm * k,
            coarse_edge_mm: self.coarse_edge_mm * k,
            ..self
        }
    }
}
