//! Mining throughput with the no-weights estimator, and the prefilter against exhaustive mode.
//!
//! `cargo bench -p huginn-mine --bench mine [-- SECONDS]` synthesises a street walk (default
//! 30 s, 2048×1024), mines it at 1 fps with the defaults and in exhaustive mode (refinement
//! and propagation off for the comparison), and prints video-seconds mined per wall-second,
//! the prefilter's share of the model calls and how many of exhaustive mode's pairs it keeps,
//! and the process's peak resident memory.

use huginn_mine::config::{PropagationConfig, RefineConfig};
use huginn_mine::{MineConfig, Mined, Miner, SearchMode};
use huginn_synth::{SceneKind, SynthConfig};
use std::collections::BTreeSet;
use std::time::Instant;

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .map(|l| l.split_whitespace().nth(1).unwrap_or("0").parse::<f64>().unwrap_or(0.0))
        })
        .unwrap_or(0.0)
        / 1024.0
}

fn run(video: &std::path::Path, config: MineConfig) -> (Mined, f64) {
    let mut miner = Miner::new(config).unwrap();
    let start = Instant::now();
    let mined = miner.mine(video, |_| {}).unwrap();
    (mined, start.elapsed().as_secs_f64())
}

fn main() {
    let seconds: f64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(30.0);
    let dir = tempfile::tempdir().unwrap();
    let start = Instant::now();
    huginn_synth::synthesize(
        &SynthConfig {
            kind: SceneKind::Street,
            seed: 9,
            seconds,
            fps: 2,
            width: 2048,
            ..SynthConfig::default()
        },
        dir.path(),
        |_, _| {},
    )
    .unwrap();
    eprintln!("synthesised {seconds} s in {:.1} s", start.elapsed().as_secs_f64());
    let video = dir.path().join("video.mp4");

    let (full, full_s) = run(&video, MineConfig::default());
    println!("mining {seconds} s of 2048×1024 street video at 1 fps, sift, 512×512 views, 2 cores");
    let s = &full.summary;
    println!(
        "  defaults (prefilter, refinement, propagation): {:.3} video-s per wall-s ({full_s:.1} s), {} calls, {} pairs kept, {:.2} calls per kept pair",
        seconds / full_s,
        s.model_calls,
        s.kept,
        s.model_calls as f64 / s.kept.max(1) as f64
    );
    let bare = MineConfig {
        refine: RefineConfig {
            enabled: false,
            ..Default::default()
        },
        propagation: PropagationConfig {
            enabled: false,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let (prefilter, prefilter_s) = run(&video, bare.clone());
    let (exhaustive, exhaustive_s) = run(
        &video,
        MineConfig {
            search: SearchMode::Exhaustive,
            ..bare
        },
    );
    let edges = |m: &Mined| m.pairs.iter().map(|p| (p.frame_a, p.frame_b)).collect::<BTreeSet<_>>();
    let keys = |m: &Mined| {
        m.pairs
            .iter()
            .map(|p| (p.frame_a, p.frame_b, p.view_a, p.view_b))
            .collect::<BTreeSet<_>>()
    };
    let kept_frames =
        edges(&exhaustive).intersection(&edges(&prefilter)).count() as f64 / edges(&exhaustive).len().max(1) as f64;
    let kept_views =
        keys(&exhaustive).intersection(&keys(&prefilter)).count() as f64 / keys(&exhaustive).len().max(1) as f64;
    println!(
        "  prefilter vs exhaustive (window only): {:.3} of the calls ({} vs {}), {:.3}× the speed; keeps {:.3} of exhaustive's frame pairs and {:.3} of its view pairs",
        prefilter.summary.model_calls as f64 / exhaustive.summary.model_calls as f64,
        prefilter.summary.model_calls,
        exhaustive.summary.model_calls,
        exhaustive_s / prefilter_s,
        kept_frames,
        kept_views
    );
    println!("  peak resident memory: {:.0} MiB", peak_rss_mib());
}
