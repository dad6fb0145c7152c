//! The estimator that needs no weights: SIFT keypoints, mutual ratio-test matching, a
//! MAGSAC++ essential matrix with cheirality, and a homography that catches pure rotations.
//!
//! Why OpenCV: its SIFT and USAC solvers were the only ones measured on this kind of pair that
//! got every street pair right (REFERENCES.md: ORB/BRIEF descriptors are too weak, kornia-rs'
//! two-view estimator failed, rust-cv does not build on stable Rust).
//!
//! * μ is the number of matches the chosen model explains (essential inliers that pass the
//!   cheirality check, or homography inliers for a rotation); τ is calibrated on the synthetic
//!   scenes (`tests/estimators.rs`).
//! * A pure rotation (no baseline) is told apart from a translation by fitting a rotation to
//!   the matches directly (the homography of a rotation is `K·R·K⁻¹`): when that rotation
//!   explains the matches to within the keypoint noise, there is no parallax to measure a
//!   translation direction from, and the pose says so (`translation: None`).
//! * Depth samples are the triangulated inliers, in units of the baseline (`|t| = 1`),
//!   weighted by their triangulation angle (a point seen under a small angle has a poorly
//!   known depth).

use crate::cv;
use crate::model::{PairError, PairEstimate, PairModel, RelativePose, View, ViewCache, ViewKey};
use huginn_core::Intrinsics;
use huginn_core::scale::DepthSample;
use nalgebra::{Rotation3, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat, Vector};
use opencv::features2d::SIFT;
use opencv::prelude::*;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// The estimator's settings; the defaults are what the tests calibrate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SiftSettings {
    /// Most keypoints kept per view (the strongest).
    pub features: i32,
    /// Lowe's ratio: best match distance under this share of the second best.
    pub ratio: f32,
    /// Essential-matrix inlier threshold, pixels.
    pub essential_threshold_px: f64,
    /// Homography inlier threshold, pixels.
    pub homography_threshold_px: f64,
    /// A rotation that explains the matches to within this median residual (pixels) means
    /// no measurable baseline.
    pub rotation_residual_px: f64,
    /// τ: fewest explained matches for the views to count as overlapping.
    pub threshold: f64,
    /// Views whose keypoints are kept for reuse.
    pub cached_views: usize,
    /// A translation explaining fewer than τ matches gets a second, guided matching along its
    /// epipolar lines before it is judged.
    pub guided_matching: bool,
}

impl Default for SiftSettings {
    fn default() -> Self {
        Self {
            features: 2000,
            ratio: 0.85,
            essential_threshold_px: 1.0,
            homography_threshold_px: 1.5,
            rotation_residual_px: 0.5,
            threshold: 20.0,
            cached_views: 256,
            guided_matching: true,
        }
    }
}

/// Keypoints (pixel centres) and their 128-float descriptors, row by row.
#[derive(Debug)]
struct Features {
    points: Vec<(f64, f64)>,
    descriptors: Vec<f32>,
}

pub struct SiftEstimator {
    settings: SiftSettings,
    cache: ViewCache<Features>,
}

/// Fewest mutual matches worth fitting a model to.
const MIN_MATCHES: usize = 12;

impl SiftEstimator {
    pub fn new(settings: SiftSettings) -> Result<Self, PairError> {
        if settings.features < 50 || !(0.5..=1.0).contains(&settings.ratio) || settings.threshold <= 0.0 {
            return Err(PairError::BadInput(format!(
                "SIFT settings: features must be ≥ 50 (got {}), ratio in 0.5..=1 (got {}), threshold > 0 (got {})",
                settings.features, settings.ratio, settings.threshold
            )));
        }
        Ok(Self {
            cache: ViewCache::new(settings.cached_views),
            settings,
        })
    }

    pub fn settings(&self) -> &SiftSettings {
        &self.settings
    }

