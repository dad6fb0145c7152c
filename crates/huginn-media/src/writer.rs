//! Encoding RGB frames to an H.264 MP4, with optional spherical and stereo metadata.
//!
//! Huginn encodes only what it makes itself (synthetic scenes and test fixtures); it never
//! re-encodes user footage.

use crate::error::MediaError;
use crate::layout::{DeclaredProjection, SphericalMetadata, StereoLayout};
use ffmpeg::format::Pixel;
use ffmpeg::software::scaling;
use ffmpeg::util::frame::video::Video as VideoFrame;
use ffmpeg::{Dictionary, Packet, Rational};
use ffmpeg_next as ffmpeg;
use image::RgbImage;
use std::path::{Path, PathBuf};

/// How to encode.
#[derive(Debug, Clone)]
pub struct EncodeSettings {
    pub width: u32,
    pub height: u32,
    /// Whole frames per second.
    pub fps: u32,
    /// x264 constant rate factor: 0 is lossless, 18 is visually lossless, 23 the default.
    pub crf: u8,
    /// x264 preset (`ultrafast` … `veryslow`).
    pub preset: String,
    /// Written as an `sv3d` box when set.
    pub spherical: Option<SphericalMetadata>,
    /// Written as an `st3d` box when not mono.
    pub stereo: StereoLayout,
}

impl EncodeSettings {
    /// Settings for a mono equirectangular video tagged as such.
    pub fn equirectangular(width: u32, height: u32, fps: u32) -> Self {
        Self {
            width,
            height,
            fps,
            crf: 16,
            preset: "veryfast".into(),
            spherical: Some(SphericalMetadata {
                projection: DeclaredProjection::Equirectangular,
                yaw_deg: 0.0,
                pitch_deg: 0.0,
                roll_deg: 0.0,
            }),
            stereo: StereoLayout::Mono,
        }
    }
}

/// Writes frames one at a time; call [`VideoWriter::finish`] to flush and close the file.
pub struct VideoWriter {
    path: PathBuf,
    output: ffmpeg::format::context::Output,
    encoder: ffmpeg::encoder::Video,
    scaler: scaling::Context,
    rgb: VideoFrame,
    yuv: VideoFrame,
    encoder_time_base: Rational,
    stream_time_base: Rational,
    next_pts: i64,
    settings: EncodeSettings,
}

