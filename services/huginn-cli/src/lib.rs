//! The `huginn` command line. Each subcommand is a function over the libraries; this crate
//! owns argument parsing, progress display and output formatting, nothing else.

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use huginn_core::{ProjectionMap, ViewSpec, render_view};
use huginn_media::{VideoReader, is_image_path, load_image, save_image};
use huginn_synth::{SceneKind, SynthConfig, Truth};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

mod cluster;
mod export;
mod manifest;
mod mine;
mod pair;
pub use cluster::{DeadArgs, JobArgs, JobsArgs, Remote, RetryArgs, SubmitArgs, WatchArgs};
pub use export::ExportArgs;
pub use mine::{EvalArgs, MineArgs, ParameterArgs};
pub use pair::PairArgs;

#[derive(Debug, Parser)]
#[command(
    name = "huginn",
    version,
    about = "Turns 360° videos into posed multi-view training pairs."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Synthesise a short scene, mine it, and measure the pairs against its truth.
    Demo(DemoArgs),
    /// Render a synthetic 360° video of a textured scene with known camera poses.
    Synth(SynthArgs),
    /// Cut one perspective view out of a panorama image or a video frame.
    Views(ViewsArgs),
    /// Mine 360° videos into posed view pairs, in one process, into a database.
    Mine(MineArgs),
    /// Measure mined pairs against a synthetic video's truth.
    Eval(EvalArgs),
    /// Write stored pairs as training data: both views of every pair as images, and one JSON
    /// line per pair with their intrinsics and pose.
    Export(ExportArgs),
    /// Estimate the relative pose and overlap of two views, printed as JSON.
    Pair(PairArgs),
    /// Print what Huginn reads from a video: codec, size, rate, duration, projection.
    Probe(ProbeArgs),
    /// Create or upgrade the database schema (Postgres or SQLite).
    Migrate(MigrateArgs),
    /// Submit videos to a cluster's coordinator as one job.
    Submit(SubmitArgs),
    /// Show a job: its videos by state, work in flight, pairs stored.
    Status(JobArgs),
    /// Follow a job with a progress bar until it finishes.
    Watch(WatchArgs),
    /// Cancel a job: queued videos are dropped, leased ones stopped.
    Cancel(JobArgs),
    /// List jobs, newest first.
    Jobs(JobsArgs),
    /// List dead-lettered and failed videos with their last error.
    Dead(DeadArgs),
    /// Queue dead or failed videos again.
    Retry(RetryArgs),
}

#[derive(Debug, Args)]
pub struct MigrateArgs {
    /// postgres://… or sqlite:PATH.
    #[arg(long, env = "HUGINN_DATABASE_URL", default_value = DEFAULT_DB)]
    pub db: String,
}

/// The embedded default for one machine: a SQLite file in the working folder.
pub const DEFAULT_DB: &str = "sqlite:huginn.db";

/// Runs an async operation from the synchronous command line. One runtime for the whole
/// process: a Postgres pool made in one runtime dies with it, so a runtime per call would
/// break every later query.
fn block_on<F: std::future::Future>(future: F) -> anyhow::Result<F::Output> {
    static RUNTIME: std::sync::OnceLock<tokio::runtime::Runtime> = std::sync::OnceLock::new();
    if RUNTIME.get().is_none() {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        let _ = RUNTIME.set(runtime);
    }
    Ok(RUNTIME.get().expect("set above").block_on(future))
}

fn migrate(args: &MigrateArgs) -> anyhow::Result<()> {
    // Named without its password.
    let db = huginn_store::shown_database_url(&args.db);
    block_on(async {
        let store = huginn_store::Store::connect(&args.db).await?;
        store.migrate().await?;
        println!("{db}: schema is up to date ({})", store.backend_name());
        anyhow::Ok(())
    })?
    .with_context(|| format!("migrating {db}"))
}

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output folder: video.mp4 and truth.json are written there.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub seconds: f64,
    #[arg(long, default_value_t = 10)]
    pub fps: u32,
    /// Panorama width in pixels (height is half).
    #[arg(long, default_value_t = 2048)]
    pub width: u32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// room, street or loop.
    #[arg(long, default_value = "room", value_parser = parse_kind)]
    pub scene: SceneKind,
    /// Add an object that moves on its own.
    #[arg(long)]
    pub moving_object: bool,
    /// Camera height above the floor in metres.
    #[arg(long, default_value_t = 1.6, allow_negative_numbers = true)]
    pub camera_height: f64,
}

