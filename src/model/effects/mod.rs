//! The five warpage effect models of `EFFECTS.md` (paper, sections 3 and 5), behind one
//! trait.
//!
//! An [`Effect`] is a *model*: its parameters (names, units, meanings, valid ranges), the
//! orders and break-points of its FFD and the control-point displacements `ΔP(θ)`. An
//! [`EffectInstance`] is a model placed on a definition cuboid (CAD frame, mm) with values
//! for its parameters: it evaluates the displacement field `u(x) = Σ ΔP_ijk N_i N_j N_k`
//! and its exact derivatives with respect to every parameter — through `∂ΔP/∂θ` for the
//! heights and depths, and through the knot derivatives of the bases for the break-point
//! parameters (`d`, `b`, `d1`, …).
//!
//! Adding an effect is adding one file that implements [`Effect`] and one line in
//! [`catalogue`].

pub mod blend;
mod blocked_shrinkage;
mod curling;
pub mod freeform;
mod pincushion;
mod shrinkage;
mod trapezoid;

pub use blend::Blend;
pub use blocked_shrinkage::BlockedShrinkage;
pub use curling::Curling;
pub use freeform::{Freeform, FREEFORM};
pub use pincushion::Pincushion;
pub use shrinkage::Shrinkage;
pub use trapezoid::Trapezoid;

use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::geometry::bspline::{BSplineBasis, MAX_ORDER};
use crate::geometry::ffd::{DisplacementField, Ffd};
use crate::geometry::{Cuboid, Matrix3, Point3, Vector3};

/// Default margin (mm) around a definition cuboid within which an instance applies.
pub const DEFAULT_MARGIN: f64 = 2.0;

/// What kind of quantity a parameter is; the fit treats them differently (heights enter
/// the field linearly, break-point parameters move knots).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamKind {
    /// A height, depth or width of the deviation itself: the field is linear in it.
    Amplitude,
    /// Moves break-points: the field depends on it through the bases.
    Breakpoint,
    /// A dimensionless fraction that moves break-points (λ).
    BreakpointRatio,
    /// A dimensionless strain (uniform shrinkage): the field is linear in it.
    Strain,
}

/// One parameter of an effect.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ParamSpec {
    pub name: &'static str,
    pub unit: &'static str,
    pub meaning: &'static str,
    pub kind: ParamKind,
}

/// An open interval `(lo, hi)` of valid values (infinite ends allowed), stated for a cuboid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ValidRange {
    pub lo: f64,
    pub hi: f64,
}

impl ValidRange {
    pub const ANY: ValidRange = ValidRange {
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite() && v > self.lo && v < self.hi
    }
    pub fn describe(&self) -> String {
        match (self.lo.is_finite(), self.hi.is_finite()) {
            (false, false) => "(any finite value)".into(),
            (true, false) => format!("({}, ∞)", fmt_num(self.lo)),
            (false, true) => format!("(−∞, {})", fmt_num(self.hi)),
            (true, true) => format!("({}, {})", fmt_num(self.lo), fmt_num(self.hi)),
        }
    }
}

fn fmt_num(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// Where an effect's cause lies (paper, section 3): position-dependent effects follow the
/// printer's axes, part effects the part's own geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EffectClass {
    PositionDependent,
    Part,
    Uniform,
}

