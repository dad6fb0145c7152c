//! Render → encode → decode → project frame k, against the renderer's own perspective
//! render of the same camera: proves that truth.json, the video and the projection agree.

use huginn_core::{ProjectionMap, ViewSpec, render_view};
use huginn_media::VideoReader;
use huginn_synth::{SceneKind, SynthConfig, Truth, mean_absolute_error};

fn round_trip(kind: SceneKind, seed: u64) {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig {
        kind,
        seed,
        seconds: 2.0,
        fps: 5,
        width: 1024,
        moving_object: true,
        ..SynthConfig::default()
    };
    huginn_synth::synthesize(&config, dir.path(), |_, _| {}).unwrap();
    let truth = Truth::load(dir.path().join("truth.json")).unwrap();
    assert_eq!(truth.frames.len(), 10);
    let reader = VideoReader::open(dir.path().join(&truth.video.file)).unwrap();
    assert_eq!(reader.info().frame_count.unwrap_or(10), 10);
    let specs = [
        ViewSpec::square(0.0, 0.0, 90.0, 256),
        ViewSpec::square(90.0, 0.0, 90.0, 256),
        ViewSpec::square(180.0, 0.0, 90.0, 256),
        ViewSpec::square(270.0, 0.0, 90.0, 256),
        ViewSpec {
            yaw_deg: 45.0,
            pitch_deg: -30.0,
            roll_deg: 10.0,
            fov_deg: 70.0,
            width: 200,
            height: 160,
        },
    ];
    let mut checked = 0;
    let (mut worst, mut closest_wrong) = (0.0f64, f64::INFINITY);
    for frame in reader.sample(2.5).unwrap() {
        let frame = frame.unwrap();
        let truth_frame = truth.frame_nearest(frame.time_s);
        assert!((truth_frame.time_s - frame.time_s).abs() < 1e-3);
        for spec in &specs {
            let cut = render_view(&frame.image, &ProjectionMap::new(*spec, 1024, 512).unwrap());
            let direct = truth.render_view(truth_frame, spec);
            let err = mean_absolute_error(&cut, &direct);
            worst = worst.max(err);
            // Measured 3.3 to 6.8 (H.264 at crf 16 with 4:2:0 chroma, and resampling); a
            // wrong pose, frame or convention gives 23 and more (below).
            assert!(
                err < 8.0,
                "{kind:?} frame at {} s, view {spec:?}: error {err:.2}",
                frame.time_s
            );
        }
        // And the check has teeth: the neighbouring heading, or the wrong frame, is far off.
        let spec = specs[0];
        let cut = render_view(&frame.image, &ProjectionMap::new(spec, 1024, 512).unwrap());
        let turned = ViewSpec { yaw_deg: 5.0, ..spec };
        let wrong = mean_absolute_error(&cut, &truth.render_view(truth_frame, &turned));
        closest_wrong = closest_wrong.min(wrong);
        assert!(wrong > 15.0, "{kind:?}: a 5° heading error must show ({wrong:.2})");
        checked += 1;
    }
    assert_eq!(checked, 5, "frames at 0, 0.4, 0.8, 1.2, 1.6 s");
    println!("{kind:?}: worst view error {worst:.2}, smallest wrong-heading error {closest_wrong:.2}");
}

#[test]
fn room_round_trip() {
    round_trip(SceneKind::Room, 1);
}

#[test]
fn street_round_trip() {
    round_trip(SceneKind::Street, 2);
}

#[test]
fn loop_round_trip() {
    round_trip(SceneKind::Loop, 3);
}

#[test]
fn true_depth_matches_the_geometry() {
    // A level camera facing a wall: the depth of the centre pixel is the distance to it, and
    // pixels off-centre have the same z (a plane facing the camera has constant z-depth).
    use huginn_synth::path::CameraPose;
    use huginn_synth::scene::{Material, Scene, SceneBox, Sky};
    let m = Material {
        seed: 1,
        base: [0.5; 3],
        accent: [0.1; 3],
        frequency: 1.0,
        spot_density: 0.2,
    };
    let scene = Scene {
        boxes: vec![SceneBox {
            min: [-50.0, 7.0, -50.0],
            max: [50.0, 8.0, 50.0],
            material: m,
        }],
        moving: vec![],
        sky: Sky {
            horizon: [1.0; 3],
            zenith: [1.0; 3],
        },
    };
    let pose = CameraPose {
        position: nalgebra::Vector3::new(0.0, 2.0, 1.6),
        heading_deg: 0.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    let spec = ViewSpec::square(0.0, 0.0, 90.0, 65);
    let depth = huginn_synth::render::depth_view(&scene, &pose, &spec, 0.0);
    for d in &depth {
        assert!((d - 5.0).abs() < 1e-4, "{d}");
    }
    let sideways = huginn_synth::render::depth_view(&scene, &pose, &ViewSpec::square(180.0, 0.0, 90.0, 9), 0.0);
    assert!(
        sideways.iter().all(|d| d.is_infinite()),
        "looking away from the only wall sees sky"
    );
}

#[test]
fn true_overlap_separates_facing_views_from_opposite_ones() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig {
        kind: SceneKind::Street,
        seed: 4,
        seconds: 2.0,
        fps: 5,
        width: 256,
        ..SynthConfig::default()
    };
    let truth = huginn_synth::synthesize(&config, dir.path(), |_, _| {}).unwrap();
    let (a, b) = (&truth.frames[0], &truth.frames[5]); // 1 s apart, about 1.3 m
    let forward = ViewSpec::square(0.0, 0.0, 90.0, 256);
    let back = ViewSpec::square(180.0, 0.0, 90.0, 256);
    let same = huginn_synth::oracle::true_pair(&truth, a, &forward, a, &forward);
    assert!(
        same.overlap > 0.6,
        "a view overlaps itself wherever it sees a surface: {}",
        same.overlap
    );
    let ahead = huginn_synth::oracle::true_pair(&truth, a, &forward, b, &forward);
    assert!(
        ahead.overlap > 0.3,
        "walking on, the view ahead still overlaps: {}",
        ahead.overlap
    );
    assert!(
        (ahead.translation_m.norm() - 1.3).abs() < 0.3,
        "{}",
        ahead.translation_m
    );
    let opposite = huginn_synth::oracle::true_pair(&truth, a, &forward, b, &back);
    assert!(
        opposite.overlap < 0.02,
        "opposite headings share nothing: {}",
        opposite.overlap
    );
}
