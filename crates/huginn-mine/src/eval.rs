//! Mined pairs against the synthetic truth (`huginn eval`).
//!
//! * A stored pair is **correct** when its two views, as stored (refined), truly share at
//!   least [`CORRECT_OVERLAP`] of their content both ways (the geometric overlap from the
//!   truth's depth).
//! * The **true pairs** are the windowed view combinations of the sampled frames whose
//!   initial views share at least [`TRUE_OVERLAP`] both ways and whose cameras are at least
//!   the config's minimum translation apart; recall is the share of them that was stored
//!   (same frames, same initial views).
//! * A **true frame pair** is a frame pair with at least one true pair; it is found when one of
//!   its true pairs was stored. Frame-pair recall is what a dataset builder who cuts other
//!   views from the frame pairs' poses later counts.
//! * Errors are measured on the correct pairs: rotation, translation direction (every pair
//!   with one, scaled or not, and apart the pairs with no scale), and the metric scale error
//!   `| |t| − |t_true| | / |t_true|` where a scale exists.

use crate::MineConfig;
use huginn_core::ViewSpec;
use huginn_core::search;
use huginn_store::StoredPair;
use huginn_synth::Truth;
use huginn_synth::oracle::Oracle;
use nalgebra::{Quaternion as NQuaternion, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::BTreeSet;

/// A depth model that reads the synthetic truth, for tests and calibration only (its name
/// says so): the depth-model path measured without weights. A view's source is its sampled
/// frame's index, sampled at `rate_fps` from the video's start.
pub struct TruthDepthOracle {
    truth: Truth,
    rate_fps: f64,
}

impl TruthDepthOracle {
    pub fn new(truth: Truth, rate_fps: f64) -> Self {
        Self { truth, rate_fps }
    }
}

impl huginn_pair::DepthModel for TruthDepthOracle {
    fn name(&self) -> String {
        "truth-depth-oracle (test only)".into()
    }

    fn depth(&mut self, view: &huginn_pair::View) -> Result<huginn_pair::DepthMap, huginn_pair::PairError> {
        let frame = self.truth.frame_nearest(view.key.source as f64 / self.rate_fps);
        Ok(huginn_pair::DepthMap {
            width: view.spec.width,
            height: view.spec.height,
            metres: self.truth.depth_view(frame, &view.spec),
        })
    }
}

pub const CORRECT_OVERLAP: f64 = 0.1;
pub const TRUE_OVERLAP: f64 = 0.3;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub stored_pairs: usize,
    pub correct_pairs: usize,
    pub true_pairs: usize,
    pub true_pairs_found: usize,
    pub precision: f64,
    pub recall: f64,
    /// Frame pairs with at least one true pair, and those with one of them stored.
    pub true_frame_pairs: usize,
    pub true_frame_pairs_found: usize,
    pub frame_pair_recall: f64,
    pub median_rotation_error_deg: Option<f64>,
    /// Over the correct pairs marked as disagreeing with their frame pair's pose
    /// (`agrees_with_frame_pair = false`): how wrong the poses the mark singles out are.
    pub median_disagreeing_rotation_error_deg: Option<f64>,
    pub disagreeing_pairs: usize,
    /// Over every correct pair with a translation direction, with a scale or without.
    pub median_direction_error_deg: Option<f64>,
    /// Over the correct pairs with a direction but no scale (stored without metres).
    pub median_unscaled_direction_error_deg: Option<f64>,
    pub unscaled_direction_pairs: usize,
    /// Over every correct pair with a scale, fitted or borrowed.
    pub median_scale_error: Option<f64>,
    /// The same pairs' 90th percentile: how far off the worst tenth of the baselines is.
    pub p90_scale_error: Option<f64>,
    pub scaled_pairs: usize,
    /// Over the correct pairs whose scale was borrowed from neighbouring frame pairs.
    pub median_borrowed_scale_error: Option<f64>,
    /// Correct pairs with a borrowed scale (counted as `scaled_pairs` counts all scaled ones).
    pub borrowed_scale_pairs: usize,
    pub propagated_pairs: usize,
    pub model_calls: Option<f64>,
    pub model_calls_per_kept_pair: Option<f64>,
}

