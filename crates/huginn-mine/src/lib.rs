//! The mining pipeline of PIPELINE.md over one video: sample, cut views, windowed search with
//! the view-combination prefilter, refinement, metric scale and the near-duplicate filter,
//! propagation through the frame graph, and the two levels of pose. The plan is pure
//! (`huginn_core::search`); this crate runs it with a decoder and a pair model and returns
//! the rows the store commits.

mod allocator;
pub mod config;
pub mod eval;
mod frames;

pub use allocator::keep_freed_memory;
pub use config::{ConfigError, MineConfig, PrefilterConfig, SearchMode};

use config::FirstTurn;
use frames::Frames;
use huginn_core::scale::{FloorFit, ScaleSource as CoreScaleSource};
use huginn_core::search;
use huginn_core::{Quaternion, ViewSpec};
use huginn_media::VideoReader;
use huginn_pair::onnx::Device;
use huginn_pair::sift::{SiftEstimator, SiftSettings};
use huginn_pair::{DepthModel, PairEstimate, PairModel, View};
use huginn_store::{Angles, FoundBy, FramePairRow, FrameRow, PairRow, ScaleSource};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum MineError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Media(#[from] huginn_media::MediaError),
    #[error(transparent)]
    Model(#[from] huginn_pair::PairError),
    // The I/O error is in the message and not also a source, so that a chain printer says it once.
    #[error("{what}: {error}")]
    Io { what: String, error: std::io::Error },
    #[error("{0}")]
    Internal(String),
    /// The caller asked the run to stop (a worker whose lease was lost or job cancelled).
    #[error("stopped before the end of the video, as asked")]
    Stopped,
}

/// Counters shown while a video is mined.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Progress {
    pub frames_decoded: usize,
    /// Model calls, refinement and propagation included.
    pub pairs_evaluated: usize,
    pub pairs_kept: usize,
}

/// What a run found besides the rows: the figures for the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub frame_pairs_searched: usize,
    pub model_calls: usize,
    pub window_calls: usize,
    pub refinement_calls: usize,
    pub propagation_calls: usize,
    /// Combinations scored by the prefilter's coarse pass (cheap, not model calls).
    pub coarse_estimates: usize,
    pub overlapping: usize,
    pub kept: usize,
    pub kept_by_window: usize,
    pub kept_by_propagation: usize,
    /// Dropped: metric translation under the minimum (or no baseline at all).
    pub near_duplicates: usize,
    /// Kept without any metric scale (translation unknown), never silently dropped.
    pub unscaled: usize,
    /// Kept with a scale borrowed from neighbouring frame pairs (`borrow_scale`), or read
    /// from the averaged frame graph where their own frame pair had none.
    pub borrowed_scales: usize,
    /// Kept pairs whose baseline the frame graph's averaged positions set (`average_scale`),
    /// fitted and borrowed alike.
    pub averaged_scales: usize,
    /// Frame pairs whose own scale fit the averaging left out, its length far off the
    /// others' (they take the averaged baseline).
    pub fits_left_out: usize,
    /// Frames no fit linked to the rest, placed by their translation directions.
    pub frames_placed_by_directions: usize,
    pub refined: usize,
    /// Kept pairs whose first call fell short of τ and whose refined views passed.
    pub rescued: usize,
    /// Mean increase of μ over the refined pairs.
    pub mean_mu_gain_from_refinement: f64,
    /// Frame pairs with at least one kept view pair (edges of the frame graph).
    pub frame_pairs_kept: usize,
    /// Kept view pairs whose panorama rotation disagrees with their frame pair's largest
    /// agreeing group (`frame_pose_agreement_deg`): stored with their own pose, left out of
    /// the frame pair's.
    pub disagreeing_view_pairs: usize,
    /// Set where the video declared no spherical metadata and its frames are not 2:1: what
    /// `PanoramaLayout::stretched_warning` says, stored with the summary for whoever wonders
    /// why a video gave no pairs (a flat video is mined as a stretched sphere).
    pub layout_warning: Option<String>,
}

/// One line for people: what the run spent and what it kept.
impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames, {} model calls ({} window, {} refinement, {} propagation) and {} coarse estimates, \
             {} pairs kept ({} by propagation, {} near misses rescued by refinement) over {} frame pairs, \
             {} without a metric scale ({} more borrowed one from neighbouring frame pairs; {} baselines \
             averaged over the frame graph, which left out {} fits far off and placed {} frames by their \
             directions), {} near-duplicates dropped, {} view pairs disagreeing with their frame pair's pose",
            self.frames,
            self.model_calls,
            self.window_calls,
            self.refinement_calls,
            self.propagation_calls,
            self.coarse_estimates,
            self.kept,
            self.kept_by_propagation,
            self.rescued,
            self.frame_pairs_kept,
            self.unscaled,
            self.borrowed_scales,
            self.averaged_scales,
            self.fits_left_out,
            self.frames_placed_by_directions,
            self.near_duplicates,
            self.disagreeing_view_pairs
        )
    }
}

/// A video's results, ready for `Store::commit`.
#[derive(Debug, Clone, PartialEq)]
pub struct Mined {
    pub frames: Vec<FrameRow>,
    pub pairs: Vec<PairRow>,
    pub frame_pairs: Vec<FramePairRow>,
    pub summary: Summary,
}

/// What the miner decided and measured along the way, for tools that explain a run (why a
/// pair was missed: `examples/recall.rs --why`). Frames are indices of the sampled frames.
#[derive(Debug, Clone, Copy)]
pub enum Trace<'a> {
    /// The prefilter's plan for one frame pair, where it runs its coarse pass (exhaustive mode
    /// and heading alone plan nothing to trace): every combination's coarse score (in
    /// `search::all_combinations` order), the ranked candidates and how many got a call. With
    /// `prefilter.rank_again`, the second round's: its predicted overlaps and ranking.
    Planned {
        frames: (usize, usize),
        scores: &'a [search::CoarseScore],
        candidates: &'a [search::Candidate],
        taken: usize,
    },
    /// A full model call on a planned combination (its initial views, before refinement),
    /// sent when the frame pair's calls are searched, the second round's first calls too.
    Estimated {
        frames: (usize, usize),
        combination: (usize, usize),
        mu: f64,
        passed: bool,
    },
}

