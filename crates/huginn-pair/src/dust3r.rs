//! Dust3R through ONNX Runtime, for either public ONNX signature (REFERENCES.md):
//!
//! * **split**: an encoder `imgs [N,3,H,W] → feats` and a decoder `feat1, feat2 → pts3d1
//!   [N,H,W,3], conf1 [N,H,W], pts3d2 [N,H,W,3], conf2 [N,H,W]`. Each view is encoded once
//!   and its features cached, which is where most of the compute goes.
//! * **single**: `img1, img2 [N,3,H,W], true_shape1, true_shape2 [N,2] → pts3d1, conf1,
//!   pts3d2, conf2`.
//!
//! Which one a file is, and its resolution, is read from the model's declared inputs and
//! outputs when it is loaded. Images are cropped to the model's aspect ratio (centred),
//! resized, and normalised to [-1, 1] (`(x/255 − 0.5)/0.5`), RGB, NCHW.
//!
//! Pose: both directions of the pair run (a→b and b→a, in one batch); each gives the second
//! camera's pose by PnP on the first camera's point map ([`crate::pointmap`]); the direction
//! with the higher mean confidence is kept. μ is the mean over both views' confidence maps
//! of that direction (Dust3R's confidence is `1 + exp(x) ≥ 1`; τ = 4 by default).

use crate::model::{PairError, PairEstimate, PairModel, RelativePose, View, ViewCache};
use crate::onnx::{self, Device, Port, Signature, check_port, fixed_dim};
use crate::pointmap::{self, PnpSettings, PointMapPose, PointMaps};
use crate::prep::Fit;
use huginn_core::scale::DepthSample;
use nalgebra::Vector3;
use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dust3rSettings {
    /// τ on Dust3R's confidence scale.
    pub threshold: f64,
    /// Most pair directions (or views, for the encoder) per ONNX Runtime call.
    pub batch: usize,
    /// Views whose encoder features are kept (split models).
    pub cached_views: usize,
    /// Model resolution for graphs that leave it dynamic (width, height); Dust3R's 512 models
    /// take 512 wide, and square views go in as 512×384 like Dust3R's own loader does.
    pub dynamic_size: (u32, u32),
    /// A translation shorter than this share of the median depth is no baseline at all.
    pub min_baseline_share: f64,
    /// Most depth samples kept per pair (a regular subsample of the first view).
    pub depth_samples: usize,
    pub pnp: PnpSettings,
}

impl Default for Dust3rSettings {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            batch: 8,
            cached_views: 256,
            dynamic_size: (512, 384),
            min_baseline_share: 0.01,
            depth_samples: 4096,
            pnp: PnpSettings::default(),
        }
    }
}

enum Graph {
    Split {
        encoder: Session,
        decoder: Session,
    },
    Single {
        session: Session,
        shape_type: TensorElementType,
    },
}

pub struct Dust3r {
    graph: Graph,
    width: u32,
    height: u32,
    name: String,
    settings: Dust3rSettings,
    features: ViewCache<Vec<f32>>,
}

const OUTPUTS: [&str; 4] = ["pts3d1", "conf1", "pts3d2", "conf2"];

fn expected_signatures() -> String {
    "expected a Dust3R export with one of these signatures: \
     single graph: img1, img2 f32 [N,3,H,W], true_shape1, true_shape2 i64 [N,2] → pts3d1 [N,H,W,3], conf1 [N,H,W], pts3d2 [N,H,W,3], conf2 [N,H,W]; \
     split (two files): encoder imgs f32 [N,3,H,W] → feats, and decoder feat1, feat2 → pts3d1, conf1, pts3d2, conf2"
        .into()
}

fn signature_error(path: &Path, signature: &Signature, extra: &str) -> PairError {
    PairError::Signature {
        path: path.display().to_string(),
        problem: format!("{signature}; {extra}{}", expected_signatures()),
    }
}

fn check_outputs(path: &Path, signature: &Signature, width: u32, height: u32) -> Result<(), PairError> {
    let (w, h) = (width as i64, height as i64);
    for (name, shape) in [
        ("pts3d1", vec![-1, h, w, 3]),
        ("conf1", vec![-1, h, w]),
        ("pts3d2", vec![-1, h, w, 3]),
        ("conf2", vec![-1, h, w]),
    ] {
        let port = signature
            .output(name)
            .ok_or_else(|| signature_error(path, signature, &format!("output {name} is missing; ")))?;
        check_port(path, port, TensorElementType::Float32, &shape)?;
    }
    Ok(())
}

