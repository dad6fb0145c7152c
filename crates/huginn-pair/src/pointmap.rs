//! Relative pose from a pair of Dust3R point maps.
//!
//! Dust3R gives, for the first view's pixels and for the second view's pixels, 3D points in
//! the **first** camera's frame. The second camera's pose is then a PnP problem: its pixels
//! and their 3D points. Dust3R's own recipe estimates the focal length from the point map
//! first; Huginn knows every view's intrinsics exactly (it cut the views), so PnP runs with
//! the true camera matrix and the estimated focal length is only reported, as a check of the
//! model's geometry (`focal_ratio`, 1 when the model agrees with the camera).

use crate::cv;
use crate::model::PairError;
use huginn_core::Intrinsics;
use nalgebra::{Rotation3, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Vector};

/// One direction of a Dust3R pair at the model's resolution, row-major.
#[derive(Debug, Clone, Copy)]
pub struct PointMaps<'a> {
    pub width: usize,
    pub height: usize,
    /// `[H·W·3]`: the first view's pixels in the first camera's frame.
    pub points1: &'a [f32],
    pub conf1: &'a [f32],
    /// `[H·W·3]`: the second view's pixels, also in the first camera's frame.
    pub points2: &'a [f32],
    pub conf2: &'a [f32],
}

impl PointMaps<'_> {
    fn point(data: &[f32], k: usize) -> Vector3<f64> {
        Vector3::new(data[3 * k] as f64, data[3 * k + 1] as f64, data[3 * k + 2] as f64)
    }

    pub fn point1(&self, k: usize) -> Vector3<f64> {
        Self::point(self.points1, k)
    }

    pub fn point2(&self, k: usize) -> Vector3<f64> {
        Self::point(self.points2, k)
    }

    /// Mean confidence over both maps: Huginn's μ (REFERENCES.md).
    pub fn mean_confidence(&self) -> f64 {
        let sum: f64 = self.conf1.iter().chain(self.conf2).map(|c| *c as f64).sum();
        sum / (self.conf1.len() + self.conf2.len()).max(1) as f64
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PnpSettings {
    /// Most correspondences handed to PnP (a regular subsample of the confident ones).
    pub max_points: usize,
    /// Share of the second view's pixels kept, the most confident first.
    pub confident_share: f64,
    /// RANSAC inlier threshold in model pixels.
    pub reprojection_px: f32,
    pub iterations: i32,
}

impl Default for PnpSettings {
    fn default() -> Self {
        Self {
            max_points: 4096,
            confident_share: 0.5,
            reprojection_px: 3.0,
            iterations: 200,
        }
    }
}

/// The second camera's pose: `x_2 = R·x_1 + t`, `t` in the point maps' unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMapPose {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    pub inliers: usize,
    pub used: usize,
}

