//! The choice of a parameter's model complexity (knots and shape per curve, size degree,
//! per-material shapes) by leave-one-setting-out cross-validation: every candidate is scored by its
//! weighted PRESS with the weights of a flexible reference fit, and a coordinate search walks
//! the choices until a sweep changes nothing (module doc of [`super`]).

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use super::curve::{choose_knots, CurveShape, KnotCurve};
use super::design::{ParamData, Structure, MAX_KNOTS, MAX_SIZE_DEGREE};
use super::solver::{fit_with_kappa, levenberg_marquardt, loso, weighted, LmOutcome, Weighted};

/// The complexity of a model: what cross-validation chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Complexity {
    /// Knots of the binder-entry curve (0: the study did not vary binder entry).
    pub binder_knots: usize,
    /// Knots of the orientation curve (0: not varied).
    pub orientation_knots: usize,
    /// Degree of the size law in `ln(s/s₀)` (0: no size dependence; 1: power law).
    pub size_degree: usize,
    /// Whether each material has its own binder curve (material × binder interaction).
    pub per_material_binder: bool,
    pub per_material_orientation: bool,
    pub per_material_size: bool,
    /// Interpolant of the binder-entry curve (linear or natural cubic spline; linear in model
    /// files written before the choice existed).
    #[serde(default)]
    pub binder_shape: CurveShape,
    #[serde(default)]
    pub orientation_shape: CurveShape,
}

impl Complexity {
    /// Knots and flags: what ties are broken by (fewer is simpler). The shape costs nothing:
    /// a spline has the knot values of the line.
    pub(super) fn cost(&self) -> usize {
        self.binder_knots
            + self.orientation_knots
            + self.size_degree
            + usize::from(self.per_material_binder)
            + usize::from(self.per_material_orientation)
            + usize::from(self.per_material_size)
    }
}

/// The structure for a complexity.
pub(super) fn structure_for(
    data: &ParamData,
    base: [f64; 3],
    levels: &[Vec<f64>; 3],
    c: &Complexity,
) -> Option<Structure> {
    let curve = |k: usize, shape: CurveShape, f: usize| -> Option<Option<KnotCurve>> {
        if k == 0 {
            return Some(None);
        }
        let knots = choose_knots(&levels[f], k);
        KnotCurve::with_shape(knots, base[f], shape).ok().map(Some)
    };
    Some(Structure {
        materials: data.materials.clone(),
        binder: curve(c.binder_knots, c.binder_shape, 0)?,
        orientation: curve(c.orientation_knots, c.orientation_shape, 1)?,
        size_base: base[2],
        size_degree: c.size_degree,
        per_material_binder: c.per_material_binder,
        per_material_orientation: c.per_material_orientation,
        per_material_size: c.per_material_size,
    })
}

/// Most refits of a PCHIP structure with its slope weights frozen anew.
const PCHIP_ROUNDS: usize = 5;

/// Fits `st` by `fit` (given the previous fit to start from, if any); with a PCHIP curve by
/// iteration ([`super::curve`]): the piecewise-linear fit first, then the PCHIP with its
/// slope weights frozen at the last fit's knot values, refrozen and refitted until no weight
/// changes by 1e-9 (at most [`PCHIP_ROUNDS`] fits). Returns the structure as frozen for the
/// last fit, and that fit.
pub(super) fn fit_frozen<T>(
    st: &Structure,
    mut fit: impl FnMut(&Structure, Option<&T>) -> Option<T>,
    theta: impl Fn(&T) -> &[f64],
) -> Option<(Structure, T)> {
    if !st.has_pchip() {
        return fit(st, None).map(|f| (st.clone(), f));
    }
    let line = fit(&st.linearised(), None)?;
    let (cur, _) = st.frozen_at(theta(&line));
    let last = fit(&cur, Some(&line))?;
    refrozen(cur, last, |c, l| fit(c, Some(l)), theta)
}

