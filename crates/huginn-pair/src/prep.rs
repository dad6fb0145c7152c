//! Fitting a view to a network's fixed input size: a centred crop to the network's aspect
//! ratio, then a resize, with the pixel mapping both ways so that intrinsics and outputs can
//! be carried back to the view.

use huginn_core::Intrinsics;
use image::RgbImage;

/// Model pixel `(j, i)` sits at view pixel `(sx·j + ox, sy·i + oy)` (pixel centres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub width: u32,
    pub height: u32,
    sx: f64,
    ox: f64,
    sy: f64,
    oy: f64,
}

impl Fit {
    /// The largest centred crop of a `view_w × view_h` view with the model's aspect ratio,
    /// resized to `model_w × model_h`.
    pub fn new(view_w: u32, view_h: u32, model_w: u32, model_h: u32) -> Self {
        let (vw, vh, mw, mh) = (view_w as f64, view_h as f64, model_w as f64, model_h as f64);
        let (crop_w, crop_h) = if vw / vh > mw / mh {
            (vh * mw / mh, vh)
        } else {
            (vw, vw * mh / mw)
        };
        let (x0, y0) = ((vw - crop_w) / 2.0, (vh - crop_h) / 2.0);
        let (sx, sy) = (crop_w / mw, crop_h / mh);
        // Pixel j covers [j, j+1) of the model grid, i.e. [x0 + j·sx, x0 + (j+1)·sx) of the
        // view's pixel edges; its centre, in centre coordinates, is x0 + (j + ½)·sx − ½.
        Self {
            width: model_w,
            height: model_h,
            sx,
            ox: x0 + 0.5 * sx - 0.5,
            sy,
            oy: y0 + 0.5 * sy - 0.5,
        }
    }

    pub fn to_view(&self, j: f64, i: f64) -> (f64, f64) {
        (self.sx * j + self.ox, self.sy * i + self.oy)
    }

    pub fn to_model(&self, u: f64, v: f64) -> (f64, f64) {
        ((u - self.ox) / self.sx, (v - self.oy) / self.sy)
    }

    /// The view's intrinsics in model pixels.
    pub fn intrinsics(&self, k: &Intrinsics) -> Intrinsics {
        Intrinsics {
            fx: k.fx / self.sx,
            fy: k.fy / self.sy,
            cx: (k.cx - self.ox) / self.sx,
            cy: (k.cy - self.oy) / self.sy,
        }
    }

    /// The view's pixels at the model's grid, planar RGB (`[3, H, W]`), each channel value in
    /// 0..=1 passed through `normalise(channel, value)`. Bilinear, clamped at the edges.
    pub fn planar(&self, image: &RgbImage, normalise: impl Fn(usize, f32) -> f32) -> Vec<f32> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = vec![0.0f32; 3 * w * h];
        let (iw, ih) = (image.width() as i64, image.height() as i64);
        let raw = image.as_raw();
        let at =
            |x: i64, y: i64, c: usize| raw[((y.clamp(0, ih - 1) * iw + x.clamp(0, iw - 1)) * 3) as usize + c] as f32;
        for i in 0..h {
            for j in 0..w {
                let (u, v) = self.to_view(j as f64, i as f64);
                let (x0, y0) = (u.floor(), v.floor());
                let (fx, fy) = ((u - x0) as f32, (v - y0) as f32);
                let (x0, y0) = (x0 as i64, y0 as i64);
                for c in 0..3 {
                    let top = at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx;
                    let bottom = at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx;
                    let value = (top * (1.0 - fy) + bottom * fy) / 255.0;
                    out[c * w * h + i * w + j] = normalise(c, value);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use huginn_core::ViewSpec;

    #[test]
    fn square_view_into_a_landscape_model_crops_rows() {
        let fit = Fit::new(96, 96, 64, 48);
        // 96×72 crop starting at row 12, scaled by 1.5.
        let (u, v) = fit.to_view(0.0, 0.0);
        assert!((u - 0.25).abs() < 1e-12 && (v - 12.25).abs() < 1e-12, "{u} {v}");
        let (j, i) = fit.to_model(u, v);
        assert!(j.abs() < 1e-12 && i.abs() < 1e-12);
        // A centred principal point stays centred; the focal length shrinks by the scale.
        let k = fit.intrinsics(&ViewSpec::square(0.0, 0.0, 90.0, 96).intrinsics());
        assert!((k.cx - 31.5).abs() < 1e-9 && (k.cy - 23.5).abs() < 1e-9, "{k:?}");
        assert!((k.fx - 47.5 / 1.5).abs() < 1e-9);
    }

    #[test]
    fn identity_fit_copies_pixels() {
        let image = RgbImage::from_fn(5, 4, |x, y| image::Rgb([(x * 50) as u8, (y * 60) as u8, 7]));
        let fit = Fit::new(5, 4, 5, 4);
        let planar = fit.planar(&image, |_, v| v * 255.0);
        for (x, y, p) in image.enumerate_pixels() {
            for c in 0..3 {
                let got = planar[c * 20 + (y * 5 + x) as usize];
                assert!((got - p.0[c] as f32).abs() < 1e-3, "({x},{y},{c}) {got}");
            }
        }
    }
}
