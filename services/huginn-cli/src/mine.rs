//! `huginn mine` and `huginn eval`: the whole pipeline in one process, into the same schema
//! the cluster writes (embedded SQLite by default), and its measurement against synthetic
//! truth.

use crate::block_on;
use anyhow::{Context, bail};
use clap::Args;
use huginn_mine::{ConfigError, MineConfig, MineError, Mined, Miner, SearchMode};
use huginn_store::{NewJob, NewVideo, Outcome, Store, VideoResults};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Args)]
pub struct MineArgs {
    /// 360° videos to mine.
    #[arg(required = true)]
    pub videos: Vec<PathBuf>,
    /// postgres://… or sqlite:PATH.
    #[arg(long, env = "HUGINN_DATABASE_URL", default_value = crate::DEFAULT_DB)]
    pub db: String,
    #[command(flatten)]
    pub parameters: ParameterArgs,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Mine again the videos this database already holds as mined, replacing their results
    /// (without it they are skipped, so running a batch again resumes it).
    #[arg(long, conflicts_with = "replace_changed")]
    pub replace: bool,
    /// Mine again only the stored videos mined with other settings than this run's (or by
    /// another Huginn version or model), replacing their results; those mined as this run
    /// would mine them are skipped, so this run, stopped and started again, resumes.
    #[arg(long)]
    pub replace_changed: bool,
}

impl MineArgs {
    fn replace(&self) -> Replace {
        match (self.replace, self.replace_changed) {
            (true, _) => Replace::All,
            (false, true) => Replace::Changed,
            (false, false) => Replace::None,
        }
    }
}

/// Which of the videos a database already holds as mined a run mines again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replace {
    /// None: they are skipped, so a batch run again resumes.
    None,
    /// Those whose stored parameter set differs from the run's (`--replace-changed`).
    Changed,
    /// All of them (`--replace`).
    All,
}

/// The mining parameters a run takes from flags (`huginn mine`, `huginn submit`).
#[derive(Debug, Clone, Args)]
pub struct ParameterArgs {
    /// A TOML file with any of the mining parameters (see `huginn mine --print-config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Overrides: frames per second sampled.
    #[arg(long, allow_negative_numbers = true)]
    pub rate: Option<f64>,
    /// Overrides: the window L in sampled frames.
    #[arg(long)]
    pub window: Option<usize>,
    /// Overrides: every view combination (the baseline) instead of the prefilter.
    #[arg(long)]
    pub exhaustive: bool,
    /// Overrides: the pair model (sift, dust3r:…).
    #[arg(long)]
    pub model: Option<String>,
    /// Overrides: a metric depth model (depth-anything:…).
    #[arg(long)]
    pub depth: Option<String>,
    /// Overrides: the view size in pixels.
    #[arg(long)]
    pub size: Option<u32>,
}

impl ParameterArgs {
    /// The defaults, then `--config`, then each flag given. A value the config refuses is
    /// named by the flag that set it (`--window 1: window 1 must be at least 2`), as a file's
    /// is by the file: the file was checked whole when it was read, so the first flag after
    /// which the config no longer validates is the one to fix.
    pub fn config(&self) -> anyhow::Result<MineConfig> {
        let mut c = match &self.config {
            Some(path) => MineConfig::load(path)?,
            None => MineConfig::default(),
        };
        let mut set = |flag: String, change: &dyn Fn(&mut MineConfig)| -> anyhow::Result<()> {
            change(&mut c);
            validated_after(&flag, &c)
        };
        if let Some(r) = self.rate {
            set(format!("--rate {r}"), &|c| c.rate_fps = r)?;
        }
        if let Some(w) = self.window {
            set(format!("--window {w}"), &|c| c.window = w)?;
        }
        if self.exhaustive {
            set("--exhaustive".to_owned(), &|c| c.search = SearchMode::Exhaustive)?;
        }
        if let Some(m) = &self.model {
            set(format!("--model {m}"), &|c| c.model = m.clone())?;
        }
        if let Some(d) = &self.depth {
            set(format!("--depth {d}"), &|c| c.depth_model = Some(d.clone()))?;
        }
        if let Some(s) = self.size {
            set(format!("--size {s}"), &|c| c.size_px = s)?;
        }
        // Checked once more for a run with neither a file nor a flag: the defaults must hold too.
        c.validate()?;
        Ok(c)
    }
}

