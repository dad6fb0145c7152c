//! Recall and precision of the default pipeline (the goal test's settings) on 7-s synthetic
//! scenes, scene by scene and pooled: how the prefilter's settings were calibrated. It also
//! prints each scene's median and p90 metric-scale error (by the camera-height prior, as in the
//! goal test, or by the depth oracle), and what refinement bought: the median true overlap of the refined pairs'
//! initial views and of their refined views.
//!
//! ```text
//! cargo run --release --example recall -- street:3 room:3 loop:3 street:5 room:5 loop:5 \
//!     street:7 room:7 loop:7 [--min-predicted-overlap 0.3] [--coarse-threshold 6] [--most-calls 8] [--threshold τ]
//!     [--min-cell-contrast 0.01]
//!     [--coarse-size 224] [--coarse-features 800] [--coarse-second-look-below 20] [--rescue-from 0.5] [--refine-calls 2] [--why]
//!     [--first-turn parallel|shared_content] [--depth-oracle] [--no-rank-again] [--floor-radius 14]
//! ```
//!
//! `--no-rank-again` plans in one round, from the coarse pass alone (`prefilter.rank_again`
//! off); `--floor-radius` is the second round's `prefilter.floor_radius_px`.
//!
//! `--depth-oracle` scales the pairs with a depth model that reads the synthetic truth
//! ([`TruthDepthOracle`]) rather than with the camera-height prior.
//!
//! `--why` also mines each scene in exhaustive mode and says why each true pair the prefilter
//! missed was missed: the model misses it even when called (exhaustive mode misses it too), or
//! the plan gave it no call (no coarse pose, too few coarse matches, ranked but not predicted
//! to overlap, predicted but out of budget), and where the calls went instead. `--dump FILE`
//! (implies `--why`) writes one CSV row per window combination ([`DUMP_HEADER`]), so that
//! another ranking can be replayed against the same coarse scores and exhaustive outcomes.
//! `--replay FILE` does that for the prefilter's own settings: it plans each scene of a dump
//! again with the miner's ranking and call sharing (`--min-predicted-overlap`,
//! `--coarse-threshold`, `--most-calls`, `--keep`) and counts the true pairs whose planned
//! call exhaustive mode's outcome says would keep them, in seconds rather than a mining run.
//! It replays one round: with `prefilter.rank_again` the dump's predicted overlaps are the
//! second round's, and the replay does not put each frame pair's first call first.

use huginn_mine::eval::{TruthDepthOracle, both_ways, evaluate, median, refinement_overlaps, true_pairs};
use huginn_mine::{MineConfig, Mined, Miner, SearchMode, Trace};
use huginn_store::StoredPair;
use huginn_synth::{SceneKind, SynthConfig};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

/// A view combination of two sampled frames: (t, u, i, j).
type Key = (usize, usize, usize, usize);

/// What a traced run planned and called.
#[derive(Default)]
struct Traced {
    /// Per combination: its coarse score, whether it was a ranked candidate, whether it got a call.
    planned: BTreeMap<Key, (huginn_core::search::CoarseScore, bool, bool)>,
    /// Per full call: μ and whether it passed.
    called: BTreeMap<Key, (f64, bool)>,
}

