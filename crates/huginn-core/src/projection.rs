//! Gnomonic (pinhole) views cut from an equirectangular panorama.
//!
//! A view's source coordinates depend only on its [`ViewSpec`] and the panorama's size, never
//! on the pixels, and the pipeline cuts the same four views from every frame of a video. So
//! the geometry is computed once into a [`ProjectionMap`] (four source offsets and four
//! bilinear weights per output pixel) and each frame costs only the gathers.
//!
//! Sampling matches py360convert's `e2p`: bilinear, wrapping around in longitude, and across
//! a pole continuing at the opposite longitude (the row beyond the top is the top row turned
//! by half a turn).

use crate::camera::{ViewSpec, ViewSpecError};
use crate::equirect::direction_to_pixel;
use image::RgbImage;
use rayon::prelude::*;

/// Why a view cannot be cut from a panorama.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProjectionError {
    #[error(transparent)]
    Spec(#[from] ViewSpecError),
    #[error("panorama size {width}×{height} is too small to sample (at least 2×2)")]
    PanoramaSize { width: u32, height: u32 },
}

/// Four source pixels and their weights for one output pixel.
#[derive(Debug, Clone, Copy)]
struct Taps {
    /// Byte offsets of the RGB triplets in the panorama buffer.
    offsets: [u32; 4],
    weights: [f32; 4],
}

/// The precomputed geometry of one view over panoramas of one size.
#[derive(Debug, Clone)]
pub struct ProjectionMap {
    spec: ViewSpec,
    pano_width: u32,
    pano_height: u32,
    taps: Vec<Taps>,
}

impl ProjectionMap {
    /// Computes where every pixel of `spec` samples a `pano_width`×`pano_height` panorama.
    pub fn new(spec: ViewSpec, pano_width: u32, pano_height: u32) -> Result<Self, ProjectionError> {
        spec.validate()?;
        if pano_width < 2 || pano_height < 2 || pano_width as u64 * pano_height as u64 * 3 > u32::MAX as u64 {
            return Err(ProjectionError::PanoramaSize {
                width: pano_width,
                height: pano_height,
            });
        }
        let taps = source_coordinates(&spec, pano_width, pano_height)
            .into_par_iter()
            .map(|(x, y)| bilinear_taps(x, y, pano_width, pano_height))
            .collect();
        Ok(Self {
            spec,
            pano_width,
            pano_height,
            taps,
        })
    }

    pub fn spec(&self) -> &ViewSpec {
        &self.spec
    }

    /// The panorama size this map samples.
    pub fn panorama_size(&self) -> (u32, u32) {
        (self.pano_width, self.pano_height)
    }
}

/// Where each pixel of `spec` (row-major) lands in a `pano_width`×`pano_height`
/// panorama: column and row, pixel centres at integers, columns in [−0.5, W − 0.5].
pub fn source_coordinates(spec: &ViewSpec, pano_width: u32, pano_height: u32) -> Vec<(f64, f64)> {
    let k = spec.intrinsics();
    let rotation = spec.pano_from_camera();
    let (w, h) = (spec.width as usize, spec.height as usize);
    let mut coords = vec![(0.0, 0.0); w * h];
    coords.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
        for (col, c) in out.iter_mut().enumerate() {
            let ray = rotation * k.ray(col as f64, row as f64);
            *c = direction_to_pixel(&ray, pano_width, pano_height);
        }
    });
    coords
}

/// Bilinear taps at `(x, y)` with py360convert's padding: columns wrap, and the rows just
/// beyond the poles are the pole rows shifted by half the width.
fn bilinear_taps(x: f64, y: f64, width: u32, height: u32) -> Taps {
    let (w, h) = (width as i64, height as i64);
    let x0 = x.floor();
    let y0 = y.floor();
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let offset = |col: i64, row: i64| -> u32 {
        let (col, row) = if row < 0 {
            (col + w / 2, 0)
        } else if row >= h {
            (col + w / 2, h - 1)
        } else {
            (col, row)
        };
        ((row * w + col.rem_euclid(w)) * 3) as u32
    };
    Taps {
        offsets: [
            offset(x0, y0),
            offset(x0 + 1, y0),
            offset(x0, y0 + 1),
            offset(x0 + 1, y0 + 1),
        ],
        weights: [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy],
    }
}

