//! The options of every command that reads scans or a CAD: units, height-grid pitches,
//! E57 views. They only build the library's [`ScanOptions`]; the reading is the library's.

use std::path::Path;

use warpfit::io::{E57Mode, GridSpec, LengthUnit, MeshRead, ScanOptions, ScanRead};

/// How to read the scans.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ScanInput {
    /// Unit of the scan's coordinates: mm, m or in [default: the format's own: m for E57,
    /// mm for every other format].
    #[arg(long, value_name = "UNIT")]
    pub scan_units: Option<LengthUnit>,
    /// Read text scans as laser-profiler height grids (one profile per row): point (c·DX,
    /// r·DY, h·DZ) for the height h in row r, column c; DZ scales the raw heights [default
    /// DZ 1].
    #[arg(long, value_name = "DX,DY[,DZ]")]
    pub grid_pitch: Option<GridSpec>,
    /// Raw grid values that mean "no height", comma-separated, or `none` [default: 0, the
    /// profiler's value where the laser saw nothing].
    #[arg(long, value_name = "LIST", requires = "grid_pitch")]
    pub grid_invalid: Option<String>,
}

impl ScanInput {
    /// The library's options, with `e57` for E57 files of several scans.
    pub fn options(&self, e57: E57Mode) -> anyhow::Result<ScanOptions> {
        let mut grid = self.grid_pitch.clone();
        if let (Some(g), Some(list)) = (&mut grid, &self.grid_invalid) {
            g.invalid = if list.trim().eq_ignore_ascii_case("none") {
                vec![]
            } else {
                list.split(',')
                    .map(|v| {
                        v.trim().parse::<f64>().map_err(|_| {
                            anyhow::anyhow!("--grid-invalid: '{}' is not a number", v.trim())
                        })
                    })
                    .collect::<anyhow::Result<_>>()?
            };
        }
        Ok(ScanOptions {
            units: self.scan_units,
            grid,
            e57,
        })
    }

    /// Reads one scan with these options, its warnings logged.
    pub fn read(&self, path: &Path, e57: E57Mode) -> anyhow::Result<ScanRead> {
        let read = warpfit::io::read_scan_with(path, &self.options(e57)?)?;
        for w in &read.warnings {
            tracing::warn!(file = %path.display(), "{}: {w}", path.display());
        }
        Ok(read)
    }

    /// Reads one scan as a single list of points (E57 scans merged).
    pub fn read_points(&self, path: &Path) -> anyhow::Result<Vec<warpfit::geometry::Point3>> {
        Ok(self.read(path, E57Mode::Merged)?.merged_points())
    }
}

/// How to read the CAD.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct CadInput {
    /// Unit of the CAD's coordinates: mm, m or in [default: mm].
    #[arg(long, value_name = "UNIT")]
    pub cad_units: Option<LengthUnit>,
}

impl CadInput {
    /// Reads an STL mesh in these units, scaled into mm, its warnings logged.
    pub fn read(&self, path: &Path) -> anyhow::Result<MeshRead> {
        let read = warpfit::io::read_mesh_in(path, self.cad_units.unwrap_or_default())?;
        for w in &read.warnings {
            tracing::warn!(file = %path.display(), "{}: {w}", path.display());
        }
        Ok(read)
    }
}