    fn pair(&self, a: &View, fa: &Features, b: &View, fb: &Features) -> Result<PairEstimate, PairError> {
        let s = &self.settings;
        let mut evidence = BTreeMap::new();
        evidence.insert("keypoints_a", fa.points.len() as f64);
        evidence.insert("keypoints_b", fb.points.len() as f64);
        let mut matches = crate::matching::mutual_matches(&fa.descriptors, &fb.descriptors, s.ratio);
        evidence.insert("matches", matches.len() as f64);
        let mut estimate = PairEstimate {
            pose: None,
            confidence: 0.0,
            threshold: s.threshold,
            depth_samples: Vec::new(),
            evidence,
        };
        if matches.len() < MIN_MATCHES {
            return Ok(estimate);
        }
        let (ka, kb) = (a.spec.intrinsics(), b.spec.intrinsics());
        let focal = (ka.fx + kb.fx) / 2.0;
        let mut fitted = self.fit((fa, &ka), (fb, &kb), &matches)?;
        // A second look at a translation that explains too few matches: wide baselines and
        // strong rotations distort the views' patches, so the global ratio test drops many true
        // correspondences. Matching again along the first fit's epipolar lines, against far
        // fewer rivals, recovers them; the pose is then fitted afresh on the larger set.
        if s.guided_matching
            && !fitted.rotation_explains(focal, s.rotation_residual_px)
            && let Some(t) = &fitted.translation
        {
            let seed = t.inlier_count();
            if seed >= MIN_GUIDED_SEED && (seed as f64) < s.threshold {
                let guided = guided_matches((fa, &ka), (fb, &kb), &matches, t, s.ratio, s.essential_threshold_px);
                estimate.evidence.insert("guided_matches", guided.len() as f64);
                if guided.len() > seed {
                    let refit = self.fit((fa, &ka), (fb, &kb), &guided)?;
                    if refit.translation.as_ref().is_some_and(|r| r.inlier_count() > seed) {
                        matches = guided;
                        fitted = refit;
                    }
                }
            }
        }

        let est = &mut estimate.evidence;
        if let Some(r) = &fitted.rotation {
            est.insert("homography_inliers", r.inliers as f64);
            est.insert("rotation_residual_px", r.residual_rad * focal);
        }
        if let Some(t) = &fitted.translation {
            est.insert("essential_inliers", t.inlier_count() as f64);
            est.insert("parallax_deg", t.parallax_deg);
        }

        let rotation_explains = fitted.rotation_explains(focal, s.rotation_residual_px);
        match (fitted.rotation, fitted.translation) {
            (Some(r), _) if rotation_explains => {
                estimate.confidence = r.inliers as f64;
                estimate.pose = Some(RelativePose {
                    rotation: r.rotation,
                    translation: None,
                });
            }
            (_, Some(t)) => {
                estimate.confidence = t.inlier_count() as f64;
                estimate.depth_samples = depth_samples(&matches, fa, &t);
                estimate.pose = Some(RelativePose {
                    rotation: t.rotation,
                    translation: Some(t.translation),
                });
            }
            (Some(r), None) => {
                // No essential matrix, yet a homography: a plane seen from two places, or a
                // rotation with more noise than expected. The rotation is the best we have.
                estimate.confidence = r.inliers as f64;
                estimate.pose = Some(RelativePose {
                    rotation: r.rotation,
                    translation: None,
                });
            }
            (None, None) => {}
        }
        Ok(estimate)
    }

    /// Both fits (a rotation through a homography, a translation through an essential matrix)
    /// on one set of matches.
    fn fit(
        &self,
        (fa, ka): (&Features, &Intrinsics),
        (fb, kb): (&Features, &Intrinsics),
        matches: &[(usize, usize)],
    ) -> Result<Fitted, PairError> {
        let s = &self.settings;
        let rays_a: Vec<Vector3<f64>> = matches
            .iter()
            .map(|(i, _)| ka.ray(fa.points[*i].0, fa.points[*i].1))
            .collect();
        let rays_b: Vec<Vector3<f64>> = matches
            .iter()
            .map(|(_, j)| kb.ray(fb.points[*j].0, fb.points[*j].1))
            .collect();
        // OpenCV's USAC solvers are tuned for pixel coordinates (their neighbourhood grids and
        // thresholds are in pixels), so both fits run on pixels with the real camera matrices.
        let pixels_a = cv::points2(matches.iter().map(|(i, _)| fa.points[*i]));
        let pixels_b = cv::points2(matches.iter().map(|(_, j)| fb.points[*j]));
        let cameras = (cv::camera_matrix(ka)?, cv::camera_matrix(kb)?);
        let rotation = fit_rotation(
            &pixels_a,
            &pixels_b,
            (ka, kb),
            &rays_a,
            &rays_b,
            s.homography_threshold_px,
        )?;
        let translation = fit_translation(
            &pixels_a,
            &pixels_b,
            &rays_a,
            &rays_b,
            &cameras,
            ka == kb,
            s.essential_threshold_px,
        )?;
        Ok(Fitted { rotation, translation })
    }
}

