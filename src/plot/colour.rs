//! The plots' diverging colour scale (ColorBrewer RdBu, blue inward through white to red
//! outward) and its clip: the deviation maps and their colour bar ([`super::fit`]) and the
//! coloured PLY clouds ([`super::cloud`]) take their colours here, so that a cloud opened in
//! a viewer shows the colours of the plot.

use plotters::style::RGBColor;

/// ColorBrewer RdBu, from −1 (dark blue) through white-ish 0 to +1 (dark red).
pub const RDBU: [(u8, u8, u8); 11] = [
    (5, 48, 97),
    (33, 102, 172),
    (67, 147, 195),
    (146, 197, 222),
    (209, 229, 240),
    (247, 247, 247),
    (253, 219, 199),
    (244, 165, 130),
    (214, 96, 77),
    (178, 24, 43),
    (103, 0, 31),
];

/// The colour of `value` on the diverging scale clipped at ±`clip` (the middle for NaN or a
/// clip that is not positive).
pub fn diverging(value: f64, clip: f64) -> RGBColor {
    let t = if clip > 0.0 && value.is_finite() {
        (value / clip).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let x = (t + 1.0) * 0.5 * (RDBU.len() - 1) as f64;
    let i = (x.floor() as usize).min(RDBU.len() - 2);
    let f = x - i as f64;
    let (a, b) = (RDBU[i], RDBU[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + f * (q as f64 - p as f64)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The clip of the scale for these magnitudes (mm): their 99th percentile (type 7, NaN left
/// out), or 0.01 mm where that is not above 10⁻⁴ mm (no values, or all on the nominal).
pub fn clip(mut magnitudes: Vec<f64>) -> f64 {
    match crate::stats::quantile_in_place(&mut magnitudes, 0.99) {
        Some(p99) if p99.is_finite() && p99 > 1e-4 => p99,
        _ => 1e-2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clip_is_the_99th_percentile_or_a_hundredth() {
        let v: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(clip(v), 99.0);
        assert_eq!(clip(vec![]), 1e-2);
        assert_eq!(clip(vec![0.0, 1e-5, f64::NAN]), 1e-2);
        assert_eq!(diverging(f64::NAN, 1.0), diverging(0.0, 1.0));
    }
}
