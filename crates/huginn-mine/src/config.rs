//! Every parameter of a mining run. The whole config is the stored parameter set: every pair
//! points at the exact settings that produced it.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which view combinations of a frame pair get a model call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SearchMode {
    /// Every combination (16 for four views): the baseline.
    Exhaustive,
    /// The combinations whose views look the same way, by the panoramas' relative heading
    /// from their column signatures.
    Prefilter,
}

/// Refinement's first candidate: where to turn the views before the coordinate search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstTurn {
    /// View b turned parallel to view a by the estimated rotation. Right when the baseline is
    /// small next to the depth. The default: with the camera-height prior it keeps the floor
    /// fits that the goals were measured with.
    Parallel,
    /// Both views turned towards the content their estimate says they share (the samples
    /// that land inside both views), each from its own centre; b parallel to a where fewer
    /// than [`huginn_core::search::MIN_SHARED_SAMPLES`] samples are shared. On the synthetic
    /// pools the refined views share a median 0.350 and 0.363 of each other rather than 0.294
    /// and 0.300, at the same recall on the calibration pool (one pair fewer on the held-out
    /// one), but with the camera-height prior the loops' scale suffers (docs/MEASUREMENTS.md):
    /// meant for runs with a depth model.
    SharedContent,
}

impl std::str::FromStr for FirstTurn {
    type Err = String;
    /// By the names the config file uses (`parallel`, `shared_content`), through serde so that
    /// a flag and the file can never spell them differently.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        use serde::de::{IntoDeserializer, value::Error};
        FirstTurn::deserialize(IntoDeserializer::<Error>::into_deserializer(s))
            .map_err(|e| format!("first turn {s:?}: {e}"))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    pub enabled: bool,
    /// Most extra model calls per kept pair.
    pub max_calls: usize,
    /// First step of the yaw/pitch search, degrees (halved when no step improves μ).
    pub step_deg: f64,
    /// A combination whose first call fails with μ at least this share of τ (and a pose
    /// that turns the views towards each other) is refined too, and kept if its refined
    /// views pass. 1 turns this off.
    pub rescue_from_mu_share: f64,
    /// Where the first refinement call turns the views.
    pub first_turn: FirstTurn,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_calls: 4,
            step_deg: 10.0,
            rescue_from_mu_share: 0.5,
            first_turn: FirstTurn::Parallel,
        }
    }
}

