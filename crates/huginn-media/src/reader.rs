//! Probing and decoding with FFmpeg, and sampling frames by presentation time.
//!
//! Sampling decodes sequentially and picks, for each target time `k/r`, the decoded frame
//! whose presentation timestamp is nearest. It never seeks: seeking restarts from a keyframe
//! and on long-GOP 360° footage costs more than it saves. Only the frames that are picked are
//! converted to RGB, and at most two decoded frames are held at a time, so memory stays flat
//! whatever the video's length.

use crate::error::MediaError;
use crate::layout::{DeclaredProjection, PanoramaLayout, SphericalMetadata, StereoLayout, panorama_layout};
use ffmpeg::codec::packet::side_data::Type as SideDataType;
use ffmpeg::format::Pixel;
use ffmpeg::software::scaling;
use ffmpeg::util::frame::video::Video as VideoFrame;
use ffmpeg::{Packet, Rational, media};
use ffmpeg_next as ffmpeg;
use image::RgbImage;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// What a video is, as far as Huginn cares.
#[derive(Debug, Clone, Serialize)]
pub struct VideoInfo {
    pub path: PathBuf,
    /// Container as FFmpeg names it, e.g. `mov,mp4,m4a,3gp,3g2,mj2` or `matroska,webm`.
    pub container: String,
    /// Codec name, e.g. `h264`, `hevc`, `vp9`, `av1`.
    pub codec: String,
    /// Decoded frame size (both eyes, for stereo).
    pub frame_width: u32,
    pub frame_height: u32,
    /// Declared duration in seconds, from the stream or else the container.
    pub duration_s: Option<f64>,
    /// Average frame rate in frames per second.
    pub frame_rate: Option<f64>,
    /// Frame count if the container records it.
    pub frame_count: Option<u64>,
    pub spherical: Option<SphericalMetadata>,
    /// The panorama each frame holds, after the projection and stereo policy.
    pub panorama: PanoramaLayout,
}

/// One sampled panorama.
#[derive(Debug, Clone)]
pub struct SampledFrame {
    /// Position in the sample sequence (0, 1, 2, …); with duplicates skipped (see
    /// [`Sampler`]) it can jump.
    pub index: u64,
    /// The time this sample was asked for, in seconds from the start of the stream.
    pub target_s: f64,
    /// The presentation time of the frame that was picked, in seconds from the start.
    pub time_s: f64,
    /// The panorama (one eye), RGB.
    pub image: RgbImage,
}

pub(crate) fn init_ffmpeg() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        // Initialisation only registers codecs; it cannot fail in a meaningful way.
        let _ = ffmpeg::init();
        // FFmpeg's own logging goes to stderr and would interleave with ours; errors reach
        // the caller as typed values instead. Quiet rather than Fatal: some decoders log
        // ordinary bad input at the fatal level (FFmpeg 5.1's MJPEG decoder says "No JPEG data
        // found in image" there, for a file named .jpg that is not one).
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Quiet);
    });
}

/// An open video: the demuxer and the decoder for its video stream.
pub struct VideoReader {
    info: VideoInfo,
    input: ffmpeg::format::context::Input,
    decoder: ffmpeg::decoder::Video,
    stream_index: usize,
    time_base: Rational,
    /// Stream start in time-base units; presentation times are measured from it.
    start_ts: Option<i64>,
}

