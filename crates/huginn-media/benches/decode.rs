//! Decode and 1 fps sampling, against `ffmpeg -i F -vf fps=1 -f null -` on the same files
//! in the same run. Huginn's figure includes converting each sampled frame to RGB, which the
//! pipeline needs and the ffmpeg command does not do.
//!
//! `cargo bench -p huginn-media --bench decode` (needs the ffmpeg command line). The test
//! files (H.264, 10 s at 30 fps, noisy so the bit rate is realistic) are made once under
//! `target/bench-media`.

use huginn_media::VideoReader;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn make_clip(path: &Path, width: u32, height: u32) {
    if path.exists() {
        return;
    }
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let source = format!("testsrc2=size={width}x{height}:rate=30,noise=alls=12:allf=t");
    let ok = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi", "-i", &source, "-t", "10"])
        .args([
            "-c:v", "libx264", "-preset", "veryfast", "-crf", "23", "-pix_fmt", "yuv420p",
        ])
        .arg(path)
        .status()
        .expect("the ffmpeg command line")
        .success();
    assert!(ok, "could not make {}", path.display());
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time_huginn(path: &Path) -> (f64, usize) {
    let start = Instant::now();
    let mut frames = 0;
    for frame in VideoReader::open(path).unwrap().sample(1.0).unwrap() {
        std::hint::black_box(frame.unwrap());
        frames += 1;
    }
    (start.elapsed().as_secs_f64(), frames)
}

fn time_ffmpeg(path: &Path) -> f64 {
    let start = Instant::now();
    let ok = Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-vf", "fps=1", "-f", "null", "-"])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    start.elapsed().as_secs_f64()
}

fn main() {
    let target = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-media");
    let runs = 3;
    println!("decode + 1 fps sampling, H.264 10 s at 30 fps, median of {runs} runs:");
    for (w, h) in [(3840, 1920), (1920, 960)] {
        let path = target.join(format!("clip_{w}x{h}.mp4"));
        make_clip(&path, w, h);
        let mut ours = Vec::new();
        let mut theirs = Vec::new();
        let mut frames = 0;
        for _ in 0..runs {
            // Interleaved, so both see the same machine state.
            let (t, n) = time_huginn(&path);
            ours.push(t);
            frames = n;
            theirs.push(time_ffmpeg(&path));
        }
        let (ours, theirs) = (median(ours), median(theirs));
        println!(
            "  {w}x{h}: huginn {:.3} s ({frames} RGB frames), ffmpeg {:.3} s, ratio huginn/ffmpeg {:.2}x (goal <= 1.1x)",
            ours,
            theirs,
            ours / theirs
        );
    }
}