/// Mines with the config's model; `truth` given, with the depth oracle reading it as the
/// depth model (`--depth-oracle`).
fn traced_mine(
    config: &MineConfig,
    video: &std::path::Path,
    truth: Option<&huginn_synth::Truth>,
) -> Result<(Mined, Traced), String> {
    let model =
        huginn_pair::spec::load_pair_model(&config.model, huginn_pair::onnx::Device::Cpu).map_err(|e| e.to_string())?;
    let depth =
        truth.map(|t| Box::new(TruthDepthOracle::new(t.clone(), config.rate_fps)) as Box<dyn huginn_pair::DepthModel>);
    let mut miner = Miner::with_models(config.clone(), model, depth);
    let traced = Arc::new(Mutex::new(Traced::default()));
    let sink = traced.clone();
    let combinations = huginn_core::search::all_combinations(config.view_specs().len());
    miner.set_trace(Some(Box::new(move |event| {
        let mut traced = sink.lock().unwrap();
        match event {
            Trace::Planned {
                frames: (t, u),
                scores,
                candidates,
                taken,
            } => {
                for (&(i, j), score) in combinations.iter().zip(scores) {
                    let rank = candidates.iter().position(|c| c.combination == (i, j));
                    traced
                        .planned
                        .insert((t, u, i, j), (*score, rank.is_some(), rank.is_some_and(|r| r < taken)));
                }
            }
            Trace::Estimated {
                frames: (t, u),
                combination: (i, j),
                mu,
                passed,
            } => {
                traced.called.insert((t, u, i, j), (mu, passed));
            }
        }
    })));
    let mined = miner.mine(video, |_| {}).map_err(|e| e.to_string())?;
    miner.set_trace(None);
    let traced = Arc::try_unwrap(traced)
        .map_err(|_| "the trace is still shared".to_owned())?
        .into_inner()
        .unwrap();
    Ok((mined, traced))
}

/// The stored window pairs of a run as keys of sampled-frame indices and initial views.
fn stored_keys(mined: &Mined) -> BTreeSet<Key> {
    let index: BTreeMap<u32, usize> = mined.frames.iter().enumerate().map(|(k, f)| (f.index, k)).collect();
    mined
        .pairs
        .iter()
        .map(|p| {
            (
                index[&p.frame_a],
                index[&p.frame_b],
                p.view_a as usize,
                p.view_b as usize,
            )
        })
        .collect()
}

