//! The ONNX Runtime adapters, run through tiny models with the exact public signatures
//! (built at test time by tests/models/make_models.py with the `onnx` package): names,
//! shapes, dtypes, normalisation, batching, pose recovery and the errors for wrong models.

mod suite;

use huginn_core::ViewSpec;
use huginn_pair::depth::DepthAnything;
use huginn_pair::dust3r::{Dust3r, Dust3rSettings};
use huginn_pair::onnx::Device;
use huginn_pair::{DepthModel, PairError, PairModel, View};
use image::{Rgb, RgbImage};
use nalgebra::{Rotation3, Vector3};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// The models' fixed resolution and the geometry their point maps encode.
const H: u32 = 48;
const W: u32 = 64;
const VIEW: u32 = 96;
const YAW_DEG: f64 = 10.0;
const T: [f64; 3] = [0.3, 0.0, 0.1];

fn models() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/models/make_models.py");
        // A 96-pixel 90° view cropped to 96×72 and scaled by 2/3 to 64×48.
        let focal = (VIEW as f64 - 1.0) / 2.0 / 1.5;
        let out = std::process::Command::new("python3")
            .arg(&script)
            .arg(dir.path())
            .args([H.to_string(), W.to_string(), focal.to_string(), YAW_DEG.to_string()])
            .args(T.map(|v| v.to_string()))
            .output()
            .expect("python3 runs (scripts/install.sh installs it and the onnx package)");
        assert!(
            out.status.success(),
            "make_models.py failed (is the onnx package installed? scripts/install.sh): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
    .path()
}

fn model(name: &str) -> PathBuf {
    models().join(name)
}

fn grey(level: u8, source: u64) -> View {
    let spec = ViewSpec::square(0.0, 0.0, 90.0, VIEW);
    View::new(
        source,
        spec,
        Arc::new(RgbImage::from_pixel(VIEW, VIEW, Rgb([level; 3]))),
    )
    .unwrap()
}

/// The test models' confidence for a uniform image: 2 + its normalised value.
fn conf(level: u8) -> f64 {
    2.0 + (level as f64 / 255.0 - 0.5) / 0.5
}

fn true_pose() -> (Rotation3<f64>, Vector3<f64>) {
    (
        Rotation3::from_axis_angle(&Vector3::y_axis(), YAW_DEG.to_radians()),
        Vector3::from(T),
    )
}

fn check_pose_and_confidence(model: &mut Dust3r) {
    let (a, b, c) = (grey(60, 0), grey(200, 1), grey(110, 2));
    // Three pairs, six directions, in batches of four: two runs, one of them short.
    let estimates = model.estimate_batch(&[(&a, &b), (&b, &c), (&a, &c)]).unwrap();
    assert_eq!(estimates.len(), 3);
    for (e, (x, y)) in estimates.iter().zip([(60, 200), (200, 110), (60, 110)]) {
        let want = (conf(x) + conf(y)) / 2.0;
        assert!(
            (e.confidence - want).abs() < 1e-4,
            "μ {} vs {want}: normalisation or batching is off",
            e.confidence
        );
        assert_eq!(e.threshold, model.threshold());
    }
    // a (dark) → b (bright): the point maps encode the true pose; PnP must find it, in
    // whichever direction it keeps.
    let (r, t) = true_pose();
    let pose = estimates[0].pose.expect("a pose");
    let rotation_error = huginn_core::camera::rotation_angle_deg(&(pose.rotation * r.inverse()));
    assert!(rotation_error < 0.05, "rotation error {rotation_error}°");
    let translation = pose.translation.expect("a baseline");
    assert!((translation - t).norm() < 5e-3, "t {translation} vs {t}");
    // Depth samples of view a: its surface lies 4 ± 1.4 units away, at view pixels.
    let samples = &estimates[0].depth_samples;
    assert!(samples.len() > 1000, "{} samples", samples.len());
    for s in samples {
        assert!((2.5..=5.5).contains(&s.depth), "{s:?}");
        assert!(
            s.u > -1.0 && s.u < VIEW as f64 && s.v > 10.0 && s.v < 86.0,
            "{s:?} outside the crop"
        );
    }
    let ratio = estimates[0].evidence["focal_ratio"];
    assert!((ratio - 1.0).abs() < 1e-3, "focal ratio {ratio}");
}

fn settings() -> Dust3rSettings {
    Dust3rSettings {
        batch: 4,
        ..Dust3rSettings::default()
    }
}

#[test]
fn dust3r_single_graph_signature() {
    let mut model = Dust3r::load(&[model("dust3r_single.onnx")], Device::Cpu, settings()).unwrap();
    assert_eq!(model.resolution(), (W, H));
    assert!(!model.is_split());
    check_pose_and_confidence(&mut model);
}

