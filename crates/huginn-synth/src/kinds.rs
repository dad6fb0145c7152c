//! The three scene kinds, generated from a seed: an indoor room, a street, and a loop that
//! comes back to where it started. Each is sized to the walk, so a longer video gets a
//! larger scene rather than a walk through walls.

use crate::path::{CameraPath, Sway, Trajectory};
use crate::scene::{Material, MovingBox, Scene, SceneBox, Sky};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// An indoor room with furniture and pictures, walked in a U.
    Room,
    /// A street between buildings, with a turn into a cross street.
    Street,
    /// A walk round a block that ends where it began.
    Loop,
}

impl SceneKind {
    pub const ALL: [SceneKind; 3] = [SceneKind::Room, SceneKind::Street, SceneKind::Loop];

    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Room => "room",
            SceneKind::Street => "street",
            SceneKind::Loop => "loop",
        }
    }
}

impl std::str::FromStr for SceneKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SceneKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown scene kind {s:?} (expected room, street or loop)"))
    }
}

/// SplitMix64: a tiny generator whose output is fixed forever, so a seed names the same
/// scene in every version of Huginn (a general-purpose RNG crate may change its streams).
pub(crate) struct SeededRng(u64);

impl SeededRng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed ^ 0x9e37_79b9_7f4a_7c15)
    }

    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn colour(&mut self, lo: f64, hi: f64) -> [f32; 3] {
        std::array::from_fn(|_| self.uniform(lo, hi) as f32)
    }

    fn material(&mut self) -> Material {
        let base = self.colour(0.25, 0.75);
        // Accent far from the base in brightness, so spots make strong corners.
        let bright = base.iter().sum::<f32>() / 3.0 < 0.5;
        let accent = if bright {
            self.colour(0.75, 1.0)
        } else {
            self.colour(0.0, 0.2)
        };
        Material {
            seed: self.next_u64() as u32,
            base,
            accent,
            frequency: self.uniform(0.8, 2.0) as f32,
            spot_density: self.uniform(0.15, 0.35) as f32,
        }
    }
}

/// Inputs that shape a generated scene.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    pub kind: SceneKind,
    pub seed: u64,
    pub seconds: f64,
    pub speed_mps: f64,
    pub camera_height_m: f64,
    pub moving_object: bool,
}

fn slab(min: [f64; 3], max: [f64; 3], material: Material) -> SceneBox {
    SceneBox { min, max, material }
}