/// The middle of the sorted values (index `⌊n/2⌋`), as every figure of [`Report`] takes it.
pub fn median(v: Vec<f64>) -> Option<f64> {
    quantile(v, 0.5)
}

/// The value at `q` of the sorted values (index `⌊q·n⌋`, the last for q = 1).
fn quantile(mut v: Vec<f64>, q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[((q * v.len() as f64) as usize).min(v.len() - 1)])
}

/// Degrees between a stored rotation and the true one.
fn rotation_error_deg(stored: &huginn_core::Quaternion, truth: &Rotation3<f64>) -> f64 {
    let q = UnitQuaternion::from_quaternion(NQuaternion::new(stored.w, stored.x, stored.y, stored.z));
    huginn_core::camera::rotation_angle_deg(&(q.to_rotation_matrix() * truth.inverse()))
}

/// Degrees between a stored unit direction and the true translation's (not zero).
fn direction_error_deg(direction: [f64; 3], truth: &Vector3<f64>) -> f64 {
    Vector3::from(direction)
        .dot(&truth.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// `| |t| − |t_true| | / |t_true|` (the true translation not zero).
fn scale_error(translation_m: [f64; 3], truth: &Vector3<f64>) -> f64 {
    (Vector3::from(translation_m).norm() - truth.norm()).abs() / truth.norm()
}

/// The frame pairs' panorama-to-panorama poses against the truth: what a user who cuts other
/// views of the same two frames relies on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FramePoseReport {
    pub frame_pairs: usize,
    pub median_rotation_error_deg: Option<f64>,
    pub p90_rotation_error_deg: Option<f64>,
    /// Over every frame pair with a translation direction, scaled or not.
    pub median_direction_error_deg: Option<f64>,
    pub p90_direction_error_deg: Option<f64>,
    /// Over the frame pairs with metres, fitted or borrowed.
    pub median_scale_error: Option<f64>,
    pub p90_scale_error: Option<f64>,
    pub scaled_frame_pairs: usize,
}

/// [`FramePoseReport`] of stored frame pairs. The truth of frames a and b: `x_b = R·x_a + t`
/// with `R = W_bᵀ·W_a` and `t = W_bᵀ·(c_a − c_b)`, `W` each panorama's world-from-panorama
/// rotation and `c` its position.
pub fn evaluate_frame_poses(truth: &Truth, frame_pairs: &[huginn_store::StoredFramePair]) -> FramePoseReport {
    let (mut rotation, mut direction, mut scale) = (Vec::new(), Vec::new(), Vec::new());
    for fp in frame_pairs {
        let (fa, fb) = (truth.frame_nearest(fp.time_a_s), truth.frame_nearest(fp.time_b_s));
        let (wa, wb) = (fa.pose().world_from_pano(), fb.pose().world_from_pano());
        let true_rotation = wb.inverse() * wa;
        let true_t = wb.inverse() * (Vector3::from(fa.position_m) - Vector3::from(fb.position_m));
        rotation.push(rotation_error_deg(&fp.rotation, &true_rotation));
        if true_t.norm() > 1e-6 {
            if let Some(d) = fp.translation_direction {
                direction.push(direction_error_deg(d, &true_t));
            }
            if let Some(t) = fp.translation_m {
                scale.push(scale_error(t, &true_t));
            }
        }
    }
    FramePoseReport {
        frame_pairs: rotation.len(),
        median_rotation_error_deg: median(rotation.clone()),
        p90_rotation_error_deg: quantile(rotation, 0.9),
        median_direction_error_deg: median(direction.clone()),
        p90_direction_error_deg: quantile(direction, 0.9),
        scaled_frame_pairs: scale.len(),
        median_scale_error: median(scale.clone()),
        p90_scale_error: quantile(scale, 0.9),
    }
}

/// The true overlap of view `a` at time `ta` and view `b` at `tb`, the smaller of the two ways,
/// with the forward true pair (a's camera to b's).
pub fn both_ways(
    oracle: &mut Oracle,
    truth: &Truth,
    ta: f64,
    a: &ViewSpec,
    tb: f64,
    b: &ViewSpec,
) -> (f64, huginn_synth::oracle::TruePair) {
    let (fa, fb) = (truth.frame_nearest(ta), truth.frame_nearest(tb));
    let forward = oracle.pair(fa, a, fb, b);
    let backward = oracle.pair(fb, b, fa, a);
    (forward.overlap.min(backward.overlap), forward)
}

/// The true overlap (both ways) of each refined pair's initial views and of its refined views:
/// what refinement's turns bought.
pub fn refinement_overlaps(truth: &Truth, mined: &crate::Mined) -> Vec<(f64, f64)> {
    let mut oracle = Oracle::new(truth);
    mined
        .pairs
        .iter()
        .filter(|p| p.refined)
        .map(|p| {
            let spec = |a: &huginn_store::Angles| ViewSpec::square(a.yaw_deg, a.pitch_deg, p.fov_deg, p.size_px);
            let mut overlap = |a, b| both_ways(&mut oracle, truth, p.time_a_s, &spec(a), p.time_b_s, &spec(b)).0;
            (overlap(&p.initial_a, &p.initial_b), overlap(&p.a, &p.b))
        })
        .collect()
}

/// How many distinct frame pairs `(t, u)` the view combinations `(t, u, i, j)` fall on.
fn frame_pairs_among<'a>(keys: impl IntoIterator<Item = &'a (usize, usize, usize, usize)>) -> usize {
    keys.into_iter()
        .map(|&(t, u, _, _)| (t, u))
        .collect::<BTreeSet<_>>()
        .len()
}

