//! A synthetic influence-factor study generated from known trend curves — the oracle of the
//! regression tests, made to mimic `scans/studies/polymer-study.csv` (section 3 of the paper).
//!
//! The truth is `μ = A_m · T_b(b) · T_o(o) · T_s(s)` with smooth curves that are *not* of the
//! regression's form (so the tests measure approximation, not an exact refit):
//!
//! - binder entry: `T_b(b) = 1 + s₀ (b − 15) + Σ_k Δs_k (sp(b − c_k) − sp(15 − c_k))`, a
//!   piecewise-linear path whose corners `c_k` are rounded by the softplus
//!   `sp(x) = w ln(1 + e^{x/w})` (rise to 20 %, plateau to 25 %, fall beyond; the pincushion
//!   depth falls through zero near 29 %);
//! - orientation: `T_o(o) = q + (1 − q) (1 − δ + δ e^{−o/τ}) cos^p(o) (1 + β sin²(2o)) (1 + ρ sin²(o))`
//!   (the abrupt loss of curl at 5°, the vanishing curl when upright, the trapezoid peaking
//!   near 45°, blocked shrinkage rising with tilt);
//! - size: `T_s(s) = s^a / (1 + c (s − 1))` (a power law, saturating for blocked shrinkage).
//!
//! Curves differ between the two materials. Replicates scatter as
//! `y = μ (1 + κ ε₁) + se ε₂` with `se = 0.025 |μ| + 0.003 |A_m|` reported as `std_error`,
//! `ε` standard normal, seeded.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};

use super::study::{Setting, Study, StudyRow};

/// The two materials of the paper, in the order of the per-material arrays below.
pub const MATERIALS: [&str; 2] = ["PolyPor", "PolyDens"];

/// `T_b` of one material: `(s₀, [(c₁, Δs₁), (c₂, Δs₂)], w)`.
#[derive(Clone, Copy, Debug)]
pub struct BinderTrend {
    pub slope0: f64,
    pub corners: [(f64, f64); 2],
    pub width: f64,
}

/// `T_o` of one material.
#[derive(Clone, Copy, Debug)]
pub struct OrientationTrend {
    pub floor: f64,
    pub drop: f64,
    pub tau_deg: f64,
    pub cos_power: f64,
    pub bump: f64,
    pub rise: f64,
}

/// `T_s` of one material: `s^a / (1 + c (s − 1))`.
#[derive(Clone, Copy, Debug)]
pub struct SizeTrend {
    pub exponent: f64,
    pub saturation: f64,
}

/// The true trend of one effect parameter.
#[derive(Clone, Copy, Debug)]
pub struct Trend {
    pub effect: &'static str,
    pub param: &'static str,
    /// Value at the base setting, per material.
    pub base: [f64; 2],
    pub binder: [BinderTrend; 2],
    pub orientation: [OrientationTrend; 2],
    pub size: [SizeTrend; 2],
    /// Relative replicate scatter `κ`.
    pub kappa: f64,
}

const FLAT_B: BinderTrend = BinderTrend {
    slope0: 0.0,
    corners: [(20.0, 0.0), (25.0, 0.0)],
    width: 1.0,
};
const FLAT_O: OrientationTrend = OrientationTrend {
    floor: 0.0,
    drop: 0.0,
    tau_deg: 1.0,
    cos_power: 0.0,
    bump: 0.0,
    rise: 0.0,
};

const fn bt(slope0: f64, c1: f64, d1: f64, c2: f64, d2: f64) -> BinderTrend {
    BinderTrend {
        slope0,
        corners: [(c1, d1), (c2, d2)],
        width: 1.0,
    }
}
const fn curl_o(drop: f64, tau_deg: f64, cos_power: f64) -> OrientationTrend {
    OrientationTrend {
        floor: 0.0,
        drop,
        tau_deg,
        cos_power,
        bump: 0.0,
        rise: 0.0,
    }
}
const fn st(exponent: f64, saturation: f64) -> SizeTrend {
    SizeTrend {
        exponent,
        saturation,
    }
}

