//! # warpfit — fit, explain and compensate the warpage of 3D-printed parts
//!
//! The method is that of Schmutzler, Zimmermann & Zaeh (CIRP CMS 2015): warpage effects are
//! described by trivariate B-spline free-form deformations (FFDs) with a few physical
//! parameters; fitting them to a scan says *how* a part warped, and negating (or inverting)
//! them gives the pre-deformed geometry to print. Units are millimetres everywhere; frames
//! are named (scan frame, CAD frame = printer frame for parts printed lying flat).
//!
//! ## The map
//!
//! The modules are the layers of the data's way, from the bottom up; a layer imports only
//! from the layers below it (`tests/house.rs` keeps it so):
//!
//! | layer | what it holds | where to add |
//! |---|---|---|
//! | [`error`], [`stats`], [`progress`] | the errors every layer returns, robust statistics, progress reporting | |
//! | [`geometry`] | points, cuboids, meshes, B-spline bases, the FFD of the paper's eq. (1), distances to a mesh | a geometric primitive |
//! | [`io`] | readers and writers: STL, PLY, PCD, E57, XYZ, OBJ, height grids; units; the atomic write | a scanner's format |
//! | [`model`] | what a part and its warpage are: the effects behind one trait, recipes, regions, the fit file, reference parts | an effect model |
//! | [`scan`] | a scan before the fit: segmentation (table, fixtures, clusters), the scanner simulator and scenes | a segmentation rule |
//! | [`fit`] | registration, the joint nonlinear least-squares fit, lack of fit, the free-form net, the fit's report | a fit stage |
//! | [`produce`] | compensation (pre-deformed STL), calibration, regression against process factors, production recipes | a compensation method |
//! | [`plot`] | the PNG plots: deviation maps, profiles, regressions, scenes | a plot |
//! | [`serve`] | `warpfit serve`: the HTTP service, its job queue and store | a route |
//!
//! The binary (`src/main.rs` and `src/cli/`, one file per subcommand) sits on top.
//!
//! ## The library in a few calls
//!
//! ```no_run
//! use std::path::Path;
//! use warpfit::progress::NoProgress;
//!
//! let cad = warpfit::read_mesh(Path::new("scans/bar-curl.stl"))?.mesh;
//! let points = warpfit::read_scan(Path::new("scans/bar-curl.ply"))?;
//! let views = [warpfit::View { name: "bar-curl.ply".into(), points, weights: None, initial: None }];
//! let fit = warpfit::fit(&cad, &views, &["curling".into()], &warpfit::FitOptions::default(), &NoProgress)?;
//! for e in &fit.effects {
//!     println!("{} {:?} ± {:?}", e.instance.effect().name(), e.instance.params(), e.std_error);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The user guide (formats, fitting, lack of fit, compensation, regions, the service) is
//! `GUIDE.md`; the normative effect models and interfaces are `docs/EFFECTS.md` and
//! `docs/INTERFACE.md`.
pub mod error;
pub mod fit;
pub mod geometry;
pub mod io;
pub mod model;
pub mod plot;
pub mod produce;
pub mod progress;
pub mod scan;
pub mod serve;
pub mod stats;

pub use error::{IoError, ModelError};
pub use fit::fitting::{fit, fit_effects, EffectSpec, Fit, FitError, FitOptions, View};
pub use geometry::mesh::TriMesh;
pub use io::{read_mesh, read_scan, read_scan_with, write_stl, ScanOptions};
pub use model::effects::{catalogue, effect_by_name, Effect, EffectInstance};
pub use model::fitfile::FitFile;
pub use model::recipe::Recipe;
pub use produce::compensation::{compensate, CompensateOptions, Compensated, Method};
pub use produce::regression::{regress, ModelFile, Study};