/// `config` validated, a value it refuses named by `flag`, the one that set it
/// (`--window 1: window 1 must be at least 2`).
pub(crate) fn validated_after(flag: &str, config: &MineConfig) -> anyhow::Result<()> {
    config.validate().map_err(|e| match e {
        ConfigError::Invalid(detail) => anyhow::anyhow!("{flag}: {detail}"),
        other => other.into(),
    })
}

/// The video's id in the store: its file name, which is what analysts see.
pub fn video_id(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// A file's source as stored: its absolute path as a `file://` URL. `huginn mine` and
/// `huginn submit` both use it, so a file has one source in either database.
pub fn file_source_uri(path: &Path) -> anyhow::Result<String> {
    let absolute =
        std::fs::canonicalize(path).with_context(|| format!("{}: cannot resolve the path", path.display()))?;
    Ok(format!("file://{}", absolute.display()))
}

pub fn mine(args: &MineArgs) -> anyhow::Result<()> {
    let config = args.parameters.config()?;
    if args.print_config {
        // The miner warns through the log when it starts; a config checked before a run
        // should say the same.
        for warning in config.warnings(config.depth_model.is_some()) {
            eprintln!("warning: {warning}");
        }
        print!("{}", toml::to_string(&config)?);
        return Ok(());
    }
    for v in &args.videos {
        if v.is_dir() {
            bail!("{}: is a directory, not a video file", v.display());
        }
        if !v.is_file() {
            bail!("{}: no such video file", v.display());
        }
    }
    let mut miner = Miner::new(config.clone())?;
    let run = mine_videos(
        &mut miner,
        &args.videos,
        &args.db,
        args.replace(),
        true,
        stop_on_signal(),
    )?;
    if !run.summary.is_empty() {
        println!("{}", run.summary);
    }
    run.into_result()
}

/// The progress bars a `huginn mine` run is drawing now, if any: the signal thread prints its
/// notice with them out of the way, as they would draw over it.
static DRAWN_BARS: std::sync::Mutex<Option<MultiProgress>> = std::sync::Mutex::new(None);

/// Registers a run's bars in [`DRAWN_BARS`] for as long as it lives.
struct BarsDrawn;

impl BarsDrawn {
    fn register(bars: &MultiProgress) -> BarsDrawn {
        if let Ok(mut drawn) = DRAWN_BARS.lock() {
            *drawn = Some(bars.clone());
        }
        BarsDrawn
    }
}

impl Drop for BarsDrawn {
    fn drop(&mut self) {
        if let Ok(mut drawn) = DRAWN_BARS.lock() {
            *drawn = None;
        }
    }
}

/// The signal that stopped this process's run, named in its last line.
static STOPPED_BY: std::sync::OnceLock<&'static str> = std::sync::OnceLock::new();

/// Set by the first Ctrl-C (or SIGTERM, as a batch scheduler sends at a job's time limit) of
/// the process: a `huginn mine` run stops the video it is mining within one batch of model
/// calls and hands its lease back, so that what it stored stays stored and the same command
/// run again resumes. A second signal quits at once.
fn stop_on_signal() -> &'static AtomicBool {
    use tokio::signal::unix::{SignalKind, signal};
    static STOP: AtomicBool = AtomicBool::new(false);
    static WATCHING: std::sync::Once = std::sync::Once::new();
    WATCHING.call_once(|| {
        let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else {
            return; // A signal then ends the process at once, as it would without this.
        };
        // Registered here, before the run starts, not when a thread gets round to it.
        let handlers = {
            let _inside = runtime.enter();
            signal(SignalKind::interrupt()).and_then(|i| Ok((i, signal(SignalKind::terminate())?)))
        };
        let Ok((mut interrupts, mut terminations)) = handlers else {
            return;
        };
        std::thread::spawn(move || {
            runtime.block_on(async {
                for signals in 0.. {
                    let got = tokio::select! {
                        i = interrupts.recv() => i.map(|_| "Ctrl-C"),
                        t = terminations.recv() => t.map(|_| "SIGTERM"),
                    };
                    let Some(name) = got else { return };
                    if signals > 0 {
                        std::process::exit(130);
                    }
                    let _ = STOPPED_BY.set(name);
                    STOP.store(true, Ordering::SeqCst);
                    let notice = format!(
                        "huginn: {name}: stopping after the current batch of model calls (Ctrl-C again quits at once)"
                    );
                    // Clone the bars out of the lock: suspend waits for a redraw in progress.
                    let drawn = DRAWN_BARS.lock().ok().and_then(|bars| bars.clone());
                    match drawn {
                        Some(bars) => bars.suspend(|| eprintln!("{notice}")),
                        None => eprintln!("\n{notice}"),
                    }
                }
            })
        });
    });
    &STOP
}