/// The model's resolution from an image input `[N,3,H,W]`, or the configured default.
fn resolution(port: &Port, settings: &Dust3rSettings) -> Result<(u32, u32), PairError> {
    let (w, h) = match (fixed_dim(port, 3), fixed_dim(port, 2)) {
        (Some(w), Some(h)) => (w, h),
        _ => settings.dynamic_size,
    };
    if w % 16 != 0 || h % 16 != 0 || w == 0 || h == 0 {
        return Err(PairError::BadInput(format!(
            "Dust3R resolution {w}×{h}: both sides must be positive multiples of 16"
        )));
    }
    Ok((w, h))
}

impl Dust3r {
    /// Loads a single-graph export (one file) or a split export (encoder and decoder, in
    /// either order).
    pub fn load(paths: &[PathBuf], device: Device, settings: Dust3rSettings) -> Result<Self, PairError> {
        let name = format!(
            "dust3r:{}",
            paths
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(",")
        );
        let cache = ViewCache::new(settings.cached_views);
        match paths {
            [path] => {
                let session = onnx::open_session(path, device)?;
                let signature = Signature::of(&session);
                if signature.has_inputs(&["imgs"]) {
                    return Err(signature_error(
                        path,
                        &signature,
                        "this is the encoder of a split export: give its decoder too (dust3r:ENCODER,DECODER); ",
                    ));
                }
                if !signature.has_inputs(&["img1", "img2", "true_shape1", "true_shape2"])
                    || !signature.has_outputs(&OUTPUTS)
                {
                    return Err(signature_error(path, &signature, ""));
                }
                let img1 = signature.input("img1").expect("checked");
                let (width, height) = resolution(img1, &settings)?;
                for n in ["img1", "img2"] {
                    check_port(
                        path,
                        signature.input(n).expect("checked"),
                        TensorElementType::Float32,
                        &[-1, 3, height as i64, width as i64],
                    )?;
                }
                let shape_type = signature.input("true_shape1").and_then(|p| p.element);
                let shape_type = match shape_type {
                    Some(t @ (TensorElementType::Int64 | TensorElementType::Int32)) => t,
                    _ => {
                        return Err(signature_error(
                            path,
                            &signature,
                            "true_shape inputs must be int64 or int32; ",
                        ));
                    }
                };
                for n in ["true_shape1", "true_shape2"] {
                    check_port(path, signature.input(n).expect("checked"), shape_type, &[-1, 2])?;
                }
                check_outputs(path, &signature, width, height)?;
                Ok(Self {
                    graph: Graph::Single { session, shape_type },
                    width,
                    height,
                    name,
                    settings,
                    features: cache,
                })
            }
            [first, second] => {
                let a = onnx::open_session(first, device)?;
                let b = onnx::open_session(second, device)?;
                let (sa, sb) = (Signature::of(&a), Signature::of(&b));
                let ((encoder, es, ep), (decoder, ds, dp)) = if sa.has_inputs(&["imgs"]) {
                    ((a, sa, first), (b, sb, second))
                } else {
                    ((b, sb, second), (a, sa, first))
                };
                if !es.has_inputs(&["imgs"]) || es.outputs.len() != 1 {
                    return Err(signature_error(
                        ep,
                        &es,
                        "no encoder (input imgs, one output) among the two files; ",
                    ));
                }
                if !ds.has_inputs(&["feat1", "feat2"]) || !ds.has_outputs(&OUTPUTS) {
                    return Err(signature_error(dp, &ds, "the second file is not a matching decoder; "));
                }
                let imgs = es.input("imgs").expect("checked");
                let (width, height) = resolution(imgs, &settings)?;
                check_port(
                    ep,
                    imgs,
                    TensorElementType::Float32,
                    &[-1, 3, height as i64, width as i64],
                )?;
                let feats = &es.outputs[0];
                for n in ["feat1", "feat2"] {
                    let port = ds.input(n).expect("checked");
                    if port.element != feats.element || port.shape.len() != feats.shape.len() {
                        return Err(PairError::Signature {
                            path: dp.display().to_string(),
                            problem: format!("decoder input {port} does not take the encoder's output {feats}"),
                        });
                    }
                }
                check_outputs(dp, &ds, width, height)?;
                Ok(Self {
                    graph: Graph::Split { encoder, decoder },
                    width,
                    height,
                    name,
                    settings,
                    features: cache,
                })
            }
            _ => Err(PairError::BadInput(format!(
                "Dust3R takes one model file (single graph) or two (encoder and decoder), got {}",
                paths.len()
            ))),
        }
    }

