//! Wavefront OBJ meshes: parse_obj.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = warpfit::io::obj::parse_obj(data);
});
