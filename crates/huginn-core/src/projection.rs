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

/// Fixed-point precision of the sample position: 1/128 of a pixel. The four bilinear
/// weights then fit in an `i16` (at most 128² = 16384) and the products in an `i32`, which
/// is what lets the x86-64 path blend a whole pixel in two SSE2 multiply-adds; the portable
/// path computes the same integers, so every platform renders identical bytes.
const FRAC_BITS: u32 = 7;
const ONE: u32 = 1 << FRAC_BITS;

/// One output pixel's sample: the byte offset of its top-left source pixel and the
/// fractional position inside the 2×2 neighbourhood. Eight bytes, because rendering is
/// bound by how fast the map streams through memory.
#[derive(Debug, Clone, Copy, Default)]
struct Tap {
    offset: u32,
    fx: u16,
    fy: u16,
}

/// A sample whose neighbours are not simply right and below (across the seam or a pole), or
/// that is too near the end of the buffer for the fast path's four-byte reads.
#[derive(Debug, Clone, Copy)]
struct EdgeTap {
    pixel: u32,
    offsets: [u32; 4],
    fx: u16,
    fy: u16,
}

/// The precomputed geometry of one view over panoramas of one size.
#[derive(Debug, Clone)]
pub struct ProjectionMap {
    spec: ViewSpec,
    pano_width: u32,
    pano_height: u32,
    taps: Vec<Tap>,
    /// Pixels whose 2×2 neighbourhood wraps; their entry in `taps` reads a harmless pixel
    /// and is overwritten from here.
    edges: Vec<EdgeTap>,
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
        let coords = source_coordinates(&spec, pano_width, pano_height);
        let (w, h) = (pano_width as i64, pano_height as i64);
        let mut taps = vec![Tap::default(); coords.len()];
        let mut edges = Vec::new();
        for (pixel, ((x, y), tap)) in coords.iter().zip(taps.iter_mut()).enumerate() {
            let (x0, y0) = (x.floor(), y.floor());
            let fx = ((x - x0) * ONE as f64).round() as u16;
            let fy = ((y - y0) * ONE as f64).round() as u16;
            let (x0, y0) = (x0 as i64, y0 as i64);
            // The fast path reads each source pixel as four bytes: the bottom-right one must
            // not be the buffer's last pixel.
            let fits = ((y0 + 1) * w + x0 + 1) * 3 + 4 <= w * h * 3;
            if x0 >= 0 && x0 + 1 < w && y0 >= 0 && y0 + 1 < h && fits {
                *tap = Tap {
                    offset: ((y0 * w + x0) * 3) as u32,
                    fx,
                    fy,
                };
            } else {
                edges.push(EdgeTap {
                    pixel: pixel as u32,
                    offsets: [
                        wrapped_offset(x0, y0, w, h),
                        wrapped_offset(x0 + 1, y0, w, h),
                        wrapped_offset(x0, y0 + 1, w, h),
                        wrapped_offset(x0 + 1, y0 + 1, w, h),
                    ],
                    fx,
                    fy,
                });
            }
        }
        Ok(Self {
            spec,
            pano_width,
            pano_height,
            taps,
            edges,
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

/// Byte offset of pixel (col, row) with py360convert's padding: columns wrap, and the rows
/// just beyond the poles are the pole rows shifted by half the width.
fn wrapped_offset(col: i64, row: i64, w: i64, h: i64) -> u32 {
    let (col, row) = if row < 0 {
        (col + w / 2, 0)
    } else if row >= h {
        (col + w / 2, h - 1)
    } else {
        (col, row)
    };
    ((row * w + col.rem_euclid(w)) * 3) as u32
}

const ROWS_PER_TASK: usize = 16;

/// The four bilinear weights of a fractional position; they sum to ONE².
#[inline(always)]
fn weights(fx: u16, fy: u16) -> [u32; 4] {
    let (fx, fy) = (fx as u32, fy as u32);
    [(ONE - fx) * (ONE - fy), fx * (ONE - fy), (ONE - fx) * fy, fx * fy]
}

const ROUND: u32 = 1 << (2 * FRAC_BITS - 1);

/// Bilinear blend of four RGB pixels in fixed point, rounded to nearest.
#[inline(always)]
fn blend(src: &[u8], offsets: [usize; 4], fx: u16, fy: u16) -> [u8; 3] {
    let w = weights(fx, fy);
    let [a, b, c, d] = offsets.map(|o| &src[o..o + 3]);
    std::array::from_fn(|i| {
        let sum = a[i] as u32 * w[0] + b[i] as u32 * w[1] + c[i] as u32 * w[2] + d[i] as u32 * w[3];
        ((sum + ROUND) >> (2 * FRAC_BITS)) as u8
    })
}

/// Output pixels from their taps (all interior: right and below neighbours exist).
#[cfg(not(target_arch = "x86_64"))]
fn render_row(src: &[u8], stride: usize, row: &mut [u8], taps: &[Tap]) {
    for (px, tap) in row.chunks_exact_mut(3).zip(taps) {
        let o = tap.offset as usize;
        px.copy_from_slice(&blend(src, [o, o + 3, o + stride, o + stride + 3], tap.fx, tap.fy));
    }
}

/// The same blend with SSE2, which every x86-64 has: each pixel's four neighbours are widened
/// to 16 bits, paired top with bottom, and multiply-added against their weights.
#[cfg(target_arch = "x86_64")]
fn render_row(src: &[u8], stride: usize, row: &mut [u8], taps: &[Tap]) {
    // SAFETY: SSE2 is part of the x86-64 baseline: every x86-64 CPU has it.
    unsafe { render_row_sse2(src, stride, row, taps) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
fn render_row_sse2(src: &[u8], stride: usize, row: &mut [u8], taps: &[Tap]) {
    use std::arch::x86_64::*;
    let zero = _mm_setzero_si128();
    let round = _mm_set1_epi32(ROUND as i32);
    for (px, tap) in row.chunks_exact_mut(3).zip(taps) {
        // One bounds check for the whole 2×2 neighbourhood; the four reads inside it are
        // provably in range.
        let window = &src[tap.offset as usize..tap.offset as usize + stride + 7];
        let load = |o: usize| -> __m128i {
            let bytes: [u8; 4] = window[o..o + 4].try_into().expect("four bytes");
            _mm_unpacklo_epi8(_mm_cvtsi32_si128(i32::from_le_bytes(bytes)), zero)
        };
        let (a, b) = (load(0), load(3));
        let (c, d) = (load(stride), load(stride + 3));
        let w = weights(tap.fx, tap.fy);
        // Lanes (a_r c_r a_g c_g …) · (w00 w10 w00 w10 …) + (b_r d_r …) · (w01 w11 …).
        let left = _mm_madd_epi16(_mm_unpacklo_epi16(a, c), _mm_set1_epi32((w[0] | w[2] << 16) as i32));
        let right = _mm_madd_epi16(_mm_unpacklo_epi16(b, d), _mm_set1_epi32((w[1] | w[3] << 16) as i32));
        let sum = _mm_srli_epi32::<{ 2 * FRAC_BITS as i32 }>(_mm_add_epi32(_mm_add_epi32(left, right), round));
        let packed = _mm_packus_epi16(_mm_packs_epi32(sum, zero), zero);
        let rgb = (_mm_cvtsi128_si32(packed) as u32).to_le_bytes();
        px.copy_from_slice(&rgb[..3]);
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
    let stride = map.pano_width as usize * 3;
    let (w, h) = (map.spec.width, map.spec.height);
    let mut out = vec![0u8; w as usize * h as usize * 3];
    // Bands of rows per task: a single row is under a microsecond of work, about what
    // handing it to another thread costs.
    let band = ROWS_PER_TASK * w as usize;
    out.par_chunks_mut(band * 3)
        .zip(map.taps.par_chunks(band))
        .for_each(|(rows, taps)| render_row(src, stride, rows, taps));
    for e in &map.edges {
        let o = e.offsets.map(|o| o as usize);
        let at = e.pixel as usize * 3;
        out[at..at + 3].copy_from_slice(&blend(src, o, e.fx, e.fy));
    }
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
        let pano = RgbImage::from_fn(
            400,
            200,
            |c, _| if c < 200 { Rgb([255, 0, 0]) } else { Rgb([0, 0, 255]) },
        );
        let view = project(&pano, ViewSpec::square(180.0, 0.0, 90.0, 101)).unwrap();
        assert_eq!(
            view.get_pixel(0, 50).0,
            [0, 0, 255],
            "left of the seam is the right edge of the pano"
        );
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
