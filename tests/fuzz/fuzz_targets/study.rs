//! The CSV tables of production: a study (Study::parse_csv), a re-print table
//! (calibrate::parse_reprints) and a settings grid (regression::table::parse_grid).
#![no_main]
use libfuzzer_sys::fuzz_target;
use warpfit::produce::{calibrate, regression};

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.csv");
    let _ = regression::Study::parse_csv(path, data);
    let _ = calibrate::parse_reprints(path, data);
    let _ = regression::table::parse_grid(path, data);
});
