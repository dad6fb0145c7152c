//! Huginn's pure core.
//!
//! Everything here is plain functions and types over memory: no files, no network, no
//! clocks, no async runtime. That is what makes it cheap to test exhaustively and safe to
//! call from any thread of a worker.
//!
//! * [`camera`]: the frames Huginn works in (panorama, view camera, world) and the rotations
//!   between them, view specifications and their pinhole intrinsics.
//! * [`consensus`]: which of a frame pair's view pairs agree on its panorama rotation.
//! * [`graph`]: metric baselines averaged over the whole frame graph (rotation and
//!   translation averaging).
//! * [`equirect`]: the mapping between directions and equirectangular pixel coordinates.
//! * [`lease`]: the lease policy: ready-queue order, retry backoff, dead letters, video states.
//! * [`projection`]: cutting perspective views out of an equirectangular panorama.
//! * [`quaternion`]: the `{w, x, y, z}` rotation record files and tables store.
//! * [`search`]: the pair search's plan: window pairs, view-combination prefilter, refinement
//!   turns, propagation order.
//! * [`scale`]: metric scale for an up-to-scale pose (weighted median, camera-height prior).

pub mod camera;
pub mod consensus;
pub mod equirect;
pub mod graph;
pub mod lease;
pub mod projection;
pub mod quaternion;
pub mod scale;
pub mod search;

pub use camera::{Intrinsics, ViewSpec, ViewSpecError};
pub use equirect::{direction_to_pixel, pixel_to_direction};
pub use projection::{ProjectionError, ProjectionMap, project, render_view, source_coordinates};
pub use quaternion::Quaternion;