    /// The model's input resolution (width, height).
    pub fn resolution(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Whether this is a split export (features cached per view).
    pub fn is_split(&self) -> bool {
        matches!(self.graph, Graph::Split { .. })
    }

    fn fit(&self, view: &View) -> Fit {
        Fit::new(view.spec.width, view.spec.height, self.width, self.height)
    }

    fn image(&self, view: &View) -> Vec<f32> {
        self.fit(view).planar(&view.image, |_, v| (v - 0.5) / 0.5)
    }

    /// Encoder features of every view, encoding those not cached, `batch` at a time.
    fn encode(&mut self, views: &[&View]) -> Result<Vec<Arc<Vec<f32>>>, PairError> {
        let mut missing: Vec<&View> = Vec::new();
        for v in views {
            if self.features.get(&v.key).is_none() && !missing.iter().any(|m| m.key == v.key) {
                missing.push(v);
            }
        }
        let (w, h) = (self.width as usize, self.height as usize);
        for chunk in missing.chunks(self.settings.batch.max(1)) {
            let mut data = Vec::with_capacity(chunk.len() * 3 * w * h);
            for v in chunk {
                data.extend(self.image(v));
            }
            let Graph::Split { encoder, .. } = &mut self.graph else {
                unreachable!("encode is only called for split models")
            };
            let input = Tensor::from_array(([chunk.len(), 3, h, w], data))?;
            let outputs = encoder.run(ort::inputs!["imgs" => input])?;
            let (_, feats) = outputs[0].try_extract_tensor::<f32>()?;
            if feats.len() % chunk.len() != 0 {
                return Err(PairError::Model(format!(
                    "{}: encoder gave {} values for {} views",
                    self.name,
                    feats.len(),
                    chunk.len()
                )));
            }
            let per_view = feats.len() / chunk.len();
            let split: Vec<Vec<f32>> = feats.chunks(per_view).map(|c| c.to_vec()).collect();
            drop(outputs);
            for (v, f) in chunk.iter().zip(split) {
                self.features.insert(v.key, Arc::new(f));
            }
        }
        views
            .iter()
            .map(|v| {
                self.features.get(&v.key).ok_or_else(|| {
                    PairError::Model("a view's features left the cache within one batch; raise cached_views".into())
                })
            })
            .collect()
    }

    /// Runs the network on pair directions (first, second), `batch` at a time, and hands each
    /// direction's point maps to `each`.
    fn run_directions(
        &mut self,
        directions: &[(&View, &View)],
        mut each: impl FnMut(usize, &PointMaps) -> Result<(), PairError>,
    ) -> Result<(), PairError> {
        let (w, h) = (self.width as usize, self.height as usize);
        let batch = self.settings.batch.max(1);
        for (chunk_index, chunk) in directions.chunks(batch).enumerate() {
            let m = chunk.len();
            let inputs = match &self.graph {
                Graph::Split { .. } => {
                    let firsts: Vec<&View> = chunk.iter().map(|(a, _)| *a).collect();
                    let seconds: Vec<&View> = chunk.iter().map(|(_, b)| *b).collect();
                    let mut all = firsts.clone();
                    all.extend(&seconds);
                    let feats = self.encode(&all)?;
                    let Graph::Split { decoder, .. } = &self.graph else {
                        unreachable!()
                    };
                    let port = Port::from_outlet(&decoder.inputs()[0]);
                    let per_view = feats[0].len();
                    let mut shape: Vec<i64> = port.shape.clone();
                    shape[0] = m as i64;
                    // Dynamic token dimensions take the encoder's actual output size.
                    let known: i64 = shape.iter().skip(1).filter(|d| **d > 0).product();
                    let unknown = shape.iter().skip(1).filter(|d| **d <= 0).count();
                    if unknown == 1 {
                        let fill = per_view as i64 / known.max(1);
                        if let Some(d) = shape.iter_mut().skip(1).find(|d| **d <= 0) {
                            *d = fill;
                        }
                    } else if unknown > 1 {
                        return Err(PairError::Signature {
                            path: self.name.clone(),
                            problem: format!("decoder input {port} has more than one dynamic feature dimension"),
                        });
                    }
                    let stack =
                        |views: &[Arc<Vec<f32>>]| views.iter().flat_map(|f| f.iter().copied()).collect::<Vec<f32>>();
                    let (f1, f2) = (stack(&feats[..m]), stack(&feats[m..]));
                    let inputs: Vec<(&str, SessionInputValue)> = vec![
                        ("feat1", Tensor::from_array((shape.clone(), f1))?.into()),
                        ("feat2", Tensor::from_array((shape, f2))?.into()),
                    ];
                    inputs
                }
                Graph::Single { shape_type, .. } => {
                    let mut img1 = Vec::with_capacity(m * 3 * w * h);
                    let mut img2 = Vec::with_capacity(m * 3 * w * h);
                    for (a, b) in chunk {
                        img1.extend(self.image(a));
                        img2.extend(self.image(b));
                    }
                    let true_shape = || -> Result<SessionInputValue<'static>, PairError> {
                        Ok(match shape_type {
                            TensorElementType::Int32 => {
                                let v: Vec<i32> = (0..m).flat_map(|_| [h as i32, w as i32]).collect();
                                Tensor::from_array(([m, 2], v))?.into()
                            }
                            _ => {
                                let v: Vec<i64> = (0..m).flat_map(|_| [h as i64, w as i64]).collect();
                                Tensor::from_array(([m, 2], v))?.into()
                            }
                        })
                    };
                    let inputs: Vec<(&str, SessionInputValue)> = vec![
                        ("img1", Tensor::from_array(([m, 3, h, w], img1))?.into()),
                        ("img2", Tensor::from_array(([m, 3, h, w], img2))?.into()),
                        ("true_shape1", true_shape()?),
                        ("true_shape2", true_shape()?),
                    ];
                    inputs
                }
            };
            let session = match &mut self.graph {
                Graph::Split { decoder, .. } => decoder,
                Graph::Single { session, .. } => session,
            };
            let outputs = session.run(inputs)?;
            let mut extracted = Vec::new();
            for name in OUTPUTS {
                let (shape, data) = outputs[name].try_extract_tensor::<f32>()?;
                let per = if name.starts_with("pts") { h * w * 3 } else { h * w };
                if shape.first().copied() != Some(m as i64) || data.len() != m * per {
                    return Err(PairError::Model(format!(
                        "{}: output {name} has shape {shape} for a batch of {m} at {w}×{h}",
                        self.name
                    )));
                }
                extracted.push((data, per));
            }
            for k in 0..m {
                let slice = |index: usize| {
                    let (data, per): (&[f32], usize) = extracted[index];
                    &data[k * per..(k + 1) * per]
                };
                let maps = PointMaps {
                    width: w,
                    height: h,
                    points1: slice(0),
                    conf1: slice(1),
                    points2: slice(2),
                    conf2: slice(3),
                };
                each(chunk_index * batch + k, &maps)?;
            }
        }
        Ok(())
    }
}

