//! The scene: textured axis-aligned boxes under a sky, traced ray by ray.
//!
//! Everything a frame shows is a function of the [`Scene`] description (which `truth.json`
//! stores whole) and the time, so evaluation code can re-trace any view of any frame and get
//! its true depth.
//!
//! Textures are 2D value-noise fBm on each face's own coordinates, with high-contrast spots
//! so that feature detectors find corners everywhere. They are band-limited by each ray's
//! footprint (octaves finer than about two pixels fade out), which keeps distant surfaces
//! from aliasing into shimmer that no real camera would see.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Surface appearance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Seeds the noise, so no two surfaces look alike.
    pub seed: u32,
    /// Base colour, linear 0..1.
    pub base: [f32; 3],
    /// Colour of the spots.
    pub accent: [f32; 3],
    /// Lowest noise frequency in cycles per metre.
    pub frequency: f32,
    /// Share of the surface covered by spots, 0..1.
    pub spot_density: f32,
}

/// A solid axis-aligned box in world coordinates (metres, east-north-up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SceneBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub material: Material,
}

/// A box that moves on its own: it circles `centre` at `radius` metres, once per
/// `period_s`, starting at angle `phase_rad` (from east, counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MovingBox {
    pub size: [f64; 3],
    pub centre: [f64; 3],
    pub radius: f64,
    pub period_s: f64,
    pub phase_rad: f64,
    pub material: Material,
}

impl MovingBox {
    /// The box's extent at time `t_s`.
    pub fn at(&self, t_s: f64) -> SceneBox {
        let angle = self.phase_rad + std::f64::consts::TAU * t_s / self.period_s;
        let c = [
            self.centre[0] + self.radius * angle.cos(),
            self.centre[1] + self.radius * angle.sin(),
            self.centre[2],
        ];
        SceneBox {
            min: [c[0] - self.size[0] / 2.0, c[1] - self.size[1] / 2.0, c[2]],
            max: [
                c[0] + self.size[0] / 2.0,
                c[1] + self.size[1] / 2.0,
                c[2] + self.size[2],
            ],
            material: self.material,
        }
    }
}

/// Sky colours at the horizon and the zenith; the sky is untextured, as a clear sky is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sky {
    pub horizon: [f32; 3],
    pub zenith: [f32; 3],
}

/// A whole scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub boxes: Vec<SceneBox>,
    #[serde(default)]
    pub moving: Vec<MovingBox>,
    pub sky: Sky,
}

/// What a ray hit.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Distance along the (unit) ray in metres.
    pub distance: f64,
    pub colour: [f32; 3],
}

impl Scene {
    /// Traces one ray. `direction` must be a unit vector; `pixel_angle` is the angle one
    /// pixel subtends (radians), for band-limiting the texture. `None` means sky.
    pub fn trace(&self, origin: &Point3<f64>, direction: &Vector3<f64>, t_s: f64, pixel_angle: f64) -> Option<Hit> {
        let inv = Vector3::new(1.0 / direction.x, 1.0 / direction.y, 1.0 / direction.z);
        let mut best: Option<(f64, usize, SceneBox)> = None;
        let moving = self.moving.iter().map(|m| m.at(t_s));
        for b in self.boxes.iter().copied().chain(moving) {
            if let Some((t, axis)) = intersect(&b, origin, &inv)
                && best.is_none_or(|(bt, ..)| t < bt)
            {
                best = Some((t, axis, b));
            }
        }
        let (t, axis, b) = best?;
        let p = origin + direction * t;
        // Face coordinates: the two axes along the face; moving boxes carry their texture.
        let local = Point3::new(p.x - b.min[0], p.y - b.min[1], p.z - b.min[2]);
        let (u, v) = match axis {
            0 => (local.y, local.z),
            1 => (local.x, local.z),
            _ => (local.x, local.y),
        };
        let cos_incidence = direction[axis].abs().max(0.15);
        let footprint = t * pixel_angle / cos_incidence;
        let face = (axis * 2 + usize::from(direction[axis] < 0.0)) as u32;
        let mut colour = shade_texture(&b.material, face, u, v, footprint);
        // Fixed directional light: faces keep one brightness from every viewpoint.
        let light = match (axis, direction[axis] < 0.0) {
            (2, true) => 1.0,  // seen from above: a floor or a top face
            (2, false) => 0.7, // seen from below: a ceiling
            (0, _) => 0.85,
            _ => 0.92,
        };
        for c in &mut colour {
            *c *= light;
        }
        Some(Hit { distance: t, colour })
    }

    /// The sky's colour in a world direction.
    pub fn sky_colour(&self, direction: &Vector3<f64>) -> [f32; 3] {
        let up = direction.z.clamp(0.0, 1.0) as f32;
        let mix = up.sqrt();
        std::array::from_fn(|i| self.sky.horizon[i] * (1.0 - mix) + self.sky.zenith[i] * mix)
    }
}

/// Ray-box slab test. Returns the entry distance and the axis of the face entered; rays
/// starting inside a box (never the case for the camera) report no hit.
fn intersect(b: &SceneBox, origin: &Point3<f64>, inv: &Vector3<f64>) -> Option<(f64, usize)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut axis = 0;
    for i in 0..3 {
        let t0 = (b.min[i] - origin[i]) * inv[i];
        let t1 = (b.max[i] - origin[i]) * inv[i];
        let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        if lo > t_near {
            t_near = lo;
            axis = i;
        }
        t_far = t_far.min(hi);
    }
    (t_near <= t_far && t_near > 1e-6).then_some((t_near, axis))
}

