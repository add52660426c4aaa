//! Observability (CAD frame, mm): which effect parameters the views determine. A parameter
//! whose standard error exceeds what could be called a measurement (0.02 mm for heights and
//! depths, 3 mm for break-point distances, 0.2 for λ, 0.001 for strains), or that too few
//! points see clearly, is frozen — one at a time, the worst first — reported `null` with the
//! reason, and the rest is fitted again. A face the scan did not see is named in the reason.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::engine::{CorrSet, Engine};
use super::model::{self, apply, Corr, Layout};
use super::uncertainty::covariance;
use super::FitError;
use crate::model::effects::ParamKind;

/// Standard error above which a parameter is not determined by the scan.
pub(super) fn undetermined_threshold(kind: ParamKind) -> f64 {
    match kind {
        ParamKind::Amplitude => 0.02,
        ParamKind::Breakpoint => 3.0,
        ParamKind::BreakpointRatio => 0.2,
        ParamKind::Strain => 0.001,
    }
}
/// What [`settle`] leaves: the reasons per effect and parameter, and the correspondences,
/// layout and covariance of the final state.
pub(super) struct Settled {
    pub(super) reasons: Vec<Vec<Option<String>>>,
    pub(super) cs: CorrSet,
    pub(super) layout: Layout,
    pub(super) cov: DMatrix<f64>,
    /// Residual statistics per view of `cs` at the final state.
    pub(super) view_stats: ViewStats,
}

/// Freezes, one at a time, the parameters the views cannot determine, refitting the rest
/// with `refit` outer iterations after each (correspondences within `gate` mm; `current`:
/// those of the present state, when the caller has them).
pub(super) fn settle(
    eng: &mut Engine,
    refit: usize,
    gate: f64,
    mut current: Option<CorrSet>,
) -> Result<Settled, FitError> {
    let mut reasons: Vec<Vec<Option<String>>> = eng
        .effects
        .iter()
        .map(|e| vec![None; e.params().len()])
        .collect();
    loop {
        let cs = eng.narrowed(current.take(), gate);
        let layout = eng.layout();
        let (cov, hess) = covariance(eng, &cs, &layout)?;
        let (support, view_stats) = support_counts(eng, &cs, &layout, &hess);
        let min_support = (0.001 * cs.corr.len() as f64).max(30.0) as usize;
        let mut worst: Option<(usize, usize, f64, f64)> = None;
        for (e, inst) in eng.effects.iter().enumerate() {
            for (m, spec) in inst.effect().params().iter().enumerate() {
                let Some(i) = layout.effect_index[e][m] else {
                    continue;
                };
                let se = cov[(i, i)].sqrt() * layout.scales[i];
                let mut ratio = se / undetermined_threshold(spec.kind);
                if !ratio.is_finite() {
                    ratio = f64::MAX;
                }
                if let Some(n) = support[i] {
                    if n < min_support {
                        ratio = ratio.max(1e6 * (1.0 + (min_support - n) as f64));
                    }
                }
                if ratio > 1.0 && worst.is_none_or(|w| ratio > w.2) {
                    worst = Some((e, m, ratio, se));
                }
            }
        }
        let Some((e, m, _, se)) = worst else {
            return Ok(Settled {
                reasons,
                cs,
                layout,
                cov,
                view_stats,
            });
        };
        let i = layout.effect_index[e][m].unwrap_or(0);
        reasons[e][m] = Some(null_reason(eng, &cs, e, m, se, support[i], min_support));
        freeze(eng, e, m)?;
        // freezing can move the warped surface by more than the gate (a strain that drifted
        // along an undetermined direction, taken isotropic, shifts a face by tenths of a
        // mm): re-acquire the points with wide gates first, as a fresh run does
        let mut reuse = None;
        for wide in [2.0, 0.5] {
            if wide > gate {
                reuse = Some(eng.outer(wide, 6, reuse.take())?.into_reuse());
            }
        }
        for _ in 0..refit {
            reuse = Some(eng.outer(gate, 6, reuse.take())?.into_reuse());
        }
        current = reuse;
    }
}

/// Per effect, per parameter: why the scan does not determine it (`None`: it does).
pub(super) type Reasons = Vec<Vec<Option<String>>>;

