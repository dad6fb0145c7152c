//! Recall and precision of the default pipeline (the goal test's settings) on 7-s synthetic
//! scenes, scene by scene and pooled: how the prefilter's settings were calibrated.
//!
//! ```text
//! cargo run --release --example recall -- street:3 room:3 loop:3 street:5 room:5 loop:5 \
//!     street:7 room:7 loop:7 [--min-predicted-overlap 0.3] [--coarse-threshold 6] [--most-calls 8]
//! ```

use huginn_mine::eval::evaluate;
use huginn_mine::{MineConfig, Miner};
use huginn_store::StoredPair;
use huginn_synth::{SceneKind, SynthConfig};

fn main() -> Result<(), String> {
    let mut config = MineConfig {
        refine: huginn_mine::config::RefineConfig {
            max_calls: 2,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let mut scenes = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| -> Result<f64, String> {
            let v = args.next().ok_or(format!("{name} needs a value"))?;
            v.parse().map_err(|e| format!("{name} {v}: {e}"))
        };
        match arg.as_str() {
            "--min-predicted-overlap" => config.prefilter.min_predicted_overlap = value(&arg)?,
            "--coarse-threshold" => config.prefilter.coarse_threshold = value(&arg)?,
            "--most-calls" => config.prefilter.most_calls_per_frame_pair = value(&arg)? as usize,
            scene => {
                let (kind, seed) = scene.split_once(':').ok_or(format!("{scene}: expected KIND:SEED"))?;
                let kind: SceneKind = kind.parse().map_err(|e| format!("{scene}: {e}"))?;
                let seed: u64 = seed.parse().map_err(|e| format!("{scene}: seed: {e}"))?;
                scenes.push((scene.to_owned(), kind, seed));
            }
        }
    }
    config.validate().map_err(|e| e.to_string())?;
    let (mut found, mut truly, mut correct, mut stored, mut calls) = (0, 0, 0, 0, 0);
    for (name, kind, seed) in scenes {
        let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
        let synth = SynthConfig {
            kind,
            seed,
            seconds: 7.0,
            fps: 2,
            width: 2048,
            ..SynthConfig::default()
        };
        let truth = huginn_synth::synthesize(&synth, dir.path(), |_, _| {}).map_err(|e| e.to_string())?;
        let model = huginn_pair::spec::load_pair_model(&config.model, huginn_pair::onnx::Device::Cpu)
            .map_err(|e| e.to_string())?;
        let mut miner = Miner::with_models(config.clone(), model, None);
        let mined = miner
            .mine(&dir.path().join("video.mp4"), |_| {})
            .map_err(|e| e.to_string())?;
        let pairs: Vec<StoredPair> = mined.pairs.iter().map(StoredPair::from).collect();
        let times: Vec<f64> = mined.frames.iter().map(|f| f.time_s).collect();
        let r = evaluate(&truth, &config, &times, &pairs, Some(mined.summary.model_calls as f64));
        println!(
            "{name}: recall {:.3} ({} of {}), precision {:.3}, window calls {}",
            r.true_pairs_found as f64 / r.true_pairs.max(1) as f64,
            r.true_pairs_found,
            r.true_pairs,
            r.correct_pairs as f64 / r.stored_pairs.max(1) as f64,
            mined.summary.window_calls
        );
        (found, truly) = (found + r.true_pairs_found, truly + r.true_pairs);
        (correct, stored) = (correct + r.correct_pairs, stored + r.stored_pairs);
        calls += mined.summary.window_calls;
    }
    println!(
        "pooled: recall {:.3} ({found} of {truly}), precision {:.3}, window calls {calls}",
        found as f64 / truly.max(1) as f64,
        correct as f64 / stored.max(1) as f64
    );
    Ok(())
}
