//! Reading and writing files: meshes (STL), scans (PLY, PCD, E57, XYZ text, height grids,
//! scanned meshes as STL, PLY or OBJ, whose vertices are the measurements, area-weighted),
//! and the atomic write that every output goes through. Every reader validates; errors name
//! the file and where. Lengths are scaled into mm as they are read ([`units::LengthUnit`]).

use std::io::Write;
use std::path::Path;

use crate::error::IoError;

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so
/// that a failure never leaves a half-written file behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Like [`write_atomic`], with a writer callback (for large outputs).
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<&mut std::fs::File>) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".warpfit-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| IoError::io(path, e))?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        write(&mut w).map_err(|e| IoError::io(path, e))?;
        w.flush().map_err(|e| IoError::io(path, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| IoError::io(path, e))?;
    make_readable(tmp.as_file()).map_err(|e| IoError::io(path, e))?;
    tmp.persist(path).map_err(|e| IoError::io(path, e.error))?;
    Ok(())
}

pub mod e57;
pub mod grid;
mod lzf;
pub mod obj;
pub mod pcd;
pub mod ply;
pub mod scan;
mod scan_formats;
pub mod stl;
mod stl_ascii;
pub mod surface;
pub mod units;
pub mod weights;
pub mod xyz;

pub use grid::GridSpec;
pub use ply::write_ply;
pub use scan::{scan_format, E57Mode, ScanFormat, ScanOptions, ScanRead, ScanSource, ScanView};
pub use scan_formats::{read_scan, read_scan_with};
pub use stl::{write_stl, MeshRead};
pub use units::LengthUnit;
pub use weights::{PointWeights, Source};

/// Reads the nominal CAD: an STL, binary or ASCII, validated (see [`stl`]), in mm.
pub fn read_mesh(path: &Path) -> Result<MeshRead, IoError> {
    stl::read_stl(path)
}

/// Reads the nominal CAD from an STL whose coordinates are in `units`, scaled into mm.
pub fn read_mesh_in(path: &Path, units: LengthUnit) -> Result<MeshRead, IoError> {
    let mut read = stl::read_stl(path)?;
    let k = units.mm_per_unit();
    if k != 1.0 {
        read.mesh = read
            .mesh
            .map_vertices(|p| crate::geometry::Point3::from(p.coords * k))
            .map_err(|e| IoError::format(path, format!("scaled from {units} to mm: {e}")))?;
    }
    Ok(read)
}

/// Whether `path` names a mesh (an `.stl`, any case) rather than a scan.
pub fn is_mesh_path(path: &Path) -> bool {
    scan::extension(path).as_deref() == Some("stl")
}

/// tempfile creates its files 0600; an output is an ordinary file (rw-r--r--).
pub fn make_readable(file: &std::fs::File) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(std::fs::Permissions::from_mode(0o644))?;
    }
    #[cfg(not(unix))]
    let _ = file;
    Ok(())
}