#[test]
fn dust3r_split_signature_in_either_order() {
    let mut model = Dust3r::load(
        &[model("dust3r_decoder.onnx"), model("dust3r_encoder.onnx")],
        Device::Cpu,
        settings(),
    )
    .unwrap();
    assert_eq!(model.resolution(), (W, H));
    assert!(model.is_split());
    check_pose_and_confidence(&mut model);
    // Cached features give the same answer as fresh ones.
    let (a, b) = (grey(60, 0), grey(200, 1));
    let cached = model.estimate(&a, &b).unwrap();
    model.clear_cache();
    assert_eq!(model.estimate(&a, &b).unwrap(), cached);
}

#[test]
fn dust3r_keeps_the_pair_model_contract() {
    for paths in [
        vec![model("dust3r_single.onnx")],
        vec![model("dust3r_encoder.onnx"), model("dust3r_decoder.onnx")],
    ] {
        let mut model = Dust3r::load(
            &paths,
            Device::Cpu,
            Dust3rSettings {
                threshold: 1.5,
                ..settings()
            },
        )
        .unwrap();
        suite::pair_model_contract(&mut model, &[grey(60, 0), grey(200, 1), grey(90, 2)]);
    }
}

fn load_error(paths: &[PathBuf]) -> String {
    match Dust3r::load(paths, Device::Cpu, settings()) {
        Ok(_) => panic!("{paths:?} loaded"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn dust3r_refuses_wrong_models_with_what_it_expected() {
    let other = load_error(&[model("other.onnx")]);
    assert!(other.contains("other.onnx") && other.contains("x f32 [1,4]"), "{other}");
    assert!(
        other.contains("img1, img2") && other.contains("feat1, feat2"),
        "lists both signatures: {other}"
    );
    let encoder_only = load_error(&[model("dust3r_encoder.onnx")]);
    assert!(encoder_only.contains("give its decoder too"), "{encoder_only}");
    let mismatched = load_error(&[model("dust3r_encoder.onnx"), model("other.onnx")]);
    assert!(
        mismatched.contains("other.onnx") && mismatched.contains("decoder"),
        "{mismatched}"
    );
    let missing = load_error(&[PathBuf::from("/nonexistent/dust3r.onnx")]);
    assert!(
        missing.contains("/nonexistent/dust3r.onnx") && missing.contains("no such model file"),
        "{missing}"
    );
    let depth_as_pair = load_error(&[model("depth_anything_metric.onnx")]);
    assert!(depth_as_pair.contains("expected a Dust3R export"), "{depth_as_pair}");
}

#[test]
fn cuda_is_an_error_where_the_runtime_has_none() {
    // The CPU wheel of ONNX Runtime has no CUDA provider: asking for it must fail loudly,
    // not fall back to the CPU.
    match Dust3r::load(&[model("dust3r_single.onnx")], Device::Cuda(0), settings()) {
        Err(PairError::Onnx(message)) => assert!(message.contains("CUDA"), "{message}"),
        Err(other) => panic!("unexpected error {other}"),
        Ok(_) => eprintln!("this runtime has CUDA: nothing to check"),
    }
}

#[test]
fn depth_anything_metric_signature_and_normalisation() {
    let mut model = DepthAnything::load(&model("depth_anything_metric.onnx"), Device::Cpu).unwrap();
    // The test model's depth is 20 m × the red channel: a horizontal red ramp must come back
    // as a depth ramp at the view's own pixels.
    let spec = ViewSpec::square(0.0, 0.0, 90.0, VIEW);
    let image = RgbImage::from_fn(VIEW, VIEW, |x, _| Rgb([(x * 2) as u8, 90, 30]));
    let view = View::new(0, spec, Arc::new(image)).unwrap();
    let depth = model.depth(&view).unwrap();
    assert_eq!((depth.width, depth.height), (VIEW, VIEW));
    for (u, v) in [(1u32, 1u32), (30, 50), (60, 90), (94, 10)] {
        let want = (u * 2) as f64 / 255.0 * 20.0;
        let got = depth.at(u as f64, v as f64).unwrap();
        assert!((got - want).abs() < 0.05, "({u},{v}): {got} m vs {want} m");
    }
}

#[test]
fn depth_anything_refuses_relative_models() {
    for (file, says) in [
        ("depth_anything_relative.onnx", "relative"),
        ("depth_anything_disparity.onnx", "disparity"),
    ] {
        let Err(e) = DepthAnything::load(&model(file), Device::Cpu) else {
            panic!("{file} loaded")
        };
        let message = e.to_string();
        assert!(
            message.contains(file) && message.contains(says) && message.contains("metric"),
            "{message}"
        );
    }
    let Err(e) = DepthAnything::load(&model("dust3r_single.onnx"), Device::Cpu) else {
        panic!("a Dust3R graph loaded as a depth model")
    };
    assert!(e.to_string().contains("expected Depth Anything V2 metric"), "{e}");
}
