//! The camera's walk: waypoints joined by straight legs and rounded turns, walked at a steady
//! pace with the small sway of a hand-held or head-mounted camera.

use huginn_core::camera::{rotation_from_yaw_pitch_roll, world_from_level_pano};
use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// The periodic sway on top of the walk. Amplitudes in degrees and metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sway {
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// Vertical bob at twice the sway frequency (one per step).
    pub bob_m: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
}

/// A walk through the scene. Positions are east-north in metres; the camera is `height_m`
/// above the floor (z = 0), give or take the bob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraPath {
    pub waypoints: Vec<[f64; 2]>,
    /// A closed path ends where it started, and keeps going round.
    pub closed: bool,
    pub corner_radius_m: f64,
    pub speed_mps: f64,
    pub height_m: f64,
    pub sway: Sway,
}

/// Where the camera is and how it is turned at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub position: Vector3<f64>,
    /// Clockwise from north, seen from above.
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

impl CameraPose {
    /// `R_world_from_pano` (see `huginn_core::camera` for the frames).
    pub fn world_from_pano(&self) -> Rotation3<f64> {
        world_from_level_pano() * rotation_from_yaw_pitch_roll(self.heading_deg, self.pitch_deg, self.roll_deg)
    }
}

/// The path densely sampled by arc length, for looking poses up.
#[derive(Debug, Clone)]
pub struct Trajectory {
    path: CameraPath,
    points: Vec<[f64; 2]>,
    /// Arc length at each point.
    lengths: Vec<f64>,
}

const STEP_M: f64 = 0.05;