/// What [`SiftEstimator::fit`] found.
struct Fitted {
    rotation: Option<RotationFit>,
    translation: Option<TranslationFit>,
}

impl Fitted {
    /// The rotation explains the matches to within the keypoint noise: no measurable baseline.
    fn rotation_explains(&self, focal: f64, residual_px: f64) -> bool {
        self.rotation
            .as_ref()
            .is_some_and(|r| r.residual_rad * focal <= residual_px)
    }
}

/// Fewest essential inliers worth a guided second look: below this the first fit is as
/// likely chance as geometry, and its epipolar lines would guide nowhere.
const MIN_GUIDED_SEED: usize = 8;

/// Matches along the epipolar lines of `fit`: each keypoint of a takes its nearest descriptor
/// among b's keypoints within twice the essential threshold of its line (both ways), when that
/// one passes the ratio test against its rivals in the band and looks no less alike than the
/// fit's own inliers do (its descriptor distance at most their largest); each keypoint of b
/// keeps its nearest. The fit's inliers are kept.
fn guided_matches(
    (fa, ka): (&Features, &Intrinsics),
    (fb, kb): (&Features, &Intrinsics),
    matches: &[(usize, usize)],
    fit: &TranslationFit,
    ratio: f32,
    threshold_px: f64,
) -> Vec<(usize, usize)> {
    // x_b = R x_a + t, so b's rays meet the lines E·r_a and a's rays the lines Eᵀ·r_b.
    let essential = fit.translation.cross_matrix() * fit.rotation.matrix();
    fn descriptor(f: &Features, k: usize) -> &[f32] {
        &f.descriptors[k * 128..(k + 1) * 128]
    }
    let distance = |i: usize, j: usize| -> f32 {
        descriptor(fa, i)
            .iter()
            .zip(descriptor(fb, j))
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f32>()
            .sqrt()
    };
    let inliers: Vec<(usize, usize)> = matches
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(m, _)| *m)
        .collect();
    let Some(bound) = inliers.iter().map(|&(i, j)| distance(i, j)).max_by(f32::total_cmp) else {
        return Vec::new();
    };
    let band = 2.0 * threshold_px;
    let rays_b: Vec<Vector3<f64>> = fb.points.iter().map(|p| kb.ray(p.0, p.1)).collect();
    let lines_in_a: Vec<Vector3<f64>> = rays_b.iter().map(|r| essential.transpose() * r).collect();
    // Pixels off a line l in normalised coordinates: |r·l| / |l.xy| times the focal length.
    let off = |line: &Vector3<f64>, ray: &Vector3<f64>, focal: f64| {
        let norm = line.x.hypot(line.y);
        if norm < 1e-12 {
            f64::INFINITY
        } else {
            line.dot(ray).abs() / norm * focal
        }
    };
    // For each keypoint of b, its best guided match so far: (distance, keypoint of a).
    let mut best_of_b: Vec<Option<(f32, usize)>> = vec![None; fb.points.len()];
    for (i, p) in fa.points.iter().enumerate() {
        let ray_a = ka.ray(p.0, p.1);
        let line_in_b = essential * ray_a;
        let (mut first, mut second): (Option<(f32, usize)>, f32) = (None, f32::INFINITY);
        for (j, (ray_b, line_in_a)) in rays_b.iter().zip(&lines_in_a).enumerate() {
            if off(&line_in_b, ray_b, kb.fx) > band || off(line_in_a, &ray_a, ka.fx) > band {
                continue;
            }
            let d = distance(i, j);
            match first {
                Some((d1, _)) if d >= d1 => second = second.min(d),
                _ => {
                    if let Some((d1, _)) = first {
                        second = second.min(d1);
                    }
                    first = Some((d, j));
                }
            }
        }
        if let Some((d, j)) = first
            && d <= bound
            && d < ratio * second
            && best_of_b[j].is_none_or(|(kept, _)| d < kept)
        {
            best_of_b[j] = Some((d, i));
        }
    }
    let mut guided: Vec<(usize, usize)> = best_of_b
        .iter()
        .enumerate()
        .filter_map(|(j, m)| m.map(|(_, i)| (i, j)))
        .collect();
    for m in inliers {
        if !guided.iter().any(|g| g.0 == m.0 || g.1 == m.1) {
            guided.push(m);
        }
    }
    guided.sort_unstable();
    guided
}