impl std::fmt::Debug for VideoReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoReader")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl VideoReader {
    /// Opens `path`, finds its video stream, reads its metadata and applies the panorama
    /// policy. Fails with a typed error for anything Huginn cannot mine.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, MediaError> {
        init_ffmpeg();
        let path = path.as_ref();
        check_file(path)?;
        let input = ffmpeg::format::input(path).map_err(|e| match recognised_container(path) {
            // The bytes say what container this is, yet it cannot be opened: damaged or
            // incomplete (an MP4 cut before its index, typically).
            Some(format) => MediaError::Corrupt {
                path: path.to_owned(),
                detail: format!("the {format} container is damaged or incomplete ({e})"),
            },
            None => MediaError::UnrecognisedFormat {
                path: path.to_owned(),
                detail: e.to_string(),
            },
        })?;
        let container = input.format().name().to_owned();
        let stream = input
            .streams()
            .best(media::Type::Video)
            .ok_or_else(|| MediaError::NoVideoStream {
                path: path.to_owned(),
                streams: describe_streams(&input),
            })?;
        // Image demuxers present a picture as a one-frame video; that is not footage.
        if container.ends_with("_pipe") || container == "image2" {
            return Err(MediaError::StillImage {
                path: path.to_owned(),
                format: container,
            });
        }
        let stream_index = stream.index();
        let time_base = stream.time_base();
        let params = stream.parameters();
        let codec_id = params.id();
        let codec = codec_id.name().to_owned();
        if ffmpeg::decoder::find(codec_id).is_none() {
            return Err(MediaError::UnsupportedCodec {
                path: path.to_owned(),
                codec,
            });
        }
        let mut context =
            ffmpeg::codec::context::Context::from_parameters(params).map_err(|e| MediaError::Corrupt {
                path: path.to_owned(),
                detail: format!("bad codec parameters: {e}"),
            })?;
        // Frame threading, as the ffmpeg command line uses: decoding is most of the cost.
        context.set_threading(ffmpeg::codec::threading::Config {
            kind: ffmpeg::codec::threading::Type::Frame,
            count: 0,
            ..Default::default()
        });
        let decoder = context.decoder().video().map_err(|e| MediaError::UnsupportedCodec {
            path: path.to_owned(),
            codec: format!("{codec} ({e})"),
        })?;
        let (frame_width, frame_height) = (decoder.width(), decoder.height());
        if frame_width == 0 || frame_height == 0 {
            return Err(MediaError::InvalidFrameSize {
                path: path.to_owned(),
                width: frame_width,
                height: frame_height,
            });
        }
        let spherical = read_spherical(&stream);
        let stereo = read_stereo(&stream);
        let panorama = panorama_layout(path, frame_width, frame_height, spherical.as_ref(), &stereo)?;
        let seconds = |ts: i64, tb: Rational| ts as f64 * f64::from(tb);
        let duration_s = if stream.duration() > 0 {
            Some(seconds(stream.duration(), time_base))
        } else if input.duration() > 0 {
            Some(input.duration() as f64 / f64::from(ffmpeg::ffi::AV_TIME_BASE))
        } else {
            None
        };
        let rate = stream.avg_frame_rate();
        let frame_rate = (rate.numerator() > 0 && rate.denominator() > 0).then(|| f64::from(rate));
        let frame_count = (stream.frames() > 0).then_some(stream.frames() as u64);
        let start_ts = (stream.start_time() != ffmpeg::ffi::AV_NOPTS_VALUE).then_some(stream.start_time());
        let info = VideoInfo {
            path: path.to_owned(),
            container,
            codec,
            frame_width,
            frame_height,
            duration_s,
            frame_rate,
            frame_count,
            spherical,
            panorama,
        };
        Ok(Self {
            info,
            input,
            decoder,
            stream_index,
            time_base,
            start_ts,
        })
    }

    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// Samples `rate` frames per second: the frame nearest each `k / rate` seconds.
    pub fn sample(self, rate: f64) -> Result<Sampler, MediaError> {
        if !(rate.is_finite() && rate > 0.0) {
            return Err(MediaError::InvalidRate(rate));
        }
        Ok(Sampler::new(self, Targets::Rate { rate, next: 0 }))
    }

    /// Decodes up to `at_s` and returns the frame nearest that time.
    pub fn frame_at(self, at_s: f64) -> Result<SampledFrame, MediaError> {
        let duration_s = self.info.duration_s.unwrap_or(f64::INFINITY);
        if !(at_s.is_finite() && at_s >= 0.0 && at_s <= duration_s) {
            return Err(MediaError::TimeOutOfRange {
                path: self.info.path.clone(),
                at_s,
                duration_s: self.info.duration_s.unwrap_or(f64::NAN),
            });
        }
        let path = self.info.path.clone();
        let mut sampler = Sampler::new(self, Targets::Single(Some(at_s)));
        match sampler.next() {
            Some(result) => result,
            None => Err(MediaError::TimeOutOfRange { path, at_s, duration_s }),
        }
    }
}

