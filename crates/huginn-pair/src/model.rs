//! The interfaces every pair model and depth model implements, and what they return.

use huginn_core::ViewSpec;
use huginn_core::scale::DepthSample;
use image::RgbImage;
use nalgebra::{Rotation3, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Identifies a view for the per-view caches: the panorama it was cut from (a frame index, or
/// any number the caller keeps unique per panorama) and the exact view specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ViewKey {
    pub source: u64,
    spec_bits: [u64; 6],
}

impl ViewKey {
    pub fn new(source: u64, spec: &ViewSpec) -> Self {
        Self {
            source,
            spec_bits: spec.bits(),
        }
    }
}

/// A perspective view: its pixels, how it was cut (which gives the intrinsics and where the
/// camera looks in its panorama) and its cache key.
#[derive(Debug, Clone)]
pub struct View {
    pub key: ViewKey,
    pub spec: ViewSpec,
    pub image: Arc<RgbImage>,
}

impl View {
    /// Checks that the image has the size the spec says.
    pub fn new(source: u64, spec: ViewSpec, image: Arc<RgbImage>) -> Result<Self, PairError> {
        if image.dimensions() != (spec.width, spec.height) {
            return Err(PairError::BadInput(format!(
                "view of source {source} is {}×{} but its spec says {}×{}",
                image.width(),
                image.height(),
                spec.width,
                spec.height
            )));
        }
        Ok(Self {
            key: ViewKey::new(source, &spec),
            spec,
            image,
        })
    }
}

/// The relative pose of the second view's camera with respect to the first's, in OpenCV's
/// convention: a point `x_a` in camera a's frame (x right, y down, z forward) is
/// `x_b = R·x_a + t` in camera b's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelativePose {
    /// `R_b_from_a`.
    pub rotation: Rotation3<f64>,
    /// In the unit of the estimate's depth samples (unknown until a scale is fitted);
    /// `None` when the views were taken from the same place (a pure rotation), where a
    /// direction would be meaningless.
    pub translation: Option<Vector3<f64>>,
}

/// What a pair model says about two views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairEstimate {
    /// `None` when the model could not relate the views at all (for example too few matches).
    pub pose: Option<RelativePose>,
    /// μ, on the model's own scale (see [`PairModel::threshold`]).
    pub confidence: f64,
    /// τ: the views overlap when `confidence ≥ threshold`.
    pub threshold: f64,
    /// Depths in the first view, in the translation's unit, for the metric scale fit.
    #[serde(skip)]
    pub depth_samples: Vec<DepthSample>,
    /// Model-specific figures behind the estimate (matches, inliers, parallax, …).
    pub evidence: BTreeMap<&'static str, f64>,
}

impl PairEstimate {
    /// Whether the model places both views in one geometry: μ ≥ τ and a pose exists.
    pub fn overlapping(&self) -> bool {
        self.pose.is_some() && self.confidence >= self.threshold
    }
}

/// Metric depth of one view, row-major, metres (`NaN` where the model gives none).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

impl DepthMap {
    /// Bilinear depth at pixel centre `(u, v)`, `None` outside or where a tap is missing.
    pub fn at(&self, u: f64, v: f64) -> Option<f64> {
        if !(u >= 0.0 && v >= 0.0 && u <= (self.width - 1) as f64 && v <= (self.height - 1) as f64) {
            return None;
        }
        let (x0, y0) = (u.floor() as u32, v.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (u - x0 as f64, v - y0 as f64);
        let taps = [
            (x0, y0, (1.0 - fx) * (1.0 - fy)),
            (x1, y0, fx * (1.0 - fy)),
            (x0, y1, (1.0 - fx) * fy),
            (x1, y1, fx * fy),
        ];
        // Taps with no weight do not count, so a missing neighbour only matters when used.
        let value: f64 = taps
            .iter()
            .filter(|(_, _, w)| *w > 0.0)
            .map(|(x, y, w)| w * self.metres[(*y * self.width + *x) as usize] as f64)
            .sum();
        (value.is_finite() && value > 0.0).then_some(value)
    }
}

/// A model that relates two perspective views.
///
/// Implementations cache the work they do per view (keypoints, encoder features) under the
/// view's [`ViewKey`], so a view that appears in many pairs is processed once; call
/// [`PairModel::clear_cache`] between videos.
pub trait PairModel: Send {
    /// Names the model and its settings, e.g. `sift-magsac` or `dust3r:model.onnx`; stored
    /// with every pair it produces.
    fn name(&self) -> String;
    /// The model's default τ on its own confidence scale.
    fn threshold(&self) -> f64;
    /// Estimates every pair of the batch; the result has one entry per pair, in order.
    fn estimate_batch(&mut self, pairs: &[(&View, &View)]) -> Result<Vec<PairEstimate>, PairError>;
    /// Drops the per-view caches.
    fn clear_cache(&mut self);

