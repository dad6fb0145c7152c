//! The pipeline on synthetic videos, measured against their truth.

use huginn_mine::config::FirstTurn;
use huginn_mine::eval::{
    Report, TruthDepthOracle, correct_view_pairs, evaluate, evaluate_frame_poses, median, refinement_overlaps,
};
use huginn_mine::{MineConfig, Mined, Miner, SearchMode, Trace};
use huginn_pair::DepthModel;
use huginn_store::StoredPair;
use huginn_synth::{SceneKind, SynthConfig, Truth};
use std::collections::BTreeSet;
use std::path::Path;

/// A video rendered at 2 fps (the pipeline samples 1 fps), 2048 wide.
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

fn evaluate_mined(truth: &Truth, config: &MineConfig, mined: &Mined) -> Report {
    let stored: Vec<StoredPair> = mined.pairs.iter().map(StoredPair::from).collect();
    let times: Vec<f64> = mined.frames.iter().map(|f| f.time_s).collect();
    evaluate(truth, config, &times, &stored, Some(mined.summary.model_calls as f64))
}

fn mine(dir: &Path, config: &MineConfig, depth: Option<Box<dyn DepthModel>>) -> Mined {
    let model = huginn_pair::spec::load_pair_model(&config.model, huginn_pair::onnx::Device::Cpu).unwrap();
    let mut miner = Miner::with_models(config.clone(), model, depth);
    let mut last = None;
    let mined = miner.mine(&dir.join("video.mp4"), |p| last = Some(*p)).unwrap();
    let last = last.expect("progress was reported");
    assert_eq!(last.frames_decoded, mined.frames.len());
    assert_eq!(last.pairs_kept, mined.pairs.len());
    // What a run gives the store passes the store's checks (a direction beside metres is
    // theirs, every pose a unit quaternion, …).
    let results = huginn_store::VideoResults {
        parameter_set_id: 1,
        frames: mined.frames.clone(),
        pairs: mined.pairs.clone(),
        frame_pairs: mined.frame_pairs.clone(),
        summary: serde_json::json!({}),
    };
    results
        .validate()
        .unwrap_or_else(|e| panic!("{}: {}", e.row, e.problem));
    mined
}

/// What a traced run planned (frame pair, its candidates' combinations, how many got a call)
/// and called (frame pair, combination).
type Plans = Vec<((usize, usize), Vec<(usize, usize)>, usize)>;
type Calls = Vec<((usize, usize), (usize, usize))>;

fn mine_traced(dir: &Path, config: &MineConfig) -> (Mined, Plans, Calls) {
    let model = huginn_pair::spec::load_pair_model(&config.model, huginn_pair::onnx::Device::Cpu).unwrap();
    let mut miner = Miner::with_models(config.clone(), model, None);
    let events = std::sync::Arc::new(std::sync::Mutex::new((Plans::new(), Calls::new())));
    let sink = events.clone();
    miner.set_trace(Some(Box::new(move |event| {
        let mut events = sink.lock().unwrap();
        match event {
            Trace::Planned {
                frames,
                scores,
                candidates,
                taken,
            } => {
                assert_eq!(scores.len(), 16, "every combination scored");
                let combinations = candidates.iter().map(|c| c.combination).collect();
                events.0.push((frames, combinations, taken));
            }
            Trace::Estimated {
                frames, combination, ..
            } => events.1.push((frames, combination)),
        }
    })));
    let mined = miner.mine(&dir.join("video.mp4"), |_| {}).unwrap();
    let (plans, calls) = events.lock().unwrap().clone();
    (mined, plans, calls)
}

