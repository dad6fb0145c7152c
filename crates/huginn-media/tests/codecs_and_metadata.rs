//! Codecs FFmpeg decodes, and the spherical/stereo metadata policy on real files.

use huginn_media::{DeclaredProjection, EncodeSettings, SphericalMetadata, StereoLayout, VideoReader, VideoWriter};
use image::RgbImage;
use std::path::Path;
use std::process::Command;

/// Encodes a 3 s, 10 fps test pattern with the ffmpeg command line and a given encoder.
fn ffmpeg_encode(out: &Path, encoder: &str, extra: &[&str]) -> bool {
    let status = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "testsrc2=size=256x128:rate=10",
            "-t",
            "3",
        ])
        .args(["-c:v", encoder, "-pix_fmt", "yuv420p"])
        .args(extra)
        .arg(out)
        .status()
        .expect("the ffmpeg command line is needed for this test (apt-get install ffmpeg)");
    status.success()
}

#[test]
fn decodes_the_common_codecs_at_the_right_times() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&str, &str, &str, &[&str])] = &[
        ("h264", "libx264", "mp4", &["-preset", "ultrafast"]),
        (
            "hevc",
            "libx265",
            "mp4",
            &["-preset", "ultrafast", "-x265-params", "log-level=error"],
        ),
        ("vp8", "libvpx", "webm", &["-deadline", "realtime"]),
        (
            "vp9",
            "libvpx-vp9",
            "webm",
            &["-deadline", "realtime", "-cpu-used", "8"],
        ),
        ("av1", "libaom-av1", "mkv", &["-cpu-used", "8", "-crf", "40"]),
    ];
    let mut decoded = Vec::new();
    for (codec, encoder, ext, extra) in cases {
        let path = dir.path().join(format!("clip_{codec}.{ext}"));
        if !ffmpeg_encode(&path, encoder, extra) {
            eprintln!("this ffmpeg cannot encode {codec} with {encoder}; skipping it");
            continue;
        }
        let reader = VideoReader::open(&path).unwrap_or_else(|e| panic!("{codec}: {e}"));
        assert_eq!(reader.info().codec, *codec);
        assert_eq!((reader.info().frame_width, reader.info().frame_height), (256, 128));
        let frames: Vec<_> = reader.sample(2.0).unwrap().collect::<Result<_, _>>().unwrap();
        let times: Vec<f64> = frames.iter().map(|f| f.time_s).collect();
        assert_eq!(times.len(), 6, "{codec}: {times:?}");
        for (k, t) in times.iter().enumerate() {
            assert!((t - k as f64 * 0.5).abs() < 1e-3, "{codec}: {times:?}");
        }
        decoded.push(*codec);
    }
    // H.264, HEVC, VP8 and VP9 are in every Debian FFmpeg; AV1 depends on the build.
    for required in ["h264", "hevc", "vp8", "vp9"] {
        assert!(decoded.contains(&required), "{required} was not tested: {decoded:?}");
    }
}