/// Receives [`Trace`] events; see [`Miner::set_trace`].
pub type TraceSink = Box<dyn FnMut(Trace<'_>) + Send>;

pub struct Miner {
    config: MineConfig,
    specs: Vec<ViewSpec>,
    coarse_specs: Vec<ViewSpec>,
    model: Box<dyn PairModel>,
    /// The prefilter's coarse pass (the no-weights estimator, whatever the pair model).
    coarse: Option<SiftEstimator>,
    /// The prefilter's second round: the panorama pose of each neighbouring frame pair
    /// (u − 1, u) whose first call passed and fitted a floor, keyed by u, its translation in
    /// camera heights (`search::chained_pose`). Cleared per video.
    chain: BTreeMap<usize, (Rotation3<f64>, Vector3<f64>)>,
    /// The second round's first calls, by frame pair and combination, until
    /// `search_frame_pairs` takes them as the plan's calls.
    peeked: BTreeMap<(FramePairKey, (usize, usize)), PairEstimate>,
    depth: Option<Box<dyn DepthModel>>,
    tau: f64,
    trace: Option<TraceSink>,
}

/// Frames t < u.
type FramePairKey = (usize, usize);

/// Frames t < u and the view combinations (i, j) of theirs that get a full call.
type PlannedFramePair = ((usize, usize), Vec<(usize, usize)>);

/// The prefilter's coarse pass over every combination of two frames, in
/// `search::all_combinations` order.
struct CoarsePass {
    scores: Vec<search::CoarseScore>,
    estimates: Vec<PairEstimate>,
    /// Each coarse view's content grid, frame t's then frame u's.
    content: [Vec<search::ContentGrid>; 2],
}

/// A view pair that passes τ (at once or once refined), before its scale is fitted.
struct Overlapping {
    /// Indices into the view specs of frames t and u.
    views: (usize, usize),
    initial: (ViewSpec, ViewSpec),
    initial_mu: f64,
    refined: (ViewSpec, ViewSpec),
    estimate: PairEstimate,
}

/// One kept view pair while the run is in progress.
struct Kept {
    t: usize,
    u: usize,
    view_a: usize,
    view_b: usize,
    initial: (ViewSpec, ViewSpec),
    refined: (ViewSpec, ViewSpec),
    estimate: PairEstimate,
    /// μ before refinement.
    initial_mu: f64,
    translation_m: Option<Vector3<f64>>,
    sigma: Option<f64>,
    source: ScaleSource,
    /// The scale came from neighbouring frame pairs.
    borrowed: bool,
    /// The baseline came from the frame graph's averaged positions.
    averaged: bool,
    found_by: FoundBy,
}

impl Miner {
    pub fn new(config: MineConfig) -> Result<Self, MineError> {
        config.validate()?;
        let device: Device = config.device.parse()?;
        let model = huginn_pair::spec::load_pair_model(&config.model, device)?;
        let depth = config
            .depth_model
            .as_deref()
            .map(|s| huginn_pair::spec::load_depth_model(s, device))
            .transpose()?;
        Ok(Self::with_models(config, model, depth))
    }

    /// With models built by the caller (tests use a depth oracle here).
    pub fn with_models(config: MineConfig, model: Box<dyn PairModel>, depth: Option<Box<dyn DepthModel>>) -> Self {
        for warning in config.warnings(depth.is_some()) {
            tracing::warn!("{warning}");
        }
        let tau = config.threshold.unwrap_or_else(|| model.threshold());
        let p = &config.prefilter;
        let coarse = (config.search == SearchMode::Prefilter && p.coarse).then(|| {
            SiftEstimator::new(SiftSettings {
                features: p.coarse_features,
                // The coarse estimator's τ only bounds its guided second look (a translation
                // explaining fewer matches gets one): which combinations deserve a call is
                // decided by `ranked_candidates`, against `coarse_threshold`.
                threshold: p.coarse_second_look_below.max(p.coarse_threshold),
                guided_matching: p.coarse_second_look_below > 0.0,
                ..SiftSettings::default()
            })
            .expect("validated coarse settings")
        });
        Self {
            specs: config.view_specs(),
            coarse_specs: config.coarse_view_specs(),
            chain: BTreeMap::new(),
            peeked: BTreeMap::new(),
            config,
            model,
            coarse,
            depth,
            tau,
            trace: None,
        }
    }

    /// Sends every plan and full call of later runs to `sink` (`None` stops it).
    pub fn set_trace(&mut self, sink: Option<TraceSink>) {
        self.trace = sink;
    }

    pub fn config(&self) -> &MineConfig {
        &self.config
    }

    pub fn model_name(&self) -> String {
        self.model.name()
    }

    fn passes(&self, e: &PairEstimate) -> bool {
        e.pose.is_some() && e.confidence >= self.tau
    }

    /// A failed estimate worth refining anyway: it has a pose, μ reaches the configured share
    /// of τ, and the pose turns b's view towards a's content by more than a degree. Views
    /// that face away from each other by tens of degrees share their content at a slant that
    /// distorts its look; turned to face it, the same frames often pass (refinement's first
    /// candidate is exactly that turn).
    fn is_near_miss(&self, e: &PairEstimate, b: &ViewSpec) -> bool {
        let share = self.config.refine.rescue_from_mu_share;
        let Some(pose) = e
            .pose
            .filter(|_| self.config.refine.enabled && self.config.refine.max_calls > 0 && share < 1.0)
        else {
            return false;
        };
        if e.confidence < share * self.tau {
            return false;
        }
        turned_towards(b, &pose.rotation).is_some()
    }

    /// Mines one video. `progress` is called after each sampled frame and at the end.
    pub fn mine(&mut self, video: &Path, progress: impl FnMut(&Progress)) -> Result<Mined, MineError> {
        self.mine_until(video, progress, &std::sync::atomic::AtomicBool::new(false))
    }

    /// Mines one video unless `stop` is set meanwhile: then it returns [`MineError::Stopped`]
    /// within one batch of model calls (or one frame pair's coarse pass).
    pub fn mine_until(
        &mut self,
        video: &Path,
        mut progress: impl FnMut(&Progress),
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<Mined, MineError> {
        let stopped = || {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                Err(MineError::Stopped)
            } else {
                Ok(())
            }
        };
        self.model.clear_cache();
        self.chain.clear();
        self.peeked.clear();
        if let Some(c) = &mut self.coarse {
            c.clear_cache();
        }
        // Only the prefilter is budgeted; exhaustive mode is the baseline it is held to.
        let p = &self.config.prefilter;
        let mut bank = (self.config.search == SearchMode::Prefilter)
            .then(|| search::CallBank::new(self.config.prefilter_keep, p.most_calls_per_frame_pair, p.carry_calls));
        let reader = VideoReader::open(video)?;
        let (pw, ph) = (reader.info().panorama.width, reader.info().panorama.height);
        let layout_warning = reader.info().panorama.stretched_warning();
        let (ww, wh) = working_size(pw, ph, self.config.working_width);
        let views_per_frame = self.specs.len() * if self.coarse.is_some() { 2 } else { 1 };
        let mut frames = Frames::new(self.config.window, views_per_frame, self.config.propagation.enabled)?;
        let mut frame_rows = Vec::new();
        let mut signatures: Vec<Vec<f32>> = Vec::new();
        let mut kept: Vec<Kept> = Vec::new();
        let mut summary = Summary::default();
        let mut counters = Progress::default();
        for (u, frame) in reader.sample(self.config.rate_fps)?.enumerate() {
            let frame = frame?;
            let pano = working_panorama(frame.image, (ww, wh));
            signatures.push(search::column_signature(
                pano.as_raw(),
                ww as usize,
                wh as usize,
                360,
                30.0,
            ));
            frame_rows.push(FrameRow {
                index: frame.index as u32,
                time_s: frame.time_s,
                width: pw,
                height: ph,
            });
            frames.push(u, pano)?;
            counters.frames_decoded += 1;
            // The frame pairs this frame brings into the window share their calls.
            let batch: Vec<(usize, usize)> = search::pairs_ending_at(u, self.config.window).collect();
            summary.frame_pairs_searched += batch.len();
            let budget = bank.as_mut().map_or((usize::MAX, usize::MAX), |bank| {
                (bank.open_batch(batch.len()), bank.most_per_frame_pair())
            });
            let before = summary.window_calls;
            let plans = self.plan_batch(
                &mut frames,
                &signatures,
                &batch,
                budget,
                FoundBy::Window,
                &mut summary,
                &stopped,
            )?;
            stopped()?;
            let planned: Vec<_> = batch.into_iter().zip(plans).collect();
            for found in self.search_frame_pairs(&mut frames, &planned, FoundBy::Window, &mut summary, &stopped)? {
                counters.pairs_kept += found.len();
                kept.extend(found);
            }
            if let Some(bank) = &mut bank {
                bank.spend(summary.window_calls - before);
            }
            counters.pairs_evaluated = summary.model_calls;
            progress(&counters);
        }

        if self.config.propagation.enabled {
            let mut edges: BTreeSet<(usize, usize)> = kept.iter().map(|k| (k.t, k.u)).collect();
            let mut tried: BTreeSet<(usize, usize)> = BTreeSet::new();
            'rounds: loop {
                let candidates = search::propagation_candidates(&edges, &tried, self.config.window);
                if candidates.is_empty() {
                    break;
                }
                let mut new_edges = false;
                for (t, u) in candidates {
                    if summary.propagation_calls >= self.config.propagation.budget_calls {
                        break 'rounds;
                    }
                    stopped()?;
                    tried.insert((t, u));
                    summary.frame_pairs_searched += 1;
                    let keep = self.config.prefilter_keep;
                    let plan = self.plan_batch(
                        &mut frames,
                        &signatures,
                        &[(t, u)],
                        (keep, keep),
                        FoundBy::Propagation,
                        &mut summary,
                        &stopped,
                    )?;
                    let planned = [((t, u), plan.into_iter().next().unwrap_or_default())];
                    let found = self
                        .search_frame_pairs(&mut frames, &planned, FoundBy::Propagation, &mut summary, &stopped)?
                        .into_iter()
                        .flatten()
                        .collect::<Vec<_>>();
                    if !found.is_empty() {
                        edges.insert((t, u));
                        new_edges = true;
                    }
                    counters.pairs_kept += found.len();
                    kept.extend(found);
                    counters.pairs_evaluated = summary.model_calls;
                    progress(&counters);
                }
                // Stop when a whole round adds no edge.
                if !new_edges {
                    break;
                }
            }
        }
        if self.config.borrow_scale.enabled || self.config.average_scale.enabled {
            graph_scales(&mut kept, &self.config, &mut summary);
        }
        summary.frames = frame_rows.len();
        summary.layout_warning = layout_warning;
        summary.kept = kept.len();
        summary.kept_by_window = kept.iter().filter(|k| k.found_by == FoundBy::Window).count();
        summary.kept_by_propagation = kept.len() - summary.kept_by_window;
        summary.unscaled = kept.iter().filter(|k| k.source == ScaleSource::None).count();
        summary.borrowed_scales = kept.iter().filter(|k| k.borrowed).count();
        summary.averaged_scales = kept.iter().filter(|k| k.averaged).count();
        summary.frame_pairs_kept = kept.iter().map(|k| (k.t, k.u)).collect::<BTreeSet<_>>().len();
        counters.pairs_evaluated = summary.model_calls;
        progress(&counters);
        Ok(self.rows(frame_rows, kept, summary))
    }

    /// Which view combinations of each frame pair in `batch` get a full call: all of them in
    /// exhaustive mode; with the prefilter, the coarse pass's best, the batch sharing `budget`
    /// calls and each frame pair at most `most` ([`search::share_calls`]), ranked again from
    /// each frame pair's first call where `prefilter.rank_again` is on
    /// ([`Miner::rank_again_from_first_calls`]); without a coarse pass the `prefilter_keep`
    /// best aligned by heading per frame pair.
    #[allow(clippy::too_many_arguments)]
    fn plan_batch(
        &mut self,
        frames: &mut Frames,
        signatures: &[Vec<f32>],
        batch: &[(usize, usize)],
        (budget, most): (usize, usize),
        found_by: FoundBy,
        summary: &mut Summary,
        stopped: &dyn Fn() -> Result<(), MineError>,
    ) -> Result<Vec<Vec<(usize, usize)>>, MineError> {
        if self.config.search == SearchMode::Exhaustive {
            return Ok(batch
                .iter()
                .map(|_| search::all_combinations(self.specs.len()))
                .collect());
        }
        let heading = |(t, u): (usize, usize)| search::relative_heading(&signatures[t], &signatures[u]).0;
        if self.coarse.is_none() {
            let keep = self.config.prefilter_keep.min(most);
            return Ok(batch
                .iter()
                .map(|&pair| search::aligned_combinations(&self.config.yaws_deg, heading(pair), keep))
                .collect());
        }
        let mut ranked = Vec::with_capacity(batch.len());
        let mut passes = Vec::with_capacity(batch.len());
        for &(t, u) in batch {
            stopped()?;
            let pass = self.coarse_pass(frames, t, u)?.expect("a coarse pass is configured");
            summary.coarse_estimates += pass.scores.len();
            ranked.push(search::ranked_candidates(
                &self.config.yaws_deg,
                heading((t, u)),
                &pass.scores,
                (
                    self.config.prefilter.coarse_threshold,
                    self.config.prefilter.min_predicted_overlap,
                ),
            ));
            passes.push(pass);
        }
        let mut taken = search::share_calls(&ranked, budget, most);
        if self.config.prefilter.rank_again {
            stopped()?;
            let calls = self.rank_again_from_first_calls(frames, batch, &mut passes, &taken, &mut ranked)?;
            summary.model_calls += calls;
            match found_by {
                FoundBy::Window => summary.window_calls += calls,
                FoundBy::Propagation => summary.propagation_calls += calls,
            }
            taken = search::share_calls(&ranked, budget, most);
        }
        if let Some(trace) = &mut self.trace {
            for (((&frames, pass), candidates), &taken) in batch.iter().zip(&passes).zip(&ranked).zip(&taken) {
                trace(Trace::Planned {
                    frames,
                    scores: &pass.scores,
                    candidates,
                    taken,
                });
            }
        }
        Ok(ranked
            .into_iter()
            .zip(taken)
            .map(|(candidates, n)| candidates.into_iter().take(n).map(|c| c.combination).collect())
            .collect())
    }

    /// The prefilter's second round. Each frame pair of `batch` that the first round gives a
    /// call has its first candidate called now (its peek, kept in `self.peeked` for
    /// [`Miner::search_frame_pairs`], so it is the same call, made once). Where the peek passes
    /// τ, its pose is carried to the panoramas and into every combination, whose coarse samples
    /// are triangulated again with it ([`search::retriangulated`]), and the floor is fitted to
    /// the peek's samples and to those of the combinations whose coarse rotation agrees with
    /// it. Neighbouring frame pairs (u − 1, u) keep their pose with the floor as the unit in
    /// `self.chain`; a frame pair further apart takes its pose and floor height from the chain
    /// of its neighbours where it is whole ([`search::chained_pose`]), else its own. Each frame
    /// pair's combinations are then scored again with the floor
    /// ([`search::predicted_overlap`]) and ranked again ([`search::rank_again`]),
    /// the peek first. Returns the calls made. Why: the coarse pose and the coarse depth, which
    /// leaves out the ground, are where the first round's ranking goes wrong; on the nine
    /// calibration scenes the true pose and depth would find 356 of the 376 true pairs against
    /// 337, this round finds 346 at the same calls (docs/MEASUREMENTS.md).
    fn rank_again_from_first_calls(
        &mut self,
        frames: &mut Frames,
        batch: &[(usize, usize)],
        passes: &mut [CoarsePass],
        taken: &[usize],
        ranked: &mut [Vec<search::Candidate>],
    ) -> Result<usize, MineError> {
        let firsts: Vec<(usize, (usize, usize))> = ranked
            .iter()
            .enumerate()
            .filter(|(k, _)| taken[*k] >= 1)
            .filter_map(|(k, candidates)| candidates.first().map(|c| (k, c.combination)))
            .collect();
        let mut views = Vec::with_capacity(firsts.len());
        for &(k, combination) in &firsts {
            views.extend(combination_views(frames, batch[k], &self.specs, &[combination])?);
        }
        let pairs: Vec<(&View, &View)> = views.iter().map(|(a, b)| (a, b)).collect();
        let peeks = self.model.estimate_batch(&pairs)?;
        drop(pairs);
        let p = &self.config.prefilter;
        let (agreement_deg, radius_px, min_overlap) =
            (p.rank_again_agreement_deg, p.floor_radius_px, p.min_predicted_overlap);
        // The floor in units of the baseline: a camera height of 1 makes the scale 1 / height.
        let unit_floor = FloorFit {
            camera_height_m: 1.0,
            ..FloorFit::default()
        };
        let combinations = search::all_combinations(self.coarse_specs.len());
        let mut own: BTreeMap<usize, search::PanoramaPose> = BTreeMap::new();
        for (&(k, (i, j)), (peek, (view_a, _))) in firsts.iter().zip(peeks.into_iter().zip(&views)) {
            let passed = self.passes(&peek);
            if let Some(pose) = peek.pose.filter(|_| passed)
                && let Some(translation) = pose.translation
            {
                let (pano_a, pano_b) = (self.specs[i].pano_from_camera(), self.specs[j].pano_from_camera());
                let rotation = pano_b * pose.rotation * pano_a.inverse();
                let direction = (pano_b * translation).normalize();
                let mut candidates = huginn_core::scale::floor_candidates(
                    &peek.depth_samples,
                    &view_a.spec.intrinsics(),
                    &view_a.spec.pano_from_camera(),
                    &unit_floor,
                );
                for (estimate, &(ci, cj)) in passes[k].estimates.iter().zip(&combinations) {
                    let (a, b) = (&self.coarse_specs[ci], &self.coarse_specs[cj]);
                    let carried = carried_into(a, b, &rotation, &direction);
                    if let Some(coarse) = estimate.pose
                        && let Some(coarse_translation) = coarse.translation
                        && (carried.0.inverse() * coarse.rotation).angle().to_degrees() <= agreement_deg
                    {
                        let samples = search::retriangulated(
                            &estimate.depth_samples,
                            (a, b),
                            (&coarse.rotation, &coarse_translation),
                            (&carried.0, &carried.1),
                        );
                        candidates.extend(huginn_core::scale::floor_candidates(
                            &samples,
                            &a.intrinsics(),
                            &a.pano_from_camera(),
                            &unit_floor,
                        ));
                    }
                }
                let floor_height = huginn_core::scale::fit_floor(&candidates, &unit_floor).map(|fit| 1.0 / fit.sigma);
                let (t, u) = batch[k];
                if u == t + 1
                    && let Some(height) = floor_height
                {
                    self.chain.insert(u, (rotation, direction / height));
                }
                own.insert(
                    k,
                    search::PanoramaPose {
                        rotation,
                        direction,
                        floor_height,
                    },
                );
            }
            self.peeked.insert((batch[k], (i, j)), peek);
        }
        drop(views);
        for &(k, first) in &firsts {
            let (t, u) = batch[k];
            let chained = (u > t + 1).then(|| search::chained_pose(&self.chain, t, u)).flatten();
            let Some(pose) = chained.or_else(|| own.get(&k).copied()) else {
                // No better pose: the first round's ranking stands, the peek (its first) kept.
                if let Some(c) = ranked[k].first_mut() {
                    (c.predicted_to_overlap, c.matches) = (true, f64::INFINITY);
                }
                continue;
            };
            let floor = pose.floor_height.map(|height| search::Floor { height, radius_px });
            let pass = &mut passes[k];
            for ((score, estimate), &(i, j)) in pass.scores.iter_mut().zip(&pass.estimates).zip(&combinations) {
                let Some(coarse) = estimate.pose else { continue };
                let (a, b) = (&self.coarse_specs[i], &self.coarse_specs[j]);
                let (rotation, translation) = carried_into(a, b, &pose.rotation, &pose.direction);
                let samples = match coarse.translation {
                    Some(coarse_translation) => search::retriangulated(
                        &estimate.depth_samples,
                        (a, b),
                        (&coarse.rotation, &coarse_translation),
                        (&rotation, &translation),
                    ),
                    None => Vec::new(),
                };
                score.predicted_overlap = search::predicted_overlap(
                    a,
                    b,
                    &rotation,
                    Some(&translation),
                    &samples,
                    (&pass.content[0][i], &pass.content[1][j]),
                    floor,
                );
            }
            let n = self.coarse_specs.len();
            search::rank_again(
                &mut ranked[k],
                first,
                |(i, j)| pass.scores[i * n + j].predicted_overlap,
                min_overlap,
            );
        }
        Ok(firsts.len())
    }

    /// Evaluates the planned view combinations of each frame pair (t < u) of a batch, refines,
    /// scales and filters; returns what each frame pair keeps, in the batch's order. The
    /// batch's first calls go to the model as one batch, and so does each round of all their
    /// refinements: a new frame's frame pairs together fill the cores or a GPU batch where one
    /// frame pair's few calls cannot. What a frame pair keeps does not depend on the others in
    /// its batch, since a model's batch gives what its pairs give one at a time.
    fn search_frame_pairs(
        &mut self,
        frames: &mut Frames,
        planned: &[PlannedFramePair],
        found_by: FoundBy,
        summary: &mut Summary,
        stopped: &dyn Fn() -> Result<(), MineError>,
    ) -> Result<Vec<Vec<Kept>>, MineError> {
        // The prefilter's second round has made some of the planned calls already (and
        // counted them); the rest go to the model now, as one batch.
        let mut known: Vec<Option<PairEstimate>> = Vec::new();
        let mut views = Vec::new();
        for (frame_pair, combinations) in planned {
            for &combination in combinations {
                let peeked = self.peeked.remove(&(*frame_pair, combination));
                if peeked.is_none() {
                    views.extend(combination_views(frames, *frame_pair, &self.specs, &[combination])?);
                }
                known.push(peeked);
            }
        }
        // A peek the second plan left out (none does: each stays its frame pair's first) was
        // still a call, counted when it was made.
        self.peeked.clear();
        let pairs: Vec<(&View, &View)> = views.iter().map(|(a, b)| (a, b)).collect();
        let new_estimates = self.model.estimate_batch(&pairs)?;
        drop(pairs);
        drop(views);
        summary.model_calls += new_estimates.len();
        match found_by {
            FoundBy::Window => summary.window_calls += new_estimates.len(),
            FoundBy::Propagation => summary.propagation_calls += new_estimates.len(),
        }
        let mut new_estimates = new_estimates.into_iter();
        let estimates: Vec<PairEstimate> = known
            .into_iter()
            .map(|known| known.or_else(|| new_estimates.next()))
            .collect::<Option<_>>()
            .ok_or_else(|| MineError::Internal("the model returned fewer estimates than pairs".into()))?;
        // Refine every overlapping combination first: the camera-height prior pools the floor
        // seen by all of a frame pair's view pairs.
        let mut estimates = estimates.into_iter();
        let (mut to_refine, mut starts) = (Vec::new(), Vec::new());
        for (k, (frame_pair, combinations)) in planned.iter().enumerate() {
            // `zip` asks the combinations first, so the estimates stay aligned across frame pairs.
            for (&(i, j), estimate) in combinations.iter().zip(estimates.by_ref()) {
                let passed = self.passes(&estimate);
                if let Some(trace) = &mut self.trace {
                    trace(Trace::Estimated {
                        frames: *frame_pair,
                        combination: (i, j),
                        mu: estimate.confidence,
                        passed,
                    });
                }
                let initial = (self.specs[i], self.specs[j]);
                if passed || self.is_near_miss(&estimate, &initial.1) {
                    to_refine.push((k, (i, j), initial, estimate.confidence, passed));
                    starts.push((*frame_pair, initial, estimate));
                }
            }
        }
        let refined = self.refine_all(frames, starts, stopped)?;
        let mut overlapping: Vec<Vec<Overlapping>> = planned.iter().map(|_| Vec::new()).collect();
        for ((k, views, initial, initial_mu, passed), (refined, estimate, calls)) in to_refine.into_iter().zip(refined)
        {
            summary.model_calls += calls;
            match found_by {
                FoundBy::Window => summary.refinement_calls += calls,
                FoundBy::Propagation => summary.propagation_calls += calls,
            }
            if !self.passes(&estimate) {
                // A near miss that turning the views did not lift over τ.
                continue;
            }
            summary.overlapping += 1;
            if !passed {
                summary.rescued += 1;
            }
            overlapping[k].push(Overlapping {
                views,
                initial,
                initial_mu,
                refined,
                estimate,
            });
        }
        planned
            .iter()
            .zip(overlapping)
            .map(|((frame_pair, _), overlapping)| self.keep(frames, *frame_pair, overlapping, found_by, summary))
            .collect()
    }

    /// Scales a frame pair's overlapping view pairs and keeps those with a metric baseline of
    /// at least `min_translation_m`.
    fn keep(
        &mut self,
        frames: &mut Frames,
        (t, u): (usize, usize),
        overlapping: Vec<Overlapping>,
        found_by: FoundBy,
        summary: &mut Summary,
    ) -> Result<Vec<Kept>, MineError> {
        let floor = FloorFit {
            camera_height_m: self.config.camera_height_m,
            ..FloorFit::default()
        };
        let pool_floor = self.depth.is_none() && self.config.pool_floor_per_frame_pair;
        let pooled = pool_floor
            .then(|| pooled_floor_scale(overlapping.iter().map(|o| (&o.refined.0, &o.estimate)), &floor))
            .flatten();
        let mut out = Vec::new();
        for Overlapping {
            views: (i, j),
            initial,
            initial_mu,
            refined,
            estimate,
        } in overlapping
        {
            let scale = if pool_floor {
                pooled
            } else {
                let view_a = frames.view(t, &refined.0)?;
                huginn_pair::scale::fit_scale(&estimate, &view_a, self.depth.as_deref_mut(), &floor)?
            };
            let translation = estimate.pose.and_then(|p| p.translation);
            let (translation_m, sigma, source) = match (translation, scale) {
                (Some(t), Some(s)) => (Some(t * s.sigma), Some(s.sigma), stored_source(s.source)),
                _ => (None, None, ScaleSource::None),
            };
            // No baseline at all (a pure rotation) or a metric one under the minimum: the pair
            // teaches a view-synthesis model nothing.
            let too_close =
                translation.is_none() || translation_m.is_some_and(|t| t.norm() < self.config.min_translation_m);
            if too_close {
                summary.near_duplicates += 1;
                continue;
            }
            // The samples served the scale fit; a kept pair lives until the video ends, so
            // holding them would make memory grow with the video's length.
            let mut estimate = estimate;
            estimate.depth_samples = Vec::new();
            out.push(Kept {
                t,
                u,
                view_a: i,
                view_b: j,
                initial,
                refined,
                estimate,
                initial_mu,
                translation_m,
                sigma,
                source,
                borrowed: false,
                averaged: false,
                found_by,
            });
        }
        Ok(out)
    }

    /// The coarse pass over every combination of frames t and u: explained matches and the
    /// overlap the coarse pose predicts, both 0 where the estimator found no pose, with the
    /// estimates and content grids they came from. `None` without a coarse pass.
    fn coarse_pass(&mut self, frames: &mut Frames, t: usize, u: usize) -> Result<Option<CoarsePass>, MineError> {
        let Some(coarse) = &mut self.coarse else {
            return Ok(None);
        };
        let min_contrast = self.config.prefilter.min_cell_contrast;
        let combinations = search::all_combinations(self.coarse_specs.len());
        let views = combination_views(frames, (t, u), &self.coarse_specs, &combinations)?;
        let pairs: Vec<(&View, &View)> = views.iter().map(|(a, b)| (a, b)).collect();
        // Each view's content grid once (4 views a frame), not once per combination it is in.
        let mut content = [Vec::new(), Vec::new()];
        for (grids, k) in content.iter_mut().zip([t, u]) {
            for spec in &self.coarse_specs {
                grids.push(search::ContentGrid::of_image(
                    &frames.view(k, spec)?.image,
                    min_contrast,
                ));
            }
        }
        let estimates = coarse.estimate_batch(&pairs)?;
        let scores = estimates
            .iter()
            .zip(&pairs)
            .zip(&combinations)
            .map(|((e, (a, b)), &(i, j))| match e.pose {
                Some(pose) => search::CoarseScore {
                    matches: e.confidence,
                    predicted_overlap: search::predicted_overlap(
                        &a.spec,
                        &b.spec,
                        &pose.rotation,
                        pose.translation.as_ref(),
                        &e.depth_samples,
                        (&content[0][i], &content[1][j]),
                        None,
                    ),
                },
                None => search::CoarseScore::default(),
            })
            .collect();
        Ok(Some(CoarsePass {
            scores,
            estimates,
            content,
        }))
    }

    /// Maximises μ over yaw and pitch of both views of each start (the frame pair, its views
    /// and their first estimate) within the call budget ([`Refinement`]), the searches side by
    /// side: each round's calls, one per search, go to the model as one batch, which spreads
    /// them over the cores (or one GPU batch) where one search's calls, each waiting on the
    /// last, cannot be. Each search sees only its own results, so it ends where it would alone.
    /// Returns each start's best views, their estimate and the calls it made.
    #[allow(clippy::type_complexity)]
    fn refine_all(
        &mut self,
        frames: &mut Frames,
        starts: Vec<((usize, usize), (ViewSpec, ViewSpec), PairEstimate)>,
        stopped: &dyn Fn() -> Result<(), MineError>,
    ) -> Result<Vec<((ViewSpec, ViewSpec), PairEstimate, usize)>, MineError> {
        let budget = if self.config.refine.enabled {
            self.config.refine.max_calls
        } else {
            0
        };
        let (step_deg, first_turn) = (self.config.refine.step_deg, self.config.refine.first_turn);
        let mut searches: Vec<((usize, usize), Refinement)> = starts
            .into_iter()
            .map(|(frame_pair, views, first)| (frame_pair, Refinement::new(views, first, step_deg, first_turn)))
            .collect();
        for _ in 0..budget {
            if searches.is_empty() {
                break;
            }
            stopped()?;
            let proposed: Vec<((usize, usize), (ViewSpec, ViewSpec))> = searches
                .iter_mut()
                .map(|(frame_pair, search)| (*frame_pair, search.next_views()))
                .collect();
            let views = proposed
                .iter()
                .map(|((t, u), (a, b))| Ok((frames.view(*t, a)?, frames.view(*u, b)?)))
                .collect::<Result<Vec<_>, MineError>>()?;
            let pairs: Vec<(&View, &View)> = views.iter().map(|(a, b)| (a, b)).collect();
            let estimates = self.model.estimate_batch(&pairs)?;
            for (((_, search), (_, views)), estimate) in searches.iter_mut().zip(proposed).zip(estimates) {
                let passes = self.passes(&estimate);
                search.record(views, estimate, passes);
            }
        }
        Ok(searches
            .into_iter()
            .map(|(_, s)| (s.best_views, s.best, budget))
            .collect())
    }

    fn rows(&self, frames: Vec<FrameRow>, kept: Vec<Kept>, mut summary: Summary) -> Mined {
        let angles = |s: &ViewSpec| Angles {
            yaw_deg: s.yaw_deg,
            pitch_deg: s.pitch_deg,
        };
        let model_name = self.model.name();
        let mut gains = Vec::new();
        // Each frame pair's view pairs (indices into `kept`), and whether each agrees with its
        // frame pair's largest agreeing group: found once, for the rows and the frame poses.
        let by_frames = agreeing_by_frame_pair(&kept, self.config.frame_pose_agreement_deg);
        let mut agrees = vec![false; kept.len()];
        for (list, agreeing) in by_frames.values() {
            for (&n, &a) in list.iter().zip(agreeing) {
                agrees[n] = a;
            }
        }
        summary.disagreeing_view_pairs = agrees.iter().filter(|&&a| !a).count();
        let pairs: Vec<PairRow> = kept
            .iter()
            .zip(&agrees)
            .map(|(k, &agrees_with_frame_pair)| {
                let refined = k.refined != k.initial;
                if refined {
                    gains.push(k.estimate.confidence - k.initial_mu);
                }
                let pose = k.estimate.pose.expect("kept pairs have a pose");
                PairRow {
                    frame_a: frames[k.t].index,
                    frame_b: frames[k.u].index,
                    view_a: k.view_a as u16,
                    view_b: k.view_b as u16,
                    time_a_s: frames[k.t].time_s,
                    time_b_s: frames[k.u].time_s,
                    a: angles(&k.refined.0),
                    b: angles(&k.refined.1),
                    initial_a: angles(&k.initial.0),
                    initial_b: angles(&k.initial.1),
                    fov_deg: k.refined.0.fov_deg,
                    size_px: k.refined.0.width,
                    mu: k.estimate.confidence,
                    rotation: Quaternion::from_rotation(&pose.rotation),
                    translation_m: k.translation_m.map(Into::into),
                    // Kept pairs all have a baseline (pure rotations are dropped), so even a
                    // pair with no scale keeps its direction.
                    translation_direction: pose.translation.and_then(|t| t.try_normalize(0.0)).map(Into::into),
                    sigma: k.sigma,
                    scale_source: k.source,
                    scale_borrowed: k.borrowed,
                    found_by: k.found_by,
                    refined,
                    agrees_with_frame_pair,
                    model_name: model_name.clone(),
                    model_version: env!("CARGO_PKG_VERSION").into(),
                }
            })
            .collect();
        summary.refined = gains.len();
        summary.mean_mu_gain_from_refinement = if gains.is_empty() {
            0.0
        } else {
            gains.iter().sum::<f64>() / gains.len() as f64
        };
        let frame_pairs = by_frames
            .iter()
            .map(|(&(t, u), (list, agreeing))| {
                let members: Vec<&Kept> = list.iter().map(|&n| &kept[n]).collect();
                frame_pair(frames[t].index, frames[u].index, &members, agreeing)
            })
            .collect();
        Mined {
            frames,
            pairs,
            frame_pairs,
            summary,
        }
    }
}

