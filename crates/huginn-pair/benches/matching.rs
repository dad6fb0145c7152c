//! Mutual ratio-test matching of SIFT descriptors: Huginn's one-matrix matcher against OpenCV's
//! brute-force matcher (two k-nearest searches), on real views.
//!
//! `cargo bench -p huginn-pair --bench matching [-- --features N]`. Cuts the four default views
//! (512 px, 90°) from each of the two street panoramas in `../shared/media` (or `$HUGINN_SHARED/media`), takes up to N SIFT
//! keypoints a view (2,000 by default, the estimator's own setting), matches every one of the
//! 28 view pairs both ways, and prints the time per pair of each, their ratio, and whether
//! every pair's matches are the same.

use huginn_core::ViewSpec;
use huginn_pair::View;
use huginn_pair::matching::{DESCRIPTOR_LEN, mutual_matches, mutual_matches_by_opencv};
use huginn_pair::sift::descriptors;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let mut features = 2000;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        if arg == "--features" {
            features = args.next().and_then(|v| v.parse().ok()).expect("--features N");
        }
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let media = std::env::var_os("HUGINN_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared"))
        .join("media");
    let mut views = Vec::new();
    for (source, name) in ["street_pano_a.jpg", "street_pano_b.jpg"].into_iter().enumerate() {
        let path = media.join(name);
        let pano = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8();
        for yaw in [0.0, 90.0, 180.0, 270.0] {
            let spec = ViewSpec::square(yaw, 0.0, 90.0, 512);
            let image = huginn_core::projection::project(&pano, spec).unwrap();
            views.push(descriptors(&View::new(source as u64, spec, Arc::new(image)).unwrap(), features).unwrap());
        }
    }
    let mut pairs = Vec::new();
    for i in 0..views.len() {
        for j in i + 1..views.len() {
            pairs.push((i, j));
        }
    }
    let keypoints: usize = views.iter().map(|v| v.len() / DESCRIPTOR_LEN).sum();
    println!(
        "{} view pairs, {:.0} keypoints a view on average (at most {features})",
        pairs.len(),
        keypoints as f64 / views.len() as f64
    );

    let rounds = 3;
    let start = Instant::now();
    let mut ours = Vec::new();
    for _ in 0..rounds {
        ours = pairs
            .iter()
            .map(|&(i, j)| std::hint::black_box(mutual_matches(&views[i], &views[j], 0.85)))
            .collect::<Vec<_>>();
    }
    let ours_s = start.elapsed().as_secs_f64() / (rounds * pairs.len()) as f64;

    let start = Instant::now();
    let mut theirs = Vec::new();
    for _ in 0..rounds {
        theirs = pairs
            .iter()
            .map(|&(i, j)| std::hint::black_box(mutual_matches_by_opencv(&views[i], &views[j], 0.85).unwrap()))
            .collect::<Vec<_>>();
    }
    let theirs_s = start.elapsed().as_secs_f64() / (rounds * pairs.len()) as f64;

    let same = ours.iter().zip(&theirs).filter(|(a, b)| a == b).count();
    let matches: usize = ours.iter().map(Vec::len).sum();
    println!("one matrix (huginn)        {:>8.2} ms a pair", ours_s * 1e3);
    println!("brute force (OpenCV 4.6)   {:>8.2} ms a pair", theirs_s * 1e3);
    println!("ratio                      {:>8.2}× faster", theirs_s / ours_s);
    println!(
        "same matches on {same} of {} pairs ({matches} mutual matches in all)",
        pairs.len()
    );
    assert_eq!(same, pairs.len(), "the matchers disagree");
}