/// What [`mine_videos`] did: a printable summary, and the videos that failed.
#[derive(Debug)]
pub struct MineRun {
    pub summary: String,
    /// "PATH: why", one per video that could not be mined; the others are stored.
    pub failed: Vec<String>,
    pub videos: usize,
    /// Where a stop (Ctrl-C or SIGTERM) ended the run before its last video.
    pub stopped: Option<Stopped>,
}

/// Where a run was stopped: the video it was mining (not stored, its lease handed back), and
/// how many after it it did not start.
#[derive(Debug)]
pub struct Stopped {
    pub mining: Option<String>,
    /// Whether the video it was mining keeps results an earlier run stored (a `--replace` run).
    pub mining_kept_earlier: bool,
    pub not_started: usize,
    /// Which stored videos the run was mining again: with `--replace` the same command then
    /// starts over rather than resuming.
    pub replacing: Replace,
}

impl MineRun {
    /// An error naming every video that failed, if any did, and where the run was stopped.
    pub fn into_result(self) -> anyhow::Result<()> {
        let mut lines = self.failed.clone();
        if let Some(stopped) = &self.stopped {
            let mut left = Vec::new();
            match &stopped.mining {
                Some(id) if stopped.mining_kept_earlier => {
                    left.push(format!("{id} was being mined again and keeps its earlier results"))
                }
                Some(id) => left.push(format!("{id} was being mined and is not stored")),
                None => {}
            }
            if stopped.not_started > 0 {
                left.push(format!("{} more not started", stopped.not_started));
            }
            let again = match stopped.replacing {
                Replace::All => {
                    "the same command again starts over (--replace mines every video again; \
                     --replace-changed only those stored with other settings)"
                }
                Replace::Changed => "the same command again resumes (videos stored with these settings are skipped)",
                Replace::None => "the same command again resumes (stored videos are skipped)",
            };
            let line = format!(
                "stopped ({}): {}; {again}",
                STOPPED_BY.get().unwrap_or(&"asked to stop"),
                left.join(", ")
            );
            if self.failed.is_empty() {
                bail!("{line}");
            }
            lines.push(line);
        }
        if lines.is_empty() {
            return Ok(());
        }
        let head = match (self.failed.len(), self.videos) {
            (1, 1) => "the video failed".to_owned(),
            (f, n) if f == n => format!("all {n} videos failed"),
            (f, n) if self.stopped.is_some() => format!("{f} of {n} videos failed"),
            (f, n) => format!("{f} of {n} videos failed (the others are stored)"),
        };
        bail!("{head}:\n  {}", lines.join("\n  "))
    }
}

/// `message`, led by the video's path unless it names the video already.
fn naming(path: &Path, message: String) -> String {
    let shown = path.display().to_string();
    if message.contains(&shown) {
        message
    } else {
        format!("{shown}: {message}")
    }
}

/// Refuses a run in which two videos would get the same id before anything is mined: the
/// id is the file name, so `a/video.mp4` and `b/video.mp4` would otherwise be stored as one
/// video, the second's pairs replacing the first's.
fn refuse_shared_ids(videos: &[PathBuf]) -> anyhow::Result<Vec<(String, String)>> {
    let mut seen: Vec<(String, String, &Path)> = Vec::new();
    for path in videos {
        let id = video_id(path);
        let source = file_source_uri(path)?;
        if let Some((_, first_source, first)) = seen.iter().find(|(other, _, _)| *other == id) {
            if *first_source == source {
                bail!("{}: given twice (as {} too)", path.display(), first.display());
            }
            bail!(
                "{} and {} would both be stored as video {id:?} (a video's id is its file name): \
                 rename one, or mine them into different databases; nothing was mined",
                first.display(),
                path.display()
            );
        }
        seen.push((id, source, path));
    }
    Ok(seen.into_iter().map(|(id, source, _)| (id, source)).collect())
}

