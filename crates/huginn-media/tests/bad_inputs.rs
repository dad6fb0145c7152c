//! A corpus of inputs Huginn cannot mine, generated here, each with its typed error.

use huginn_media::{
    DeclaredProjection, EncodeSettings, MediaError, SphericalMetadata, StereoLayout, VideoReader, VideoWriter,
};
use image::RgbImage;
use std::path::{Path, PathBuf};

/// A short, valid H.264 video with moving content.
fn write_video(path: &Path, frames: u32, configure: impl FnOnce(&mut EncodeSettings)) {
    let mut settings = EncodeSettings::equirectangular(128, 64, 10);
    configure(&mut settings);
    let (w, h) = (settings.width, settings.height);
    let mut writer = VideoWriter::create(path, settings).unwrap();
    for i in 0..frames {
        let img = RgbImage::from_fn(w, h, |x, y| {
            let v = ((x * 7 + y * 3 + i * 11) % 256) as u8;
            image::Rgb([v, v.wrapping_mul(3), 255 - v])
        });
        writer.push(&img).unwrap();
    }
    writer.finish().unwrap();
}

/// Opens and samples the whole input at 2 fps, returning the first error.
fn mine(path: &Path) -> MediaError {
    match VideoReader::open(path) {
        Err(e) => e,
        Ok(reader) => match reader.sample(2.0).unwrap().find_map(Result::err) {
            Some(e) => e,
            None => panic!("{} was read without an error", path.display()),
        },
    }
}

struct Case {
    name: &'static str,
    path: PathBuf,
    kind: &'static str,
    retryable: bool,
}

