//! The regions file of INTERFACE.md ("Regions"), validated on load. CAD frame, mm.
//!
//! ```json
//! { "regions": [
//!     { "name": "bar",   "min": [0, 0, 0],  "max": [95, 20, 8],  "effects": ["curling"] },
//!     { "name": "tower", "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"] },
//!     { "name": "part",  "effects": ["shrinkage"] },
//!     { "name": "cube",  "body": 2, "effects": ["pincushion"] }
//! ] }
//! ```
//!
//! A region is a definition cuboid (`min`, `max`) and the effects that act on it. Without
//! `min`/`max` it is the bounding box of its body; without `body` it lies in the body that
//! holds it (or the only one). `"frame": "turned"` turns the region's frame 90° about Z
//! (EFFECTS.md §2). Beyond the contract: `margin` (mm, default 2: how far around the cuboid
//! its effects apply, EFFECTS.md "Conventions"), and the proposer's notes `feature` and
//! `why`, which are kept but mean nothing to the fit.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::IoError;
use crate::geometry::{axis_name, Cuboid};
use crate::model::effects::{effect_by_name, Frame};

/// The orientation of a region's frame, as the file spells it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegionFrame {
    /// The CAD frame.
    #[default]
    Cad,
    /// Turned +90° about Z ([`Frame::TurnedZ90`]).
    Turned,
}

impl RegionFrame {
    pub fn to_frame(self) -> Frame {
        match self {
            RegionFrame::Cad => Frame::Cad,
            RegionFrame::Turned => Frame::TurnedZ90,
        }
    }
    pub fn from_frame(f: Frame) -> Self {
        match f {
            Frame::Cad => RegionFrame::Cad,
            Frame::TurnedZ90 => RegionFrame::Turned,
        }
    }
    fn is_cad(&self) -> bool {
        *self == RegionFrame::Cad
    }
}

/// One region as written in the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionSpec {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<[f64; 3]>,
    pub effects: Vec<String>,
    #[serde(default, skip_serializing_if = "RegionFrame::is_cad")]
    pub frame: RegionFrame,
    /// mm around the cuboid within which its effects apply (default 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    /// What the proposer took the region for (bar, wall, block, frame, body).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feature: Option<String>,
    /// Why the proposer chose these effects.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

impl RegionSpec {
    /// The explicit cuboid, if `min` and `max` are given.
    pub fn cuboid(&self) -> Option<Cuboid> {
        match (self.min, self.max) {
            (Some(min), Some(max)) => Some(Cuboid { min, max }),
            _ => None,
        }
    }

    /// The problems of this region on its own (not against a CAD), as one message.
    fn check(&self) -> Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("has an empty name".into());
        }
        match (self.min, self.max) {
            (Some(_), None) => return Err("has `min` but no `max`".into()),
            (None, Some(_)) => return Err("has `max` but no `min`".into()),
            _ => {}
        }
        if let Some(c) = self.cuboid() {
            for a in 0..3 {
                if !(c.min[a].is_finite() && c.max[a].is_finite()) {
                    return Err(format!("has a non-finite bound along {}", axis_name(a)));
                }
                if c.max[a] <= c.min[a] {
                    return Err(format!(
                        "is empty along {}: min {} ≥ max {}",
                        axis_name(a),
                        c.min[a],
                        c.max[a]
                    ));
                }
            }
        }
        if let Some(m) = self.margin {
            if !(m.is_finite() && m >= 0.0) {
                return Err(format!(
                    "margin {m} must be a finite, non-negative length (mm)"
                ));
            }
        }
        if self.effects.is_empty() {
            return Err("lists no effects".into());
        }
        for (i, e) in self.effects.iter().enumerate() {
            effect_by_name(e).map_err(|err| format!("effect {}: {err}", i + 1))?;
            if self.effects[..i].contains(e) {
                return Err(format!("lists the effect '{e}' twice"));
            }
        }
        Ok(())
    }
}

/// A regions file: validated regions, in file order, and where they came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Regions {
    pub regions: Vec<RegionSpec>,
    /// The file the regions were read from (for messages); not written.
    #[serde(skip)]
    pub source: Option<PathBuf>,
}

