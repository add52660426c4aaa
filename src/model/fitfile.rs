//! The fit file and recipe layout of INTERFACE.md (`warpfit.fit/1`), with serde.
//!
//! A fit file is also a *recipe*: `simulate --recipe` and `compensate` read its `effects`.
//! Truth files of `scans/` (`*.truth.json`) parse as fit files too (unknown keys are ignored).
//! Regions are in the CAD frame, mm; `registration` maps scan into CAD coordinates:
//! `p_cad = R · p_scan + t`.

use std::path::Path;

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use crate::error::{IoError, ModelError};
use crate::geometry::bspline::BSplineBasis;
use crate::geometry::ffd::Ffd;
use crate::geometry::{Cuboid, Isometry3, Matrix3, Vector3};
use crate::model::effects::{effect_by_name, is_net_effect, EffectInstance, Frame, DEFAULT_MARGIN};

pub const SCHEMA: &str = "warpfit.fit/1";

/// A rigid transform as written in fit files: `p_cad = rotation · p_scan + translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Registration {
    pub fn identity() -> Self {
        Registration {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.0; 3],
        }
    }

    pub fn from_isometry(scan_to_cad: &Isometry3) -> Self {
        let r = scan_to_cad.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = scan_to_cad.translation.vector;
        Registration {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            translation: [t.x, t.y, t.z],
        }
    }

    /// The transform as an isometry; the rotation is re-orthonormalised (fit files carry
    /// 16 digits) and must be a proper rotation.
    pub fn to_isometry(&self) -> Result<Isometry3, ModelError> {
        let m = Matrix3::from_fn(|i, j| self.rotation[i][j]);
        if !m
            .iter()
            .chain(self.translation.iter())
            .all(|v| v.is_finite())
        {
            return Err(ModelError::Cuboid(
                "registration has a non-finite entry".into(),
            ));
        }
        let ortho = (m.transpose() * m - Matrix3::identity()).norm();
        if ortho > 1e-6 || m.determinant() < 0.0 {
            return Err(ModelError::Cuboid(format!(
                "registration rotation is not a proper rotation (|RᵀR − I| = {ortho:.2e}, det = {:.4})",
                m.determinant()
            )));
        }
        let rot = nalgebra::Rotation3::from_matrix(&m);
        let t = Vector3::new(
            self.translation[0],
            self.translation[1],
            self.translation[2],
        );
        Ok(Isometry3::from_parts(
            t.into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
        ))
    }
}

/// One effect of a fit or recipe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EffectRecord {
    pub effect: String,
    /// The name of the region of a regions file the effect acts on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The body of the CAD it acts on (INTERFACE.md, "Regions").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<usize>,
    pub region: Cuboid,
    /// Parameter values by the names of EFFECTS.md; `null` where the scan cannot tell.
    pub params: IndexMap<String, Option<f64>>,
    #[serde(default, skip_serializing_if = "IndexMap::is_empty")]
    pub std_error: IndexMap<String, Option<f64>>,
    /// Why a parameter is `null` (or weakly determined), by parameter name.
    #[serde(default, skip_serializing_if = "IndexMap::is_empty")]
    pub reasons: IndexMap<String, String>,
    /// Compensation factor of this effect (paper §5: damping or enhancement), default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factor: Option<f64>,
    #[serde(default, skip_serializing_if = "is_cad_frame")]
    pub frame: Frame,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    /// The control net of a `freeform` entry (which has no parameters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub net: Option<NetRecord>,
    /// Anything else the effect carries (a recipe's intervals and sources, …).
    #[serde(default, skip_serializing_if = "IndexMap::is_empty", flatten)]
    pub extra: IndexMap<String, serde_json::Value>,
}

/// A control net as written in fit files: a B-spline FFD on the entry's `region` (in its
/// frame) with uniform inner break-points — `counts[a] − orders[a]` of them, evenly spaced
/// on each axis — and the control-point displacements `[dx, dy, dz]` (mm), indexed
/// `i + n_x (j + n_y k)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetRecord {
    pub orders: [usize; 3],
    pub counts: [usize; 3],
    pub displacements: Vec<[f64; 3]>,
}

