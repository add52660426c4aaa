//! Regions: effects on sub-cuboids of a part (INTERFACE.md, "Regions"), the bodies of a CAD,
//! and the proposer of `warpfit regions`, which finds them from the CAD alone. CAD frame, mm.
//!
//! - [`file`]: the regions file, validated on load ([`Regions::load`]);
//! - [`bodies`]: the connected components of the CAD, numbered by their first triangle;
//! - [`resolve`]: regions placed on the CAD ([`Regions::resolve`] → [`ResolvedRegion`]), with
//!   their body, cuboid, frame and effects, and the conversion to effect instances;
//! - [`decompose`]: a body built from axis-aligned boxes as those boxes, and its cavities;
//! - [`features`]: each box classified (bar, wall, block) and each cavity's frame, with the
//!   effects the paper ties to that shape;
//! - [`propose`]: the proposed regions file of a CAD;
//! - [`material`]: the CAD's material as boxes, and recipes blended into it where an
//!   effect's margin reaches into a neighbouring feature.

pub mod bodies;
pub mod decompose;
pub mod features;
pub mod file;
pub mod material;
pub mod propose;
pub mod resolve;

pub use bodies::{bodies, Body};
pub use file::{RegionFrame, RegionSpec, Regions};
pub use material::{blend_recipe, material_boxes};
pub use propose::{propose, Proposal};
pub use resolve::{RegionsError, ResolvedRegion, REGION_TOLERANCE};
