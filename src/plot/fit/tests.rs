//! Tests of the fit plots: layouts, pixel checks of what the panels show, the histogram's
//! counts and the text of the titles, on synthetic fits with planted effects.

use super::draw::*;
use super::reduce::*;
use super::*;
use crate::fit::fitting::ResidualSample;
use crate::fit::fitting::{FittedEffect, Termination, ViewFit};
use crate::geometry::ffd::DisplacementField;
use crate::geometry::Isometry3;
use crate::geometry::{Point3, Vector3};
use crate::model::effects::ParamKind;
use crate::model::effects::{effect_by_name, EffectInstance};
use crate::plot::register_font;
use nalgebra::DMatrix;
use plotters::prelude::{BitMapBackend, IntoDrawingArea, RGBColor, WHITE};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SEED: u64 = 20_240_605;
const NOISE: f64 = 0.01;

fn bar() -> TriMesh {
    crate::model::parts::reference_part("tensile-bar").unwrap()
}

/// Samples on the faces of the bar `[0,95]×[0,20]×[0,8]` warped by `inst`: deviation =
/// `u(foot)·n` + noise, residual = noise; `per_face` counts for −X, +X, −Y, +Y, −Z, +Z.
fn synthetic_fit(inst: EffectInstance, per_face: [usize; 6], seed: u64) -> Fit {
    let bbox = bar().bounding_box();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, NOISE).unwrap();
    let mut samples = Vec::new();
    for (f, &count) in per_face.iter().enumerate() {
        let face = Face::new(f / 2, f % 2 == 1);
        for _ in 0..count {
            let mut p = Point3::origin();
            for a in 0..3 {
                p[a] = rng.random_range(bbox.min[a]..bbox.max[a]);
            }
            p[face.axis] = face.plane(&bbox);
            let n = face.normal();
            samples.push(ResidualSample {
                foot: p,
                face_normal: n,
                deviation: inst.displacement(&p).dot(&n) + noise.sample(&mut rng),
                residual: noise.sample(&mut rng),
            });
        }
    }
    let np = inst.params().len();
    let n = samples.len();
    Fit {
        views: vec![ViewFit {
            name: "synthetic".into(),
            scan_to_cad: Isometry3::identity(),
            upside_down: false,
            n_points: n,
            n_inliers: n,
            rms: NOISE,
            face_coverage: per_face,
            left_out: vec![],
            touching: None,
            mesh: None,
        }],
        param_names: inst
            .effect()
            .params()
            .iter()
            .map(|p| format!("{}.{}", inst.effect().name(), p.name))
            .collect(),
        effects: vec![FittedEffect {
            instance: inst,
            std_error: vec![Some(1e-3); np],
            null_reason: vec![None; np],
            region_name: None,
            body: None,
        }],
        correlation: DMatrix::identity(np, np),
        termination: Termination::CostTolerance,
        outer_iterations: 4,
        rms_rigid: 0.1,
        rms: NOISE,
        sigma: NOISE,
        n_points: n,
        n_inliers: n,
        samples,
        cloud: Vec::new(),
        check: Default::default(),
        tie: None,
    }
}

/// The bar curled by `d = 25`, `h1 = 0.4`, `h2 = 0.25` mm.
fn curl() -> EffectInstance {
    let bbox = bar().bounding_box();
    EffectInstance::new(
        effect_by_name("curling").unwrap(),
        bbox,
        vec![25.0, 0.4, 0.25],
    )
    .unwrap()
}

/// Draws into a buffer (RGB) as the PNG writer would.
fn render<T>(size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult<T>) -> (Vec<u8>, T) {
    register_font().unwrap();
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    let out = {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).unwrap();
        let out = draw(&root).unwrap();
        root.present().unwrap();
        out
    };
    (buf, out)
}

/// Mean RGB over the (2r+1)² pixels about `(x, y)`.
fn mean_rgb(buf: &[u8], size: (u32, u32), (x, y): (i32, i32), r: i32) -> [f64; 3] {
    let mut s = [0.0; 3];
    let mut n = 0.0;
    for yy in (y - r)..=(y + r) {
        for xx in (x - r)..=(x + r) {
            let k = 3 * (yy as usize * size.0 as usize + xx as usize);
            for c in 0..3 {
                s[c] += buf[k + c] as f64;
            }
            n += 1.0;
        }
    }
    s.map(|v| v / n)
}

fn distinct_colours(buf: &[u8]) -> usize {
    let mut set = std::collections::HashSet::new();
    for px in buf.chunks_exact(3) {
        set.insert((px[0], px[1], px[2]));
    }
    set.len()
}

