//! The state of the joint fit and what is measured at it (CAD frame, mm): the poses of the
//! views, the effect instances and which of their parameters are free; the correspondences
//! of the points within a gate ([`Engine::correspondences`]) and the robust cost at the
//! current state. The stages move this state: [`super::solve`] by outer iterations,
//! [`super::observe`] by freezing parameters.
//!
//! Points may carry weights (a scanned mesh's area weights, mean 1): each correspondence
//! keeps its point's weight, the robust scale σ̂ is the weighted median of |r| and the robust
//! cost a weighted mean. Unweighted views weigh 1 everywhere, which leaves every sum as it
//! was bit for bit (a product with 1 and a sum of ones are exact).

use nalgebra::DVector;
use rayon::prelude::*;

use super::model::{self, apply, Corr, Layout};
use crate::geometry::distance::MeshDistance;
use crate::geometry::edges;
use crate::geometry::ffd::DisplacementField;
use crate::geometry::{Cuboid, Isometry3, Point3, Vector3};
use crate::io::PointWeights;
use crate::model::effects::EffectInstance;

/// What one chunk of points gives: correspondences, their `[|r|, gap, edge distance]`, and
/// `[gap, weight]` of the points at a sharp edge.
type Found = (Vec<Corr>, Vec<[f64; 3]>, Vec<[f64; 2]>);

#[derive(Clone)]
pub(super) struct Engine<'a> {
    pub(super) target: &'a MeshDistance,
    pub(super) edges: &'a edges::SharpEdges,
    /// Points whose foot lies closer than this to a sharp edge are left out (mm).
    pub(super) edge_margin: f64,
    pub(super) pivot: Point3,
    pub(super) radius: f64,
    pub(super) views: Vec<Vec<Point3>>,
    /// The weights of each view's points (`None`: all 1), aligned with `views`; missing
    /// entries are `None`.
    pub(super) weights: Vec<Option<PointWeights>>,
    pub(super) poses: Vec<Isometry3>,
    pub(super) effects: Vec<EffectInstance>,
    pub(super) free: Vec<Vec<bool>>,
    pub(super) huber_k: f64,
}

/// Correspondences and the robust scale at the current state: the points within `gate` mm
/// whose foot lies at least `margin` mm from a sharp edge. Each keeps its |r|, its gap (the
/// pulled-back point's distance to its foot) and its foot's distance to the nearest sharp
/// edge, so that the set can be narrowed to a smaller gate or a wider margin
/// ([`CorrSet::restrict`]) without another pass over the points.
pub(super) struct CorrSet {
    pub(super) corr: Vec<Corr>,
    pub(super) sigma: f64,
    pub(super) n_points: Vec<usize>,
    /// Whether any view's points carry weights.
    pub(super) weighted: bool,
    /// The total weight of each view's points (its point count when unweighted).
    pub(super) w_points: Vec<f64>,
    /// Points left out because their foot lies at a sharp edge.
    pub(super) edge_excluded: usize,
    /// |r| of each correspondence at the state it was found at (mm).
    pub(super) abs_r: Vec<f64>,
    gap: Vec<f64>,
    edge: Vec<f64>,
    /// The gaps and weights of the points left out at a sharp edge.
    edge_gaps: Vec<[f64; 2]>,
    pub(super) gate: f64,
    pub(super) margin: f64,
}

impl CorrSet {
    /// Whether narrowing this set gives the correspondences within `gate` at `margin`.
    pub(super) fn covers(&self, gate: f64, margin: f64) -> bool {
        gate <= self.gate && margin >= self.margin
    }

