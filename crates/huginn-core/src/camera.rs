//! Frames, rotations and view specifications.
//!
//! # Conventions
//!
//! **Panorama frame** (`P`), attached to the 360° camera: `x` right, `y` down, `z` forward,
//! where "forward" is the centre column of the equirectangular image (longitude 0) on its
//! horizon row. It is exactly the OpenCV camera frame of the view at yaw 0, pitch 0, roll 0,
//! and it is right-handed.
//!
//! **View camera frame** (`C`), one per perspective view: the OpenCV pinhole convention,
//! `x` right, `y` down, `z` along the optical axis. A pixel `(u, v)` (column, row, pixel
//! centres at integers) sees the ray `((u − cx)/fx, (v − cy)/fy, 1)`.
//!
//! **Angles** follow py360convert's `e2p` (REFERENCES.md): **+yaw turns right**, **+pitch
//! looks up**, and **+roll turns the camera clockwise about its optical axis** as seen from
//! behind it (so the image content turns counter-clockwise), which is py360convert's
//! `in_rot_deg`. The rotation is applied as yaw, then pitch about the yawed camera's `x`
//! axis, then roll about the resulting optical axis:
//! `R_pano_from_cam = R_y(yaw) · R_x(pitch) · R_z(roll)`, written out in
//! [`rotation_from_yaw_pitch_roll`].
//!
//! **World frame** (`W`), used by the synthetic scenes and by metric poses: east-north-up,
//! `x` east, `y` north, `z` up, metres. A level panorama camera whose forward points north
//! has `R_world_from_pano = `[`world_from_level_pano`]; a camera body with heading `h`
//! (clockwise from north, seen from above), pitch and roll has
//! `R_world_from_pano = world_from_level_pano() · rotation_from_yaw_pitch_roll(h, pitch, roll)`.
//!
//! **Intrinsics.** The outermost pixel centres of a view sit at ±fov/2 (as in
//! py360convert), so `fx = fy = (width − 1) / (2·tan(fov/2))`, `cx = (width − 1)/2`,
//! `cy = (height − 1)/2`. The field of view is horizontal; pixels are square, so a non-square
//! view's vertical field of view follows from its height.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// How one perspective view is cut from a panorama. Every stored view keeps these, so it can
/// be re-rendered later from the same panorama.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewSpec {
    /// Degrees, +right.
    pub yaw_deg: f64,
    /// Degrees, +up.
    pub pitch_deg: f64,
    /// Degrees, +clockwise about the optical axis seen from behind the camera.
    #[serde(default)]
    pub roll_deg: f64,
    /// Horizontal field of view in degrees, strictly between 0 and 180.
    pub fov_deg: f64,
    /// Output width in pixels.
    pub width: u32,
    /// Output height in pixels.
    pub height: u32,
}

/// Why a [`ViewSpec`] cannot be rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ViewSpecError {
    #[error("field of view {0}° is outside (0°, 180°)")]
    FieldOfView(f64),
    #[error("view size {width}×{height} must be at least 2×2 and at most 16384×16384")]
    Size { width: u32, height: u32 },
    #[error("{name} {value} is not a finite angle")]
    Angle { name: &'static str, value: f64 },
}

/// Largest view side accepted; far beyond any model input, small enough that a typo cannot
/// allocate gigabytes.
pub const MAX_VIEW_SIDE: u32 = 16_384;

impl ViewSpec {
    /// A square view with no roll, the shape the pipeline uses.
    pub fn square(yaw_deg: f64, pitch_deg: f64, fov_deg: f64, size: u32) -> Self {
        Self {
            yaw_deg,
            pitch_deg,
            roll_deg: 0.0,
            fov_deg,
            width: size,
            height: size,
        }
    }