fn corpus(dir: &Path) -> Vec<Case> {
    let mut cases = Vec::new();
    let mut add = |name: &'static str, file: &str, kind: &'static str, retryable: bool| {
        cases.push(Case {
            name,
            path: dir.join(file),
            kind,
            retryable,
        })
    };
    let good = dir.join("good.mp4");
    write_video(&good, 30, |_| {});
    let good_bytes = std::fs::read(&good).unwrap();

    add("missing file", "missing.mp4", "not_found", false);

    std::fs::create_dir(dir.join("a_directory.mp4")).unwrap();
    add("a directory", "a_directory.mp4", "is_a_directory", false);

    std::fs::write(dir.join("empty.mp4"), b"").unwrap();
    add("empty file", "empty.mp4", "empty", false);

    std::fs::write(dir.join("notes.mp4"), "these are my notes, not a video\n".repeat(40)).unwrap();
    add("text file", "notes.mp4", "unrecognised_format", false);

    let noise: Vec<u8> = (0..20_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(dir.join("noise.bin"), &noise).unwrap();
    add("random bytes", "noise.bin", "unrecognised_format", false);

    RgbImage::from_fn(64, 32, |x, _| image::Rgb([x as u8 * 4, 0, 0]))
        .save(dir.join("still.png"))
        .unwrap();
    add("still image", "still.png", "still_image", false);

    std::fs::write(dir.join("tone.wav"), wav_tone(8000, 1.0)).unwrap();
    add("audio only", "tone.wav", "no_video_stream", false);

    // The MP4 index (moov) is written at the end: a download cut short loses it.
    std::fs::write(dir.join("cut_index.mp4"), &good_bytes[..good_bytes.len() / 2]).unwrap();
    add("mp4 cut before its index", "cut_index.mp4", "corrupt", false);

    // Matroska declares its duration up front, so a cut file is recognisably truncated.
    let mkv = dir.join("long.mkv");
    write_video(&mkv, 60, |s| s.spherical = None);
    let mkv_bytes = std::fs::read(&mkv).unwrap();
    std::fs::write(dir.join("truncated.mkv"), &mkv_bytes[..mkv_bytes.len() / 2]).unwrap();
    add("stream cut mid-way", "truncated.mkv", "truncated", true);

    // Headers intact, every payload byte after them overwritten.
    let mut garbled = mkv_bytes.clone();
    let start = 700.min(garbled.len());
    for (i, b) in garbled[start..].iter_mut().enumerate() {
        *b = (i as u32).wrapping_mul(2_654_435_761).rotate_left(7) as u8;
    }
    std::fs::write(dir.join("garbled.mkv"), &garbled).unwrap();
    add("garbled container", "garbled.mkv", "corrupt", false);

    write_video(&dir.join("cube.mp4"), 4, |s| {
        s.spherical = Some(SphericalMetadata {
            projection: DeclaredProjection::Cubemap,
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        })
    });
    add("cube map projection", "cube.mp4", "unsupported_projection", false);

    // MP4's st3d box knows only mono, top-bottom and side-by-side; Matroska knows more.
    write_video(&dir.join("checkerboard.mkv"), 4, |s| {
        s.spherical = None;
        s.stereo = StereoLayout::Other("checkerboard".into())
    });
    add("checkerboard stereo", "checkerboard.mkv", "unsupported_stereo", false);

    // Container intact (the MP4 index is at the end), most of the coded video overwritten.
    let mut garbled = good_bytes.clone();
    let (from, to) = (garbled.len() / 10, garbled.len() * 7 / 10);
    for (i, b) in garbled[from..to].iter_mut().enumerate() {
        *b = (i as u32).wrapping_mul(2_654_435_761).rotate_left(11) as u8;
    }
    std::fs::write(dir.join("garbled_video.mp4"), &garbled).unwrap();
    add("garbled video payload", "garbled_video.mp4", "corrupt", false);

    cases
}

/// A mono 16-bit PCM WAV file with a sine tone.
fn wav_tone(rate: u32, seconds: f64) -> Vec<u8> {
    let samples: Vec<i16> = (0..(rate as f64 * seconds) as u32)
        .map(|i| ((i as f64 * 440.0 * std::f64::consts::TAU / rate as f64).sin() * 8000.0) as i16)
        .collect();
    let data_len = samples.len() as u32 * 2;
    let mut out = Vec::new();
    out.extend_from_slice(b"RIFF");
    out.extend_from_slice(&(36 + data_len).to_le_bytes());
    out.extend_from_slice(b"WAVEfmt ");
    out.extend_from_slice(&16u32.to_le_bytes());
    out.extend_from_slice(&1u16.to_le_bytes()); // PCM
    out.extend_from_slice(&1u16.to_le_bytes()); // mono
    out.extend_from_slice(&rate.to_le_bytes());
    out.extend_from_slice(&(rate * 2).to_le_bytes());
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&16u16.to_le_bytes());
    out.extend_from_slice(b"data");
    out.extend_from_slice(&data_len.to_le_bytes());
    for s in samples {
        out.extend_from_slice(&s.to_le_bytes());
    }
    out
}

#[test]
fn every_bad_input_gets_its_typed_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let cases = corpus(dir.path());
    assert!(cases.len() >= 10);
    let mut wrong = Vec::new();
    for case in &cases {
        let err = mine(&case.path);
        let file = case.path.file_name().unwrap().to_str().unwrap();
        println!("{:<28} {:<24} {}", case.name, err.kind(), err);
        if err.kind() != case.kind || err.is_retryable() != case.retryable || !err.to_string().contains(file) {
            wrong.push(format!(
                "{}: expected {} got {} ({err})",
                case.name,
                case.kind,
                err.kind()
            ));
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[test]
fn the_good_video_of_the_corpus_reads_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.mp4");
    write_video(&path, 30, |_| {});
    let reader = VideoReader::open(&path).unwrap();
    let info = reader.info().clone();
    assert_eq!(info.codec, "h264");
    assert_eq!(
        info.spherical.as_ref().unwrap().projection,
        DeclaredProjection::Equirectangular
    );
    assert!(!info.panorama.projection_assumed && info.panorama.two_to_one);
    let frames: Vec<_> = reader.sample(2.0).unwrap().collect::<Result<_, _>>().unwrap();
    assert_eq!(frames.len(), 6, "3 s at 2 fps: 0, 0.5, …, 2.5 s");
}

#[test]
fn a_bad_sampling_rate_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.mp4");
    write_video(&path, 5, |_| {});
    for rate in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = VideoReader::open(&path).unwrap().sample(rate).unwrap_err();
        assert_eq!(e.kind(), "invalid_rate");
    }
}
