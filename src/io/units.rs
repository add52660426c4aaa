//! Length units of input files. warpfit works in millimetres; a file in metres or inches is
//! scaled into mm when it is read (`--scan-units`, `--cad-units`), so that nothing after the
//! readers ever sees another unit.

use std::fmt;
use std::str::FromStr;

use crate::geometry::Point3;

/// The length unit of a file's coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LengthUnit {
    /// Millimetres, warpfit's unit: no scaling.
    #[default]
    Mm,
    /// Metres (E57 by its standard, PCL's PCD files by convention).
    M,
    /// Inches (25.4 mm).
    In,
}

impl LengthUnit {
    /// Millimetres in one of this unit.
    pub fn mm_per_unit(self) -> f64 {
        match self {
            LengthUnit::Mm => 1.0,
            LengthUnit::M => 1000.0,
            LengthUnit::In => 25.4,
        }
    }

    /// The name as the options take it: `mm`, `m`, `in`.
    pub fn name(self) -> &'static str {
        match self {
            LengthUnit::Mm => "mm",
            LengthUnit::M => "m",
            LengthUnit::In => "in",
        }
    }

    /// Scales points given in this unit into mm, in place (a no-op for mm).
    pub fn to_mm(self, points: &mut [Point3]) {
        let k = self.mm_per_unit();
        if k != 1.0 {
            for p in points {
                p.coords *= k;
            }
        }
    }
}

impl fmt::Display for LengthUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LengthUnit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "mm" | "millimetre" | "millimeter" | "millimetres" | "millimeters" => {
                Ok(LengthUnit::Mm)
            }
            "m" | "metre" | "meter" | "metres" | "meters" => Ok(LengthUnit::M),
            "in" | "inch" | "inches" | "\"" => Ok(LengthUnit::In),
            other => Err(format!("unknown length unit '{other}' (known: mm, m, in)")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_parse_and_scale_into_mm() {
        for (text, unit) in [
            ("mm", LengthUnit::Mm),
            ("M", LengthUnit::M),
            ("metres", LengthUnit::M),
            (" in ", LengthUnit::In),
            ("inch", LengthUnit::In),
        ] {
            assert_eq!(text.parse::<LengthUnit>().unwrap(), unit, "{text}");
        }
        let e = "ft".parse::<LengthUnit>().unwrap_err();
        assert!(e.contains("'ft'") && e.contains("mm, m, in"), "{e}");
        let mut p = vec![Point3::new(1.0, -2.0, 0.5)];
        LengthUnit::In.to_mm(&mut p);
        assert_eq!(p[0], Point3::new(25.4, -50.8, 12.7));
        LengthUnit::Mm.to_mm(&mut p);
        assert_eq!(p[0], Point3::new(25.4, -50.8, 12.7));
        let mut q = vec![Point3::new(0.001, 2.0, -3.0)];
        LengthUnit::M.to_mm(&mut q);
        assert_eq!(q[0], Point3::new(1.0, 2000.0, -3000.0));
        assert_eq!(LengthUnit::M.to_string(), "m");
    }
}
