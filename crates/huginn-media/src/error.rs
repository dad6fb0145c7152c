use std::path::PathBuf;

/// Everything that can go wrong reading or writing media. Every variant names the file and
/// says what is wrong with it in words an operator can act on.
#[derive(Debug, thiserror::Error)]
pub enum MediaError {
    #[error("{path}: no such file")]
    NotFound { path: PathBuf },

    #[error("{path}: is a directory, not a media file")]
    IsADirectory { path: PathBuf },

    #[error("{path}: the file is empty (0 bytes)")]
    Empty { path: PathBuf },

    // The I/O error is in the message and not also a source, so that a chain printer says it once.
    #[error("{path}: cannot read: {error}")]
    Io { path: PathBuf, error: std::io::Error },

    #[error("{path}: not a recognised video container (FFmpeg: {detail})")]
    UnrecognisedFormat { path: PathBuf, detail: String },

    #[error("{path}: is a still image ({format}), not a video")]
    StillImage { path: PathBuf, format: String },

    #[error("{path}: has no video stream (streams: {streams})")]
    NoVideoStream { path: PathBuf, streams: String },

    #[error("{path}: no decoder for codec {codec} in this FFmpeg build")]
    UnsupportedCodec { path: PathBuf, codec: String },

    #[error("{path}: the video stream has an invalid frame size {width}×{height}")]
    InvalidFrameSize { path: PathBuf, width: u32, height: u32 },

    #[error("{path}: projection {projection} is not supported (Huginn reads equirectangular video only)")]
    UnsupportedProjection { path: PathBuf, projection: String },

    #[error("{path}: stereo layout {layout} is not supported (only mono, top-bottom and side-by-side)")]
    UnsupportedStereo { path: PathBuf, layout: String },

    #[error("{path}: corrupt video: {detail}")]
    Corrupt { path: PathBuf, detail: String },

    #[error("{path}: the video stops at {decoded_until_s:.2} s but declares {declared_s:.2} s (truncated)")]
    Truncated {
        path: PathBuf,
        decoded_until_s: f64,
        declared_s: f64,
    },

    #[error("{path}: frame size changed mid-stream from {from:?} to {to:?}")]
    FrameSizeChanged {
        path: PathBuf,
        from: (u32, u32),
        to: (u32, u32),
    },

    #[error("{path}: time {at_s} s is outside the video (0 to {duration_s:.2} s)")]
    TimeOutOfRange { path: PathBuf, at_s: f64, duration_s: f64 },

    #[error("sampling rate {0} frames per second is not a positive finite number")]
    InvalidRate(f64),

    #[error("{path}: cannot decode image: {detail}")]
    BadImage { path: PathBuf, detail: String },

    #[error("{path}: cannot write image: {detail}")]
    ImageWrite { path: PathBuf, detail: String },

    #[error("{path}: cannot encode video: {detail}")]
    Encode { path: PathBuf, detail: String },
}

impl MediaError {
    /// An I/O error on `path`, with a missing file told apart.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        match source.kind() {
            std::io::ErrorKind::NotFound => MediaError::NotFound { path: path.to_owned() },
            _ => MediaError::Io {
                path: path.to_owned(),
                error: source,
            },
        }
    }

    /// Whether trying the same input again may succeed. Only transient I/O and a file that
    /// may have been cut short in transfer qualify; every other error is a property of the
    /// file itself and must not be retried (it would loop forever on a poison video).
    pub fn is_retryable(&self) -> bool {
        matches!(self, MediaError::Io { .. } | MediaError::Truncated { .. })
    }

    /// A short stable name for the kind of error, for metrics and stored error rows.
    pub fn kind(&self) -> &'static str {
        match self {
            MediaError::NotFound { .. } => "not_found",
            MediaError::IsADirectory { .. } => "is_a_directory",
            MediaError::Empty { .. } => "empty",
            MediaError::Io { .. } => "io",
            MediaError::UnrecognisedFormat { .. } => "unrecognised_format",
            MediaError::StillImage { .. } => "still_image",
            MediaError::NoVideoStream { .. } => "no_video_stream",
            MediaError::UnsupportedCodec { .. } => "unsupported_codec",
            MediaError::InvalidFrameSize { .. } => "invalid_frame_size",
            MediaError::UnsupportedProjection { .. } => "unsupported_projection",
            MediaError::UnsupportedStereo { .. } => "unsupported_stereo",
            MediaError::Corrupt { .. } => "corrupt",
            MediaError::Truncated { .. } => "truncated",
            MediaError::FrameSizeChanged { .. } => "frame_size_changed",
            MediaError::TimeOutOfRange { .. } => "time_out_of_range",
            MediaError::InvalidRate(_) => "invalid_rate",
            MediaError::BadImage { .. } => "bad_image",
            MediaError::ImageWrite { .. } => "image_write",
            MediaError::Encode { .. } => "encode",
        }
    }
}