/// The prefilter's coarse pass: the no-weights estimator on small views of every
/// combination, whose scores pick the combinations that get a full model call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrefilterConfig {
    /// Off: the combinations are picked by the panoramas' relative heading alone.
    pub coarse: bool,
    /// Side of the coarse views, pixels. Neither larger nor smaller is better at the default
    /// thresholds: on the nine calibration scenes 256 and 320 found 4 and 10 fewer true pairs
    /// than 224, and 192 found 9 fewer on the first six.
    pub coarse_size_px: u32,
    /// Most keypoints per coarse view. 800 rather than 500 once the coarse pass took its
    /// second look (`coarse_second_look_below`), which has more correspondences to recover
    /// along the epipolar lines: on the nine calibration scenes 337 of 376 true pairs against
    /// 336, on the nine held-out ones 341 of 372 against 337, at the same calls (1,200: 334 and
    /// 341; most 224-px views hold fewer keypoints than that).
    pub coarse_features: i32,
    /// Fewest matches the coarse pass must explain for a combination to be worth a call.
    /// 6 rather than 5: every call spent on a combination the coarse pass only faintly
    /// matched is a call a nearby frame pair with several true overlaps lacks (calibrated on
    /// 20-s rooms and a loop against exhaustive mode's correct pairs: 0.77–0.85 kept at 5,
    /// 0.85–0.90 at 6, fewer calls; 7 starts losing frame pairs).
    pub coarse_threshold: f64,
    /// A coarse translation that explains fewer than this many matches (and at least the
    /// estimator's 8) gets the estimator's guided second look along its epipolar lines before
    /// it is scored, as full calls do; 0 turns it off. Why: the coarse pose of a weak
    /// combination is what predicts its overlap, and at 224 px the ratio test drops many true
    /// correspondences; the look costs coarse time, not model calls. At 20, with 500 keypoints
    /// a view, on the nine 7-s calibration scenes, pooled recall rose from 0.891 to 0.894 (335 to 336 of 376) and on
    /// the nine held-out ones from 0.898 to 0.906 (334 to 337 of 372), at the same calls (the
    /// streets gained four pairs, one loop lost one); 14 found 335 and 335, 30 found 334 and
    /// 336, and at 40 the first five scenes it ran lost two pairs. The recall example's time
    /// stayed within its run-to-run noise (83 s to 88 s in one pair of runs).
    pub coarse_second_look_below: f64,
    /// Combinations whose coarse pose predicts at least this share of each view seen by the
    /// other go first, before those with more matches but less predicted overlap (0: matches
    /// alone rank). 0.3, the overlap that makes a pair worth mining in the evaluation: on nine
    /// 7-s synthetic scenes it raised recall from 0.73 to 0.81 at the same calls (0.86 with
    /// the calls shared across a new frame's frame pairs; there 0.2 gives 0.81 and 0.4 0.80;
    /// 0.88 with each pixel's depth in the prediction, where 0.25 gives 0.87 and 0.35 0.86).
    pub min_predicted_overlap: f64,
    /// Grid cells of a coarse view whose luma varies less than this around its best plane (the
    /// residual's standard deviation, luma in 0..1) hold nothing to share, and count as not overlapping in the predicted overlap
    /// (`huginn_core::search::ContentGrid`): a clear sky lands in a view turned a little, but
    /// is no content the two views share. 0 counts every cell. 0.01: on the synthetic scenes it
    /// marks 99.9% of the sky's cells empty and 96.7% of the boxes' cells as content, and gives
    /// the prefilter its best recall on the nine calibration scenes (replayed: 0.891 at 0.005
    /// and 0.01, 0.886 at 0 and 0.02, 0.864 at 0.04; on nine held-out scenes 0.895, 0.884, 0.892
    /// at 0.02 and 0.887 at 0.04).
    pub min_cell_contrast: f64,
    /// Most full calls one frame pair may spend when the frame pairs of a new frame share
    /// their calls (and what earlier ones left unused).
    pub most_calls_per_frame_pair: usize,
    /// Most unused calls carried over to the next new frame's frame pairs.
    pub carry_calls: usize,
    /// Rank each frame pair's combinations a second time once its first call is made: from
    /// that call's pose, the coarse samples triangulated again with it, and a floor whose
    /// height comes from the chain of neighbouring frame pairs (the miner's
    /// `rank_again_from_first_calls`). The calls are the same (the first call is one the plan
    /// makes anyway); they run in two rounds. It is what brings the prefilter to its goal: at
    /// 0.25 of exhaustive mode's calls, 0.953 and 0.957 of exhaustive mode's true pairs on
    /// the nine calibration and nine held-out scenes, against 0.928 and 0.924 without it
    /// (docs/MEASUREMENTS.md).
    pub rank_again: bool,
    /// The second round fits the floor to the samples of the combinations whose coarse
    /// rotation agrees with the first call's within this many degrees, besides the call's own.
    pub rank_again_agreement_deg: f64,
    /// A grid ray below the horizon with no coarse sample within this many pixels (of a
    /// coarse view) meets the floor in the second round's predicted overlap.
    pub floor_radius_px: f64,
}

impl Default for PrefilterConfig {
    fn default() -> Self {
        Self {
            coarse: true,
            coarse_size_px: 224,
            coarse_features: 800,
            coarse_threshold: 6.0,
            coarse_second_look_below: 20.0,
            min_predicted_overlap: 0.3,
            min_cell_contrast: 0.01,
            most_calls_per_frame_pair: 8,
            carry_calls: 64,
            rank_again: true,
            rank_again_agreement_deg: 5.0,
            floor_radius_px: 14.0,
        }
    }
}

/// Frame pairs whose own views give no scale borrow one from metric frame pairs chained
/// through the frames between them (two through one frame both share, or more, up to
/// `max_chained_poses`), where the composed pose agrees with their own
/// (`huginn_core::scale::chained_scales`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BorrowScaleConfig {
    pub enabled: bool,
    /// Most angle between the composed rotation and the frame pair's own, degrees.
    pub max_rotation_deg: f64,
    /// Most angle between the composed baseline and the frame pair's translation, degrees.
    pub max_direction_deg: f64,
    /// Most metric frame pairs one composition chains (2: through one shared frame). The
    /// shortest compositions that agree lend the scale.
    pub max_chained_poses: usize,
}