/// What one direction of a pair gave: the pose of its second camera in its first camera's
/// frame, μ, and depth samples of view a (in that direction's unit).
struct Direction {
    pose: Option<PointMapPose>,
    confidence: f64,
    focal_ratio: Option<f64>,
    depth: Vec<DepthSample>,
}

/// Depth samples of view a from one direction's maps. `forward`: a is the first view (its
/// points are `points1`, already in a's frame); otherwise a is the second view and its points
/// (`points2`, in b's frame) are carried into a's frame with `pose` (`x_a = R·x_b + t`).
fn depth_samples(
    maps: &PointMaps,
    fit: &Fit,
    forward: bool,
    pose: Option<&PointMapPose>,
    most: usize,
) -> Vec<DepthSample> {
    let n = maps.width * maps.height;
    let step = n.div_ceil(most.max(1)).max(1);
    (0..n)
        .step_by(step)
        .filter_map(|k| {
            let (point, confidence) = if forward {
                (maps.point1(k), maps.conf1[k])
            } else {
                let p = pose?;
                (p.rotation * maps.point2(k) + p.translation, maps.conf2[k])
            };
            let (u, v) = fit.to_view((k % maps.width) as f64, (k / maps.width) as f64);
            (point.z > 0.0 && point.z.is_finite() && confidence > 0.0).then_some(DepthSample {
                u,
                v,
                depth: point.z,
                confidence: confidence as f64,
            })
        })
        .collect()
}

