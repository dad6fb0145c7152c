//! The no-weights estimator against ground truth: synthetic scenes of every kind, pure
//! rotations, and the real street panoramas.

mod common;
mod suite;

use common::*;
use huginn_core::ViewSpec;
use huginn_pair::sift::{SiftEstimator, SiftSettings};
use huginn_pair::{PairModel, View};
use huginn_synth::SceneKind;
use std::sync::Arc;

fn estimator() -> SiftEstimator {
    SiftEstimator::new(SiftSettings::default()).unwrap()
}

/// The contract every pair model keeps (tests/suite.rs), on synthetic views.
#[test]
fn sift_keeps_the_pair_model_contract() {
    let truth = scene(SceneKind::Street, 11, 4.0, 1);
    let mut views = Views::new(&truth);
    let spec = ViewSpec::square(0.0, 0.0, 90.0, 256);
    let list: Vec<View> = (0..3).map(|i| views.get(i, spec)).collect();
    suite::pair_model_contract(&mut estimator(), &list);
}

/// A batch spreads its views and pairs over the cores; what it returns must be exactly what
/// the pairs give one at a time, in order, poses, depth samples and evidence alike, however
/// the work was scheduled (run twice), and with views repeated within the batch.
#[test]
fn sift_batches_give_what_single_calls_give() {
    let truth = scene(SceneKind::Room, 6, 4.0, 1);
    let labelled = pairs(&truth, &[1, 2], 256, 1);
    let batch: Vec<(&View, &View)> = labelled.iter().take(40).map(|p| (&p.a, &p.b)).collect();
    let alone: Vec<_> = batch.iter().map(|(a, b)| estimator().estimate(a, b).unwrap()).collect();
    assert!(
        alone.iter().filter(|e| e.overlapping()).count() >= 3,
        "too few overlapping pairs to compare"
    );
    let mut model = estimator();
    for run in 0..2 {
        let together = model.estimate_batch(&batch).unwrap();
        assert_eq!(together.len(), alone.len());
        for (k, (t, a)) in together.iter().zip(&alone).enumerate() {
            assert_eq!(t, a, "run {run}, pair {k} ({})", labelled[k].label);
        }
        model.clear_cache();
    }
}

/// Several seeds of every scene kind; consecutive frames and frames two apart (1 fps walking
/// at 1.3 m/s: 1.3 m and 2.6 m baselines), all 16 heading combinations, so most pairs do
/// not overlap. Positives: both views see at least 30% of each other; negatives: under 5%.
#[test]
fn sift_finds_overlapping_synthetic_pairs_with_accurate_poses() {
    let mut model = estimator();
    let tau = model.threshold();
    let (mut positives, mut negatives, mut detected_pos, mut detected_neg) = (0, 0, 0, 0);
    let (mut rotation_errors, mut direction_errors) = (Vec::new(), Vec::new());
    let mut report = Vec::new();
    for kind in [SceneKind::Room, SceneKind::Street, SceneKind::Loop] {
        for seed in [3, 4] {
            let truth = scene(kind, seed, 8.0, 1);
            for p in pairs(&truth, &[1, 2], 512, 2) {
                let e = model.estimate(&p.a, &p.b).unwrap();
                let overlap = p.truth.overlap;
                if overlap >= 0.3 {
                    positives += 1;
                    if e.overlapping() {
                        detected_pos += 1;
                        let pose = e.pose.unwrap();
                        rotation_errors.push(rotation_error_deg(&pose.rotation, &p.truth.rotation));
                        if let Some(t) = pose.translation {
                            direction_errors.push(direction_error_deg(&t, &p.truth.translation_m));
                        }
                    } else {
                        report.push(format!("missed ({overlap:.2}, μ {}): {}", e.confidence, p.label));
                    }
                } else if overlap < 0.05 {
                    negatives += 1;
                    if e.overlapping() {
                        detected_neg += 1;
                        report.push(format!("false ({overlap:.2}, μ {}): {}", e.confidence, p.label));
                    }
                }
            }
            model.clear_cache();
        }
    }
    let recall = detected_pos as f64 / positives as f64;
    let precision = detected_pos as f64 / (detected_pos + detected_neg) as f64;
    let (rotation, direction) = (median(rotation_errors), median(direction_errors));
    eprintln!(
        "τ {tau}: {positives} overlapping, {negatives} non-overlapping pairs; recall {recall:.3}, precision {precision:.3}, \
         median rotation error {rotation:.2}°, median translation-direction error {direction:.2}°\n{}",
        report.join("\n")
    );
    assert!(
        positives >= 80 && negatives >= 200,
        "test set too small: {positives} / {negatives}"
    );
    assert!(recall >= 0.9, "recall {recall:.3}");
    assert!(precision >= 0.95, "precision {precision:.3}");
    assert!(rotation <= 0.5, "median rotation error {rotation:.2}°");
    assert!(direction <= 3.0, "median translation-direction error {direction:.2}°");
}

