//! From a scan to the fitted effects: the rigid registration, the model check (lack of
//! fit), the free-form net, the joint fit of effects and poses, and the fit's report.

pub mod fitting;
pub mod freeform;
pub mod lack_of_fit;
pub mod registration;
pub mod report;