/// The default pipeline (prefilter, refinement, camera-height scale) on every scene kind.
#[test]
fn mining_synthetic_scenes_meets_the_goals() {
    let mut rows = Vec::new();
    let (mut rescued, mut borrowed_scales, mut direction_only, mut disagreeing) = (0, 0, 0, 0);
    for kind in [SceneKind::Street, SceneKind::Room, SceneKind::Loop] {
        let dir = tempfile::tempdir().unwrap();
        let truth = synth(dir.path(), kind, 3, 7.0);
        let config = MineConfig {
            refine: huginn_mine::config::RefineConfig {
                max_calls: 2,
                ..Default::default()
            },
            ..MineConfig::default()
        };
        let mined = mine(dir.path(), &config, None);
        let r = evaluate_mined(&truth, &config, &mined);
        eprintln!("{}: {:?}\n   {:?}", kind.name(), mined.summary, r);
        // Synthetic videos carry their spherical metadata: nothing to warn of.
        assert_eq!(mined.summary.layout_warning, None);
        // The frame pairs' panorama poses: over the view pairs that agree on the rotation, so
        // that one wrong view pair (tens of degrees off) does not pull them away. Before, a
        // tenth of the room's frame pairs were 13° or more off; now a tenth are ~1° off.
        let stored_frame_pairs: Vec<huginn_store::StoredFramePair> = mined
            .frame_pairs
            .iter()
            .map(|row| huginn_store::StoredFramePair::from_row(row, &mined.frames).expect("its frames"))
            .collect();
        let frame_poses = evaluate_frame_poses(&truth, &stored_frame_pairs);
        eprintln!("   {frame_poses:?}");
        let p90_rotation = frame_poses.p90_rotation_error_deg.expect("frame pairs");
        let p90_direction = frame_poses
            .p90_direction_error_deg
            .expect("frame pairs have directions");
        assert!(
            p90_rotation <= 2.0,
            "{}: frame pairs' p90 rotation error {p90_rotation:.2}°",
            kind.name()
        );
        assert!(
            p90_direction <= 5.0,
            "{}: frame pairs' p90 direction error {p90_direction:.2}°",
            kind.name()
        );
        // The view pairs left out of their frame pair's pose are marked, and the mark singles
        // out wrong poses: the room's 8 are a median 40° off, the loop's 10 a median 13°.
        assert_eq!(
            mined.summary.disagreeing_view_pairs,
            mined.pairs.iter().filter(|p| !p.agrees_with_frame_pair).count()
        );
        if r.disagreeing_pairs >= 5 {
            let off = r.median_disagreeing_rotation_error_deg.unwrap();
            assert!(off >= 5.0, "{}: disagreeing pairs only {off:.2}° off", kind.name());
        }
        disagreeing += r.disagreeing_pairs;
        assert!(r.stored_pairs >= 10, "{}: {r:?}", kind.name());
        // The camera-height prior, one floor per frame pair, averaged over the frame graph:
        // within 10% (the goal; 3.8%, 6.3% and 6.5%).
        let scale = r.median_scale_error.expect("some pairs are scaled");
        assert!(scale <= 0.10, "{}: median scale error {scale:.3}", kind.name());
        // The averaged baselines also bring the floor fits that stray back: a tenth of the
        // street's pairs were 53% or more off before (frames 0–3 68% long), now 7%.
        let p90_scale = r.p90_scale_error.expect("some pairs are scaled");
        assert!(p90_scale <= 0.2, "{}: p90 scale error {p90_scale:.3}", kind.name());
        let p90_frame_scale = frame_poses.p90_scale_error.expect("scaled frame pairs");
        assert!(
            p90_frame_scale <= 0.2,
            "{}: frame pairs' p90 scale error {p90_frame_scale:.3}",
            kind.name()
        );
        assert!(
            mined.summary.averaged_scales >= r.scaled_pairs * 9 / 10,
            "{:?}",
            mined.summary
        );
        // Scales from the frame graph where a frame pair has no fit of its own: 3.6% on the
        // street, 9.6% on the loop (and the room needs none).
        if let Some(borrowed) = r.median_borrowed_scale_error {
            assert!(borrowed <= 0.2, "{}: borrowed scale error {borrowed:.3}", kind.name());
        }
        borrowed_scales += mined.summary.borrowed_scales;
        if let Some(unscaled) = r.median_unscaled_direction_error_deg {
            eprintln!(
                "{}: {} pairs keep only a direction, median error {unscaled:.2}°",
                kind.name(),
                r.unscaled_direction_pairs
            );
            // Where several pairs keep only a direction, they are within the goal too (the
            // loop's 6: 3.5°, 27 of them at 2.2° when borrowing chained at most two poses).
            // The room's one is a 105° outlier.
            if r.unscaled_direction_pairs >= 10 {
                assert!(
                    unscaled <= 3.0,
                    "{}: unscaled direction error {unscaled:.2}°",
                    kind.name()
                );
            }
        }
        direction_only += r.unscaled_direction_pairs;
        rows.push(r);
        rescued += mined.summary.rescued;
        // Every stored pair is complete and its scale source is explicit.
        for p in &mined.pairs {
            assert_eq!(
                p.translation_m.is_some(),
                p.scale_source != huginn_store::ScaleSource::None
            );
        }
        assert_eq!(
            mined.summary.unscaled,
            mined.pairs.iter().filter(|p| p.translation_m.is_none()).count()
        );
        // Every kept pair has a baseline (pure rotations are dropped), so every one keeps its
        // direction, with metres or without; the store checks the two agree.
        assert!(mined.pairs.iter().all(|p| p.translation_direction.is_some()));
        assert_eq!(
            mined.summary.borrowed_scales,
            mined.pairs.iter().filter(|p| p.scale_borrowed).count()
        );
        // A frame pair borrowed its scale exactly when its view pairs did.
        for fp in &mined.frame_pairs {
            let views = mined
                .pairs
                .iter()
                .filter(|p| (p.frame_a, p.frame_b) == (fp.frame_a, fp.frame_b));
            assert!(views.clone().all(|p| p.scale_borrowed == fp.scale_borrowed), "{fp:?}");
            assert!(!fp.scale_borrowed || fp.translation_m.is_some(), "{fp:?}");
        }
        assert!(!mined.frame_pairs.is_empty());
    }
    let all = |f: fn(&Report) -> Option<f64>| {
        let mut v: Vec<f64> = rows.iter().filter_map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let precision = rows.iter().map(|r| r.correct_pairs).sum::<usize>() as f64
        / rows.iter().map(|r| r.stored_pairs).sum::<usize>() as f64;
    let rotation = all(|r| r.median_rotation_error_deg);
    let direction = all(|r| r.median_direction_error_deg);
    // Recall over all three scenes: the share of the window's view combinations that truly
    // share ≥ 30% both ways which the search stored, at a quarter of exhaustive mode's calls.
    let recall = rows.iter().map(|r| r.true_pairs_found).sum::<usize>() as f64
        / rows.iter().map(|r| r.true_pairs).sum::<usize>() as f64;
    let frame_pair_recall = rows.iter().map(|r| r.true_frame_pairs_found).sum::<usize>() as f64
        / rows.iter().map(|r| r.true_frame_pairs).sum::<usize>() as f64;
    eprintln!(
        "precision {precision:.3}, recall {recall:.3} (by frame pair {frame_pair_recall:.3}), median rotation {rotation:.2}°, median direction {direction:.2}°"
    );
    assert!(precision >= 0.95, "precision {precision:.3}");
    // 0.75 when matches alone ranked the combinations; the predicted overlap lifted it to 0.83,
    // sharing the calls of a new frame's frame pairs to 0.86, each pixel's own depth in the
    // prediction to 0.90, guided matching and refining near misses to 0.906, the coarse
    // pass's own second look with 800 keypoints a view to 0.914 (exhaustive mode, four times
    // the calls: 0.95).
    assert!(recall >= 0.87, "recall {recall:.3}");
    // Near misses are refined, and some pass: the room scene's rescue them.
    assert!(rescued >= 1, "no near miss was rescued by refinement");
    // The street's and the loop's far frame pairs see no floor from both frames; chains of up
    // to four fitted frame pairs reach all but 7 of them (28 are left through one shared
    // frame only, 35 without the frame pairs' agreeing groups).
    assert!(borrowed_scales >= 40, "{borrowed_scales} pairs borrowed a scale");
    assert!(direction_only <= 15, "{direction_only} pairs kept only a direction");
    assert!(
        disagreeing >= 10,
        "{disagreeing} correct pairs disagree with their frame pair"
    );
    assert!(rotation <= 0.5, "rotation {rotation:.2}°");
    assert!(direction <= 3.0, "direction {direction:.2}°");
}

/// The prefilter spends at most a quarter of exhaustive mode's window calls; it keeps the
/// frame pairs exhaustive mode keeps (the frame graph), and with its coarse pass more of the
/// view pairs than the heading alone picks.
#[test]
fn prefilter_against_exhaustive() {
    let dir = tempfile::tempdir().unwrap();
    let truth = synth(dir.path(), SceneKind::Street, 5, 8.0);
    let base = MineConfig {
        refine: huginn_mine::config::RefineConfig {
            enabled: false,
            ..Default::default()
        },
        propagation: huginn_mine::config::PropagationConfig {
            enabled: false,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let exhaustive = mine(
        dir.path(),
        &MineConfig {
            search: SearchMode::Exhaustive,
            ..base.clone()
        },
        None,
    );
    let prefilter = mine(dir.path(), &base, None);
    let heading_only = mine(
        dir.path(),
        &MineConfig {
            prefilter: huginn_mine::PrefilterConfig {
                coarse: false,
                ..Default::default()
            },
            ..base.clone()
        },
        None,
    );
    let edges = |m: &Mined| m.pairs.iter().map(|p| (p.frame_a, p.frame_b)).collect::<BTreeSet<_>>();
    let keys = |m: &Mined| {
        m.pairs
            .iter()
            .map(|p| (p.frame_a, p.frame_b, p.view_a, p.view_b))
            .collect::<BTreeSet<_>>()
    };
    let calls = prefilter.summary.model_calls as f64 / exhaustive.summary.model_calls as f64;
    let frame_pairs =
        edges(&exhaustive).intersection(&edges(&prefilter)).count() as f64 / edges(&exhaustive).len() as f64;
    let view_pairs = keys(&exhaustive).intersection(&keys(&prefilter)).count() as f64 / keys(&exhaustive).len() as f64;
    eprintln!(
        "prefilter: {:.3} of the calls; keeps {:.3} of exhaustive's frame pairs and {:.3} of its view pairs ({} of {})",
        calls,
        frame_pairs,
        view_pairs,
        prefilter.pairs.len(),
        exhaustive.pairs.len()
    );
    // Exhaustive mode's correct pairs, counted pair by pair, agree with the evaluation's count.
    let correct = correct_view_pairs(&truth, &exhaustive);
    let exhaustive_config = MineConfig {
        search: SearchMode::Exhaustive,
        ..base.clone()
    };
    assert_eq!(
        correct.len(),
        evaluate_mined(&truth, &exhaustive_config, &exhaustive).correct_pairs
    );
    let correct_kept = correct.intersection(&keys(&prefilter)).count() as f64 / correct.len().max(1) as f64;
    eprintln!(
        "prefilter keeps {correct_kept:.3} of exhaustive's {} correct view pairs",
        correct.len()
    );
    let heading_view_pairs =
        keys(&exhaustive).intersection(&keys(&heading_only)).count() as f64 / keys(&exhaustive).len() as f64;
    eprintln!(
        "heading only: {:.3} of the calls; keeps {heading_view_pairs:.3} of exhaustive's view pairs",
        heading_only.summary.model_calls as f64 / exhaustive.summary.model_calls as f64
    );
    assert!(calls <= 0.25 + 1e-9, "call ratio {calls}");
    assert!(frame_pairs >= 0.95, "frame pairs kept {frame_pairs:.3}");
    assert!(
        view_pairs > heading_view_pairs,
        "coarse pass {view_pairs:.3} vs heading {heading_view_pairs:.3}"
    );
    // Every combination of every frame pair was scored by the coarse pass, none by a model call.
    assert_eq!(
        prefilter.summary.coarse_estimates,
        16 * prefilter.summary.frame_pairs_searched
    );
    assert_eq!(heading_only.summary.coarse_estimates, 0);
}

/// Metric scale with a depth model (the truth, test-only) within 3%.
#[test]
fn depth_model_scale() {
    let dir = tempfile::tempdir().unwrap();
    let truth = synth(dir.path(), SceneKind::Street, 4, 6.0);
    let config = MineConfig {
        refine: huginn_mine::config::RefineConfig {
            enabled: false,
            ..Default::default()
        },
        propagation: huginn_mine::config::PropagationConfig {
            enabled: false,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let oracle = TruthDepthOracle::new(truth.clone(), config.rate_fps);
    let mined = mine(dir.path(), &config, Some(Box::new(oracle)));
    let r = evaluate_mined(&truth, &config, &mined);
    eprintln!("depth oracle: {r:?}");
    let scale = r.median_scale_error.expect("scaled pairs");
    assert!(scale <= 0.03, "depth-model scale error {:.2}%", scale * 100.0);
    // Averaged over the frame graph with the depth model's own error (1%), the worst tenth
    // comes in too: 4.0%, against 7.5% for the fits alone.
    let p90 = r.p90_scale_error.expect("scaled pairs");
    assert!(p90 <= 0.06, "depth-model p90 scale error {:.2}%", p90 * 100.0);
    assert!(
        mined
            .pairs
            .iter()
            .all(|p| p.scale_source == huginn_store::ScaleSource::DepthModel)
    );
}

/// Refinement's turn towards the content both views share, with a depth model (the runs it
/// is meant for): the refined views share more of each other than the initial ones, and more
/// than the parallel turn's do, with the scale still within the depth model's goal.
#[test]
fn turning_towards_the_shared_content_with_a_depth_model() {
    let dir = tempfile::tempdir().unwrap();
    let truth = synth(dir.path(), SceneKind::Room, 3, 7.0);
    let mut medians = Vec::new();
    for first_turn in [FirstTurn::Parallel, FirstTurn::SharedContent] {
        let config = MineConfig {
            refine: huginn_mine::config::RefineConfig {
                max_calls: 2,
                first_turn,
                ..Default::default()
            },
            ..MineConfig::default()
        };
        let oracle = TruthDepthOracle::new(truth.clone(), config.rate_fps);
        let mined = mine(dir.path(), &config, Some(Box::new(oracle)));
        let r = evaluate_mined(&truth, &config, &mined);
        let overlaps = refinement_overlaps(&truth, &mined);
        let initial = median(overlaps.iter().map(|o| o.0).collect()).expect("refined pairs");
        let refined = median(overlaps.iter().map(|o| o.1).collect()).expect("refined pairs");
        eprintln!("{first_turn:?}: {r:?}\n   refined views share {initial:.3} -> {refined:.3}");
        let scale = r.median_scale_error.expect("scaled pairs");
        assert!(scale <= 0.03, "{first_turn:?}: scale error {:.2}%", scale * 100.0);
        assert!(
            r.correct_pairs as f64 >= 0.95 * r.stored_pairs as f64,
            "{first_turn:?}: {r:?}"
        );
        medians.push((initial, refined));
    }
    // On this room the parallel turn loses overlap (0.343 -> 0.303, as with the camera-height
    // prior); turned towards what they share, the views gain it (0.338 -> 0.408).
    let (parallel, shared) = (medians[0], medians[1]);
    assert!(shared.1 > shared.0 + 0.03, "shared content: {shared:?}");
    assert!(
        shared.1 > parallel.1 + 0.03,
        "shared {shared:?} against parallel {parallel:?}"
    );
}

/// Propagation finds pairs beyond a short window on the loop scene, within its budget.
#[test]
fn propagation_on_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    let truth = synth(dir.path(), SceneKind::Loop, 4, 10.0);
    let config = MineConfig {
        window: 3,
        refine: huginn_mine::config::RefineConfig {
            enabled: false,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let (mined, plans, calls) = mine_traced(dir.path(), &config);
    let r = evaluate_mined(&truth, &config, &mined);
    // The trace shows every plan and every planned call (refinement is off: all calls), in
    // the order they were made: each call a taken candidate of its frame pair's latest plan.
    assert_eq!(calls.len(), mined.summary.model_calls);
    let taken = |window: bool| -> usize {
        let in_window = |(t, u): (usize, usize)| u - t < config.window;
        plans.iter().filter(|p| in_window(p.0) == window).map(|p| p.2).sum()
    };
    assert_eq!(taken(true), mined.summary.window_calls);
    assert_eq!(taken(false), mined.summary.propagation_calls);
    for (frames, combination) in &calls {
        let plan = plans.iter().rev().find(|p| p.0 == *frames).expect("a call was planned");
        assert!(
            plan.1[..plan.2].contains(combination),
            "{frames:?} {combination:?} not taken"
        );
    }
    let window_only = mine(
        dir.path(),
        &MineConfig {
            propagation: huginn_mine::config::PropagationConfig {
                enabled: false,
                ..Default::default()
            },
            ..config.clone()
        },
        None,
    );
    eprintln!(
        "loop, window 3: {:?}\n   {r:?}\n   window alone: {} pairs",
        mined.summary,
        window_only.pairs.len()
    );
    let beyond = mined
        .pairs
        .iter()
        .filter(|p| p.found_by == huginn_store::FoundBy::Propagation)
        .collect::<Vec<_>>();
    assert!(!beyond.is_empty(), "{:?}", mined.summary);
    assert_eq!(window_only.pairs.len(), mined.summary.kept_by_window);
    // 1 fps: frames 3 or more samples apart are 3 s or more apart.
    for p in &beyond {
        assert!(
            p.time_b_s - p.time_a_s >= 2.99,
            "a propagated pair inside the window: {p:?}"
        );
    }
    assert!(mined.summary.propagation_calls <= config.propagation.budget_calls + config.prefilter_keep);
    assert!(r.precision >= 0.8, "{r:?}");
}

/// The real tunnel video at 5 fps: rotations compose around triangles of frames, and the
/// camera moves along the tunnel (the panorama's yaw-0/180 axis).
#[test]
fn tunnel_rotations_compose_and_translations_run_along_the_tunnel() {
    use nalgebra::{Quaternion as Q, UnitQuaternion, Vector3};
    let video = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/media/lhc_tunnel_pano.webm");
    let video = std::env::var_os("HUGINN_SHARED")
        .map(|s| Path::new(&s).join("media/lhc_tunnel_pano.webm"))
        .unwrap_or(video);
    let config = MineConfig {
        rate_fps: 5.0,
        window: 6,
        refine: huginn_mine::config::RefineConfig {
            enabled: false,
            ..Default::default()
        },
        propagation: huginn_mine::config::PropagationConfig {
            enabled: false,
            ..Default::default()
        },
        ..MineConfig::default()
    };
    let model = huginn_pair::spec::load_pair_model("sift", huginn_pair::onnx::Device::Cpu).unwrap();
    let mut miner = Miner::with_models(config, model, None);
    let mined = miner.mine(&video, |_| {}).unwrap();
    assert!(mined.frames.len() >= 36, "{} frames at 5 fps", mined.frames.len());
    // The tunnel declares no spherical metadata and is not 2:1: the summary says so.
    let warning = mined.summary.layout_warning.as_deref().unwrap_or_default();
    assert!(warning.contains("no spherical metadata and not 2:1"), "{warning:?}");
    let rotation = |a: u32, b: u32| {
        mined
            .frame_pairs
            .iter()
            .find(|f| f.frame_a == a && f.frame_b == b)
            .map(|f| UnitQuaternion::from_quaternion(Q::new(f.rotation.w, f.rotation.x, f.rotation.y, f.rotation.z)))
    };
    let mut cycle_errors = Vec::new();
    for ab in &mined.frame_pairs {
        for bc in mined.frame_pairs.iter().filter(|f| f.frame_a == ab.frame_b) {
            if let (Some(r_ab), Some(r_bc), Some(r_ac)) = (
                rotation(ab.frame_a, ab.frame_b),
                rotation(bc.frame_a, bc.frame_b),
                rotation(ab.frame_a, bc.frame_b),
            ) {
                cycle_errors.push((r_bc * r_ab * r_ac.inverse()).angle().to_degrees());
            }
        }
    }
    cycle_errors.sort_by(f64::total_cmp);
    let median = cycle_errors[cycle_errors.len() / 2];
    // Along the tunnel: the view pairs' translation directions in the first panorama's
    // frame, scaled or not (every kept pair keeps its direction).
    let mut along = Vec::new();
    for p in &mined.pairs {
        let spec = huginn_core::ViewSpec::square(p.a.yaw_deg, p.a.pitch_deg, p.fov_deg, p.size_px);
        let d = p.translation_direction.expect("every kept pair has a baseline");
        let in_pano = spec.pano_from_camera() * Vector3::from(d);
        along.push(in_pano.z.abs() / in_pano.norm());
    }
    let mut directions: Vec<f64> = mined
        .frame_pairs
        .iter()
        .filter_map(|f| f.translation_direction.map(Vector3::from))
        .map(|t| t.z.abs() / t.norm())
        .collect();
    directions.extend(along);
    directions.sort_by(f64::total_cmp);
    eprintln!(
        "tunnel: {} frames, {} view pairs, {} frame pairs, {} triangles, median cycle error {median:.3}°, median |cos| to the tunnel axis {:.3} over {}",
        mined.frames.len(),
        mined.pairs.len(),
        mined.frame_pairs.len(),
        cycle_errors.len(),
        directions.get(directions.len() / 2).copied().unwrap_or(f64::NAN),
        directions.len()
    );
    assert!(cycle_errors.len() >= 20, "{} triangles", cycle_errors.len());
    assert!(median < 1.0, "median cycle error {median:.3}°");
    assert!(!directions.is_empty());
    assert!(
        directions[directions.len() / 2] > 0.9,
        "translations do not run along the tunnel"
    );
}