    /// Narrowed to `gate` and `margin` ([`Self::covers`] must hold), σ̂ recomputed: the set
    /// a pass at that gate and margin would find, in the same order.
    pub(super) fn restrict(&mut self, gate: f64, margin: f64) {
        debug_assert!(self.covers(gate, margin));
        if gate == self.gate && margin == self.margin {
            return;
        }
        let mut keep = 0;
        for i in 0..self.corr.len() {
            if self.gap[i] > gate {
                continue;
            }
            if self.edge[i] < margin {
                self.edge_gaps.push([self.gap[i], self.corr[i].weight]);
                continue;
            }
            self.corr[keep] = self.corr[i];
            self.abs_r[keep] = self.abs_r[i];
            self.gap[keep] = self.gap[i];
            self.edge[keep] = self.edge[i];
            keep += 1;
        }
        self.corr.truncate(keep);
        self.abs_r.truncate(keep);
        self.gap.truncate(keep);
        self.edge.truncate(keep);
        self.edge_gaps.retain(|g| g[0] <= gate);
        self.edge_excluded = self.edge_gaps.len();
        self.sigma = self.scale();
        self.gate = gate;
        self.margin = margin;
    }

    /// The robust cost per point of the state this set was found at, as the set narrowed
    /// to `gate` and `margin` counts it: Huber's `ρ_k(|r|)` summed over the correspondences,
    /// every other point that is not at a sharp edge counted as at the gate, over the points
    /// not at a sharp edge (each point with its weight). Sums run in the points' order (the
    /// same for any thread count).
    pub(super) fn robust_cost(&self, gate: f64, margin: f64, k: f64) -> f64 {
        debug_assert!(self.covers(gate, margin));
        let (mut total, mut matched) = (0.0, 0.0);
        let mut at_edge: f64 = (self.edge_gaps.iter())
            .filter(|g| g[0] <= gate)
            .map(|g| g[1])
            .sum();
        for i in 0..self.corr.len() {
            let w = self.corr[i].weight;
            if self.gap[i] > gate {
                continue;
            }
            if self.edge[i] < margin {
                at_edge += w;
                continue;
            }
            total += w * model::huber(self.abs_r[i], k).0;
            matched += w;
        }
        let n = (self.w_points.iter().sum::<f64>() - at_edge).max(0.0);
        let missing = (n - matched).max(0.0);
        (total + missing * model::huber(gate, k).0) / n.max(1.0)
    }

    /// The robust residual scale of the set: 1.4826 × the median of |r| (weighted, when the
    /// points carry weights), at least 0.1 µm.
    fn scale(&self) -> f64 {
        let m = if self.weighted {
            let w: Vec<f64> = self.corr.iter().map(|c| c.weight).collect();
            weighted_median(&self.abs_r, &w)
        } else {
            median(self.abs_r.clone())
        };
        (1.4826 * m).max(1e-4)
    }
}

/// The weighted median of `values`: the smallest value at which the cumulative weight of the
/// values sorted ascending exceeds half the total. With equal weights it is [`median`]'s
/// value (the element of rank `n / 2`).
pub(super) fn weighted_median(values: &[f64], weights: &[f64]) -> f64 {
    // equal values may come in any order: the value where the cumulative weight passes half
    // is the same
    let mut pairs: Vec<(f64, f64)> = values
        .iter()
        .copied()
        .zip(weights.iter().copied())
        .collect();
    pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let half = 0.5 * weights.iter().sum::<f64>();
    let mut cumulative = 0.0;
    for (v, w) in pairs {
        cumulative += w;
        if cumulative > half {
            return v;
        }
    }
    f64::NAN
}

pub(super) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let k = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *m
}

impl<'a> Engine<'a> {
    /// The state every stage starts from: the effects at their start values, no views yet.
    pub(super) fn new(
        target: &'a MeshDistance,
        edges: &'a edges::SharpEdges,
        bbox: &Cuboid,
        effects: Vec<EffectInstance>,
        huber_k: f64,
    ) -> Engine<'a> {
        Engine {
            target,
            edges,
            edge_margin: 0.3,
            pivot: bbox.center(),
            radius: 0.5 * bbox.diagonal(),
            views: vec![],
            weights: vec![],
            poses: vec![],
            effects,
            free: vec![],
            huber_k,
        }
    }

    /// Every parameter of every effect free (`free = false`: all frozen).
    pub(super) fn all(&self, free: bool) -> Vec<Vec<bool>> {
        self.effects
            .iter()
            .map(|e| vec![free; e.params().len()])
            .collect()
    }
}