fn check_file(path: &Path) -> Result<(), MediaError> {
    let meta = std::fs::metadata(path).map_err(|source| MediaError::io(path, source))?;
    if meta.is_dir() {
        return Err(MediaError::IsADirectory { path: path.to_owned() });
    }
    if meta.len() == 0 {
        return Err(MediaError::Empty { path: path.to_owned() });
    }
    Ok(())
}

/// The container FFmpeg recognises from the file's first bytes alone, ignoring its name.
fn recognised_container(path: &Path) -> Option<String> {
    use ffmpeg::ffi::{AVPROBE_PADDING_SIZE, AVProbeData, av_probe_input_format2};
    use std::io::Read;
    const PROBE_BYTES: usize = 4096;
    let mut buf = vec![0u8; PROBE_BYTES + AVPROBE_PADDING_SIZE as usize];
    let mut file = std::fs::File::open(path).ok()?;
    let mut filled = 0;
    while filled < PROBE_BYTES {
        match file.read(&mut buf[filled..PROBE_BYTES]) {
            Ok(0) | Err(_) => break,
            Ok(n) => filled += n,
        }
    }
    // An empty name: the extension must not count as evidence.
    let name = c"";
    let probe = AVProbeData {
        filename: name.as_ptr(),
        buf: buf.as_mut_ptr(),
        buf_size: filled as i32,
        mime_type: std::ptr::null(),
    };
    let mut score = 0;
    // SAFETY: `probe` points at a buffer of `filled` bytes followed by the zeroed padding
    // FFmpeg requires; the returned format is a static FFmpeg descriptor.
    let format = unsafe { av_probe_input_format2(&probe, 1, &mut score) };
    if format.is_null() || score <= 50 {
        return None;
    }
    // SAFETY: `name` of a registered input format is a static NUL-terminated string.
    let name = unsafe { std::ffi::CStr::from_ptr((*format).name) };
    Some(name.to_string_lossy().into_owned())
}

fn describe_streams(input: &ffmpeg::format::context::Input) -> String {
    let kinds: Vec<String> = input
        .streams()
        .map(|s| format!("{:?} {}", s.parameters().medium(), s.parameters().id().name()).to_lowercase())
        .collect();
    if kinds.is_empty() {
        "none".into()
    } else {
        kinds.join(", ")
    }
}

/// Reads `AV_PKT_DATA_SPHERICAL` (an `AVSphericalMapping`) from the stream's side data.
fn read_spherical(stream: &ffmpeg::format::stream::Stream) -> Option<SphericalMetadata> {
    use ffmpeg::ffi::{AVSphericalMapping, AVSphericalProjection};
    let side = stream.side_data().find(|s| s.kind() == SideDataType::DataSpherical)?;
    let data = side.data();
    if data.len() < std::mem::size_of::<AVSphericalMapping>() {
        return None;
    }
    // SAFETY: FFmpeg allocates this side data as an AVSphericalMapping (checked size above);
    // read_unaligned makes no assumption about the buffer's alignment.
    let m: AVSphericalMapping = unsafe { std::ptr::read_unaligned(data.as_ptr().cast()) };
    let fixed = |v: i32| v as f64 / 65536.0;
    // Compare the raw discriminant: a value this build's enum does not know must not be
    // transmuted into it.
    let code = unsafe { std::ptr::read_unaligned(data.as_ptr().cast::<i32>()) };
    let projection = if code == AVSphericalProjection::AV_SPHERICAL_EQUIRECTANGULAR as i32 {
        DeclaredProjection::Equirectangular
    } else if code == AVSphericalProjection::AV_SPHERICAL_EQUIRECTANGULAR_TILE as i32 {
        DeclaredProjection::EquirectangularTile {
            bounds: [m.bound_left, m.bound_top, m.bound_right, m.bound_bottom],
        }
    } else if code == AVSphericalProjection::AV_SPHERICAL_CUBEMAP as i32 {
        DeclaredProjection::Cubemap
    } else {
        DeclaredProjection::Other { code }
    };
    Some(SphericalMetadata {
        projection,
        yaw_deg: fixed(m.yaw),
        pitch_deg: fixed(m.pitch),
        roll_deg: fixed(m.roll),
    })
}

