//! Ray casting panoramas, perspective views and depth maps of a scene.

use crate::path::CameraPose;
use crate::scene::Scene;
use huginn_core::ViewSpec;
use huginn_core::equirect::pixel_to_direction;
use image::RgbImage;
use nalgebra::{Point3, Rotation3, Vector3};
use rayon::prelude::*;

fn to_u8(c: f32) -> u8 {
    (c * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Renders rows in parallel; `ray(col, row)` gives the world direction (unit) of a pixel.
fn render(
    scene: &Scene,
    origin: Point3<f64>,
    t_s: f64,
    (width, height): (u32, u32),
    pixel_angle: f64,
    ray: impl Fn(u32, u32) -> Vector3<f64> + Sync,
) -> RgbImage {
    let mut buf = vec![0u8; width as usize * height as usize * 3];
    buf.par_chunks_mut(width as usize * 3)
        .enumerate()
        .for_each(|(row, out)| {
            for (col, px) in out.chunks_exact_mut(3).enumerate() {
                let d = ray(col as u32, row as u32);
                let colour = match scene.trace(&origin, &d, t_s, pixel_angle) {
                    Some(hit) => hit.colour,
                    None => scene.sky_colour(&d),
                };
                for (dst, c) in px.iter_mut().zip(colour) {
                    *dst = to_u8(c);
                }
            }
        });
    RgbImage::from_raw(width, height, buf).expect("buffer sized from the image size")
}

/// The equirectangular panorama the camera sees at `pose` and time `t_s`.
pub fn render_panorama(scene: &Scene, pose: &CameraPose, t_s: f64, width: u32, height: u32) -> RgbImage {
    let r: Rotation3<f64> = pose.world_from_pano();
    let pixel_angle = std::f64::consts::TAU / width as f64;
    render(
        scene,
        pose.position.into(),
        t_s,
        (width, height),
        pixel_angle,
        |c, row| r * pixel_to_direction(c as f64, row as f64, width, height),
    )
}

/// World direction and pixel angle of each pixel of a perspective view from a panorama pose.
fn view_rays(pose: &CameraPose, spec: &ViewSpec) -> (Rotation3<f64>, huginn_core::Intrinsics) {
    (pose.world_from_pano() * spec.pano_from_camera(), spec.intrinsics())
}

/// The perspective view `spec` of the panorama camera at `pose`, rendered directly (not cut
/// from a panorama): the ground truth that projection is checked against.
pub fn render_view(scene: &Scene, pose: &CameraPose, spec: &ViewSpec, t_s: f64) -> RgbImage {
    let (r, k) = view_rays(pose, spec);
    render(
        scene,
        pose.position.into(),
        t_s,
        (spec.width, spec.height),
        1.0 / k.fx,
        |c, row| (r * k.ray(c as f64, row as f64)).normalize(),
    )
}

/// True depth of a perspective view: for every pixel (row-major), the distance along the
/// view's optical axis (z in its camera frame) to the surface it sees, in metres;
/// `f32::INFINITY` where it sees sky.
pub fn depth_view(scene: &Scene, pose: &CameraPose, spec: &ViewSpec, t_s: f64) -> Vec<f32> {
    let (r, k) = view_rays(pose, spec);
    let origin: Point3<f64> = pose.position.into();
    let (w, h) = (spec.width as usize, spec.height as usize);
    let mut depth = vec![0f32; w * h];
    depth.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
        for (col, d) in out.iter_mut().enumerate() {
            let ray = k.ray(col as f64, row as f64);
            let norm = ray.norm();
            let dir = (r * ray) / norm;
            *d = match scene.trace(&origin, &dir, t_s, 1.0 / k.fx) {
                // Distance along the unit ray → z: the ray's z component is 1/norm.
                Some(hit) => (hit.distance / norm) as f32,
                None => f32::INFINITY,
            };
        }
    });
    depth
}