/// The size mining cuts views from: a panorama wider than `working_width` is scaled to
/// `working_width` × `working_width / 2`, any other is used as it is.
pub fn working_size(width: u32, height: u32, working_width: u32) -> (u32, u32) {
    if width > working_width {
        (working_width, working_width / 2)
    } else {
        (width, height)
    }
}

/// A decoded panorama at the size mining cuts its views from (`working_size` of the stream's
/// panorama size), so that whatever else cuts a stored pair's views (`huginn export`) gets
/// the pixels its pose was estimated on.
pub fn working_panorama(panorama: image::RgbImage, (width, height): (u32, u32)) -> image::RgbImage {
    if panorama.dimensions() == (width, height) {
        panorama
    } else {
        image::imageops::resize(&panorama, width, height, image::imageops::FilterType::Triangle)
    }
}

/// Refinement keeps pitch within ±60°: beyond it the views face the sky or the floor.
fn clamp_pitch(pitch_deg: f64) -> f64 {
    pitch_deg.clamp(-60.0, 60.0)
}

/// View b turned towards a's content by the estimated rotation (b from a), pitch clamped;
/// `None` when that turns it by a degree or less. Refinement's first candidate, and what makes
/// a failed estimate a near miss worth refining.
fn turned_towards(b: &ViewSpec, rotation_b_from_a: &nalgebra::Rotation3<f64>) -> Option<ViewSpec> {
    let (yaw, pitch) = search::turn_towards(b, rotation_b_from_a);
    let mut turned = *b;
    (turned.yaw_deg, turned.pitch_deg) = (yaw, clamp_pitch(pitch));
    turned_by_more_than_a_degree(b, &turned).then_some(turned)
}

