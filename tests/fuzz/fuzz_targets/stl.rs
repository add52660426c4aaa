//! STL (binary and ASCII), validated into a mesh: read_stl.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("stl", data, |path| {
        let _ = warpfit::io::stl::read_stl(path);
    });
});
