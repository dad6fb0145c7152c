//! Metric scale for an up-to-scale pair pose (PIPELINE.md, stage 5).
//!
//! A pair model's translation and depths share one unknown unit. Two ways to turn it into
//! metres:
//!
//! * **Depth model.** Given metric depth `D` at the pixels where the pair model has depth `z`
//!   with confidence `C`, `σ = argmin Σ |C·(σ·z − D)|`. Since `|C·(σz − D)| = C·|z|·|σ − D/z|`,
//!   the exact minimiser is the weighted median of `D/z` with weights `C·|z|` (L1 resists the
//!   outliers that both models produce at depth edges and in the sky).
//! * **Camera height.** A level 360° camera's "down" is gravity, so the floor is the plane
//!   below the camera whose normal is (near) vertical. Fit it among the depth samples below the
//!   horizon and set `σ = known height ÷ fitted height`.
//!
//! A frame pair that neither gives a scale (far apart, the floor seen from too different
//! places) can borrow one from the frame graph: [`chained_scales`] composes the metric poses of
//! two frame pairs through a frame they share, and where the composition agrees with the pair's
//! own rotation and translation direction, the composed baseline's length along that direction
//! is its scale.

use crate::camera::Intrinsics;
use crate::consensus::angle_between;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, HashMap};

/// One depth measurement of a pair model in its first view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthSample {
    /// Pixel centre in the first view (column, row).
    pub u: f64,
    pub v: f64,
    /// z-depth in the first camera's frame, in the pose's (unknown) unit.
    pub depth: f64,
    /// The model's confidence in this sample; only relative values matter.
    pub confidence: f64,
}

impl DepthSample {
    /// A finite, positive depth with a positive confidence: the samples a scale fit or a
    /// turn of the views may use (a model may emit others, for example at infinity).
    pub fn is_usable(&self) -> bool {
        self.depth.is_finite() && self.depth > 0.0 && self.confidence > 0.0
    }
}

/// Where a metric scale came from. Stored with every pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleSource {
    /// Fitted to a metric depth model's output.
    DepthModel,
    /// Fitted to the floor under a camera of known height.
    CameraHeight,
}

/// A fitted scale: multiply the pose's translation and depths by `sigma` to get metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScaleFit {
    pub sigma: f64,
    pub source: ScaleSource,
    /// How many samples supported the fit (pixels with metric depth, or floor inliers).
    pub support: usize,
}

/// The minimiser of `Σ wᵢ·|x − vᵢ|` over `x`, for `(vᵢ, wᵢ)` pairs with positive weights
/// (non-finite values and non-positive weights are ignored). Where a whole interval minimises
/// (the weight splits exactly in half), its lower end is returned. `None` when nothing is left.
pub fn weighted_median(values_and_weights: &[(f64, f64)]) -> Option<f64> {
    let mut kept: Vec<(f64, f64)> = values_and_weights
        .iter()
        .copied()
        .filter(|(v, w)| v.is_finite() && w.is_finite() && *w > 0.0)
        .collect();
    if kept.is_empty() {
        return None;
    }
    kept.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = kept.iter().map(|(_, w)| w).sum();
    let mut below = 0.0;
    for (value, weight) in &kept {
        below += weight;
        // The objective's slope at x is (weight below x) − (weight above x): it turns
        // non-negative at the first value where the running weight reaches half.
        if below >= total / 2.0 {
            return Some(*value);
        }
    }
    kept.last().map(|(v, _)| *v)
}

/// `σ = argmin Σ |C·(σ·z − D)|` over the samples where `metric_depth` (metres at a first-view
/// pixel) has a positive finite value. `None` when no sample has one.
pub fn fit_scale_to_depth(samples: &[DepthSample], metric_depth: impl Fn(f64, f64) -> Option<f64>) -> Option<ScaleFit> {
    let ratios: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.depth.is_finite() && s.depth.abs() > 0.0)
        .filter_map(|s| {
            let d = metric_depth(s.u, s.v).filter(|d| d.is_finite() && *d > 0.0)?;
            Some((d / s.depth, s.confidence * s.depth.abs()))
        })
        .collect();
    let sigma = weighted_median(&ratios)?;
    (sigma > 0.0).then_some(ScaleFit {
        sigma,
        source: ScaleSource::DepthModel,
        support: ratios.len(),
    })
}