/// An effect model of EFFECTS.md. `theta` is always in the order of [`Effect::params`];
/// `c` is the definition cuboid in the effect's own frame.
pub trait Effect: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &'static str;
    fn class(&self) -> EffectClass;
    fn description(&self) -> &'static str;
    fn params(&self) -> &'static [ParamSpec];
    /// Orders (degree + 1) along X, Y, Z.
    fn orders(&self) -> [usize; 3];
    /// The valid open interval of each parameter, for this cuboid.
    fn ranges(&self, c: &Cuboid) -> Vec<ValidRange>;
    /// Conditions that couple parameters (e.g. `b < h`), beyond [`Effect::ranges`].
    fn check_coupled(&self, _c: &Cuboid, _theta: &[f64]) -> Result<(), ModelError> {
        Ok(())
    }
    /// Inner break-points on each axis.
    fn inner_breakpoints(&self, c: &Cuboid, theta: &[f64]) -> [Vec<f64>; 3];
    /// `d τ / d θ_m` of every inner break-point, per axis.
    fn breakpoint_rates(&self, c: &Cuboid, theta: &[f64], m: usize) -> [Vec<f64>; 3];
    /// Control-point displacements `ΔP(θ)`, indexed `i + n_x (j + n_y k)`; `identity` holds
    /// the identity control points in the same order.
    fn control_displacements(
        &self,
        c: &Cuboid,
        theta: &[f64],
        counts: [usize; 3],
        identity: &[Point3],
    ) -> Vec<Vector3>;
    /// A human description of the break-points, for `warpfit effects`.
    fn breakpoint_text(&self) -> [&'static str; 3];
    /// The typical control-point count of EFFECTS.md.
    fn control_point_count(&self) -> usize;
    /// Parameters for a plausible, valid instance on `c`: round numbers within the paper's
    /// ranges, for the catalogue, tests and benchmarks (the fit does not start from them).
    fn example(&self, c: &Cuboid) -> Vec<f64>;
    /// The reference part the influence-factor study measured this effect on, and its
    /// longest side (mm): a production region's `scale` is its longest side over this one.
    fn reference_part(&self) -> Option<(&'static str, f64)> {
        None
    }
    /// For a parameter a study does not report, the reported parameter that stands for it
    /// (a tie the paper states), if any.
    fn stand_in(&self, _param: &str) -> Option<&'static str> {
        None
    }

    /// The fit's first guess on `c` (the effect's own frame): no warpage — heights, depths
    /// and strains zero, where the valid ranges allow — with break-points at a middle value.
    fn start(&self, c: &Cuboid) -> Vec<f64>;
    /// Start values the fit scans for the break-point parameters (its variable projection
    /// solves the heights for each): variants of `base`, a start on `c`. Effects without
    /// break-points keep `base`.
    fn start_grid(&self, _c: &Cuboid, base: &[f64]) -> Vec<Vec<f64>> {
        vec![base.to_vec()]
    }
    /// Moves a start whose heights were estimated linearly back to where the fit should
    /// begin (within the valid ranges, away from their ends).
    fn clamp_start(&self, _theta: &mut [f64]) {}
    /// The value an amplitude `m` takes when the fit freezes it as "no such warpage"
    /// (zero, unless the valid range excludes it).
    fn frozen_amplitude(&self, _theta: &[f64], _m: usize) -> f64 {
        0.0
    }
    /// A quantity whose sign is the physical sign of the warpage (positive for the way parts
    /// warp), from the free parameters (the frozen ones are zero). The fit uses it to tell an
    /// upside-down view from an upright one where the cost cannot.
    fn plausibility(&self, theta: &[f64]) -> f64 {
        theta.iter().sum()
    }
    /// Where EFFECTS.md defines the sign [`Effect::plausibility`] measures: the section and
    /// its words, for the fit file of a tie it broke.
    fn sign_convention(&self) -> Option<&'static str> {
        None
    }
}

/// `base` with the listed `(index, value)` pairs replaced (for [`Effect::start_grid`]).
fn with_values(base: &[f64], values: &[(usize, f64)]) -> Vec<f64> {
    let mut p = base.to_vec();
    for (i, v) in values {
        p[*i] = *v;
    }
    p
}

/// The effect catalogue, in the order of EFFECTS.md.
pub fn catalogue() -> [&'static dyn Effect; 5] {
    [
        &Curling,
        &Trapezoid,
        &BlockedShrinkage,
        &Pincushion,
        &Shrinkage,
    ]
}

/// The effect of that name (`--effects` names of INTERFACE.md): the catalogue's, or
/// [`FREEFORM`].
pub fn effect_by_name(name: &str) -> Result<&'static dyn Effect, ModelError> {
    if name == FREEFORM {
        return Ok(&Freeform);
    }
    catalogue()
        .into_iter()
        .find(|e| e.name() == name)
        .ok_or_else(|| ModelError::UnknownEffect(name.to_string()))
}

/// Whether instances of `effect` carry a control net of their own instead of parameters
/// ([`EffectInstance::with_net`]).
pub fn is_net_effect(effect: &dyn Effect) -> bool {
    effect.name() == FREEFORM
}