fn parse_kind(s: &str) -> Result<SceneKind, String> {
    s.parse()
}

#[derive(Debug, Args)]
pub struct ViewsArgs {
    /// A panorama image (PNG, JPEG) or a video.
    pub input: PathBuf,
    /// Degrees, + turns right.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub yaw: f64,
    /// Degrees, + looks up.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub pitch: f64,
    /// Degrees, + turns the camera clockwise about its axis.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub roll: f64,
    /// Horizontal field of view in degrees.
    #[arg(long, default_value_t = 90.0)]
    pub fov: f64,
    /// Output side in pixels (square).
    #[arg(long, default_value_t = 512)]
    pub size: u32,
    /// Output image (.png or .jpg).
    #[arg(long)]
    pub out: PathBuf,
    /// For a video: the time of the frame, in seconds (the nearest frame is used).
    #[arg(long, allow_negative_numbers = true)]
    pub at: Option<f64>,
}

#[derive(Debug, Args)]
pub struct ProbeArgs {
    pub video: PathBuf,
    /// Print JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to put the synthetic video, its truth and the cut views.
    #[arg(long, default_value = "huginn-demo")]
    pub out: PathBuf,
    #[arg(long, default_value = "room", value_parser = parse_kind)]
    pub scene: SceneKind,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 6.0, allow_negative_numbers = true)]
    pub seconds: f64,
    /// Frames sampled per second of video.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub rate: f64,
    /// Where to store the results (default: OUT/huginn.db, SQLite).
    #[arg(long)]
    pub db: Option<String>,
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => demo(&args),
        Command::Synth(args) => synth(&args),
        Command::Views(args) => views(&args),
        Command::Probe(args) => probe(&args),
        Command::Pair(args) => pair::pair(&args),
        Command::Mine(args) => mine::mine(&args),
        Command::Eval(args) => mine::eval(&args),
        Command::Export(args) => export::export(&args),
        Command::Migrate(args) => migrate(&args),
        Command::Submit(args) => cluster::submit(&args),
        Command::Status(args) => cluster::status(&args),
        Command::Watch(args) => cluster::watch(&args),
        Command::Cancel(args) => cluster::cancel(&args),
        Command::Jobs(args) => cluster::jobs(&args),
        Command::Dead(args) => cluster::dead(&args),
        Command::Retry(args) => cluster::retry(&args),
    }
}

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:30}] {pos}/{len} {elapsed_precise}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

fn synth(args: &SynthArgs) -> anyhow::Result<()> {
    let config = SynthConfig {
        kind: args.scene,
        seed: args.seed,
        seconds: args.seconds,
        fps: args.fps,
        width: args.width,
        moving_object: args.moving_object,
        camera_height_m: args.camera_height,
        ..SynthConfig::default()
    };
    config.validate()?;
    let truth = render_scene(&config, &args.out)?;
    println!(
        "wrote {} ({} frames, {}×{}, {} fps) and {}",
        args.out.join("video.mp4").display(),
        truth.video.frame_count,
        truth.video.width,
        truth.video.height,
        truth.video.fps,
        args.out.join("truth.json").display()
    );
    Ok(())
}

/// Synth and demo write OUT/video.mp4 and OUT/truth.json over an earlier scene's, so that they
/// can be run again; but a folder whose video.mp4 or truth.json is not an earlier scene's (a
/// user's own video, say) is refused, since writing there would destroy it.
fn refuse_overwriting_other_files(out: &Path) -> anyhow::Result<()> {
    let (video, truth) = (out.join("video.mp4"), out.join("truth.json"));
    let earlier_scene = truth.is_file() && Truth::load(&truth).is_ok();
    for file in [&truth, &video] {
        if file.exists() && !earlier_scene {
            bail!(
                "--out {}: holds a {} that no earlier huginn synth wrote (no truth.json of its \
                 own beside it); not overwritten: give another folder",
                out.display(),
                file.file_name().unwrap_or_default().to_string_lossy()
            );
        }
    }
    Ok(())
}

fn render_scene(config: &SynthConfig, out: &Path) -> anyhow::Result<Truth> {
    // The folder is made when missing; an existing file by that name would read as "File exists".
    if out.exists() && !out.is_dir() {
        bail!(
            "--out {}: is a file, not a folder (it is where video.mp4 and truth.json go)",
            out.display()
        );
    }
    refuse_overwriting_other_files(out)?;
    let bar = progress_bar(config.frame_count(), "rendering");
    let truth = huginn_synth::synthesize(config, out, |done, _| bar.set_position(done))
        .with_context(|| format!("synthesising a {} scene into {}", config.kind.name(), out.display()))?;
    bar.finish_and_clear();
    Ok(truth)
}

