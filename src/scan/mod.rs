//! A scan before the fit: the segmentation of a real one (table, fixtures, other objects,
//! the part's clusters) and the simulated ones (the laser-line scanner, scenes, scanned
//! meshes).

pub mod scan_mesh;
pub mod scene;
pub mod segment;
pub mod simulate;