/// Settings of the floor fit behind [`fit_scale_to_camera_height`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FloorFit {
    /// Known height of the camera above the floor, metres.
    pub camera_height_m: f64,
    /// Largest angle between the fitted floor's normal and gravity.
    pub max_tilt_deg: f64,
    /// Only samples at least this far below the horizon are floor candidates.
    pub min_depression_deg: f64,
    /// A sample lies on a plane when its distance to it is under this share of its range
    /// (depth noise grows with range).
    pub inlier_fraction: f64,
    /// Fewest floor inliers for a fit.
    pub min_inliers: usize,
}

impl Default for FloorFit {
    fn default() -> Self {
        Self {
            camera_height_m: 1.6,
            max_tilt_deg: 6.0,
            min_depression_deg: 12.0,
            inlier_fraction: 0.04,
            min_inliers: 8,
        }
    }
}

/// The camera-height prior: find the floor among the samples (placed in a level frame by
/// `level_from_camera`, whose +y is gravity, e.g. a view's `pano_from_camera` for a level
/// panorama), and return `σ = camera height ÷ fitted height`. `None` when no plane with
/// enough support lies below the camera.
pub fn fit_scale_to_camera_height(
    samples: &[DepthSample],
    intrinsics: &Intrinsics,
    level_from_camera: &Rotation3<f64>,
    settings: &FloorFit,
) -> Option<ScaleFit> {
    fit_floor(
        &floor_candidates(samples, intrinsics, level_from_camera, settings),
        settings,
    )
}

/// The samples that may lie on the floor, as points in the level frame with their weights:
/// those far enough below the horizon. Points of several views of one panorama, in one unit,
/// can be pooled for [`fit_floor`]: the views of a pair of panoramas share their baseline, so
/// every view pair's samples are in the same unit.
pub fn floor_candidates(
    samples: &[DepthSample],
    intrinsics: &Intrinsics,
    level_from_camera: &Rotation3<f64>,
    settings: &FloorFit,
) -> Vec<(Vector3<f64>, f64)> {
    let min_sin = settings.min_depression_deg.to_radians().sin();
    samples
        .iter()
        .filter(|s| s.is_usable())
        .map(|s| (level_from_camera * (intrinsics.ray(s.u, s.v) * s.depth), s.confidence))
        .filter(|(p, _)| p.y > min_sin * p.norm())
        .collect()
}

/// The floor among level-frame candidate points, and `σ = camera height ÷ fitted height`.
/// `None` when no plane with enough support lies below the camera.
pub fn fit_floor(candidates: &[(Vector3<f64>, f64)], settings: &FloorFit) -> Option<ScaleFit> {
    if candidates.len() < settings.min_inliers.max(3) {
        return None;
    }
    let (normal, height, inliers) = ransac_floor(candidates, settings)?;
    let (_, height, inliers) = refine_plane(candidates, normal, height, settings).unwrap_or((normal, height, inliers));
    if inliers < settings.min_inliers || height <= 0.0 {
        return None;
    }
    Some(ScaleFit {
        sigma: settings.camera_height_m / height,
        source: ScaleSource::CameraHeight,
        support: inliers,
    })
}

/// Plane `n·p = h` with `|n| = 1`, `n` within the tilt limit of +y (down) and `h > 0`.
fn plane_through(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>, cos_tilt: f64) -> Option<(Vector3<f64>, f64)> {
    let n = (b - a).cross(&(c - a));
    let len = n.norm();
    if len < 1e-12 {
        return None;
    }
    let mut n = n / len;
    if n.y < 0.0 {
        n = -n;
    }
    let h = n.dot(a);
    (n.y >= cos_tilt && h > 0.0).then_some((n, h))
}

fn support(points: &[(Vector3<f64>, f64)], n: &Vector3<f64>, h: f64, fraction: f64) -> (f64, usize) {
    points
        .iter()
        .filter(|(p, _)| (n.dot(p) - h).abs() <= fraction * p.norm())
        .fold((0.0, 0), |(w, k), (_, c)| (w + c, k + 1))
}