/// The refits of [`fit_frozen`] and the folds of [`loso_frozen`]: from `cur` fitted as
/// `last`, the slope weights refrozen at the last fit and refitted by `fit` until no
/// weight changes by 1e-9 (at most [`PCHIP_ROUNDS`] fits in all).
fn refrozen<T>(
    mut cur: Structure,
    mut last: T,
    mut fit: impl FnMut(&Structure, &T) -> Option<T>,
    theta: impl Fn(&T) -> &[f64],
) -> Option<(Structure, T)> {
    for _ in 1..PCHIP_ROUNDS {
        let (next, change) = cur.frozen_at(theta(&last));
        if change < 1e-9 {
            break;
        }
        cur = next;
        last = fit(&cur, &last)?;
    }
    Some((cur, last))
}

/// Leave-one-setting-out predictions ([`loso`]) of `st` fitted as `theta_full`; with a PCHIP
/// curve each fold refreezes the slope weights at its own fit (as [`fit_frozen`] does), so
/// that the left-out setting does not shape the curve that predicts it.
pub(super) fn loso_frozen(
    st: &Structure,
    data: &ParamData,
    wd: &Weighted,
    theta_full: &[f64],
) -> Vec<Option<f64>> {
    let pts = st.points(data);
    if !st.has_pchip() {
        return loso(st, data, &pts, wd, theta_full);
    }
    let counts = data.material_counts();
    let fold = |s: usize| {
        let fit = |cur: &Structure, start: &[f64]| {
            let pts = cur.points(data);
            levenberg_marquardt(cur, &cur.prior(), &pts, wd, Some(s), start, 60).theta
        };
        let first = fit(st, theta_full);
        let (cur, theta) = refrozen(st.clone(), first, |c, t| Some(fit(c, t)), |t| t)?;
        let sd = &data.settings[s];
        Some(cur.eval(&theta, &cur.basis(sd.material, sd.x), None))
    };
    (0..pts.len())
        .map(|s| {
            if counts[data.settings[s].material] < 2 {
                return None;
            }
            fold(s).filter(|mu| mu.is_finite())
        })
        .collect()
}

/// One candidate tried by the selection, with its cross-validation score.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Candidate {
    pub complexity: Complexity,
    /// Weighted PRESS: `Σ_s W_s (ȳ_s − μ̂_{−s})²` over the left-out settings.
    pub cv_press: f64,
}

/// How the complexity was chosen.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SelectionRecord {
    pub criterion: String,
    pub folds: usize,
    /// `κ` of the reference (most flexible) fit whose weights all candidates share.
    pub reference_kappa: f64,
    pub candidates_tried: usize,
    /// The best candidates, best first (at most 8).
    pub best: Vec<Candidate>,
}

/// Whether a candidate scoring `s` beats the current one: a lower score, or an equal one
/// (to 1e-9) with fewer knots and flags.
fn better(s: f64, o: &Complexity, cur_score: f64, cur: &Complexity) -> bool {
    s < cur_score * (1.0 - 1e-9) || (s <= cur_score * (1.0 + 1e-9) && o.cost() < cur.cost())
}

/// What the selection hands to the final fit.
pub(super) struct Selection {
    pub chosen: Complexity,
    /// The weights of the reference fit, shared by all candidates (and the final CV).
    pub weights: Weighted,
    pub reference_kappa: f64,
    pub candidates_tried: usize,
    /// The best candidates, best first (at most 8).
    pub best: Vec<Candidate>,
}

impl Selection {
    /// The record stored in MODEL.json, with the chosen model's number of CV folds.
    pub fn record(self, folds: usize) -> SelectionRecord {
        SelectionRecord {
            criterion: "leave-one-setting-out cross-validation, weighted PRESS (weights of the reference fit), coordinate search".into(),
            folds,
            reference_kappa: self.reference_kappa,
            candidates_tried: self.candidates_tried,
            best: self.best,
        }
    }
}

/// How far each dimension of the complexity can go with the studied levels.
#[derive(Clone, Copy, Debug)]
struct Limits {
    /// Most knots of the binder and orientation curves (0: the factor was not varied).
    knots: [usize; 2],
    size_degree: usize,
    materials: usize,
}

