//! # warpfit — fit, explain and compensate the warpage of 3D-printed parts
//!
//! The method is that of Schmutzler, Zimmermann & Zaeh (CIRP CMS 2015): warpage effects are
//! described by trivariate B-spline free-form deformations (FFDs) with a few physical
//! parameters; fitting them to a scan says *how* a part warped, and negating (or inverting)
//! them gives the pre-deformed geometry to print. Units are millimetres everywhere; frames
//! are named (scan frame, CAD frame = printer frame for parts printed lying flat).
//!
//! The pipeline, module by module:
//!
//! 1. [`io`] — read the nominal CAD (STL) and the scan (PLY, XYZ, E57); read and write fit
//!    files and recipes. [`mesh`] holds a validated triangle mesh.
//! 2. [`bspline`], [`ffd`] — B-spline bases in the paper's convention and the FFD of eq. (1).
//! 3. [`effects`] — the five effect models of `EFFECTS.md` behind one trait, and
//!    [`recipe`] — several effect instances superposed.
//! 4. [`parts`], [`simulate`] — reference parts and a laser-line scanner simulator;
//!    [`scene`] — simulated scenes (table, fixtures, other parts, any pose, handheld).
//! 5. [`segment`] — input conditioning of a scan: the table, other objects and the part's
//!    cluster(s), before [`registration`] and the [`fitting`].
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