impl NetRecord {
    pub fn from_ffd(ffd: &Ffd) -> Self {
        let b = ffd.bases();
        NetRecord {
            orders: [b[0].order(), b[1].order(), b[2].order()],
            counts: ffd.counts(),
            displacements: ffd
                .displacements()
                .iter()
                .map(|d| [d.x, d.y, d.z])
                .collect(),
        }
    }

    /// The FFD on the (local) cuboid `c`.
    pub fn to_ffd(&self, c: &Cuboid) -> Result<Ffd, ModelError> {
        let mut bases = Vec::with_capacity(3);
        for a in 0..3 {
            let (k, n) = (self.orders[a], self.counts[a]);
            if n < k {
                return Err(ModelError::Basis(format!(
                    "net axis {a}: {n} control points for order {k} (need at least {k})"
                )));
            }
            let spans = n - k + 1;
            let inner =
                crate::model::effects::freeform::uniform_breakpoints(c.min[a], c.max[a], spans);
            bases.push(BSplineBasis::new(k, c.min[a], c.max[a], &inner)?);
        }
        let bases: [BSplineBasis; 3] = bases
            .try_into()
            .map_err(|_| ModelError::Basis("three bases expected".into()))?;
        let d = self
            .displacements
            .iter()
            .map(|v| Vector3::new(v[0], v[1], v[2]))
            .collect();
        Ffd::new(*c, bases, d)
    }
}

fn is_cad_frame(f: &Frame) -> bool {
    *f == Frame::Cad
}

impl EffectRecord {
    /// The record of an instance (no standard errors).
    pub fn from_instance(inst: &EffectInstance) -> Self {
        let params = inst
            .effect()
            .params()
            .iter()
            .zip(inst.params())
            .map(|(s, v)| (s.name.to_string(), Some(*v)))
            .collect();
        EffectRecord {
            effect: inst.effect().name().to_string(),
            name: None,
            body: None,
            region: *inst.region(),
            params,
            std_error: IndexMap::new(),
            reasons: IndexMap::new(),
            factor: None,
            frame: inst.frame(),
            margin: (inst.margin() != DEFAULT_MARGIN).then_some(inst.margin()),
            net: inst.is_net().then(|| NetRecord::from_ffd(inst.ffd())),
            extra: IndexMap::new(),
        }
    }

    /// Names of the parameters that are `null`.
    pub fn null_params(&self) -> Vec<String> {
        self.params
            .iter()
            .filter(|(_, v)| v.is_none())
            .map(|(k, _)| k.clone())
            .collect()
    }

    /// The instance this record describes. `null` parameters are replaced by `fill_null`
    /// (their name given) or are an error when it returns None.
    pub fn to_instance_with(
        &self,
        fill_null: impl Fn(&str) -> Option<f64>,
    ) -> Result<EffectInstance, ModelError> {
        let effect = effect_by_name(&self.effect)?;
        if is_net_effect(effect) {
            return self.net_instance(effect);
        }
        for k in self.params.keys() {
            if !effect.params().iter().any(|s| s.name == k) {
                return Err(ModelError::UnknownParam {
                    effect: self.effect.clone(),
                    param: k.clone(),
                });
            }
        }
        let mut values = Vec::with_capacity(effect.params().len());
        for spec in effect.params() {
            let v = match self.params.get(spec.name) {
                Some(Some(v)) => *v,
                Some(None) => fill_null(spec.name).ok_or_else(|| ModelError::MissingParam {
                    effect: self.effect.clone(),
                    param: format!("{} (null: not determined by the scan)", spec.name),
                })?,
                None => {
                    return Err(ModelError::MissingParam {
                        effect: self.effect.clone(),
                        param: spec.name.to_string(),
                    })
                }
            };
            values.push(v);
        }
        EffectInstance::with_frame(
            effect,
            self.region,
            self.frame,
            self.margin.unwrap_or(DEFAULT_MARGIN),
            values,
        )
    }