impl Limits {
    fn new(levels: &[Vec<f64>; 3], materials: usize) -> Self {
        let max_k = |f: usize| {
            if levels[f].len() >= 2 {
                levels[f].len().min(MAX_KNOTS)
            } else {
                0
            }
        };
        Limits {
            knots: [max_k(0), max_k(1)],
            size_degree: levels[2].len().saturating_sub(1).min(MAX_SIZE_DEGREE),
            materials,
        }
    }

    /// The flexible reference: all knots, piecewise linear, a power law at most, shapes
    /// shared.
    fn reference(&self) -> Complexity {
        Complexity {
            binder_knots: self.knots[0],
            orientation_knots: self.knots[1],
            size_degree: self.size_degree.min(1),
            per_material_binder: false,
            per_material_orientation: false,
            per_material_size: false,
            binder_shape: CurveShape::Linear,
            orientation_shape: CurveShape::Linear,
        }
    }

    /// The options of dimension `dim` (binder curve, orientation curve, size degree), all
    /// else as in `cur`. A curve's options are its number of knots, piecewise linear, and the
    /// natural cubic spline and the PCHIP through a knot at every studied level (from 3
    /// levels; with 2 both are the same line). The spline is only the interpolant between the levels: its values
    /// at the levels are fitted there as the line's are, so it changes the shape between
    /// levels and nothing else. Fewer knots than levels stay the line's way to smooth.
    fn options(&self, dim: usize, cur: Complexity) -> Vec<Complexity> {
        let curves = |max: usize| {
            (2..=max)
                .map(|k| (k, CurveShape::Linear))
                .chain((max >= 3).then_some((max, CurveShape::Spline)))
                .chain((max >= 3).then_some((max, CurveShape::Pchip)))
        };
        match dim {
            0 if self.knots[0] >= 2 => curves(self.knots[0])
                .map(|(k, s)| Complexity {
                    binder_knots: k,
                    binder_shape: s,
                    ..cur
                })
                .collect(),
            1 if self.knots[1] >= 2 => curves(self.knots[1])
                .map(|(k, s)| Complexity {
                    orientation_knots: k,
                    orientation_shape: s,
                    ..cur
                })
                .collect(),
            2 if self.size_degree >= 1 => (0..=self.size_degree)
                .map(|d| Complexity {
                    size_degree: d,
                    per_material_size: cur.per_material_size && d > 0,
                    ..cur
                })
                .collect(),
            _ => vec![],
        }
    }

    /// `cur` with one per-material flag flipped, for each flag that can be (none with one
    /// material); a flag without its curve or size law is cleared.
    fn flips(&self, cur: Complexity) -> Vec<Complexity> {
        if self.materials < 2 {
            return vec![];
        }
        let flips = [
            (self.knots[0] >= 2).then_some(Complexity {
                per_material_binder: !cur.per_material_binder,
                ..cur
            }),
            (self.knots[1] >= 2).then_some(Complexity {
                per_material_orientation: !cur.per_material_orientation,
                ..cur
            }),
            (self.size_degree >= 1 && cur.size_degree >= 1).then_some(Complexity {
                per_material_size: !cur.per_material_size,
                ..cur
            }),
        ];
        flips
            .into_iter()
            .flatten()
            .map(|o| Complexity {
                per_material_binder: o.per_material_binder && o.binder_knots > 0,
                per_material_orientation: o.per_material_orientation && o.orientation_knots > 0,
                per_material_size: o.per_material_size && o.size_degree > 0,
                ..o
            })
            .collect()
    }
}

/// Scores candidates by their weighted PRESS, each once.
struct Scorer<'a> {
    data: &'a ParamData,
    base: [f64; 3],
    levels: &'a [Vec<f64>; 3],
    weights: &'a Weighted,
    /// Every candidate scored, in the order tried.
    cache: IndexMap<Complexity, f64>,
}