/// Whether `to` looks more than a degree away from `from` in yaw or pitch: a smaller turn
/// would spend a call on what the model has already seen.
fn turned_by_more_than_a_degree(from: &ViewSpec, to: &ViewSpec) -> bool {
    search::wrap_deg(to.yaw_deg - from.yaw_deg).abs() > 1.0 || (to.pitch_deg - from.pitch_deg).abs() > 1.0
}

/// Both views turned towards the content their estimate says they share, pitches clamped;
/// `None` without a translation or enough shared samples ([`search::turn_towards_shared`]),
/// or when that moves neither view by more than a degree.
fn turned_towards_shared(views: &(ViewSpec, ViewSpec), estimate: &PairEstimate) -> Option<(ViewSpec, ViewSpec)> {
    let pose = estimate.pose?;
    let ((yaw_a, pitch_a), (yaw_b, pitch_b)) = search::turn_towards_shared(
        &views.0,
        &views.1,
        &pose.rotation,
        &pose.translation?,
        &estimate.depth_samples,
    )?;
    let (mut a, mut b) = *views;
    (a.yaw_deg, a.pitch_deg) = (yaw_a, clamp_pitch(pitch_a));
    (b.yaw_deg, b.pitch_deg) = (yaw_b, clamp_pitch(pitch_b));
    (turned_by_more_than_a_degree(&views.0, &a) || turned_by_more_than_a_degree(&views.1, &b)).then_some((a, b))
}