/// Beyond this many chained poses a borrowed baseline carries the errors of too many fitted
/// ones, and the paths to try grow with the frame graph's degree to that power.
const MOST_CHAINED_POSES: usize = 8;

impl Default for BorrowScaleConfig {
    fn default() -> Self {
        let chain = huginn_core::scale::ChainSettings::default();
        Self {
            enabled: true,
            max_rotation_deg: chain.max_rotation_deg,
            max_direction_deg: chain.max_direction_deg,
            max_chained_poses: chain.max_chained_poses,
        }
    }
}

impl BorrowScaleConfig {
    pub fn chain_settings(&self) -> huginn_core::scale::ChainSettings {
        huginn_core::scale::ChainSettings {
            max_rotation_deg: self.max_rotation_deg,
            max_direction_deg: self.max_direction_deg,
            max_chained_poses: self.max_chained_poses,
        }
    }
}

/// Every scale read back from the whole frame graph of fitted scales
/// (`huginn_core::graph::averaged_scales`): each frame placed by all the fitted poses at once,
/// so that one fit far from the others is outvoted and every frame pair between placed frames
/// has a baseline. Runs after borrowing; a frame pair it cannot place keeps what it had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AverageScaleConfig {
    pub enabled: bool,
    /// A camera-height fit's expected relative error along its baseline.
    pub camera_height_length_error: f64,
    /// A depth-model fit's expected relative error along its baseline.
    pub depth_model_length_error: f64,
    /// A fitted translation's expected direction error, degrees.
    pub direction_error_deg: f64,
    /// Most angle between a frame pair's rotation and the averaged rotations, degrees.
    pub max_rotation_deg: f64,
    /// Most angle between a frame pair's translation and the averaged positions, degrees.
    pub max_direction_deg: f64,
    /// A floor or depth fit further than this many expected errors from what the other fits
    /// alone say of its baseline is left out of the averaged positions (each round, the worst
    /// of those touching its frames) and given their baseline instead; 0 keeps every fit in.
    pub max_length_residual: f64,
    /// Fewest agreeing translation directions that place a frame no floor fit links to the
    /// larger metric component (0: such frames stay unplaced, and their frame pairs keep
    /// what they had); 2 or more.
    pub min_placing_rays: usize,
    /// Least spread of those directions, degrees.
    pub min_ray_spread_deg: f64,
}

impl Default for AverageScaleConfig {
    fn default() -> Self {
        let s = huginn_core::graph::AveragingSettings::default();
        Self {
            enabled: true,
            camera_height_length_error: s.camera_height_length_error,
            depth_model_length_error: s.depth_model_length_error,
            direction_error_deg: s.direction_error_deg,
            max_rotation_deg: s.max_rotation_deg,
            max_direction_deg: s.max_direction_deg,
            max_length_residual: s.max_length_residual,
            min_placing_rays: s.min_placing_rays,
            min_ray_spread_deg: s.min_ray_spread_deg,
        }
    }
}

