//! Huginn's projection against py360convert's `e2p` on the real street panoramas.
//!
//! Needs `python3` with `py360convert` and `pillow` (`.ci/run` installs them); set
//! `HUGINN_PYTHON` to use another interpreter.

use huginn_core::{ProjectionMap, ViewSpec, render_view, source_coordinates};
use huginn_tests::{repo_root, shared_media};
use image::RgbImage;
use std::path::Path;
use std::process::Command;

fn python() -> String {
    std::env::var("HUGINN_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// yaw, pitch, roll, fov, size: the four default headings, then pitched, rolled, wide,
/// narrow and near-pole views.
const SPECS: [(f64, f64, f64, f64, u32); 8] = [
    (0.0, 0.0, 0.0, 90.0, 512),
    (90.0, 0.0, 0.0, 90.0, 512),
    (180.0, 0.0, 0.0, 90.0, 512),
    (270.0, 0.0, 0.0, 90.0, 512),
    (-37.5, 20.0, 0.0, 75.0, 384),
    (123.0, -35.0, 12.0, 100.0, 256),
    (10.0, 80.0, 0.0, 90.0, 256),
    (200.0, -60.0, -25.0, 60.0, 320),
];

fn spec_of((yaw, pitch, roll, fov, size): (f64, f64, f64, f64, u32)) -> ViewSpec {
    ViewSpec {
        yaw_deg: yaw,
        pitch_deg: pitch,
        roll_deg: roll,
        fov_deg: fov,
        width: size,
        height: size,
    }
}

fn reference(pano: &Path, out: &Path) {
    let args: Vec<String> = SPECS
        .iter()
        .map(|(y, p, r, f, s)| format!("{y},{p},{r},{f},{s}"))
        .collect();
    let status = Command::new(python())
        .arg(repo_root().join("tests/reference/e2p_reference.py"))
        .arg(pano)
        .arg(out)
        .args(&args)
        .status()
        .expect("python3 is needed for the py360convert reference");
    assert!(
        status.success(),
        "the py360convert reference failed (pip install py360convert pillow)"
    );
}

#[test]
fn views_of_the_street_panoramas_agree_with_py360convert() {
    for name in ["street_pano_a.jpg", "street_pano_b.jpg"] {
        let pano_path = shared_media(name);
        let dir = tempfile::tempdir().unwrap();
        reference(&pano_path, dir.path());
        // The pixels py360convert worked from (JPEG decoders differ by a few levels).
        let pano = image::open(dir.path().join("pano.png")).unwrap().to_rgb8();
        let (w, h) = pano.dimensions();
        for (i, raw) in SPECS.iter().enumerate() {
            let spec = spec_of(*raw);

            // Geometry: every pixel samples the same panorama position, to well under a pixel.
            let bytes = std::fs::read(dir.path().join(format!("coords_{i}.f32"))).unwrap();
            let theirs: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect();
            let ours = source_coordinates(&spec, w, h);
            let mut worst = 0.0f64;
            for (k, (x, y)) in ours.iter().enumerate() {
                let dx = (x - theirs[2 * k] as f64).abs();
                let dx = dx.min(w as f64 - dx); // the seam: −0.5 and W − 0.5 are one place
                let dy = (y - theirs[2 * k + 1] as f64).abs();
                worst = worst.max(dx.hypot(dy));
            }
            assert!(
                worst < 0.01,
                "{name} view {i} {raw:?}: sample positions differ by {worst} px"
            );

            // Pixels: the views themselves, within one level everywhere. The mean is not 0
            // because Huginn blends at 1/128 px in fixed point (py360convert in float64), so
            // a few pixels round the other way.
            let theirs: RgbImage = image::open(dir.path().join(format!("view_{i}.png"))).unwrap().to_rgb8();
            let ours = render_view(&pano, &ProjectionMap::new(spec, w, h).unwrap());
            let diffs: Vec<u8> = ours
                .as_raw()
                .iter()
                .zip(theirs.as_raw())
                .map(|(a, b)| a.abs_diff(*b))
                .collect();
            let within_one = diffs.iter().filter(|d| **d <= 1).count() as f64 / diffs.len() as f64;
            let mean = diffs.iter().map(|d| *d as f64).sum::<f64>() / diffs.len() as f64;
            let max = *diffs.iter().max().unwrap();
            println!(
                "{name} view {i}: positions within {worst:.4} px, {:.3}% of values within 1, mean {mean:.3}, max {max}",
                within_one * 100.0
            );
            assert!(
                max <= 1 && mean < 0.05,
                "{name} view {i} {raw:?}: {within_one} within 1, mean {mean}, max {max}"
            );
        }
    }
}
