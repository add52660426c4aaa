//! E57 (every point cloud, posed): read_e57.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("e57", data, |path| {
        let _ = warpfit::io::e57::read_e57(path);
    });
});
