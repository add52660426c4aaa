//! What the fuzz targets share: the input written to a file, for the readers that only take
//! a path (the library's API is not changed for fuzzing).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A folder of this process's own under the system's temporary folder (the pid in its name,
/// so that libFuzzer's parallel jobs never share a file).
fn own_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("warpfit-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("the fuzz input's temporary folder");
        dir
    })
}

/// Writes `data` to `input.EXT` in this process's folder and calls `read` with its path.
pub fn with_file<T>(ext: &str, data: &[u8], read: impl FnOnce(&Path) -> T) -> T {
    let path = own_dir().join(format!("input.{ext}"));
    std::fs::write(&path, data).expect("the fuzz input written to its file");
    read(&path)
}