impl Trajectory {
    pub fn new(path: &CameraPath) -> Self {
        let points = densify(&path.waypoints, path.closed, path.corner_radius_m);
        let mut lengths = Vec::with_capacity(points.len());
        let mut total = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                total += dist(&points[i - 1], p);
            }
            lengths.push(total);
        }
        Self {
            path: path.clone(),
            points,
            lengths,
        }
    }

    /// Total length in metres (one lap, for a closed path).
    pub fn length(&self) -> f64 {
        *self.lengths.last().unwrap_or(&0.0)
    }

    /// The dense polyline, for placing scenery clear of the walk.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Position and tangent heading at arc length `s`.
    fn at_length(&self, s: f64) -> ([f64; 2], f64) {
        // Heading from a short chord centred here, so it turns smoothly through corners.
        let (back, ahead) = (self.at_length_position(s - 0.3), self.at_length_position(s + 0.3));
        let heading = (ahead[0] - back[0]).atan2(ahead[1] - back[1]).to_degrees();
        (self.at_length_position(s), heading)
    }

    fn at_length_position(&self, s: f64) -> [f64; 2] {
        let total = self.length();
        let s = if self.path.closed {
            s.rem_euclid(total)
        } else {
            s.clamp(0.0, total)
        };
        let i = self
            .lengths
            .partition_point(|l| *l <= s)
            .clamp(1, self.points.len() - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        let seg = self.lengths[i] - self.lengths[i - 1];
        let f = if seg > 0.0 {
            (s - self.lengths[i - 1]) / seg
        } else {
            0.0
        };
        [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
    }

    /// The camera pose at time `t_s`.
    pub fn pose_at(&self, t_s: f64) -> CameraPose {
        let (p, heading) = self.at_length(self.path.speed_mps * t_s);
        let sway = &self.path.sway;
        let phase = std::f64::consts::TAU * sway.frequency_hz * t_s + sway.phase_rad;
        CameraPose {
            position: Vector3::new(p[0], p[1], self.path.height_m + sway.bob_m * (2.0 * phase).sin()),
            heading_deg: heading + sway.heading_deg * phase.sin(),
            // Whole multiples of one phase, so a sway that fits a lap repeats exactly.
            pitch_deg: sway.pitch_deg * (3.0 * phase + 1.0).sin(),
            roll_deg: sway.roll_deg * (2.0 * phase + 2.0).sin(),
        }
    }
}

fn dist(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Straight legs sampled every [`STEP_M`], corners replaced by quadratic Bézier turns
/// (tangent-continuous, so the heading never jumps).
fn densify(waypoints: &[[f64; 2]], closed: bool, radius: f64) -> Vec<[f64; 2]> {
    let n = waypoints.len();
    assert!(n >= 2, "a path needs at least two waypoints");
    let corner_count = if closed { n } else { n - 2 };
    // For each corner: where the turn starts and ends.
    let mut turns: Vec<([f64; 2], [f64; 2], [f64; 2])> = Vec::new();
    for c in 0..corner_count {
        let i = if closed { c } else { c + 1 };
        let prev = waypoints[(i + n - 1) % n];
        let here = waypoints[i];
        let next = waypoints[(i + 1) % n];
        let cut = radius.min(dist(&prev, &here) / 2.0).min(dist(&here, &next) / 2.0);
        let towards = |from: [f64; 2], to: [f64; 2], d: f64| {
            let l = dist(&from, &to);
            [from[0] + (to[0] - from[0]) * d / l, from[1] + (to[1] - from[1]) * d / l]
        };
        turns.push((towards(here, prev, cut), here, towards(here, next, cut)));
    }
    let mut out = Vec::new();
    let line = |from: [f64; 2], to: [f64; 2], out: &mut Vec<[f64; 2]>| {
        let steps = (dist(&from, &to) / STEP_M).ceil().max(1.0) as usize;
        for k in 0..steps {
            let f = k as f64 / steps as f64;
            out.push([from[0] + (to[0] - from[0]) * f, from[1] + (to[1] - from[1]) * f]);
        }
    };
    let bezier = |(a, p, c): ([f64; 2], [f64; 2], [f64; 2]), out: &mut Vec<[f64; 2]>| {
        let steps = 24;
        for k in 0..steps {
            let s = k as f64 / steps as f64;
            let (u, v, w) = ((1.0 - s) * (1.0 - s), 2.0 * (1.0 - s) * s, s * s);
            out.push([u * a[0] + v * p[0] + w * c[0], u * a[1] + v * p[1] + w * c[1]]);
        }
    };
    if closed {
        for c in 0..n {
            let (_, _, leave) = turns[c];
            let (arrive, ..) = turns[(c + 1) % n];
            line(leave, arrive, &mut out);
            bezier(turns[(c + 1) % n], &mut out);
        }
        // Close the loop exactly where it began.
        out.push(turns[0].2);
    } else {
        let mut from = waypoints[0];
        for turn in &turns {
            line(from, turn.0, &mut out);
            bezier(*turn, &mut out);
            from = turn.2;
        }
        line(from, waypoints[n - 1], &mut out);
        out.push(waypoints[n - 1]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(closed: bool) -> CameraPath {
        CameraPath {
            waypoints: vec![[0.0, 0.0], [0.0, 10.0], [10.0, 10.0]],
            closed,
            corner_radius_m: 2.0,
            speed_mps: 1.0,
            height_m: 1.6,
            sway: Sway {
                heading_deg: 0.0,
                pitch_deg: 0.0,
                roll_deg: 0.0,
                bob_m: 0.0,
                frequency_hz: 1.0,
                phase_rad: 0.0,
            },
        }
    }

    #[test]
    fn walks_north_then_turns_east_smoothly() {
        let t = Trajectory::new(&path(false));
        let start = t.pose_at(0.0);
        assert!(start.position.norm() < 1.61 && (start.heading_deg - 0.0).abs() < 1e-6);
        let later = t.pose_at(t.length() - 0.5);
        assert!((later.heading_deg - 90.0).abs() < 1e-6, "{}", later.heading_deg);
        let mut last = t.pose_at(0.0).heading_deg;
        for i in 1..200 {
            let h = t.pose_at(i as f64 * t.length() / 200.0).heading_deg;
            assert!((h - last).abs() < 6.0, "heading jumps from {last} to {h}");
            last = h;
        }
        assert!(t.length() > 18.0 && t.length() < 20.0);
    }

    #[test]
    fn a_closed_path_returns_to_its_start() {
        let t = Trajectory::new(&path(true));
        let a = t.pose_at(0.0);
        let b = t.pose_at(t.length());
        assert!((a.position - b.position).norm() < 1e-6);
        assert!((a.heading_deg - b.heading_deg).abs() < 1e-6);
    }

    #[test]
    fn a_level_camera_heading_east_looks_east() {
        let pose = CameraPose {
            position: Vector3::zeros(),
            heading_deg: 90.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        };
        let forward = pose.world_from_pano() * Vector3::z();
        assert!((forward - Vector3::x()).norm() < 1e-12);
    }
}