/// Reads `AV_PKT_DATA_STEREO3D` (an `AVStereo3D`, whose first field is the layout type).
fn read_stereo(stream: &ffmpeg::format::stream::Stream) -> StereoLayout {
    use ffmpeg::ffi::AVStereo3DType::*;
    let Some(side) = stream.side_data().find(|s| s.kind() == SideDataType::Stereo3d) else {
        return StereoLayout::Mono;
    };
    let data = side.data();
    if data.len() < 4 {
        return StereoLayout::Mono;
    }
    // SAFETY: at least four bytes, read without alignment assumptions.
    let code = unsafe { std::ptr::read_unaligned(data.as_ptr().cast::<i32>()) };
    let named = [
        (AV_STEREO3D_2D as i32, "mono"),
        (AV_STEREO3D_TOPBOTTOM as i32, "top-bottom"),
        (AV_STEREO3D_SIDEBYSIDE as i32, "side-by-side"),
        (AV_STEREO3D_FRAMESEQUENCE as i32, "frame sequence"),
        (AV_STEREO3D_CHECKERBOARD as i32, "checkerboard"),
        (AV_STEREO3D_SIDEBYSIDE_QUINCUNX as i32, "side-by-side quincunx"),
        (AV_STEREO3D_LINES as i32, "interleaved lines"),
        (AV_STEREO3D_COLUMNS as i32, "interleaved columns"),
    ];
    match named.iter().find(|(c, _)| *c == code).map(|(_, n)| *n) {
        Some("mono") => StereoLayout::Mono,
        Some("top-bottom") => StereoLayout::TopBottom,
        Some("side-by-side") => StereoLayout::SideBySide,
        Some(other) => StereoLayout::Other(other.into()),
        None => StereoLayout::Other(format!("unknown (code {code})")),
    }
}

/// The times a [`Sampler`] is asked for.
enum Targets {
    Rate { rate: f64, next: u64 },
    Single(Option<f64>),
}

impl Targets {
    fn peek(&self) -> Option<(u64, f64)> {
        match self {
            Targets::Rate { rate, next } => Some((*next, *next as f64 / rate)),
            Targets::Single(t) => t.map(|t| (0, t)),
        }
    }

    fn advance(&mut self) {
        match self {
            Targets::Rate { next, .. } => *next += 1,
            Targets::Single(t) => *t = None,
        }
    }
}

/// A decoded frame held while deciding which frame is nearest a target.
struct Held {
    frame: VideoFrame,
    time_s: f64,
    /// Decode order, to recognise a frame that was already emitted.
    serial: u64,
}

/// The stream of sampled frames: an iterator of `Result<SampledFrame, MediaError>`.
///
/// Each source frame is emitted at most once: when the rate asks for more frames than the
/// video has (say 30 per second from a 25 fps video), targets whose nearest frame was just
/// emitted are skipped rather than duplicated, and `index` jumps.
pub struct Sampler {
    reader: VideoReader,
    targets: Targets,
    previous: Option<Held>,
    current: VideoFrame,
    /// Presentation time of `current`, in seconds from the start.
    current_time: f64,
    serial: u64,
    last_emitted: Option<u64>,
    scaler: Option<(scaling::Context, Pixel, u32, u32)>,
    rgb: VideoFrame,
    decode_errors: u64,
    packets: u64,
    flushed: bool,
    finished: bool,
    /// Frames picked but not yet handed out (a new frame can settle several targets).
    ready: std::collections::VecDeque<SampledFrame>,
    /// Frame duration estimate, used to decide whether a target past the last frame still
    /// belongs to it.
    frame_period_s: f64,
}

impl std::fmt::Debug for Sampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sampler")
            .field("path", &self.reader.info.path)
            .field("decoded", &self.serial)
            .finish_non_exhaustive()
    }
}

impl Sampler {
    fn new(reader: VideoReader, targets: Targets) -> Self {
        let frame_period_s = reader.info.frame_rate.map(|r| 1.0 / r).unwrap_or(1.0 / 30.0);
        Self {
            reader,
            targets,
            previous: None,
            current: VideoFrame::empty(),
            current_time: 0.0,
            serial: 0,
            last_emitted: None,
            scaler: None,
            rgb: VideoFrame::empty(),
            decode_errors: 0,
            packets: 0,
            flushed: false,
            finished: false,
            ready: Default::default(),
            frame_period_s,
        }
    }