/// PnP with RANSAC on the most confident pixels of the second view. `k2`: the second view's
/// intrinsics in model pixels. `None` when too few usable points.
pub fn pose_from_point_maps(
    maps: &PointMaps,
    k2: &Intrinsics,
    settings: &PnpSettings,
) -> Result<Option<PointMapPose>, PairError> {
    let n = maps.width * maps.height;
    let mut order: Vec<usize> = (0..n)
        .filter(|k| {
            let p = maps.point2(*k);
            p.iter().all(|v| v.is_finite()) && maps.conf2[*k].is_finite()
        })
        .collect();
    order.sort_by(|a, b| maps.conf2[*b].total_cmp(&maps.conf2[*a]).then(a.cmp(b)));
    order.truncate(((n as f64 * settings.confident_share).ceil() as usize).max(6));
    // A regular subsample in pixel order, so the points spread over the image.
    order.sort_unstable();
    let step = order.len().div_ceil(settings.max_points.max(6)).max(1);
    let chosen: Vec<usize> = order.into_iter().step_by(step).collect();
    if chosen.len() < 6 {
        return Ok(None);
    }
    let object = cv::points3(chosen.iter().map(|k| maps.point2(*k)));
    let image = cv::points2(
        chosen
            .iter()
            .map(|k| ((k % maps.width) as f64, (k / maps.width) as f64)),
    );
    let camera = cv::camera_matrix(k2)?;
    let (mut rvec, mut tvec, mut inliers) = (Mat::default(), Mat::default(), Vector::<i32>::new());
    let found = calib3d::solve_pnp_ransac(
        &object,
        &image,
        &camera,
        &Mat::default(),
        &mut rvec,
        &mut tvec,
        false,
        settings.iterations,
        settings.reprojection_px,
        0.999,
        &mut inliers,
        calib3d::SOLVEPNP_EPNP,
    )?;
    if !found || inliers.len() < 6 {
        return Ok(None);
    }
    // Polish on the inliers with Levenberg–Marquardt from the RANSAC pose.
    let keep: Vec<usize> = inliers.iter().map(|i| chosen[i as usize]).collect();
    let object_in = cv::points3(keep.iter().map(|k| maps.point2(*k)));
    let image_in = cv::points2(keep.iter().map(|k| ((k % maps.width) as f64, (k / maps.width) as f64)));
    calib3d::solve_pnp(
        &object_in,
        &image_in,
        &camera,
        &Mat::default(),
        &mut rvec,
        &mut tvec,
        true,
        calib3d::SOLVEPNP_ITERATIVE,
    )?;
    let mut r = Mat::default();
    calib3d::rodrigues_def(&rvec, &mut r)?;
    Ok(Some(PointMapPose {
        rotation: Rotation3::from_matrix_unchecked(cv::read3x3(&r)?),
        translation: cv::read_vector3(&tvec)?,
        inliers: keep.len(),
        used: chosen.len(),
    }))
}

type FocalSample = (f64, f64, f64, f64);