fn views(args: &ViewsArgs) -> anyhow::Result<()> {
    let spec = ViewSpec {
        yaw_deg: args.yaw,
        pitch_deg: args.pitch,
        roll_deg: args.roll,
        fov_deg: args.fov,
        width: args.size,
        height: args.size,
    };
    spec.validate().context("invalid view")?;
    // Before the input is decoded, which for a video can take a while.
    if !is_image_path(&args.out) {
        bail!("--out {}: the name must end in .png or .jpg", args.out.display());
    }
    let pano = if is_image_path(&args.input) {
        if args.at.is_some() {
            bail!("{}: --at applies to videos, this is an image", args.input.display());
        }
        load_image(&args.input)?
    } else {
        VideoReader::open(&args.input)?.frame_at(args.at.unwrap_or(0.0))?.image
    };
    let map = ProjectionMap::new(spec, pano.width(), pano.height())?;
    save_image(&render_view(&pano, &map), &args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn probe(args: &ProbeArgs) -> anyhow::Result<()> {
    let reader = VideoReader::open(&args.video)?;
    let info = reader.info();
    if args.json {
        println!("{}", serde_json::to_string_pretty(info)?);
        return Ok(());
    }
    let opt = |v: Option<f64>, unit: &str| v.map(|v| format!("{v:.3} {unit}")).unwrap_or_else(|| "unknown".into());
    println!("file        {}", info.path.display());
    println!("container   {}", info.container);
    println!("codec       {}", info.codec);
    println!("frame size  {}×{}", info.frame_width, info.frame_height);
    println!("frame rate  {}", opt(info.frame_rate, "fps"));
    println!("duration    {}", opt(info.duration_s, "s"));
    let p = &info.panorama;
    println!(
        "panorama    {}×{} equirectangular{}{}, stereo {:?}",
        p.width,
        p.height,
        if p.projection_assumed {
            " (assumed: no spherical metadata)"
        } else {
            ""
        },
        if p.two_to_one { "" } else { ", NOT 2:1 (stretched)" },
        p.stereo
    );
    Ok(())
}

/// The four headings of PIPELINE.md's default views.
const DEMO_YAWS: [f64; 4] = [0.0, 90.0, 180.0, 270.0];

fn demo(args: &DemoArgs) -> anyhow::Result<()> {
    // Checked before the scene is rendered, which takes a while.
    let mine_config = huginn_mine::MineConfig {
        rate_fps: args.rate,
        ..huginn_mine::MineConfig::default()
    };
    mine::validated_after(&format!("--rate {}", args.rate), &mine_config)?;
    let config = SynthConfig {
        kind: args.scene,
        seed: args.seed,
        seconds: args.seconds,
        fps: 10,
        width: 2048,
        ..SynthConfig::default()
    };
    println!(
        "1. synthesising a {:.0} s {} scene (seed {}) into {}",
        config.seconds,
        config.kind.name(),
        config.seed,
        args.out.display()
    );
    let truth = render_scene(&config, &args.out)?;
    let video = args.out.join("video.mp4");
    let reader = VideoReader::open(&video)?;
    let info = reader.info().clone();
    println!(
        "2. decoding {} ({}, {}×{}, {:.2} s) at {} frame(s) per second",
        video.display(),
        info.codec,
        info.frame_width,
        info.frame_height,
        info.duration_s.unwrap_or(f64::NAN),
        args.rate
    );
    let views_dir = args.out.join("views");
    std::fs::create_dir_all(&views_dir).with_context(|| format!("creating {}", views_dir.display()))?;
    let specs: Vec<ViewSpec> = DEMO_YAWS
        .iter()
        .map(|&yaw| ViewSpec::square(yaw, 0.0, 90.0, 512))
        .collect();
    let maps = specs
        .iter()
        .map(|s| ProjectionMap::new(*s, info.panorama.width, info.panorama.height))
        .collect::<Result<Vec<_>, _>>()?;
    println!("3. cutting views at yaw 0/90/180/270 (90° FOV, 512 px) and checking them against the renderer");
    println!();
    println!(
        "{:>5} {:>7} {:>24} {:>8}  photometric error per view (mean |Δ| of 255)",
        "frame", "time s", "camera position (m)", "heading"
    );
    let mut worst = 0.0f64;
    let mut count = 0;
    let mut sampled = Vec::new();
    for frame in reader.sample(args.rate)? {
        let frame = frame?;
        let truth_frame = truth.frame_nearest(frame.time_s);
        sampled.push((frame.index as u32, frame.time_s, truth_frame.clone()));
        let mut errors = Vec::new();
        for (spec, map) in specs.iter().zip(&maps) {
            let cut = render_view(&frame.image, map);
            let direct = truth.render_view(truth_frame, spec);
            let err = huginn_synth::mean_absolute_error(&cut, &direct);
            worst = worst.max(err);
            errors.push(format!("{err:5.2}"));
            save_image(
                &cut,
                views_dir.join(format!("f{:03}_yaw{:03.0}.png", frame.index, spec.yaw_deg)),
            )?;
        }
        let p = truth_frame.position_m;
        println!(
            "{:>5} {:>7.2} {:>24} {:>7.1}°  {}",
            frame.index,
            frame.time_s,
            format!("({:.2}, {:.2}, {:.2})", p[0], p[1], p[2]),
            truth_frame.heading_deg,
            errors.join("  ")
        );
        count += 1;
    }
    println!();
    println!(
        "{count} frames, {} views written to {}; worst view error {worst:.2}/255 (H.264 and resampling).",
        count * specs.len(),
        views_dir.display()
    );
    let db = args
        .db
        .clone()
        .unwrap_or_else(|| format!("sqlite:{}", args.out.join("huginn.db").display()));
    println!();
    println!("4. mining the video (sift, prefilter, refinement, camera-height scale, propagation) into {db}");
    let mut miner = huginn_mine::Miner::new(mine_config)?;
    // The demo owns its database: running it again (another scene or seed, written to the
    // same place) replaces what it stored before.
    let run = mine::mine_videos(
        &mut miner,
        std::slice::from_ref(&video),
        &db,
        mine::Replace::All,
        false,
        &std::sync::atomic::AtomicBool::new(false),
    )?;
    for line in run.summary.lines() {
        println!("   {line}");
    }
    run.into_result()?;
    println!();
    println!("5. evaluating the stored pairs against the truth");
    let report = mine::evaluate(&EvalArgs {
        truth: args.out.join("truth.json"),
        db: db.clone(),
        video: None,
        config: None,
        json: false,
    })?;
    for line in mine::format_report(&report).lines() {
        println!("   {line}");
    }
    println!();
    println!(
        "   query them: sqlite3 {} 'SELECT * FROM video_summary'",
        args.out.join("huginn.db").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{Cli, Command};
    use clap::Parser;

    /// A value with a leading minus is the flag's value, so that our own check says what is
    /// wrong with it (or takes it, for an angle). clap used to read `--yaw -90,0` as the short
    /// flags -9 and -0, and `--at -1` as an unknown argument.
    #[test]
    fn a_negative_value_reaches_its_flag() {
        let parsed = |args: &[&str]| Cli::try_parse_from(args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
        match parsed(&[
            "huginn", "pair", "a.jpg", "b.jpg", "--yaw", "-90,0", "--pitch", "-10,-5",
        ])
        .command
        {
            Command::Pair(p) => assert_eq!((p.yaw, p.pitch), (Some(vec![-90.0, 0.0]), Some(vec![-10.0, -5.0]))),
            other => panic!("{other:?}"),
        }
        match parsed(&["huginn", "pair", "v.mp4", "--at", "-1,2", "--yaw", "0,0"]).command {
            Command::Pair(p) => assert_eq!(p.at, Some(vec![-1.0, 2.0])),
            other => panic!("{other:?}"),
        }
        match parsed(&["huginn", "views", "v.mp4", "--at", "-1", "--out", "o.png"]).command {
            Command::Views(v) => assert_eq!(v.at, Some(-1.0)),
            other => panic!("{other:?}"),
        }
        match parsed(&["huginn", "mine", "v.mp4", "--rate", "-1"]).command {
            Command::Mine(m) => assert_eq!(m.parameters.rate, Some(-1.0)),
            other => panic!("{other:?}"),
        }
        match parsed(&[
            "huginn",
            "synth",
            "--out",
            "s",
            "--camera-height",
            "-1",
            "--seconds",
            "-2",
        ])
        .command
        {
            Command::Synth(s) => assert_eq!((s.camera_height, s.seconds), (-1.0, -2.0)),
            other => panic!("{other:?}"),
        }
    }
}
