//! Mining throughput with the no-weights estimator, and the prefilter against exhaustive mode.
//!
//! `cargo bench -p huginn-mine --bench mine [-- SECONDS] [--compare-only]` synthesises a
//! street walk (default 20 s, 2048×1024) and mines it at 1 fps with the defaults, printing
//! video-seconds mined per wall-second; then, on a street, a room and a loop of the same
//! length, mines in exhaustive mode and with the prefilter (its coarse pass, and by heading
//! alone), with refinement and propagation off so only the choice of combinations differs,
//! and prints each prefilter's share of exhaustive mode's model calls, how many of exhaustive
//! mode's view pairs and frame pairs it keeps, and the recall of each against the truth.

use huginn_core::search::Candidate;
use huginn_mine::config::{PrefilterConfig, PropagationConfig, RefineConfig};
use huginn_mine::eval::{correct_view_pairs, evaluate};
use huginn_mine::{MineConfig, Mined, Miner, SearchMode};
use huginn_store::StoredPair;
use huginn_synth::{SceneKind, SynthConfig, Truth};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::Instant;

fn peak_rss_mib() -> f64 {
    huginn_tests::peak_rss_mib(std::process::id())
}

fn run(video: &Path, config: &MineConfig) -> (Mined, f64) {
    let mut miner = Miner::new(config.clone()).unwrap();
    let start = Instant::now();
    let mined = miner.mine(video, |_| {}).unwrap();
    (mined, start.elapsed().as_secs_f64())
}

fn synth(dir: &Path, kind: SceneKind, seed: u64, seconds: f64) -> Truth {
    huginn_synth::synthesize(
        &SynthConfig {
            kind,
            seed,
            seconds,
            fps: 2,
            width: 2048,
            ..SynthConfig::default()
        },
        dir,
        |_, _| {},
    )
    .unwrap()
}

fn recall(truth: &Truth, config: &MineConfig, mined: &Mined) -> f64 {
    let stored: Vec<StoredPair> = mined.pairs.iter().map(StoredPair::from).collect();
    let times: Vec<f64> = mined.frames.iter().map(|f| f.time_s).collect();
    evaluate(truth, config, &times, &stored, None).recall
}

