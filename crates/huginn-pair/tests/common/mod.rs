//! Synthetic view pairs with their ground truth, and the error measures of the estimator
//! tests.
#![allow(dead_code)]

use huginn_core::ViewSpec;
use huginn_pair::View;
use huginn_synth::oracle::{Oracle, TruePair};
use huginn_synth::{SceneKind, SynthConfig, Truth};
use nalgebra::{Rotation3, Vector3};
use std::collections::HashMap;
use std::sync::Arc;

pub struct LabelledPair {
    pub a: View,
    pub b: View,
    pub truth: TruePair,
    pub label: String,
}

/// A scene's truth, sampled at `fps`, without any video.
pub fn scene(kind: SceneKind, seed: u64, seconds: f64, fps: u32) -> Truth {
    huginn_synth::describe(&SynthConfig {
        kind,
        seed,
        seconds,
        fps,
        width: 1024,
        ..SynthConfig::default()
    })
    .unwrap()
}

/// Renders (once) and returns view `spec` of frame `index`.
pub struct Views<'a> {
    truth: &'a Truth,
    rendered: HashMap<(u64, i64, i64), View>,
}

impl<'a> Views<'a> {
    pub fn new(truth: &'a Truth) -> Self {
        Self {
            truth,
            rendered: HashMap::new(),
        }
    }

    pub fn get(&mut self, index: u64, spec: ViewSpec) -> View {
        let key = (index, (spec.yaw_deg * 100.0) as i64, (spec.pitch_deg * 100.0) as i64);
        let truth = self.truth;
        self.rendered
            .entry(key)
            .or_insert_with(|| {
                let frame = &truth.frames[index as usize];
                View::new(index, spec, Arc::new(truth.render_view(frame, &spec))).unwrap()
            })
            .clone()
    }
}

/// Every view combination of the four headings between frames `i` and `i + gap`.
pub fn pairs(truth: &Truth, gaps: &[u64], size: u32, stride: u64) -> Vec<LabelledPair> {
    let mut views = Views::new(truth);
    let mut oracle = Oracle::new(truth);
    let mut out = Vec::new();
    let n = truth.frames.len() as u64;
    for i in (0..n).step_by(stride as usize) {
        for gap in gaps {
            let j = i + gap;
            if j >= n {
                continue;
            }
            for yaw_a in [0.0, 90.0, 180.0, 270.0] {
                for yaw_b in [0.0, 90.0, 180.0, 270.0] {
                    let (sa, sb) = (
                        ViewSpec::square(yaw_a, 0.0, 90.0, size),
                        ViewSpec::square(yaw_b, 0.0, 90.0, size),
                    );
                    let (fa, fb) = (&truth.frames[i as usize], &truth.frames[j as usize]);
                    // Overlap both ways: a close-up in a that b sees tiny from afar is "visible"
                    // in b, but no estimator can match it; the pair shares little of b's view.
                    let mut pair = oracle.pair(fa, &sa, fb, &sb);
                    pair.overlap = pair.overlap.min(oracle.pair(fb, &sb, fa, &sa).overlap);
                    out.push(LabelledPair {
                        truth: pair,
                        a: views.get(i, sa),
                        b: views.get(j, sb),
                        label: format!(
                            "{} seed {} frames {i}→{j} yaw {yaw_a}→{yaw_b}",
                            truth.config.kind.name(),
                            truth.config.seed
                        ),
                    });
                }
            }
        }
    }
    out
}

pub fn rotation_error_deg(estimate: &Rotation3<f64>, truth: &Rotation3<f64>) -> f64 {
    huginn_core::camera::rotation_angle_deg(&(estimate * truth.inverse()))
}

pub fn direction_error_deg(estimate: &Vector3<f64>, truth: &Vector3<f64>) -> f64 {
    estimate
        .normalize()
        .dot(&truth.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

pub fn median(mut values: Vec<f64>) -> f64 {
    assert!(!values.is_empty(), "median of nothing");
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}