/// One view pair's refinement between calls: first the views turned as `refine.first_turn`
/// says (b towards a's content by the estimated rotation, or both towards what they share),
/// then a coordinate search (yaw b, pitch b, yaw a, pitch a, each ±step)
/// whose step halves after eight moves without improvement. Kept as a state rather than a
/// loop so that many searches can share each round's model batch ([`Miner::refine_all`]).
struct Refinement {
    best_views: (ViewSpec, ViewSpec),
    best: PairEstimate,
    turned: Option<(ViewSpec, ViewSpec)>,
    step_deg: f64,
    axis: usize,
    since_improvement: usize,
}

impl Refinement {
    fn new(start: (ViewSpec, ViewSpec), first: PairEstimate, step_deg: f64, first_turn: FirstTurn) -> Self {
        let parallel = || {
            first
                .pose
                .and_then(|pose| turned_towards(&start.1, &pose.rotation))
                .map(|b| (start.0, b))
        };
        let turned = match first_turn {
            FirstTurn::Parallel => parallel(),
            FirstTurn::SharedContent => turned_towards_shared(&start, &first).or_else(parallel),
        };
        Self {
            best_views: start,
            best: first,
            turned,
            step_deg,
            axis: 0,
            since_improvement: 0,
        }
    }

    /// The views the next call should estimate.
    fn next_views(&mut self) -> (ViewSpec, ViewSpec) {
        if let Some(turned) = self.turned.take() {
            return turned;
        }
        let (mut a, mut b) = self.best_views;
        let sign = if self.axis.is_multiple_of(2) { 1.0 } else { -1.0 };
        let step = sign * self.step_deg;
        match (self.axis / 2) % 4 {
            0 => b.yaw_deg = search::wrap_deg(b.yaw_deg + step),
            1 => b.pitch_deg = clamp_pitch(b.pitch_deg + step),
            2 => a.yaw_deg = search::wrap_deg(a.yaw_deg + step),
            _ => a.pitch_deg = clamp_pitch(a.pitch_deg + step),
        }
        self.axis += 1;
        self.since_improvement += 1;
        if self.since_improvement >= 8 {
            self.step_deg /= 2.0;
            self.since_improvement = 0;
        }
        (a, b)
    }

