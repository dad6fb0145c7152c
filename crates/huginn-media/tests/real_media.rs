//! Decoding the real footage in `../shared/media`.

use huginn_media::{StereoLayout, VideoReader};
use huginn_tests::shared_media;

#[test]
fn lhc_tunnel_metadata_and_the_non_two_to_one_flag() {
    let reader = VideoReader::open(shared_media("lhc_tunnel_pano.webm")).unwrap();
    let info = reader.info();
    assert_eq!(info.codec, "vp8");
    assert!(info.container.contains("webm"), "{}", info.container);
    assert_eq!((info.frame_width, info.frame_height), (1920, 1080));
    assert!((info.frame_rate.unwrap() - 25.0).abs() < 1e-6);
    let duration = info.duration_s.unwrap();
    assert!((duration - 7.56).abs() < 0.1, "{duration}");
    assert!(info.spherical.is_none());
    assert!(info.panorama.projection_assumed);
    assert!(!info.panorama.two_to_one, "16:9 equirect must be flagged");
    assert_eq!(info.panorama.stereo, StereoLayout::Mono);
}

/// The frame count and timestamps at a rate: one frame per target `k/r` up to the end, each
/// within half a source frame (20 ms at 25 fps) of its target.
fn check_sampling(rate: f64) -> usize {
    let reader = VideoReader::open(shared_media("lhc_tunnel_pano.webm")).unwrap();
    let duration = reader.info().duration_s.unwrap();
    let frames: Vec<_> = reader.sample(rate).unwrap().collect::<Result<_, _>>().unwrap();
    // The last frame is presented at 7.56 s (ffprobe): targets up to there are sampled,
    // the count `ffmpeg -vf fps=r` gives too.
    let expected = (7.56 * rate).floor() as usize + 1;
    assert_eq!(frames.len(), expected, "at {rate} fps over {duration} s");
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.index, k as u64);
        assert!((f.target_s - k as f64 / rate).abs() < 1e-9);
        assert!(
            (f.time_s - f.target_s).abs() <= 0.02 + 1e-9,
            "frame {k}: {} vs {}",
            f.time_s,
            f.target_s
        );
        // 25 fps: every picked frame sits on the 40 ms grid.
        let on_grid = (f.time_s * 25.0).round() / 25.0;
        assert!((f.time_s - on_grid).abs() < 1e-3, "{}", f.time_s);
        assert_eq!(f.image.dimensions(), (1920, 1080));
    }
    frames.len()
}

#[test]
fn lhc_tunnel_at_1_fps() {
    assert_eq!(check_sampling(1.0), 8);
}

#[test]
fn lhc_tunnel_at_5_fps() {
    assert_eq!(check_sampling(5.0), 38);
}

#[test]
fn sampled_frames_differ_and_are_not_blank() {
    let reader = VideoReader::open(shared_media("lhc_tunnel_pano.webm")).unwrap();
    let frames: Vec<_> = reader.sample(1.0).unwrap().map(Result::unwrap).collect();
    for f in &frames {
        let mean = f.image.as_raw().iter().map(|v| *v as f64).sum::<f64>() / f.image.as_raw().len() as f64;
        assert!(mean > 10.0 && mean < 245.0, "frame {} mean {mean}", f.index);
    }
    let diff: f64 = frames[0]
        .image
        .as_raw()
        .iter()
        .zip(frames[4].image.as_raw())
        .map(|(a, b)| (*a as f64 - *b as f64).abs())
        .sum::<f64>()
        / frames[0].image.as_raw().len() as f64;
    assert!(
        diff > 3.0,
        "the camera moves: frames 4 s apart must differ (mean abs diff {diff})"
    );
}

#[test]
fn frame_at_picks_the_nearest_frame_and_refuses_times_outside() {
    let reader = VideoReader::open(shared_media("lhc_tunnel_pano.webm")).unwrap();
    let f = reader.frame_at(3.33).unwrap();
    assert!((f.time_s - 3.32).abs() < 1e-3, "{}", f.time_s);
    let reader = VideoReader::open(shared_media("lhc_tunnel_pano.webm")).unwrap();
    let e = reader.frame_at(60.0).unwrap_err();
    assert_eq!(e.kind(), "time_out_of_range");
    assert!(e.to_string().contains("lhc_tunnel_pano.webm"));
}
