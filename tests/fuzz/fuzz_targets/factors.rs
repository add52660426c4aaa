//! Factors: a FACTORS.json (Calibration::read), a factor list `NAME=F,…`
//! (compensation::parse_factor_list) and production settings `material=…,…`
//! (production::Settings::parse).
#![no_main]
use libfuzzer_sys::fuzz_target;
use warpfit::produce::{calibrate::Calibration, compensation, production::Settings};

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("json", data, |path| {
        if let Ok(c) = Calibration::read(path) {
            let _ = c.factor_map();
        }
    });
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = compensation::parse_factor_list(text);
        let _ = Settings::parse(text);
    }
});