/// The reasons of two passes of [`settle`] merged: a parameter frozen in either is null, with
/// the first reason.
pub(super) fn merge_reasons(
    first: Vec<Vec<Option<String>>>,
    second: Vec<Vec<Option<String>>>,
) -> Vec<Vec<Option<String>>> {
    first
        .into_iter()
        .zip(second)
        .map(|(a, b)| a.into_iter().zip(b).map(|(x, y)| x.or(y)).collect())
        .collect()
}
/// For heights, depths and strains: how many points see the parameter clearly, i.e. have
/// `|∂r/∂θ| ≥ 0.1` (per mm of height) or `≥ 0.5 mm` (per unit strain). Outliers that land
/// near a face the scanner never saw must not be taken for a measurement of it.
fn support_counts(
    eng: &Engine,
    cs: &CorrSet,
    layout: &Layout,
    hess: &DMatrix<f64>,
) -> (Vec<Option<usize>>, ViewStats) {
    let applied =
        apply(layout, &eng.effects, &DVector::zeros(layout.len())).expect("zero step is feasible");
    let n = layout.len();
    let thresholds: Vec<Option<f64>> = layout
        .slots
        .iter()
        .zip(&layout.scales)
        .map(|(s, sc)| match s {
            model::Slot::Effect { effect, param } => {
                match eng.effects[*effect].effect().params()[*param].kind {
                    ParamKind::Amplitude => Some(0.1 * sc),
                    ParamKind::Strain => Some(0.5 * sc),
                    _ => None,
                }
            }
            _ => None,
        })
        .collect();
    // the part of each column that the other parameters cannot mimic: j_i − Σ_o β_o j_o with
    // β = A_oo⁻¹ A_oi (A = JᵀWJ), so that a parameter collinear with the pose (shrinkage in Z
    // seen from the top only is a shift in Z) has no support either
    let hess = Some(hess);
    let betas: Vec<Option<DVector<f64>>> = (0..n)
        .map(|i| {
            thresholds[i]?;
            let h = hess.as_ref()?;
            let others: Vec<usize> = (0..n).filter(|o| *o != i).collect();
            let k = others.len();
            let mut a = DMatrix::from_fn(k, k, |r, c| h[(others[r], others[c])]);
            for d in 0..k {
                a[(d, d)] += 1e-12 * (1.0 + a[(d, d)]);
            }
            let b = DVector::from_fn(k, |r, _| h[(others[r], i)]);
            let sol = a.cholesky()?.solve(&b);
            let mut full = DVector::zeros(n);
            for (r, o) in others.iter().enumerate() {
                full[*o] = sol[r];
            }
            Some(full)
        })
        .collect();
    let counts: Vec<(Vec<usize>, ViewStats)> = cs
        .corr
        .par_chunks(model::CHUNK)
        .map(|chunk| {
            let mut c = vec![0usize; n];
            let mut stats = vec![ViewStat::default(); eng.views.len()];
            let mut rates = Vec::new();
            let mut row = Vec::new();
            let mut dense = vec![0.0; n];
            for p in chunk {
                let r = model::residual_row(p, &applied, layout, &eng.pivot, &mut rates, &mut row);
                stats[p.view as usize].add(p, r);
                dense.iter_mut().for_each(|d| *d = 0.0);
                for &(i, j) in &row {
                    dense[i] += j;
                }
                for i in 0..n {
                    let Some(t) = thresholds[i] else { continue };
                    let resid = match &betas[i] {
                        Some(b) => dense[i] - (0..n).map(|o| b[o] * dense[o]).sum::<f64>(),
                        None => dense[i],
                    };
                    if resid.abs() >= t {
                        c[i] += 1;
                    }
                }
            }
            (c, stats)
        })
        .collect();
    let support = (0..n)
        .map(|i| thresholds[i].map(|_| counts.iter().map(|c| c.0[i]).sum()))
        .collect();
    let mut stats = vec![ViewStat::default(); eng.views.len()];
    for (_, chunk) in &counts {
        for (s, c) in stats.iter_mut().zip(chunk) {
            s.merge(c);
        }
    }
    (support, stats)
}

/// Per view: inliers, their weight, the weighted sum of squared residuals (mm²) and inliers
/// by nominal face direction (−X, +X, −Y, +Y, −Z, +Z).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct ViewStat {
    pub(super) n: usize,
    pub(super) weight: f64,
    pub(super) sum_sq: f64,
    pub(super) faces: [usize; 6],
}
pub(super) type ViewStats = Vec<ViewStat>;

impl ViewStat {
    pub(super) fn add(&mut self, c: &Corr, r: f64) {
        self.n += 1;
        self.weight += c.weight;
        self.sum_sq += c.weight * r * r;
        let f = c.face_normal;
        let a = (0..3)
            .max_by(|i, j| f[*i].abs().total_cmp(&f[*j].abs()))
            .unwrap_or(2);
        self.faces[2 * a + usize::from(f[a] > 0.0)] += 1;
    }
    pub(super) fn merge(&mut self, o: &ViewStat) {
        self.n += o.n;
        self.weight += o.weight;
        self.sum_sq += o.sum_sq;
        for f in 0..6 {
            self.faces[f] += o.faces[f];
        }
    }
}
/// Freezes parameter `m` of effect `e`: heights, depths and strains at zero (a strain at the
/// mean of the effect's determined strains: the part is taken to shrink isotropically where
/// the scan cannot tell), break-point parameters where they are.
pub(super) fn freeze(eng: &mut Engine, e: usize, m: usize) -> Result<(), FitError> {
    let inst = &eng.effects[e];
    let spec = inst.effect().params()[m];
    let mut p = inst.params().to_vec();
    match spec.kind {
        ParamKind::Amplitude => p[m] = inst.effect().frozen_amplitude(&p, m),
        ParamKind::Strain => {
            let others: Vec<f64> = (0..p.len())
                .filter(|i| *i != m && eng.free[e][*i])
                .map(|i| p[i])
                .collect();
            p[m] = if others.is_empty() {
                0.0
            } else {
                others.iter().sum::<f64>() / others.len() as f64
            };
        }
        _ => {}
    }
    eng.effects[e] = inst.with_params(p)?;
    eng.free[e][m] = false;
    Ok(())
}