/// Whether some pixel within `r` of `(x, y)` has exactly `colour`.
fn has_colour_near(
    buf: &[u8],
    size: (u32, u32),
    (x, y): (i32, i32),
    r: i32,
    colour: RGBColor,
) -> bool {
    ((y - r)..=(y + r)).any(|yy| {
        ((x - r)..=(x + r)).any(|xx| {
            let k = 3 * (yy as usize * size.0 as usize + xx as usize);
            buf[k..k + 3] == [colour.0, colour.1, colour.2]
        })
    })
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

#[test]
fn writes_three_pngs_of_their_layout_size_into_a_new_folder() {
    let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 5000], SEED);
    let cad = bar();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("plots");
    let written = write_fit_plots(&fit, &cad, &dir, "bar").unwrap();
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
        .collect();
    assert_eq!(
        names,
        ["bar.deviation.png", "bar.profile.png", "bar.histogram.png"]
    );
    let bbox = cad.bounding_box();
    let samples = finite_samples(&fit);
    let title = effects_title(&fit);
    let expected = [
        MapLayout::new(&bbox, map_title(&title).len()).size,
        Profiles::new(&fit, &samples, &bbox).size(title.len()),
        HIST_SIZE,
    ];
    for (path, size) in written.iter().zip(expected) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(png_size(&bytes), size, "{}", path.display());
        // a drawn plot does not compress to a blank page's few hundred bytes
        assert!(
            bytes.len() > 20_000,
            "{}: {} bytes",
            path.display(),
            bytes.len()
        );
    }
    // nothing but the three plots is left behind
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
}

#[test]
fn a_fit_without_usable_samples_still_gets_its_three_plots() {
    let mut fit = synthetic_fit(curl(), [0; 6], SEED);
    fit.samples.push(ResidualSample {
        foot: Point3::new(f64::NAN, 1.0, 8.0),
        face_normal: Vector3::z(),
        deviation: 0.1,
        residual: f64::INFINITY,
    });
    fit.sigma = f64::NAN;
    assert!(finite_samples(&fit).is_empty());
    let tmp = tempfile::tempdir().unwrap();
    let written = write_fit_plots(&fit, &bar(), tmp.path(), "empty").unwrap();
    assert_eq!(written.len(), 3);
    for path in &written {
        let bytes = std::fs::read(path).unwrap();
        let (w, h) = png_size(&bytes);
        assert!(w >= 1000 && h > 300, "{}: {w}×{h}", path.display());
    }
}

#[test]
fn deviation_map_shows_the_curl_before_and_only_noise_after() {
    let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 8000], SEED);
    let bbox = bar().bounding_box();
    let samples = finite_samples(&fit);
    let map = DeviationMap::new(&samples, &bbox);
    assert_eq!(map.top.face, Face::new(2, true));
    // the clip is the 99th percentile of |deviation| of the +Z and −Y faces: near h2
    assert!(
        (0.18..0.26).contains(&map.clip),
        "clip {} (seed {SEED})",
        map.clip
    );

    // cell means against the model: the curl's rise at the ends of the top face
    let layout = MapLayout::new(&bbox, 2);
    let px = (95.0 * layout.scale_h, 20.0 * layout.scale_v[0]);
    let grid = Grid::new(&samples, map.top, &bbox, px);
    let inst = curl();
    let mut worst: f64 = 0.0;
    for j in 0..grid.nv {
        for i in 0..grid.nh {
            if let Some((dev, res)) = grid.cells[i + grid.nh * j] {
                let x = (i as f64 + 0.5) * 95.0 / grid.nh as f64;
                let y = (j as f64 + 0.5) * 20.0 / grid.nv as f64;
                let u = inst.closed_form(&Point3::new(x, y, 8.0)).unwrap().z;
                // the cell's spread of x at the steepest slope 2·h2/d, plus the noise
                worst = worst.max((dev - u).abs());
                assert!(res.abs() < 0.03, "residual {res} in cell ({i}, {j})");
            }
        }
    }
    assert!(
        worst < 0.04,
        "worst cell off the model by {worst} mm (seed {SEED})"
    );

    let (buf, geoms) = render(layout.size, |root| {
        draw_deviation(root, &map, &layout, &map_title(&effects_title(&fit)))
    });
    assert!(distinct_colours(&buf) > 100, "too few colours: blank map?");
    let (before, after) = (&geoms[0], &geoms[1]);
    let red = |rgb: [f64; 3]| rgb[0] - rgb[2];
    for x in [2.0, 93.0] {
        let end = mean_rgb(&buf, layout.size, before.pixel(x, 10.0), 2);
        assert!(red(end) > 100.0, "before, x = {x}: {end:?} is not red");
        let end_after = mean_rgb(&buf, layout.size, after.pixel(x, 10.0), 2);
        assert!(
            red(end_after).abs() < 25.0 && end_after.iter().all(|c| *c > 200.0),
            "after, x = {x}: {end_after:?} is not neutral"
        );
    }
    let middle = mean_rgb(&buf, layout.size, before.pixel(47.5, 10.0), 2);
    assert!(
        red(middle).abs() < 25.0 && middle.iter().all(|c| *c > 200.0),
        "before, middle: {middle:?} is not neutral"
    );
}

