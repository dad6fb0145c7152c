//! Pair models: what two perspective views have in common.
//!
//! Every model implements [`PairModel`]: given pairs of [`View`]s it returns, per pair, the
//! relative pose (`x_b = R·x_a + t`, OpenCV's convention, `t` up to scale), a confidence μ
//! on the model's own scale with its default threshold τ, and depth samples in the first view
//! for the metric scale fit ([`huginn_core::scale`]).
//!
//! * [`sift::SiftEstimator`]: needs no weights; the default, and what CI measures.
//! * [`dust3r::Dust3r`]: Dust3R through ONNX Runtime, either public ONNX signature.
//! * [`depth::DepthAnything`]: Depth Anything V2 metric depth, a [`DepthModel`].
//! * [`spec`]: parsing `--model` / `--depth` specifications into loaded models.
//! * [`matching`]: mutual ratio-test matching of SIFT descriptors, from one matrix product.

mod cv;
pub mod depth;
pub mod dust3r;
pub mod matching;
pub mod model;
pub mod onnx;
pub mod pointmap;
pub mod prep;
pub mod scale;
pub mod sift;
pub mod spec;

pub use model::{DepthMap, DepthModel, PairError, PairEstimate, PairModel, RelativePose, View, ViewKey};