    pub fn info(&self) -> &VideoInfo {
        &self.reader.info
    }

    fn path(&self) -> PathBuf {
        self.reader.info.path.clone()
    }

    /// Decodes the next frame into `self.current`. `Ok(false)` at the end of the stream.
    fn decode_next(&mut self) -> Result<bool, MediaError> {
        loop {
            match self.reader.decoder.receive_frame(&mut self.current) {
                Ok(()) => return Ok(true),
                Err(ffmpeg::Error::Eof) => return Ok(false),
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::util::error::EAGAIN => {}
                Err(e) => {
                    self.decode_errors += 1;
                    self.check_error_budget(&e)?;
                    continue;
                }
            }
            if self.flushed {
                return Ok(false);
            }
            let mut packet = Packet::empty();
            match packet.read(&mut self.reader.input) {
                Ok(()) => {
                    if packet.stream() != self.reader.stream_index {
                        continue;
                    }
                    self.packets += 1;
                    if let Err(e) = self.reader.decoder.send_packet(&packet) {
                        self.decode_errors += 1;
                        self.check_error_budget(&e)?;
                    }
                }
                Err(ffmpeg::Error::Eof) => {
                    self.flushed = true;
                    // Sending EOF twice, or after an error, is harmless to ignore.
                    let _ = self.reader.decoder.send_eof();
                }
                Err(e) => {
                    // A read error mid-file (cut-off container, I/O failure): decode what
                    // was read, then the truncation check at the end reports it.
                    tracing::debug!(path = %self.reader.info.path.display(), error = %e, "demuxer stopped");
                    self.flushed = true;
                    let _ = self.reader.decoder.send_eof();
                }
            }
        }
    }

    /// A few damaged packets are normal in real uploads and the decoder conceals them; a
    /// stream where errors are common is corrupt.
    fn check_error_budget(&self, last: &ffmpeg::Error) -> Result<(), MediaError> {
        if self.decode_errors > 16 && self.decode_errors * 4 > self.packets {
            return Err(MediaError::Corrupt {
                path: self.path(),
                detail: format!(
                    "{} of {} packets failed to decode (last: {last})",
                    self.decode_errors, self.packets
                ),
            });
        }
        Ok(())
    }

    fn time_of_current(&mut self) -> f64 {
        let ts = self.current.timestamp().or(self.current.pts());
        match ts {
            Some(ts) => {
                let origin = *self.reader.start_ts.get_or_insert(ts);
                (ts - origin) as f64 * f64::from(self.reader.time_base)
            }
            // No timestamps at all: fall back to counting frames at the nominal rate.
            None => self.serial as f64 * self.frame_period_s,
        }
    }

    fn emit(&mut self, held_is_previous: bool, index: u64, target_s: f64) -> Result<(), MediaError> {
        let (serial, time_s) = if held_is_previous {
            let held = self.previous.as_ref().expect("previous frame exists");
            (held.serial, held.time_s)
        } else {
            (self.serial, self.current_time)
        };
        if self.last_emitted == Some(serial) {
            return Ok(());
        }
        self.last_emitted = Some(serial);
        let image = if held_is_previous {
            let frame = std::mem::replace(
                &mut self.previous.as_mut().expect("previous").frame,
                VideoFrame::empty(),
            );
            let image = self.convert_to_rgb(&frame);
            self.previous.as_mut().expect("previous").frame = frame;
            image?
        } else {
            let frame = std::mem::replace(&mut self.current, VideoFrame::empty());
            let image = self.convert_to_rgb(&frame);
            self.current = frame;
            image?
        };
        self.ready.push_back(SampledFrame {
            index,
            target_s,
            time_s,
            image,
        });
        Ok(())
    }