/// The frame of an instance relative to the CAD frame. Trapezoid deformation of the faces
/// perpendicular to Y is a second trapezoid instance turned 90° about Z (EFFECTS.md §2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    #[default]
    Cad,
    /// Turned +90° about Z: local `x = y_cad`, local `y = −x_cad`.
    TurnedZ90,
}

impl Frame {
    #[inline(always)]
    fn to_local(self, p: &Point3) -> Point3 {
        match self {
            Frame::Cad => *p,
            Frame::TurnedZ90 => Point3::new(p.y, -p.x, p.z),
        }
    }
    #[inline(always)]
    fn to_cad(self, v: &Vector3) -> Vector3 {
        match self {
            Frame::Cad => *v,
            Frame::TurnedZ90 => Vector3::new(-v.y, v.x, v.z),
        }
    }
    fn rotation(self) -> Matrix3 {
        match self {
            Frame::Cad => Matrix3::identity(),
            Frame::TurnedZ90 => Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        }
    }
    /// The cuboid `c` of the CAD frame in this frame.
    pub fn local_cuboid(self, c: &Cuboid) -> Cuboid {
        match self {
            Frame::Cad => *c,
            Frame::TurnedZ90 => Cuboid {
                min: [c.min[1], -c.max[0], c.min[2]],
                max: [c.max[1], -c.min[0], c.max[2]],
            },
        }
    }
}

/// Per-parameter data for the parameter derivatives, computed once per instance.
#[derive(Clone, Debug)]
struct ParamRates {
    /// `dt/dθ` of every knot of each axis (None where the axis does not depend on θ).
    knot_rates: [Option<Vec<f64>>; 3],
    /// `d/dθ` of each axis' span polynomials where its knots move
    /// ([`BSplineBasis::span_polynomial_rates`]; the unrolled kernels' knot derivative).
    knot_poly_rates: [Option<Vec<f64>>; 3],
    /// `∂ΔP/∂θ` (None where ΔP does not depend on θ).
    control_rates: Option<Vec<Vector3>>,
}

/// An effect on a definition cuboid with parameter values: a displacement field in the CAD
/// frame (mm) that applies within the cuboid grown by `margin`.
#[derive(Clone, Debug)]
pub struct EffectInstance {
    effect: &'static dyn Effect,
    region: Cuboid,
    frame: Frame,
    margin: f64,
    params: Vec<f64>,
    ffd: Ffd,
    rates: Vec<ParamRates>,
    applies: Cuboid,
    /// For each block of control points that one knot cell touches (indexed by the cell's
    /// first control point on each axis), whether any displacement or displacement rate in
    /// it is non-zero: where none is, the field and all its parameter derivatives vanish
    /// (a curled bar's flat middle).
    active_cells: Vec<bool>,
    /// Where the margin reaches into other material, the fade over it ([`blend`]).
    blend: Option<std::sync::Arc<Blend>>,
}

impl EffectInstance {
    /// Validates the parameters against EFFECTS.md and builds the FFD.
    pub fn new(
        effect: &'static dyn Effect,
        region: Cuboid,
        params: Vec<f64>,
    ) -> Result<Self, ModelError> {
        Self::with_frame(effect, region, Frame::Cad, DEFAULT_MARGIN, params)
    }