/// Mines each video and commits it, one transaction a video. A video the database already
/// holds as mined from the same file is skipped unless `replace` says to mine it again, so
/// re-running a batch resumes it; one it holds from another file refuses the whole run
/// before anything is mined. A video that fails to decode or mine is recorded as failed and the run goes on; one
/// that cannot be opened at all is named before the database is opened, and a run none of
/// whose videos can be opened opens none (a new SQLite file is not created).
pub fn mine_videos(
    miner: &mut Miner,
    videos: &[PathBuf],
    db: &str,
    replace: Replace,
    show_progress: bool,
    stop: &AtomicBool,
) -> anyhow::Result<MineRun> {
    let config = miner.config().clone();
    let parameters = config.run_parameters(&miner.model_name());
    let sources = refuse_shared_ids(videos)?;
    // Each video is opened (its container probed) before the database, so that a run none of
    // whose videos can be read creates no database file and touches no stored one.
    let mut failed = Vec::new();
    let mut probed = Vec::with_capacity(videos.len());
    for path in videos {
        match huginn_media::VideoReader::open(path) {
            Ok(reader) => probed.push(Some(reader.info().clone())),
            Err(e) => {
                failed.push(naming(path, e.to_string()));
                probed.push(None);
            }
        }
    }
    if failed.len() == videos.len() {
        return Ok(MineRun {
            summary: String::new(),
            failed,
            videos: videos.len(),
            stopped: None,
        });
    }
    // Messages name the database without its password.
    let db_url = db;
    let db = huginn_store::shown_database_url(db_url);
    let store = block_on(async {
        let store = Store::connect(db_url).await.with_context(|| format!("opening {db}"))?;
        store.migrate().await?;
        anyhow::Ok(store)
    })??;
    // Every stored video is checked before the first is mined, so that a conflict changes
    // nothing.
    let mut already_mined = Vec::new();
    for ((path, (id, source)), info) in videos.iter().zip(&sources).zip(&probed) {
        if info.is_none() {
            // Failed already, whatever the store holds of it.
            already_mined.push(None);
            continue;
        }
        let stored = match block_on(store.video(id))? {
            Ok(record) => Some(record),
            Err(huginn_store::StoreError::UnknownVideo(_)) => None,
            Err(e) => return Err(e).with_context(|| format!("reading video {id:?} from {db}")),
        };
        already_mined.push(match stored {
            Some(record) if !huginn_store::same_source(&record.source_uri, source) => bail!(
                "{}: {db} already holds a video {id:?} mined from {}, a different file: rename this one, \
                 or mine it into another database; nothing was mined",
                path.display(),
                record.source_uri
            ),
            Some(record) if record.state == "done" && replace != Replace::All => {
                let mined_with = block_on(store.mined_parameters(id))??;
                let changed = changed_settings(&mined_with, &parameters);
                if replace == Replace::Changed && !changed.is_empty() {
                    None
                } else {
                    Some((record.pair_count.unwrap_or(0), changed))
                }
            }
            _ => None,
        });
    }
    let parameter_set_id = block_on(store.parameter_set(&parameters))??;
    let bars = MultiProgress::new();
    if !show_progress {
        bars.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let _drawn = BarsDrawn::register(&bars);
    let mut lines = Vec::new();
    let mut stopped = None;
    let queue = videos.iter().zip(&sources).zip(already_mined).zip(probed);
    for (index, (((path, (id, source)), stored_pairs), info)) in queue.enumerate() {
        if stop.load(Ordering::SeqCst) {
            stopped = Some(Stopped {
                mining: None,
                mining_kept_earlier: false,
                not_started: videos.len() - index,
                replacing: replace,
            });
            break;
        }
        let Some(info) = info else { continue };
        if let Some((pairs, changed)) = stored_pairs {
            let line = if replace == Replace::Changed {
                format!(
                    "{id}: already mined into this database with these settings ({pairs} pairs), skipped; --replace mines it again"
                )
            } else if changed.is_empty() {
                format!("{id}: already mined into this database ({pairs} pairs), skipped; --replace mines it again")
            } else {
                format!(
                    "{id}: already mined into this database ({pairs} pairs) with other settings ({}), skipped; \
                     --replace-changed mines again those mined otherwise, --replace every one",
                    changed.join(", ")
                )
            };
            lines.push(line);
            continue;
        }
        if let Some(warning) = info.panorama.stretched_warning() {
            // With the bars out of the way, which would draw over it (and whose println prints
            // nothing where stderr is not a terminal).
            bars.suspend(|| eprintln!("warning: {id}: {warning}"));
        }
        let expected = info
            .duration_s
            .map(|d| (d * config.rate_fps).ceil() as u64)
            .unwrap_or(0);
        let bar = bars.add(ProgressBar::new(expected.max(1)));
        bar.set_style(
            ProgressStyle::with_template("{prefix:.bold} [{bar:30}] {pos}/{len} frames  {msg}")
                .expect("template")
                .progress_chars("=> "),
        );
        bar.set_prefix(id.clone());
        // Read just before the lease, which changes neither what it tells: how the last run
        // left the video, and whether results stored before stand (a release keeps them).
        let before_lease = block_on(store.video(id)).ok().and_then(Result::ok);
        let had_results = before_lease.as_ref().is_some_and(|r| r.committed_epoch.is_some());
        // Leased, with no run to end it: one killed outright, or one mining it now. Either
        // way this run takes it over, and the other's commit, if it comes, is refused.
        if before_lease.is_some_and(|r| r.state == "leased") {
            bars.suspend(|| {
                eprintln!(
                    "warning: {id}: {db} holds it leased by a run that has not ended (one killed, or one still mining it); \
                     mining it here takes it over"
                )
            });
        }
        let lease = block_on(async {
            let job = store
                .create_job(&NewJob {
                    idempotency_key: None,
                    parameter_set_id,
                    priority: 0,
                })
                .await?;
            store
                .add_videos(
                    job,
                    &[NewVideo {
                        id: id.clone(),
                        source_uri: source.clone(),
                        duration_s: info.duration_s,
                        width: Some(info.panorama.width as i32),
                        height: Some(info.panorama.height as i32),
                        fps: info.frame_rate,
                        metadata: serde_json::json!({}),
                        projection: Some("equirectangular".into()),
                        ..NewVideo::default()
                    }],
                )
                .await?;
            anyhow::Ok(store.lease(id, "huginn-mine").await?)
        })??;
        let progress = |p: &huginn_mine::Progress| {
            bar.set_position(p.frames_decoded as u64);
            bar.set_message(format!("{} pairs evaluated, {} kept", p.pairs_evaluated, p.pairs_kept));
        };
        let result = miner.mine_until(path, progress, stop);
        let mined: Mined = match result {
            Ok(m) => m,
            Err(MineError::Stopped) => {
                // Handed back as a worker hands back a drained lease: queued, nothing stored.
                block_on(store.finish_attempt(&lease, Outcome::Released, None))??;
                bar.abandon_with_message("stopped");
                stopped = Some(Stopped {
                    mining: Some(id.clone()),
                    mining_kept_earlier: had_results,
                    not_started: videos.len() - index - 1,
                    replacing: replace,
                });
                break;
            }
            Err(e) => {
                let message = e.to_string();
                block_on(store.finish_attempt(&lease, Outcome::Failed, Some(&message)))??;
                bar.abandon_with_message("failed");
                failed.push(naming(path, message));
                continue;
            }
        };
        bar.finish();
        let summary = serde_json::to_value(&mined.summary)?;
        let results = VideoResults {
            parameter_set_id,
            frames: mined.frames,
            pairs: mined.pairs,
            frame_pairs: mined.frame_pairs,
            summary,
        };
        let receipt = match block_on(store.commit(&lease, &results))? {
            Ok(receipt) => receipt,
            // Another `huginn mine` on the same database leased the video while this one
            // mined it (two runs of one batch at once): the fence kept this run's rows out,
            // and the other run's stand. The rest of this run's videos are still mined.
            Err(huginn_store::StoreError::StaleEpoch { .. }) => {
                failed.push(naming(
                    path,
                    format!(
                        "another huginn mine took this video over in {db} while it was mined here; \
                         this run's results were not written (the other run's are, once it finishes)"
                    ),
                ));
                continue;
            }
            Err(e) => return Err(e).with_context(|| format!("storing video {id:?} in {db}")),
        };
        block_on(store.finish_attempt(&lease, Outcome::Completed, None))??;
        let replaced = if receipt.replaced_epoch.is_some() {
            " (replacing the results stored before)"
        } else {
            ""
        };
        lines.push(format!("{id}: {}{replaced}", mined.summary));
    }
    // Only where something is: a run whose every video failed says so in its error alone.
    if !lines.is_empty() {
        lines.push(format!("stored in {db}"));
    }
    Ok(MineRun {
        summary: lines.join("\n"),
        failed,
        videos: videos.len(),
        stopped,
    })
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A synthetic video's truth.json (from `huginn synth` or `huginn demo`).
    #[arg(long)]
    pub truth: PathBuf,
    /// The database `huginn mine` wrote to.
    #[arg(long, env = "HUGINN_DATABASE_URL", default_value = crate::DEFAULT_DB)]
    pub db: String,
    /// The video's id in the store (default: the truth's video file name).
    #[arg(long)]
    pub video: Option<String>,
    /// Not needed: the window, views and translation filter are read from the parameter set
    /// the video was mined with. Given, it must agree with that set on them.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    let report = evaluate(args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", format_report(&report));
    }
    Ok(())
}

