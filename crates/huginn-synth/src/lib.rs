//! Synthetic 360° videos with known camera poses: the ground truth every accuracy figure in
//! Huginn is measured against.
//!
//! [`synthesize`] generates a scene from a [`SynthConfig`] (kind, seed, length, …), walks a
//! camera through it, ray-casts an equirectangular frame per time step, encodes them to
//! `video.mp4` (H.264, tagged equirectangular) and writes `truth.json` ([`truth`] documents
//! the format). [`Truth`] loads it back and re-renders any view, or its true depth, from the
//! stored scene.

pub mod kinds;
pub mod oracle;
pub mod path;
pub mod render;
pub mod scene;
pub mod truth;

pub use kinds::SceneKind;
pub use truth::{FrameTruth, Truth};

use huginn_media::{EncodeSettings, MediaError, VideoWriter};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Everything that decides a synthetic video.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    pub kind: SceneKind,
    pub seed: u64,
    pub seconds: f64,
    pub fps: u32,
    /// Panorama width; the height is half of it.
    pub width: u32,
    pub moving_object: bool,
    pub camera_height_m: f64,
    pub walking_speed_mps: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            kind: SceneKind::Room,
            seed: 1,
            seconds: 10.0,
            fps: 10,
            width: 2048,
            moving_object: false,
            camera_height_m: 1.6,
            walking_speed_mps: 1.3,
        }
    }
}

impl SynthConfig {
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::InvalidConfig(m));
        if !(self.seconds.is_finite() && self.seconds > 0.0 && self.seconds <= 3600.0) {
            return bad(format!("seconds {} must be in (0, 3600]", self.seconds));
        }
        if !(1..=60).contains(&self.fps) {
            return bad(format!("fps {} must be 1 to 60", self.fps));
        }
        if !self.width.is_multiple_of(4) || !(64..=8192).contains(&self.width) {
            return bad(format!("width {} must be a multiple of 4 from 64 to 8192", self.width));
        }
        if !(self.camera_height_m > 0.2 && self.camera_height_m < 2.5) {
            return bad(format!(
                "camera height {} m must be between 0.2 and 2.5",
                self.camera_height_m
            ));
        }
        if !(self.walking_speed_mps > 0.1 && self.walking_speed_mps < 3.0) {
            return bad(format!(
                "walking speed {} m/s must be between 0.1 and 3",
                self.walking_speed_mps
            ));
        }
        Ok(())
    }

    pub fn frame_count(&self) -> u64 {
        (self.seconds * self.fps as f64).round().max(1.0) as u64
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("invalid synthetic scene settings: {0}")]
    InvalidConfig(String),
    // The I/O error is in the message and not also a source, so that a chain printer says it once.
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{path}: not a valid truth file: {detail}")]
    BadTruth { path: PathBuf, detail: String },
    #[error(transparent)]
    Media(#[from] MediaError),
}

/// Generates the scene and the camera walk for a config, without rendering anything.
pub fn plan(config: &SynthConfig) -> (scene::Scene, path::CameraPath) {
    kinds::generate(&kinds::Shape {
        kind: config.kind,
        seed: config.seed,
        seconds: config.seconds,
        speed_mps: config.walking_speed_mps,
        camera_height_m: config.camera_height_m,
        moving_object: config.moving_object,
    })
}

/// The truth of a synthetic video without rendering or writing anything: scene, walk and every
/// frame's pose. Views of it can be rendered directly ([`Truth::render_view`]), which is how
/// the estimator tests get exact views without a video round trip.
pub fn describe(config: &SynthConfig) -> Result<Truth, SynthError> {
    config.validate()?;
    let (scene, camera_path) = plan(config);
    let trajectory = path::Trajectory::new(&camera_path);
    let (width, height) = (config.width, config.width / 2);
    let total = config.frame_count();
    let frames = (0..total)
        .map(|index| {
            let time_s = index as f64 / config.fps as f64;
            FrameTruth::new(index, time_s, &trajectory.pose_at(time_s))
        })
        .collect();
    Ok(Truth {
        format: truth::FORMAT.into(),
        conventions: truth::CONVENTIONS.into(),
        video: truth::VideoEntry {
            file: "video.mp4".into(),
            width,
            height,
            fps: config.fps,
            frame_count: total,
        },
        config: config.clone(),
        camera_height_m: config.camera_height_m,
        scene,
        path: camera_path,
        frames,
    })
}

/// Renders and encodes `out_dir/video.mp4` and writes `out_dir/truth.json`. `progress` is
/// called after each frame with (frames done, frames in all).
pub fn synthesize(
    config: &SynthConfig,
    out_dir: impl AsRef<Path>,
    mut progress: impl FnMut(u64, u64),
) -> Result<Truth, SynthError> {
    config.validate()?;
    let out_dir = out_dir.as_ref();
    std::fs::create_dir_all(out_dir).map_err(|error| SynthError::Io {
        path: out_dir.to_owned(),
        error,
    })?;
    let truth = describe(config)?;
    let (width, height) = (truth.video.width, truth.video.height);
    let video_path = out_dir.join(&truth.video.file);
    let mut writer = VideoWriter::create(&video_path, EncodeSettings::equirectangular(width, height, config.fps))?;
    let total = truth.video.frame_count;
    for frame in &truth.frames {
        let pano = render::render_panorama(&truth.scene, &frame.pose(), frame.time_s, width, height);
        writer.push(&pano)?;
        progress(frame.index + 1, total);
    }
    writer.finish()?;
    truth.save(out_dir.join("truth.json"))?;
    Ok(truth)
}

/// Mean absolute difference of two RGB images of the same size, in 0..255 units.
///
/// # Panics
/// If the sizes differ.
pub fn mean_absolute_error(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions(), "images of different sizes");
    let total: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as i32 - *y as i32).unsigned_abs() as u64)
        .sum();
    total as f64 / a.as_raw().len() as f64
}
