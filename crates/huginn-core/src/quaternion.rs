//! A plain unit quaternion for storage and files: `{w, x, y, z}`, named fields so no reader
//! has to guess the order.

use nalgebra::{Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// `w + xi + yj + zk`; stored rotations are unit quaternions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Quaternion {
    pub const IDENTITY: Quaternion = Quaternion {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    pub fn from_rotation(r: &Rotation3<f64>) -> Self {
        let q = UnitQuaternion::from_rotation_matrix(r);
        Self {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }
    }

    pub fn norm(&self) -> f64 {
        (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }

    /// The rotation as a row-major 3×3 matrix (normalised first, so a stored quaternion a few
    /// ulps off unit still gives a rotation).
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(self.w, self.x, self.y, self.z));
        let m = q.to_rotation_matrix();
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
    }

    /// The rotation's angle in degrees, 0 to 180.
    pub fn angle_deg(&self) -> f64 {
        (2.0 * self.w.abs().min(1.0).acos()).to_degrees()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_rotation_round_trips_through_its_quaternion() {
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.7);
        let q = Quaternion::from_rotation(&r);
        assert!((q.norm() - 1.0).abs() < 1e-12);
        assert!((q.angle_deg() - 0.7f64.to_degrees()).abs() < 1e-9);
        let m = q.rotation_matrix();
        for (row, expected) in m.iter().zip(r.matrix().row_iter()) {
            for (value, e) in row.iter().zip(expected.iter()) {
                assert!((value - e).abs() < 1e-12, "{m:?} against {r}");
            }
        }
    }
}