/// What `huginn eval` reports: the view pairs' figures, and the frame pairs' poses beside
/// them (one JSON object, the frame pairs' under `frame_poses`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Evaluation {
    #[serde(flatten)]
    pub view_pairs: huginn_mine::eval::Report,
    pub frame_poses: huginn_mine::eval::FramePoseReport,
}

/// How a truth file describes its video, for a message.
fn described(video: &huginn_synth::truth::VideoEntry) -> String {
    format!(
        "a {}×{} video of {} frames at {} fps ({:.2} s)",
        video.width,
        video.height,
        video.frame_count,
        video.fps,
        video.duration_s()
    )
}

/// How the stored video differs from the one the truth describes, if it does: its shape or
/// its length where the store holds them (probed by `huginn mine`), and else whether frames
/// were mined after the truth's video ends. `None` when they agree. Its size and frame rate
/// alone are not compared: a copy scaled or re-encoded at another rate has the same poses at
/// the same times, and its truth is still this one.
fn truth_mismatch(
    truth: &huginn_synth::truth::VideoEntry,
    stored: &huginn_store::VideoRecord,
    mined_times_s: &[f64],
) -> Option<String> {
    if let (Some(width), Some(height)) = (stored.width, stored.height)
        && i64::from(width) * i64::from(truth.height) != i64::from(height) * i64::from(truth.width)
    {
        return Some(format!("is {width}×{height}"));
    }
    // A container's duration may differ from frames ÷ rate by a frame's length.
    let (fps, seconds) = (f64::from(truth.fps.max(1)), truth.duration_s());
    if let Some(duration) = stored.duration_s
        && (duration - seconds).abs() > 1.5 / fps
    {
        return Some(format!("lasts {duration:.2} s"));
    }
    let mined_end = mined_times_s.iter().copied().fold(0.0, f64::max);
    (mined_end > seconds - 0.5 / fps).then(|| format!("has frames mined up to {mined_end:.2} s"))
}

