//! Regions of a part (INTERFACE.md "Regions"): sub-cuboids of the CAD frame, each with the
//! effects that act on it. [`file`] reads the regions file and turns it into the fit's
//! effect specifications ([`crate::fitting::EffectSpec`]).

pub mod file;

pub use file::{Region, RegionsFile};