    pub fn with_frame(
        effect: &'static dyn Effect,
        region: Cuboid,
        frame: Frame,
        margin: f64,
        params: Vec<f64>,
    ) -> Result<Self, ModelError> {
        region.validate()?;
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(ModelError::Cuboid(format!(
                "margin {margin} must be a finite, non-negative length"
            )));
        }
        let local = frame.local_cuboid(&region);
        validate_params(effect, &local, &params)?;
        let ffd = build_ffd(effect, &local, &params)?;
        let rates: Vec<ParamRates> = (0..params.len())
            .map(|m| param_rates(effect, &local, &params, &ffd, m))
            .collect();
        let active_cells = active_cells(&ffd, &rates);
        Ok(EffectInstance {
            effect,
            region,
            frame,
            margin,
            params,
            ffd,
            rates,
            applies: region.grown(margin),
            active_cells,
            blend: None,
        })
    }

    /// An instance of a net effect ([`is_net_effect`]: `freeform`) with the given FFD, whose
    /// cuboid must be the region in the instance's local frame. It has no parameters.
    pub fn with_net(
        effect: &'static dyn Effect,
        region: Cuboid,
        frame: Frame,
        margin: f64,
        ffd: Ffd,
    ) -> Result<Self, ModelError> {
        region.validate()?;
        if !is_net_effect(effect) {
            return Err(ModelError::Basis(format!(
                "{} is a parametric effect, not a control net",
                effect.name()
            )));
        }
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(ModelError::Cuboid(format!(
                "margin {margin} must be a finite, non-negative length"
            )));
        }
        let local = frame.local_cuboid(&region);
        if *ffd.cuboid() != local {
            return Err(ModelError::Basis(format!(
                "the net spans {:?}–{:?} but the region is {:?}–{:?}",
                ffd.cuboid().min,
                ffd.cuboid().max,
                local.min,
                local.max
            )));
        }
        if let Some(i) = ffd
            .displacements()
            .iter()
            .position(|d| !d.iter().all(|v| v.is_finite()))
        {
            return Err(ModelError::Basis(format!(
                "control-point displacement {i} is not finite"
            )));
        }
        let active_cells = active_cells(&ffd, &[]);
        Ok(EffectInstance {
            effect,
            region,
            frame,
            margin,
            params: vec![],
            ffd,
            rates: vec![],
            applies: region.grown(margin),
            active_cells,
            blend: None,
        })
    }

    /// Whether the instance carries a control net of its own (`freeform`).
    pub fn is_net(&self) -> bool {
        is_net_effect(self.effect)
    }

    /// The same instance with other parameter values (and the same blend).
    /// A net has no parameters: it stays as it is.
    pub fn with_params(&self, params: Vec<f64>) -> Result<Self, ModelError> {
        if self.is_net() && params.is_empty() {
            return Ok(self.clone());
        }
        let mut out = Self::with_frame(self.effect, self.region, self.frame, self.margin, params)?;
        out.blend = self.blend.clone();
        Ok(out)
    }

    /// The same instance fading out over its margin where that reaches into `material`
    /// (boxes, CAD frame; [`blend`]); unchanged where no material outside the cuboid lies
    /// within reach.
    pub fn blended_into(mut self, material: &[Cuboid]) -> Self {
        self.blend = Blend::new(&self.region, self.margin, material).map(std::sync::Arc::new);
        self
    }

    /// The blend, if the instance has one.
    pub fn blend(&self) -> Option<&Blend> {
        self.blend.as_deref()
    }

    /// The blend's weight at `p` and its gradient (1 and 0 without a blend).
    #[inline(always)]
    fn weight(&self, p: &Point3) -> Option<(f64, Vector3)> {
        self.blend.as_ref().map(|b| b.weight(&self.region, p))
    }

    pub fn effect(&self) -> &'static dyn Effect {
        self.effect
    }
    pub fn region(&self) -> &Cuboid {
        &self.region
    }
    /// The definition cuboid in the instance's own frame (what [`Effect`]'s methods take).
    pub fn local_region(&self) -> Cuboid {
        self.frame.local_cuboid(&self.region)
    }
    pub fn frame(&self) -> Frame {
        self.frame
    }
    pub fn margin(&self) -> f64 {
        self.margin
    }
    pub fn params(&self) -> &[f64] {
        &self.params
    }
    /// The FFD in the instance's local frame.
    pub fn ffd(&self) -> &Ffd {
        &self.ffd
    }

    /// Whether `p` (CAD frame) lies where the instance applies.
    #[inline(always)]
    pub fn applies_at(&self, p: &Point3) -> bool {
        self.applies.contains(p)
    }

    /// `u(p)` and `∂u/∂θ_m(p)` for every parameter, written into `rates`
    /// (length = number of parameters). CAD frame, mm (per unit of θ_m).
    pub fn displacement_and_rates(&self, p: &Point3, rates: &mut [Vector3]) -> Vector3 {
        debug_assert_eq!(rates.len(), self.params.len());
        if !self.applies_at(p) {
            rates.iter_mut().for_each(|r| *r = Vector3::zeros());
            return Vector3::zeros();
        }
        let q = self.frame.to_local(p);
        let b = self.ffd.bases();
        let u = crate::geometry::ffd::dispatch_orders!(
            [b[0].order(), b[1].order(), b[2].order()],
            self.rates_fixed(&q, rates),
            self.rates_any_order(&q, rates)
        );
        match self.weight(p) {
            None => u,
            Some((w, _)) => {
                rates.iter_mut().for_each(|r| *r *= w);
                u * w
            }
        }
    }

    /// Whether the knot cell whose first non-zero functions are `first` holds any
    /// displacement or displacement rate.
    #[inline(always)]
    fn cell_is_active(&self, first: [usize; 3]) -> bool {
        let b = self.ffd.bases();
        let counts = self.ffd.counts();
        let cells = [counts[0] + 1 - b[0].order(), counts[1] + 1 - b[1].order()];
        self.active_cells[first[0] + cells[0] * (first[1] + cells[1] * first[2])]
    }

    /// [`EffectInstance::displacement_and_rates`] at a local point for orders known at
    /// compile time: the bases from the span polynomials, the tensor-product weights formed
    /// once and shared by `u` and every control-point rate.
    #[inline(always)]
    fn rates_fixed<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        q: &Point3,
        rates: &mut [Vector3],
    ) -> Vector3 {
        let bases = self.ffd.bases();
        let (fx, wx) = bases[0].eval_fixed::<KX>(q.x);
        let (fy, wy) = bases[1].eval_fixed::<KY>(q.y);
        let (fz, wz) = bases[2].eval_fixed::<KZ>(q.z);
        if !self.cell_is_active([fx, fy, fz]) {
            rates.iter_mut().for_each(|r| *r = Vector3::zeros());
            return Vector3::zeros();
        }
        let [nx, ny, _] = self.ffd.counts();
        let mut rows = [[0usize; KY]; KZ];
        let mut w = [[[0.0; KX]; KY]; KZ];
        for c in 0..KZ {
            for b in 0..KY {
                rows[c][b] = nx * (fy + b + ny * (fz + c)) + fx;
                let wyz = wy[b] * wz[c];
                for a in 0..KX {
                    w[c][b][a] = wx[a] * wyz;
                }
            }
        }
        let weighted = |cp: &[Vector3]| -> Vector3 {
            let mut u = Vector3::zeros();
            for c in 0..KZ {
                for b in 0..KY {
                    let r = rows[c][b];
                    for (d, wa) in cp[r..r + KX].iter().zip(&w[c][b]) {
                        u += d * *wa;
                    }
                }
            }
            u
        };
        let disp = self.ffd.displacements();
        let u = weighted(disp);
        let coords = [q.x, q.y, q.z];
        for (r, pr) in rates.iter_mut().zip(&self.rates) {
            let mut d = Vector3::zeros();
            if let Some(cr) = &pr.control_rates {
                d += weighted(cr);
            }
            for (a, (kr, pr)) in pr.knot_rates.iter().zip(&pr.knot_poly_rates).enumerate() {
                let (Some(kr), Some(pr)) = (kr, pr) else {
                    continue;
                };
                let (mut ax, mut ay, mut az) = (wx, wy, wz);
                match a {
                    0 => ax = bases[0].eval_fixed_knot_derivative::<KX>(coords[0], kr, pr),
                    1 => ay = bases[1].eval_fixed_knot_derivative::<KY>(coords[1], kr, pr),
                    _ => az = bases[2].eval_fixed_knot_derivative::<KZ>(coords[2], kr, pr),
                }
                for c in 0..KZ {
                    for b in 0..KY {
                        let r = rows[c][b];
                        let mut acc = Vector3::zeros();
                        for (dp, wa) in disp[r..r + KX].iter().zip(&ax) {
                            acc += dp * *wa;
                        }
                        d += acc * (ay[b] * az[c]);
                    }
                }
            }
            *r = self.frame.to_cad(&d);
        }
        self.frame.to_cad(&u)
    }

    /// [`EffectInstance::displacement_and_rates`] at a local point for any orders (the
    /// triangular scheme).
    fn rates_any_order(&self, q: &Point3, rates: &mut [Vector3]) -> Vector3 {
        let bases = self.ffd.bases();
        let nz = [bases[0].eval(q.x), bases[1].eval(q.y), bases[2].eval(q.z)];
        let first = [nz[0].first, nz[1].first, nz[2].first];
        let orders = [bases[0].order(), bases[1].order(), bases[2].order()];
        let counts = self.ffd.counts();
        if !self.cell_is_active(first) {
            rates.iter_mut().for_each(|r| *r = Vector3::zeros());
            return Vector3::zeros();
        }
        let disp = self.ffd.displacements();
        let contract = |w: [&[f64; MAX_ORDER]; 3], cp: &[Vector3]| -> Vector3 {
            let mut u = Vector3::zeros();
            for c in 0..orders[2] {
                for b in 0..orders[1] {
                    let wyz = w[1][b] * w[2][c];
                    let row = counts[0] * (first[1] + b + counts[1] * (first[2] + c)) + first[0];
                    for a in 0..orders[0] {
                        u += cp[row + a] * (w[0][a] * wyz);
                    }
                }
            }
            u
        };
        let vals = [&nz[0].values, &nz[1].values, &nz[2].values];
        let u = contract(vals, disp);
        let coords = [q.x, q.y, q.z];
        for (r, pr) in rates.iter_mut().zip(&self.rates) {
            let mut d = Vector3::zeros();
            if let Some(cr) = &pr.control_rates {
                d += contract(vals, cr);
            }
            for a in 0..3 {
                if let Some(kr) = &pr.knot_rates[a] {
                    let (nzk, dk) = bases[a].eval_knot_derivative(coords[a], kr);
                    debug_assert_eq!(nzk.first, first[a]);
                    let mut w = vals;
                    w[a] = &dk;
                    d += contract(w, disp);
                }
            }
            *r = self.frame.to_cad(&d);
        }
        self.frame.to_cad(&u)
    }

    /// `u(p)` and `∂u/∂p` (CAD frame) in one evaluation; zero outside where it applies.
    #[inline]
    pub fn displacement_and_jacobian(&self, p: &Point3) -> (Vector3, Matrix3) {
        if !self.applies_at(p) {
            return (Vector3::zeros(), Matrix3::zeros());
        }
        let q = self.frame.to_local(p);
        let (u, j) = self.ffd.displacement_and_jacobian(&q);
        let (u, j) = match self.frame {
            Frame::Cad => (u, j),
            _ => {
                let r = self.frame.rotation();
                (self.frame.to_cad(&u), r * j * r.transpose())
            }
        };
        match self.weight(p) {
            None => (u, j),
            Some((w, g)) => (u * w, j * w + u * g.transpose()),
        }
    }

    /// `u(p)` from the closed form of EFFECTS.md, where the effect has one (tests only use it
    /// as an oracle).
    pub fn closed_form(&self, p: &Point3) -> Option<Vector3> {
        if !self.applies_at(p) {
            return Some(Vector3::zeros());
        }
        let local = self.frame.local_cuboid(&self.region);
        let q = self.frame.to_local(p);
        let clamped = Point3::new(
            q.x.clamp(local.min[0], local.max[0]),
            q.y.clamp(local.min[1], local.max[1]),
            q.z.clamp(local.min[2], local.max[2]),
        );
        let w = self.weight(p).map_or(1.0, |(w, _)| w);
        closed_forms::field(self.effect.name(), &local, &self.params, &clamped)
            .map(|u| self.frame.to_cad(&u) * w)
    }
}