    /// Takes the estimate of the views [`Refinement::next_views`] gave: the new best when it
    /// passes τ with a higher μ.
    fn record(&mut self, views: (ViewSpec, ViewSpec), estimate: PairEstimate, passes: bool) {
        if passes && estimate.confidence > self.best.confidence {
            self.best_views = views;
            self.best = estimate;
            self.since_improvement = 0;
        }
    }
}

/// A panorama pose (`x_u = R·x_t + t`) carried into the view cameras of `a` (frame t's) and
/// `b` (frame u's): their relative rotation and translation, the translation's length kept.
fn carried_into(
    a: &ViewSpec,
    b: &ViewSpec,
    rotation: &Rotation3<f64>,
    translation: &Vector3<f64>,
) -> (Rotation3<f64>, Vector3<f64>) {
    let camera_b = b.camera_from_pano();
    (camera_b * rotation * a.pano_from_camera(), camera_b * translation)
}

/// The views of frames t and u that `combinations` pair up, `specs` giving each index's view.
fn combination_views(
    frames: &mut Frames,
    (t, u): (usize, usize),
    specs: &[ViewSpec],
    combinations: &[(usize, usize)],
) -> Result<Vec<(View, View)>, MineError> {
    combinations
        .iter()
        .map(|&(i, j)| Ok((frames.view(t, &specs[i])?, frames.view(u, &specs[j])?)))
        .collect()
}

/// One camera-height scale for all view pairs of a frame pair: their views share the two
/// camera centres, so every pose with a translation (`|t| = 1` in its own unit) has the same
/// unit, and their floor samples, placed in frame t's level panorama, form one larger floor.
fn pooled_floor_scale<'a>(
    view_pairs: impl Iterator<Item = (&'a ViewSpec, &'a PairEstimate)>,
    floor: &FloorFit,
) -> Option<huginn_core::scale::ScaleFit> {
    let mut candidates = Vec::new();
    for (a, estimate) in view_pairs {
        if estimate.pose.is_some_and(|p| p.translation.is_some()) {
            candidates.extend(huginn_core::scale::floor_candidates(
                &estimate.depth_samples,
                &a.intrinsics(),
                &a.pano_from_camera(),
                floor,
            ));
        }
    }
    huginn_core::scale::fit_floor(&candidates, floor)
}

/// The panorama-to-panorama pose of a frame pair from its view pairs. A view pair's
/// `x_b = R·x_a + t` becomes, in the panoramas' frames (`x_p = P·x_camera`),
/// `x_pu = (P_b·R·P_aᵀ)·x_pt + P_b·t`. Over the view pairs that agree on `P_b·R·P_aᵀ`
/// ([`agreeing_view_pairs`]), rotations are averaged as μ-weighted quaternions, metric
/// translations as a μ-weighted mean, and so are the translations' directions (every view
/// pair has one, in its own unit).
struct PanoPose {
    rotation: Rotation3<f64>,
    /// Metric translation, mean σ and where the scale came from, if any view pair has one.
    metric: Option<(Vector3<f64>, f64, ScaleSource)>,
    /// Unit direction of the translation; `None` if the directions cancel out.
    direction: Option<Vector3<f64>>,
    /// The agreeing view pairs' total μ: how much the rotation rests on.
    weight: f64,
}

/// A view pair's rotation between the panoramas: `P_b·R·P_aᵀ`.
fn pano_rotation(views: &(ViewSpec, ViewSpec), estimate: &PairEstimate) -> Option<Rotation3<f64>> {
    let pose = estimate.pose?;
    Some(views.1.pano_from_camera() * pose.rotation * views.0.pano_from_camera().inverse())
}

/// Which view pairs (refined views and estimate) of one frame pair agree on its panorama
/// rotation (`huginn_core::consensus::agreeing_rotations_with_prior`, weighted by μ, a tie in
/// count going to the group that `prior` bears out); a view pair with no pose agrees with
/// nothing.
fn agreeing_view_pairs<'a>(
    view_pairs: impl Iterator<Item = (&'a (ViewSpec, ViewSpec), &'a PairEstimate)>,
    max_deg: f64,
    prior: Option<&Rotation3<f64>>,
) -> Vec<bool> {
    let rotations: Vec<Option<(Rotation3<f64>, f64)>> = view_pairs
        .map(|(views, estimate)| pano_rotation(views, estimate).map(|r| (r, estimate.confidence.max(1e-9))))
        .collect();
    let posed: Vec<(Rotation3<f64>, f64)> = rotations.iter().flatten().copied().collect();
    let mut group = huginn_core::consensus::agreeing_rotations_with_prior(&posed, max_deg, prior).into_iter();
    rotations
        .iter()
        .map(|r| r.is_some() && group.next().unwrap_or(false))
        .collect()
}

/// [`agreeing_view_pairs`] of one frame pair's kept pairs, a tie in count settled by `prior`.
fn agreeing_kept(list: &[&Kept], agreement_deg: f64, prior: Option<&Rotation3<f64>>) -> Vec<bool> {
    agreeing_view_pairs(list.iter().map(|k| (&k.refined, &k.estimate)), agreement_deg, prior)
}