/// How many ids [`held_videos`] names.
const HELD_SHOWN: usize = 10;

/// The mined videos a database holds, for a message refusing an id it does not: the first
/// [`HELD_SHOWN`] of `ids` (in id order), and `…` where there are more.
pub(crate) fn held_videos(ids: &[String]) -> String {
    match ids.len() {
        0 => "no mined video".to_owned(),
        n if n > HELD_SHOWN => format!("mined videos {}, …", ids[..HELD_SHOWN].join(", ")),
        _ => format!("mined videos {}", ids.join(", ")),
    }
}

pub fn evaluate(args: &EvalArgs) -> anyhow::Result<Evaluation> {
    let truth = huginn_synth::Truth::load(&args.truth)?;
    let id = args
        .video
        .clone()
        .unwrap_or_else(|| video_id(Path::new(&truth.video.file)));
    // Messages name the database without its password.
    let db = huginn_store::shown_database_url(&args.db);
    let stored = block_on(async {
        let store = Store::open_existing(&args.db)
            .await
            .with_context(|| format!("opening {db}"))?;
        let record = store.video(&id).await;
        if let Err(huginn_store::StoreError::UnknownVideo(_)) = record {
            // Say what it does hold: the id is the mined file's name, and the truth's may differ.
            let ids = store.mined_video_ids(HELD_SHOWN + 1).await?;
            bail!(
                "{db} holds no video {id:?} ({}); --video ID names the one to evaluate",
                held_videos(&ids)
            );
        }
        let record = record?;
        let pairs = store.stored_pairs(&id).await?;
        let frame_pairs = store.stored_frame_pairs(&id).await?;
        let summary = store.summary(&id).await?;
        let times = store.frame_times(&id).await?;
        let parameters = store.mined_parameters(&id).await?;
        anyhow::Ok((record, pairs, frame_pairs, summary, times, parameters))
    })??;
    let (record, pairs, frame_pairs, summary, times, parameters) = stored;
    if times.is_empty() {
        // A video stored without results is one whose mining was stopped or failed.
        match (record.state.as_str(), &record.last_error) {
            ("failed" | "dead", Some(error)) => {
                bail!("{db}: video {id} has no results: its mining failed ({error})")
            }
            ("queued" | "leased", _) => bail!(
                "{db}: video {id} has no results yet: its mining did not finish (a run was stopped, \
                 or is still going); huginn mine it again"
            ),
            _ => bail!("{db}: video {id} has no mined frames (run huginn mine first)"),
        }
    }
    // The truth of another video by the same file name would be read without a word (each
    // mined time takes the truth's nearest frame).
    if let Some(mismatch) = truth_mismatch(&truth.video, &record, &times) {
        bail!(
            "{}: describes {}, but {db}'s video {id} {mismatch}: the truth is another video's",
            args.truth.display(),
            described(&truth.video)
        );
    }
    // The truth's pairs are counted over the window and views the video was mined with: with
    // any others, recall and precision would measure a search that never ran.
    let config = MineConfig::from_stored(&parameters).with_context(|| format!("{db}: video {id}"))?;
    if let Some(path) = &args.config {
        let given = MineConfig::load(path)?;
        let differ = differences(&what_eval_reads(&config), &what_eval_reads(&given), "there");
        if !differ.is_empty() {
            bail!(
                "{db}: video {id} was mined with other settings than {} says ({}); leave --config out \
                 to evaluate it as it was mined",
                path.display(),
                differ.join(", ")
            );
        }
    }
    let calls = summary.as_ref().and_then(|s| s["model_calls"].as_f64());
    Ok(Evaluation {
        view_pairs: huginn_mine::eval::evaluate(&truth, &config, &times, &pairs, calls),
        frame_poses: huginn_mine::eval::evaluate_frame_poses(&truth, &frame_pairs),
    })
}