impl DisplacementField for EffectInstance {
    #[inline]
    fn displacement(&self, p: &Point3) -> Vector3 {
        if !self.applies_at(p) {
            return Vector3::zeros();
        }
        let q = self.frame.to_local(p);
        let u = self.frame.to_cad(&self.ffd.displacement(&q));
        match self.weight(p) {
            None => u,
            Some((w, _)) => u * w,
        }
    }

    fn displacement_jacobian(&self, p: &Point3) -> Matrix3 {
        if !self.applies_at(p) {
            return Matrix3::zeros();
        }
        self.displacement_and_jacobian(p).1
    }
}

/// [`EffectInstance::active_cells`]: for each knot cell's block of control points, whether
/// any displacement or displacement rate in it is non-zero.
fn active_cells(ffd: &Ffd, rates: &[ParamRates]) -> Vec<bool> {
    let counts = ffd.counts();
    let orders = [
        ffd.bases()[0].order(),
        ffd.bases()[1].order(),
        ffd.bases()[2].order(),
    ];
    let cells = [0, 1, 2].map(|a| counts[a] + 1 - orders[a]);
    let nonzero = |i: usize| {
        ffd.displacements()[i] != Vector3::zeros()
            || rates.iter().any(|r| {
                r.control_rates
                    .as_ref()
                    .is_some_and(|c| c[i] != Vector3::zeros())
            })
    };
    let mut out = Vec::with_capacity(cells[0] * cells[1] * cells[2]);
    for k in 0..cells[2] {
        for j in 0..cells[1] {
            for i in 0..cells[0] {
                let mut any = false;
                for c in 0..orders[2] {
                    for b in 0..orders[1] {
                        for a in 0..orders[0] {
                            any |= nonzero(ffd.index(i + a, j + b, k + c));
                        }
                    }
                }
                out.push(any);
            }
        }
    }
    out
}