/// The trends of the eight parameters of the sample study.
pub fn trends() -> Vec<Trend> {
    vec![
        Trend {
            effect: "curling",
            param: "h1",
            base: [0.29, 1.58],
            binder: [
                bt(0.06, 20.0, -0.06, 25.5, -0.09),
                bt(0.085, 20.0, -0.085, 25.5, -0.115),
            ],
            orientation: [curl_o(0.35, 2.0, 0.8), curl_o(0.30, 2.0, 0.8)],
            size: [st(0.10, 0.0), st(0.08, 0.0)],
            kappa: 0.06,
        },
        Trend {
            effect: "curling",
            param: "h2",
            base: [0.145, 0.98],
            binder: [
                bt(0.065, 21.0, -0.065, 25.5, -0.09),
                bt(0.07, 20.0, -0.07, 25.0, -0.10),
            ],
            orientation: [curl_o(0.30, 2.5, 0.9), curl_o(0.30, 2.5, 0.9)],
            size: [st(0.10, 0.0), st(0.12, 0.0)],
            kappa: 0.06,
        },
        Trend {
            effect: "curling",
            param: "d",
            base: [24.8, 30.2],
            binder: [FLAT_B, FLAT_B],
            orientation: [FLAT_O, FLAT_O],
            size: [st(0.5, 0.0), st(0.5, 0.0)],
            kappa: 0.03,
        },
        Trend {
            effect: "trapezoid",
            param: "b",
            base: [0.28, 0.62],
            binder: [
                bt(0.06, 19.0, -0.06, 25.5, -0.085),
                bt(0.065, 20.0, -0.065, 25.0, -0.085),
            ],
            orientation: [
                OrientationTrend {
                    floor: 0.04,
                    bump: 1.2,
                    cos_power: 0.7,
                    ..FLAT_O
                },
                OrientationTrend {
                    floor: 0.04,
                    bump: 1.5,
                    cos_power: 0.7,
                    ..FLAT_O
                },
            ],
            size: [st(0.72, 0.0), st(0.75, 0.0)],
            kappa: 0.06,
        },
        Trend {
            effect: "trapezoid",
            param: "h",
            base: [3.95, 4.0],
            binder: [FLAT_B, FLAT_B],
            orientation: [FLAT_O, FLAT_O],
            size: [st(1.0, 0.0), st(1.0, 0.0)],
            kappa: 0.04,
        },
        Trend {
            effect: "blocked_shrinkage",
            param: "h",
            base: [0.20, 0.67],
            binder: [
                bt(0.045, 18.0, -0.045, 25.5, -0.085),
                bt(0.05, 19.0, -0.05, 25.0, -0.09),
            ],
            orientation: [
                OrientationTrend {
                    rise: 0.35,
                    ..FLAT_O
                },
                OrientationTrend {
                    rise: 0.4,
                    ..FLAT_O
                },
            ],
            size: [st(0.95, 0.10), st(0.95, 0.12)],
            kappa: 0.06,
        },
        Trend {
            effect: "pincushion",
            param: "t_ypos",
            base: [0.095, 0.158],
            binder: [
                bt(0.015, 20.5, -0.135, 30.0, 0.05),
                bt(0.02, 20.0, -0.14, 30.0, 0.05),
            ],
            orientation: [FLAT_O, FLAT_O],
            size: [st(1.05, 0.0), st(1.05, 0.0)],
            kappa: 0.06,
        },
        Trend {
            effect: "pincushion",
            param: "t_zpos",
            base: [0.049, 0.07],
            binder: [
                bt(0.02, 20.0, -0.14, 29.0, 0.06),
                bt(0.025, 20.0, -0.15, 30.0, 0.07),
            ],
            orientation: [FLAT_O, FLAT_O],
            size: [st(1.0, 0.0), st(1.0, 0.0)],
            kappa: 0.06,
        },
    ]
}

fn softplus(x: f64, w: f64) -> f64 {
    // w ln(1 + e^{x/w}), stable for large |x|
    let z = x / w;
    w * (z.max(0.0) + (-z.abs()).exp().ln_1p())
}

impl BinderTrend {
    pub fn eval(&self, b: f64) -> f64 {
        let b0 = 15.0;
        let mut f = 1.0 + self.slope0 * (b - b0);
        for (c, ds) in self.corners {
            f += ds * (softplus(b - c, self.width) - softplus(b0 - c, self.width));
        }
        f
    }
}

impl OrientationTrend {
    pub fn eval(&self, o_deg: f64) -> f64 {
        let o = o_deg.to_radians();
        let cos = o.cos().max(0.0);
        let cos_p = if self.cos_power == 0.0 {
            1.0
        } else {
            cos.powf(self.cos_power)
        };
        let tilt = 1.0 - self.drop + self.drop * (-o_deg / self.tau_deg).exp();
        let shape = tilt
            * cos_p
            * (1.0 + self.bump * (2.0 * o).sin().powi(2))
            * (1.0 + self.rise * o.sin().powi(2));
        self.floor + (1.0 - self.floor) * shape
    }
}

impl SizeTrend {
    pub fn eval(&self, s: f64) -> f64 {
        s.powf(self.exponent) / (1.0 + self.saturation * (s - 1.0))
    }
}

