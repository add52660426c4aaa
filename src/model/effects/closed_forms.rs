//! Closed forms of EFFECTS.md, written independently of the B-spline code, as oracles.

use super::*;

fn q(s: f64, w: f64) -> f64 {
    if s < w {
        (1.0 - s / w).powi(2)
    } else {
        0.0
    }
}

/// `u(p)` for a point inside the local cuboid `c`.
pub fn field(name: &str, c: &Cuboid, t: &[f64], p: &Point3) -> Option<Vector3> {
    let [x0, y0, z0] = c.min;
    let [x1, y1, z1] = c.max;
    let (w, h) = (y1 - y0, z1 - z0);
    match name {
        "curling" => {
            let (d, h1, h2) = (t[0], t[1], t[2]);
            let s = (p.x - x0).min(x1 - p.x);
            let zeta = (p.z - z0) / h;
            Some(Vector3::new(
                0.0,
                0.0,
                (h1 * (1.0 - zeta) + h2 * zeta) * q(s, d),
            ))
        }
        "trapezoid" => {
            let (b, hh) = (t[0], t[1]);
            let lin = |s: f64| if s < hh { 1.0 - s / hh } else { 0.0 };
            let sx = lin(p.x - x0) - lin(x1 - p.x);
            Some(Vector3::new(b * sx * q(p.z - z0, hh), 0.0, 0.0))
        }
        "blocked_shrinkage" => {
            let (hh, d1, d2, lambda) = (t[0], t[1], t[2], t[3]);
            let s = (p.x - x0).min(x1 - p.x) - d1;
            let g = if s <= 0.0 {
                0.0
            } else if s <= lambda * d2 {
                s * s / (lambda * d2 * d2)
            } else if s < d2 {
                1.0 - (d2 - s).powi(2) / ((1.0 - lambda) * d2 * d2)
            } else {
                1.0
            };
            let eta = (p.y - y0) / w;
            Some(Vector3::new(0.0, hh * (2.0 * eta - 1.0) * g, 0.0))
        }
        "pincushion" => {
            let b = t[0];
            let lo = [x0, y0, z0];
            let hi = [x1, y1, z1];
            let pc = [p.x, p.y, p.z];
            let mid = |a: usize| 1.0 - q(pc[a] - lo[a], b) - q(hi[a] - pc[a], b);
            let mut u = Vector3::zeros();
            for a in 0..3 {
                let (o1, o2) = ((a + 1) % 3, (a + 2) % 3);
                let across = mid(o1) * mid(o2);
                let (tneg, tpos) = (t[1 + 2 * a], t[2 + 2 * a]);
                u[a] = across * (tneg * q(pc[a] - lo[a], b) - tpos * q(hi[a] - pc[a], b));
            }
            Some(u)
        }
        "shrinkage" => {
            let cc = c.center();
            Some(Vector3::new(
                -t[0] * (p.x - cc.x),
                -t[1] * (p.y - cc.y),
                -t[2] * (p.z - cc.z),
            ))
        }
        _ => None,
    }
}
