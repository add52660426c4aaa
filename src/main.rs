//! `warpfit` — the command-line layer. It parses arguments, calls the library and reports;
//! all logic lives in the `warpfit` library (see `src/lib.rs`).
//!
//! Logging: the library never prints; its warnings, notes and diagnostics are `tracing`
//! events, which the subscriber of [`cli::log`] writes to standard error as plain lines
//! (`warning: …`, a note as itself, `warpfit serve: …` for the service). By default warnings
//! and warpfit's info events show; `-v` adds warpfit's debug events (the fit's stage timing,
//! the registration's and the segmentation's diagnostics, each line led by its target), `-vv`
//! its trace events, and `-q` shows errors only (in `fit` also no progress bar and no
//! summary). `RUST_LOG`, when set, is the filter instead of the flags, e.g.
//! `RUST_LOG=warpfit::fit=debug warpfit fit …` or `RUST_LOG=info,warpfit::scan=debug`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "warpfit",
    version,
    about = "Fit, explain and compensate the warpage of 3D-printed parts (mm)"
)]
struct Cli {
    /// More on stderr: -v warpfit's debug diagnostics, -vv its trace events (RUST_LOG, when
    /// set, replaces -v and -q).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    verbose: u8,
    /// Only errors on stderr: no warnings or notes (fit: no progress bar and no summary).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Read an STL or a scan and print what it holds.
    Info(cli::info::Args),
    /// The effect catalogue: parameters, orders, break-points, control points.
    Effects(cli::effects::Args),
    /// Write a reference part as STL.
    Part(cli::part::Args),
    /// Synthetic laser-line scan of a part warped by a recipe.
    Simulate(cli::simulate::Args),
    /// Register a scan to the CAD and fit the listed effects.
    Fit(cli::fit::Args),
    /// Write the pre-deformed (compensated) STL of a fit.
    Compensate(cli::compensate::Args),
    /// Compensation factors from prints made with and without pre-compensation.
    Calibrate(cli::calibrate::Args),
    /// Regress effect parameters against process factors of a study.
    Regress(cli::regress::Args),
    /// Predict parameters (with 90 % intervals) on a grid of process settings.
    Table(cli::table::Args),
    /// Propose regions (bodies and features, with their effects) from the CAD alone.
    Regions(cli::regions::Args),
    /// A production recipe: each region's effects predicted by the model at the settings.
    Recipe(cli::recipe::Args),
    /// The fitting service: HTTP API, job queue, fits store and web page.
    Serve(cli::serve::Args),
    /// Rigid registration alone (coarse search + robust ICP), no warpage model.
    Register(cli::register::Args),
    /// Signed distances of given points to a mesh.
    Distance(cli::distance::Args),
    /// A recipe's displacement at given points, and its effects' control nets.
    Field(cli::field::Args),
    /// The part as a recipe predicts it prints: the CAD refined and warped.
    Warp(cli::warp::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli::log::install(cli.verbose, cli.quiet);
    let result = match cli.command {
        Command::Info(a) => cli::info::run(a),
        Command::Effects(a) => cli::effects::run(a),
        Command::Part(a) => cli::part::run(a),
        Command::Simulate(a) => cli::simulate::run(a),
        Command::Fit(a) => cli::fit::run(a, cli.quiet),
        Command::Compensate(a) => cli::compensate::run(a),
        Command::Calibrate(a) => cli::calibrate::run(a),
        Command::Regress(a) => cli::regress::run(a),
        Command::Table(a) => cli::table::run(a),
        Command::Regions(a) => cli::regions::run(a),
        Command::Recipe(a) => cli::recipe::run(a),
        Command::Serve(a) => cli::serve::run(a),
        Command::Register(a) => cli::register::run(a),
        Command::Distance(a) => cli::distance::run(a),
        Command::Field(a) => cli::field::run(a),
        Command::Warp(a) => cli::warp::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // `warpfit … | head`: the reader wanted no more
        Err(e) if cli::out::is_stdout_closed(&e) => ExitCode::SUCCESS,
        Err(e) => {
            // one line: the error chain, outermost first (no backtrace even with RUST_BACKTRACE)
            let chain: &(dyn std::error::Error + 'static) = e.as_ref();
            eprintln!("warpfit: error: {}", warpfit::error::one_line(chain));
            ExitCode::from(1)
        }
    }
}
