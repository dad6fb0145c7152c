//! Huginn's media edge: everything that touches FFmpeg or image files.
//!
//! * [`reader`]: open a video, read its metadata and the panorama policy, and sample frames
//!   by presentation time ([`VideoReader`], [`Sampler`]).
//! * [`layout`]: the projection and stereo policy, a pure function of the metadata.
//! * [`writer`]: encode RGB frames to H.264 MP4 with spherical metadata ([`VideoWriter`]).
//! * [`load_image`] / [`save_image`]: panorama and view images on disk.
//!
//! Errors are [`MediaError`], one variant per problem, each naming the file.

pub mod error;
pub mod layout;
pub mod reader;
pub mod writer;

pub use error::MediaError;
pub use layout::{DeclaredProjection, PanoramaLayout, SphericalMetadata, StereoLayout};
pub use reader::{SampledFrame, Sampler, VideoInfo, VideoReader};
pub use writer::{EncodeSettings, VideoWriter};

use image::RgbImage;
use std::path::Path;

/// Reads an image file (PNG or JPEG) as RGB.
pub fn load_image(path: impl AsRef<Path>) -> Result<RgbImage, MediaError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| MediaError::io(path, source))?;
    if bytes.is_empty() {
        return Err(MediaError::Empty { path: path.to_owned() });
    }
    let image = image::load_from_memory(&bytes).map_err(|e| MediaError::BadImage {
        path: path.to_owned(),
        detail: e.to_string(),
    })?;
    Ok(image.to_rgb8())
}

/// Writes an RGB image; the format follows the extension (`.png`, `.jpg`), and any other
/// name is refused before anything is written.
pub fn save_image(image: &RgbImage, path: impl AsRef<Path>) -> Result<(), MediaError> {
    let path = path.as_ref();
    let failed = |detail: String| MediaError::ImageWrite {
        path: path.to_owned(),
        detail,
    };
    if !is_image_path(path) {
        return Err(failed("the name must end in .png or .jpg".into()));
    }
    image.save(path).map_err(|e| failed(e.to_string()))
}

/// Whether a path looks like a still image rather than a video, by extension.
pub fn is_image_path(path: &Path) -> bool {
    matches!(
        path.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("png" | "jpg" | "jpeg")
    )
}
