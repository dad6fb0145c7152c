//! `huginn pair`: one pair estimate, printed as JSON.

use anyhow::{Context, bail};
use clap::Args;
use huginn_core::scale::FloorFit;
use huginn_core::{Quaternion, ViewSpec};
use huginn_media::{VideoReader, is_image_path, load_image};
use huginn_pair::onnx::Device;
use huginn_pair::{PairModel, View};
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Debug, Args)]
pub struct PairArgs {
    /// Two perspective images (with --fov), two panoramas (with --yaw A,B), or one 360°
    /// video (with --at T1,T2 and --yaw A,B).
    #[arg(required = true, num_args = 1..=2)]
    pub inputs: Vec<PathBuf>,
    /// Horizontal field of view in degrees: of the given images, or of the views to cut.
    #[arg(long)]
    pub fov: Option<f64>,
    /// Video only: the two frame times in seconds.
    // Hyphen values, not only negative numbers: "-90,0" is no number, and clap would read it
    // as the short flags -9, -0 and so on.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub at: Option<Vec<f64>>,
    /// Headings of the two views to cut, degrees (+ turns right).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub yaw: Option<Vec<f64>>,
    /// Pitch of the two views, degrees (+ looks up); default level.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub pitch: Option<Vec<f64>>,
    /// Side of the cut views in pixels.
    #[arg(long, default_value_t = 512)]
    pub size: u32,
    /// sift, dust3r:MODEL.onnx or dust3r:ENCODER.onnx,DECODER.onnx.
    #[arg(long, default_value = "sift")]
    pub model: String,
    /// A metric depth model for the scale, depth-anything:MODEL.onnx; without one the
    /// camera-height prior sets the scale.
    #[arg(long)]
    pub depth: Option<String>,
    /// Camera height above the floor in metres, for the camera-height prior.
    #[arg(long, default_value_t = 1.6)]
    pub camera_height: f64,
    /// cpu, cuda or cuda:N (ONNX models only).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

/// `--flag A,B` as a pair; anything but two values is an error naming the flag.
fn two(values: &Option<Vec<f64>>, flag: &str) -> anyhow::Result<Option<(f64, f64)>> {
    match values.as_deref() {
        None => Ok(None),
        Some([a, b]) => Ok(Some((*a, *b))),
        Some(v) => bail!("--{flag} takes two values A,B (one per view), got {}", v.len()),
    }
}

fn cut(pano: &image::RgbImage, spec: ViewSpec, what: &str) -> anyhow::Result<image::RgbImage> {
    huginn_core::project(pano, spec).with_context(|| format!("cutting a view of {what}"))
}

/// The two views the arguments describe, with a description of each for the output.
fn views(args: &PairArgs) -> anyhow::Result<[(View, serde_json::Value); 2]> {
    let yaw = two(&args.yaw, "yaw")?;
    let pitch = two(&args.pitch, "pitch")?.unwrap_or((0.0, 0.0));
    let at = two(&args.at, "at")?;
    let spec = |yaw: f64, pitch: f64| -> anyhow::Result<ViewSpec> {
        let s = ViewSpec::square(yaw, pitch, args.fov.unwrap_or(90.0), args.size);
        s.validate().context("invalid view")?;
        Ok(s)
    };
    let describe = |s: &ViewSpec, source: String, time: Option<f64>| {
        json!({"source": source, "time_s": time, "yaw_deg": s.yaw_deg, "pitch_deg": s.pitch_deg,
               "roll_deg": s.roll_deg, "fov_deg": s.fov_deg, "width": s.width, "height": s.height})
    };
    match (args.inputs.as_slice(), at) {
        ([video], Some(at)) => {
            if is_image_path(video) {
                bail!("{}: --at needs a video, this is an image", video.display());
            }
            let Some((ya, yb)) = yaw else {
                bail!("a video pair needs --yaw A,B")
            };
            let mut out = Vec::new();
            for (k, (t, y, p)) in [(at.0, ya, pitch.0), (at.1, yb, pitch.1)].into_iter().enumerate() {
                let frame = VideoReader::open(video)?.frame_at(t)?;
                let s = spec(y, p)?;
                let image = cut(&frame.image, s, &format!("{} at {t} s", video.display()))?;
                out.push((
                    View::new(k as u64, s, Arc::new(image))?,
                    describe(&s, video.display().to_string(), Some(frame.time_s)),
                ));
            }
            let [a, b]: [_; 2] = out.try_into().expect("two views");
            Ok([a, b])
        }
        ([_], None) => bail!("one input must be a video with --at T1,T2 (or give two images)"),
        ([a, b], None) => {
            // The media error names the file and what is wrong with it.
            let (ia, ib) = (load_image(a)?, load_image(b)?);
            let mut out = Vec::new();
            for (k, (path, image, y, p)) in [(a, ia, yaw.map(|y| y.0), pitch.0), (b, ib, yaw.map(|y| y.1), pitch.1)]
                .into_iter()
                .enumerate()
            {
                let (view, s) = match y {
                    // Panoramas: cut the asked-for views.
                    Some(y) => {
                        let s = spec(y, p)?;
                        (cut(&image, s, &path.display().to_string())?, s)
                    }
                    // Perspective images as they are.
                    None => {
                        let Some(fov) = args.fov else {
                            bail!(
                                "{}: give the images' horizontal field of view with --fov (or --yaw A,B to cut views from panoramas)",
                                path.display()
                            )
                        };
                        let s = ViewSpec {
                            yaw_deg: 0.0,
                            pitch_deg: p,
                            roll_deg: 0.0,
                            fov_deg: fov,
                            width: image.width(),
                            height: image.height(),
                        };
                        s.validate().with_context(|| format!("{}", path.display()))?;
                        (image, s)
                    }
                };
                out.push((
                    View::new(k as u64, s, Arc::new(view))?,
                    describe(&s, path.display().to_string(), None),
                ));
            }
            let [a, b]: [_; 2] = out.try_into().expect("two views");
            Ok([a, b])
        }
        ([_, _], Some(_)) => bail!("--at applies to one video, not to two images"),
        _ => bail!("give two images or one video"),
    }
}

pub fn pair(args: &PairArgs) -> anyhow::Result<()> {
    if !(args.camera_height > 0.0 && args.camera_height < 10.0) {
        bail!("--camera-height {} m: must be above 0 and below 10", args.camera_height);
    }
    let device: Device = args.device.parse()?;
    let [(a, a_json), (b, b_json)] = views(args)?;
    let mut model: Box<dyn PairModel> = huginn_pair::spec::load_pair_model(&args.model, device)?;
    let mut depth = args
        .depth
        .as_deref()
        .map(|s| huginn_pair::spec::load_depth_model(s, device))
        .transpose()?;
    let estimate = model.estimate(&a, &b)?;
    let floor = FloorFit {
        camera_height_m: args.camera_height,
        ..FloorFit::default()
    };
    let scale = huginn_pair::scale::fit_scale(&estimate, &a, depth.as_deref_mut(), &floor)?;
    let rotation = estimate.pose.map(|p| {
        let m = p.rotation.matrix();
        json!({
            "matrix": (0..3).map(|r| (0..3).map(|c| m[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "quaternion": Quaternion::from_rotation(&p.rotation),
            "angle_deg": huginn_core::camera::rotation_angle_deg(&p.rotation),
        })
    });
    let translation = estimate.pose.and_then(|p| p.translation);
    let motion = match (&estimate.pose, translation) {
        (None, _) => "none",
        (Some(_), None) => "pure_rotation",
        (Some(_), Some(_)) => "translation",
    };
    let output = json!({
        "convention": "x_b = R·x_a + t (OpenCV); camera frames x right, y down, z forward",
        "model": model.name(),
        "a": a_json,
        "b": b_json,
        "overlapping": estimate.overlapping(),
        "confidence": estimate.confidence,
        "threshold": estimate.threshold,
        "motion": motion,
        "rotation": rotation,
        "translation_direction": translation.map(|t| t.normalize().as_slice().to_vec()),
        "translation_m": match (translation, scale) {
            (Some(t), Some(s)) => Some((t * s.sigma).as_slice().to_vec()),
            _ => None,
        },
        "scale": match scale {
            Some(s) => json!({"sigma": s.sigma, "source": s.source, "support": s.support}),
            None => json!({"sigma": null, "source": "none"}),
        },
        "depth_samples": estimate.depth_samples.len(),
        "evidence": estimate.evidence,
    });
    println!("{}", serde_json::to_string_pretty(&output)?);
    Ok(())
}