impl VideoWriter {
    pub fn create(path: impl AsRef<Path>, settings: EncodeSettings) -> Result<Self, MediaError> {
        crate::reader::init_ffmpeg();
        let path = path.as_ref().to_owned();
        let fail = |detail: String| MediaError::Encode {
            path: path.clone(),
            detail,
        };
        let (w, h) = (settings.width, settings.height);
        if w < 2 || h < 2 || !w.is_multiple_of(2) || !h.is_multiple_of(2) {
            return Err(fail(format!(
                "frame size {w}×{h} must be even and at least 2×2 for 4:2:0 video"
            )));
        }
        if settings.fps == 0 {
            return Err(fail("frame rate must be at least 1".into()));
        }
        let mut output = ffmpeg::format::output(&path).map_err(|e| fail(format!("cannot create output: {e}")))?;
        let codec = ffmpeg::encoder::find_by_name("libx264")
            .ok_or_else(|| fail("this FFmpeg build has no libx264 encoder".into()))?;
        let global_header = output.format().flags().contains(ffmpeg::format::Flags::GLOBAL_HEADER);
        let encoder_time_base = Rational::new(1, settings.fps as i32);
        let mut encoder = ffmpeg::codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()
            .map_err(|e| fail(e.to_string()))?;
        encoder.set_width(w);
        encoder.set_height(h);
        encoder.set_format(Pixel::YUV420P);
        encoder.set_time_base(encoder_time_base);
        encoder.set_frame_rate(Some(Rational::new(settings.fps as i32, 1)));
        // A keyframe every two seconds, as streaming services use.
        encoder.set_gop(2 * settings.fps);
        if global_header {
            encoder.set_flags(ffmpeg::codec::Flags::GLOBAL_HEADER);
        }
        let mut options = Dictionary::new();
        options.set("preset", &settings.preset);
        options.set("crf", &settings.crf.to_string());
        let encoder = encoder
            .open_as_with(codec, options)
            .map_err(|e| fail(format!("cannot open libx264: {e}")))?;
        {
            let mut stream = output.add_stream(codec).map_err(|e| fail(e.to_string()))?;
            stream.set_parameters(&encoder);
            stream.set_time_base(encoder_time_base);
            stream.set_avg_frame_rate(Rational::new(settings.fps as i32, 1));
            // SAFETY: the stream was just created by this output context and is exclusively
            // borrowed; the side data buffers are allocated by FFmpeg at the requested size.
            unsafe {
                add_side_data(stream.as_mut_ptr(), &settings).map_err(fail)?;
            }
        }
        // sv3d and st3d are "unofficial" boxes to FFmpeg's MP4 muxer: it writes them only
        // when told that unofficial extensions are acceptable.
        // SAFETY: plain field write on a valid, not yet started output context.
        unsafe {
            (*output.as_mut_ptr()).strict_std_compliance = ffmpeg::ffi::FF_COMPLIANCE_UNOFFICIAL;
        }
        output
            .write_header()
            .map_err(|e| fail(format!("cannot write header: {e}")))?;
        let stream_time_base = output.stream(0).expect("one stream was added").time_base();
        let scaler = scaling::Context::get(Pixel::RGB24, w, h, Pixel::YUV420P, w, h, scaling::Flags::BILINEAR)
            .map_err(|e| fail(format!("cannot set up colour conversion: {e}")))?;
        Ok(Self {
            path,
            output,
            encoder,
            scaler,
            rgb: VideoFrame::new(Pixel::RGB24, w, h),
            yuv: VideoFrame::new(Pixel::YUV420P, w, h),
            encoder_time_base,
            stream_time_base,
            next_pts: 0,
            settings,
        })
    }

    fn fail(&self, detail: String) -> MediaError {
        MediaError::Encode {
            path: self.path.clone(),
            detail,
        }
    }

    /// Appends one frame; it must have the size given at creation.
    pub fn push(&mut self, image: &RgbImage) -> Result<(), MediaError> {
        if image.dimensions() != (self.settings.width, self.settings.height) {
            return Err(self.fail(format!(
                "frame is {:?}, the video is {}×{}",
                image.dimensions(),
                self.settings.width,
                self.settings.height
            )));
        }
        let stride = self.rgb.stride(0);
        let row_bytes = self.settings.width as usize * 3;
        let src = image.as_raw();
        let dst = self.rgb.data_mut(0);
        for (row, chunk) in src.chunks_exact(row_bytes).enumerate() {
            dst[row * stride..row * stride + row_bytes].copy_from_slice(chunk);
        }
        self.scaler
            .run(&self.rgb, &mut self.yuv)
            .map_err(|e| MediaError::Encode {
                path: self.path.clone(),
                detail: format!("colour conversion failed: {e}"),
            })?;
        self.yuv.set_pts(Some(self.next_pts));
        self.next_pts += 1;
        self.encoder.send_frame(&self.yuv).map_err(|e| MediaError::Encode {
            path: self.path.clone(),
            detail: format!("encoder refused a frame: {e}"),
        })?;
        self.drain()
    }

    fn drain(&mut self) -> Result<(), MediaError> {
        let mut packet = Packet::empty();
        while self.encoder.receive_packet(&mut packet).is_ok() {
            packet.set_stream(0);
            packet.rescale_ts(self.encoder_time_base, self.stream_time_base);
            packet
                .write_interleaved(&mut self.output)
                .map_err(|e| MediaError::Encode {
                    path: self.path.clone(),
                    detail: format!("cannot write a packet: {e}"),
                })?;
        }
        Ok(())
    }

