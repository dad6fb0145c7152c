//! Turning an up-to-scale estimate into metres (PIPELINE.md, stage 5): a metric depth model
//! when one is configured, else the camera-height prior. The arithmetic is pure and lives in
//! [`huginn_core::scale`]; this is where the models plug in.

use crate::model::{DepthModel, PairError, PairEstimate, View};
use huginn_core::scale::{FloorFit, ScaleFit, fit_scale_to_camera_height, fit_scale_to_depth};

/// σ for `estimate` (whose first view is `a`), or `None` when nothing supports a scale: a
/// pure rotation, no depth samples, or no floor under the camera. The caller records the
/// absence; it never filters silently.
pub fn fit_scale<D: DepthModel + ?Sized>(
    estimate: &PairEstimate,
    a: &View,
    depth_model: Option<&mut D>,
    floor: &FloorFit,
) -> Result<Option<ScaleFit>, PairError> {
    let has_translation = estimate.pose.as_ref().is_some_and(|p| p.translation.is_some());
    if !has_translation || estimate.depth_samples.is_empty() {
        return Ok(None);
    }
    Ok(match depth_model {
        Some(model) => {
            let metric = model.depth(a)?;
            fit_scale_to_depth(&estimate.depth_samples, |u, v| metric.at(u, v))
        }
        // A level panorama's "down" is gravity; the view's rotation in it places the samples.
        None => fit_scale_to_camera_height(
            &estimate.depth_samples,
            &a.spec.intrinsics(),
            &a.spec.pano_from_camera(),
            floor,
        ),
    })
}
