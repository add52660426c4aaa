//! Plain-text point clouds (XYZ, blank- or comma-separated CSV): read_xyz.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("xyz", data, |path| {
        let _ = warpfit::io::xyz::read_xyz(path);
    });
});