fn main() -> Result<(), String> {
    huginn_mine::keep_freed_memory();
    let mut config = MineConfig {
        refine: huginn_mine::config::RefineConfig {
            max_calls: 2,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let mut scenes = Vec::new();
    let mut why = false;
    let mut depth_oracle = false;
    let mut dump: Option<(String, std::fs::File)> = None;
    let mut replay_from: Option<String> = None;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| -> Result<f64, String> {
            let v = args.next().ok_or(format!("{name} needs a value"))?;
            v.parse().map_err(|e| format!("{name} {v}: {e}"))
        };
        match arg.as_str() {
            "--min-predicted-overlap" => config.prefilter.min_predicted_overlap = value(&arg)?,
            "--coarse-threshold" => config.prefilter.coarse_threshold = value(&arg)?,
            "--min-cell-contrast" => config.prefilter.min_cell_contrast = value(&arg)?,
            "--most-calls" => config.prefilter.most_calls_per_frame_pair = value(&arg)? as usize,
            "--refine-calls" => config.refine.max_calls = value(&arg)? as usize,
            "--rescue-from" => config.refine.rescue_from_mu_share = value(&arg)?,
            "--threshold" => config.threshold = Some(value(&arg)?),
            "--coarse-size" => config.prefilter.coarse_size_px = value(&arg)? as u32,
            "--coarse-features" => config.prefilter.coarse_features = value(&arg)? as i32,
            "--coarse-second-look-below" => config.prefilter.coarse_second_look_below = value(&arg)?,
            "--keep" => config.prefilter_keep = value(&arg)? as usize,
            "--why" => why = true,
            "--depth-oracle" => depth_oracle = true,
            "--no-rank-again" => config.prefilter.rank_again = false,
            "--floor-radius" => config.prefilter.floor_radius_px = value(&arg)?,
            "--first-turn" => {
                let v = args.next().ok_or("--first-turn needs a value")?;
                config.refine.first_turn = v.parse().map_err(|e| format!("--first-turn: {e}"))?;
            }
            "--replay" => replay_from = Some(args.next().ok_or("--replay needs a file")?),
            "--dump" => {
                let path = args.next().ok_or("--dump needs a file")?;
                let mut file = std::fs::File::create(&path).map_err(|e| format!("{path}: {e}"))?;
                use std::io::Write;
                writeln!(file, "{DUMP_HEADER}").map_err(|e| format!("{path}: {e}"))?;
                dump = Some((path, file));
                why = true;
            }
            scene => {
                let (kind, seed) = scene.split_once(':').ok_or(format!("{scene}: expected KIND:SEED"))?;
                let kind: SceneKind = kind.parse().map_err(|e| format!("{scene}: {e}"))?;
                let seed: u64 = seed.parse().map_err(|e| format!("{scene}: seed: {e}"))?;
                scenes.push((scene.to_owned(), kind, seed));
            }
        }
    }
    config.validate().map_err(|e| e.to_string())?;
    if let Some(path) = replay_from {
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?;
        return replay(&config, &text).map_err(|e| format!("{path}: {e}"));
    }
    let (mut found, mut truly, mut correct, mut stored, mut calls) = (0, 0, 0, 0, 0);
    let mut refined_overlaps = Vec::new();
    let mut causes: BTreeMap<String, usize> = BTreeMap::new();
    // True frame pairs and those found; with `--why`, exhaustive mode's true pairs and frame
    // pairs found, against which the prefilter's goal is measured.
    let (mut frame_pairs_found, mut true_frame_pairs) = (0, 0);
    let (mut exhaustive_found, mut exhaustive_frame_pairs) = (0, 0);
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
        let video = dir.path().join("video.mp4");
        let oracle = depth_oracle.then_some(&truth);
        let (mined, traced) = traced_mine(&config, &video, oracle)?;
        let pairs: Vec<StoredPair> = mined.pairs.iter().map(StoredPair::from).collect();
        let times: Vec<f64> = mined.frames.iter().map(|f| f.time_s).collect();
        let r = evaluate(&truth, &config, &times, &pairs, Some(mined.summary.model_calls as f64));
        println!(
            "{name}: recall {:.3} ({} of {}; frame pairs {} of {}), precision {:.3}, window calls {}, scale error median {:.3}, p90 {:.3}",
            r.true_pairs_found as f64 / r.true_pairs.max(1) as f64,
            r.true_pairs_found,
            r.true_pairs,
            r.true_frame_pairs_found,
            r.true_frame_pairs,
            r.correct_pairs as f64 / r.stored_pairs.max(1) as f64,
            mined.summary.window_calls,
            r.median_scale_error.unwrap_or(f64::NAN),
            r.p90_scale_error.unwrap_or(f64::NAN),
        );
        let refinement = refinement_overlaps(&truth, &mined);
        println!(
            "  refined {} (rescued {}), mean μ gain {:.1}, refinement calls {}; median true overlap of the refined pairs' initial views {:.3}, refined views {:.3}",
            mined.summary.refined,
            mined.summary.rescued,
            mined.summary.mean_mu_gain_from_refinement,
            mined.summary.refinement_calls,
            median_or_nan(refinement.iter().map(|o| o.0).collect()),
            median_or_nan(refinement.iter().map(|o| o.1).collect()),
        );
        refined_overlaps.extend(refinement);
        (found, truly) = (found + r.true_pairs_found, truly + r.true_pairs);
        (frame_pairs_found, true_frame_pairs) = (
            frame_pairs_found + r.true_frame_pairs_found,
            true_frame_pairs + r.true_frame_pairs,
        );
        (correct, stored) = (correct + r.correct_pairs, stored + r.stored_pairs);
        calls += mined.summary.window_calls;
        if why {
            let exhaustive_config = MineConfig {
                search: SearchMode::Exhaustive,
                ..config.clone()
            };
            let (exhaustive, exhaustive_traced) = traced_mine(&exhaustive_config, &video, oracle)?;
            let exhaustive_pairs: Vec<StoredPair> = exhaustive.pairs.iter().map(StoredPair::from).collect();
            let e = evaluate(&truth, &config, &times, &exhaustive_pairs, None);
            println!(
                "  exhaustive mode: {} of the true pairs, {} of the frame pairs, precision {:.3}, window calls {}",
                e.true_pairs_found, e.true_frame_pairs_found, e.precision, exhaustive.summary.window_calls,
            );
            (exhaustive_found, exhaustive_frame_pairs) = (
                exhaustive_found + e.true_pairs_found,
                exhaustive_frame_pairs + e.true_frame_pairs_found,
            );
            let truly = true_pairs(&truth, &config, &times);
            let reasons = explain(&config, &truly, &mined, &traced, &exhaustive, &exhaustive_traced);
            if let Some((path, file)) = &mut dump {
                let rows = dump_rows(&name, &truth, &config, &times, &traced, &exhaustive, &exhaustive_traced);
                use std::io::Write;
                file.write_all(rows.as_bytes()).map_err(|e| format!("{path}: {e}"))?;
            }
            for (reason, n) in &reasons {
                println!("  {n:>4}  {reason}");
                *causes.entry(reason.clone()).or_default() += n;
            }
        }
    }
    if why {
        println!(
            "pooled against exhaustive mode: {:.3} of its true pairs ({found} of {exhaustive_found}), {:.3} of its true frame pairs ({frame_pairs_found} of {exhaustive_frame_pairs})",
            found as f64 / exhaustive_found.max(1) as f64,
            frame_pairs_found as f64 / exhaustive_frame_pairs.max(1) as f64,
        );
        println!("pooled causes:");
        for (reason, n) in &causes {
            println!("  {n:>4}  {reason}");
        }
    }
    println!(
        "pooled refinement: {} refined pairs, median true overlap of their initial views {:.3}, refined views {:.3}",
        refined_overlaps.len(),
        median_or_nan(refined_overlaps.iter().map(|o| o.0).collect()),
        median_or_nan(refined_overlaps.iter().map(|o| o.1).collect()),
    );
    println!(
        "pooled: recall {:.3} ({found} of {truly}; frame pairs {:.3}, {frame_pairs_found} of {true_frame_pairs}), precision {:.3}, window calls {calls}",
        found as f64 / truly.max(1) as f64,
        frame_pairs_found as f64 / true_frame_pairs.max(1) as f64,
        correct as f64 / stored.max(1) as f64
    );
    Ok(())
}