impl PairModel for SiftEstimator {
    fn name(&self) -> String {
        let s = &self.settings;
        format!(
            "sift-magsac(features={},ratio={},essential_px={},homography_px={},rotation_px={}{})",
            s.features,
            s.ratio,
            s.essential_threshold_px,
            s.homography_threshold_px,
            s.rotation_residual_px,
            if s.guided_matching { ",guided" } else { "" }
        )
    }

    fn threshold(&self) -> f64 {
        self.settings.threshold
    }

    /// Each view's keypoints once, then every pair, both spread over the cores: a batch's
    /// views and pairs are independent of one another, and every step is deterministic
    /// (OpenCV's USAC solvers seed their own generator), so the estimates are those of the
    /// pairs taken one by one, in the same order.
    fn estimate_batch(&mut self, pairs: &[(&View, &View)]) -> Result<Vec<PairEstimate>, PairError> {
        // Held here for the whole batch: a batch can hold more views than the cache keeps.
        let mut features: HashMap<ViewKey, Arc<Features>> = HashMap::new();
        let mut missing: Vec<&View> = Vec::new();
        for view in pairs.iter().flat_map(|(a, b)| [*a, *b]) {
            if features.contains_key(&view.key) || missing.iter().any(|m| m.key == view.key) {
                continue;
            }
            match self.cache.get(&view.key) {
                Some(f) => {
                    features.insert(view.key, f);
                }
                None => missing.push(view),
            }
        }
        let most = self.settings.features;
        let detected: Vec<Result<Features, PairError>> = missing.par_iter().map(|v| detect(v, most)).collect();
        for (view, f) in missing.iter().zip(detected) {
            let f = Arc::new(f?);
            self.cache.insert(view.key, f.clone());
            features.insert(view.key, f);
        }
        let this = &*self;
        pairs
            .par_iter()
            .map(|(a, b)| this.pair(a, &features[&a.key], b, &features[&b.key]))
            .collect()
    }

    fn clear_cache(&mut self) {
        self.cache.clear();
    }
}

/// The SIFT descriptors of a view, `matching::DESCRIPTOR_LEN` floats each, exactly as the
/// estimator detects them (at most `features`, the strongest): what the matching bench
/// matches, so that it times the estimator's own input.
pub fn descriptors(view: &View, features: i32) -> Result<Vec<f32>, PairError> {
    Ok(detect(view, features)?.descriptors)
}

fn detect(view: &View, features: i32) -> Result<Features, PairError> {
    let grey = cv::grey(&view.image);
    let image = Mat::new_rows_cols_with_data(view.image.height() as i32, view.image.width() as i32, &grey)?;
    let mut sift = SIFT::create(features, 3, 0.04, 10.0, 1.6)?;
    let mut keypoints = Vector::<core::KeyPoint>::new();
    let mut descriptors = Mat::default();
    sift.detect_and_compute(&image, &core::no_array(), &mut keypoints, &mut descriptors, false)?;
    let points = keypoints
        .iter()
        .map(|k| (k.pt().x as f64, k.pt().y as f64))
        .collect::<Vec<_>>();
    let descriptors = if points.is_empty() {
        Vec::new()
    } else {
        descriptors.data_typed::<f32>()?.to_vec()
    };
    Ok(Features { points, descriptors })
}

struct RotationFit {
    rotation: Rotation3<f64>,
    inliers: usize,
    /// Median angle between b's rays and the rotated rays of a, over the inliers (radians).
    residual_rad: f64,
}