/// Deterministic RANSAC (a fixed-seed generator: the same samples give the same floor).
/// Planes are near-horizontal (normal within the tilt limit of gravity).
fn ransac_floor(points: &[(Vector3<f64>, f64)], s: &FloorFit) -> Option<(Vector3<f64>, f64, usize)> {
    let cos_tilt = s.max_tilt_deg.to_radians().cos();
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = |n: usize| {
        // SplitMix64.
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) % n as u64) as usize
    };
    let mut best: Option<(f64, Vector3<f64>, f64, usize)> = None;
    // Horizontal planes through single points first: cheap and exact for a level camera.
    let up = Vector3::y();
    let mut hypotheses: Vec<(Vector3<f64>, f64)> = points.iter().map(|(p, _)| (up, p.y)).collect();
    for _ in 0..300 {
        let (i, j, k) = (next(points.len()), next(points.len()), next(points.len()));
        if i == j || j == k || i == k {
            continue;
        }
        if let Some(plane) = plane_through(&points[i].0, &points[j].0, &points[k].0, cos_tilt) {
            hypotheses.push(plane);
        }
    }
    let scored: Vec<(f64, Vector3<f64>, f64, usize)> = hypotheses
        .into_iter()
        .map(|(n, h)| {
            let (weight, count) = support(points, &n, h, s.inlier_fraction);
            (weight, n, h, count)
        })
        .collect();
    // Nothing lies below the floor, but table tops and box lids lie above it: among the
    // well-supported planes (at least half the best support), the lowest is the floor.
    let best_weight = scored.iter().map(|c| c.0).fold(0.0, f64::max);
    for candidate in scored {
        if candidate.0 < 0.5 * best_weight || candidate.3 < s.min_inliers {
            continue;
        }
        let lower = match best {
            None => true,
            Some((_, _, bh, _)) => candidate.2 > bh,
        };
        if lower {
            best = Some(candidate);
        }
    }
    best.map(|(_, n, h, count)| (n, h, count))
}

/// Weighted least-squares plane through the inliers of `(n, h)`, kept only if it still
/// satisfies the tilt limit.
fn refine_plane(
    points: &[(Vector3<f64>, f64)],
    n: Vector3<f64>,
    h: f64,
    s: &FloorFit,
) -> Option<(Vector3<f64>, f64, usize)> {
    let inliers: Vec<&(Vector3<f64>, f64)> = points
        .iter()
        .filter(|(p, _)| (n.dot(p) - h).abs() <= s.inlier_fraction * p.norm())
        .collect();
    if inliers.len() < 3 {
        return None;
    }
    let total: f64 = inliers.iter().map(|(_, w)| w).sum();
    let centroid = inliers.iter().map(|(p, w)| p * *w).sum::<Vector3<f64>>() / total;
    let mut scatter = Matrix3::zeros();
    for (p, w) in &inliers {
        let d = p - centroid;
        scatter += d * d.transpose() * *w;
    }
    let eigen = scatter.symmetric_eigen();
    let smallest = eigen.eigenvalues.imin();
    let mut normal: Vector3<f64> = eigen.eigenvectors.column(smallest).into_owned();
    if normal.y < 0.0 {
        normal = -normal;
    }
    let height = normal.dot(&centroid);
    (normal.y >= s.max_tilt_deg.to_radians().cos() && height > 0.0).then_some((normal, height, inliers.len()))
}

/// One frame pair's panorama-to-panorama pose, `x_b = R·x_a + t`: metric where a scale was
/// fitted, otherwise a translation of unknown length (only its direction counts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePose {
    pub frames: (usize, usize),
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    /// Where the metric translation's scale came from; `None` when it has none.
    pub metric: Option<ScaleSource>,
}

impl FramePose {
    /// The translation's length, where it is positive and finite: a pose without one has no
    /// direction to measure a baseline along.
    pub fn translation_length(&self) -> Option<f64> {
        let length = self.translation.norm();
        (length > 0.0 && length.is_finite()).then_some(length)
    }
}

/// How far a composed pose may disagree with a frame pair's own before it lends no scale,
/// and how many metric poses a composition may chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ChainSettings {
    /// Between the composed rotation and the pair's own, degrees.
    pub max_rotation_deg: f64,
    /// Between the composed baseline and the pair's own translation direction, degrees.
    pub max_direction_deg: f64,
    /// Most metric poses one composition chains: 2 borrows only through a frame both ends
    /// share, 3 or more through paths of frames between them.
    pub max_chained_poses: usize,
}