impl Engine<'_> {
    pub(super) fn field(&self, p: &Point3) -> (Vector3, nalgebra::Matrix3<f64>) {
        let mut u = Vector3::zeros();
        let mut j = nalgebra::Matrix3::zeros();
        for e in &self.effects {
            if e.applies_at(p) {
                let (ue, je) = e.displacement_and_jacobian(p);
                u += ue;
                j += je;
            }
        }
        (u, j)
    }

    /// Correspondences of every point within `gate` mm (distance from the pulled-back point
    /// to the nominal surface), those at a sharp edge (closer than the engine's edge margin)
    /// left out.
    pub(super) fn correspondences(&self, gate: f64) -> CorrSet {
        self.correspondences_at(gate, self.edge_margin)
    }

    /// [`Self::correspondences`] with the edge margin `margin` (mm).
    pub(super) fn correspondences_at(&self, gate: f64, margin: f64) -> CorrSet {
        let mut set = CorrSet {
            corr: Vec::new(),
            sigma: 0.0,
            n_points: Vec::new(),
            weighted: self.weights.iter().any(Option::is_some),
            w_points: Vec::new(),
            edge_excluded: 0,
            abs_r: Vec::new(),
            gap: Vec::new(),
            edge: Vec::new(),
            edge_gaps: Vec::new(),
            gate,
            margin,
        };
        for (v, pts) in self.views.iter().enumerate() {
            let weights = self.view_weights(v);
            set.n_points.push(pts.len());
            set.w_points.push(match weights {
                Some(w) => w.iter().sum(),
                None => pts.len() as f64,
            });
            // per chunk: the correspondences within the gate with their |r|, gap and edge
            // distance, and the gaps of the points at a sharp edge (chunks concatenated in
            // order)
            let found: Vec<Found> = pts
                .par_chunks(model::CHUNK)
                .enumerate()
                .map(|(k, chunk)| self.match_chunk(v, k * model::CHUNK, chunk, gate, margin))
                .collect();
            let total: usize = found.iter().map(|f| f.0.len()).sum();
            set.corr.reserve(total);
            set.abs_r.reserve(total);
            set.gap.reserve(total);
            set.edge.reserve(total);
            for (cs, rs, at_edge) in found {
                set.corr.extend_from_slice(&cs);
                for [r, g, e] in rs {
                    set.abs_r.push(r);
                    set.gap.push(g);
                    set.edge.push(e);
                }
                set.edge_gaps.extend_from_slice(&at_edge);
            }
        }
        set.edge_excluded = set.edge_gaps.len();
        set.sigma = set.scale();
        set
    }

    /// The weights of view `v`'s points, if it has any.
    pub(super) fn view_weights(&self, v: usize) -> Option<&[f64]> {
        self.weights
            .get(v)
            .and_then(|w| w.as_ref())
            .map(|w| w.weight.as_slice())
    }

    /// The correspondences of one chunk of view `v`'s points (the first at index `first`),
    /// with their |r|, gap and edge distance, and the gaps and weights of those at a sharp
    /// edge.
    fn match_chunk(
        &self,
        v: usize,
        first: usize,
        chunk: &[Point3],
        gate: f64,
        margin: f64,
    ) -> Found {
        let pose = self.poses[v];
        let weights = self.view_weights(v);
        let mut cs = Vec::with_capacity(chunk.len());
        let mut rs = Vec::with_capacity(chunk.len());
        let mut at_edge = Vec::new();
        for (i, p) in chunk.iter().enumerate() {
            let point = first + i;
            let weight = weights.map_or(1.0, |w| w[point]);
            let q = pose * p;
            let pulled = q - self.displacement(&q);
            let c = self.target.closest(&pulled);
            let gap = (pulled - c.point).norm();
            if gap > gate {
                continue;
            }
            let edge = self.edges.distance(&c.point);
            if edge < margin {
                at_edge.push([gap, weight]);
                continue;
            }
            let (u, ju) = self.field(&c.point);
            let normal = model::warped_normal(&c.normal, &ju);
            rs.push([normal.dot(&(q - c.point - u)).abs(), gap, edge]);
            cs.push(Corr {
                view: v as u32,
                point: point as u32,
                weight,
                q,
                foot: c.point,
                normal,
                face_normal: c.normal,
            });
        }
        (cs, rs, at_edge)
    }

    pub(super) fn displacement(&self, p: &Point3) -> Vector3 {
        let mut u = Vector3::zeros();
        for e in &self.effects {
            u += e.displacement(p);
        }
        u
    }

    pub(super) fn layout(&self) -> Layout {
        Layout::new(self.views.len(), &self.effects, &self.free, self.radius)
    }

    /// The robust cost per point at the current state (correspondences included).
    pub(super) fn cost(&self, gate: f64) -> f64 {
        let cs = self.correspondences(gate);
        let layout = self.layout();
        // a fixed Huber threshold so that candidates compare on one scale
        let k = 0.05;
        let applied = apply(&layout, &self.effects, &DVector::zeros(layout.len()))
            .expect("zero step is feasible");
        let total: f64 = cs
            .corr
            .par_chunks(model::CHUNK)
            .map(|chunk| {
                let mut rates = Vec::new();
                let mut row = Vec::new();
                chunk
                    .iter()
                    .map(|c| {
                        let r = model::residual_row(
                            c,
                            &applied,
                            &layout,
                            &self.pivot,
                            &mut rates,
                            &mut row,
                        );
                        c.weight * model::huber(r, k).0
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<_>>()
            .iter()
            .sum();
        // points beyond the gate count as at the gate; points at sharp edges do not count
        // (each with its weight)
        let at_edge: f64 = cs.edge_gaps.iter().map(|g| g[1]).sum();
        let n = (cs.w_points.iter().sum::<f64>() - at_edge).max(0.0);
        let matched: f64 = cs.corr.iter().map(|c| c.weight).sum();
        let missing = (n - matched).max(0.0);
        // the cost of every start and candidate combination: a trace event, the finest detail
        tracing::trace!(
            n,
            matched = cs.corr.len(),
            missing,
            edge = cs.edge_excluded,
            sigma = cs.sigma,
            effects = ?self
                .effects
                .iter()
                .map(|e| e.params().to_vec())
                .collect::<Vec<_>>(),
            "cost"
        );
        (total + missing * (k * gate - 0.5 * k * k)) / n.max(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::testkit::{bar, engine, face_points, instance};
    use crate::geometry::{Isometry3, Point3, Vector3};

    /// Points 0.1 mm above the top face, none elsewhere: within a 0.5 mm gate every one away
    /// from the sharp edges corresponds, with |r| = 0.1 mm (σ̂ = 1.4826 · 0.1); within a
    /// 0.05 mm gate none does.
    #[test]
    fn correspondences_within_the_gate() {
        let c = bar();
        let pts: Vec<Point3> = face_points(&c, &[5], 0.5, &[], 0.0, 1)
            .into_iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 0.1))
            .collect();
        let n = pts.len();
        let eng = engine(
            &c,
            vec![instance("curling", &c, &[27.0, 0.0, 0.0])],
            pts.clone(),
            Isometry3::identity(),
        );
        let cs = eng.correspondences(0.5);
        // brute force: the feet closer than the edge margin (0.3 mm) to an edge are left out
        let at_edge = pts
            .iter()
            .filter(|p| p.x < 0.3 || p.x > 94.7 || p.y < 0.3 || p.y > 19.7)
            .count();
        assert_eq!(cs.edge_excluded, at_edge);
        assert_eq!(cs.corr.len(), n - at_edge);
        assert_eq!(cs.n_points, vec![n]);
        for k in &cs.corr {
            assert!((k.q.z - k.foot.z - 0.1).abs() < 1e-12);
            assert!((k.normal - Vector3::z()).norm() < 1e-12);
        }
        assert!((cs.sigma - 1.4826 * 0.1).abs() < 1e-9, "{}", cs.sigma);
        assert!(eng.correspondences(0.05).corr.is_empty());
    }

    /// Points beyond the gate count as at the gate: with every point 1 mm off and a 0.5 mm
    /// gate, the cost per point is Huber's `k·gate − k²/2` at k = 0.05 mm.
    #[test]
    fn cost_counts_missing_points_at_the_gate() {
        let c = bar();
        let pts: Vec<Point3> = face_points(&c, &[5], 1.0, &[], 0.0, 2)
            .into_iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 1.0))
            .collect();
        let eng = engine(
            &c,
            vec![instance("shrinkage", &c, &[0.0, 0.0, 0.0])],
            pts,
            Isometry3::identity(),
        );
        let cost = eng.cost(0.5);
        let expected = 0.05 * 0.5 - 0.5 * 0.05 * 0.05;
        assert!((cost - expected).abs() < 1e-12, "{cost} vs {expected}");
        // on the surface the cost vanishes
        let on = engine(
            &c,
            vec![instance("shrinkage", &c, &[0.0, 0.0, 0.0])],
            face_points(&c, &[5], 1.0, &[], 0.0, 2),
            Isometry3::identity(),
        );
        assert!(on.cost(0.5).abs() < 1e-20);
    }

    /// A set found at a wide gate and a narrow edge margin, narrowed, is the set a pass at
    /// the narrower gate and wider margin finds (same points in the same order, same |r|,
    /// σ̂, edge count); its robust cost is Huber's sum over it with every other point not at
    /// an edge counted at the gate, by brute force, and the cost `Engine::cost` measures
    /// at k = 0.05 mm.
    #[test]
    fn a_narrowed_set_is_the_pass_at_the_narrower_gate() {
        let c = bar();
        let curl = instance("curling", &c, &[25.0, 0.3, 0.2]);
        // points on every face, each lifted off it by 0…0.6 mm (a fixed pattern)
        let pts: Vec<Point3> = face_points(
            &c,
            &[0, 1, 2, 3, 4, 5],
            0.5,
            std::slice::from_ref(&curl),
            0.0,
            7,
        )
        .into_iter()
        .enumerate()
        .map(|(k, p)| {
            let lift = 0.6 * ((k * 37 % 101) as f64 / 100.0);
            let out = (p - c.center()).normalize();
            p + out * lift
        })
        .collect();
        let eng = engine(&c, vec![curl], pts, Isometry3::identity());
        let mut wide = eng.correspondences_at(0.5, 0.05);
        let (gate, margin) = (0.2, 0.3);
        let direct = eng.correspondences_at(gate, margin);
        assert!(direct.corr.len() > 1000 && direct.corr.len() < wide.corr.len());
        let k = 0.02;
        let cost = wide.robust_cost(gate, margin, k);
        assert!(wide.covers(gate, margin) && !wide.covers(0.6, margin) && !wide.covers(gate, 0.01));
        wide.restrict(gate, margin);
        assert_eq!(wide.corr.len(), direct.corr.len());
        for (a, b) in wide.corr.iter().zip(&direct.corr) {
            assert_eq!((a.q, a.foot, a.normal), (b.q, b.foot, b.normal));
        }
        assert_eq!(wide.abs_r, direct.abs_r);
        assert_eq!(wide.sigma, direct.sigma);
        assert_eq!(wide.edge_excluded, direct.edge_excluded);
        // brute force
        let huber = |r: f64| {
            if r <= k {
                0.5 * r * r
            } else {
                k * r - 0.5 * k * k
            }
        };
        let n = direct.n_points[0] - direct.edge_excluded;
        let missing = (n - direct.corr.len()) as f64;
        let brute = (direct.abs_r.iter().map(|r| huber(*r)).sum::<f64>() + missing * huber(gate))
            / n as f64;
        assert!((cost - brute).abs() <= 1e-15 * brute, "{cost} vs {brute}");
        assert_eq!(direct.robust_cost(gate, margin, k), cost);
        let mut eng = eng;
        eng.edge_margin = margin;
        let by_rows = eng.cost(gate);
        let at_05 = direct.robust_cost(gate, margin, 0.05);
        assert!(
            (by_rows - at_05).abs() <= 1e-12 * at_05,
            "{by_rows} vs {at_05}"
        );
    }

    /// The weighted median by hand, and with equal weights the median's value.
    #[test]
    fn weighted_median_by_hand() {
        let v = [3.0, 1.0, 2.0, 5.0];
        assert_eq!(super::weighted_median(&v, &[1.0, 1.0, 1.0, 5.0]), 5.0);
        assert_eq!(super::weighted_median(&v, &[4.0, 1.0, 2.0, 0.5]), 3.0);
        assert_eq!(
            super::weighted_median(&v, &[1.0; 4]),
            super::median(v.to_vec())
        );
        let odd = [4.0, 1.0, 3.0];
        assert_eq!(super::weighted_median(&odd, &[2.0; 3]), 3.0);
        assert!(super::weighted_median(&[], &[]).is_nan());
    }

    /// Weights of 1 change nothing, bit for bit; a point split into two points of half its
    /// weight is the same point to the correspondences' scale and both robust costs; every
    /// weight doubled changes no mean.
    #[test]
    fn weights_split_and_scale_without_changing_the_costs() {
        use crate::io::PointWeights;
        let c = bar();
        let curl = instance("curling", &c, &[25.0, 0.3, 0.2]);
        let pts: Vec<Point3> =
            face_points(&c, &[0, 2, 4, 5], 1.0, std::slice::from_ref(&curl), 0.0, 9)
                .into_iter()
                .enumerate()
                .map(|(k, p)| {
                    p + (p - c.center()).normalize() * (0.6 * ((k * 37 % 101) as f64 / 100.0))
                })
                .collect();
        let weighted = |pts: Vec<Point3>, weight: Vec<f64>| {
            let mut e = engine(&c, vec![curl.clone()], pts, Isometry3::identity());
            e.weights = vec![Some(PointWeights {
                weight,
                sources: None,
                mesh: None,
            })];
            e
        };
        let plain = engine(&c, vec![curl.clone()], pts.clone(), Isometry3::identity());
        let n = pts.len();
        let ones = weighted(pts.clone(), vec![1.0; n]);
        // every third point split in two halves (the copies at the end)
        let mut split_pts = pts.clone();
        let mut split_w = vec![1.0; n];
        for k in (0..n).step_by(3) {
            split_w[k] = 0.5;
            split_pts.push(pts[k]);
            split_w.push(0.5);
        }
        let split = weighted(split_pts, split_w);
        let doubled = weighted(pts.clone(), vec![2.0; n]);
        let (gate, margin, k) = (0.4, 0.3, 0.03);
        let base = plain.correspondences_at(gate, margin);
        let one = ones.correspondences_at(gate, margin);
        assert_eq!(one.abs_r, base.abs_r);
        assert_eq!(one.sigma, base.sigma);
        assert_eq!(
            one.robust_cost(gate, margin, k),
            base.robust_cost(gate, margin, k)
        );
        assert_eq!(ones.cost(gate), plain.cost(gate));
        for other in [&split, &doubled] {
            let cs = other.correspondences_at(gate, margin);
            assert_eq!(cs.sigma, base.sigma);
            let (a, b) = (
                cs.robust_cost(gate, margin, k),
                base.robust_cost(gate, margin, k),
            );
            assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
            let (a, b) = (other.cost(gate), plain.cost(gate));
            assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
        }
        // the corr keep their point's index and weight
        let cs = split.correspondences_at(gate, margin);
        assert!(cs.corr.iter().all(|x| x.weight
            == if (x.point as usize) < n && x.point % 3 != 0 {
                1.0
            } else {
                0.5
            }));
    }
}