    /// Checks that the spec describes a renderable pinhole view.
    pub fn validate(&self) -> Result<(), ViewSpecError> {
        for (name, value) in [
            ("yaw", self.yaw_deg),
            ("pitch", self.pitch_deg),
            ("roll", self.roll_deg),
        ] {
            if !value.is_finite() {
                return Err(ViewSpecError::Angle { name, value });
            }
        }
        if !(self.fov_deg > 0.0 && self.fov_deg < 180.0) {
            return Err(ViewSpecError::FieldOfView(self.fov_deg));
        }
        let side_ok = |s: u32| (2..=MAX_VIEW_SIDE).contains(&s);
        if !side_ok(self.width) || !side_ok(self.height) {
            return Err(ViewSpecError::Size {
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// The spec's exact bit pattern, for use as a hash-map key (`f64` is not `Hash`): two
    /// specs give the same bits exactly when every field is identical.
    pub fn bits(&self) -> [u64; 6] {
        [
            self.yaw_deg.to_bits(),
            self.pitch_deg.to_bits(),
            self.roll_deg.to_bits(),
            self.fov_deg.to_bits(),
            self.width as u64,
            self.height as u64,
        ]
    }

    /// Pinhole intrinsics of this view (see the module docs for the convention).
    pub fn intrinsics(&self) -> Intrinsics {
        let half_fov = self.fov_deg.to_radians() / 2.0;
        let focal = (self.width as f64 - 1.0) / (2.0 * half_fov.tan());
        Intrinsics {
            fx: focal,
            fy: focal,
            cx: (self.width as f64 - 1.0) / 2.0,
            cy: (self.height as f64 - 1.0) / 2.0,
        }
    }

    /// Rotation taking view-camera coordinates to panorama coordinates.
    pub fn pano_from_camera(&self) -> Rotation3<f64> {
        rotation_from_yaw_pitch_roll(self.yaw_deg, self.pitch_deg, self.roll_deg)
    }

    /// Rotation taking panorama coordinates to view-camera coordinates.
    pub fn camera_from_pano(&self) -> Rotation3<f64> {
        self.pano_from_camera().inverse()
    }
}

/// The rotation between two views cut from the same panorama, `R_b_from_a` (OpenCV's
/// `x_b = R · x_a` with no translation): what a pair estimator must find for them.
pub fn relative_rotation(a: &ViewSpec, b: &ViewSpec) -> Rotation3<f64> {
    b.camera_from_pano() * a.pano_from_camera()
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The calibration matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, 0.0, self.cx, //
            0.0, self.fy, self.cy, //
            0.0, 0.0, 1.0,
        )
    }

    /// The ray (not normalised, z = 1) through pixel centre `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Where a point in camera coordinates lands, or `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// `R_y(yaw) · R_x(pitch) · R_z(roll)` in the panorama frame's axes, with the signs chosen
/// so that +yaw turns the optical axis right, +pitch turns it up and +roll turns the camera
/// clockwise about it.
pub fn rotation_from_yaw_pitch_roll(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Rotation3<f64> {
    // About +y (down): z turns towards +x, i.e. right.
    let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw_deg.to_radians());
    // About +x (right): z turns towards −y, i.e. up.
    let pitch = Rotation3::from_axis_angle(&Vector3::x_axis(), pitch_deg.to_radians());
    // About +z (optical axis): x turns towards +y, clockwise on the image.
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
    yaw * pitch * roll
}

/// Yaw, pitch and roll in degrees of a rotation, the inverse of
/// [`rotation_from_yaw_pitch_roll`]. At pitch ±90° yaw and roll are not separable; roll is
/// then reported as 0.
pub fn yaw_pitch_roll_of(rotation: &Rotation3<f64>) -> (f64, f64, f64) {
    let m = rotation.matrix();
    // The optical axis R·z = (cos p sin y, −sin p, cos p cos y).
    let forward = m.column(2);
    let pitch = (-forward.y).clamp(-1.0, 1.0).asin();
    if pitch.cos() < 1e-9 {
        // Looking straight up or down: put all of the in-plane angle into yaw.
        let right = m.column(0);
        let yaw = (-right.z).atan2(right.x);
        return (yaw.to_degrees(), pitch.to_degrees(), 0.0);
    }
    let yaw = forward.x.atan2(forward.z);
    // Undo yaw and pitch; what is left is the roll about z.
    let rest = rotation_from_yaw_pitch_roll(yaw.to_degrees(), pitch.to_degrees(), 0.0).inverse() * rotation;
    let rest = rest.matrix();
    let roll = rest[(1, 0)].atan2(rest[(0, 0)]);
    (yaw.to_degrees(), pitch.to_degrees(), roll.to_degrees())
}

/// `R_world_from_pano` of a level panorama camera facing north: panorama right is east,
/// panorama down is world down, panorama forward is north.
pub fn world_from_level_pano() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, //
        0.0, -1.0, 0.0,
    ))
}