#[test]
fn variable_frame_rate_is_sampled_by_timestamp() {
    // Frames at irregular times (on the 1/25 s grid the concat demuxer rounds to). A sampler
    // that counted frames instead of reading timestamps would pick the wrong ones.
    let dir = tempfile::tempdir().unwrap();
    let list = dir.path().join("frames.txt");
    let times = [0.0, 0.12, 0.16, 0.52, 0.56, 1.32, 1.36, 2.0, 2.4];
    let mut concat = String::from("ffconcat version 1.0\n");
    for (i, t) in times.iter().enumerate() {
        let png = dir.path().join(format!("f{i}.png"));
        RgbImage::from_pixel(64, 32, image::Rgb([(i * 25) as u8, 0, 0]))
            .save(&png)
            .unwrap();
        let next = times.get(i + 1).copied().unwrap_or(t + 0.1);
        concat.push_str(&format!("file '{}'\nduration {:.3}\n", png.display(), next - t));
    }
    std::fs::write(&list, concat).unwrap();
    let out = dir.path().join("vfr.mkv");
    let ok = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "concat", "-safe", "0", "-i"])
        .arg(&list)
        .args([
            "-fps_mode",
            "vfr",
            "-c:v",
            "libx264",
            "-preset",
            "ultrafast",
            "-qp",
            "0",
            "-pix_fmt",
            "yuv444p",
        ])
        .arg(&out)
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let frames: Vec<_> = VideoReader::open(&out)
        .unwrap()
        .sample(1.0)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    // Targets 0, 1, 2 s: nearest frames are at 0 (frame 0), 1.32 (frame 5; 0.56 is further)
    // and 2.0 (frame 7).
    let picked: Vec<(f64, u8)> = frames
        .iter()
        .map(|f| ((f.time_s * 100.0).round() / 100.0, f.image.get_pixel(5, 5)[0]))
        .collect();
    let expected = [(0.0, 0u8), (1.32, 125), (2.0, 175)];
    assert_eq!(picked.len(), 3, "{picked:?}");
    for ((t, red), (et, ered)) in picked.iter().zip(expected) {
        assert!((t - et).abs() < 0.011, "{picked:?}");
        assert!((*red as i32 - ered as i32).abs() <= 3, "{picked:?}");
    }
}

fn write_stereo(path: &Path, stereo: StereoLayout, width: u32, height: u32) {
    let mut settings = EncodeSettings::equirectangular(width, height, 10);
    settings.stereo = stereo;
    settings.spherical.as_mut().unwrap().yaw_deg = 90.0;
    settings.spherical.as_mut().unwrap().pitch_deg = -10.5;
    let mut writer = VideoWriter::create(path, settings).unwrap();
    // Left/top eye bright, the other dark.
    let frame = RgbImage::from_fn(width, height, |x, y| {
        let first_eye = if width > height * 2 {
            x < width / 2
        } else {
            y < height / 2
        };
        if first_eye {
            image::Rgb([220, 220, 220])
        } else {
            image::Rgb([20, 20, 20])
        }
    });
    for _ in 0..10 {
        writer.push(&frame).unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn stereo_videos_use_the_first_eye_and_metadata_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    for (stereo, w, h) in [
        (StereoLayout::TopBottom, 256, 256),
        (StereoLayout::SideBySide, 512, 128),
    ] {
        let path = dir.path().join(format!("{stereo:?}.mp4"));
        write_stereo(&path, stereo.clone(), w, h);
        let reader = VideoReader::open(&path).unwrap();
        let info = reader.info().clone();
        assert_eq!(info.panorama.stereo, stereo);
        assert_eq!((info.panorama.width, info.panorama.height), (256, 128));
        assert!(info.panorama.two_to_one);
        let spherical: &SphericalMetadata = info.spherical.as_ref().unwrap();
        assert_eq!(spherical.projection, DeclaredProjection::Equirectangular);
        assert!((spherical.yaw_deg - 90.0).abs() < 1e-4 && (spherical.pitch_deg + 10.5).abs() < 1e-4);
        let frame = reader.frame_at(0.5).unwrap();
        assert_eq!(frame.image.dimensions(), (256, 128));
        let mean = frame.image.as_raw().iter().map(|v| *v as u32).sum::<u32>() / frame.image.as_raw().len() as u32;
        assert!(mean > 200, "{stereo:?}: the first eye is the bright one (mean {mean})");
    }
}

#[test]
fn rates_above_the_frame_rate_never_duplicate_frames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("clip.mp4");
    assert!(ffmpeg_encode(&path, "libx264", &["-preset", "ultrafast"]));
    let frames: Vec<_> = VideoReader::open(&path)
        .unwrap()
        .sample(25.0)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    // 10 fps source, 25 fps asked: each of the 30 source frames at most once.
    assert_eq!(frames.len(), 30);
    for pair in frames.windows(2) {
        assert!(pair[1].time_s > pair[0].time_s && pair[1].index > pair[0].index);
    }
}
