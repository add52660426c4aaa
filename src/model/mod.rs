//! What a part and its warpage are: the effect models and their recipes, the fit file, the
//! reference and composite parts, and the regions of a part. The types every later stage
//! shares.

pub mod composites;
pub mod effects;
pub mod fitfile;
pub mod parts;
pub mod recipe;
pub mod regions;
