//! Fit files and recipes (the same JSON): FitFile::read, then the recipe made of it as
//! `warpfit warp/simulate/field` do (Recipe::from_fit) and as compensation does
//! (Recipe::from_fit_known), and the pose.
#![no_main]
use libfuzzer_sys::fuzz_target;
use warpfit::{FitFile, Recipe};

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("json", data, |path| {
        if let Ok(fit) = FitFile::read(path) {
            let _ = Recipe::from_fit(&fit, path);
            let _ = Recipe::from_fit_known(&fit);
        }
    });
});
