//! The regions file (JSON, INTERFACE.md "Regions"): a list of regions, each a cuboid of the
//! CAD frame (mm; without `min`/`max` the bounding box of its body), the effects that act on
//! it, optionally `"frame": "turned"` (90° about Z, EFFECTS.md §2) and the `body` it lies in.
//! [`RegionsFile::effect_specs`] turns it into what the fit takes: one
//! [`EffectSpec`] per effect of each region, named after the region.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::effects::{effect_by_name, Frame};
use crate::error::IoError;
use crate::fitting::EffectSpec;
use crate::geometry::Cuboid;

/// One region of the file, as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    pub name: String,
    /// Lower corner in the CAD frame (mm); with `max`, or neither (the body's bounding box).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<[f64; 3]>,
    /// The body (connected component of the CAD, from 0) the region lies in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<usize>,
    /// Effect names of INTERFACE.md.
    pub effects: Vec<String>,
    /// `cad` (default) or `turned` (90° about Z; `turned_z90` is accepted too).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<String>,
}

/// A regions file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionsFile {
    pub regions: Vec<Region>,
}

impl Region {
    /// The region's frame; an unknown name is an error naming it.
    pub fn frame(&self) -> Result<Frame, String> {
        match self.frame.as_deref() {
            None | Some("cad") => Ok(Frame::Cad),
            Some("turned") | Some("turned_z90") => Ok(Frame::TurnedZ90),
            Some(f) => Err(format!("frame '{f}' is neither 'cad' nor 'turned'")),
        }
    }

    /// The region's cuboid: its `min`/`max`, or `body_box` where it has neither.
    pub fn cuboid(&self, body_box: &Cuboid) -> Result<Cuboid, String> {
        match (self.min, self.max) {
            (Some(min), Some(max)) => Cuboid::new(min, max).map_err(|e| e.to_string()),
            (None, None) => Ok(*body_box),
            _ => Err("give both 'min' and 'max', or neither (the body's bounding box)".into()),
        }
    }
}

impl RegionsFile {
    /// Parses the text of a regions file; errors say what is wrong (not where it came from).
    pub fn parse(text: &str) -> Result<RegionsFile, String> {
        let file: RegionsFile = serde_json::from_str(text).map_err(|e| {
            format!(
                "not a regions file: {e} (line {}, column {})",
                e.line(),
                e.column()
            )
        })?;
        file.validate()?;
        Ok(file)
    }