/// Each frame pair's kept pairs (indices into `kept`) and whether each agrees with its frame
/// pair's largest agreeing group ([`agreeing_kept`]). Neighbouring frame pairs (u − 1, u) are
/// decided first; a frame pair further apart settles a tie in count by its neighbours'
/// rotations chained from t to u (`huginn_core::consensus::chained_rotation`), evidence
/// independent of its own view pairs.
fn agreeing_by_frame_pair(kept: &[Kept], agreement_deg: f64) -> BTreeMap<(usize, usize), (Vec<usize>, Vec<bool>)> {
    let mut by_frames: BTreeMap<(usize, usize), Vec<usize>> = BTreeMap::new();
    for (n, k) in kept.iter().enumerate() {
        by_frames.entry((k.t, k.u)).or_default().push(n);
    }
    let members = |list: &[usize]| list.iter().map(|&n| &kept[n]).collect::<Vec<_>>();
    let mut steps = BTreeMap::new();
    let mut out = BTreeMap::new();
    for (&(t, u), list) in by_frames.iter().filter(|((t, u), _)| *u == t + 1) {
        let view_pairs = members(list);
        let agreeing = agreeing_kept(&view_pairs, agreement_deg, None);
        steps.insert(u, pano_pose(&view_pairs, &agreeing).rotation);
        out.insert((t, u), (list.clone(), agreeing));
    }
    for (&(t, u), list) in by_frames.iter().filter(|((t, u), _)| *u > t + 1) {
        let prior = huginn_core::consensus::chained_rotation(&steps, t, u);
        let agreeing = agreeing_kept(&members(list), agreement_deg, prior.as_ref());
        out.insert((t, u), (list.clone(), agreeing));
    }
    out
}

/// The frame pair's pose over the view pairs of `list` that agree on its rotation
/// (`agreeing`, one per view pair, from [`agreeing_kept`]).
fn pano_pose(list: &[&Kept], agreeing: &[bool]) -> PanoPose {
    let mut q_sum = nalgebra::Vector4::zeros();
    let mut weight = 0.0;
    let mut reference: Option<UnitQuaternion<f64>> = None;
    let (mut t_sum, mut t_weight, mut sigma_sum) = (Vector3::zeros(), 0.0, 0.0);
    let mut direction_sum = Vector3::zeros();
    let mut source = ScaleSource::None;
    for (k, _) in list.iter().zip(agreeing).filter(|(_, a)| **a) {
        let pose = k.estimate.pose.expect("kept pairs have a pose");
        let pb = k.refined.1.pano_from_camera();
        let r = pano_rotation(&k.refined, &k.estimate).expect("kept pairs have a pose");
        let q = UnitQuaternion::from_rotation_matrix(&r);
        let q = match reference {
            Some(first) if first.coords.dot(&q.coords) < 0.0 => UnitQuaternion::new_unchecked(-q.into_inner()),
            None => {
                reference = Some(q);
                q
            }
            _ => q,
        };
        let w = k.estimate.confidence.max(1e-9);
        q_sum += q.coords * w;
        weight += w;
        if let Some(t) = pose.translation.and_then(|t| t.try_normalize(0.0)) {
            direction_sum += (pb * t) * w;
        }
        if let (Some(t), Some(s)) = (k.translation_m, k.sigma) {
            t_sum += (pb * t) * w;
            sigma_sum += s * w;
            t_weight += w;
            source = k.source;
        }
    }
    let mean = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q_sum));
    PanoPose {
        rotation: mean.to_rotation_matrix(),
        metric: (t_weight > 0.0).then(|| (t_sum / t_weight, sigma_sum / t_weight, source)),
        direction: direction_sum.try_normalize(1e-12),
        weight,
    }
}

fn frame_pair(frame_a: u32, frame_b: u32, list: &[&Kept], agreeing: &[bool]) -> FramePairRow {
    let pose = pano_pose(list, agreeing);
    FramePairRow {
        frame_a,
        frame_b,
        rotation: Quaternion::from_rotation(&pose.rotation),
        translation_m: pose.metric.map(|(t, _, _)| t.into()),
        // With metres, the metric mean's own direction (the mean of the directions can differ
        // from it where the view pairs' scales do); without, the mean of the directions.
        translation_direction: match pose.metric {
            Some((t, _, _)) => t.try_normalize(0.0),
            None => pose.direction,
        }
        .map(Into::into),
        sigma: pose.metric.map(|(_, s, _)| s),
        scale_source: pose.metric.map_or(ScaleSource::None, |(_, _, source)| source),
        // All of a frame pair's view pairs borrow its scale, or none.
        scale_borrowed: list.iter().any(|k| k.borrowed),
        view_pairs: list.len() as u32,
    }
}

/// Scales from the frame graph, both over the frame pairs' poses as fitted:
/// * `average_scale`: every frame pair that the fitted poses' averaged positions place
///   (`huginn_core::graph::averaged_scales`) takes its baseline from them, fitted or not;
/// * `borrow_scale`: a frame pair still without a scale borrows one along chains of fitted
///   frame pairs (`huginn_core::scale::chained_scales`).
///
/// Every view pair of the frame pair gets the baseline along its own translation. A baseline
/// under `min_translation_m` makes its view pairs near-duplicates, dropped as the others are.
fn graph_scales(kept: &mut Vec<Kept>, config: &MineConfig, summary: &mut Summary) {
    let by_frames = agreeing_by_frame_pair(kept, config.frame_pose_agreement_deg);
    let mut poses = Vec::new();
    let mut weights = Vec::new();
    let mut members = Vec::new();
    for (&frames, (list, agreeing)) in &by_frames {
        let view_pairs: Vec<&Kept> = list.iter().map(|&n| &kept[n]).collect();
        let pose = pano_pose(&view_pairs, agreeing);
        let (translation, metric) = match (pose.metric, pose.direction) {
            (Some((t, _, ScaleSource::DepthModel)), _) => (t, Some(CoreScaleSource::DepthModel)),
            (Some((t, _, ScaleSource::CameraHeight)), _) => (t, Some(CoreScaleSource::CameraHeight)),
            (None, Some(direction)) => (direction, None),
            // A scale from elsewhere (the truth, in tests) is neither lent nor replaced.
            _ => continue,
        };
        poses.push(huginn_core::scale::FramePose {
            frames,
            rotation: pose.rotation,
            translation,
            metric,
        });
        weights.push(pose.weight.max(1e-9));
        members.push(list.clone());
    }
    let averaged = if config.average_scale.enabled {
        let graph = huginn_core::graph::averaged_graph(&poses, &weights, &config.average_scale.settings());
        summary.fits_left_out = graph.fits_left_out.len();
        summary.frames_placed_by_directions = graph.frames_placed;
        graph.scales
    } else {
        vec![None; poses.len()]
    };
    let chained = if config.borrow_scale.enabled {
        huginn_core::scale::chained_scales(&poses, &config.borrow_scale.chain_settings())
    } else {
        vec![None; poses.len()]
    };
    let mut drop = vec![false; kept.len()];
    for (((pose, averaged), chained), list) in poses.iter().zip(&averaged).zip(&chained).zip(&members) {
        // The pose's translation is metric where fitted and a unit direction where not, so
        // σ times its length is the baseline in metres.
        tracing::debug!(
            frames = ?pose.frames,
            fitted_m = pose.metric.map(|_| pose.translation.norm()),
            averaged_m = averaged.map(|a| a.sigma * pose.translation.norm()),
            chained_m = chained.map(|c| c.sigma * pose.translation.norm()),
            "frame pair baseline"
        );
        let (baseline_m, source, from_average) = match (averaged, chained) {
            (Some(a), _) => (a.sigma * pose.translation.norm(), a.source, true),
            (None, Some(c)) => (c.sigma * pose.translation.norm(), c.source, false),
            (None, None) => continue,
        };
        let fitted = pose.metric.is_some();
        for &n in list {
            let k = &mut kept[n];
            let Some(t) = k.estimate.pose.and_then(|p| p.translation) else {
                continue;
            };
            if baseline_m < config.min_translation_m {
                drop[n] = true;
                summary.near_duplicates += 1;
                continue;
            }
            let sigma = baseline_m / t.norm();
            k.translation_m = Some(t * sigma);
            k.sigma = Some(sigma);
            k.source = stored_source(source);
            k.borrowed = !fitted;
            k.averaged = from_average;
        }
    }
    let mut dropped = drop.into_iter();
    kept.retain(|_| !dropped.next().unwrap_or(false));
}