fn hash(x: i32, y: i32, seed: u32) -> f32 {
    let mut h =
        (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Smooth value noise in [0, 1].
fn value_noise(x: f64, y: f64, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i32, yf as i32);
    let (fx, fy) = ((x - xf) as f32, (y - yf) as f32);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let a = hash(xi, yi, seed);
    let b = hash(xi + 1, yi, seed);
    let c = hash(xi, yi + 1, seed);
    let d = hash(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// How much of an octave survives at this footprint: 1 while a cycle spans four or more
/// pixels, fading to 0 at two.
fn band_weight(frequency: f64, footprint: f64) -> f32 {
    let pixels_per_cycle = 1.0 / (frequency * footprint).max(1e-12);
    ((pixels_per_cycle - 2.0) / 2.0).clamp(0.0, 1.0) as f32
}

fn shade_texture(m: &Material, face: u32, u: f64, v: f64, footprint: f64) -> [f32; 3] {
    let seed = m.seed.wrapping_mul(31).wrapping_add(face);
    // Band-limited fBm: fading octaves towards the mean keeps brightness stable at distance.
    let mut lum = 0.0f32;
    let mut amplitude = 0.5f32;
    let mut frequency = m.frequency as f64;
    for octave in 0..6u32 {
        let w = band_weight(frequency, footprint);
        if w == 0.0 {
            break;
        }
        let n = value_noise(u * frequency, v * frequency, seed.wrapping_add(octave * 1013));
        lum += amplitude * w * (n - 0.5);
        amplitude *= 0.55;
        frequency *= 2.0;
    }
    // Spots: thresholded noise at a few times the base frequency, edges widened to at least
    // a pixel so they anti-alias.
    let spot_frequency = m.frequency as f64 * 3.0;
    let n = value_noise(u * spot_frequency + 17.3, v * spot_frequency - 5.1, seed ^ 0x5eed);
    let edge = ((spot_frequency * footprint) as f32 * 0.6).max(0.02);
    let threshold = 1.0 - m.spot_density;
    let spot = ((n - threshold) / edge + 0.5).clamp(0.0, 1.0) * band_weight(spot_frequency, footprint).max(0.3);
    // Fine speckle an order of magnitude smaller: the corners that matter up close.
    let fine_frequency = m.frequency as f64 * 11.0;
    let n = value_noise(u * fine_frequency - 3.7, v * fine_frequency + 9.2, seed ^ 0xf1e5);
    let fine_edge = ((fine_frequency * footprint) as f32 * 0.6).max(0.02);
    let fine = ((n - 0.72) / fine_edge + 0.5).clamp(0.0, 1.0) * band_weight(fine_frequency, footprint);
    let tint = value_noise(
        u * m.frequency as f64 * 0.5,
        v * m.frequency as f64 * 0.5,
        seed ^ 0xc0ffee,
    );
    std::array::from_fn(|i| {
        let base = m.base[i] * (0.85 + 0.3 * tint) * (1.0 + 1.6 * lum);
        let spotted = base * (1.0 - spot) + m.accent[i] * spot;
        // Speckle inverts brightness, so it shows on base and spots alike.
        (spotted * (1.0 - fine) + (1.0 - spotted) * fine).clamp(0.0, 1.0)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn material() -> Material {
        Material {
            seed: 1,
            base: [0.5, 0.5, 0.5],
            accent: [0.9, 0.1, 0.1],
            frequency: 1.0,
            spot_density: 0.2,
        }
    }

    #[test]
    fn a_ray_hits_the_nearest_face_at_the_right_distance() {
        let scene = Scene {
            boxes: vec![
                SceneBox {
                    min: [-1.0, 4.0, 0.0],
                    max: [1.0, 5.0, 2.0],
                    material: material(),
                },
                SceneBox {
                    min: [-1.0, 9.0, 0.0],
                    max: [1.0, 10.0, 2.0],
                    material: material(),
                },
            ],
            moving: vec![],
            sky: Sky {
                horizon: [0.8; 3],
                zenith: [0.3; 3],
            },
        };
        let hit = scene
            .trace(&Point3::new(0.0, 0.0, 1.0), &Vector3::y(), 0.0, 0.001)
            .unwrap();
        assert!((hit.distance - 4.0).abs() < 1e-12);
        assert!(
            scene
                .trace(&Point3::new(0.0, 0.0, 1.0), &-Vector3::y(), 0.0, 0.001)
                .is_none()
        );
    }

    #[test]
    fn moving_boxes_move() {
        let m = MovingBox {
            size: [1.0, 1.0, 1.0],
            centre: [0.0, 0.0, 0.0],
            radius: 3.0,
            period_s: 4.0,
            phase_rad: 0.0,
            material: material(),
        };
        let a = m.at(0.0);
        let b = m.at(1.0);
        assert!((a.min[0] - 2.5).abs() < 1e-12);
        assert!((b.min[1] - 2.5).abs() < 1e-12, "a quarter turn later it is north");
    }

    #[test]
    fn texture_is_rich_up_close_and_calm_far_away() {
        let m = material();
        let spread = |footprint: f64| {
            let vals: Vec<f32> = (0..400)
                .map(|i| shade_texture(&m, 0, i as f64 * 0.013, 0.37, footprint)[1])
                .collect();
            let mean = vals.iter().sum::<f32>() / vals.len() as f32;
            vals.iter().map(|v| (v - mean).abs()).sum::<f32>() / vals.len() as f32
        };
        let near = spread(0.002);
        let far = spread(2.0);
        assert!(near > 0.05, "close surfaces need contrast for features: {near}");
        assert!(far < near, "far surfaces are band-limited: {far} vs {near}");
    }
}