    /// One pair.
    fn estimate(&mut self, a: &View, b: &View) -> Result<PairEstimate, PairError> {
        let mut all = self.estimate_batch(&[(a, b)])?;
        all.pop()
            .ok_or_else(|| PairError::Model("the model returned no estimate for a batch of one".into()))
    }
}

/// A monocular model that gives metric depth.
pub trait DepthModel: Send {
    fn name(&self) -> String;
    fn depth(&mut self, view: &View) -> Result<DepthMap, PairError>;
}

#[derive(Debug, thiserror::Error)]
pub enum PairError {
    /// The views or settings given to a model are unusable.
    #[error("{0}")]
    BadInput(String),
    /// A model file does not have a signature Huginn knows.
    #[error("{path}: {problem}")]
    Signature { path: String, problem: String },
    /// Loading or running a model failed.
    #[error("{0}")]
    Model(String),
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("ONNX Runtime: {0}")]
    Onnx(String),
}

impl From<ort::Error> for PairError {
    fn from(e: ort::Error) -> Self {
        PairError::Onnx(e.to_string())
    }
}

/// A small bounded cache of per-view work, evicting the oldest entry first. Mining visits
/// views in frame order, so the oldest view is the one least likely to come back.
#[derive(Debug)]
pub(crate) struct ViewCache<T> {
    capacity: usize,
    entries: std::collections::HashMap<ViewKey, Arc<T>>,
    order: std::collections::VecDeque<ViewKey>,
}

impl<T> ViewCache<T> {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(2),
            entries: Default::default(),
            order: Default::default(),
        }
    }

    pub(crate) fn get(&self, key: &ViewKey) -> Option<Arc<T>> {
        self.entries.get(key).cloned()
    }

    pub(crate) fn insert(&mut self, key: ViewKey, value: Arc<T>) {
        if self.entries.insert(key, value).is_none() {
            self.order.push_back(key);
        }
        while self.order.len() > self.capacity {
            if let Some(old) = self.order.pop_front() {
                self.entries.remove(&old);
            }
        }
    }

    pub(crate) fn clear(&mut self) {
        self.entries.clear();
        self.order.clear();
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cache_evicts_the_oldest_view() {
        let mut cache = ViewCache::new(2);
        let keys: Vec<ViewKey> = (0..3)
            .map(|i| ViewKey::new(i, &ViewSpec::square(0.0, 0.0, 90.0, 8)))
            .collect();
        for (i, k) in keys.iter().enumerate() {
            cache.insert(*k, Arc::new(i));
        }
        assert_eq!(cache.len(), 2);
        assert!(cache.get(&keys[0]).is_none());
        assert_eq!(*cache.get(&keys[2]).unwrap(), 2);
    }

    #[test]
    fn depth_map_interpolates_and_refuses_outside() {
        let map = DepthMap {
            width: 2,
            height: 2,
            metres: vec![1.0, 3.0, 1.0, f32::NAN],
        };
        assert_eq!(map.at(0.5, 0.0), Some(2.0));
        assert_eq!(map.at(1.0, 1.0), None);
        assert_eq!(map.at(-0.1, 0.0), None);
    }

    #[test]
    fn view_size_must_match_its_spec() {
        let err = View::new(7, ViewSpec::square(0.0, 0.0, 90.0, 8), Arc::new(RgbImage::new(8, 9))).unwrap_err();
        assert!(err.to_string().contains("source 7 is 8×9"), "{err}");
    }
}