/// The view pairs of `mined` that are correct (their views, as mined, truly share at least
/// [`CORRECT_OVERLAP`] both ways), as `(frame_a, frame_b, view_a, view_b)`: what a comparison
/// of two searches counts when one search's wrong pairs should not count for it.
pub fn correct_view_pairs(truth: &Truth, mined: &crate::Mined) -> BTreeSet<(u32, u32, u16, u16)> {
    let mut oracle = Oracle::new(truth);
    mined
        .pairs
        .iter()
        .filter(|row| {
            let p = StoredPair::from(*row);
            let (a, b) = stored_views(&p);
            both_ways(&mut oracle, truth, p.time_a_s, &a, p.time_b_s, &b).0 >= CORRECT_OVERLAP
        })
        .map(|p| (p.frame_a, p.frame_b, p.view_a, p.view_b))
        .collect()
}

/// A stored pair's two views, as stored (refined).
fn stored_views(p: &StoredPair) -> (ViewSpec, ViewSpec) {
    let spec = |yaw_deg, pitch_deg| ViewSpec::square(yaw_deg, pitch_deg, p.fov_deg, p.size_px);
    (spec(p.a.yaw_deg, p.a.pitch_deg), spec(p.b.yaw_deg, p.b.pitch_deg))
}

/// The true pairs of the window, as `(frame t, frame u, view i, view j)` with t < u indices of
/// the sampled frames (`frame_times`) and i, j the initial views: what recall counts.
pub fn true_pairs(truth: &Truth, config: &MineConfig, frame_times: &[f64]) -> Vec<(usize, usize, usize, usize)> {
    true_pairs_with(&mut Oracle::new(truth), truth, config, frame_times)
}

/// [`true_pairs`] with the caller's oracle, whose cached depth maps it reuses.
fn true_pairs_with(
    oracle: &mut Oracle,
    truth: &Truth,
    config: &MineConfig,
    frame_times: &[f64],
) -> Vec<(usize, usize, usize, usize)> {
    let specs = config.view_specs();
    let mut out = Vec::new();
    for (t, u) in search::window_pairs(frame_times.len(), config.window) {
        for (i, j) in search::all_combinations(specs.len()) {
            let (overlap, true_pair) = both_ways(oracle, truth, frame_times[t], &specs[i], frame_times[u], &specs[j]);
            if overlap >= TRUE_OVERLAP && true_pair.translation_m.norm() >= config.min_translation_m {
                out.push((t, u, i, j));
            }
        }
    }
    out
}

