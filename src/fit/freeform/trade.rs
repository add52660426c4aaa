//! What two views cannot tell (issue 21): the net's directions that the views' separate rigid
//! motions, with the effects, mimic over the points seen (CAD frame, mm).
//!
//! A part scanned top and bottom in two free poses shows each skin to one view only. A field
//! that turns one skin against the other (an S-bend's antisymmetric part) is then described
//! as well by the views' relative pose and the curl's two skin heights as by the net, and the
//! split the fit makes between them is not the data's. **The check**, after the net, with two
//! or more views: in the space the net is fitted in (after its constraint, `Z`), the
//! generalised symmetric eigenproblem `M' v = μ M v`, with `M` the net's design over the
//! points (as the net's fit weights them) profiled off *one* rigid motion of the whole part
//! and every effect parameter, and `M'` profiled off *every view's own* rigid motion and every
//! effect parameter. `√μ` is the share of a direction's prediction that the views' separate
//! motions leave unexplained beyond what one motion and the effects already explain; below
//! [`TRADE_SHARE`] the direction is *traded*. With one view `M' = M` (no check is made); with
//! views whose seen surfaces link the skins (one of them all round) no direction is traded.
//!
//! **Figures** (`tests/two_views.rs`, the curled tensile bar, `--nocapture` prints them):
//! two table views, upright and upside down: the S-bend (seed 1302) has 2 directions below
//! the threshold (smallest 0.012, on −Z and +Z), the pure curl (seed 1304) 2 (0.0144, 0.0159;
//! the next 0.127); an all-round view with an upright one (seed 1306): smallest 0.819. The
//! threshold 0.07 lies between 0.016 and 0.127.
//!
//! **What is marked.** The trade is a property of the coverage: every fit of two free views
//! of the bar, top and bottom, has it, and the fit file says so (`freeform.views_trade`, with
//! where the traded directions lie, per face, and the face sets that, seen by every view,
//! would remove it: each candidate face's nominal samples added to each view's design at the
//! views' mean density and the shares recomputed). Whether a parameter is `null` depends on
//! what the net holds there: the traded directions are *weakly* told (shares of 0.02–5 %),
//! not untold, so the net's fitted component in them ([`Trade::net_rms_mm`]) is the data's
//! evidence of a field there. Where it is at the noise floor ([`trade_holds`]: the pure curl,
//! under 10⁻⁵ mm), the data say there is nothing to split, the effects determined without those
//! directions stand, and nothing is nulled. Where it is not (the S-bend, 0.03 mm), the split
//! of that field between the net, the views' relative pose and the effects is the fit's, not
//! the scan's: each effect parameter whose column the poses, the other free parameters and
//! the traded directions leave less than [`PARAM_TRADE_SHARE`] unexplained (the gram of
//! [`Trade::gram`], [`column_shares`]), while the poses and the other parameters alone leave
//! more, is `null` with the reason (the curl's h2 on the S-bend, 0.2107 for 0.2). The compensation refuses such a net (`freeform.views_trade.determined:
//! false`) unless it is dropped (`--drop freeform`; the null parameters then stay
//! uncompensated, as every null does).

use nalgebra::{DMatrix, DVector};

use super::normal_equations::{accumulate, profile, NormalEquations, Nuisance};
use super::Surface;
use crate::fit::lack_of_fit::cells::FACE_NAMES;
use crate::fit::lack_of_fit::noise::face_of;
use crate::fit::lack_of_fit::ResidualPoint;
use crate::geometry::ffd::Ffd;

/// The share (RMS, over the points seen, as the net's fit weights them) of a net direction's
/// prediction that the views' rigid motions and the effects must leave unexplained for the
/// direction to count as told apart from them.
pub const TRADE_SHARE: f64 = 0.07;

/// Directions of the net the points inform less than this, relative to the best informed,
/// are left out of the comparison (no data, no trade: the penalty alone holds them).
pub const INFORMED: f64 = 1e-8;

/// The share of an effect parameter's column that the other free parameters, the views'
/// poses and the traded net directions must leave unexplained for it to stay determined.
pub const PARAM_TRADE_SHARE: f64 = 0.05;

