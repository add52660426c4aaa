//! One file per subcommand: its clap arguments and a `run` that calls the library.
#[macro_use]
pub mod out;

pub mod calibrate;
pub mod compensate;
pub mod distance;
pub mod effects;
pub mod field;
pub mod fit;
pub mod info;
pub mod input;
pub mod part;
pub mod progress;
pub mod recipe;
pub mod regions;
pub mod register;
pub mod regress;
pub mod serve;
pub mod simulate;
pub mod simulate_scene;
pub mod table;
pub mod warp;
