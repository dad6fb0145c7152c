//! Projection throughput: the pipeline's four 512×512 views (yaw 0/90/180/270, 90° FOV) per
//! panorama, against py360convert's `e2p` on the same panorama in the same run.
//!
//! `cargo bench -p huginn-core --bench projection` (needs python3 with py360convert).

use huginn_core::{ProjectionMap, ViewSpec, render_view};
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let shared = std::env::var_os("HUGINN_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared"));
    let pano_path = shared.join("media/street_pano_a.jpg");
    let pano = image::open(&pano_path)
        .expect("the street panorama in ../shared/media")
        .to_rgb8();
    let (w, h) = pano.dimensions();
    let specs: Vec<ViewSpec> = [0.0, 90.0, 180.0, 270.0]
        .iter()
        .map(|&y| ViewSpec::square(y, 0.0, 90.0, 512))
        .collect();

    // Cold: building the four maps and rendering once, as for the first frame of a video.
    let start = Instant::now();
    let maps: Vec<ProjectionMap> = specs.iter().map(|s| ProjectionMap::new(*s, w, h).unwrap()).collect();
    for map in &maps {
        std::hint::black_box(render_view(&pano, map));
    }
    let cold = start.elapsed().as_secs_f64();

    // Warm: every later frame of the video reuses the maps.
    let repeats = 200;
    let start = Instant::now();
    for _ in 0..repeats {
        for map in &maps {
            std::hint::black_box(render_view(&pano, map));
        }
    }
    let ours = start.elapsed().as_secs_f64() / repeats as f64;

    let python = std::env::var("HUGINN_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(python)
        .arg(root.join("tests/reference/e2p_reference.py"))
        .args(["--bench"])
        .arg(&pano_path)
        .args(["10", "512"])
        .output()
        .expect("python3 with py360convert is needed for the comparison");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let theirs: f64 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("seconds from the reference");

    println!(
        "projection of 4 views 512x512 from a {w}x{h} panorama ({}):",
        pano_path.display()
    );
    println!("  huginn, maps reused     {:>9.3} ms per panorama", ours * 1e3);
    println!("  huginn, first frame     {:>9.3} ms (maps built)", cold * 1e3);
    println!(
        "  py360convert e2p        {:>9.3} ms per panorama (its sampler cache warm)",
        theirs * 1e3
    );
    println!(
        "  ratio py360convert/huginn: {:.1}x (goal >= 30x); first frame {:.1}x",
        theirs / ours,
        theirs / cold
    );
}
