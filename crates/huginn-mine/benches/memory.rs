//! Memory as videos get longer (not a test): mines 3840×1920 synthetic videos of 1, 3 and 10
//! minutes, each in a fresh process, and prints each run's peak resident memory (VmHWM) and
//! the ratio of the longest to the shortest. Flat memory means a ratio near 1: the pipeline
//! holds the window's panoramas, not the video's.
//!
//! `cargo bench -p huginn-mine --bench memory [-- MINUTES...] [--render-all]`
//!
//! By default a 60-s walk is rendered once at 3840×1920 and repeated (stream copy, no
//! re-encoding) to each length, since rendering ten minutes of 4K takes longer than mining
//! it; `--render-all` renders every length as one continuous walk instead. The mining settings
//! are the defaults except the ones below (`settings()`), chosen so the ten-minute run takes
//! minutes on two cores; every buffer the defaults have (window of panoramas, view and
//! keypoint caches, frames spilled for propagation) is still there.

use huginn_mine::config::{PrefilterConfig, RefineConfig};
use huginn_mine::{MineConfig, Miner};
use huginn_synth::{SceneKind, SynthConfig};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn settings() -> MineConfig {
    MineConfig {
        rate_fps: 0.5,
        size_px: 256,
        window: 8,
        refine: RefineConfig {
            max_calls: 1,
            ..Default::default()
        },
        prefilter: PrefilterConfig {
            coarse_size_px: 128,
            ..Default::default()
        },
        ..MineConfig::default()
    }
}

fn peak_rss_mib() -> f64 {
    huginn_tests::peak_rss_mib(std::process::id())
}

/// The child: mines one video and prints one line of figures.
fn child(video: &Path) {
    huginn_mine::keep_freed_memory();
    let mut miner = Miner::new(settings()).unwrap();
    let start = Instant::now();
    let mined = miner.mine(video, |_| {}).unwrap();
    println!(
        "{} {} {} {:.1} {:.1}",
        mined.frames.len(),
        mined.summary.model_calls,
        mined.pairs.len(),
        start.elapsed().as_secs_f64(),
        peak_rss_mib()
    );
}

fn render(dir: &Path, seconds: f64) -> PathBuf {
    let out = dir.join(format!("walk-{seconds}"));
    huginn_synth::synthesize(
        &SynthConfig {
            kind: SceneKind::Street,
            seed: 11,
            seconds,
            fps: 1,
            width: 3840,
            ..SynthConfig::default()
        },
        &out,
        |_, _| {},
    )
    .unwrap();
    out.join("video.mp4")
}

/// `clip` repeated `times` times into one file, without re-encoding.
fn repeat(clip: &Path, times: usize, out: &Path) {
    let list = out.with_extension("txt");
    let line = format!("file '{}'\n", clip.display());
    std::fs::write(&list, line.repeat(times)).unwrap();
    let status = Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-f", "concat", "-safe", "0", "-i"])
        .arg(&list)
        .args(["-c", "copy"])
        .arg(out)
        .status()
        .expect("ffmpeg runs (scripts/install.sh installs it)");
    assert!(status.success(), "ffmpeg concat failed");
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Some(k) = args.iter().position(|a| a == "--child") {
        child(Path::new(&args[k + 1]));
        return;
    }
    let render_all = args.iter().any(|a| a == "--render-all");
    let mut minutes: Vec<usize> = args.iter().filter_map(|a| a.parse().ok()).collect();
    if minutes.is_empty() {
        minutes = vec![1, 3, 10];
    }
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let clip = (!render_all).then(|| render(dir.path(), 60.0));
    let videos: Vec<PathBuf> = minutes
        .iter()
        .map(|&m| match &clip {
            Some(clip) => {
                let out = dir.path().join(format!("repeated-{m}.mp4"));
                repeat(clip, m, &out);
                out
            }
            None => render(dir.path(), 60.0 * m as f64),
        })
        .collect();
    eprintln!("videos ready in {:.0} s", started.elapsed().as_secs_f64());
    let s = settings();
    println!(
        "peak memory mining 3840×1920 street video ({}), sift, {} fps, {}×{} views, window {}, propagation on, each length in a fresh process:",
        if render_all {
            "rendered at every length"
        } else {
            "a 60-s walk repeated"
        },
        s.rate_fps,
        s.size_px,
        s.size_px,
        s.window
    );
    let mut peaks = Vec::new();
    for (m, video) in minutes.iter().zip(&videos) {
        let output = Command::new(std::env::current_exe().unwrap())
            .arg("--child")
            .arg(video)
            .output()
            .unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        let line = String::from_utf8_lossy(&output.stdout);
        let f: Vec<f64> = line.split_whitespace().filter_map(|v| v.parse().ok()).collect();
        println!(
            "  {m:>3} min: {:>4} frames, {:>6} model calls, {:>5} pairs, {:>6.0} s, peak RSS {:>5.0} MiB",
            f[0], f[1], f[2], f[3], f[4]
        );
        peaks.push(f[4]);
    }
    if let (Some(first), Some(last)) = (peaks.first(), peaks.last()) {
        println!(
            "  peak RSS of the {}-min run ÷ the {}-min run: {:.2}",
            minutes.last().unwrap(),
            minutes[0],
            last / first
        );
    }
}