/// Validates `params` for `effect` on the local cuboid: count, ranges, coupled conditions.
pub fn validate_params(effect: &dyn Effect, c: &Cuboid, params: &[f64]) -> Result<(), ModelError> {
    let specs = effect.params();
    if params.len() != specs.len() {
        return Err(ModelError::ParamCount {
            effect: effect.name().into(),
            expected: specs.len(),
            got: params.len(),
        });
    }
    for ((spec, range), v) in specs.iter().zip(effect.ranges(c)).zip(params) {
        if !range.contains(*v) {
            return Err(ModelError::ParamRange {
                effect: effect.name().into(),
                param: spec.name.into(),
                value: *v,
                range: range.describe(),
            });
        }
    }
    effect.check_coupled(c, params)
}

fn build_ffd(effect: &dyn Effect, c: &Cuboid, params: &[f64]) -> Result<Ffd, ModelError> {
    let inner = effect.inner_breakpoints(c, params);
    let orders = effect.orders();
    let bases = [
        BSplineBasis::new(orders[0], c.min[0], c.max[0], &inner[0])?,
        BSplineBasis::new(orders[1], c.min[1], c.max[1], &inner[1])?,
        BSplineBasis::new(orders[2], c.min[2], c.max[2], &inner[2])?,
    ];
    let id = Ffd::identity(*c, bases.clone())?;
    let identity = id.identity_control_points();
    let d = effect.control_displacements(c, params, id.counts(), &identity);
    Ffd::new(*c, bases, d)
}