/// Cuts the view described by `map` out of `pano`.
///
/// # Panics
/// If `pano` is not the size the map was made for: that is a programming error, since maps
/// are made per video from the decoder's reported size.
pub fn render_view(pano: &RgbImage, map: &ProjectionMap) -> RgbImage {
    assert_eq!(
        pano.dimensions(),
        map.panorama_size(),
        "projection map made for another panorama size"
    );
    let src = pano.as_raw().as_slice();
    let (w, h) = (map.spec.width, map.spec.height);
    let mut out = vec![0u8; w as usize * h as usize * 3];
    out.par_chunks_mut(w as usize * 3)
        .zip(map.taps.par_chunks(w as usize))
        .for_each(|(row, taps)| {
            for (px, tap) in row.chunks_exact_mut(3).zip(taps) {
                let mut acc = [0.0f32; 3];
                for (offset, weight) in tap.offsets.iter().zip(tap.weights) {
                    let o = *offset as usize;
                    acc[0] += src[o] as f32 * weight;
                    acc[1] += src[o + 1] as f32 * weight;
                    acc[2] += src[o + 2] as f32 * weight;
                }
                for (dst, v) in px.iter_mut().zip(acc) {
                    *dst = (v + 0.5) as u8;
                }
            }
        });
    RgbImage::from_raw(w, h, out).expect("buffer sized from the view spec")
}

/// One-off convenience: builds the map and renders one view.
pub fn project(pano: &RgbImage, spec: ViewSpec) -> Result<RgbImage, ProjectionError> {
    let map = ProjectionMap::new(spec, pano.width(), pano.height())?;
    Ok(render_view(pano, &map))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equirect::pixel_to_direction;
    use image::Rgb;

    /// A panorama whose colour encodes direction, so a view's pixels can be checked against
    /// the geometry they should see.
    fn direction_pano(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |c, r| {
            let d = pixel_to_direction(c as f64, r as f64, w, h);
            let q = |v: f64| ((v + 1.0) * 127.5).round() as u8;
            Rgb([q(d.x), q(d.y), q(d.z)])
        })
    }

    #[test]
    fn the_view_centre_sees_the_view_direction() {
        let pano = direction_pano(720, 360);
        for (yaw, pitch) in [(0.0, 0.0), (90.0, 0.0), (-135.0, 30.0), (180.0, -60.0)] {
            let spec = ViewSpec::square(yaw, pitch, 60.0, 65);
            let view = project(&pano, spec).unwrap();
            let want = spec.pano_from_camera() * nalgebra::Vector3::z();
            let got = view.get_pixel(32, 32).0;
            for (g, w) in got.iter().zip(want.iter()) {
                let g = *g as f64 / 127.5 - 1.0;
                assert!((g - w).abs() < 0.03, "yaw {yaw} pitch {pitch}: {got:?} vs {want}");
            }
        }
    }

    #[test]
    fn wraps_across_the_seam_without_a_visible_line() {
        // Left half red, right half blue: looking backwards (yaw 180) the seam is the middle
        // of the view and must blend, not jump to a third colour.
        let pano = RgbImage::from_fn(400, 200, |c, _| if c < 200 { Rgb([255, 0, 0]) } else { Rgb([0, 0, 255]) });
        let view = project(&pano, ViewSpec::square(180.0, 0.0, 90.0, 101)).unwrap();
        assert_eq!(view.get_pixel(0, 50).0, [0, 0, 255], "left of the seam is the right edge of the pano");
        assert_eq!(view.get_pixel(100, 50).0, [255, 0, 0]);
        for px in view.pixels() {
            assert_eq!(px.0[1], 0);
            assert!(px.0[0] as u16 + px.0[2] as u16 >= 254, "{:?}", px.0);
        }
    }

    #[test]
    fn looking_straight_up_is_continuous_across_the_pole() {
        let pano = direction_pano(360, 180);
        let view = project(&pano, ViewSpec::square(0.0, 90.0, 90.0, 64)).unwrap();
        // Neighbouring pixels never differ by more than the panorama's own gradient allows.
        for r in 0..64 {
            for c in 1..64 {
                let a = view.get_pixel(c - 1, r).0;
                let b = view.get_pixel(c, r).0;
                for ch in 0..3 {
                    assert!((a[ch] as i32 - b[ch] as i32).abs() <= 6, "jump at {c},{r}");
                }
            }
        }
    }

    #[test]
    fn refuses_a_map_for_another_size_and_bad_specs() {
        assert!(matches!(
            ProjectionMap::new(ViewSpec::square(0.0, 0.0, 0.0, 8), 64, 32),
            Err(ProjectionError::Spec(ViewSpecError::FieldOfView(_)))
        ));
        assert!(matches!(
            ProjectionMap::new(ViewSpec::square(0.0, 0.0, 90.0, 8), 1, 1),
            Err(ProjectionError::PanoramaSize { .. })
        ));
    }
}
