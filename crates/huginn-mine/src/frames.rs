//! The sampled frames of one video while it is mined: the panoramas of the current window in
//! memory, every older one spilled to a temporary directory (only when propagation may need
//! it again), and the views cut from them on demand. Memory is bounded by the window, not by
//! the video's length.

use crate::MineError;
use huginn_core::{ProjectionMap, ViewSpec, render_view};
use huginn_pair::View;
use image::RgbImage;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;

pub struct Frames {
    keep_in_memory: usize,
    spill: Option<tempfile::TempDir>,
    recent: VecDeque<(usize, Arc<RgbImage>)>,
    /// Projection maps by view spec (they depend only on the spec and the panorama size).
    maps: HashMap<[u64; 6], Arc<ProjectionMap>>,
    views: HashMap<huginn_pair::ViewKey, View>,
    view_order: VecDeque<huginn_pair::ViewKey>,
    view_capacity: usize,
}

impl Frames {
    /// `window`: how many recent panoramas stay in memory; `spill`: keep older ones on disk.
    pub fn new(window: usize, views_per_frame: usize, spill: bool) -> Result<Self, MineError> {
        let spill = if spill {
            Some(
                tempfile::Builder::new()
                    .prefix("huginn-frames-")
                    .tempdir()
                    .map_err(|e| MineError::Io {
                        what: "creating a spill directory for frames".into(),
                        error: e,
                    })?,
            )
        } else {
            None
        };
        Ok(Self {
            keep_in_memory: window.max(2),
            spill,
            recent: VecDeque::new(),
            maps: HashMap::new(),
            views: HashMap::new(),
            view_order: VecDeque::new(),
            view_capacity: (window + 2) * views_per_frame * 2,
        })
    }

    fn spill_path(&self, k: usize) -> Option<std::path::PathBuf> {
        self.spill.as_ref().map(|d| d.path().join(format!("{k:07}.png")))
    }

    /// Adds sampled frame `k` (numbered from 0 in sampling order).
    pub fn push(&mut self, k: usize, pano: RgbImage) -> Result<(), MineError> {
        let pano = Arc::new(pano);
        if let Some(path) = self.spill_path(k) {
            // PNG: lossless, so a propagated pair sees the same pixels as a windowed one.
            pano.save_with_format(&path, image::ImageFormat::Png)
                .map_err(|e| MineError::Io {
                    what: format!("spilling frame {k} to {}", path.display()),
                    error: std::io::Error::other(e),
                })?;
        }
        self.recent.push_back((k, pano));
        while self.recent.len() > self.keep_in_memory {
            self.recent.pop_front();
        }
        Ok(())
    }

    fn panorama(&self, k: usize) -> Result<Arc<RgbImage>, MineError> {
        if let Some((_, p)) = self.recent.iter().find(|(i, _)| *i == k) {
            return Ok(p.clone());
        }
        let path = self
            .spill_path(k)
            .ok_or_else(|| MineError::Internal(format!("frame {k} left the window and was not kept")))?;
        let image = image::open(&path).map_err(|e| MineError::Io {
            what: format!("reading spilled frame {}", path.display()),
            error: std::io::Error::other(e),
        })?;
        Ok(Arc::new(image.to_rgb8()))
    }

    /// View `spec` of sampled frame `k`, cut once and cached while it is likely to be reused.
    pub fn view(&mut self, k: usize, spec: &ViewSpec) -> Result<View, MineError> {
        let key = huginn_pair::ViewKey::new(k as u64, spec);
        if let Some(v) = self.views.get(&key) {
            return Ok(v.clone());
        }
        let pano = self.panorama(k)?;
        let bits = spec.bits();
        let map = match self.maps.get(&bits) {
            Some(m) if m.panorama_size() == pano.dimensions() => m.clone(),
            _ => {
                let m = Arc::new(
                    ProjectionMap::new(*spec, pano.width(), pano.height())
                        .map_err(|e| MineError::Internal(format!("view {spec:?}: {e}")))?,
                );
                // Refinement makes many one-off specs: keep the map cache small.
                if self.maps.len() > 64 {
                    self.maps.clear();
                }
                self.maps.insert(bits, m.clone());
                m
            }
        };
        let view = View::new(k as u64, *spec, Arc::new(render_view(&pano, &map)))
            .map_err(|e| MineError::Internal(e.to_string()))?;
        self.views.insert(key, view.clone());
        self.view_order.push_back(key);
        while self.view_order.len() > self.view_capacity {
            if let Some(old) = self.view_order.pop_front() {
                self.views.remove(&old);
            }
        }
        Ok(view)
    }
}