/// Distance from a point to the nearest sample of the walk.
fn clearance(points: &[[f64; 2]], b: &SceneBox) -> f64 {
    points
        .iter()
        .map(|p| {
            let dx = (b.min[0] - p[0]).max(p[0] - b.max[0]).max(0.0);
            let dy = (b.min[1] - p[1]).max(p[1] - b.max[1]).max(0.0);
            dx.hypot(dy)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Adds `b` unless it comes within `min_clear` metres of the walk.
fn place(scene: &mut Scene, points: &[[f64; 2]], b: SceneBox, min_clear: f64) -> bool {
    let ok = clearance(points, &b) >= min_clear;
    if ok {
        scene.boxes.push(b);
    }
    ok
}

fn sway(rng: &mut SeededRng) -> Sway {
    Sway {
        heading_deg: rng.uniform(1.0, 3.0),
        pitch_deg: rng.uniform(0.5, 2.0),
        roll_deg: rng.uniform(0.5, 1.5),
        bob_m: rng.uniform(0.01, 0.03),
        frequency_hz: rng.uniform(0.3, 0.6),
        phase_rad: rng.uniform(0.0, std::f64::consts::TAU),
    }
}

/// Generates the scene and the walk through it.
pub fn generate(shape: &Shape) -> (Scene, CameraPath) {
    let mut rng = SeededRng::new(shape.seed.wrapping_mul(3).wrapping_add(shape.kind as u64));
    let walk = shape.speed_mps * shape.seconds;
    let mut path = CameraPath {
        waypoints: vec![],
        closed: false,
        corner_radius_m: 1.0,
        speed_mps: shape.speed_mps,
        height_m: shape.camera_height_m,
        sway: sway(&mut rng),
    };
    let outdoor_sky = Sky {
        horizon: [0.78, 0.84, 0.92],
        zenith: [0.35, 0.52, 0.85],
    };
    let mut scene = Scene {
        boxes: vec![],
        moving: vec![],
        sky: outdoor_sky,
    };
    match shape.kind {
        SceneKind::Room => build_room(&mut scene, &mut path, &mut rng, walk),
        SceneKind::Street => build_street(&mut scene, &mut path, &mut rng, walk),
        SceneKind::Loop => build_loop(&mut scene, &mut path, &mut rng, walk, shape.seconds),
    }
    if shape.moving_object {
        add_mover(&mut scene, &path, &mut rng);
    }
    (scene, path)
}

fn build_room(scene: &mut Scene, path: &mut CameraPath, rng: &mut SeededRng, walk: f64) {
    // A U-shaped walk: along, across, back. Room = walk's bounding box + margins.
    let across = (walk * 0.2).clamp(2.0, 6.0);
    let along = ((walk - across) / 2.0).max(2.0);
    let margin = 1.8;
    path.waypoints = vec![
        [margin, margin],
        [margin + along, margin],
        [margin + along, margin + across],
        [margin, margin + across],
    ];
    path.corner_radius_m = (across / 2.0).min(1.2);
    let (w, d, h, t) = (along + 2.0 * margin, across + 2.0 * margin, 2.8, 0.3);
    let floor = rng.material();
    let ceiling = rng.material();
    scene.boxes.push(slab([-t, -t, -t], [w + t, d + t, 0.0], floor));
    scene.boxes.push(slab([-t, -t, h], [w + t, d + t, h + t], ceiling));
    let walls = [
        ([-t, -t, 0.0], [0.0, d + t, h]),
        ([w, -t, 0.0], [w + t, d + t, h]),
        ([0.0, -t, 0.0], [w, 0.0, h]),
        ([0.0, d, 0.0], [w, d + t, h]),
    ];
    for (min, max) in walls {
        let m = rng.material();
        scene.boxes.push(slab(min, max, m));
    }
    let points = Trajectory::new(path).points().to_vec();
    // Pictures: thin panels on the walls, each its own texture.
    for _ in 0..(w + d) as usize {
        let (pw, ph) = (rng.uniform(0.5, 1.4), rng.uniform(0.4, 1.0));
        let z0 = rng.uniform(0.9, h - ph - 0.2);
        let m = rng.material();
        let panel = match rng.uniform(0.0, 4.0) as u32 {
            0 => {
                let x = rng.uniform(0.2, w - pw - 0.2);
                slab([x, 0.0, z0], [x + pw, 0.03, z0 + ph], m)
            }
            1 => {
                let x = rng.uniform(0.2, w - pw - 0.2);
                slab([x, d - 0.03, z0], [x + pw, d, z0 + ph], m)
            }
            2 => {
                let y = rng.uniform(0.2, (d - pw - 0.2).max(0.3));
                slab([0.0, y, z0], [0.03, y + pw, z0 + ph], m)
            }
            _ => {
                let y = rng.uniform(0.2, (d - pw - 0.2).max(0.3));
                slab([w - 0.03, y, z0], [w, y + pw, z0 + ph], m)
            }
        };
        scene.boxes.push(panel);
    }
    // Furniture and pillars, kept off the walk.
    let wanted = ((w * d) / 3.5) as usize + 4;
    let mut placed = 0;
    for _ in 0..wanted * 20 {
        if placed == wanted {
            break;
        }
        let (fw, fd) = (rng.uniform(0.3, 1.4), rng.uniform(0.3, 1.4));
        let fh = if rng.uniform(0.0, 1.0) < 0.2 {
            h
        } else {
            rng.uniform(0.4, 2.0)
        };
        let (x, y) = (rng.uniform(0.0, w - fw), rng.uniform(0.0, d - fd));
        let m = rng.material();
        if place(scene, &points, slab([x, y, 0.0], [x + fw, y + fd, fh], m), 0.8) {
            placed += 1;
        }
    }
}

fn build_street(scene: &mut Scene, path: &mut CameraPath, rng: &mut SeededRng, walk: f64) {
    let first = walk * 0.65;
    let second = walk - first;
    path.waypoints = vec![[0.0, 0.0], [0.0, first], [second.max(1.0), first]];
    path.corner_radius_m = 3.0;
    let points = Trajectory::new(path).points().to_vec();
    let (x0, x1, y0, y1) = (-40.0, second + 40.0, -40.0, first + 40.0);
    let asphalt = rng.material();
    scene.boxes.push(slab([x0, y0, -0.3], [x1, y1, 0.0], asphalt));
    // Buildings along both sides of both legs, set back from the road, clear of the walk.
    let legs = [
        ([0.0, -12.0], [0.0, first + 12.0]),
        ([-12.0, first], [second + 12.0, first]),
    ];
    for (a, b) in legs {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let normal = [dir[1], -dir[0]];
        for side in [-1.0, 1.0] {
            let mut s = 0.0;
            while s < len {
                let width = rng.uniform(6.0, 14.0);
                let depth = rng.uniform(8.0, 14.0);
                let setback = rng.uniform(5.0, 7.0);
                let height = rng.uniform(6.0, 18.0);
                let c0 = [
                    a[0] + dir[0] * s + normal[0] * side * setback,
                    a[1] + dir[1] * s + normal[1] * side * setback,
                ];
                let c1 = [
                    c0[0] + dir[0] * width + normal[0] * side * depth,
                    c0[1] + dir[1] * width + normal[1] * side * depth,
                ];
                let m = rng.material();
                let b = slab(
                    [c0[0].min(c1[0]), c0[1].min(c1[1]), 0.0],
                    [c0[0].max(c1[0]), c0[1].max(c1[1]), height],
                    m,
                );
                place(scene, &points, b, 4.0);
                // Street furniture in front of it: a pole, a parked car, a kiosk.
                let at = s + rng.uniform(1.0, width - 1.0);
                let off = side * rng.uniform(2.8, 3.8);
                let p = [
                    a[0] + dir[0] * at + normal[0] * off,
                    a[1] + dir[1] * at + normal[1] * off,
                ];
                let (sx, sy, sz) = match rng.uniform(0.0, 3.0) as u32 {
                    0 => (0.25, 0.25, 3.5),
                    1 if dir[0].abs() > 0.5 => (4.2, 1.8, 1.5),
                    1 => (1.8, 4.2, 1.5),
                    _ => (1.2, 1.2, 2.2),
                };
                let m = rng.material();
                let b = slab(
                    [p[0] - sx / 2.0, p[1] - sy / 2.0, 0.0],
                    [p[0] + sx / 2.0, p[1] + sy / 2.0, sz],
                    m,
                );
                place(scene, &points, b, 1.2);
                s += width + rng.uniform(0.5, 3.0);
            }
        }
    }
}

fn build_loop(scene: &mut Scene, path: &mut CameraPath, rng: &mut SeededRng, walk: f64, seconds: f64) {
    let side = (walk / 4.0).max(4.0);
    path.waypoints = vec![[side / 2.0, 0.0], [side, 0.0], [side, side], [0.0, side], [0.0, 0.0]];
    path.closed = true;
    path.corner_radius_m = (side / 4.0).min(2.5);
    // Walk exactly one lap in the video's length: the last frame is back at the start.
    let lap = Trajectory::new(path).length();
    path.speed_mps = lap / seconds;
    // And sway a whole number of times per lap, so the pose comes back too.
    path.sway.frequency_hz = (path.sway.frequency_hz * seconds).round().max(1.0) / seconds;
    let points = Trajectory::new(path).points().to_vec();
    let ground = rng.material();
    let (lo, hi) = (-30.0, side + 30.0);
    scene.boxes.push(slab([lo, lo, -0.3], [hi, hi, 0.0], ground));
    // The block the walk goes round.
    let inset = 1.6;
    if side - 2.0 * inset > 0.8 {
        let m = rng.material();
        let height = rng.uniform(3.0, 10.0);
        scene
            .boxes
            .push(slab([inset, inset, 0.0], [side - inset, side - inset, height], m));
    }
    // Buildings and clutter around the outside.
    let wanted = 10 + (side * 1.5) as usize;
    let mut placed = 0;
    for _ in 0..wanted * 30 {
        if placed == wanted {
            break;
        }
        let big = rng.uniform(0.0, 1.0) < 0.5;
        let (w, d, h) = if big {
            (rng.uniform(4.0, 10.0), rng.uniform(4.0, 10.0), rng.uniform(4.0, 14.0))
        } else {
            (rng.uniform(0.4, 2.0), rng.uniform(0.4, 2.0), rng.uniform(0.8, 3.0))
        };
        let (x, y) = (rng.uniform(lo + 5.0, hi - 5.0 - w), rng.uniform(lo + 5.0, hi - 5.0 - d));
        let m = rng.material();
        if place(
            scene,
            &points,
            slab([x, y, 0.0], [x + w, y + d, h], m),
            if big { 3.0 } else { 1.2 },
        ) {
            placed += 1;
        }
    }
}

/// A person-sized box walking in circles somewhere it never crosses the camera's walk.
fn add_mover(scene: &mut Scene, path: &CameraPath, rng: &mut SeededRng) {
    let points = Trajectory::new(path).points().to_vec();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &points {
        for i in 0..2 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let material = rng.material();
    for _ in 0..500 {
        let radius = rng.uniform(0.8, 1.5);
        let centre = [
            rng.uniform(lo[0] - 3.0, hi[0] + 3.0),
            rng.uniform(lo[1] - 3.0, hi[1] + 3.0),
            0.0,
        ];
        let sweep = slab(
            [centre[0] - radius - 0.4, centre[1] - radius - 0.4, 0.0],
            [centre[0] + radius + 0.4, centre[1] + radius + 0.4, 1.8],
            material,
        );
        let near = clearance(&points, &sweep);
        let blocked = scene.boxes.iter().skip(1).any(|b| {
            b.min[0] < sweep.max[0]
                && b.max[0] > sweep.min[0]
                && b.min[1] < sweep.max[1]
                && b.max[1] > sweep.min[1]
                && b.min[2] < 1.8
        });
        if (1.0..6.0).contains(&near) && !blocked {
            scene.moving.push(MovingBox {
                size: [0.5, 0.5, 1.7],
                centre,
                radius,
                period_s: rng.uniform(6.0, 10.0),
                phase_rad: rng.uniform(0.0, std::f64::consts::TAU),
                material,
            });
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(kind: SceneKind, seed: u64) -> Shape {
        Shape {
            kind,
            seed,
            seconds: 10.0,
            speed_mps: 1.3,
            camera_height_m: 1.6,
            moving_object: true,
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_scene_and_another_seed_another() {
        for kind in SceneKind::ALL {
            let (a, pa) = generate(&shape(kind, 7));
            let (b, pb) = generate(&shape(kind, 7));
            let (c, _) = generate(&shape(kind, 8));
            assert_eq!(a, b);
            assert_eq!(pa, pb);
            assert_ne!(a, c);
        }
    }

    #[test]
    fn the_walk_never_passes_through_scenery() {
        for kind in SceneKind::ALL {
            for seed in 0..5 {
                let (scene, path) = generate(&shape(kind, seed));
                let traj = Trajectory::new(&path);
                for i in 0..=100 {
                    let pose = traj.pose_at(i as f64 * 0.1);
                    let p = pose.position;
                    for b in scene
                        .boxes
                        .iter()
                        .copied()
                        .chain(scene.moving.iter().map(|m| m.at(i as f64 * 0.1)))
                    {
                        let inside = (0..3).all(|k| p[k] > b.min[k] - 0.3 && p[k] < b.max[k] + 0.3);
                        assert!(!inside, "{kind:?} seed {seed}: camera at {p} inside {b:?}");
                    }
                }
                assert!(scene.boxes.len() > 5, "{kind:?} has scenery");
            }
        }
    }

    #[test]
    fn the_loop_comes_back_and_the_pace_is_walking() {
        let (_, path) = generate(&shape(SceneKind::Loop, 3));
        let traj = Trajectory::new(&path);
        let (a, b) = (traj.pose_at(0.0), traj.pose_at(10.0));
        assert!((a.position - b.position).norm() < 1e-6);
        assert!((a.heading_deg - b.heading_deg).abs() < 1e-6 && (a.pitch_deg - b.pitch_deg).abs() < 1e-9);
        assert!((a.roll_deg - b.roll_deg).abs() < 1e-9);
        assert!((0.9..1.8).contains(&path.speed_mps), "{}", path.speed_mps);
    }

    #[test]
    fn scene_kinds_parse() {
        assert_eq!("street".parse::<SceneKind>().unwrap(), SceneKind::Street);
        assert!(
            "forest"
                .parse::<SceneKind>()
                .unwrap_err()
                .contains("room, street or loop")
        );
    }
}
