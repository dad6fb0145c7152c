//! The prefilter's content grid (`huginn_core::search::ContentGrid`) at the miner's default
//! contrast against the synthetic truth, which counts sky as never shared: cells that see only
//! sky hold no content, cells that see only boxes do.

use huginn_core::ViewSpec;
use huginn_core::search::{ContentGrid, OVERLAP_GRID};
use huginn_synth::{SceneKind, SynthConfig, describe};

/// `prefilter.min_cell_contrast`'s default in huginn-mine.
const MIN_CELL_CONTRAST: f64 = 0.01;

#[test]
fn sky_cells_hold_no_content_and_box_cells_do() {
    let (mut sky, mut sky_empty, mut solid, mut solid_content) = (0usize, 0usize, 0usize, 0usize);
    for kind in [SceneKind::Street, SceneKind::Room, SceneKind::Loop] {
        let truth = describe(&SynthConfig {
            kind,
            seed: 3,
            seconds: 7.0,
            ..SynthConfig::default()
        })
        .unwrap();
        for time_s in [0.0, 3.0, 6.0] {
            let frame = truth.frame_nearest(time_s);
            for yaw in [0.0, 90.0, 180.0, 270.0] {
                for pitch in [0.0, 25.0] {
                    let spec = ViewSpec::square(yaw, pitch, 90.0, 224);
                    let grid = ContentGrid::of_image(&truth.render_view(frame, &spec), MIN_CELL_CONTRAST);
                    let depth = truth.depth_view(frame, &spec);
                    let side = 224 / OVERLAP_GRID;
                    for gy in 0..OVERLAP_GRID {
                        for gx in 0..OVERLAP_GRID {
                            let finite = (0..side * side)
                                .filter(|k| {
                                    let (x, y) = (gx * side + k % side, gy * side + k / side);
                                    depth[y * 224 + x].is_finite()
                                })
                                .count();
                            if finite == 0 {
                                sky += 1;
                                sky_empty += usize::from(!grid.holds(gx, gy));
                            } else if finite == side * side {
                                solid += 1;
                                solid_content += usize::from(grid.holds(gx, gy));
                            }
                        }
                    }
                }
            }
        }
    }
    let (sky_share, solid_share) = (sky_empty as f64 / sky as f64, solid_content as f64 / solid as f64);
    println!("sky cells {sky}, empty {sky_share:.3}; box cells {solid}, with content {solid_share:.3}");
    assert!(sky > 100, "the scenes should show some sky");
    assert!(sky_share >= 0.99, "sky cells marked empty: {sky_share:.3}");
    assert!(solid_share >= 0.95, "box cells marked as content: {solid_share:.3}");
}
