//! From fits to what is printed: compensation (pre-deformed STL), calibration factors from
//! re-prints, regression against process factors, and production recipes.

pub mod calibrate;
pub mod compensation;
pub mod production;
pub mod regression;