/// [`median`], NaN for no values (a scene with no refined pair).
fn median_or_nan(v: Vec<f64>) -> f64 {
    median(v).unwrap_or(f64::NAN)
}

/// Counts, by reason, the true pairs the prefilter missed, and where its window calls went.
fn explain(
    config: &MineConfig,
    truly: &[Key],
    mined: &Mined,
    traced: &Traced,
    exhaustive: &Mined,
    exhaustive_traced: &Traced,
) -> BTreeMap<String, usize> {
    let (stored, exhaustive_stored) = (stored_keys(mined), stored_keys(exhaustive));
    let true_set: BTreeSet<Key> = truly.iter().copied().collect();
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    let mut count = |reason: &str| *reasons.entry(reason.to_owned()).or_default() += 1;
    for key in truly {
        if stored.contains(key) {
            continue;
        }
        if !exhaustive_stored.contains(key) {
            match exhaustive_traced.called.get(key) {
                Some((_, true)) => count("missed: the model passes it, the filters drop it (exhaustive too)"),
                _ => count("missed: the model fails it when called (exhaustive too)"),
            }
            continue;
        }
        let Some(&(score, ranked, taken)) = traced.planned.get(key) else {
            count("missed: never planned");
            continue;
        };
        if taken {
            match traced.called.get(key) {
                Some((_, true)) => count("missed: called, passes, dropped (exhaustive keeps it)"),
                _ => count("missed: called, fails (exhaustive keeps it)"),
            }
        } else if score.matches == 0.0 {
            count("missed: no call, no coarse pose")
        } else if !ranked {
            count("missed: no call, under the coarse threshold")
        } else if score.predicted_overlap < config.prefilter.min_predicted_overlap {
            count("missed: no call, ranked, not predicted to overlap")
        } else {
            count("missed: no call, predicted to overlap, out of budget")
        }
    }
    let window: BTreeSet<(usize, usize)> = huginn_core::search::window_pairs(mined.frames.len(), config.window)
        .into_iter()
        .collect();
    for (key, &(_, passed)) in &traced.called {
        if !window.contains(&(key.0, key.1)) {
            continue; // propagation's calls are not the window's
        }
        let reason = match (true_set.contains(key), passed) {
            (true, true) => "calls: on a true pair, passed",
            (true, false) => "calls: on a true pair, failed",
            (false, true) => "calls: not a true pair, passed",
            (false, false) => "calls: not a true pair, failed",
        };
        count(reason);
    }
    reasons
}