/// A homography between the pixels, in normalised coordinates (`K_b⁻¹·H·K_a`, which is `R`
/// up to scale for a pure rotation), taken to its nearest rotation.
fn fit_rotation(
    pa: &Vector<core::Point2d>,
    pb: &Vector<core::Point2d>,
    (ka, kb): (&Intrinsics, &Intrinsics),
    rays_a: &[Vector3<f64>],
    rays_b: &[Vector3<f64>],
    threshold_px: f64,
) -> Result<Option<RotationFit>, PairError> {
    let mut mask = Mat::default();
    let h = calib3d::find_homography_ext(pa, pb, calib3d::USAC_MAGSAC, threshold_px, &mut mask, 2000, 0.999)?;
    if h.empty() {
        return Ok(None);
    }
    let h = cv::read3x3(&h)?;
    let Some(kb_inverse) = kb.matrix().try_inverse() else {
        return Ok(None);
    };
    let mut normalised = kb_inverse * h * ka.matrix();
    if normalised.determinant() < 0.0 {
        normalised = -normalised;
    }
    let rotation = cv::nearest_rotation(&normalised);
    let inliers = cv::read_mask(&mask, rays_a.len())?;
    let mut residuals: Vec<f64> = rays_a
        .iter()
        .zip(rays_b)
        .zip(&inliers)
        .filter(|(_, k)| **k)
        .map(|((ra, rb), _)| cv::angle_deg(&(rotation * ra), rb).to_radians())
        .collect();
    let count = residuals.len();
    Ok(cv::median(&mut residuals).map(|residual_rad| RotationFit {
        rotation,
        inliers: count,
        residual_rad,
    }))
}

struct TranslationFit {
    rotation: Rotation3<f64>,
    /// Unit length.
    translation: Vector3<f64>,
    /// Per match: an essential inlier in front of both cameras.
    inliers: Vec<bool>,
    /// Triangulated points in a's frame (non-homogeneous), per match.
    points: Vec<Option<Vector3<f64>>>,
    /// Median angle between b's rays and a's rays rotated into b, over the inliers.
    parallax_deg: f64,
}

impl TranslationFit {
    fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|k| **k).count()
    }
}

fn fit_translation(
    pa: &Vector<core::Point2d>,
    pb: &Vector<core::Point2d>,
    rays_a: &[Vector3<f64>],
    rays_b: &[Vector3<f64>],
    (camera_a, camera_b): &(Mat, Mat),
    same_camera: bool,
    threshold_px: f64,
) -> Result<Option<TranslationFit>, PairError> {
    let mut mask = Mat::default();
    let e = if same_camera {
        calib3d::find_essential_mat(
            pa,
            pb,
            camera_a,
            calib3d::USAC_MAGSAC,
            0.999,
            threshold_px,
            2000,
            &mut mask,
        )?
    } else {
        let none = Mat::default();
        calib3d::find_essential_mat_3(
            pa,
            pb,
            camera_a,
            &none,
            camera_b,
            &none,
            calib3d::RANSAC,
            0.999,
            threshold_px,
            &mut mask,
        )?
    };
    if e.rows() < 3 || e.cols() != 3 {
        return Ok(None);
    }
    let e = e.row_range(&core::Range::new(0, 3)?)?.try_clone()?;
    let (mut r, mut t, mut triangulated) = (Mat::default(), Mat::default(), Mat::default());
    // Points farther than this many baselines count as at infinity (and fail cheirality).
    let distance = 200.0;
    // recoverPose takes one camera matrix: give it normalised coordinates and the identity.
    let na = cv::points2(rays_a.iter().map(|r| (r.x, r.y)));
    let nb = cv::points2(rays_b.iter().map(|r| (r.x, r.y)));
    let eye = cv::identity()?;
    calib3d::recover_pose_triangulated(
        &e,
        &na,
        &nb,
        &eye,
        &mut r,
        &mut t,
        distance,
        &mut mask,
        &mut triangulated,
    )?;
    let inliers = cv::read_mask(&mask, pa.len())?;
    if !inliers.iter().any(|k| *k) {
        return Ok(None);
    }
    let rotation = Rotation3::from_matrix_unchecked(cv::read3x3(&r)?);
    let translation = cv::read_vector3(&t)?.normalize();
    let mut homogeneous = Mat::default();
    triangulated.convert_to(&mut homogeneous, core::CV_64F, 1.0, 0.0)?;
    let n = pa.len();
    let mut points = vec![None; n];
    if homogeneous.rows() == 4 && homogeneous.cols() as usize == n {
        for (k, point) in points.iter_mut().enumerate() {
            let get = |row: i32| homogeneous.at_2d::<f64>(row, k as i32).copied();
            let w = get(3)?;
            if inliers[k] && w.abs() > 1e-12 {
                let p = Vector3::new(get(0)? / w, get(1)? / w, get(2)? / w);
                *point = (p.z > 0.0 && p.iter().all(|v| v.is_finite())).then_some(p);
            }
        }
    }
    let mut parallax: Vec<f64> = (0..n)
        .filter(|k| inliers[*k])
        .map(|k| cv::angle_deg(&(rotation * rays_a[k]), &rays_b[k]))
        .collect();
    Ok(Some(TranslationFit {
        rotation,
        translation,
        inliers,
        points,
        parallax_deg: cv::median(&mut parallax).unwrap_or(0.0),
    }))
}