    /// The instance of a net entry (`freeform`): its `net` on its region.
    fn net_instance(
        &self,
        effect: &'static dyn crate::model::effects::Effect,
    ) -> Result<EffectInstance, ModelError> {
        if let Some(k) = self.params.keys().next() {
            return Err(ModelError::UnknownParam {
                effect: self.effect.clone(),
                param: k.clone(),
            });
        }
        let net = self.net.as_ref().ok_or_else(|| ModelError::MissingParam {
            effect: self.effect.clone(),
            param: "net (its control net: orders, counts, displacements)".into(),
        })?;
        let local = self.frame.local_cuboid(&self.region);
        let ffd = net.to_ffd(&local)?;
        EffectInstance::with_net(
            effect,
            self.region,
            self.frame,
            self.margin.unwrap_or(DEFAULT_MARGIN),
            ffd,
        )
    }

    /// The instance; every parameter must be known.
    pub fn to_instance(&self) -> Result<EffectInstance, ModelError> {
        self.to_instance_with(|_| None)
    }
}

/// The residual summary of a fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualSummary {
    /// RMS of the inliers' distances to the fitted surface, mm.
    pub rms: f64,
    pub n_points: usize,
    pub n_inliers: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_before: Option<f64>,
}

/// One view of a multi-view fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewRecord {
    pub scan: String,
    pub registration: Registration,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_points: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_inliers: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms: Option<f64>,
}

/// One body of a build job's fit file (INTERFACE.md): its index and bounding box (CAD frame,
/// mm), its own registration (that of its first view) and views, its effects and residual.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyRecord {
    pub index: usize,
    pub bounds: Cuboid,
    pub registration: Registration,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<ViewRecord>,
    pub effects: Vec<EffectRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual: Option<ResidualSummary>,
    /// The body's solver, correlation, coverage and left-out records, as a fit file has them.
    #[serde(default, skip_serializing_if = "IndexMap::is_empty", flatten)]
    pub extra: IndexMap<String, serde_json::Value>,
}

/// A fit file (INTERFACE.md). Keys beyond the normative ones are the project's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitFile {
    #[serde(default = "default_schema")]
    pub schema: String,
    #[serde(default = "Registration::identity")]
    pub registration: Registration,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<ViewRecord>,
    pub effects: Vec<EffectRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual: Option<ResidualSummary>,
    /// With several bodies (a build job): one record per body, in body order (INTERFACE.md);
    /// the top-level `effects` then list every body's effects.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bodies: Vec<BodyRecord>,
    /// Process factors of the print (material, binder_entry_pct, orientation_deg, scale, …).
    #[serde(default, skip_serializing_if = "IndexMap::is_empty")]
    pub factors: IndexMap<String, serde_json::Value>,
    /// Anything else the fit reports (termination, correlations, cad path, …).
    #[serde(default, skip_serializing_if = "IndexMap::is_empty", flatten)]
    pub extra: IndexMap<String, serde_json::Value>,
}

fn default_schema() -> String {
    SCHEMA.to_string()
}

impl FitFile {
    pub fn new(effects: Vec<EffectRecord>) -> Self {
        FitFile {
            schema: SCHEMA.into(),
            registration: Registration::identity(),
            views: vec![],
            effects,
            residual: None,
            bodies: vec![],
            factors: IndexMap::new(),
            extra: IndexMap::new(),
        }
    }

    /// Reads a fit file or recipe; errors name the file and what is wrong.
    pub fn read(path: &Path) -> Result<FitFile, IoError> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
        let fit: FitFile = serde_json::from_str(&text).map_err(|e| {
            IoError::format(
                path,
                format!(
                    "not a warpfit fit file or recipe: {e} (line {}, column {})",
                    e.line(),
                    e.column()
                ),
            )
        })?;
        if fit.schema != SCHEMA {
            return Err(IoError::format(
                path,
                format!("schema '{}' is not {SCHEMA}", fit.schema),
            ));
        }
        for (i, e) in fit.effects.iter().enumerate() {
            e.region.validate().map_err(|err| {
                IoError::format(path, format!("effect {i} ({}): region {err}", e.effect))
            })?;
            effect_by_name(&e.effect)
                .map_err(|err| IoError::format(path, format!("effect {i}: {err}")))?;
        }
        Ok(fit)
    }

    /// Writes atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| IoError::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }
}
