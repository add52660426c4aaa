//! One file per subcommand: its clap arguments and a `run` that calls the library.
pub mod calibrate;
pub mod compensate;
pub mod distance;
pub mod effects;
pub mod field;
pub mod fit;
pub mod info;
pub mod part;
pub mod progress;
pub mod register;
pub mod regress;
pub mod serve;
pub mod simulate;
pub mod table;
pub mod warp;