/// A fitted scale's source as the store names it.
fn stored_source(source: CoreScaleSource) -> ScaleSource {
    match source {
        CoreScaleSource::DepthModel => ScaleSource::DepthModel,
        CoreScaleSource::CameraHeight => ScaleSource::CameraHeight,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pair model whose μ peaks where b looks 37° to a's right and 6° up, and whose pose
    /// turns b that way; it counts the batches it is given.
    struct Peak {
        batches: std::sync::Arc<std::sync::Mutex<Vec<usize>>>,
    }

    impl PairModel for Peak {
        fn name(&self) -> String {
            "peak".into()
        }
        fn threshold(&self) -> f64 {
            20.0
        }
        fn estimate_batch(&mut self, pairs: &[(&View, &View)]) -> Result<Vec<PairEstimate>, huginn_pair::PairError> {
            self.batches.lock().unwrap().push(pairs.len());
            Ok(pairs
                .iter()
                .map(|(a, b)| {
                    let off = (search::wrap_deg(b.spec.yaw_deg - a.spec.yaw_deg - 37.0)).abs()
                        + (b.spec.pitch_deg - 6.0).abs()
                        + a.spec.pitch_deg.abs();
                    let turn = nalgebra::Rotation3::from_axis_angle(
                        &nalgebra::Vector3::y_axis(),
                        (b.spec.yaw_deg - a.spec.yaw_deg - 37.0).to_radians(),
                    );
                    PairEstimate {
                        pose: Some(huginn_pair::RelativePose {
                            rotation: turn,
                            translation: Some(nalgebra::Vector3::x()),
                        }),
                        // The test panoramas' blue channel is their frame's index: a view
                        // cut from the wrong frame scores differently.
                        confidence: 200.0
                            - off
                            - 3.0 * f64::from(a.image.get_pixel(0, 0)[2])
                            - f64::from(b.image.get_pixel(0, 0)[2]),
                        threshold: 20.0,
                        depth_samples: Vec::new(),
                        evidence: Default::default(),
                    }
                })
                .collect())
        }
        fn clear_cache(&mut self) {}
    }

    /// A miner with the [`Peak`] model and `max_calls` refinement calls, the batch sizes it
    /// is given, and `count` test panoramas whose blue channel is their frame's index.
    fn peak_miner(max_calls: usize, count: usize) -> (Miner, Frames, std::sync::Arc<std::sync::Mutex<Vec<usize>>>) {
        let batches = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let config = MineConfig {
            refine: config::RefineConfig {
                max_calls,
                ..Default::default()
            },
            ..Default::default()
        };
        let model = Box::new(Peak {
            batches: batches.clone(),
        });
        let miner = Miner::with_models(config, model, None);
        let mut frames = Frames::new(count, 8, false).unwrap();
        for k in 0..count {
            let pano = image::RgbImage::from_fn(128, 64, |x, y| image::Rgb([(x * 2) as u8, (y * 4) as u8, k as u8]));
            frames.push(k, pano).unwrap();
        }
        (miner, frames, batches)
    }

    /// Refining a frame pair's combinations side by side, one batch a round, ends each where
    /// refining it alone does, with the same calls.
    #[test]
    fn refinements_side_by_side_end_where_each_alone_does() {
        let (mut miner, mut frames, batches) = peak_miner(6, 2);
        let specs = miner.specs.clone();
        let starts: Vec<_> = [(0, 0), (0, 1), (2, 1)]
            .into_iter()
            .map(|(i, j)| {
                let views = (frames.view(0, &specs[i]).unwrap(), frames.view(1, &specs[j]).unwrap());
                let first = miner.model.estimate(&views.0, &views.1).unwrap();
                ((0, 1), (specs[i], specs[j]), first)
            })
            .collect();
        let going = || Ok(());
        batches.lock().unwrap().clear();
        let together = miner.refine_all(&mut frames, starts.clone(), &going).unwrap();
        assert_eq!(*batches.lock().unwrap(), vec![3; 6], "one batch of all three a round");
        for (start, side_by_side) in starts.into_iter().zip(together) {
            let alone = miner.refine_all(&mut frames, vec![start.clone()], &going).unwrap();
            assert_eq!(alone, vec![side_by_side.clone()]);
            assert_eq!(side_by_side.2, 6);
            assert!(
                side_by_side.1.confidence > start.2.confidence,
                "refinement improved nothing"
            );
        }
    }

    /// The frame pairs a new frame brings share its model batches, one for their first calls
    /// and one a round of refinement, and each keeps what it keeps searched alone.
    #[test]
    fn frame_pairs_batched_together_keep_what_each_keeps_alone() {
        let (mut miner, mut frames, batches) = peak_miner(3, 3);
        let planned = vec![
            ((0, 2), vec![(0, 0), (1, 2)]),
            ((1, 2), vec![]),
            ((0, 1), vec![(3, 3), (0, 1), (2, 1)]),
        ];
        let going = || Ok(());
        let described = |found: &[Kept]| {
            found
                .iter()
                .map(|k| {
                    let angles = |(a, b): (ViewSpec, ViewSpec)| (a.yaw_deg, a.pitch_deg, b.yaw_deg, b.pitch_deg);
                    (
                        k.t,
                        k.u,
                        k.view_a,
                        k.view_b,
                        angles(k.initial),
                        angles(k.refined),
                        k.estimate.confidence,
                        k.initial_mu,
                    )
                })
                .collect::<Vec<_>>()
        };
        let mut summary = Summary::default();
        let together = miner
            .search_frame_pairs(&mut frames, &planned, FoundBy::Window, &mut summary, &going)
            .unwrap();
        assert_eq!(
            *batches.lock().unwrap(),
            vec![5, 5, 5, 5],
            "one first batch, one a refinement round"
        );
        assert_eq!(together.len(), 3);
        assert_eq!((summary.window_calls, summary.refinement_calls), (5, 15));
        for (one, found) in planned.iter().zip(&together) {
            assert_eq!(found.len(), one.1.len(), "the peak model passes every combination");
            for k in found {
                let initial = (miner.specs[k.view_a], miner.specs[k.view_b]);
                assert_eq!(k.initial, initial, "a kept pair's initial views are its combination's");
            }
            let alone = miner
                .search_frame_pairs(
                    &mut frames,
                    std::slice::from_ref(one),
                    FoundBy::Window,
                    &mut Summary::default(),
                    &going,
                )
                .unwrap();
            assert_eq!(
                described(&alone.into_iter().flatten().collect::<Vec<_>>()),
                described(found),
                "{:?}",
                one.0
            );
        }
        // A stop is heeded between the batch's rounds.
        let stop = || Err(MineError::Stopped);
        let stopped = miner.search_frame_pairs(&mut frames, &planned, FoundBy::Window, &mut Summary::default(), &stop);
        assert!(matches!(stopped, Err(MineError::Stopped)));
    }

    /// A call the prefilter's second round made (its peek) is the plan's call: the search
    /// takes it rather than calling the model again, and does not count it twice.
    #[test]
    fn a_peeked_call_is_not_made_again() {
        let (mut miner, mut frames, batches) = peak_miner(0, 2);
        let specs = miner.specs.clone();
        let views = (frames.view(0, &specs[3]).unwrap(), frames.view(1, &specs[3]).unwrap());
        let mut peek = miner.model.estimate(&views.0, &views.1).unwrap();
        // Marked, so that the kept pair shows which estimate it came from.
        peek.confidence += 0.5;
        miner.peeked.insert(((0, 1), (3, 3)), peek.clone());
        batches.lock().unwrap().clear();
        let planned = vec![((0, 1), vec![(3, 3), (0, 1), (2, 1)])];
        let mut summary = Summary::default();
        let found = miner
            .search_frame_pairs(&mut frames, &planned, FoundBy::Window, &mut summary, &|| Ok(()))
            .unwrap();
        assert_eq!(*batches.lock().unwrap(), vec![2], "only the two calls not yet made");
        assert_eq!(summary.window_calls, 2);
        assert!(miner.peeked.is_empty());
        let kept: Vec<_> = found[0].iter().map(|k| ((k.view_a, k.view_b), k.initial_mu)).collect();
        assert_eq!(kept.len(), 3, "{kept:?}");
        assert_eq!(kept[0], ((3, 3), peek.confidence));
        let fresh = miner.model.estimate(&views.0, &views.1).unwrap();
        assert_ne!(fresh.confidence, peek.confidence);
    }

    /// The coarse estimator takes its guided second look below `coarse_second_look_below`
    /// matches, and none at 0, whatever the coarse threshold that picks the candidates.
    #[test]
    fn the_coarse_second_look_follows_the_config() {
        let coarse_settings = |below: f64| {
            let config = MineConfig {
                prefilter: PrefilterConfig {
                    coarse_second_look_below: below,
                    ..Default::default()
                },
                ..Default::default()
            };
            let model = Box::new(SiftEstimator::new(SiftSettings::default()).unwrap());
            let miner = Miner::with_models(config, model, None);
            let settings = miner.coarse.as_ref().expect("the prefilter's coarse pass").settings();
            (settings.guided_matching, settings.threshold)
        };
        assert_eq!(coarse_settings(20.0), (true, 20.0));
        assert_eq!(coarse_settings(0.0), (false, 6.0));
        assert_eq!(coarse_settings(4.0), (true, 6.0));
    }
}
