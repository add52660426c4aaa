//! One file per subcommand: its clap arguments and a `run` that calls the library.
pub mod calibrate;
pub mod compensate;
pub mod effects;
pub mod fit;
pub mod info;
pub mod part;
pub mod regress;
pub mod simulate;
pub mod table;