impl PairModel for Dust3r {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn threshold(&self) -> f64 {
        self.settings.threshold
    }

    fn estimate_batch(&mut self, pairs: &[(&View, &View)]) -> Result<Vec<PairEstimate>, PairError> {
        // Both directions of every pair, in one list: a→b at 2k, b→a at 2k + 1.
        let directions: Vec<(&View, &View)> = pairs.iter().flat_map(|(a, b)| [(*a, *b), (*b, *a)]).collect();
        let fits: Vec<(Fit, Fit)> = directions.iter().map(|(f, s)| (self.fit(f), self.fit(s))).collect();
        let settings = self.settings.clone();
        let mut results: Vec<Option<Direction>> = (0..directions.len()).map(|_| None).collect();
        self.run_directions(&directions, |index, maps| {
            let (first_fit, second_fit) = &fits[index];
            let (_, second) = directions[index];
            let k2 = second_fit.intrinsics(&second.spec.intrinsics());
            let pose = pointmap::pose_from_point_maps(maps, &k2, &settings.pnp)?;
            let forward = index % 2 == 0;
            // View a's pixels are the first view's going forward, the second's coming back.
            let a_fit = if forward { first_fit } else { second_fit };
            let depth = depth_samples(maps, a_fit, forward, pose.as_ref(), settings.depth_samples);
            let known_focal = first_fit.intrinsics(&directions[index].0.spec.intrinsics()).fx;
            results[index] = Some(Direction {
                pose,
                confidence: maps.mean_confidence(),
                focal_ratio: pointmap::estimate_focal(maps).map(|f| f / known_focal),
                depth,
            });
            Ok(())
        })?;
        let mut estimates = Vec::with_capacity(pairs.len());
        let mut results = results.into_iter();
        for _ in pairs {
            let (Some(forward), Some(backward)) = (results.next().flatten(), results.next().flatten()) else {
                return Err(PairError::Model(format!(
                    "{}: a pair direction got no output",
                    self.name
                )));
            };
            let mut evidence = BTreeMap::new();
            evidence.insert("confidence_forward", forward.confidence);
            evidence.insert("confidence_backward", backward.confidence);
            // Ties go forward, so the same inputs always give the same answer.
            let keep_forward = forward.confidence >= backward.confidence || backward.pose.is_none();
            let kept = if keep_forward { forward } else { backward };
            evidence.insert("direction_kept_forward", if keep_forward { 1.0 } else { 0.0 });
            if let Some(f) = kept.focal_ratio {
                evidence.insert("focal_ratio", f);
            }
            let pose = kept.pose.map(|p| {
                evidence.insert("pnp_inliers", p.inliers as f64);
                evidence.insert("pnp_points", p.used as f64);
                // Going backward the pose is a's camera in b's frame: invert it.
                let (rotation, translation) = if keep_forward {
                    (p.rotation, p.translation)
                } else {
                    (p.rotation.inverse(), -(p.rotation.inverse() * p.translation))
                };
                let mut depths: Vec<f64> = kept.depth.iter().map(|s| s.depth).collect();
                let median_depth = crate::cv::median(&mut depths).unwrap_or(0.0);
                let baseline = translation.norm() > settings.min_baseline_share * median_depth;
                RelativePose {
                    rotation,
                    translation: baseline
                        .then_some(translation)
                        .filter(|t: &Vector3<f64>| t.norm() > 0.0),
                }
            });
            estimates.push(PairEstimate {
                pose,
                confidence: kept.confidence,
                threshold: settings.threshold,
                depth_samples: kept.depth,
                evidence,
            });
        }
        Ok(estimates)
    }

    fn clear_cache(&mut self) {
        self.features.clear();
    }
}