fn param_rates(effect: &dyn Effect, c: &Cuboid, params: &[f64], ffd: &Ffd, m: usize) -> ParamRates {
    let inner_rates = effect.breakpoint_rates(c, params, m);
    let orders = effect.orders();
    let knot_rates = std::array::from_fn(|a| {
        let r = &inner_rates[a];
        if r.iter().all(|v| *v == 0.0) {
            None
        } else {
            // clamped ends do not move: k zeros, the inner rates, k zeros
            let mut kr = vec![0.0; orders[a]];
            kr.extend_from_slice(r);
            kr.extend(std::iter::repeat_n(0.0, orders[a]));
            Some(kr)
        }
    });
    // ΔP is affine in every parameter (EFFECTS.md defines each as a parameter times a fixed
    // pattern), so the symmetric difference with a unit step is its exact derivative.
    let identity = ffd.identity_control_points();
    let mut plus = params.to_vec();
    let mut minus = params.to_vec();
    plus[m] += 0.5;
    minus[m] -= 0.5;
    let dp = effect.control_displacements(c, &plus, ffd.counts(), &identity);
    let dm = effect.control_displacements(c, &minus, ffd.counts(), &identity);
    let cr: Vec<Vector3> = dp.iter().zip(&dm).map(|(a, b)| a - b).collect();
    let control_rates = if cr.iter().all(|v| *v == Vector3::zeros()) {
        None
    } else {
        Some(cr)
    };
    let knot_poly_rates = std::array::from_fn(|a| {
        knot_rates[a]
            .as_ref()
            .map(|kr| ffd.bases()[a].span_polynomial_rates(kr))
    });
    ParamRates {
        knot_rates,
        knot_poly_rates,
        control_rates,
    }
}

/// Closed forms of EFFECTS.md, written independently of the B-spline code, as oracles.
pub mod closed_forms;

#[cfg(test)]
mod tests;