/// Which of the six faces of `region` (−X, +X, −Y, +Y, −Z, +Z, CAD frame) could be scanned:
/// not those of whose 7 × 7 probe grid four fifths lie inside the solid, more than 0.5 mm
/// deep (the rest: the rim, where the face meets the part's surface). A region's face inside
/// the part (a tower's down skin on the bar it stands on) is no face a scan could see, so a
/// reason must not ask for it.
fn region_faces(eng: &Engine, region: &crate::geometry::Cuboid) -> [bool; 6] {
    const N: usize = 7;
    let mut out = [false; 6];
    for (f, has) in out.iter_mut().enumerate() {
        let (a, low) = (f / 2, f % 2 == 0);
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let at = |k: usize, i: usize| {
            let t = (k as f64 + 0.5) / N as f64;
            region.min[i] + t * (region.max[i] - region.min[i])
        };
        let outside = (0..N * N).filter(|k| {
            let mut p = crate::geometry::Point3::origin();
            p[a] = if low { region.min[a] } else { region.max[a] };
            p[b] = at(k / N, b);
            p[c] = at(k % N, c);
            let d = eng.target.closest(&p).signed_distance;
            d.is_nan() || d >= -0.5
        });
        *has = 5 * outside.count() >= N * N;
    }
    out
}

/// The faces of effect `e`'s own region (1 mm around it) that a scan could see and the
/// correspondences `cs` barely touch (under 0.2 % of the region's points): a region whose
/// telling faces were not scanned is named so even where the rest of the part was.
fn unseen_faces(eng: &Engine, cs: &CorrSet, e: usize) -> Vec<&'static str> {
    let inst = &eng.effects[e];
    let near = inst.region().grown(1.0);
    let mut faces = [0usize; 6];
    for c in cs.corr.iter().filter(|c| near.contains(&c.foot)) {
        let n = c.face_normal;
        let a = (0..3)
            .max_by(|i, j| n[*i].abs().total_cmp(&n[*j].abs()))
            .unwrap_or(2);
        faces[2 * a + usize::from(n[a] > 0.0)] += 1;
    }
    let names = [
        "−X end face",
        "+X end face",
        "−Y side face",
        "+Y side face",
        "down skin (−Z)",
        "top face (+Z)",
    ];
    let total: usize = faces.iter().sum();
    let present = region_faces(eng, inst.region());
    faces
        .iter()
        .zip(names)
        .zip(present)
        .filter(|((n, _), has)| *has && (**n as f64) < 0.002 * total as f64)
        .map(|((_, s), _)| s)
        .collect()
}

/// "; the scan did not see the down skin (−Z)" for the faces of [`unseen_faces`], or "".
pub(super) fn seen_faces_clause(eng: &Engine, cs: &CorrSet, e: usize) -> String {
    let unseen = unseen_faces(eng, cs, e);
    if unseen.is_empty() {
        String::new()
    } else {
        format!("; the scan did not see the {}", unseen.join(", "))
    }
}

