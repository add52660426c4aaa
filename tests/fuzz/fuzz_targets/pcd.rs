//! PCD (ascii, binary, binary_compressed through the LZF decoder): parse_pcd.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = warpfit::io::pcd::parse_pcd(data);
});