fn main() {
    huginn_mine::keep_freed_memory();
    let seconds: f64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(20.0);
    let compare_only = std::env::args().any(|a| a == "--compare-only");
    println!("mining {seconds}-s synthetic videos (2048×1024) at 1 fps, sift, 512×512 views, 2 cores");
    if !compare_only {
        let dir = tempfile::tempdir().unwrap();
        synth(dir.path(), SceneKind::Street, 9, seconds);
        let (full, full_s) = run(&dir.path().join("video.mp4"), &MineConfig::default());
        let s = &full.summary;
        println!(
            "  street, defaults (prefilter, refinement, propagation): {:.3} video-s per wall-s ({full_s:.1} s); {s}; {:.2} calls per kept pair",
            seconds / full_s,
            s.model_calls as f64 / s.kept.max(1) as f64
        );
    }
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
    let exhaustive_config = MineConfig {
        search: SearchMode::Exhaustive,
        ..bare.clone()
    };
    let heading_config = MineConfig {
        prefilter: PrefilterConfig {
            coarse: false,
            ..Default::default()
        },
        ..bare.clone()
    };
    let edges = |m: &Mined| m.pairs.iter().map(|p| (p.frame_a, p.frame_b)).collect::<BTreeSet<_>>();
    let keys = |m: &Mined| {
        m.pairs
            .iter()
            .map(|p| (p.frame_a, p.frame_b, p.view_a, p.view_b))
            .collect::<BTreeSet<_>>()
    };
    let (mut all_calls, mut all_kept, mut all_correct) = ([0usize; 3], [0usize; 3], [0usize; 3]);
    for (kind, seed) in [(SceneKind::Street, 9), (SceneKind::Room, 4), (SceneKind::Loop, 4)] {
        let dir = tempfile::tempdir().unwrap();
        let truth = synth(dir.path(), kind, seed, seconds);
        let video = dir.path().join("video.mp4");
        let (exhaustive, exhaustive_s) = run(&video, &exhaustive_config);
        // Exhaustive mode's own mistakes (views that truly share under 10%) are no loss when
        // a prefilter skips them, so its correct pairs are counted apart.
        let correct = correct_view_pairs(&truth, &exhaustive);
        println!(
            "  {}: exhaustive {} calls, {} view pairs ({} correct) on {} frame pairs, recall {:.3} ({exhaustive_s:.0} s)",
            kind.name(),
            exhaustive.summary.model_calls,
            exhaustive.pairs.len(),
            correct.len(),
            edges(&exhaustive).len(),
            recall(&truth, &exhaustive_config, &exhaustive)
        );
        // The most any prefilter could keep under the same budget: with each frame pair's
        // overlapping combinations known in advance, spent from the same call bank.
        let budget = MineConfig::default();
        let mut bank = huginn_core::search::CallBank::new(
            budget.prefilter_keep,
            budget.prefilter.most_calls_per_frame_pair,
            budget.prefilter.carry_calls,
        );
        let mut per_frame_pair = std::collections::BTreeMap::new();
        for p in &exhaustive.pairs {
            *per_frame_pair.entry((p.frame_a, p.frame_b)).or_insert(0usize) += 1;
        }
        let frame_index: Vec<u32> = exhaustive.frames.iter().map(|f| f.index).collect();
        let mut best_possible = 0;
        for u in 0..frame_index.len() {
            // Each frame pair's kept combinations as equally sure candidates, shared as the
            // miner shares a batch's calls.
            let batch: Vec<Vec<Candidate>> = huginn_core::search::pairs_ending_at(u, budget.window)
                .map(|(t, u)| {
                    let n = per_frame_pair
                        .get(&(frame_index[t], frame_index[u]))
                        .copied()
                        .unwrap_or(0);
                    vec![
                        Candidate {
                            combination: (0, 0),
                            predicted_to_overlap: true,
                            matches: 1.0,
                        };
                        n
                    ]
                })
                .collect();
            let allowed = bank.open_batch(batch.len());
            let take: usize = huginn_core::search::share_calls(&batch, allowed, bank.most_per_frame_pair())
                .iter()
                .sum();
            bank.spend(take);
            best_possible += take;
        }
        println!(
            "    best possible under the prefilter's budget (overlaps known in advance): {:.3} of exhaustive's view pairs",
            best_possible as f64 / exhaustive.pairs.len().max(1) as f64
        );
        all_calls[0] += exhaustive.summary.model_calls;
        all_kept[0] += exhaustive.pairs.len();
        all_correct[0] += correct.len();
        for (k, (name, config)) in [("coarse pass", &bare), ("heading only", &heading_config)]
            .into_iter()
            .enumerate()
        {
            let (mined, mined_s) = run(&video, config);
            let kept = keys(&exhaustive).intersection(&keys(&mined)).count();
            let kept_correct = correct.intersection(&keys(&mined)).count();
            all_calls[k + 1] += mined.summary.model_calls;
            all_kept[k + 1] += kept;
            all_correct[k + 1] += kept_correct;
            println!(
                "    prefilter, {name}: {:.3} of the calls ({}), {:.2}× the speed; keeps {:.3} of exhaustive's view pairs ({kept}), {:.3} of its correct ones and {:.3} of its frame pairs; recall {:.3}",
                mined.summary.model_calls as f64 / exhaustive.summary.model_calls as f64,
                mined.summary.model_calls,
                exhaustive_s / mined_s,
                kept as f64 / exhaustive.pairs.len().max(1) as f64,
                kept_correct as f64 / correct.len().max(1) as f64,
                edges(&exhaustive).intersection(&edges(&mined)).count() as f64 / edges(&exhaustive).len().max(1) as f64,
                recall(&truth, config, &mined)
            );
        }
    }
    for (k, name) in [(1, "coarse pass"), (2, "heading only")] {
        println!(
            "  all scenes, prefilter {name}: {:.3} of the calls, keeps {:.3} of exhaustive's view pairs and {:.3} of its correct ones",
            all_calls[k] as f64 / all_calls[0] as f64,
            all_kept[k] as f64 / all_kept[0].max(1) as f64,
            all_correct[k] as f64 / all_correct[0].max(1) as f64
        );
    }
    println!("  peak resident memory: {:.0} MiB", peak_rss_mib());
}
