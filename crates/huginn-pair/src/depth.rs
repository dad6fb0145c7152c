//! Depth Anything V2 (metric) through ONNX Runtime: `image [1,3,H,W]` float32 (RGB/255,
//! ImageNet mean and std, sides multiples of 14; 518×518 in the common export) → `depth
//! [1,H,W]` in metres.
//!
//! Relative Depth Anything models output disparity, not metres, and must never be used for
//! scale. Huginn refuses a model it can tell is relative: an output named like disparity or
//! inverse depth, or metadata that says so (`depth_type`/`type` of `relative`, `disparity`
//! or `affine`, or `metric` = `false`). A relative export with the metric signature and no
//! such marks cannot be told apart; the docs say to use the metric checkpoints.

use crate::model::{DepthMap, DepthModel, PairError, View};
use crate::onnx::{self, Device, Signature, check_port, fixed_dim};
use crate::prep::Fit;
use ort::session::Session;
use ort::value::{Tensor, TensorElementType};
use std::path::Path;

const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];

pub struct DepthAnything {
    session: Session,
    output: String,
    width: u32,
    height: u32,
    name: String,
}

fn refusal(path: &Path, why: String) -> PairError {
    PairError::Signature {
        path: path.display().to_string(),
        problem: format!(
            "{why}: a relative-depth model gives disparity, not metres, and cannot set a metric scale; \
             use a Depth Anything V2 metric checkpoint (indoor or outdoor)"
        ),
    }
}

impl DepthAnything {
    pub fn load(path: &Path, device: Device) -> Result<Self, PairError> {
        let session = onnx::open_session(path, device)?;
        let signature = Signature::of(&session);
        let expected =
            "expected Depth Anything V2 metric: image f32 [1,3,H,W] (H, W multiples of 14) → depth f32 [1,H,W]";
        let bad = |extra: String| PairError::Signature {
            path: path.display().to_string(),
            problem: format!("{signature}; {extra}{expected}"),
        };
        if signature.inputs.len() != 1 || signature.outputs.len() != 1 {
            return Err(bad("one input and one output needed; ".into()));
        }
        let output = signature.outputs[0].name.clone();
        let lowered = output.to_lowercase();
        if ["disp", "inverse", "relative", "inv_depth"]
            .iter()
            .any(|w| lowered.contains(w))
        {
            return Err(refusal(path, format!("its output is named {output:?}")));
        }
        if let Ok(metadata) = session.metadata() {
            for key in ["depth_type", "type", "metric", "depth"] {
                if let Some(value) = metadata.custom(key) {
                    let v = value.to_lowercase();
                    let relative = ["relative", "disparity", "affine", "inverse"]
                        .iter()
                        .any(|w| v.contains(w))
                        || (key == "metric" && (v == "false" || v == "0" || v == "no"));
                    if relative {
                        return Err(refusal(path, format!("its metadata says {key} = {value:?}")));
                    }
                }
            }
        }
        let input = &signature.inputs[0];
        check_port(path, input, TensorElementType::Float32, &[-1, 3, -1, -1])?;
        let (width, height) = (fixed_dim(input, 3).unwrap_or(518), fixed_dim(input, 2).unwrap_or(518));
        if width % 14 != 0 || height % 14 != 0 {
            return Err(bad(format!("input size {width}×{height} is not a multiple of 14; ")));
        }
        let out = &signature.outputs[0];
        let out_ok = (out.shape.len() == 3 || (out.shape.len() == 4 && out.shape[1] == 1))
            && out.element == Some(TensorElementType::Float32);
        if !out_ok {
            return Err(bad(format!("output {out} has the wrong shape; ")));
        }
        let input_name = input.name.clone();
        if input_name != "image" {
            tracing::debug!(input = %input_name, "depth model input is not named image; using it anyway");
        }
        Ok(Self {
            session,
            output,
            width,
            height,
            name: format!("depth-anything:{}", path.display()),
        })
    }
}

impl DepthModel for DepthAnything {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn depth(&mut self, view: &View) -> Result<DepthMap, PairError> {
        let fit = Fit::new(view.spec.width, view.spec.height, self.width, self.height);
        let planar = fit.planar(&view.image, |c, v| (v - MEAN[c]) / STD[c]);
        let (w, h) = (self.width as usize, self.height as usize);
        let input_name = self.session.inputs()[0].name().to_string();
        let outputs = self
            .session
            .run(ort::inputs![input_name => Tensor::from_array(([1, 3, h, w], planar))?])?;
        let (_, depth) = outputs[self.output.as_str()].try_extract_tensor::<f32>()?;
        if depth.len() != w * h {
            return Err(PairError::Model(format!(
                "{}: {} depth values for a {w}×{h} input",
                self.name,
                depth.len()
            )));
        }
        let model = DepthMap {
            width: self.width,
            height: self.height,
            metres: depth.to_vec(),
        };
        // Back to the view's pixels; outside the model's crop there is no depth.
        let metres = (0..view.spec.height)
            .flat_map(|v| (0..view.spec.width).map(move |u| (u, v)))
            .map(|(u, v)| {
                let (j, i) = fit.to_model(u as f64, v as f64);
                // Border pixels of the view lie up to half a model pixel outside its centres.
                let (wm, hm) = (w as f64 - 1.0, h as f64 - 1.0);
                let inside = (-0.5..=wm + 0.5).contains(&j) && (-0.5..=hm + 0.5).contains(&i);
                inside
                    .then(|| model.at(j.clamp(0.0, wm), i.clamp(0.0, hm)))
                    .flatten()
                    .map(|d| d as f32)
                    .unwrap_or(f32::NAN)
            })
            .collect();
        Ok(DepthMap {
            width: view.spec.width,
            height: view.spec.height,
            metres,
        })
    }
}
