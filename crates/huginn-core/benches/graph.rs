//! How the frame graph's averaged baselines scale with the length of a video: a walk of N
//! frames, each fitted to the next seven (as the miner's window fits them), every fit's
//! length a few per cent off and one in twenty far off (a floor fitted from far apart), timed
//! with the fits far off left out (the default) and with Huber's rule alone
//! (`max_length_residual = 0`) in the same run.
//!
//! `cargo bench -p huginn-core --bench graph [-- [--window K] N...]` (default 50 200 800 3200).

use huginn_core::graph::{AveragedGraph, AveragingSettings, averaged_graph};
use huginn_core::scale::{FramePose, ScaleSource};
use nalgebra::{Rotation3, Vector3};
use std::time::Instant;

/// Frames t < u are fitted when u − t < window: 8 unless `--window K` says otherwise (the
/// miner's default is 20).
const WINDOW: usize = 8;

/// A small deterministic generator (xorshift), so that every run times the same graph.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn symmetric(&mut self, half_width: f64) -> f64 {
        (2.0 * self.uniform() - 1.0) * half_width
    }
}

/// A walk of `n` frames 1.2 m apart that turns as it goes, with its fitted frame poses.
fn walk(n: usize, window: usize, noise: &mut Noise) -> (Vec<Vector3<f64>>, Vec<FramePose>) {
    let mut heading = 0.0f64;
    let mut centres = vec![Vector3::zeros()];
    for _ in 1..n {
        heading += noise.symmetric(0.15);
        let last = centres[centres.len() - 1];
        centres.push(last + Vector3::new(1.2 * heading.cos(), noise.symmetric(0.02), 1.2 * heading.sin()));
    }
    let yaws: Vec<f64> = (0..n).map(|_| noise.symmetric(3.1)).collect();
    let turn = |i: usize| Rotation3::from_euler_angles(0.0, yaws[i], 0.0);
    let mut poses = Vec::new();
    for a in 0..n {
        for b in a + 1..n.min(a + window) {
            // A few per cent off in length, a degree or so in direction; one in twenty far off.
            let mut length = 1.0 + noise.symmetric(0.06);
            if noise.uniform() < 0.05 {
                length *= if noise.uniform() < 0.5 { 0.4 } else { 1.7 };
            }
            let wobble = Rotation3::from_euler_angles(noise.symmetric(0.02), noise.symmetric(0.02), 0.0);
            poses.push(FramePose {
                frames: (a, b),
                rotation: turn(b) * turn(a).inverse(),
                translation: wobble * (turn(b) * (centres[a] - centres[b])) * length,
                metric: Some(ScaleSource::CameraHeight),
            });
        }
    }
    (centres, poses)
}

/// The median and ninetieth percentile of the baselines' relative errors, in per cent, and
/// how many poses got none.
fn errors(centres: &[Vector3<f64>], poses: &[FramePose], graph: &AveragedGraph) -> (f64, f64, usize) {
    let mut errors: Vec<f64> = poses
        .iter()
        .zip(&graph.scales)
        .filter_map(|(p, s)| {
            let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
            s.map(|s| 100.0 * (s.sigma * p.translation.norm() - truth).abs() / truth)
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    let at = |q: f64| {
        errors
            .get(((errors.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    (at(0.5), at(0.9), poses.len() - errors.len())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut window = WINDOW;
    let mut sizes = Vec::new();
    let mut k = 0;
    while k < args.len() {
        if args[k] == "--window" {
            k += 1;
            window = args
                .get(k)
                .and_then(|w| w.parse().ok())
                .filter(|&w| w >= 2)
                .expect("--window takes a number of frames, 2 or more");
        } else if let Ok(n) = args[k].parse::<usize>() {
            sizes.push(n);
        }
        k += 1;
    }
    let sizes = if sizes.is_empty() {
        vec![50, 200, 800, 3200]
    } else {
        sizes
    };
    let huber_only = AveragingSettings {
        max_length_residual: 0.0,
        ..AveragingSettings::default()
    };
    println!(
        "walks fitted {} frames on; baselines' errors against the walk's truth; 'none': poses given no baseline",
        window - 1
    );
    println!(
        "frames   fits  left out  leaving out: s  median %  p90 %  none  huber only: s  median %  p90 %  none  time ratio"
    );
    for n in sizes {
        let (centres, poses) = walk(n, window, &mut Noise(0x9e37_79b9_7f4a_7c15));
        let weights = vec![1.0; poses.len()];
        let start = Instant::now();
        let graph = averaged_graph(&poses, &weights, &AveragingSettings::default());
        let leaving_out = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let huber = averaged_graph(&poses, &weights, &huber_only);
        let plain = start.elapsed().as_secs_f64();
        let (median, p90, none) = errors(&centres, &poses, &graph);
        let (huber_median, huber_p90, huber_none) = errors(&centres, &poses, &huber);
        println!(
            "{n:6}  {:5}  {:8}  {leaving_out:14.3}  {median:8.2}  {p90:5.2}  {none:4}  {plain:13.3}  {huber_median:8.2}  {huber_p90:5.2}  {huber_none:4}  {:10.1}",
            poses.len(),
            graph.fits_left_out.len(),
            leaving_out / plain
        );
    }
}