/// The face sets tried as seen by every view, in the order the advice lists them.
const CANDIDATES: [&[usize]; 9] = [
    &[0, 1],
    &[2, 3],
    &[4, 5],
    &[0],
    &[1],
    &[2],
    &[3],
    &[4],
    &[5],
];

/// What the check found for one net.
#[derive(Clone, Debug)]
pub struct Trade {
    /// Views of the fit.
    pub views: usize,
    /// The smallest unexplained shares of the net's directions, ascending (at most 8).
    pub shares: Vec<f64>,
    /// How many directions fall below [`TRADE_SHARE`].
    pub traded: usize,
    /// RMS of the fitted net's prediction in the traded directions over the seen surface (by
    /// area), mm, and per face direction (−X, +X, −Y, +Y, −Z, +Z; `None`: not seen).
    pub net_rms_mm: f64,
    pub net_by_face_mm: [Option<f64>; 6],
    /// RMS per face of the traded directions themselves (each scaled to unit RMS over the
    /// seen surface, their squares summed): where the trade lies.
    pub where_by_face: [Option<f64>; 6],
    /// Face sets that, seen by every view, remove the trade (each as face indices).
    pub linking: Vec<Vec<usize>>,
    /// Set by the fit: whether the net holds something in the traded directions
    /// ([`trade_holds`]), and the sentence that says what the views cannot tell.
    pub holds: bool,
    pub sentence: String,
    /// The net's coefficient vectors of the traded directions (columns).
    pub basis: DMatrix<f64>,
    /// The fitted net's part in the traded directions, as net coefficients (3 per control
    /// point, x y z): the field the fit split between the net and the views' poses.
    pub fitted: DVector<f64>,
    /// Gram matrix (weighted, over the points) of the nuisance columns (6 per view, then every
    /// effect parameter) followed by the traded directions.
    pub gram: DMatrix<f64>,
}

/// Everything the check needs from the net's fit.
pub(super) struct Input<'a> {
    pub(super) net: &'a Ffd,
    pub(super) weights: &'a [f64],
    pub(super) ne: &'a NormalEquations,
    pub(super) z: &'a DMatrix<f64>,
    pub(super) nuisance: &'a Nuisance<'a>,
    pub(super) surface: &'a Surface,
    pub(super) seen: &'a [bool],
    pub(super) coefficients: &'a DVector<f64>,
}

/// The unexplained shares of the directions of `M`'s space: `M' v = μ M v` on the span of
/// the eigenvectors of `M` above [`INFORMED`] of the largest; shares `√μ` ascending and the
/// directions (columns, `M`-orthonormal). `M'` must be `M` less a positive semi-definite part.
pub fn generalised_shares(m: &DMatrix<f64>, mp: &DMatrix<f64>) -> (Vec<f64>, DMatrix<f64>) {
    let eig = nalgebra::SymmetricEigen::new(sym(m));
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..eig.eigenvalues.len())
        .filter(|&i| eig.eigenvalues[i] > INFORMED * top && top > 0.0)
        .collect();
    let w = DMatrix::from_fn(m.nrows(), keep.len(), |r, c| {
        eig.eigenvectors[(r, keep[c])] / eig.eigenvalues[keep[c]].sqrt()
    });
    let s = sym(&(w.transpose() * mp * &w));
    let e2 = nalgebra::SymmetricEigen::new(s);
    let mut order: Vec<usize> = (0..e2.eigenvalues.len()).collect();
    order.sort_by(|a, b| e2.eigenvalues[*a].total_cmp(&e2.eigenvalues[*b]));
    let shares = order
        .iter()
        .map(|&i| e2.eigenvalues[i].clamp(0.0, 1.0).sqrt())
        .collect();
    let v = DMatrix::from_fn(e2.eigenvalues.len(), order.len(), |r, c| {
        e2.eigenvectors[(r, order[c])]
    });
    (shares, w * v)
}