    /// Converts a decoded frame to packed RGB and crops it to the eye in use.
    fn convert_to_rgb(&mut self, frame: &VideoFrame) -> Result<RgbImage, MediaError> {
        let (w, h, format) = (frame.width(), frame.height(), frame.format());
        let expected = (self.reader.info.frame_width, self.reader.info.frame_height);
        if (w, h) != expected {
            return Err(MediaError::FrameSizeChanged {
                path: self.path(),
                from: expected,
                to: (w, h),
            });
        }
        let needs_new = !matches!(&self.scaler, Some((_, f, sw, sh)) if *f == format && *sw == w && *sh == h);
        if needs_new {
            let ctx =
                scaling::Context::get(format, w, h, Pixel::RGB24, w, h, scaling::Flags::BILINEAR).map_err(|e| {
                    MediaError::Corrupt {
                        path: self.path(),
                        detail: format!("cannot convert pixel format {format:?} to RGB: {e}"),
                    }
                })?;
            self.scaler = Some((ctx, format, w, h));
        }
        let (scaler, ..) = self.scaler.as_mut().expect("scaler was just set");
        scaler.run(frame, &mut self.rgb).map_err(|e| MediaError::Corrupt {
            path: self.reader.info.path.clone(),
            detail: format!("pixel conversion failed: {e}"),
        })?;
        // swscale pads rows: copy row by row using the stride, keeping only the eye.
        let [left, top, cw, ch] = self.reader.info.panorama.crop;
        let stride = self.rgb.stride(0);
        let data = self.rgb.data(0);
        let mut out = Vec::with_capacity(cw as usize * ch as usize * 3);
        for row in top..top + ch {
            let start = row as usize * stride + left as usize * 3;
            out.extend_from_slice(&data[start..start + cw as usize * 3]);
        }
        Ok(RgbImage::from_raw(cw, ch, out).expect("buffer sized from the crop"))
    }
}

impl Sampler {
    /// Settles every target at or before the frame just decoded.
    fn settle_targets(&mut self) -> Result<(), MediaError> {
        while let Some((index, target)) = self.targets.peek() {
            if target > self.current_time {
                break;
            }
            let use_previous = self
                .previous
                .as_ref()
                .is_some_and(|p| target - p.time_s <= self.current_time - target);
            self.emit(use_previous, index, target)?;
            self.targets.advance();
        }
        Ok(())
    }

    /// At the end: targets within half a frame period after the last frame belong to it.
    fn settle_tail(&mut self) -> Result<(), MediaError> {
        let Some(last) = self.previous.as_ref() else {
            return Err(MediaError::Corrupt {
                path: self.path(),
                detail: format!(
                    "no frame could be decoded ({} packets read, {} decode errors)",
                    self.packets, self.decode_errors
                ),
            });
        };
        let last_time = last.time_s;
        while let Some((index, target)) = self.targets.peek() {
            if target >= last_time + self.frame_period_s / 2.0 {
                break;
            }
            self.emit(true, index, target)?;
            self.targets.advance();
        }
        if let Some(declared) = self.reader.info.duration_s {
            let decoded_until = last_time + self.frame_period_s;
            let tolerance = (2.0 * self.frame_period_s).max(0.25).max(0.02 * declared);
            if decoded_until + tolerance < declared {
                return Err(MediaError::Truncated {
                    path: self.path(),
                    decoded_until_s: decoded_until,
                    declared_s: declared,
                });
            }
        }
        Ok(())
    }

    fn step(&mut self) -> Result<(), MediaError> {
        if !self.decode_next()? {
            self.finished = true;
            return self.settle_tail();
        }
        self.current_time = self.time_of_current();
        if self.current_time < 0.0 {
            // Pre-roll before the stream's start: never a sample.
            return Ok(());
        }
        self.settle_targets()?;
        // The frame just decoded becomes the previous one; its buffers are reused.
        let frame = std::mem::replace(&mut self.current, VideoFrame::empty());
        let recycled = self.previous.replace(Held {
            frame,
            time_s: self.current_time,
            serial: self.serial,
        });
        if let Some(old) = recycled {
            self.current = old.frame;
        }
        self.serial += 1;
        Ok(())
    }
}

impl Iterator for Sampler {
    type Item = Result<SampledFrame, MediaError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(frame) = self.ready.pop_front() {
                return Some(Ok(frame));
            }
            if self.finished || self.targets.peek().is_none() {
                return None;
            }
            if let Err(e) = self.step() {
                self.finished = true;
                return Some(Err(e));
            }
        }
    }
}
