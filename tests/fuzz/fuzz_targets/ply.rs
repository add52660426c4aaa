//! PLY (ASCII and binary, points and meshes): read_ply and read_ply_mesh.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("ply", data, |path| {
        let _ = warpfit::io::ply::read_ply(path);
        let _ = warpfit::io::ply::read_ply_mesh(path);
    });
});
