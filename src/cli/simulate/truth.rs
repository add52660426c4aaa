//! The truth file of a simulated scan, shared by the part alone and the scene.

use warpfit::model::fitfile::{EffectRecord, FitFile, Registration, ViewRecord};
use warpfit::model::recipe::Recipe;

/// The truth file of a simulated scan: the recipe's effects (with their factors) as a fit
/// file, `registration` for the scan and its one view, and the scan's file name.
pub fn truth_file(
    recipe: &Recipe,
    registration: Registration,
    output: &std::path::Path,
    n_points: usize,
) -> (FitFile, String) {
    let effects = recipe
        .items
        .iter()
        .map(|item| {
            let mut rec = EffectRecord::from_instance(&item.instance);
            rec.factor = (item.factor != 1.0).then_some(item.factor);
            rec
        })
        .collect();
    let mut truth = FitFile::new(effects);
    truth.registration = registration;
    let scan_name = output
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    truth.views = vec![ViewRecord {
        scan: scan_name.clone(),
        registration,
        n_points: Some(n_points),
        n_inliers: None,
        rms: None,
    }];
    (truth, scan_name)
}