/// The columns of `--dump`: the scene, the combination, its coarse score, the prefilter's
/// plan, the exhaustive call's μ and outcome, whether exhaustive mode stored it, and the truth
/// (overlap both ways, metric baseline).
const DUMP_HEADER: &str = "scene,t,u,i,j,coarse_matches,predicted_overlap,ranked,taken,exhaustive_mu,exhaustive_passed,exhaustive_stored,true_overlap,baseline_m";

fn dump_rows(
    scene: &str,
    truth: &huginn_synth::Truth,
    config: &MineConfig,
    times: &[f64],
    traced: &Traced,
    exhaustive: &Mined,
    exhaustive_traced: &Traced,
) -> String {
    let mut oracle = huginn_synth::oracle::Oracle::new(truth);
    let specs = config.view_specs();
    let exhaustive_stored = stored_keys(exhaustive);
    let mut out = String::new();
    for (t, u) in huginn_core::search::window_pairs(times.len(), config.window) {
        for (i, j) in huginn_core::search::all_combinations(specs.len()) {
            let key = (t, u, i, j);
            let (overlap, forward) = both_ways(&mut oracle, truth, times[t], &specs[i], times[u], &specs[j]);
            let (score, ranked, taken) = traced.planned.get(&key).copied().unwrap_or_default();
            let (mu, passed) = exhaustive_traced.called.get(&key).copied().unwrap_or_default();
            out += &format!(
                "{scene},{t},{u},{i},{j},{},{:.6},{},{},{mu:.4},{},{},{:.6},{:.3}\n",
                score.matches,
                score.predicted_overlap,
                ranked as u8,
                taken as u8,
                passed as u8,
                exhaustive_stored.contains(&key) as u8,
                overlap,
                forward.translation_m.norm(),
            );
        }
    }
    out
}

/// One row of a `--dump` file, as [`replay`] needs it.
struct DumpRow {
    key: Key,
    score: huginn_core::search::CoarseScore,
    /// A true pair that exhaustive mode stored: kept by the prefilter if it gets a call.
    reachable: bool,
    true_pair: bool,
}

/// The scenes of a dump, in the order they appear, each with its rows.
fn parse_dump(config: &MineConfig, text: &str) -> Result<Vec<(String, Vec<DumpRow>)>, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty")?.split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or(format!("no column {name} (not a --dump file?)"))
    };
    let names = [
        "scene",
        "t",
        "u",
        "i",
        "j",
        "coarse_matches",
        "predicted_overlap",
        "exhaustive_stored",
        "true_overlap",
        "baseline_m",
    ];
    let at: Vec<usize> = names.iter().map(|n| column(n)).collect::<Result<_, _>>()?;
    let mut scenes: Vec<(String, Vec<DumpRow>)> = Vec::new();
    for (n, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let field = |k: usize| -> Result<f64, String> {
            let v = fields.get(at[k]).ok_or(format!("line {}: too few fields", n + 2))?;
            v.parse().map_err(|e| format!("line {}: {}: {v}: {e}", n + 2, names[k]))
        };
        let key = (
            field(1)? as usize,
            field(2)? as usize,
            field(3)? as usize,
            field(4)? as usize,
        );
        let true_pair = field(8)? >= huginn_mine::eval::TRUE_OVERLAP && field(9)? >= config.min_translation_m;
        let scene = fields[at[0]];
        if scenes.last().is_none_or(|(name, _)| name != scene) {
            scenes.push((scene.to_owned(), Vec::new()));
        }
        let rows = &mut scenes.last_mut().expect("just pushed").1;
        rows.push(DumpRow {
            key,
            score: huginn_core::search::CoarseScore {
                matches: field(5)?,
                predicted_overlap: field(6)?,
            },
            reachable: true_pair && field(7)? == 1.0,
            true_pair,
        });
    }
    Ok(scenes)
}

