//! The few conversions between Huginn's types and OpenCV's that the estimators need.

use huginn_core::Intrinsics;
use image::RgbImage;
use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::core::{self, Mat, MatTraitConst, Point2d, Point3d, Vector};
use opencv::prelude::*;

/// Rec. 601 luma, the grey OpenCV's own `cvtColor` would give.
pub fn grey(image: &RgbImage) -> Vec<u8> {
    image
        .pixels()
        .map(|p| {
            let [r, g, b] = p.0;
            ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8
        })
        .collect()
}

pub fn points2(points: impl IntoIterator<Item = (f64, f64)>) -> Vector<Point2d> {
    points.into_iter().map(|(x, y)| Point2d::new(x, y)).collect()
}

pub fn points3(points: impl IntoIterator<Item = Vector3<f64>>) -> Vector<Point3d> {
    points.into_iter().map(|p| Point3d::new(p.x, p.y, p.z)).collect()
}

pub fn matrix3(m: &Matrix3<f64>) -> opencv::Result<Mat> {
    let rows: Vec<[f64; 3]> = (0..3).map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]).collect();
    Mat::from_slice_2d(&rows)
}

pub fn camera_matrix(k: &Intrinsics) -> opencv::Result<Mat> {
    matrix3(&k.matrix())
}

pub fn identity() -> opencv::Result<Mat> {
    matrix3(&Matrix3::identity())
}

/// The top-left 3×3 block of a `CV_64F` matrix (OpenCV stacks several essential matrices
/// when a minimal sample has more than one solution; the first is its best).
pub fn read3x3(m: &Mat) -> opencv::Result<Matrix3<f64>> {
    let mut out = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            out[(r, c)] = *m.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    Ok(out)
}

pub fn read_vector3(m: &Mat) -> opencv::Result<Vector3<f64>> {
    let v = m.data_typed::<f64>()?;
    Ok(Vector3::new(v[0], v[1], v[2]))
}

/// A mask output (`CV_8U`, one entry per point) as booleans; an empty mask means none kept.
pub fn read_mask(m: &Mat, len: usize) -> opencv::Result<Vec<bool>> {
    if m.empty() {
        return Ok(vec![false; len]);
    }
    let mut bytes = Mat::default();
    m.convert_to(&mut bytes, core::CV_8U, 1.0, 0.0)?;
    Ok(bytes.data_typed::<u8>()?.iter().map(|b| *b != 0).collect())
}

/// The rotation nearest (in Frobenius norm) to a matrix, by SVD.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut flip = Matrix3::identity();
        flip[(2, 2)] = -1.0;
        r = u * flip * v_t;
    }
    Rotation3::from_matrix_unchecked(r)
}

/// Angle between two directions, degrees.
pub fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

pub fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}
