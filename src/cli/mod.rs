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