/// Two views of one panorama are a pure rotation: the estimator must say there is no
/// baseline and get the rotation from the homography, not return a random direction.
#[test]
fn sift_recognises_pure_rotations() {
    let truth = scene(SceneKind::Street, 5, 2.0, 1);
    let mut views = Views::new(&truth);
    let mut model = estimator();
    for (yaw_a, yaw_b, pitch_b) in [(0.0, 25.0, 0.0), (90.0, 60.0, 10.0), (200.0, 240.0, -5.0)] {
        let (sa, sb) = (
            ViewSpec::square(yaw_a, 0.0, 90.0, 320),
            ViewSpec::square(yaw_b, pitch_b, 90.0, 320),
        );
        let (a, b) = (views.get(0, sa), views.get(0, sb));
        let e = model.estimate(&a, &b).unwrap();
        assert!(e.overlapping(), "{yaw_a}→{yaw_b}: {e:?}");
        let pose = e.pose.unwrap();
        assert_eq!(
            pose.translation, None,
            "{yaw_a}→{yaw_b}: a rotation reported as a translation: {e:?}"
        );
        let error = rotation_error_deg(&pose.rotation, &huginn_core::camera::relative_rotation(&sa, &sb));
        assert!(error < 0.2, "{yaw_a}→{yaw_b}: rotation error {error:.3}°");
        assert!(e.depth_samples.is_empty(), "a rotation has no depth");
    }
}

/// Translations are never mistaken for rotations, even at the shortest synthetic baseline.
#[test]
fn sift_keeps_short_baselines_as_translations() {
    let truth = scene(SceneKind::Street, 6, 4.0, 4); // 0.33 m between frames
    let mut views = Views::new(&truth);
    let mut model = estimator();
    for yaw in [0.0, 90.0, 270.0] {
        let spec = ViewSpec::square(yaw, 0.0, 90.0, 320);
        let (a, b) = (views.get(4, spec), views.get(5, spec));
        let e = model.estimate(&a, &b).unwrap();
        let pose = e.pose.expect("a pose");
        assert!(pose.translation.is_some(), "yaw {yaw}: {e:?}");
        assert!(!e.depth_samples.is_empty());
    }
}

/// The real street pair: the two panoramas share their heading and were taken a few metres
/// apart along the road (the yaw 0/180 axis). Views at the same heading overlap, the
/// rotation is near zero and the translation runs along the road.
#[test]
fn sift_on_the_real_street_pair() {
    let load = |name: &str| huginn_media::load_image(huginn_tests::shared_media(name)).unwrap();
    let (pano_a, pano_b) = (load("street_pano_a.jpg"), load("street_pano_b.jpg"));
    let mut model = estimator();
    for yaw in [0.0, 180.0] {
        let spec = ViewSpec::square(yaw, 0.0, 90.0, 512);
        let a = View::new(0, spec, Arc::new(huginn_core::project(&pano_a, spec).unwrap())).unwrap();
        let b = View::new(1, spec, Arc::new(huginn_core::project(&pano_b, spec).unwrap())).unwrap();
        let e = model.estimate(&a, &b).unwrap();
        assert!(e.overlapping(), "yaw {yaw}: {e:?}");
        let pose = e.pose.unwrap();
        let rotation = huginn_core::camera::rotation_angle_deg(&pose.rotation);
        assert!(rotation < 3.0, "yaw {yaw}: rotation {rotation:.2}°");
        let t = pose.translation.expect("a translation");
        // The road in this view's camera frame is its optical axis (z).
        let off_road = t.z.abs().clamp(0.0, 1.0).acos().to_degrees();
        assert!(
            off_road < 20.0,
            "yaw {yaw}: translation {t:?} is {off_road:.1}° off the road"
        );
    }
}

