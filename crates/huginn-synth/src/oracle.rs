//! The true relative pose and geometric overlap of two views of a synthetic video.
//!
//! This is what every pair estimate is scored against: the rotation and metric translation
//! between two perspective cameras (OpenCV convention, `x_b = R·x_a + t`, in metres), and
//! the share of view a's pixels whose surface point is also visible in view b (inside its
//! image and not hidden behind something nearer).

use crate::truth::{FrameTruth, Truth};
use huginn_core::ViewSpec;
use nalgebra::{Rotation3, Vector3};

/// The ground truth of one view pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruePair {
    /// `R_b_from_a`.
    pub rotation: Rotation3<f64>,
    /// Metres, in view b's camera frame: `x_b = R·x_a + t`.
    pub translation_m: Vector3<f64>,
    /// Share of view a's pixels (sky counts as not shared) that view b also sees, 0..1.
    pub overlap: f64,
}

/// Side of the depth maps the overlap is measured on: coarse, since it is a share of pixels.
const OVERLAP_GRID: u32 = 96;

/// A surface point counts as visible in b when b's own depth there is within this fraction.
const DEPTH_TOLERANCE: f64 = 0.03;

/// The pose of camera `spec` of a frame: `R_world_from_camera` and the centre.
fn camera(frame: &FrameTruth, spec: &ViewSpec) -> (Rotation3<f64>, Vector3<f64>) {
    (
        frame.pose().world_from_pano() * spec.pano_from_camera(),
        Vector3::from(frame.position_m),
    )
}

/// The true relative pose of view `b` of `frame_b` with respect to view `a` of `frame_a`.
pub fn relative_pose(
    frame_a: &FrameTruth,
    a: &ViewSpec,
    frame_b: &FrameTruth,
    b: &ViewSpec,
) -> (Rotation3<f64>, Vector3<f64>) {
    let (r_wa, c_a) = camera(frame_a, a);
    let (r_wb, c_b) = camera(frame_b, b);
    let r = r_wb.inverse() * r_wa;
    let t = r_wb.inverse() * (c_a - c_b);
    (r, t)
}

/// Same field of view, fewer pixels: overlap is a share, not a pixel-exact mask.
fn coarse(s: &ViewSpec) -> ViewSpec {
    let scale = OVERLAP_GRID as f64 / s.width.max(s.height) as f64;
    ViewSpec {
        width: ((s.width as f64 * scale).round() as u32).max(2),
        height: ((s.height as f64 * scale).round() as u32).max(2),
        ..*s
    }
}

/// Ground truth for many view pairs of one video, re-tracing each view's depth only once.
pub struct Oracle<'a> {
    truth: &'a Truth,
    depth: std::collections::HashMap<(u64, [u64; 6]), Vec<f32>>,
}

impl<'a> Oracle<'a> {
    pub fn new(truth: &'a Truth) -> Self {
        Self {
            truth,
            depth: Default::default(),
        }
    }

    fn depth(&mut self, frame: &FrameTruth, spec: &ViewSpec) -> &[f32] {
        let key = (frame.index, spec.bits());
        let truth = self.truth;
        self.depth.entry(key).or_insert_with(|| truth.depth_view(frame, spec))
    }

    /// Pose and overlap of a view pair.
    pub fn pair(&mut self, frame_a: &FrameTruth, a: &ViewSpec, frame_b: &FrameTruth, b: &ViewSpec) -> TruePair {
        let (rotation, translation_m) = relative_pose(frame_a, a, frame_b, b);
        let (ca, cb) = (coarse(a), coarse(b));
        let depth_b = self.depth(frame_b, &cb).to_vec();
        let depth_a = self.depth(frame_a, &ca);
        let (ka, kb) = (ca.intrinsics(), cb.intrinsics());
        let mut shared = 0usize;
        for row in 0..ca.height {
            for col in 0..ca.width {
                let d = depth_a[(row * ca.width + col) as usize] as f64;
                if !d.is_finite() {
                    continue;
                }
                let x_b = rotation * (ka.ray(col as f64, row as f64) * d) + translation_m;
                let Some((u, v)) = kb.project(&x_b) else { continue };
                let (ui, vi) = (u.round(), v.round());
                if ui < 0.0 || vi < 0.0 || ui >= cb.width as f64 || vi >= cb.height as f64 {
                    continue;
                }
                let seen = depth_b[(vi as u32 * cb.width + ui as u32) as usize] as f64;
                if (seen - x_b.z).abs() <= DEPTH_TOLERANCE * x_b.z {
                    shared += 1;
                }
            }
        }
        TruePair {
            rotation,
            translation_m,
            overlap: shared as f64 / (ca.width * ca.height) as f64,
        }
    }
}

/// Pose and overlap of one view pair (see [`Oracle`] for many).
pub fn true_pair(truth: &Truth, frame_a: &FrameTruth, a: &ViewSpec, frame_b: &FrameTruth, b: &ViewSpec) -> TruePair {
    Oracle::new(truth).pair(frame_a, a, frame_b, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::CameraPose;

    fn frame(position: [f64; 3], heading: f64) -> FrameTruth {
        let pose = CameraPose {
            position: Vector3::from(position),
            heading_deg: heading,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        };
        FrameTruth::new(0, 0.0, &pose)
    }

    #[test]
    fn a_step_forward_is_a_translation_towards_the_camera() {
        // Camera b is 1 m ahead of a (north), same heading: a point in front of a is 1 m
        // nearer to b, so t = (0, 0, −1) in b's frame and R = I.
        let (a, b) = (frame([0.0, 0.0, 1.6], 0.0), frame([0.0, 1.0, 1.6], 0.0));
        let spec = ViewSpec::square(0.0, 0.0, 90.0, 64);
        let (r, t) = relative_pose(&a, &spec, &b, &spec);
        assert!(r.angle() < 1e-12);
        assert!((t - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{t}");
    }

    #[test]
    fn turning_the_view_is_a_pure_rotation() {
        let a = frame([3.0, 4.0, 1.6], 30.0);
        let (va, vb) = (
            ViewSpec::square(0.0, 0.0, 90.0, 64),
            ViewSpec::square(40.0, 0.0, 90.0, 64),
        );
        let (r, t) = relative_pose(&a, &va, &a, &vb);
        assert!((r.angle().to_degrees() - 40.0).abs() < 1e-9 && t.norm() < 1e-12);
    }
}