impl Default for ChainSettings {
    fn default() -> Self {
        Self {
            max_rotation_deg: 3.0,
            max_direction_deg: 10.0,
            max_chained_poses: 4,
        }
    }
}

/// The most paths of one length tried for one frame pair: a dense frame graph has many, and
/// the first ones (in frame order) already settle a median.
const MAX_PATHS_PER_LENGTH: usize = 256;

/// A scale a frame pair borrowed from the frame graph.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainedScale {
    /// Multiplies the pair's own translation to give metres.
    pub sigma: f64,
    /// Where the borrowed poses' scale came from: the camera-height prior if any of them used
    /// it (the weaker of the two), else the depth model.
    pub source: ScaleSource,
    /// How many compositions agreed; `sigma` is their median.
    pub paths: usize,
    /// How many metric poses each of them chained (2: through one shared frame).
    pub chained_poses: usize,
}

/// The metric frame graph: every metric pose readable in both directions, and each frame's
/// neighbours in order, so that paths are always tried in the same order.
struct MetricGraph {
    poses: HashMap<(usize, usize), FramePose>,
    neighbours: HashMap<usize, BTreeSet<usize>>,
}

impl MetricGraph {
    fn new(poses: &[FramePose]) -> Self {
        let mut graph = Self {
            poses: HashMap::new(),
            neighbours: HashMap::new(),
        };
        for p in poses.iter().filter(|p| p.metric.is_some()) {
            let (a, b) = p.frames;
            let inverse = p.rotation.inverse();
            graph.poses.insert((a, b), *p);
            graph.poses.insert(
                (b, a),
                FramePose {
                    frames: (b, a),
                    rotation: inverse,
                    translation: -(inverse * p.translation),
                    metric: p.metric,
                },
            );
            graph.neighbours.entry(a).or_default().insert(b);
            graph.neighbours.entry(b).or_default().insert(a);
        }
        graph
    }

    fn neighbours(&self, frame: usize) -> impl Iterator<Item = usize> + '_ {
        self.neighbours.get(&frame).into_iter().flatten().copied()
    }

    /// Hops from every frame within `limit` hops of `to`.
    fn hops_to(&self, to: usize, limit: usize) -> HashMap<usize, usize> {
        let mut hops = HashMap::from([(to, 0)]);
        let mut frontier = vec![to];
        for depth in 1..=limit {
            let mut next = Vec::new();
            for frame in frontier {
                for n in self.neighbours(frame) {
                    if let std::collections::hash_map::Entry::Vacant(e) = hops.entry(n) {
                        e.insert(depth);
                        next.push(n);
                    }
                }
            }
            frontier = next;
        }
        hops
    }

    /// Every path `from → … → to` of exactly `length` metric poses through distinct frames
    /// (at most `MAX_PATHS_PER_LENGTH`), in frame order, as the frames it visits.
    fn paths(&self, from: usize, to: usize, length: usize, hops_to: &HashMap<usize, usize>) -> Vec<Vec<usize>> {
        let mut found = Vec::new();
        let mut path = vec![from];
        self.extend(&mut path, to, length, hops_to, &mut found);
        found
    }

    fn extend(
        &self,
        path: &mut Vec<usize>,
        to: usize,
        length: usize,
        hops_to: &HashMap<usize, usize>,
        found: &mut Vec<Vec<usize>>,
    ) {
        let last = *path.last().expect("a path starts at its first frame");
        let left = length + 1 - path.len();
        if left == 0 {
            if last == to {
                found.push(path.clone());
            }
            return;
        }
        for n in self.neighbours(last) {
            if found.len() >= MAX_PATHS_PER_LENGTH {
                return;
            }
            // Only frames that can still reach `to` in the hops left, and `to` only at the end.
            let reachable = hops_to.get(&n).is_some_and(|&h| h < left);
            if reachable && !path.contains(&n) && (n != to || left == 1) {
                path.push(n);
                self.extend(path, to, length, hops_to, found);
                path.pop();
            }
        }
    }

    /// The pose `path[0] → path[last]` composed along the path: each step `x_k = R·x_j + t`
    /// turns the composition so far `(R, t)` into `(R_jk·R, R_jk·t + t_jk)`. With whether any
    /// step's scale came from the camera-height prior.
    fn compose(&self, path: &[usize]) -> (Rotation3<f64>, Vector3<f64>, bool) {
        let (mut rotation, mut translation, mut camera_height) = (Rotation3::identity(), Vector3::zeros(), false);
        for step in path.windows(2) {
            let pose = &self.poses[&(step[0], step[1])];
            rotation = pose.rotation * rotation;
            translation = pose.rotation * translation + pose.translation;
            camera_height |= pose.metric == Some(ScaleSource::CameraHeight);
        }
        (rotation, translation, camera_height)
    }
}