/// How this run's parameter set ([`MineConfig::run_parameters`]) differs from the
/// one a video was mined with, so that a skipped video says when it would come out otherwise.
/// A cluster job's set is the config alone: only the config is compared then.
fn changed_settings(mined_with: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    // Read through the config, so that fields a cluster job left out compare as their defaults.
    let Ok(stored) = MineConfig::from_stored(mined_with) else {
        return vec!["a mining config this version cannot read".into()];
    };
    let wrapped = mined_with.get("mine").is_some();
    let comparable = |set: &serde_json::Value, config: serde_json::Value| {
        if wrapped {
            serde_json::json!({ "mine": config, "model": set["model"], "huginn": set["huginn"] })
        } else {
            serde_json::json!({ "mine": config })
        }
    };
    differences(
        &comparable(mined_with, stored.parameters()),
        &comparable(now, now["mine"].clone()),
        "now",
    )
}

/// What evaluation reads from a mining config: the frame pairs searched (the window), the
/// views cut, and the translation filter's threshold. Named as in mine.toml; written out
/// field by field so that a renamed field cannot drop out of the comparison unnoticed.
fn what_eval_reads(c: &MineConfig) -> serde_json::Value {
    serde_json::json!({
        "window": c.window,
        "yaws_deg": c.yaws_deg,
        "pitch_deg": c.pitch_deg,
        "fov_deg": c.fov_deg,
        "size_px": c.size_px,
        "min_translation_m": c.min_translation_m,
    })
}

/// "key stored when mined, given `now`" for each setting whose values differ.
fn differences(stored: &serde_json::Value, given: &serde_json::Value, now: &str) -> Vec<String> {
    huginn_store::setting_differences(stored, given, ("when mined", now))
}