#[test]
fn deviation_map_falls_back_to_the_bottom_face_which_curls_inward() {
    let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 6000, 0], SEED + 1);
    let bbox = bar().bounding_box();
    let samples = finite_samples(&fit);
    let map = DeviationMap::new(&samples, &bbox);
    assert_eq!(map.top.face, Face::new(2, false));
    let layout = MapLayout::new(&bbox, 2);
    let (buf, geoms) = render(layout.size, |root| {
        draw_deviation(root, &map, &layout, &["curl".to_string()])
    });
    // the down skin rises by h1 = 0.4 at the ends: inward, blue
    let end = mean_rgb(&buf, layout.size, geoms[0].pixel(2.0, 10.0), 2);
    assert!(
        end[2] - end[0] > 100.0,
        "bottom end {end:?} is not blue (seed {})",
        SEED + 1
    );
}

#[test]
fn profile_follows_the_curl_and_draws_the_model_curve() {
    let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 12_000, 12_000], SEED + 2);
    let bbox = bar().bounding_box();
    let samples = finite_samples(&fit);
    let profiles = Profiles::new(&fit, &samples, &bbox);
    let faces: Vec<Face> = profiles.main.iter().map(|p| p.face).collect();
    assert_eq!(faces, [Face::new(2, true), Face::new(2, false)]);
    // curling moves the ±Y faces within their planes: no side panel
    assert!(profiles.sides.is_empty());
    let inst = curl();
    for p in &profiles.main {
        assert_eq!(p.half_band, Some(5.0));
        assert!(p.bins.len() >= PROFILE_BINS - 2, "{} bins", p.bins.len());
        let z = p.face.plane(&bbox);
        let n = p.face.normal();
        for b in &p.bins {
            let truth = inst
                .closed_form(&Point3::new(b.x, 10.0, z))
                .unwrap()
                .dot(&n);
            // ~100 samples a bin; the curl's slope spreads a bin's values by up to
            // ±0.017 mm and the noise by 0.01: the median's standard error is ~0.0018
            assert!(
                (b.median - truth).abs() < 0.009,
                "{} face, x = {}: median {} vs {truth} (seed {})",
                p.face.label(),
                b.x,
                b.median,
                SEED + 2
            );
            assert!(b.q25 <= b.median && b.median <= b.q75);
        }
        for (x, v) in &p.curve {
            let truth = inst.closed_form(&Point3::new(*x, 10.0, z)).unwrap().dot(&n);
            assert!((v - truth).abs() < 1e-9, "curve at x = {x}: {v} vs {truth}");
        }
    }
    let title = effects_title(&fit);
    let size = profiles.size(title.len());
    let (buf, geoms) = render(size, |root| draw_profiles(root, &profiles, &title));
    assert_eq!(geoms.len(), 1);
    assert!(
        distinct_colours(&buf) > 30,
        "too few colours: blank profile?"
    );
    // the +Z model curve passes through (x, h2·(1 − x/d)²), the −Z one through −h1·…
    for (x, colour, h) in [(3.0, MODEL, 0.25), (92.0, MODEL, 0.25), (3.0, MODEL2, -0.4)] {
        let s = if x < 47.5 { x } else { 95.0 - x };
        let v = h * (1.0 - s / 25.0f64).powi(2);
        let at = geoms[0].pixel(x, v);
        assert!(
            has_colour_near(&buf, size, at, 2, colour),
            "no model curve near {at:?} (x = {x}, value {v})"
        );
    }
}