impl Trend {
    /// The true value at a setting (`None` for a material other than the two).
    pub fn value(&self, s: &Setting) -> Option<f64> {
        let m = MATERIALS.iter().position(|x| *x == s.material)?;
        Some(
            self.base[m]
                * self.binder[m].eval(s.binder_entry_pct)
                * self.orientation[m].eval(s.orientation_deg)
                * self.size[m].eval(s.scale),
        )
    }
}

/// A one-factor-at-a-time design around the base (15 %, 0°, scale 1) for each material, plus
/// mixed settings; the levels of the sample study.
#[derive(Clone, Debug)]
pub struct Design {
    pub binder_levels: Vec<f64>,
    pub orientation_levels: Vec<f64>,
    pub scale_levels: Vec<f64>,
    /// `(binder, orientation, scale)` settings where several factors differ from the base.
    pub mixed: Vec<[f64; 3]>,
    pub replicates: usize,
}

impl Design {
    /// The design of `scans/studies/polymer-study.csv`.
    pub fn sample() -> Design {
        Design {
            binder_levels: vec![10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0, 27.5, 30.0, 35.0],
            orientation_levels: vec![0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0, 90.0],
            scale_levels: vec![0.5, 1.0, 2.0, 4.0],
            mixed: vec![[12.5, 30.0, 0.5], [20.0, 45.0, 1.0], [25.0, 5.0, 2.0]],
            replicates: 3,
        }
    }

    /// The distinct settings `(b, o, s)` of the design (each for every material).
    pub fn settings(&self) -> Vec<[f64; 3]> {
        let mut out: Vec<[f64; 3]> = Vec::new();
        let mut push = |x: [f64; 3]| {
            if !out.contains(&x) {
                out.push(x);
            }
        };
        for &b in &self.binder_levels {
            push([b, 0.0, 1.0]);
        }
        for &o in &self.orientation_levels {
            push([15.0, o, 1.0]);
        }
        for &s in &self.scale_levels {
            push([15.0, 0.0, s]);
        }
        for &x in &self.mixed {
            push(x);
        }
        out
    }
}

/// A study of the design with fresh scatter (seeded).
pub fn generate(design: &Design, trends: &[Trend], seed: u64) -> Study {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    let mut print = 0usize;
    for material in MATERIALS {
        for x in design.settings() {
            let setting = Setting {
                material: material.to_string(),
                binder_entry_pct: x[0],
                orientation_deg: x[1],
                scale: x[2],
            };
            for _rep in 0..design.replicates {
                // one print per part (effect) and replicate
                let mut last_effect = "";
                for t in trends {
                    if t.effect != last_effect {
                        print += 1;
                        last_effect = t.effect;
                    }
                    let m = MATERIALS.iter().position(|x| *x == material).unwrap_or(0);
                    let mu = t.value(&setting).unwrap_or(0.0);
                    let se = 0.025 * mu.abs() + 0.003 * t.base[m].abs();
                    let e1: f64 = StandardNormal.sample(&mut rng);
                    let e2: f64 = StandardNormal.sample(&mut rng);
                    rows.push(StudyRow {
                        line: 0,
                        print_id: Some(format!("S{print:04}")),
                        setting: setting.clone(),
                        effect: t.effect.to_string(),
                        param: t.param.to_string(),
                        value: mu * (1.0 + t.kappa * e1) + se * e2,
                        std_error: se,
                    });
                }
            }
        }
    }
    Study {
        source: format!("synthetic study, seed {seed}").into(),
        hash: format!("seed:{seed}"),
        rows,
    }
}

/// Settings *not* in the design, for judging predictions (seeded): in turn binder entry only
/// (uniform on 10–35 %), orientation only (uniform on 0–90°), scale only (log-uniform on
/// 0.5–4) and all three at once, alternating the materials.
pub fn probe_settings(n: usize, seed: u64) -> Vec<Setting> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ub = Uniform::new(10.0, 35.0).ok();
    let uo = Uniform::new(0.0, 90.0).ok();
    let us = Uniform::new(0.5f64.ln(), 4.0f64.ln()).ok();
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let (Some(ub), Some(uo), Some(us)) = (ub, uo, us) else {
            break;
        };
        let mut x = [15.0, 0.0, 1.0];
        match (i / 2) % 4 {
            0 => x[0] = ub.sample(&mut rng),
            1 => x[1] = uo.sample(&mut rng),
            2 => x[2] = us.sample(&mut rng).exp(),
            _ => {
                x[0] = ub.sample(&mut rng);
                x[1] = uo.sample(&mut rng);
                x[2] = us.sample(&mut rng).exp();
            }
        }
        out.push(Setting {
            material: MATERIALS[i % 2].to_string(),
            binder_entry_pct: x[0],
            orientation_deg: x[1],
            scale: x[2],
        });
    }
    out
}