/// Angle in degrees of a rotation (its geodesic distance from the identity).
pub fn rotation_angle_deg(rotation: &Rotation3<f64>) -> f64 {
    rotation.angle().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn positive_yaw_turns_right_and_positive_pitch_looks_up() {
        let z = Vector3::z();
        let right = rotation_from_yaw_pitch_roll(90.0, 0.0, 0.0) * z;
        assert!(close(&right, &Vector3::x()), "{right}");
        let up = rotation_from_yaw_pitch_roll(0.0, 90.0, 0.0) * z;
        assert!(close(&up, &-Vector3::y()), "{up}");
    }

    #[test]
    fn positive_roll_tilts_the_image_top_to_the_right() {
        // The camera's up (−y) leans towards +x when it rolls clockwise.
        let top = rotation_from_yaw_pitch_roll(0.0, 0.0, 10.0) * -Vector3::y();
        assert!(top.x > 0.17 && top.y < -0.98, "{top}");
    }

    #[test]
    fn pitch_is_about_the_yawed_axis() {
        // Yaw right then pitch up: the optical axis is up-and-right, never sideways-tilted.
        let d = rotation_from_yaw_pitch_roll(90.0, 45.0, 0.0) * Vector3::z();
        let s = 0.5f64.sqrt();
        assert!(close(&d, &Vector3::new(s, -s, 0.0)), "{d}");
    }

    #[test]
    fn intrinsics_put_the_outermost_pixel_centres_at_half_the_fov() {
        let spec = ViewSpec::square(0.0, 0.0, 90.0, 512);
        let k = spec.intrinsics();
        assert!((k.fx - 511.0 / 2.0).abs() < 1e-9);
        assert!((k.cx - 255.5).abs() < 1e-12);
        let edge = k.ray(0.0, k.cy);
        assert!((edge.x + 1.0).abs() < 1e-12, "tan(45°) = 1 at the left pixel centre");
        let back = k.project(&(edge * 3.0)).unwrap();
        assert!((back.0 - 0.0).abs() < 1e-9 && (back.1 - k.cy).abs() < 1e-9);
        assert!(k.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn level_pano_faces_north_with_down_down() {
        let a = world_from_level_pano();
        assert!((a.matrix().determinant() - 1.0).abs() < 1e-12);
        assert!(close(&(a * Vector3::z()), &Vector3::y()));
        assert!(close(&(a * Vector3::x()), &Vector3::x()));
        assert!(close(&(a * Vector3::y()), &-Vector3::z()));
        // Heading 90° (east) turns forward to +x.
        let east = a * rotation_from_yaw_pitch_roll(90.0, 0.0, 0.0) * Vector3::z();
        assert!(close(&east, &Vector3::x()), "{east}");
    }

    #[test]
    fn relative_rotation_of_two_headings_is_their_difference() {
        let a = ViewSpec::square(10.0, 0.0, 90.0, 64);
        let b = ViewSpec::square(35.0, 0.0, 90.0, 64);
        let r = relative_rotation(&a, &b);
        assert!((rotation_angle_deg(&r) - 25.0).abs() < 1e-9);
        // A point straight ahead of b is 25° to the right of a's axis, and on b's axis.
        let ahead_of_b = b.pano_from_camera() * Vector3::z();
        let in_a = a.camera_from_pano() * ahead_of_b;
        assert!(in_a.x > 0.4 && (r * in_a - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn bad_specs_are_refused_with_the_reason() {
        let mut spec = ViewSpec::square(0.0, 0.0, 180.0, 512);
        assert_eq!(spec.validate(), Err(ViewSpecError::FieldOfView(180.0)));
        spec.fov_deg = 90.0;
        spec.width = 1;
        assert!(matches!(spec.validate(), Err(ViewSpecError::Size { .. })));
        spec.width = 4;
        spec.yaw_deg = f64::NAN;
        assert!(matches!(spec.validate(), Err(ViewSpecError::Angle { name: "yaw", .. })));
    }

    proptest! {
        #[test]
        fn yaw_pitch_roll_round_trips(yaw in -179.0f64..179.0, pitch in -89.0f64..89.0, roll in -179.0f64..179.0) {
            let r = rotation_from_yaw_pitch_roll(yaw, pitch, roll);
            let (y, p, q) = yaw_pitch_roll_of(&r);
            let back = rotation_from_yaw_pitch_roll(y, p, q);
            prop_assert!((r.matrix() - back.matrix()).norm() < 1e-9);
            prop_assert!((y - yaw).abs() < 1e-7 && (p - pitch).abs() < 1e-7 && (q - roll).abs() < 1e-7);
        }
    }
}
