//! Directions ↔ equirectangular pixel coordinates.
//!
//! An equirectangular image of any aspect ratio is a full sphere: longitude spans the width,
//! latitude the height. Pixel centres are at integer coordinates; the image's left edge is
//! longitude −180°, its top edge latitude +90°. In the panorama frame (see [`crate::camera`])
//! a direction `d = (x, y, z)` has longitude `atan2(x, z)` (+right) and latitude
//! `atan2(−y, hypot(x, z))` (+up), and lands at column `(lon/2π + 0.5)·W − 0.5` and row
//! `(−lat/π + 0.5)·H − 0.5`, the formula of py360convert.

use nalgebra::Vector3;
use std::f64::consts::{PI, TAU};

/// Longitude and latitude in radians of a direction in the panorama frame.
pub fn direction_to_lon_lat(d: &Vector3<f64>) -> (f64, f64) {
    (d.x.atan2(d.z), (-d.y).atan2(d.x.hypot(d.z)))
}

/// Column and row (pixel centres at integers) where a direction lands in a `width`×`height`
/// equirectangular image. Columns lie in [−0.5, W − 0.5], rows in [−0.5, H − 0.5].
pub fn direction_to_pixel(d: &Vector3<f64>, width: u32, height: u32) -> (f64, f64) {
    let (lon, lat) = direction_to_lon_lat(d);
    lon_lat_to_pixel(lon, lat, width, height)
}

/// Column and row of a longitude and latitude in radians.
pub fn lon_lat_to_pixel(lon: f64, lat: f64, width: u32, height: u32) -> (f64, f64) {
    (
        (lon / TAU + 0.5) * width as f64 - 0.5,
        (-lat / PI + 0.5) * height as f64 - 0.5,
    )
}

/// The unit direction seen by the pixel at `(column, row)`.
pub fn pixel_to_direction(column: f64, row: f64, width: u32, height: u32) -> Vector3<f64> {
    let lon = ((column + 0.5) / width as f64 - 0.5) * TAU;
    let lat = -((row + 0.5) / height as f64 - 0.5) * PI;
    Vector3::new(lat.cos() * lon.sin(), -lat.sin(), lat.cos() * lon.cos())
}

/// Whether a panorama of this size has the standard 2:1 aspect ratio (within one pixel).
/// Other ratios are still treated as a full sphere, but stretched, and are flagged.
pub fn is_two_to_one(width: u32, height: u32) -> bool {
    (width as i64 - 2 * height as i64).abs() <= 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn forward_is_the_centre_and_right_is_to_the_right() {
        let (c, r) = direction_to_pixel(&Vector3::z(), 2048, 1024);
        assert!((c - 1023.5).abs() < 1e-9 && (r - 511.5).abs() < 1e-9);
        let (c, _) = direction_to_pixel(&Vector3::x(), 2048, 1024);
        assert!((c - 1535.5).abs() < 1e-9);
        let (_, r) = direction_to_pixel(&-Vector3::y(), 2048, 1024);
        assert!((r + 0.5).abs() < 1e-9, "straight up is the top edge");
    }

    #[test]
    fn aspect_flag() {
        assert!(is_two_to_one(3840, 1920));
        assert!(is_two_to_one(1281, 640));
        assert!(!is_two_to_one(1920, 1080));
    }

    proptest! {
        #[test]
        fn pixel_direction_round_trip(c in 0.0f64..2047.0, r in 0.0f64..1023.0) {
            let d = pixel_to_direction(c, r, 2048, 1024);
            prop_assert!((d.norm() - 1.0).abs() < 1e-12);
            let (c2, r2) = direction_to_pixel(&d, 2048, 1024);
            prop_assert!((c - c2).abs() < 1e-7 && (r - r2).abs() < 1e-7);
        }
    }
}