impl Scorer<'_> {
    /// `Σ_s W_s (ȳ_s − μ̂_{−s})²`; infinite when the structure cannot be built or a fold fails.
    fn score(&mut self, c: &Complexity) -> f64 {
        if let Some(v) = self.cache.get(c) {
            return *v;
        }
        let wd = self.weights;
        let data = self.data;
        let frozen = structure_for(data, self.base, self.levels, c).and_then(|st| {
            let theta0 = st.initial_theta(data);
            fit_frozen(
                &st,
                |st, prev: Option<&LmOutcome>| {
                    let start = prev.map_or(&theta0, |p| &p.theta);
                    let pts = st.points(data);
                    Some(levenberg_marquardt(
                        st,
                        &st.prior(),
                        &pts,
                        wd,
                        None,
                        start,
                        200,
                    ))
                },
                |f| &f.theta,
            )
        });
        let v = match frozen {
            Some((st, full)) => {
                let preds = loso_frozen(&st, data, wd, &full.theta);
                preds
                    .iter()
                    .enumerate()
                    .filter_map(|(s, p)| p.map(|p| wd.w[s] * (wd.ybar[s] - p).powi(2)))
                    .sum::<f64>()
            }
            None => f64::INFINITY,
        };
        let v = if v.is_finite() { v } else { f64::INFINITY };
        self.cache.insert(*c, v);
        v
    }
}

/// Coordinate search from `start`: each dimension in turn over all its options, then the
/// per-material flips, until a sweep changes nothing; ties go to the simpler candidate.
fn coordinate_search(limits: &Limits, scorer: &mut Scorer, start: Complexity) -> (Complexity, f64) {
    let mut cur = start;
    let mut cur_score = scorer.score(&cur);
    let mut consider = |o: Complexity, cur: &mut Complexity, cur_score: &mut f64| {
        let s = scorer.score(&o);
        if better(s, &o, *cur_score, cur) {
            *cur = o;
            *cur_score = s;
        }
    };
    for _sweep in 0..4 {
        let before = cur;
        for dim in 0..3 {
            for o in limits.options(dim, cur) {
                consider(o, &mut cur, &mut cur_score);
            }
        }
        for o in limits.flips(cur) {
            consider(o, &mut cur, &mut cur_score);
        }
        if cur == before {
            break;
        }
    }
    (cur, cur_score)
}

/// Chooses the complexity of one parameter's model: the reference fit gives the weights,
/// the coordinate search the choice. `base` is the parameter's base setting, `levels` the
/// studied levels of each factor. Errors say which step failed.
pub(super) fn select(
    data: &ParamData,
    base: [f64; 3],
    levels: &[Vec<f64>; 3],
) -> Result<Selection, String> {
    let limits = Limits::new(levels, data.materials.len());
    let reference = limits.reference();
    let st_ref =
        structure_for(data, base, levels, &reference).ok_or("cannot build the reference model")?;
    let ref_fit = fit_with_kappa(&st_ref, data, &st_ref.points(data))
        .ok_or("the reference fit is singular (too few settings?)")?;
    // all candidates are scored with the same weights: those of the reference fit
    let weights = weighted(data, ref_fit.kappa, &ref_fit.scale2);
    let mut scorer = Scorer {
        data,
        base,
        levels,
        weights: &weights,
        cache: IndexMap::new(),
    };
    let (chosen, score) = coordinate_search(&limits, &mut scorer, reference);
    if !score.is_finite() {
        return Err("no candidate model could be cross-validated".into());
    }
    // only candidates that could be scored: an infinite PRESS would be written to MODEL.json
    // as null, which does not read back
    let mut tried: Vec<Candidate> = scorer
        .cache
        .iter()
        .filter(|(_, s)| s.is_finite())
        .map(|(c, s)| Candidate {
            complexity: *c,
            cv_press: *s,
        })
        .collect();
    tried.sort_by(|a, b| {
        a.cv_press
            .total_cmp(&b.cv_press)
            .then(a.complexity.cost().cmp(&b.complexity.cost()))
    });
    let candidates_tried = tried.len();
    tried.truncate(8);
    Ok(Selection {
        chosen,
        weights,
        reference_kappa: ref_fit.kappa,
        candidates_tried,
        best: tried,
    })
}
