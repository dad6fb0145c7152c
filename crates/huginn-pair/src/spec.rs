//! Model specifications as users write them (`--model`, `--depth`, config files):
//!
//! * `sift`: the estimator that needs no weights (the default).
//! * `dust3r:MODEL.onnx`: a single-graph Dust3R export; `dust3r:ENCODER.onnx,DECODER.onnx`:
//!   a split export.
//! * `depth-anything:MODEL.onnx`: a Depth Anything V2 metric export.

use crate::depth::DepthAnything;
use crate::dust3r::{Dust3r, Dust3rSettings};
use crate::model::{DepthModel, PairError, PairModel};
use crate::onnx::Device;
use crate::sift::{SiftEstimator, SiftSettings};
use std::path::PathBuf;

const PAIR_FORMS: &str = "sift, dust3r:MODEL.onnx or dust3r:ENCODER.onnx,DECODER.onnx";

pub fn load_pair_model(spec: &str, device: Device) -> Result<Box<dyn PairModel>, PairError> {
    match spec.split_once(':') {
        None if spec == "sift" => Ok(Box::new(SiftEstimator::new(SiftSettings::default())?)),
        Some(("dust3r", files)) if !files.is_empty() => {
            let paths: Vec<PathBuf> = files.split(',').map(PathBuf::from).collect();
            Ok(Box::new(Dust3r::load(&paths, device, Dust3rSettings::default())?))
        }
        _ => Err(PairError::BadInput(format!(
            "pair model {spec:?}: expected {PAIR_FORMS}"
        ))),
    }
}

pub fn load_depth_model(spec: &str, device: Device) -> Result<Box<dyn DepthModel>, PairError> {
    match spec.split_once(':') {
        Some(("depth-anything", file)) if !file.is_empty() => Ok(Box::new(DepthAnything::load(file.as_ref(), device)?)),
        _ => Err(PairError::BadInput(format!(
            "depth model {spec:?}: expected depth-anything:MODEL.onnx"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_or_say_what_was_expected() {
        assert!(load_pair_model("sift", Device::Cpu).unwrap().name().starts_with("sift"));
        for bad in ["", "orb", "dust3r:", "sift:x"] {
            let Err(e) = load_pair_model(bad, Device::Cpu) else {
                panic!("{bad:?} loaded")
            };
            assert!(e.to_string().contains(PAIR_FORMS), "{e}");
        }
        let Err(e) = load_depth_model("midas:x.onnx", Device::Cpu) else {
            panic!()
        };
        assert!(e.to_string().contains("\"midas:x.onnx\""), "{e}");
    }
}
