//! Profiler height grids (one row per profile): grid_shape and parse_grid.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = warpfit::io::grid::grid_shape(text);
    let spec = warpfit::io::GridSpec::new(0.05, 0.1, 0.001).expect("a valid pitch");
    let _ = warpfit::io::grid::parse_grid(text, &spec);
});