/// Plans every scene of a dump again as the miner would with `config` (ranked candidates,
/// calls shared per new frame, the call bank) and prints the recall the plan would reach.
/// The panoramas' relative heading, which only breaks ties, is not in the dump: ties go to
/// the lower index, so a plan can differ from the miner's in a rare tie. A call counts as
/// keeping its pair when exhaustive mode stored it, which the window's filters (the
/// near-duplicate one) can judge otherwise with another plan: replayed figures agree with
/// mined ones to within a pair or two per scene, and the mining run has the last word. Only the
/// prefilter's settings change a replay; the model's and the coarse pass's need a new dump.
fn replay(config: &MineConfig, text: &str) -> Result<(), String> {
    let p = &config.prefilter;
    let combinations = huginn_core::search::all_combinations(config.view_specs().len());
    let (mut found, mut truly, mut calls) = (0, 0, 0);
    for (scene, rows) in parse_dump(config, text)? {
        let by_key: BTreeMap<Key, &DumpRow> = rows.iter().map(|r| (r.key, r)).collect();
        let frames = rows.iter().map(|r| r.key.1 + 1).max().unwrap_or(0);
        let mut bank =
            huginn_core::search::CallBank::new(config.prefilter_keep, p.most_calls_per_frame_pair, p.carry_calls);
        let (mut scene_found, mut scene_calls) = (0, 0);
        for u in 0..frames {
            let batch: Vec<(usize, usize)> = huginn_core::search::pairs_ending_at(u, config.window).collect();
            let budget = bank.open_batch(batch.len());
            let mut ranked = Vec::new();
            for &(t, u) in &batch {
                let scores: Vec<_> = combinations
                    .iter()
                    .map(|&(i, j)| by_key.get(&(t, u, i, j)).map(|r| r.score).unwrap_or_default())
                    .collect();
                ranked.push(huginn_core::search::ranked_candidates(
                    &config.yaws_deg,
                    0.0,
                    &scores,
                    (p.coarse_threshold, p.min_predicted_overlap),
                ));
            }
            let taken = huginn_core::search::share_calls(&ranked, budget, bank.most_per_frame_pair());
            let spent: usize = taken.iter().sum();
            bank.spend(spent);
            scene_calls += spent;
            for ((&(t, u), candidates), &n) in batch.iter().zip(&ranked).zip(&taken) {
                scene_found += candidates[..n]
                    .iter()
                    .filter(|c| {
                        by_key
                            .get(&(t, u, c.combination.0, c.combination.1))
                            .is_some_and(|r| r.reachable)
                    })
                    .count();
            }
        }
        let scene_true = rows.iter().filter(|r| r.true_pair).count();
        println!(
            "{scene}: replayed recall {:.3} ({scene_found} of {scene_true}), window calls {scene_calls}",
            scene_found as f64 / scene_true.max(1) as f64
        );
        (found, truly, calls) = (found + scene_found, truly + scene_true, calls + scene_calls);
    }
    println!(
        "pooled: replayed recall {:.3} ({found} of {truly}), window calls {calls}",
        found as f64 / truly.max(1) as f64
    );
    Ok(())
}