/// For every pose without a metric translation, the scale that compositions of metric poses
/// give it. Through a shared frame k, `a → k → b` composes to `R = R_kb·R_ak`,
/// `t = R_kb·t_ak + t_kb` (each side used forwards or inverted); where `R` is within
/// `max_rotation_deg` of the pair's own rotation and `t` within `max_direction_deg` of its
/// translation, `σ = t·t̂ / |t_own|`, and the pose's scale is the median over the agreeing
/// compositions. Where none agrees through one frame, paths through more frames are tried, up
/// to `max_chained_poses` poses, and the shortest length with an agreeing composition gives
/// the scale: a composition's error is that of the baselines it chains, so fewer are better.
/// Metric poses, and poses no agreeing path reaches, get `None`. Only measured scales are
/// borrowed, never borrowed ones, so a borrowed scale's error is that of measured baselines.
pub fn chained_scales(poses: &[FramePose], settings: &ChainSettings) -> Vec<Option<ChainedScale>> {
    let graph = MetricGraph::new(poses);
    let (max_rotation, min_cos) = (
        settings.max_rotation_deg.to_radians(),
        settings.max_direction_deg.to_radians().cos(),
    );
    poses
        .iter()
        .map(|p| {
            if p.metric.is_some() {
                return None;
            }
            let (a, b) = p.frames;
            let own_length = p.translation_length()?;
            let direction = p.translation / own_length;
            let hops_to_b = graph.hops_to(b, settings.max_chained_poses);
            (2..=settings.max_chained_poses).find_map(|length| {
                let mut sigmas = Vec::new();
                let mut camera_height = false;
                for path in graph.paths(a, b, length, &hops_to_b) {
                    let (rotation, translation, height) = graph.compose(&path);
                    let norm = translation.norm();
                    let agrees = angle_between(&rotation, &p.rotation) <= max_rotation
                        && norm > 0.0
                        && translation.dot(&direction) >= min_cos * norm;
                    if agrees {
                        sigmas.push((translation.dot(&direction) / own_length, 1.0));
                        camera_height |= height;
                    }
                }
                let sigma = weighted_median(&sigmas)?;
                Some(ChainedScale {
                    sigma,
                    source: if camera_height {
                        ScaleSource::CameraHeight
                    } else {
                        ScaleSource::DepthModel
                    },
                    paths: sigmas.len(),
                    chained_poses: length,
                })
            })
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::camera::ViewSpec;
    use proptest::prelude::*;

    fn objective(pairs: &[(f64, f64)], x: f64) -> f64 {
        pairs.iter().map(|(v, w)| w * (x - v).abs()).sum()
    }

    proptest! {
        /// The weighted median minimises the weighted L1 objective: brute force over every
        /// value (the minimum of a piecewise-linear convex function lies on a breakpoint).
        #[test]
        fn weighted_median_is_the_l1_minimiser(pairs in prop::collection::vec((-100.0f64..100.0, 0.01f64..10.0), 1..40)) {
            let m = weighted_median(&pairs).unwrap();
            let best = pairs.iter().map(|(v, _)| objective(&pairs, *v)).fold(f64::INFINITY, f64::min);
            prop_assert!(objective(&pairs, m) <= best + 1e-9 * (1.0 + best.abs()));
        }

        /// Scaling every sample's depth by k scales σ by 1/k: the fit has no preferred unit.
        #[test]
        fn depth_scale_is_unit_free(k in 0.01f64..100.0, sigma in 0.1f64..10.0) {
            let samples: Vec<DepthSample> = (0..50)
                .map(|i| DepthSample { u: i as f64, v: 0.0, depth: (1.0 + i as f64 * 0.1) * k, confidence: 1.0 + (i % 3) as f64 })
                .collect();
            let fit = fit_scale_to_depth(&samples, |u, _| Some(sigma * (1.0 + u * 0.1))).unwrap();
            prop_assert!((fit.sigma * k - sigma).abs() < 1e-9 * sigma);
        }
    }

    #[test]
    fn weighted_median_ignores_bad_entries_and_handles_ties() {
        assert_eq!(weighted_median(&[]), None);
        assert_eq!(weighted_median(&[(1.0, 0.0), (f64::NAN, 1.0)]), None);
        assert_eq!(weighted_median(&[(3.0, 1.0), (1.0, 1.0)]), Some(1.0));
        assert_eq!(weighted_median(&[(1.0, 1.0), (2.0, 5.0), (9.0, 1.0)]), Some(2.0));
    }

    #[test]
    fn depth_fit_resists_outliers() {
        let mut samples: Vec<DepthSample> = (0..100)
            .map(|i| DepthSample {
                u: i as f64,
                v: 0.0,
                depth: 1.0 + i as f64 * 0.05,
                confidence: 1.0,
            })
            .collect();
        samples[3].confidence = 1.0;
        let fit = fit_scale_to_depth(&samples, |u, _| {
            let z = 1.0 + u * 0.05;
            Some(if (u as usize).is_multiple_of(10) { 80.0 } else { 2.5 * z })
        })
        .unwrap();
        assert!((fit.sigma - 2.5).abs() < 1e-9, "{fit:?}");
        assert_eq!(fit.support, 100);
        assert!(fit_scale_to_depth(&samples, |_, _| None).is_none());
    }

    /// Samples of a floor `height` below a camera looking along `spec`, plus a wall in front,
    /// all in a unit where the camera height is `height`.
    fn floor_and_wall(spec: &ViewSpec, height: f64) -> Vec<DepthSample> {
        let k = spec.intrinsics();
        let level_from_camera = spec.pano_from_camera();
        let mut samples = Vec::new();
        for row in (0..spec.height).step_by(16) {
            for col in (0..spec.width).step_by(16) {
                let ray = level_from_camera * k.ray(col as f64, row as f64);
                // Floor at y = height, wall at z = 4·height (level frame).
                let t_floor = if ray.y > 0.0 { height / ray.y } else { f64::INFINITY };
                let t_wall = if ray.z > 0.0 {
                    4.0 * height / ray.z
                } else {
                    f64::INFINITY
                };
                let t = t_floor.min(t_wall);
                if t.is_finite() {
                    let depth = t; // ray has z = 1 in the camera frame
                    samples.push(DepthSample {
                        u: col as f64,
                        v: row as f64,
                        depth,
                        confidence: 1.0,
                    });
                }
            }
        }
        samples
    }

    #[test]
    fn camera_height_prior_recovers_the_scale() {
        for (yaw, pitch) in [(0.0, 0.0), (90.0, -20.0), (200.0, 10.0)] {
            let spec = ViewSpec::square(yaw, pitch, 90.0, 256);
            // The pose's unit is 0.4 m: a 1.6 m camera sits at height 4 in it.
            let samples = floor_and_wall(&spec, 4.0);
            let fit = fit_scale_to_camera_height(
                &samples,
                &spec.intrinsics(),
                &spec.pano_from_camera(),
                &FloorFit::default(),
            )
            .unwrap();
            assert!((fit.sigma - 0.4).abs() < 0.002, "yaw {yaw} pitch {pitch}: {fit:?}");
            assert_eq!(fit.source, ScaleSource::CameraHeight);
        }
    }

    /// Four views of one panorama, each with too few floor samples for a fit of its own:
    /// pooled in the level frame they give the floor.
    #[test]
    fn pooled_views_find_a_floor_none_finds_alone() {
        let settings = FloorFit::default();
        let mut pooled = Vec::new();
        for yaw in [0.0, 90.0, 180.0, 270.0] {
            let spec = ViewSpec::square(yaw, 0.0, 90.0, 256);
            let floor: Vec<DepthSample> = floor_and_wall(&spec, 4.0)
                .into_iter()
                .filter(|s| s.v > 200.0)
                .take(settings.min_inliers - 2)
                .collect();
            let (k, level) = (spec.intrinsics(), spec.pano_from_camera());
            assert!(
                fit_scale_to_camera_height(&floor, &k, &level, &settings).is_none(),
                "yaw {yaw}"
            );
            pooled.extend(floor_candidates(&floor, &k, &level, &settings));
        }
        let fit = fit_floor(&pooled, &settings).unwrap();
        assert!((fit.sigma - 0.4).abs() < 0.002, "{fit:?}");
        assert!(fit.support >= 4 * (settings.min_inliers - 2) - 1);
    }

    /// Frame poses of cameras at `centres` turned by `yaws` (radians, about the vertical, with
    /// a little roll): `x_i = R_i·(x_world − c_i)`, so `R_ab = R_b·R_aᵀ` and `t_ab = R_b·(c_a − c_b)`.
    pub(crate) fn frame_pose(centres: &[Vector3<f64>], yaws: &[f64], (a, b): (usize, usize)) -> FramePose {
        let turn = |i: usize| Rotation3::from_euler_angles(0.02 * i as f64, yaws[i], 0.0);
        FramePose {
            frames: (a, b),
            rotation: turn(b) * turn(a).inverse(),
            translation: turn(b) * (centres[a] - centres[b]),
            metric: Some(ScaleSource::CameraHeight),
        }
    }

    proptest! {
        #[test]
        fn a_chained_scale_recovers_the_baseline_of_a_consistent_graph(
            centres in prop::collection::vec((-20.0f64..20.0, -0.3f64..0.3, -20.0f64..20.0), 4..7),
            yaws in prop::collection::vec(-3.1f64..3.1, 7),
            unit in 0.05f64..20.0,
        ) {
            let centres: Vec<Vector3<f64>> = centres.iter().map(|&(x, y, z)| Vector3::new(x, y, z)).collect();
            let n = centres.len();
            prop_assume!((centres[0] - centres[n - 1]).norm() > 0.5);
            // Every frame pair metric, except (0, n−1), whose translation has an arbitrary unit.
            let mut poses: Vec<FramePose> = (0..n)
                .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
                .map(|pair| frame_pose(&centres, &yaws, pair))
                .collect();
            let last = poses.iter().position(|p| p.frames == (0, n - 1)).unwrap();
            let truth = poses[last].translation;
            poses[last].translation = truth / unit;
            poses[last].metric = None;
            let chained = chained_scales(&poses, &ChainSettings::default());
            for (i, c) in chained.iter().enumerate() {
                prop_assert_eq!(c.is_some(), i == last, "pose {} of {}: {:?}", i, poses.len(), c);
            }
            let c = chained[last].unwrap();
            prop_assert!((c.sigma - unit).abs() <= 1e-6 * unit, "{:?} against {}", c, unit);
            prop_assert_eq!(c.paths, n - 2);
            prop_assert_eq!(c.chained_poses, 2);
            prop_assert_eq!(c.source, ScaleSource::CameraHeight);
        }

        /// Along a chain of frames where only consecutive frames have metric poses, the two
        /// ends' pair borrows its baseline once compositions may chain the whole chain, and
        /// not before.
        #[test]
        fn a_long_chain_lends_the_baseline_of_its_ends(
            centres in prop::collection::vec((-20.0f64..20.0, -0.3f64..0.3, -20.0f64..20.0), 3..7),
            yaws in prop::collection::vec(-3.1f64..3.1, 7),
            unit in 0.05f64..20.0,
        ) {
            let centres: Vec<Vector3<f64>> = centres.iter().map(|&(x, y, z)| Vector3::new(x, y, z)).collect();
            let n = centres.len();
            prop_assume!((centres[0] - centres[n - 1]).norm() > 0.5);
            let mut poses: Vec<FramePose> = (1..n).map(|b| frame_pose(&centres, &yaws, (b - 1, b))).collect();
            let mut ends = frame_pose(&centres, &yaws, (0, n - 1));
            ends.translation /= unit;
            ends.metric = None;
            poses.push(ends);
            let settings = |max_chained_poses| ChainSettings { max_chained_poses, ..Default::default() };
            prop_assert_eq!(chained_scales(&poses, &settings(n - 2))[n - 1], None);
            let chained = chained_scales(&poses, &settings(n));
            prop_assert!(chained[..n - 1].iter().all(Option::is_none));
            let c = chained[n - 1].unwrap();
            prop_assert!((c.sigma - unit).abs() <= 1e-6 * unit, "{:?} against {}", c, unit);
            prop_assert_eq!((c.paths, c.chained_poses), (1, n - 1));
        }
    }

    /// The shortest agreeing compositions decide: where a shared frame lends a scale, longer
    /// paths are not asked, and where the shared frame's composition disagrees, a longer path
    /// that agrees lends it.
    #[test]
    fn the_shortest_agreeing_paths_lend_the_scale() {
        let centres = [
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 1.0),
            Vector3::new(2.0, 0.0, 2.5),
            Vector3::new(3.0, 0.0, 4.0),
        ];
        let yaws = [0.0, 0.2, 0.4, 0.6];
        let pose = |pair| frame_pose(&centres, &yaws, pair);
        let mut unscaled = pose((0, 3));
        unscaled.metric = None;
        let settings = ChainSettings {
            max_chained_poses: 3,
            ..Default::default()
        };
        let all = [pose((0, 1)), pose((1, 2)), pose((2, 3)), pose((1, 3)), unscaled];
        let through_one = chained_scales(&all, &settings)[4].unwrap();
        assert_eq!((through_one.paths, through_one.chained_poses), (1, 2));
        assert!((through_one.sigma - 1.0).abs() < 1e-9);
        // Frame 1's composition 5° off: the path through frames 1 and 2 still agrees.
        let mut turned = pose((1, 3));
        turned.rotation = Rotation3::from_euler_angles(0.0, 5f64.to_radians(), 0.0) * turned.rotation;
        let mut all = all;
        all[3] = turned;
        let through_two = chained_scales(&all, &settings)[4].unwrap();
        assert_eq!((through_two.paths, through_two.chained_poses), (1, 3));
        assert!((through_two.sigma - 1.0).abs() < 1e-9);
        // Through one shared frame only, nothing agrees.
        let one_frame = ChainSettings {
            max_chained_poses: 2,
            ..Default::default()
        };
        assert_eq!(chained_scales(&all, &one_frame)[4], None);
    }

    #[test]
    fn a_composition_that_disagrees_lends_no_scale() {
        let centres = [
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 2.0),
            Vector3::new(0.5, 0.0, 4.0),
        ];
        let yaws = [0.0, 0.3, 0.5];
        let pose = |pair| frame_pose(&centres, &yaws, pair);
        let mut unscaled = pose((0, 2));
        unscaled.metric = None;
        let settings = ChainSettings::default();
        let with = |ak: FramePose, kb: FramePose| chained_scales(&[ak, kb, unscaled], &settings)[2];
        // Through frame 1 (each side read forwards or backwards): the baseline itself.
        let depth = |mut p: FramePose| {
            p.metric = Some(ScaleSource::DepthModel);
            p
        };
        let through = with(depth(pose((0, 1))), depth(pose((1, 2)))).unwrap();
        assert!((through.sigma - 1.0).abs() < 1e-9 && through.source == ScaleSource::DepthModel);
        let backwards = with(pose((1, 0)), pose((2, 1))).unwrap();
        assert!((backwards.sigma - 1.0).abs() < 1e-9 && backwards.source == ScaleSource::CameraHeight);
        // A rotation 5° off, or a baseline pointing 15° away, is another geometry.
        let mut turned = pose((1, 2));
        turned.rotation = Rotation3::from_euler_angles(0.0, 5f64.to_radians(), 0.0) * turned.rotation;
        assert!(with(pose((0, 1)), turned).is_none());
        let mut swung = pose((1, 2));
        swung.translation = Rotation3::from_euler_angles(0.0, 0.6, 0.0) * swung.translation;
        assert!(with(pose((0, 1)), swung).is_none());
        // Nothing to borrow from: one side unscaled, or no shared frame.
        let mut half = pose((1, 2));
        half.metric = None;
        assert!(chained_scales(&[pose((0, 1)), half, unscaled], &settings)[2].is_none());
        assert!(chained_scales(&[pose((0, 1)), unscaled], &settings)[1].is_none());
    }

    #[test]
    fn camera_height_prior_needs_a_floor() {
        let spec = ViewSpec::square(0.0, 40.0, 60.0, 256); // looking up: no floor in view
        let samples = floor_and_wall(&spec, 4.0);
        assert!(
            fit_scale_to_camera_height(
                &samples,
                &spec.intrinsics(),
                &spec.pano_from_camera(),
                &FloorFit::default()
            )
            .is_none()
        );
    }
}
