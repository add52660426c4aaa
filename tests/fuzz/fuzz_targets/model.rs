//! Production model files (JSON of `warpfit model`): ModelFile::read.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("json", data, |path| {
        let _ = warpfit::produce::regression::ModelFile::read(path);
    });
});