#[test]
fn profile_adds_the_side_faces_where_they_bulge() {
    let bbox = bar().bounding_box();
    let blocked = EffectInstance::new(
        effect_by_name("blocked_shrinkage").unwrap(),
        bbox,
        vec![0.3, 10.0, 20.0, 0.5],
    )
    .unwrap();
    let fit = synthetic_fit(blocked, [300, 300, 3000, 3000, 4000, 4000], SEED + 3);
    let samples = finite_samples(&fit);
    let profiles = Profiles::new(&fit, &samples, &bbox);
    let sides: Vec<Face> = profiles.sides.iter().map(|p| p.face).collect();
    assert_eq!(sides, [Face::new(1, false), Face::new(1, true)]);
    // the walls bulge outward by h between the transitions: +0.3 mm in the middle
    for p in &profiles.sides {
        let mid = p
            .bins
            .iter()
            .min_by(|a, b| (a.x - 47.5).abs().total_cmp(&(b.x - 47.5).abs()))
            .unwrap();
        assert!(
            (mid.median - 0.3).abs() < 0.01,
            "{} face middle {} (seed {})",
            p.face.label(),
            mid.median,
            SEED + 3
        );
    }
    let title = effects_title(&fit);
    let size = profiles.size(title.len());
    assert_eq!(size.1, title_height(title.len()) + 2 * PROFILE_PANEL_H + 8);
    let (_, geoms) = render(size, |root| draw_profiles(root, &profiles, &title));
    assert_eq!(geoms.len(), 2);
}

#[test]
fn histogram_counts_every_residual_and_scales_the_gaussian_to_them() {
    let fit = synthetic_fit(curl(), [300, 300, 1500, 1500, 5000, 5000], SEED + 4);
    let samples = finite_samples(&fit);
    let hist = Histogram::new(&fit, &samples);
    assert_eq!(
        hist.counts.iter().sum::<usize>() + hist.outside,
        samples.len()
    );
    assert!((hist.hi() + hist.lo).abs() < 1e-12, "range not symmetric");
    assert!(hist.hi() >= 4.5 * NOISE - 1e-12);
    // the Gaussian's bin counts add up to N over a range of ±4.5 σ and more
    let expected: f64 = (0..hist.counts.len())
        .map(|i| hist.gaussian(hist.lo + (i as f64 + 0.5) * hist.width))
        .sum();
    let n = samples.len() as f64;
    assert!(
        (expected / n - 1.0).abs() < 0.01,
        "Σ gaussian {expected} vs N {n}"
    );
    // and matches the counts of normal residuals bin by bin (about √count apart)
    let mut chi2 = 0.0;
    for (i, c) in hist.counts.iter().enumerate() {
        let e = hist.gaussian(hist.lo + (i as f64 + 0.5) * hist.width);
        if e > 5.0 {
            chi2 += (*c as f64 - e).powi(2) / e;
        }
    }
    assert!(
        chi2 < 3.0 * HIST_BINS as f64,
        "χ² {chi2} (seed {})",
        SEED + 4
    );
    assert!((hist.rms / NOISE - 1.0).abs() < 0.05, "RMS {}", hist.rms);

    let (buf, geom) = render(HIST_SIZE, |root| draw_histogram(root, &hist, &fit));
    assert!(
        distinct_colours(&buf) > 20,
        "too few colours: blank histogram?"
    );
    // the Gaussian's peak is drawn at (0, N·Δ/(σ√2π))
    let at = geom.pixel(0.0, hist.gaussian(0.0));
    assert!(
        has_colour_near(&buf, HIST_SIZE, at, 3, MODEL),
        "no Gaussian at {at:?}"
    );
}

#[test]
fn parameters_show_two_significant_digits_of_their_standard_error() {
    let f = |kind, v, se| format_param(kind, "mm", v, se);
    assert_eq!(
        f(ParamKind::Breakpoint, 27.500229, Some(0.012496)),
        "27.500 ± 0.012 mm"
    );
    assert_eq!(
        f(ParamKind::Amplitude, 0.418999, Some(0.000149)),
        "0.41900 ± 0.00015 mm"
    );
    assert_eq!(f(ParamKind::Amplitude, 0.418999, None), "0.4190 mm (fixed)");
    assert_eq!(
        format_param(ParamKind::Strain, "1", 0.0033512, Some(3.1e-6)),
        "0.0033512 ± 0.0000031"
    );
}

#[test]
fn colour_scale_is_clipped_and_diverges_about_zero() {
    assert_eq!(diverging(0.0, 1.0), RGBColor(247, 247, 247));
    assert_eq!(diverging(1.0, 1.0), RGBColor(103, 0, 31));
    assert_eq!(diverging(5.0, 1.0), diverging(1.0, 1.0));
    assert_eq!(diverging(-1.0, 1.0), RGBColor(5, 48, 97));
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    for _ in 0..100 {
        let v: f64 = rng.random_range(0.05..1.0);
        let (p, m) = (diverging(v, 1.0), diverging(-v, 1.0));
        // red above zero, blue below
        assert!(
            p.0 > p.2 && m.2 > m.0,
            "v = {v}: {p:?} / {m:?} (seed {SEED})"
        );
    }
}