impl Regions {
    /// Validated regions: at least one, names unique, effects known and not repeated within
    /// a region, cuboids non-empty, margins non-negative.
    pub fn new(regions: Vec<RegionSpec>) -> Result<Regions, String> {
        let r = Regions {
            regions,
            source: None,
        };
        r.validate()?;
        Ok(r)
    }

    fn validate(&self) -> Result<(), String> {
        if self.regions.is_empty() {
            return Err("the file lists no regions".into());
        }
        for (i, r) in self.regions.iter().enumerate() {
            r.check()
                .map_err(|m| format!("region {} ('{}'): {m}", i + 1, r.name))?;
            if self.regions[..i].iter().any(|o| o.name == r.name) {
                return Err(format!(
                    "region {} ('{}'): the name is used twice",
                    i + 1,
                    r.name
                ));
            }
        }
        Ok(())
    }

    /// Reads and validates a regions file; errors name the file and the region.
    pub fn load(path: &Path) -> Result<Regions, IoError> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// Parses regions JSON (`path` only names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Regions, IoError> {
        let mut r: Regions = serde_json::from_str(text).map_err(|e| {
            IoError::format(
                path,
                format!(
                    "not a warpfit regions file: {e} (line {}, column {})",
                    e.line(),
                    e.column()
                ),
            )
        })?;
        r.validate().map_err(|m| IoError::format(path, m))?;
        r.source = Some(path.to_path_buf());
        Ok(r)
    }

    /// The JSON text of the file.
    pub fn to_json(&self) -> String {
        // a Vec of plain structs always serialises
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        crate::io::write_atomic(path, self.to_json().as_bytes())
    }

    /// How messages name the file.
    pub fn source_name(&self) -> String {
        self.source
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "regions".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Regions, String> {
        Regions::parse(Path::new("R.json"), text).map_err(|e| e.to_string())
    }

    #[test]
    fn the_interface_example_parses_and_round_trips() {
        let text = r#"{ "regions": [
            { "name": "bar",   "min": [0, 0, 0],  "max": [95, 20, 8],  "effects": ["curling"] },
            { "name": "tower", "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"], "frame": "turned" },
            { "name": "part",  "effects": ["shrinkage"] },
            { "name": "cube",  "body": 2, "effects": ["pincushion"], "margin": 0 }
        ] }"#;
        let r = parse(text).unwrap();
        assert_eq!(r.regions.len(), 4);
        assert_eq!(r.regions[1].frame, RegionFrame::Turned);
        assert_eq!(r.regions[1].frame.to_frame(), Frame::TurnedZ90);
        assert_eq!(r.regions[3].body, Some(2));
        assert_eq!(r.regions[3].margin, Some(0.0));
        assert_eq!(r.regions[2].cuboid(), None);
        assert_eq!(
            r.regions[0].cuboid(),
            Some(Cuboid {
                min: [0.0; 3],
                max: [95.0, 20.0, 8.0]
            })
        );
        let again = parse(&r.to_json()).unwrap();
        assert_eq!(again.regions, r.regions);
    }

    #[test]
    fn errors_name_the_file_and_the_region() {
        let cases = [
            (r#"{"regions": []}"#, "lists no regions"),
            (
                r#"{"regions": [{"name": "a", "min": [0,0,0], "effects": ["curling"]}]}"#,
                "region 1 ('a'): has `min` but no `max`",
            ),
            (
                r#"{"regions": [{"name": "a", "min": [0,0,5], "max": [1,1,5], "effects": ["curling"]}]}"#,
                "region 1 ('a'): is empty along Z",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curl"]}]}"#,
                "region 1 ('a'): effect 1: unknown effect 'curl'",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": []}]}"#,
                "lists no effects",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling", "curling"]}]}"#,
                "lists the effect 'curling' twice",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling"]}, {"name": "a", "effects": ["shrinkage"]}]}"#,
                "region 2 ('a'): the name is used twice",
            ),
            (
                r#"{"regions": [{"name": " ", "effects": ["curling"]}]}"#,
                "has an empty name",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling"], "margin": -1}]}"#,
                "margin -1",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling"], "frame": "sideways"}]}"#,
                "not a warpfit regions file",
            ),
            (r#"{"regions": [{"name": "a""#, "line 1"),
        ];
        for (text, want) in cases {
            let e = parse(text).unwrap_err();
            assert!(e.starts_with("R.json: "), "{e}");
            assert!(e.contains(want), "{text}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
}