pub fn format_report(evaluation: &Evaluation) -> String {
    let (r, f) = (&evaluation.view_pairs, &evaluation.frame_poses);
    let opt = |v: Option<f64>, unit: &str, scale: f64| {
        v.map(|v| format!("{:.2}{unit}", v * scale))
            .unwrap_or_else(|| "–".into())
    };
    let frame_poses = format!(
        "frame pairs               {}\n\
         … rotation error          {} median, {} at the 90th percentile\n\
         … direction error         {} median, {} at the 90th percentile\n\
         … metric scale error      {} median, {} at the 90th percentile  ({} frame pairs with a scale)\n",
        f.frame_pairs,
        opt(f.median_rotation_error_deg, "°", 1.0),
        opt(f.p90_rotation_error_deg, "°", 1.0),
        opt(f.median_direction_error_deg, "°", 1.0),
        opt(f.p90_direction_error_deg, "°", 1.0),
        opt(f.median_scale_error, "%", 100.0),
        opt(f.p90_scale_error, "%", 100.0),
        f.scaled_frame_pairs,
    );
    let view_pairs = format!(
        "pairs stored              {}\n\
         precision                 {:.3}  ({} of them truly overlap)\n\
         recall                    {:.3}  ({} of {} true window pairs)\n\
         … by frame pair           {:.3}  ({} of {} frame pairs with a true pair)\n\
         rotation error (median)   {}\n\
         … of pairs disagreeing    {}  ({} pairs disagree with their frame pair's pose)\n\
         direction error (median)  {}\n\
         … of pairs with no scale  {}  ({} pairs keep only a direction)\n\
         metric scale error (med.) {}  ({} at the 90th percentile; {} pairs with a scale)\n\
         borrowed scale error      {}  ({} pairs borrowed a scale)\n\
         found by propagation      {}\n\
         model calls per kept pair {}\n",
        r.stored_pairs,
        r.precision,
        r.correct_pairs,
        r.recall,
        r.true_pairs_found,
        r.true_pairs,
        r.frame_pair_recall,
        r.true_frame_pairs_found,
        r.true_frame_pairs,
        opt(r.median_rotation_error_deg, "°", 1.0),
        opt(r.median_disagreeing_rotation_error_deg, "°", 1.0),
        r.disagreeing_pairs,
        opt(r.median_direction_error_deg, "°", 1.0),
        opt(r.median_unscaled_direction_error_deg, "°", 1.0),
        r.unscaled_direction_pairs,
        opt(r.median_scale_error, "%", 100.0),
        opt(r.p90_scale_error, "%", 100.0),
        r.scaled_pairs,
        opt(r.median_borrowed_scale_error, "%", 100.0),
        r.borrowed_scale_pairs,
        r.propagated_pairs,
        opt(r.model_calls_per_kept_pair, "", 1.0),
    );
    view_pairs + &frame_poses
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_truth_of_another_video_is_told_by_what_the_store_holds() {
        let truth = huginn_synth::truth::VideoEntry {
            file: "video.mp4".into(),
            width: 1024,
            height: 512,
            fps: 2,
            frame_count: 10,
        };
        let stored = |width: Option<i32>, height: Option<i32>, duration_s| huginn_store::VideoRecord {
            id: "video.mp4".into(),
            job_id: 1,
            state: "done".into(),
            attempts: 1,
            last_error: None,
            current_epoch: 1,
            committed_epoch: Some(1),
            stale_commits: 0,
            frame_count: Some(5),
            pair_count: Some(3),
            source_uri: "file:///video.mp4".into(),
            width,
            height,
            fps: Some(2.0),
            duration_s,
        };
        let mined = [0.0, 1.0, 2.0, 3.0, 4.0];
        let known = |width, height, duration| truth_mismatch(&truth, &stored(width, height, duration), &mined);
        assert_eq!(known(Some(1024), Some(512), Some(5.0)), None);
        // A container's length may be a frame off; a copy scaled down is the same video.
        assert_eq!(known(Some(1024), Some(512), Some(5.5)), None);
        assert_eq!(known(Some(512), Some(256), Some(5.0)), None);
        assert_eq!(
            known(Some(1920), Some(1080), Some(5.0)).as_deref(),
            Some("is 1920×1080")
        );
        assert_eq!(known(Some(1024), Some(512), Some(6.0)).as_deref(), Some("lasts 6.00 s"));
        // With nothing stored but the frames' times, only frames past the truth's end tell.
        assert_eq!(known(None, None, None), None);
        let past = [0.0, 2.0, 4.0, 6.0];
        assert_eq!(
            truth_mismatch(&truth, &stored(None, None, None), &past).as_deref(),
            Some("has frames mined up to 6.00 s")
        );
        assert_eq!(described(&truth), "a 1024×512 video of 10 frames at 2 fps (5.00 s)");
    }

    #[test]
    fn a_skipped_video_names_the_settings_it_was_mined_with() {
        let now = MineConfig::default();
        assert!(changed_settings(&now.run_parameters("sift"), &now.run_parameters("sift")).is_empty());
        let mut then = MineConfig {
            window: 6,
            ..MineConfig::default()
        };
        then.refine.max_calls = 1;
        assert_eq!(
            changed_settings(&then.run_parameters("dust3r"), &now.run_parameters("sift")),
            [
                "refine.max_calls 1 when mined, 4 now",
                "window 6 when mined, 20 now",
                "model \"dust3r\" when mined, \"sift\" now",
            ]
        );
        // A cluster job's set is the config alone, fields left out meaning their defaults.
        assert!(changed_settings(&json!({}), &now.run_parameters("sift")).is_empty());
        assert_eq!(
            changed_settings(&json!({"window": 6}), &now.run_parameters("sift")),
            ["window 6 when mined, 20 now"]
        );
        assert_eq!(
            changed_settings(&json!({"windw": 6}), &now.run_parameters("sift")),
            ["a mining config this version cannot read"]
        );
    }
}
