//! Regions files (JSON): Regions::parse.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = std::path::Path::new("fuzz.regions.json");
    let _ = warpfit::model::regions::Regions::parse(path, text);
});
