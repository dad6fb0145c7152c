//! `truth.json`: what the renderer knows and evaluation needs.
//!
//! Format `huginn-synth/1`, one JSON object:
//!
//! | field | meaning |
//! |---|---|
//! | `format` | `"huginn-synth/1"` |
//! | `conventions` | the frames and units below, in words |
//! | `video` | `file` (relative to the truth file), `width`, `height`, `fps`, `frame_count` |
//! | `config` | the [`SynthConfig`] that produced it (kind, seed, seconds, …) |
//! | `camera_height_m` | nominal height of the camera above the floor |
//! | `scene` | the whole [`Scene`]: boxes with materials, moving boxes, sky |
//! | `path` | the [`CameraPath`] walked |
//! | `frames[]` | per encoded frame: `index`, `time_s`, `position_m` `[east, north, up]`, `heading_deg`, `pitch_deg`, `roll_deg`, and `world_from_pano` as a unit quaternion `{w, x, y, z}` |
//!
//! The world is east-north-up in metres with the floor at z = 0. `world_from_pano` rotates
//! panorama-frame vectors (x right, y down, z forward: `huginn_core::camera`) into the
//! world. The true depth of any view of any frame comes from re-tracing the stored scene:
//! [`Truth::depth_view`].

use crate::path::{CameraPath, CameraPose};
use crate::render;
use crate::scene::Scene;
use crate::{SynthConfig, SynthError};
use huginn_core::{Quaternion, ViewSpec};
use image::RgbImage;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const FORMAT: &str = "huginn-synth/1";

pub const CONVENTIONS: &str = "world: east-north-up metres, floor at z=0; panorama frame: x right, y down, \
z forward (equirect centre column); world_from_pano rotates panorama vectors into the world; \
heading is clockwise from north, +pitch up, +roll clockwise seen from behind; depth is z along a view's optical axis";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    pub index: u64,
    pub time_s: f64,
    pub position_m: [f64; 3],
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub world_from_pano: Quaternion,
}

impl FrameTruth {
    pub fn new(index: u64, time_s: f64, pose: &CameraPose) -> Self {
        Self {
            index,
            time_s,
            position_m: pose.position.into(),
            heading_deg: pose.heading_deg,
            pitch_deg: pose.pitch_deg,
            roll_deg: pose.roll_deg,
            world_from_pano: Quaternion::from_rotation(&pose.world_from_pano()),
        }
    }

    pub fn pose(&self) -> CameraPose {
        CameraPose {
            position: Vector3::from(self.position_m),
            heading_deg: self.heading_deg,
            pitch_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoEntry {
    pub file: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub frame_count: u64,
}

impl VideoEntry {
    /// The video's length: its frames at its rate.
    pub fn duration_s(&self) -> f64 {
        self.frame_count as f64 / f64::from(self.fps.max(1))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub format: String,
    pub conventions: String,
    pub video: VideoEntry,
    pub config: SynthConfig,
    pub camera_height_m: f64,
    pub scene: Scene,
    pub path: CameraPath,
    pub frames: Vec<FrameTruth>,
}

impl Truth {
    pub fn load(path: impl AsRef<Path>) -> Result<Self, SynthError> {
        let path = path.as_ref();
        // Bytes, not text: a file that is not UTF-8 (a video given for its truth) is not JSON
        // either, and is told as a bad truth file rather than as an I/O error.
        let bytes = std::fs::read(path).map_err(|error| SynthError::Io {
            path: path.to_owned(),
            error,
        })?;
        let truth: Truth = serde_json::from_slice(&bytes).map_err(|e| SynthError::BadTruth {
            path: path.to_owned(),
            detail: e.to_string(),
        })?;
        if truth.format != FORMAT {
            return Err(SynthError::BadTruth {
                path: path.to_owned(),
                detail: format!("format {:?}, expected {FORMAT:?}", truth.format),
            });
        }
        Ok(truth)
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), SynthError> {
        let path = path.as_ref();
        let text = serde_json::to_string_pretty(self).expect("truth serialises");
        std::fs::write(path, text).map_err(|error| SynthError::Io {
            path: path.to_owned(),
            error,
        })
    }

    /// The encoded frame nearest a presentation time.
    pub fn frame_nearest(&self, time_s: f64) -> &FrameTruth {
        let i = ((time_s * self.video.fps as f64).round().max(0.0) as usize).min(self.frames.len() - 1);
        &self.frames[i]
    }

    /// Renders view `spec` of a frame directly from the scene.
    pub fn render_view(&self, frame: &FrameTruth, spec: &ViewSpec) -> RgbImage {
        render::render_view(&self.scene, &frame.pose(), spec, frame.time_s)
    }

    /// True z-depth of view `spec` of a frame (see [`render::depth_view`]).
    pub fn depth_view(&self, frame: &FrameTruth, spec: &ViewSpec) -> Vec<f32> {
        render::depth_view(&self.scene, &frame.pose(), spec, frame.time_s)
    }
}
