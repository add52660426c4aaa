//! One file per subcommand: its clap arguments and a `run` that calls the library.
#[macro_use]
pub mod out;

pub mod calibrate;
pub mod compensate;
pub mod distance;
pub mod effects;
pub mod field;
pub mod fit;
pub mod info;
pub mod input;
pub mod log;
pub mod part;
pub mod progress;
pub mod recipe;
pub mod regions;
pub mod register;
pub mod regress;
pub mod serve;
pub mod simulate;
pub mod table;
pub mod warp;

/// Effects and compensation need a closed CAD (inside and outside, signed distances, a
/// volume); registration and distances work on an open reference too (a scanned master
/// part, a reconstruction). The one-line error names the file and what needs it.
pub fn require_closed_cad(
    path: &std::path::Path,
    mesh: &warpfit::geometry::mesh::TriMesh,
    needed_by: &str,
) -> anyhow::Result<()> {
    if mesh.is_closed() {
        return Ok(());
    }
    anyhow::bail!(
        "{}: the CAD is an open mesh ({} open edges): {needed_by} need a closed CAD (warpfit register and warpfit distance work on open references)",
        path.display(),
        mesh.open_edge_count()
    )
}

/// An output the command writes at its end (after a fit, say) must have a folder to go
/// into: checked before the work, so that a typo does not cost the run. The one-line error
/// names the file and the option.
pub fn require_output_folder(path: &std::path::Path, option: &str) -> anyhow::Result<()> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => anyhow::bail!(
            "{}: {option}: the folder {} does not exist",
            path.display(),
            dir.display()
        ),
        _ => Ok(()),
    }
}

/// A count of points to keep that is at least 1 (`--deviations-max`).
pub fn parse_at_least_one(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => {
            Err("0 keeps no point: give at least 1 (leave the option out for every point)".into())
        }
        Ok(n) => Ok(n),
        Err(e) => Err(format!("'{text}' is not a count of points: {e}")),
    }
}