/// `frame_times`: the sampled frames' times (the frames table); `model_calls`: from the
/// stored summary, when there is one.
pub fn evaluate(
    truth: &Truth,
    config: &MineConfig,
    frame_times: &[f64],
    pairs: &[StoredPair],
    model_calls: Option<f64>,
) -> Report {
    let mut oracle = Oracle::new(truth);
    let (mut correct, mut rotation, mut direction, mut scale) = (0, Vec::new(), Vec::new(), Vec::new());
    let (mut scaled, mut borrowed_pairs, mut borrowed) = (0, 0, Vec::new());
    let (mut unscaled_direction, mut disagreeing) = (Vec::new(), Vec::new());
    let mut stored_keys = BTreeSet::new();
    for p in pairs {
        stored_keys.insert((p.time_a_s.to_bits(), p.time_b_s.to_bits(), p.view_a, p.view_b));
        let (a, b) = stored_views(p);
        let (overlap, true_pair) = both_ways(&mut oracle, truth, p.time_a_s, &a, p.time_b_s, &b);
        if overlap < CORRECT_OVERLAP {
            continue;
        }
        correct += 1;
        let rotation_error = rotation_error_deg(&p.rotation, &true_pair.rotation);
        rotation.push(rotation_error);
        if p.agrees_with_frame_pair == Some(false) {
            disagreeing.push(rotation_error);
        }
        let truth_t = true_pair.translation_m;
        if let Some(d) = p.translation_direction
            && truth_t.norm() > 1e-6
        {
            let error = direction_error_deg(d, &truth_t);
            direction.push(error);
            if p.translation_m.is_none() {
                unscaled_direction.push(error);
            }
        }
        if let Some(t) = p.translation_m {
            scaled += 1;
            borrowed_pairs += usize::from(p.scale_borrowed);
            if truth_t.norm() > 1e-6 && Vector3::from(t).norm() > 0.0 {
                let error = scale_error(t, &truth_t);
                scale.push(error);
                if p.scale_borrowed {
                    borrowed.push(error);
                }
            }
        }
    }
    let true_keys = true_pairs_with(&mut oracle, truth, config, frame_times);
    let true_pairs = true_keys.len();
    let found_keys: Vec<_> = true_keys
        .iter()
        .filter(|&&(t, u, i, j)| {
            stored_keys.contains(&(frame_times[t].to_bits(), frame_times[u].to_bits(), i as u16, j as u16))
        })
        .collect();
    let found = found_keys.len();
    let true_frame_pairs = frame_pairs_among(&true_keys);
    let true_frame_pairs_found = frame_pairs_among(found_keys);
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Report {
        stored_pairs: pairs.len(),
        correct_pairs: correct,
        true_pairs,
        true_pairs_found: found,
        precision: ratio(correct, pairs.len()),
        recall: ratio(found, true_pairs),
        true_frame_pairs,
        true_frame_pairs_found,
        frame_pair_recall: ratio(true_frame_pairs_found, true_frame_pairs),
        median_rotation_error_deg: median(rotation),
        disagreeing_pairs: disagreeing.len(),
        median_disagreeing_rotation_error_deg: median(disagreeing),
        median_direction_error_deg: median(direction),
        unscaled_direction_pairs: unscaled_direction.len(),
        median_unscaled_direction_error_deg: median(unscaled_direction),
        median_scale_error: median(scale.clone()),
        p90_scale_error: quantile(scale, 0.9),
        scaled_pairs: scaled,
        borrowed_scale_pairs: borrowed_pairs,
        median_borrowed_scale_error: median(borrowed),
        propagated_pairs: pairs.iter().filter(|p| p.found_by == "propagation").count(),
        model_calls,
        model_calls_per_kept_pair: model_calls
            .filter(|_| !pairs.is_empty())
            .map(|c| c / pairs.len() as f64),
    }
}