/// A depth model that reads the synthetic truth: test-only, to check the depth-model path
/// of the scale fit without weights.
struct TruthDepth<'a>(&'a huginn_synth::Truth);

impl huginn_pair::DepthModel for TruthDepth<'_> {
    fn name(&self) -> String {
        "truth-depth-oracle (test only)".into()
    }
    fn depth(&mut self, view: &View) -> Result<huginn_pair::DepthMap, huginn_pair::PairError> {
        let frame = &self.0.frames[view.key.source as usize];
        Ok(huginn_pair::DepthMap {
            width: view.spec.width,
            height: view.spec.height,
            metres: self.0.depth_view(frame, &view.spec),
        })
    }
}

/// Metric scale on consecutive synthetic frames, looking along and across the walk: the
/// camera-height prior (floor fit) within 10% and a depth oracle within 3%, as the median
/// relative error of the metric baseline.
#[test]
fn metric_scale_from_camera_height_and_from_depth() {
    let mut model = estimator();
    let floor = huginn_core::scale::FloorFit {
        camera_height_m: 1.6,
        ..Default::default()
    };
    let (mut height_errors, mut depth_errors, mut unscaled) = (Vec::new(), Vec::new(), 0);
    for kind in [SceneKind::Room, SceneKind::Street, SceneKind::Loop] {
        let truth = scene(kind, 7, 6.0, 1);
        let mut views = Views::new(&truth);
        for i in 0..5u64 {
            for yaw in [0.0, 90.0, 180.0, 270.0] {
                let spec = ViewSpec::square(yaw, 0.0, 90.0, 512);
                let (a, b) = (views.get(i, spec), views.get(i + 1, spec));
                let e = model.estimate(&a, &b).unwrap();
                if !e.overlapping() {
                    continue;
                }
                let true_baseline = huginn_synth::oracle::relative_pose(
                    &truth.frames[i as usize],
                    &spec,
                    &truth.frames[i as usize + 1],
                    &spec,
                )
                .1
                .norm();
                let t = e.pose.unwrap().translation.map(|t| t.norm()).unwrap_or(0.0);
                match huginn_pair::scale::fit_scale::<TruthDepth>(&e, &a, None, &floor).unwrap() {
                    Some(fit) => height_errors.push((fit.sigma * t - true_baseline).abs() / true_baseline),
                    None => unscaled += 1,
                }
                if let Some(fit) = huginn_pair::scale::fit_scale(&e, &a, Some(&mut TruthDepth(&truth)), &floor).unwrap()
                {
                    assert_eq!(fit.source, huginn_core::scale::ScaleSource::DepthModel);
                    depth_errors.push((fit.sigma * t - true_baseline).abs() / true_baseline);
                }
            }
        }
        model.clear_cache();
    }
    let (n_height, n_depth) = (height_errors.len(), depth_errors.len());
    let (height, depth) = (median(height_errors), median(depth_errors));
    eprintln!(
        "camera-height prior: median baseline error {:.1}% over {n_height} pairs ({unscaled} without a floor); depth oracle: {:.2}% over {n_depth}",
        height * 100.0,
        depth * 100.0
    );
    assert!(n_height >= 20 && n_depth >= 20);
    assert!(height <= 0.10, "camera-height prior: {:.1}%", height * 100.0);
    assert!(depth <= 0.03, "depth oracle: {:.2}%", depth * 100.0);
}
