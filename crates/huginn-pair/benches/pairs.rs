//! Pair estimation throughput for 512×512 views with the no-weights estimator.
//!
//! `cargo bench -p huginn-pair --bench pairs`. Prints pairs per second three ways: cold
//! (both views' keypoints computed for the pair), warm (keypoints cached, as in the windowed
//! search where each view takes part in many pairs), and the share of the time that goes to
//! keypoints; then the window's pairs as one batch, as the miner hands them over (views and
//! pairs spread over the cores), against one pair at a time.

use huginn_core::ViewSpec;
use huginn_pair::sift::{SiftEstimator, SiftSettings};
use huginn_pair::{PairModel, View};
use huginn_synth::{SceneKind, SynthConfig};
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let truth = huginn_synth::describe(&SynthConfig {
        kind: SceneKind::Street,
        seed: 2,
        seconds: 8.0,
        fps: 1,
        ..SynthConfig::default()
    })
    .unwrap();
    // Eight frames × four headings, as the mining pipeline cuts them.
    let mut views = Vec::new();
    for frame in truth.frames.iter().take(8) {
        for yaw in [0.0, 90.0, 180.0, 270.0] {
            let spec = ViewSpec::square(yaw, 0.0, 90.0, 512);
            views.push(View::new(frame.index, spec, Arc::new(truth.render_view(frame, &spec))).unwrap());
        }
    }
    // Every view combination between frames up to three apart: the window's pairs.
    let mut pairs = Vec::new();
    for (i, a) in views.iter().enumerate() {
        for b in &views[i + 1..] {
            if b.key.source > a.key.source && b.key.source - a.key.source <= 3 {
                pairs.push((a, b));
            }
        }
    }
    let mut model = SiftEstimator::new(SiftSettings::default()).unwrap();

    let start = Instant::now();
    let mut overlapping = 0;
    for (a, b) in &pairs {
        model.clear_cache();
        overlapping += model.estimate(a, b).unwrap().overlapping() as usize;
    }
    let cold = pairs.len() as f64 / start.elapsed().as_secs_f64();

    model.clear_cache();
    let start = Instant::now();
    for v in &views {
        model.estimate(v, v).unwrap();
    }
    let keypoints_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    for (a, b) in &pairs {
        std::hint::black_box(model.estimate(a, b).unwrap());
    }
    let warm_s = start.elapsed().as_secs_f64();
    let warm = pairs.len() as f64 / warm_s;
    let window = pairs.len() as f64 / (keypoints_s + warm_s);
    // The same pairs as one batch, as the miner hands them over: views and pairs spread over
    // the cores.
    model.clear_cache();
    let start = Instant::now();
    std::hint::black_box(model.estimate_batch(&pairs).unwrap());
    let batched = pairs.len() as f64 / start.elapsed().as_secs_f64();

    println!(
        "pair estimation, 512×512 views, sift-magsac, {} pairs ({overlapping} overlapping), {} cores",
        pairs.len(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    );
    println!("  cold (keypoints per pair):     {cold:8.1} pairs/s");
    println!("  warm (keypoints cached):       {warm:8.1} pairs/s");
    println!(
        "  window (each view once):       {window:8.1} pairs/s  ({:.0}% of the time on keypoints)",
        100.0 * keypoints_s / (keypoints_s + warm_s)
    );
    println!(
        "  window, one batch:             {batched:8.1} pairs/s  ({:.2}× the window one pair at a time)",
        batched / window
    );
}
