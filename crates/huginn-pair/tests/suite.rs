//! The contract every [`PairModel`] keeps, run against each implementation.
#![allow(dead_code)]

use huginn_pair::{PairModel, View};

/// `views`: at least three views of one scene, the first two overlapping.
pub fn pair_model_contract(model: &mut dyn PairModel, views: &[View]) {
    assert!(views.len() >= 3);
    assert!(model.threshold() > 0.0);
    assert!(!model.name().is_empty());

    // One estimate per pair, in order, each with the model's τ; a batch gives what single
    // calls give.
    let pairs: Vec<(&View, &View)> = vec![(&views[0], &views[1]), (&views[1], &views[2]), (&views[0], &views[2])];
    let batch = model.estimate_batch(&pairs).unwrap();
    assert_eq!(batch.len(), pairs.len());
    for (estimate, (a, b)) in batch.iter().zip(&pairs) {
        assert_eq!(estimate.threshold, model.threshold());
        assert!(estimate.confidence.is_finite());
        let single = model.estimate(a, b).unwrap();
        assert_eq!(single.pose, estimate.pose, "a batch and a single call disagree");
        assert_eq!(single.confidence, estimate.confidence);
        if let Some(pose) = &estimate.pose {
            let r = pose.rotation.matrix();
            assert!(
                (r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-6,
                "not a rotation: {r}"
            );
            assert!((r.determinant() - 1.0).abs() < 1e-6);
            if let Some(t) = pose.translation {
                assert!(t.iter().all(|v| v.is_finite()) && t.norm() > 0.0);
            }
        }
        // Depth samples lie in the first view and have positive depth and confidence.
        for s in &estimate.depth_samples {
            assert!(
                s.u >= -0.5 && s.v >= -0.5 && s.u <= a.spec.width as f64 && s.v <= a.spec.height as f64,
                "{s:?}"
            );
            assert!(s.depth > 0.0 && s.confidence > 0.0, "{s:?}");
        }
    }
    assert!(batch[0].overlapping(), "the first two views overlap: {:?}", batch[0]);

    // The caches only save work: after clearing them the answer is the same.
    model.clear_cache();
    let again = model.estimate(&views[0], &views[1]).unwrap();
    assert_eq!(again.pose, batch[0].pose);
    assert_eq!(again.confidence, batch[0].confidence);

    // An empty batch is fine.
    assert!(model.estimate_batch(&[]).unwrap().is_empty());
}