    /// Flushes the encoder and writes the trailer. Returns the number of frames written.
    pub fn finish(mut self) -> Result<u64, MediaError> {
        self.encoder
            .send_eof()
            .map_err(|e| self.fail(format!("cannot flush: {e}")))?;
        self.drain()?;
        self.output
            .write_trailer()
            .map_err(|e| self.fail(format!("cannot write trailer: {e}")))?;
        Ok(self.next_pts as u64)
    }
}

/// Attaches spherical and stereo side data to a stream before the header is written.
unsafe fn add_side_data(stream: *mut ffmpeg::ffi::AVStream, settings: &EncodeSettings) -> Result<(), String> {
    use ffmpeg::ffi::*;
    if let Some(spherical) = &settings.spherical {
        let (projection, bounds) = match &spherical.projection {
            DeclaredProjection::Equirectangular => (AVSphericalProjection::AV_SPHERICAL_EQUIRECTANGULAR, [0; 4]),
            DeclaredProjection::EquirectangularTile { bounds } => {
                (AVSphericalProjection::AV_SPHERICAL_EQUIRECTANGULAR_TILE, *bounds)
            }
            DeclaredProjection::Cubemap => (AVSphericalProjection::AV_SPHERICAL_CUBEMAP, [0; 4]),
            DeclaredProjection::Other { code } => return Err(format!("cannot write spherical projection code {code}")),
        };
        let size = std::mem::size_of::<AVSphericalMapping>();
        // SAFETY: FFmpeg returns a buffer of `size` bytes owned by the stream, or null.
        let data = unsafe { av_stream_new_side_data(stream, AVPacketSideDataType::AV_PKT_DATA_SPHERICAL, size as _) };
        if data.is_null() {
            return Err("out of memory for spherical metadata".into());
        }
        let fixed = |deg: f64| (deg * 65536.0).round() as i32;
        let mapping = AVSphericalMapping {
            projection,
            yaw: fixed(spherical.yaw_deg),
            pitch: fixed(spherical.pitch_deg),
            roll: fixed(spherical.roll_deg),
            bound_left: bounds[0],
            bound_top: bounds[1],
            bound_right: bounds[2],
            bound_bottom: bounds[3],
            padding: 0,
        };
        // SAFETY: `data` holds `size` writable bytes, possibly unaligned.
        unsafe { std::ptr::write_unaligned(data.cast::<AVSphericalMapping>(), mapping) };
    }
    let stereo = match &settings.stereo {
        StereoLayout::Mono => None,
        StereoLayout::TopBottom => Some(AVStereo3DType::AV_STEREO3D_TOPBOTTOM),
        StereoLayout::SideBySide => Some(AVStereo3DType::AV_STEREO3D_SIDEBYSIDE),
        StereoLayout::Other(name) if name == "frame sequence" => Some(AVStereo3DType::AV_STEREO3D_FRAMESEQUENCE),
        StereoLayout::Other(name) if name == "checkerboard" => Some(AVStereo3DType::AV_STEREO3D_CHECKERBOARD),
        StereoLayout::Other(name) => return Err(format!("cannot write stereo layout {name}")),
    };
    if let Some(kind) = stereo {
        let size = std::mem::size_of::<AVStereo3D>();
        // SAFETY: as above.
        let data = unsafe { av_stream_new_side_data(stream, AVPacketSideDataType::AV_PKT_DATA_STEREO3D, size as _) };
        if data.is_null() {
            return Err("out of memory for stereo metadata".into());
        }
        // The buffer is not zeroed: write every field, since the MP4 muxer refuses to write
        // st3d when `flags` is non-zero.
        let stereo = AVStereo3D {
            type_: kind,
            flags: 0,
            view: AVStereo3DView::AV_STEREO3D_VIEW_PACKED,
        };
        // SAFETY: `data` holds `size` writable bytes, possibly unaligned.
        unsafe { std::ptr::write_unaligned(data.cast::<AVStereo3D>(), stereo) };
    }
    Ok(())
}