    /// Reads a regions file; errors name the file and what is wrong.
    pub fn read(path: &Path) -> Result<RegionsFile, IoError> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
        RegionsFile::parse(&text).map_err(|m| IoError::format(path, m))
    }

    /// Names unique and non-empty, effects known and listed once per region, frames known,
    /// cuboids valid where given.
    pub fn validate(&self) -> Result<(), String> {
        if self.regions.is_empty() {
            return Err("the regions list is empty: give at least one region".into());
        }
        for (i, r) in self.regions.iter().enumerate() {
            let at = |m: String| format!("region {i} ('{}'): {m}", r.name);
            if r.name.trim().is_empty() {
                return Err(format!("region {i}: the name is empty"));
            }
            if self.regions[..i].iter().any(|o| o.name == r.name) {
                return Err(at("the name is used twice".into()));
            }
            if r.effects.is_empty() {
                return Err(at("no effects listed".into()));
            }
            for (k, e) in r.effects.iter().enumerate() {
                effect_by_name(e).map_err(|err| at(err.to_string()))?;
                if r.effects[..k].contains(e) {
                    return Err(at(format!("effect '{e}' is listed twice")));
                }
            }
            r.frame().map_err(at)?;
            if r.min.is_some() || r.max.is_some() {
                let unit = Cuboid::new([0.0; 3], [1.0; 3]).map_err(|e| e.to_string())?;
                r.cuboid(&unit).map_err(at)?;
            }
        }
        Ok(())
    }

    /// The fit's effect specifications for a CAD of one body whose bounding box is
    /// `cad_box`: each region's effects on its cuboid, in its frame, named after it. A
    /// region on another body than 0 is an error (the single-part fit has one body).
    pub fn effect_specs(&self, cad_box: &Cuboid) -> Result<Vec<EffectSpec>, String> {
        self.validate()?;
        let mut out = Vec::new();
        for (i, r) in self.regions.iter().enumerate() {
            if let Some(b) = r.body.filter(|b| *b != 0) {
                return Err(format!(
                    "region {i} ('{}'): body {b}, but this fit takes one rigid part (body 0)",
                    r.name
                ));
            }
            let cuboid = r
                .cuboid(cad_box)
                .map_err(|m| format!("region '{}': {m}", r.name))?;
            let frame = r.frame()?;
            for e in &r.effects {
                let mut s = EffectSpec::on(e, &cuboid);
                s.frame = frame;
                s.region = Some(r.name.clone());
                s.body = r.body;
                out.push(s);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{ "regions": [
        { "name": "bar",   "min": [0, 0, 0],  "max": [95, 20, 8],  "effects": ["curling"] },
        { "name": "tower", "min": [25, 0, 8], "max": [50, 20, 30], "effects": ["trapezoid"],
          "frame": "turned" },
        { "name": "part",  "effects": ["shrinkage"] }
    ] }"#;

    fn cad_box() -> Cuboid {
        Cuboid::new([0.0; 3], [95.0, 20.0, 30.0]).unwrap()
    }

    /// The example of INTERFACE.md: one spec per effect, on its cuboid (the bounding box
    /// where none is given), in its frame, named after its region.
    #[test]
    fn the_interface_example_gives_named_specs() {
        let f = RegionsFile::parse(EXAMPLE).unwrap();
        let s = f.effect_specs(&cad_box()).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[0].effect, "curling");
        assert_eq!(s[0].region.as_deref(), Some("bar"));
        assert_eq!(s[0].cuboid.max, [95.0, 20.0, 8.0]);
        assert_eq!(s[0].frame, Frame::Cad);
        assert_eq!(s[1].cuboid.min, [25.0, 0.0, 8.0]);
        assert_eq!(s[1].frame, Frame::TurnedZ90);
        assert_eq!(s[2].cuboid, cad_box());
        assert_eq!(s[2].region.as_deref(), Some("part"));
    }

    /// Each mistake is an error that says which region and what is wrong.
    #[test]
    fn bad_files_are_rejected_with_the_region_named() {
        let cases = [
            (r#"{"regions": []}"#, "empty"),
            (
                r#"{"regions": [{"name": "a", "effects": []}]}"#,
                "'a'): no effects",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curl"]}]}"#,
                "curl",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling", "curling"]}]}"#,
                "'curling' is listed twice",
            ),
            (
                r#"{"regions": [{"name": "a", "effects": ["curling"]}, {"name": "a", "effects": ["trapezoid"]}]}"#,
                "used twice",
            ),
            (
                r#"{"regions": [{"name": "a", "min": [0,0,0], "effects": ["curling"]}]}"#,
                "both 'min' and 'max'",
            ),
            (
                r#"{"regions": [{"name": "a", "min": [0,0,0], "max": [1,0,1], "effects": ["curling"]}]}"#,
                "'a')",
            ),
            (
                r#"{"regions": [{"name": "a", "frame": "sideways", "effects": ["curling"]}]}"#,
                "sideways",
            ),
            (
                r#"{"regions": [{"name": "", "effects": ["curling"]}]}"#,
                "name is empty",
            ),
            (r#"{"regions": [{"nom": "a"}]}"#, "not a regions file"),
            ("", "not a regions file"),
        ];
        for (text, want) in cases {
            let e = RegionsFile::parse(text).unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
        let other_body = RegionsFile::parse(
            r#"{"regions": [{"name": "c", "body": 2, "effects": ["pincushion"]}]}"#,
        )
        .unwrap();
        let e = other_body.effect_specs(&cad_box()).unwrap_err();
        assert!(e.contains("body 2"), "{e}");
    }

    /// Reading names the file.
    #[test]
    fn read_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("warpfit-regions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.json");
        std::fs::write(&p, "{").unwrap();
        let e = RegionsFile::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad.json") && e.contains("not a regions file"),
            "{e}"
        );
        std::fs::write(&p, EXAMPLE).unwrap();
        assert_eq!(RegionsFile::read(&p).unwrap().regions.len(), 3);
        std::fs::remove_dir_all(&dir).ok();
    }
}