impl AverageScaleConfig {
    pub fn settings(&self) -> huginn_core::graph::AveragingSettings {
        huginn_core::graph::AveragingSettings {
            camera_height_length_error: self.camera_height_length_error,
            depth_model_length_error: self.depth_model_length_error,
            direction_error_deg: self.direction_error_deg,
            max_rotation_deg: self.max_rotation_deg,
            max_direction_deg: self.max_direction_deg,
            max_length_residual: self.max_length_residual,
            min_placing_rays: self.min_placing_rays,
            min_ray_spread_deg: self.min_ray_spread_deg,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PropagationConfig {
    pub enabled: bool,
    /// Most extra model calls per video for pairs outside the window.
    pub budget_calls: usize,
}

impl Default for PropagationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            budget_calls: 256,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MineConfig {
    /// Frames sampled per second of video (r).
    pub rate_fps: f64,
    /// Headings of the views cut from every frame, degrees.
    pub yaws_deg: Vec<f64>,
    pub pitch_deg: f64,
    pub fov_deg: f64,
    pub size_px: u32,
    /// L: frames t < u are paired when u − t < window (in sampled frames).
    pub window: usize,
    pub search: SearchMode,
    /// Prefilter: full model calls per frame pair, on average over the video. 4 of the 16
    /// combinations is the prefilter's goal of a quarter of exhaustive mode's calls. More buys
    /// recall: at 5 (0.31 of the calls) the nine calibration scenes found 347 of 376 true
    /// pairs (0.923) against 337, the nine held-out ones 349 of 372 (0.938) against 341, at
    /// precision 0.975 and 0.978.
    pub prefilter_keep: usize,
    pub prefilter: PrefilterConfig,
    /// `sift`, `dust3r:…` (see huginn_pair::spec).
    pub model: String,
    /// τ; the model's own default when absent.
    pub threshold: Option<f64>,
    /// `depth-anything:…`; without one the camera-height prior sets the scale.
    pub depth_model: Option<String>,
    pub device: String,
    pub camera_height_m: f64,
    /// Camera-height prior: fit one floor to the samples of all of a frame pair's view pairs
    /// (they share a baseline) instead of one per view pair.
    pub pool_floor_per_frame_pair: bool,
    /// Pairs whose metric translation is shorter are near-duplicates and dropped.
    pub min_translation_m: f64,
    /// A frame pair's pose is taken over the largest group of its view pairs whose panorama
    /// rotations agree within this many degrees; a view pair outside it keeps its own pose but
    /// does not pull the frame pair's (`huginn_core::consensus`). (The camera-height prior's
    /// floor still pools them all: leaving them out of it measured worse.)
    pub frame_pose_agreement_deg: f64,
    pub borrow_scale: BorrowScaleConfig,
    pub average_scale: AverageScaleConfig,
    pub refine: RefineConfig,
    pub propagation: PropagationConfig,
    /// Panoramas are resampled to this width before views are cut (enough for 512-pixel views
    /// at 90°: 2048 columns over 360°); larger frames cost memory, not quality.
    pub working_width: u32,
}

impl Default for MineConfig {
    fn default() -> Self {
        Self {
            rate_fps: 1.0,
            yaws_deg: vec![0.0, 90.0, 180.0, 270.0],
            pitch_deg: 0.0,
            fov_deg: 90.0,
            size_px: 512,
            window: 20,
            search: SearchMode::Prefilter,
            prefilter_keep: 4,
            prefilter: PrefilterConfig::default(),
            model: "sift".into(),
            threshold: None,
            depth_model: None,
            device: "cpu".into(),
            camera_height_m: 1.6,
            pool_floor_per_frame_pair: true,
            min_translation_m: 0.25,
            frame_pose_agreement_deg: 5.0,
            borrow_scale: BorrowScaleConfig::default(),
            average_scale: AverageScaleConfig::default(),
            refine: RefineConfig::default(),
            propagation: PropagationConfig::default(),
            working_width: 2048,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The I/O error is in the message and not also a source, so that a chain printer says it once.
    #[error("{path}: {error}")]
    Read { path: String, error: std::io::Error },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error("mining config: {0}")]
    Invalid(String),
}

impl MineConfig {
    /// Reads a TOML file (any field may be left out; unknown fields are an error).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let shown = || path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read { path: shown(), error })?;
        let config: MineConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: shown(),
            detail: e.to_string(),
        })?;
        // Named by the file, as a parse error is: the value to fix is in it.
        config.validate().map_err(|e| match e {
            ConfigError::Invalid(detail) => ConfigError::Parse { path: shown(), detail },
            other => other,
        })?;
        Ok(config)
    }

    /// The config a stored parameter set holds. `huginn mine` stores it with the model and
    /// version beside it (`{"mine": …, "model": …, "huginn": …}`); a cluster job stores the
    /// config itself, any field left out meaning its default.
    pub fn from_stored(parameters: &serde_json::Value) -> Result<Self, ConfigError> {
        let config = parameters.get("mine").unwrap_or(parameters);
        let config: MineConfig = serde_json::from_value(config.clone())
            .map_err(|e| ConfigError::Invalid(format!("the stored parameter set is not a mining config: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// What a run with this config and (`with_depth_model`) or without a depth model should be
    /// warned of: settings that are valid but work against each other. Not errors, since a
    /// stored parameter set that holds them must still be read back.
    pub fn warnings(&self, with_depth_model: bool) -> Vec<String> {
        let mut out = Vec::new();
        if self.refine.enabled && self.refine.first_turn == FirstTurn::SharedContent && !with_depth_model {
            out.push(
                "refine.first_turn = \"shared_content\" without a depth model: the camera-height prior then \
                 fits the floor of views turned towards what they share, and on the synthetic loops its \
                 scale error rose from 6.5% to 25% (docs/MEASUREMENTS.md); \"parallel\" is meant for runs \
                 without a depth model"
                    .to_owned(),
            );
        }
        out
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if !(self.rate_fps.is_finite() && self.rate_fps > 0.0 && self.rate_fps <= 60.0) {
            return bad(format!("rate_fps {} must be in (0, 60]", self.rate_fps));
        }
        if self.yaws_deg.is_empty() || self.yaws_deg.len() > 64 || self.yaws_deg.iter().any(|y| !y.is_finite()) {
            return bad(format!("yaws_deg {:?}: 1 to 64 finite headings", self.yaws_deg));
        }
        if self.window < 2 {
            return bad(format!("window {} must be at least 2", self.window));
        }
        if self.prefilter_keep == 0 {
            return bad("prefilter_keep must be at least 1".into());
        }
        let p = &self.prefilter;
        if !(32..=1024).contains(&p.coarse_size_px) {
            return bad(format!(
                "prefilter.coarse_size_px {} must be in 32..=1024",
                p.coarse_size_px
            ));
        }
        if p.coarse_features < 50 {
            return bad(format!(
                "prefilter.coarse_features {} must be at least 50",
                p.coarse_features
            ));
        }
        if !(p.coarse_threshold.is_finite() && p.coarse_threshold > 0.0) {
            return bad(format!(
                "prefilter.coarse_threshold {} must be positive",
                p.coarse_threshold
            ));
        }
        if !(p.coarse_second_look_below.is_finite() && p.coarse_second_look_below >= 0.0) {
            return bad(format!(
                "prefilter.coarse_second_look_below {} must be 0 (off) or more",
                p.coarse_second_look_below
            ));
        }
        if !(0.0..=1.0).contains(&p.min_predicted_overlap) {
            return bad(format!(
                "prefilter.min_predicted_overlap {} must be in 0..=1",
                p.min_predicted_overlap
            ));
        }
        if !(0.0..=1.0).contains(&p.min_cell_contrast) {
            return bad(format!(
                "prefilter.min_cell_contrast {} must be in 0..=1",
                p.min_cell_contrast
            ));
        }
        if !(0.0..=180.0).contains(&p.rank_again_agreement_deg) {
            return bad(format!(
                "prefilter.rank_again_agreement_deg {} must be in 0..=180",
                p.rank_again_agreement_deg
            ));
        }
        if !(p.floor_radius_px >= 0.0 && p.floor_radius_px.is_finite()) {
            return bad(format!(
                "prefilter.floor_radius_px {} must be a finite number of pixels, 0 or more",
                p.floor_radius_px
            ));
        }
        if !(0.0..=1.0).contains(&self.refine.rescue_from_mu_share) {
            return bad(format!(
                "refine.rescue_from_mu_share {} must be in 0..=1",
                self.refine.rescue_from_mu_share
            ));
        }
        if !(self.camera_height_m > 0.0 && self.camera_height_m < 10.0) {
            return bad(format!("camera_height_m {} must be in (0, 10)", self.camera_height_m));
        }
        if !(self.min_translation_m >= 0.0 && self.min_translation_m.is_finite()) {
            return bad(format!("min_translation_m {} must be ≥ 0", self.min_translation_m));
        }
        if !(self.frame_pose_agreement_deg > 0.0 && self.frame_pose_agreement_deg <= 180.0) {
            return bad(format!(
                "frame_pose_agreement_deg {} must be in (0, 180]",
                self.frame_pose_agreement_deg
            ));
        }
        let b = &self.borrow_scale;
        if let Some(m) = agreement_error("borrow_scale", b.max_rotation_deg, b.max_direction_deg) {
            return bad(m);
        }
        if !(2..=MOST_CHAINED_POSES).contains(&b.max_chained_poses) {
            return bad(format!(
                "borrow_scale.max_chained_poses {} must be in 2..={MOST_CHAINED_POSES}",
                b.max_chained_poses
            ));
        }
        let a = &self.average_scale;
        for (name, value) in [
            ("camera_height_length_error", a.camera_height_length_error),
            ("depth_model_length_error", a.depth_model_length_error),
            ("direction_error_deg", a.direction_error_deg),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(format!("average_scale.{name} {value} must be positive"));
            }
        }
        if let Some(m) = agreement_error("average_scale", a.max_rotation_deg, a.max_direction_deg) {
            return bad(m);
        }
        if !(a.max_length_residual.is_finite() && a.max_length_residual >= 0.0) {
            return bad(format!(
                "average_scale.max_length_residual {} must be 0 (keep every fit) or positive",
                a.max_length_residual
            ));
        }
        if a.min_placing_rays == 1 {
            return bad("average_scale.min_placing_rays 1 must be 0 (place none) or at least 2: one direction places a frame anywhere along it".to_owned());
        }
        if !(a.min_ray_spread_deg.is_finite() && a.min_ray_spread_deg > 0.0 && a.min_ray_spread_deg < 90.0) {
            return bad(format!(
                "average_scale.min_ray_spread_deg {} must be above 0 and below 90",
                a.min_ray_spread_deg
            ));
        }
        if self.working_width < 256 || !self.working_width.is_multiple_of(2) {
            return bad(format!("working_width {} must be even and ≥ 256", self.working_width));
        }
        if let Some(t) = self.threshold
            && !(t.is_finite() && t > 0.0)
        {
            return bad(format!("threshold {t} must be positive"));
        }
        for spec in self.view_specs() {
            spec.validate()
                .map_err(|e| ConfigError::Invalid(format!("views: {e}")))?;
        }
        Ok(())
    }

    pub fn view_specs(&self) -> Vec<huginn_core::ViewSpec> {
        self.views_of_size(self.size_px)
    }

    /// The same views at the coarse pass's size.
    pub fn coarse_view_specs(&self) -> Vec<huginn_core::ViewSpec> {
        self.views_of_size(self.prefilter.coarse_size_px)
    }

    fn views_of_size(&self, size_px: u32) -> Vec<huginn_core::ViewSpec> {
        self.yaws_deg
            .iter()
            .map(|&y| huginn_core::ViewSpec::square(y, self.pitch_deg, self.fov_deg, size_px))
            .collect()
    }

    /// The parameter set as stored.
    pub fn parameters(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("the config serialises")
    }

    /// The parameter set `huginn mine` stores: the config with the model and Huginn's version
    /// beside it, as [`MineConfig::from_stored`] reads it back.
    pub fn run_parameters(&self, model: &str) -> serde_json::Value {
        serde_json::json!({ "mine": self.parameters(), "model": model, "huginn": env!("CARGO_PKG_VERSION") })
    }
}

/// What is wrong with a section's agreement tests (`borrow_scale` and `average_scale` share
/// them): a rotation in (0, 180] degrees and a direction in (0, 90).
fn agreement_error(section: &str, max_rotation_deg: f64, max_direction_deg: f64) -> Option<String> {
    if !(max_rotation_deg > 0.0 && max_rotation_deg <= 180.0) {
        return Some(format!(
            "{section}.max_rotation_deg {max_rotation_deg} must be in (0, 180]"
        ));
    }
    if !(max_direction_deg > 0.0 && max_direction_deg < 90.0) {
        return Some(format!(
            "{section}.max_direction_deg {max_direction_deg} must be in (0, 90)"
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_the_pipeline_and_round_trip_through_toml() {
        let c = MineConfig::default();
        c.validate().unwrap();
        assert_eq!(
            (c.rate_fps, c.window, c.yaws_deg.len(), c.min_translation_m),
            (1.0, 20, 4, 0.25)
        );
        let text = toml::to_string(&c).unwrap();
        assert_eq!(toml::from_str::<MineConfig>(&text).unwrap(), c);
    }

    #[test]
    fn stored_parameter_sets_read_back_as_configs() {
        let c = MineConfig {
            window: 7,
            ..MineConfig::default()
        };
        assert_eq!(MineConfig::from_stored(&c.run_parameters("sift")).unwrap(), c);
        assert_eq!(MineConfig::from_stored(&c.parameters()).unwrap(), c);
        let partial = MineConfig::from_stored(&serde_json::json!({"rate_fps": 2.0})).unwrap();
        assert_eq!((partial.rate_fps, partial.window), (2.0, 20));
        let e = MineConfig::from_stored(&serde_json::json!({"windw": 3})).unwrap_err();
        assert!(e.to_string().contains("windw"), "{e}");
        let e = MineConfig::from_stored(&serde_json::json!({"window": 1})).unwrap_err();
        assert!(e.to_string().contains("window 1"), "{e}");
    }

    #[test]
    fn bad_configs_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mine.toml");
        for (text, says) in [
            ("window = 1", "window 1"),
            ("rate_fps = 0", "rate_fps 0"),
            ("windw = 5", "windw"),
            ("search = \"greedy\"", "greedy"),
            ("fov_deg = 200", "views"),
            (
                "[prefilter]\nmin_predicted_overlap = 1.5",
                "prefilter.min_predicted_overlap 1.5",
            ),
            (
                "[prefilter]\nmin_cell_contrast = -0.1",
                "prefilter.min_cell_contrast -0.1",
            ),
            (
                "[prefilter]\nrank_again_agreement_deg = 200",
                "prefilter.rank_again_agreement_deg 200",
            ),
            ("[prefilter]\nfloor_radius_px = -2", "prefilter.floor_radius_px -2"),
            (
                "[prefilter]\ncoarse_second_look_below = -1",
                "prefilter.coarse_second_look_below -1",
            ),
            ("frame_pose_agreement_deg = 0", "frame_pose_agreement_deg 0"),
            (
                "[borrow_scale]\nmax_chained_poses = 1",
                "borrow_scale.max_chained_poses 1",
            ),
            (
                "[borrow_scale]\nmax_chained_poses = 9",
                "borrow_scale.max_chained_poses 9",
            ),
            (
                "[average_scale]\ndepth_model_length_error = 0",
                "average_scale.depth_model_length_error 0",
            ),
            (
                "[average_scale]\nmax_direction_deg = 90",
                "average_scale.max_direction_deg 90",
            ),
            (
                "[average_scale]\nmax_length_residual = -1",
                "average_scale.max_length_residual -1",
            ),
            (
                "[average_scale]\nmin_placing_rays = 1",
                "average_scale.min_placing_rays 1",
            ),
            (
                "[average_scale]\nmin_ray_spread_deg = 0",
                "average_scale.min_ray_spread_deg 0",
            ),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = MineConfig::load(&path).unwrap_err().to_string();
            assert!(e.contains(says), "{text}: {e}");
            assert!(e.starts_with(&path.display().to_string()), "{text}: {e}");
        }
        std::fs::write(&path, "window = 8\n[refine]\nmax_calls = 2\n").unwrap();
        let c = MineConfig::load(&path).unwrap();
        assert_eq!((c.window, c.refine.max_calls, c.refine.enabled), (8, 2, true));
        assert_eq!(c.refine.first_turn, FirstTurn::Parallel);
        std::fs::write(&path, "[refine]\nfirst_turn = \"shared_content\"\n").unwrap();
        assert_eq!(
            MineConfig::load(&path).unwrap().refine.first_turn,
            FirstTurn::SharedContent
        );
        std::fs::write(&path, "[refine]\nfirst_turn = \"sideways\"\n").unwrap();
        let e = MineConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("sideways") && e.contains("shared_content"), "{e}");
        assert_eq!("shared_content".parse(), Ok(FirstTurn::SharedContent));
        assert_eq!("parallel".parse(), Ok(FirstTurn::Parallel));
        let e = "sideways".parse::<FirstTurn>().unwrap_err();
        assert!(
            e.contains("sideways") && e.contains("parallel") && e.contains("shared_content"),
            "{e}"
        );
    }

    #[test]
    fn the_shared_content_turn_without_a_depth_model_is_warned_of() {
        let mut c = MineConfig::default();
        assert!(c.warnings(false).is_empty() && c.warnings(true).is_empty());
        c.refine.first_turn = FirstTurn::SharedContent;
        assert!(
            c.warnings(true).is_empty(),
            "with a depth model it is what the turn is for"
        );
        let warnings = c.warnings(false);
        assert_eq!(warnings.len(), 1);
        assert!(warnings[0].contains("shared_content") && warnings[0].contains("depth model"));
        c.refine.enabled = false;
        assert!(c.warnings(false).is_empty(), "no refinement, no turn");
    }
}