/// Triangulated inliers as depth samples in view a, weighted by triangulation angle.
fn depth_samples(matches: &[(usize, usize)], fa: &Features, fit: &TranslationFit) -> Vec<DepthSample> {
    // Camera b's centre in a's frame: x_b = R x_a + t = 0 ⇒ x_a = −Rᵀ t.
    let centre_b = -(fit.rotation.inverse() * fit.translation);
    matches
        .iter()
        .zip(&fit.points)
        .filter_map(|((i, _), p)| {
            let p = (*p)?;
            let angle = cv::angle_deg(&p, &(p - centre_b));
            // Depth error grows as 1/angle: under 0.2° the depth is mostly noise.
            (angle >= 0.2).then(|| DepthSample {
                u: fa.points[*i].0,
                v: fa.points[*i].1,
                depth: p.z,
                confidence: (angle / 2.0).min(1.0),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use huginn_core::ViewSpec;

    /// A small deterministic generator (the test needs no crate for it).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Two views of 60 points; in b, every other point has a look-alike keypoint (a repeated
    /// texture) far from its epipolar line. The look-alikes defeat the global ratio test, not
    /// the guided matching.
    #[test]
    fn guided_matching_recovers_correspondences_the_ratio_test_drops_and_takes_no_look_alike() {
        let spec = ViewSpec {
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            fov_deg: 90.0,
            width: 256,
            height: 256,
        };
        let k = spec.intrinsics();
        let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians());
        let translation = Vector3::new(-1.0, 0.1, 0.3).normalize();
        let mut rng = Lcg(7);
        let (mut fa, mut fb) = (
            Features {
                points: Vec::new(),
                descriptors: Vec::new(),
            },
            Features {
                points: Vec::new(),
                descriptors: Vec::new(),
            },
        );
        let mut truth = Vec::new();
        let mut look_alikes = Vec::new();
        while truth.len() < 60 {
            let p = Vector3::new(rng.next() * 6.0 - 3.0, rng.next() * 6.0 - 3.0, 3.0 + rng.next() * 5.0);
            let (Some(pa), Some(pb)) = (k.project(&p), k.project(&(rotation * p + translation))) else {
                continue;
            };
            let inside = |(u, v): (f64, f64)| (0.0..255.0).contains(&u) && (0.0..255.0).contains(&v);
            if !inside(pa) || !inside(pb) {
                continue;
            }
            let descriptor: Vec<f32> = (0..128).map(|_| (rng.next() * 40.0) as f32).collect();
            let noisy = |rng: &mut Lcg| -> Vec<f32> {
                descriptor.iter().map(|d| d + (rng.next() * 2.0 - 1.0) as f32).collect()
            };
            fa.points.push(pa);
            fa.descriptors.extend(&descriptor);
            truth.push((fa.points.len() - 1, fb.points.len()));
            fb.points.push(pb);
            fb.descriptors.extend(noisy(&mut rng));
            if truth.len() % 2 == 0 {
                // The look-alike: the mirror image of the true keypoint, off its epipolar line.
                look_alikes.push(fb.points.len());
                fb.points.push((255.0 - pb.0, 255.0 - pb.1));
                fb.descriptors.extend(noisy(&mut rng));
            }
        }
        let plain = crate::matching::mutual_matches(&fa.descriptors, &fb.descriptors, 0.85);
        assert!(plain.len() <= 32, "the ratio test keeps {} of 60", plain.len());
        assert!(plain.iter().all(|m| truth.contains(m)));
        let fit = TranslationFit {
            rotation,
            translation,
            inliers: vec![true; plain.len()],
            points: vec![None; plain.len()],
            parallax_deg: 10.0,
        };
        let guided = guided_matches((&fa, &k), (&fb, &k), &plain, &fit, 0.85, 1.0);
        let recovered = guided.iter().filter(|m| truth.contains(m)).count();
        assert!(recovered >= 55, "guided matching recovers {recovered} of 60");
        assert!(
            guided.iter().all(|m| !look_alikes.contains(&m.1)),
            "a look-alike was matched: {guided:?}"
        );
    }
}