/// Why parameter `m` of effect `e` is not determined, with advice.
fn null_reason(
    eng: &Engine,
    cs: &CorrSet,
    e: usize,
    m: usize,
    se: f64,
    support: Option<usize>,
    min_support: usize,
) -> String {
    let inst = &eng.effects[e];
    let spec = inst.effect().params()[m];
    let unseen = unseen_faces(eng, cs, e);
    let what = match support {
        Some(n) if n < min_support => format!(
            "{}.{} is not determined by the scan (only {n} points see it, fewer than {min_support})",
            inst.effect().name(),
            spec.name
        ),
        _ => format!(
            "{}.{} is not determined by the scan (standard error {:.3e} {} exceeds {} {})",
            inst.effect().name(),
            spec.name,
            se,
            spec.unit,
            undetermined_threshold(spec.kind),
            spec.unit
        ),
    };
    let amp_zero = matches!(
        spec.kind,
        ParamKind::Breakpoint | ParamKind::BreakpointRatio
    );
    if !unseen.is_empty() {
        let flip = if unseen.iter().any(|s| s.contains("down skin"))
            || unseen.iter().any(|s| s.contains("top"))
        {
            "; scan the other side too (the part turned upside down) and pass it as a second --scan"
        } else {
            "; scan the unseen faces as another view (--scan)"
        };
        let extra = if spec.kind == ParamKind::Strain {
            " (it was taken equal to the mean of the determined shrinkages for the registration)"
        } else {
            ""
        };
        format!(
            "{what}: the scan did not see the {}{flip}{extra}",
            unseen.join(", ")
        )
    } else if amp_zero {
        format!("{what}: the effect's height is indistinguishable from zero, so where it starts cannot be told")
    } else {
        format!("{what}: its influence on the scanned surfaces cannot be told from the part's pose or the other parameters")
    }
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use super::*;
    use crate::geometry::Isometry3;

    /// A bar scanned from above (no down skin): the down-skin curl `h1` is frozen at zero
    /// with a reason that names the unseen face; `d` and `h2` stay free and right.
    #[test]
    fn a_parameter_of_an_unseen_face_is_frozen_with_the_reason() {
        let c = bar();
        let truth = [25.0, 0.4, 0.25];
        let pts = face_points(
            &c,
            &[0, 1, 2, 3, 5],
            0.5,
            &[instance("curling", &c, &truth)],
            0.005,
            6,
        );
        let start = instance("curling", &c, &[25.0, 0.3, 0.3]);
        let mut eng = engine(&c, vec![start], pts, Isometry3::identity());
        eng.run(10, 1e-5).unwrap();
        let s = settle(&mut eng, 2, 0.1, None).unwrap();
        assert_eq!(eng.free, vec![vec![true, false, true]]);
        assert_eq!(eng.effects[0].params()[1], 0.0);
        let why = s.reasons[0][1].as_deref().unwrap();
        assert!(why.contains("curling.h1 is not determined"), "{why}");
        assert!(why.contains("down skin (−Z)"), "{why}");
        assert!(s.reasons[0][0].is_none() && s.reasons[0][2].is_none());
        assert!((eng.effects[0].params()[2] - truth[2]).abs() < 5e-3);
        // one free effect parameter more than frozen: the layout has 6 pose slots + 2
        assert_eq!(s.layout.len(), 8);
        assert_eq!(s.view_stats.len(), 1);
        assert_eq!(s.view_stats[0].faces[4], 0);
    }

    /// A strain is frozen at the mean of the effect's free strains, an amplitude at the
    /// effect's frozen value (trapezoid `b`: a millionth of `h`).
    #[test]
    fn frozen_values() {
        let c = bar();
        let mut eng = engine(
            &c,
            vec![
                instance("shrinkage", &c, &[0.003, 0.005, 0.0]),
                instance("trapezoid", &c, &[0.3, 5.0]),
            ],
            vec![],
            Isometry3::identity(),
        );
        freeze(&mut eng, 0, 2).unwrap();
        assert_eq!(eng.effects[0].params(), &[0.003, 0.005, 0.004]);
        freeze(&mut eng, 1, 0).unwrap();
        assert_eq!(eng.effects[1].params(), &[1e-6 * 5.0, 5.0]);
        assert_eq!(eng.free, vec![vec![true, true, false], vec![false, true]]);
    }

    /// The faces of a region a scan could see: all of the part's own box; none of a cuboid
    /// deep inside it; of a cuboid in the bar's upper −X half, those on the bar's surface
    /// (−X, ±Y, +Z) but not those inside it (+X at x = 40, −Z at z = 4).
    #[test]
    fn region_faces_inside_the_part_are_not_faces() {
        let c = bar();
        let eng = engine(&c, vec![], vec![], Isometry3::identity());
        assert_eq!(region_faces(&eng, &c), [true; 6]);
        let inner = crate::geometry::Cuboid::new([10.0, 5.0, 2.0], [80.0, 15.0, 6.0]).unwrap();
        assert_eq!(region_faces(&eng, &inner), [false; 6]);
        let upper = crate::geometry::Cuboid::new([0.0, 0.0, 4.0], [40.0, 20.0, 8.0]).unwrap();
        assert_eq!(
            region_faces(&eng, &upper),
            [true, false, true, true, false, true]
        );
        // a region reaching beyond the part: its faces are outside, so scannable
        assert_eq!(region_faces(&eng, &c.grown(3.0)), [true; 6]);
    }

    #[test]
    fn reasons_merge_keeping_the_first() {
        let a = vec![vec![Some("a".to_string()), None, None]];
        let b = vec![vec![Some("b".to_string()), Some("c".to_string()), None]];
        assert_eq!(
            merge_reasons(a, b),
            vec![vec![Some("a".to_string()), Some("c".to_string()), None]]
        );
    }
}