/// Dust3R's focal length estimate for the first view: the `f` that best maps its points to
/// its pixels with the principal point at the centre, robustly (Weiszfeld iterations of the
/// L1 reprojection error), from a least-squares start.
pub fn estimate_focal(maps: &PointMaps) -> Option<f64> {
    let (cx, cy) = ((maps.width as f64 - 1.0) / 2.0, (maps.height as f64 - 1.0) / 2.0);
    // (u − cx, v − cy, x/z, y/z) per sampled pixel.
    let samples: Vec<FocalSample> = (0..maps.width * maps.height)
        .step_by(((maps.width * maps.height) / 8192).max(1))
        .filter_map(|k| {
            let p = maps.point1(k);
            (p.z > 1e-9 && p.iter().all(|v| v.is_finite())).then(|| {
                let (u, v) = ((k % maps.width) as f64 - cx, (k / maps.width) as f64 - cy);
                (u, v, p.x / p.z, p.y / p.z)
            })
        })
        .collect();
    if samples.len() < 2 {
        return None;
    }
    let solve = |weights: &dyn Fn(&FocalSample) -> f64| {
        let (num, den) = samples.iter().fold((0.0, 0.0), |(n, d), s| {
            let w = weights(s);
            (n + w * (s.0 * s.2 + s.1 * s.3), d + w * (s.2 * s.2 + s.3 * s.3))
        });
        (den > 0.0).then(|| num / den)
    };
    let mut focal = solve(&|_| 1.0)?;
    for _ in 0..10 {
        let f = focal;
        focal = solve(&|s| 1.0 / ((s.0 - f * s.2).hypot(s.1 - f * s.3)).max(1e-6))?;
    }
    (focal.is_finite() && focal > 0.0).then_some(focal)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact point maps of two cameras looking at a smooth surface: b's pixels at their own
    /// depths, carried into a's frame.
    fn exact(
        width: usize,
        height: usize,
        k: &Intrinsics,
        r: &Rotation3<f64>,
        t: &Vector3<f64>,
    ) -> (Vec<f32>, Vec<f32>) {
        let depth = |u: f64, v: f64, phase: f64| 4.0 + 0.8 * (u / 7.0 + phase).sin() + 0.6 * (v / 5.0 - phase).cos();
        let mut p1 = Vec::new();
        let mut p2 = Vec::new();
        for i in 0..height {
            for j in 0..width {
                let (u, v) = (j as f64, i as f64);
                let x1 = k.ray(u, v) * depth(u, v, 0.3);
                let x2_own = k.ray(u, v) * depth(u, v, 1.7);
                let x2_in_1 = r.inverse() * (x2_own - t);
                p1.extend(x1.iter().map(|c| *c as f32));
                p2.extend(x2_in_1.iter().map(|c| *c as f32));
            }
        }
        (p1, p2)
    }

    fn intrinsics(width: usize, height: usize, focal: f64) -> Intrinsics {
        Intrinsics {
            fx: focal,
            fy: focal,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    }

    #[test]
    fn pnp_recovers_the_pose_from_exact_point_maps() {
        let (w, h) = (64, 48);
        let k = intrinsics(w, h, 40.0);
        for (axis, angle, t) in [
            (Vector3::y_axis(), 10.0f64, Vector3::new(0.3, 0.0, 0.1)),
            (Vector3::x_axis(), -7.0, Vector3::new(-0.1, 0.2, -0.4)),
            (Vector3::z_axis(), 3.0, Vector3::new(0.0, 0.0, 0.8)),
        ] {
            let r = Rotation3::from_axis_angle(&axis, angle.to_radians());
            let (p1, p2) = exact(w, h, &k, &r, &t);
            let conf = vec![3.0f32; w * h];
            let maps = PointMaps {
                width: w,
                height: h,
                points1: &p1,
                conf1: &conf,
                points2: &p2,
                conf2: &conf,
            };
            let pose = pose_from_point_maps(&maps, &k, &PnpSettings::default())
                .unwrap()
                .unwrap();
            let rotation_error = huginn_core::camera::rotation_angle_deg(&(pose.rotation * r.inverse()));
            assert!(rotation_error < 0.01, "{rotation_error}°");
            assert!((pose.translation - t).norm() < 1e-3, "{} vs {t}", pose.translation);
            assert!((estimate_focal(&maps).unwrap() - 40.0).abs() < 1e-3);
        }
    }

    #[test]
    fn pnp_ignores_corrupted_points() {
        let (w, h) = (64, 48);
        let k = intrinsics(w, h, 40.0);
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.2);
        let t = Vector3::new(0.5, 0.0, 0.2);
        let (p1, mut p2) = exact(w, h, &k, &r, &t);
        // Every seventh point thrown far off, as a network does at depth edges.
        for k in (0..w * h).step_by(7) {
            p2[3 * k] += 3.0;
            p2[3 * k + 2] *= 0.5;
        }
        let conf = vec![2.0f32; w * h];
        let maps = PointMaps {
            width: w,
            height: h,
            points1: &p1,
            conf1: &conf,
            points2: &p2,
            conf2: &conf,
        };
        let pose = pose_from_point_maps(&maps, &k, &PnpSettings::default())
            .unwrap()
            .unwrap();
        assert!(huginn_core::camera::rotation_angle_deg(&(pose.rotation * r.inverse())) < 0.05);
        assert!((pose.translation - t).norm() < 5e-3);
        assert!(pose.inliers < pose.used);
    }

    #[test]
    fn confidence_is_the_mean_over_both_maps() {
        let (p, c1, c2) = (vec![0.0f32; 6], vec![1.0f32, 3.0], vec![5.0f32, 7.0]);
        let maps = PointMaps {
            width: 2,
            height: 1,
            points1: &p,
            conf1: &c1,
            points2: &p,
            conf2: &c2,
        };
        assert_eq!(maps.mean_confidence(), 4.0);
    }
}
