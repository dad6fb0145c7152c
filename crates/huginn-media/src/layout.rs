//! What a video's frames mean as a sphere: the projection and stereo policy.
//!
//! The policy, decided here and nowhere else:
//! * equirectangular of **any** aspect ratio is a full sphere (longitude across the width,
//!   latitude across the height); a ratio other than 2:1 is flagged, not refused;
//! * a video with no spherical metadata is taken to be equirectangular (most 360° uploads
//!   carry none once re-encoded);
//! * top-bottom and side-by-side stereo use one eye, the top or the left one;
//! * cube maps, cropped (tiled) equirectangular, other projections and other stereo layouts
//!   are refused with a non-retryable error.

use crate::error::MediaError;
use serde::Serialize;
use std::path::Path;

/// The projection a file declares in its spherical metadata (`sv3d` in MP4, `Projection`
/// in Matroska/WebM, as FFmpeg exposes them).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum DeclaredProjection {
    Equirectangular,
    /// Equirectangular cropped to part of the sphere; bounds are 0.32 fixed-point fractions
    /// cut from the left, top, right and bottom.
    EquirectangularTile {
        bounds: [u32; 4],
    },
    Cubemap,
    Other {
        code: i32,
    },
}

/// Spherical metadata as declared by the file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SphericalMetadata {
    pub projection: DeclaredProjection,
    /// Initial view orientation in degrees.
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

/// How the two eyes of a stereo video share the frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StereoLayout {
    Mono,
    TopBottom,
    SideBySide,
    /// Any other layout FFmpeg reports (frame sequence, checkerboard, lines, columns, …).
    Other(String),
}

/// The part of each decoded frame that is the panorama, and what kind of panorama it is.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PanoramaLayout {
    /// Left, top, width and height of the eye used, in decoded-frame pixels.
    pub crop: [u32; 4],
    pub width: u32,
    pub height: u32,
    /// False for stretched equirectangular frames (for example 16:9).
    pub two_to_one: bool,
    pub stereo: StereoLayout,
    /// True when the file declared no spherical metadata and equirectangular was assumed.
    pub projection_assumed: bool,
}

impl PanoramaLayout {
    /// What to tell whoever mines a video with no spherical metadata whose frames are not
    /// 2:1: it is mined as a full sphere stretched to its aspect (as some real panorama videos
    /// are), and a flat video, which looks the same to the decoder, would give no pairs.
    pub fn stretched_warning(&self) -> Option<String> {
        (self.projection_assumed && !self.two_to_one).then(|| {
            format!(
                "{}×{} with no spherical metadata and not 2:1: mined as a full sphere stretched \
                 to {:.2}:1; a flat video would give no pairs",
                self.width,
                self.height,
                f64::from(self.width) / f64::from(self.height)
            )
        })
    }
}

/// Applies the policy above to a decoded frame size and the file's metadata.
pub fn panorama_layout(
    path: &Path,
    frame_width: u32,
    frame_height: u32,
    spherical: Option<&SphericalMetadata>,
    stereo: &StereoLayout,
) -> Result<PanoramaLayout, MediaError> {
    let unsupported = |projection: String| MediaError::UnsupportedProjection {
        path: path.to_owned(),
        projection,
    };
    match spherical.map(|s| &s.projection) {
        None | Some(DeclaredProjection::Equirectangular) => {}
        Some(DeclaredProjection::EquirectangularTile { bounds }) if bounds.iter().all(|b| *b == 0) => {}
        Some(DeclaredProjection::EquirectangularTile { bounds }) => {
            return Err(unsupported(format!(
                "cropped equirectangular (bounds left/top/right/bottom {bounds:?})"
            )));
        }
        Some(DeclaredProjection::Cubemap) => return Err(unsupported("cube map".into())),
        Some(DeclaredProjection::Other { code }) => {
            return Err(unsupported(format!("unknown spherical projection (code {code})")));
        }
    }
    let crop = match stereo {
        StereoLayout::Mono => [0, 0, frame_width, frame_height],
        StereoLayout::TopBottom => [0, 0, frame_width, frame_height / 2],
        StereoLayout::SideBySide => [0, 0, frame_width / 2, frame_height],
        StereoLayout::Other(layout) => {
            return Err(MediaError::UnsupportedStereo {
                path: path.to_owned(),
                layout: layout.clone(),
            });
        }
    };
    let (width, height) = (crop[2], crop[3]);
    if width < 2 || height < 2 {
        return Err(MediaError::InvalidFrameSize {
            path: path.to_owned(),
            width: frame_width,
            height: frame_height,
        });
    }
    Ok(PanoramaLayout {
        crop,
        width,
        height,
        two_to_one: huginn_core::equirect::is_two_to_one(width, height),
        stereo: stereo.clone(),
        projection_assumed: spherical.is_none(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(projection: DeclaredProjection) -> SphericalMetadata {
        SphericalMetadata {
            projection,
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        }
    }

    #[test]
    fn stretched_equirect_is_a_flagged_full_sphere() {
        let l = panorama_layout(Path::new("x"), 1920, 1080, None, &StereoLayout::Mono).unwrap();
        assert!(!l.two_to_one && l.projection_assumed);
        assert_eq!((l.width, l.height), (1920, 1080));
        let warning = l.stretched_warning().unwrap();
        assert!(
            warning.starts_with("1920×1080 with no spherical metadata") && warning.contains("1.78:1"),
            "{warning}"
        );
        // Declared, or 2:1, it is what it looks like: nothing to say.
        let declared = meta(DeclaredProjection::Equirectangular);
        let l = panorama_layout(Path::new("x"), 1920, 1080, Some(&declared), &StereoLayout::Mono).unwrap();
        assert_eq!(l.stretched_warning(), None);
        let l = panorama_layout(Path::new("x"), 2048, 1024, None, &StereoLayout::Mono).unwrap();
        assert_eq!(l.stretched_warning(), None);
    }

    #[test]
    fn stereo_uses_one_eye() {
        let tb = panorama_layout(Path::new("x"), 3840, 3840, None, &StereoLayout::TopBottom).unwrap();
        assert_eq!(tb.crop, [0, 0, 3840, 1920]);
        assert!(tb.two_to_one);
        let sbs = panorama_layout(Path::new("x"), 7680, 1920, None, &StereoLayout::SideBySide).unwrap();
        assert_eq!(sbs.crop, [0, 0, 3840, 1920]);
    }

    #[test]
    fn cube_maps_cropped_equirect_and_odd_stereo_are_refused() {
        let p = Path::new("cube.mp4");
        let e = panorama_layout(
            p,
            3072,
            2048,
            Some(&meta(DeclaredProjection::Cubemap)),
            &StereoLayout::Mono,
        )
        .unwrap_err();
        assert!(matches!(e, MediaError::UnsupportedProjection { .. }) && !e.is_retryable());
        assert!(e.to_string().contains("cube.mp4") && e.to_string().contains("cube map"));
        let tile = meta(DeclaredProjection::EquirectangularTile {
            bounds: [0, 1 << 30, 0, 1 << 30],
        });
        assert!(panorama_layout(p, 100, 50, Some(&tile), &StereoLayout::Mono).is_err());
        let full_tile = meta(DeclaredProjection::EquirectangularTile { bounds: [0; 4] });
        assert!(panorama_layout(p, 100, 50, Some(&full_tile), &StereoLayout::Mono).is_ok());
        let e = panorama_layout(p, 100, 50, None, &StereoLayout::Other("frame sequence".into())).unwrap_err();
        assert!(matches!(e, MediaError::UnsupportedStereo { .. }));
    }
}