fn sym(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// The check on one net's fit (two or more views).
pub(super) fn assess(inp: &Input) -> Trade {
    let z = inp.z;
    let (m, mp) = metrics(inp.ne, z, inp.nuisance.n_views);
    let (shares, dirs) = generalised_shares(&m, &mp);
    let traded = shares.iter().filter(|s| **s < TRADE_SHARE).count();
    let basis = z * dirs.columns(0, traded);
    // the fitted net's part in the traded directions (M-orthogonal projection)
    let y = z.transpose() * inp.coefficients;
    let coef = dirs.columns(0, traded).transpose() * &m * &y;
    let fitted = &basis * coef;
    let faces = face_sums(inp);
    let area: Vec<f64> = faces.iter().map(|f| f.1).collect();
    let total_area: f64 = area.iter().sum();
    let quad = |c: &DVector<f64>, f: usize| c.dot(&(&faces[f].0 * c));
    let net_by_face_mm = std::array::from_fn(|f| {
        (area[f] > 0.0).then(|| (quad(&fitted, f).max(0.0) / area[f]).sqrt())
    });
    let net_rms_mm =
        ((0..6).map(|f| quad(&fitted, f)).sum::<f64>().max(0.0) / total_area.max(1e-300)).sqrt();
    let mut where_sq = [0.0; 6];
    for k in 0..traded {
        let c = basis.column(k).into_owned();
        let tot: f64 = (0..6).map(|f| quad(&c, f)).sum::<f64>().max(1e-300);
        for (f, w) in where_sq.iter_mut().enumerate() {
            *w += quad(&c, f).max(0.0) / tot * total_area / area[f].max(1e-300);
        }
    }
    let where_by_face = std::array::from_fn(|f| (area[f] > 0.0).then(|| where_sq[f].sqrt()));
    let linking = if traded > 0 {
        linking_faces(inp)
    } else {
        vec![]
    };
    tracing::debug!(shares = ?&shares[..12.min(shares.len())], traded, net_rms_mm, ?linking, "views' trade with the net");
    Trade {
        views: inp.nuisance.n_views,
        shares: shares.iter().take(8).copied().collect(),
        traded,
        net_rms_mm,
        net_by_face_mm,
        where_by_face,
        linking,
        holds: false,
        sentence: String::new(),
        gram: gram(inp.ne, &basis),
        basis,
        fitted,
    }
}

/// The two sides of the eigenproblem in `z`'s span: the net's design profiled off one rigid
/// motion of the whole part and the effects (`M`), and profiled off every view's own rigid
/// motion and the effects (`M'`).
fn metrics(ne: &NormalEquations, z: &DMatrix<f64>, n_views: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let (kc, _, _) = profile(&common(ne, n_views));
    let (kp, _, _) = profile(ne);
    (z.transpose() * kc * z, z.transpose() * kp * z)
}

/// The sums with the views' rigid columns replaced by one rigid motion of the whole part
/// (each of its 6 columns the sum of the views' columns of that motion, about the same pivot).
fn common(ne: &NormalEquations, n_views: usize) -> NormalEquations {
    let p = ne.g.nrows();
    let pc = p - 6 * (n_views - 1);
    let t = DMatrix::from_fn(p, pc, |r, c| {
        let to = if r < 6 * n_views {
            r % 6
        } else {
            r - 6 * (n_views - 1)
        };
        if to == c {
            1.0
        } else {
            0.0
        }
    });
    NormalEquations {
        c: &ne.c * &t,
        g: t.transpose() * &ne.g * &t,
        gr: t.transpose() * &ne.gr,
        ..ne.clone()
    }
}

/// `[[GᵀWG, GᵀWA B], [BᵀAᵀWG, BᵀAᵀWA B]]` for the traded directions `B`.
fn gram(ne: &NormalEquations, basis: &DMatrix<f64>) -> DMatrix<f64> {
    let (p, t) = (ne.g.nrows(), basis.ncols());
    let cb = basis.transpose() * &ne.c;
    let bb = basis.transpose() * &ne.k * basis;
    DMatrix::from_fn(p + t, p + t, |r, c| match (r < p, c < p) {
        (true, true) => ne.g[(r, c)],
        (false, true) => cb[(r - p, c)],
        (true, false) => cb[(c - p, r)],
        (false, false) => bb[(r - p, c - p)],
    })
}

/// Per face direction: the net's design `AᵀSA` over the seen surface samples on it (by
/// area) and their area.
fn face_sums(inp: &Input) -> Vec<(DMatrix<f64>, f64)> {
    let none = Nuisance {
        effects: &[],
        n_views: 1,
        pivot: inp.nuisance.pivot,
    };
    (0..6)
        .map(|f| {
            let w = face_weights(inp.surface, f, inp.seen, 1.0);
            let ne = accumulate(inp.net, &inp.surface.points, &vec![0.0; w.len()], &w, &none);
            let area = w.iter().sum();
            (ne.k, area)
        })
        .collect()
}

/// The surface samples' weights on face direction `f`: `scale` times their area where
/// `seen` (all where `seen` is empty), else 0.
fn face_weights(surface: &Surface, f: usize, seen: &[bool], scale: f64) -> Vec<f64> {
    surface
        .points
        .iter()
        .zip(&surface.areas)
        .enumerate()
        .map(|(i, (p, a))| {
            let on = face_of(&p.face_normal) == f && seen.get(i).copied().unwrap_or(true);
            if on {
                scale * a
            } else {
                0.0
            }
        })
        .collect()
}

/// The candidate face sets that, seen by every view at the views' mean density of points
/// (their weight per mm² of the surface they saw), leave no direction below [`TRADE_SHARE`]:
/// the faces' nominal samples are added to each view's design and the shares recomputed.
fn linking_faces(inp: &Input) -> Vec<Vec<usize>> {
    let n_views = inp.nuisance.n_views;
    let seen_area: f64 = (inp.surface.areas.iter().zip(inp.seen))
        .filter(|(_, s)| **s)
        .map(|(a, _)| a)
        .sum();
    let weight: f64 = inp.weights.iter().sum();
    let density = weight / seen_area.max(1e-300) / n_views as f64;
    // per face and view, the sums of the face's samples as that view's points
    let per: Vec<Vec<NormalEquations>> = (0..6)
        .map(|f| {
            let w = face_weights(inp.surface, f, &[], density);
            let zeros = vec![0.0; w.len()];
            (0..n_views)
                .map(|v| {
                    let pts: Vec<ResidualPoint> = (inp.surface.points.iter())
                        .map(|p| ResidualPoint {
                            view: v as u32,
                            ..*p
                        })
                        .collect();
                    accumulate(inp.net, &pts, &zeros, &w, inp.nuisance)
                })
                .collect()
        })
        .collect();
    CANDIDATES
        .iter()
        .filter(|set| {
            let mut ne = inp.ne.clone();
            for &f in set.iter() {
                for add in &per[f] {
                    ne.k += &add.k;
                    ne.c += &add.c;
                    ne.g += &add.g;
                }
            }
            let (m, mp) = metrics(&ne, inp.z, n_views);
            let (shares, _) = generalised_shares(&m, &mp);
            let low = shares.first().copied().unwrap_or(1.0);
            tracing::debug!(faces = ?set.iter().map(|f| FACE_NAMES[*f]).collect::<Vec<_>>(), smallest_share = low, "views' trade with the faces seen by every view");
            low >= TRADE_SHARE
        })
        .map(|s| s.to_vec())
        .collect()
}

/// Per nuisance column `i` of `gram` (the first `p` are the nuisance, the rest the traded
/// directions) listed in `cols`: the share of it that the other columns of `cols` leave
/// unexplained, `√(1 − g_iOᵀ G_OO⁺ g_iO / g_ii)` (on the correlation scale, eigenvalues below
/// 10⁻¹² dropped).
pub fn column_shares(gram: &DMatrix<f64>, cols: &[usize]) -> Vec<f64> {
    let d: Vec<f64> = cols
        .iter()
        .map(|&i| gram[(i, i)].max(1e-300).sqrt())
        .collect();
    let n = cols.len();
    let corr = DMatrix::from_fn(n, n, |r, c| gram[(cols[r], cols[c])] / (d[r] * d[c]));
    (0..n)
        .map(|i| {
            let others: Vec<usize> = (0..n).filter(|o| *o != i).collect();
            let k = others.len();
            let a = DMatrix::from_fn(k, k, |r, c| corr[(others[r], others[c])]);
            let b = DVector::from_fn(k, |r, _| corr[(others[r], i)]);
            let eig = nalgebra::SymmetricEigen::new(a);
            let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
            let proj = eig.eigenvectors.transpose() * &b;
            let explained: f64 = (0..k)
                .filter(|&j| eig.eigenvalues[j] > 1e-12 * top)
                .map(|j| proj[j] * proj[j] / eig.eigenvalues[j])
                .sum();
            (1.0 - explained).clamp(0.0, 1.0).sqrt()
        })
        .collect()
}

/// Below this RMS (mm, or a quarter of the fit's σ̂ where that is larger: the lack-of-fit
/// test's floor) the net holds nothing in the directions the views trade with it.
pub const TRADE_FLOOR: f64 = 0.005;

/// Whether the net holds something in the traded directions (above [`TRADE_FLOOR`]).
pub fn trade_holds(trade: &Trade, sigma: f64) -> bool {
    trade.traded > 0 && trade.net_rms_mm > TRADE_FLOOR.max(0.25 * sigma)
}

/// The faces `set` by name ("the ends (−x, +x)").
fn face_set(set: &[usize]) -> String {
    const NAMES: [&str; 6] = ["−x", "+x", "−y", "+y", "−z", "+z"];
    let names: Vec<&str> = set.iter().map(|f| NAMES[*f]).collect();
    let what = match set {
        [0, 1] => "the ends ",
        [2, 3] => "the sides ",
        [4, 5] => "the top and the bottom ",
        _ => "",
    };
    format!("{what}({})", names.join(", "))
}

/// The advice of a trade: the face sets seen by every view that remove it, or one view that
/// sees the skins together.
pub fn trade_advice(trade: &Trade) -> String {
    let all_round = "one view that sees the top and the bottom together (all round)";
    if trade.linking.is_empty() {
        format!(
            "no face of the part's box seen by every view removes it: scan the part in {all_round}"
        )
    } else {
        let sets: Vec<String> = trade.linking.iter().map(|s| face_set(s)).collect();
        format!(
            "scan {} in every view, or the part in {all_round}",
            sets.join(" or ")
        )
    }
}

/// Where the traded directions lie: the faces on which they are at least half their RMS.
pub fn trade_faces(trade: &Trade) -> Vec<&'static str> {
    const NAMES: [&str; 6] = ["−X", "+X", "−Y", "+Y", "−Z", "+Z"];
    (0..6)
        .filter(|f| trade.where_by_face[*f].is_some_and(|w| w >= 0.5))
        .map(|f| NAMES[f])
        .collect()
}

impl Trade {
    /// The fit file's `freeform.views_trade` (INTERFACE.md).
    pub fn record(&self) -> serde_json::Value {
        let by_face = |v: &[Option<f64>; 6]| -> serde_json::Map<String, serde_json::Value> {
            (0..6)
                .map(|f| (FACE_NAMES[f].to_string(), serde_json::json!(v[f])))
                .collect()
        };
        const NAMES: [&str; 6] = ["-x", "+x", "-y", "+y", "-z", "+z"];
        serde_json::json!({
            "method": "generalised eigenproblem of the net's design over the points (the net's weights) against its profile off every view's 6 rigid directions and every effect parameter's; a direction is traded when the share of its prediction they leave unexplained is below the threshold",
            "views": self.views,
            "threshold": TRADE_SHARE,
            "smallest_shares": self.shares,
            "traded": self.traded,
            "faces": trade_faces(self),
            "where_by_face": by_face(&self.where_by_face),
            "net_rms_mm": self.net_rms_mm,
            "net_by_face_mm": by_face(&self.net_by_face_mm),
            "linking_faces": self.linking.iter().map(|s| s.iter().map(|f| NAMES[*f]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "determined": !self.holds,
            "reason": self.sentence,
        })
    }
}
