//! The pair search, planned without I/O (PIPELINE.md, stages 3, 4 and 7): which frame pairs
//! the window visits, which view combinations deserve a model call, where refinement turns a
//! view, and in which order propagation tries frame pairs outside the window. Everything here
//! is deterministic: the same frames, signatures and kept pairs give the same plan.

use crate::scale::DepthSample;
use crate::{Intrinsics, ViewSpec};
use nalgebra::{Rotation3, Vector3};
use std::collections::{BTreeMap, BTreeSet};

/// Frame pairs `(t, u)`, `t < u`, with `u − t < window`, in the order the search visits them:
/// by the later frame, so a frame's pairs are done once it has been decoded and the frames
/// that left the window are never needed again.
pub fn window_pairs(frames: usize, window: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for u in 0..frames {
        for t in u.saturating_sub(window.saturating_sub(1))..u {
            out.push((t, u));
        }
    }
    out
}

/// The frame pairs that enter the window when frame `u` arrives.
pub fn pairs_ending_at(u: usize, window: usize) -> impl Iterator<Item = (usize, usize)> {
    (u.saturating_sub(window.saturating_sub(1))..u).map(move |t| (t, u))
}

/// Every view combination `(i, j)` of two frames with `views` views each: the exhaustive
/// baseline (16 for the default four views).
pub fn all_combinations(views: usize) -> Vec<(usize, usize)> {
    (0..views).flat_map(|i| (0..views).map(move |j| (i, j))).collect()
}

/// Angle from `a` to `b` in degrees, wrapped to (−180, 180].
pub fn wrap_deg(d: f64) -> f64 {
    let r = d.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

/// The view combinations worth a model call when panorama u is turned `heading_deg` relative
/// to panorama t (u's yaw 0 looks where t's yaw `heading_deg` looks): views that look the
/// same way in the world see the same content for the baselines of a walking camera. Ranked
/// by how far apart their directions are; the best `keep` are returned (ties broken by index,
/// so the plan is deterministic).
pub fn aligned_combinations(yaws_deg: &[f64], heading_deg: f64, keep: usize) -> Vec<(usize, usize)> {
    let mut ranked: Vec<(f64, usize, usize)> = all_combinations(yaws_deg.len())
        .into_iter()
        .map(|(i, j)| (wrap_deg(yaws_deg[j] + heading_deg - yaws_deg[i]).abs(), i, j))
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    ranked.into_iter().take(keep).map(|(_, i, j)| (i, j)).collect()
}

/// What the prefilter's coarse pass says of one view combination.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CoarseScore {
    /// Matches the coarse estimate explains; 0 where it found no pose.
    pub matches: f64,
    /// The overlap the coarse pose predicts ([`predicted_overlap`]); 0 where it found no pose.
    pub predicted_overlap: f64,
}

/// A view combination [`ranked_candidates`] puts forward, with what ranked it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub combination: (usize, usize),
    /// Its coarse pose predicts at least the minimum overlap.
    pub predicted_to_overlap: bool,
    /// Matches its coarse estimate explains.
    pub matches: f64,
}

impl Candidate {
    /// Which of two candidates deserves a call first: predicted to overlap, then more matches.
    fn before(&self, other: &Candidate) -> bool {
        (self.predicted_to_overlap, self.matches) > (other.predicted_to_overlap, other.matches)
    }
}

/// The view combinations worth a full model call, best first, from a coarse pass that scored
/// every combination (`coarse[k]` is the score of `all_combinations(yaws.len())[k]`): those
/// explaining at least `threshold` matches, each with its rank's reasons so that frame pairs
/// can share a budget ([`share_calls`]). First those whose coarse pose predicts at least
/// `min_overlap`, each group by explained matches: matches follow texture as much as overlap
/// (a wall of pictures seen at 20% outscores a plain wall seen at 40%), while the pose says
/// how much of each view the other sees. Calibrated on nine 7-s synthetic
/// scenes (three seeds of each kind): recall of the pairs sharing ≥ 30% both ways 0.73 by
/// matches alone, 0.81 with the predicted overlap first, at the same calls (on three 20-s
/// videos, whose windows hold frame pairs up to 19 m apart, unchanged at 0.76 pooled: the loop
/// −0.03, the room and street +0.01). Ties go to the combination whose views look the more
/// alike way by the panoramas' relative heading, then to the lower index, so the plan is
/// deterministic.
pub fn ranked_candidates(
    yaws_deg: &[f64],
    heading_deg: f64,
    coarse: &[CoarseScore],
    (threshold, min_overlap): (f64, f64),
) -> Vec<Candidate> {
    let combinations = all_combinations(yaws_deg.len());
    assert_eq!(coarse.len(), combinations.len(), "one coarse score per combination");
    let mut ranked: Vec<(bool, f64, f64, usize, usize)> = combinations
        .into_iter()
        .zip(coarse)
        .filter(|(_, score)| score.matches >= threshold)
        .map(|((i, j), score)| {
            (
                score.predicted_overlap >= min_overlap,
                score.matches,
                wrap_deg(yaws_deg[j] + heading_deg - yaws_deg[i]).abs(),
                i,
                j,
            )
        })
        .collect();
    ranked.sort_by(|a, b| {
        b.0.cmp(&a.0)
            .then(b.1.total_cmp(&a.1))
            .then(a.2.total_cmp(&b.2))
            .then(a.3.cmp(&b.3))
            .then(a.4.cmp(&b.4))
    });
    ranked
        .into_iter()
        .map(|(predicted_to_overlap, matches, _, i, j)| Candidate {
            combination: (i, j),
            predicted_to_overlap,
            matches,
        })
        .collect()
}

/// How many of each frame pair's ranked candidates get a full call when the frame pairs of
/// one batch (those a new frame brings into the window) share `budget` calls, at most
/// `most_per_frame_pair` each. The batch's candidates are taken best first across its frame
/// pairs ([`Candidate`]'s order; ties to the earlier frame pair), which takes a prefix of each
/// frame pair's list. Why share: on a walk, the nearest frame pairs have five or six
/// combinations that overlap and the farthest none, so a fixed number per frame pair spends
/// calls on the far pairs' long shots while the near pairs' sure overlaps wait. On the nine
/// 7-s calibration scenes recall rose from 0.81 (each frame pair on its own) to 0.86 at the
/// same calls, no scene worse. The returned counts sum to at most `budget`.
pub fn share_calls(batch: &[Vec<Candidate>], budget: usize, most_per_frame_pair: usize) -> Vec<usize> {
    let mut taken = vec![0usize; batch.len()];
    for _ in 0..budget {
        let mut best: Option<(usize, &Candidate)> = None;
        for (k, candidates) in batch.iter().enumerate() {
            if taken[k] >= most_per_frame_pair {
                continue;
            }
            if let Some(next) = candidates.get(taken[k])
                && best.is_none_or(|(_, b)| next.before(b))
            {
                best = Some((k, next));
            }
        }
        match best {
            Some((k, _)) => taken[k] += 1,
            None => break,
        }
    }
    taken
}

/// Rays through a grid of this many pixels a side, per view, for [`predicted_overlap`].
pub const OVERLAP_GRID: usize = 16;

/// Which cells of a view's [`predicted_overlap`] grid hold something another view can share:
/// those whose luma varies by at least a minimum contrast around the plane that fits it best
/// (the residual's standard deviation, luma in 0..1). Why: a clear sky, or any surface too
/// plain to tell apart, is not content two views share (the synthetic truth counts sky as
/// never shared), yet every pixel of a view lands somewhere in a view turned a little, so
/// counting it put combinations that share a sky and little else in the prefilter's first
/// tier. On the nine 7-s calibration scenes the predicted overlap of the combinations the
/// coarse pass matched ran a median 0.17 above the true one with every cell counted, 0.135
/// with content only (occlusion, which it does not model, hides only about 0.02 of a view
/// pair's overlap in the seed-3 scenes: the rest is the coarse pose's own error), and the
/// prefilter's recall rose from 0.886 to 0.891 (0.882 to 0.898 on nine held-out scenes) at
/// the same calls. Around a plane rather than the mean: a sky brightens steeply towards the
/// horizon, and by the plain standard deviation 5% of the synthetic scenes' sky cells held
/// content at the contrast that kept 96% of the box cells.
#[derive(Debug, Clone, PartialEq)]
pub struct ContentGrid {
    /// Row-major, `OVERLAP_GRID` a side; empty where every cell counts.
    cells: Vec<bool>,
}

impl ContentGrid {
    /// Every cell holds content: the overlap of the views' whole frames.
    pub const fn everywhere() -> Self {
        Self { cells: Vec::new() }
    }

    /// The cells of `image` (the view's pixels, at any size) whose luma's spread around its
    /// best plane is at least `min_contrast`; 0 counts every cell.
    pub fn of_image(image: &image::RgbImage, min_contrast: f64) -> Self {
        if min_contrast <= 0.0 {
            return Self::everywhere();
        }
        let (width, height) = (image.width() as usize, image.height() as usize);
        let n = OVERLAP_GRID;
        let span = |g: usize, side: usize| (g * side / n, ((g + 1) * side / n).max(g * side / n + 1).min(side));
        let cells = (0..n * n)
            .map(|k| {
                let ((x0, x1), (y0, y1)) = (span(k % n, width), span(k / n, height));
                residual_spread(image, (x0, x1), (y0, y1)).is_some_and(|spread| spread >= min_contrast)
            })
            .collect();
        Self { cells }
    }

    /// Whether cell (gx, gy) holds content (row gy, column gx, of the grid's side).
    pub fn holds(&self, gx: usize, gy: usize) -> bool {
        self.cells.is_empty() || self.cells[gy * OVERLAP_GRID + gx]
    }

    /// The share of the cells that hold content.
    pub fn share(&self) -> f64 {
        if self.cells.is_empty() {
            return 1.0;
        }
        self.cells.iter().filter(|&&c| c).count() as f64 / self.cells.len() as f64
    }
}

/// The standard deviation of the luma (Rec. 601, 0..1) of the pixels `x0..x1` × `y0..y1`
/// around the plane `a + b·x + c·y` that fits them best; `None` for an empty block. On a
/// regular block the centred coordinates are orthogonal, so the plane's slopes are plain
/// ratios and the residual variance is the variance less what each slope explains.
fn residual_spread(image: &image::RgbImage, (x0, x1): (usize, usize), (y0, y1): (usize, usize)) -> Option<f64> {
    let count = (x1.saturating_sub(x0) * y1.saturating_sub(y0)) as f64;
    if count == 0.0 {
        return None;
    }
    let (cx, cy) = ((x0 + x1 - 1) as f64 / 2.0, (y0 + y1 - 1) as f64 / 2.0);
    let (mut sum, mut sum_sq, mut sum_x, mut sum_y, mut xx, mut yy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for y in y0..y1 {
        for x in x0..x1 {
            let [r, g, b] = image.get_pixel(x as u32, y as u32).0;
            let luma = (0.299 * r as f64 + 0.587 * g as f64 + 0.114 * b as f64) / 255.0;
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            sum += luma;
            sum_sq += luma * luma;
            sum_x += dx * luma;
            sum_y += dy * luma;
            xx += dx * dx;
            yy += dy * dy;
        }
    }
    let mean = sum / count;
    let mut variance = sum_sq / count - mean * mean;
    if xx > 0.0 {
        variance -= sum_x * sum_x / xx / count;
    }
    if yy > 0.0 {
        variance -= sum_y * sum_y / yy / count;
    }
    Some(variance.max(0.0).sqrt())
}

/// A floor plane for [`predicted_overlap`]: `height` below both cameras, in the
/// unit of the translation, in the level frames of each view's `pano_from_camera` (the two
/// panoramas are taken at one camera height). A grid ray below the horizon with no sample
/// within `radius_px` of its pixel meets the nearer of the floor and the nearest sample (a
/// wall or a box standing in front of the floor). Why: the coarse matches lie on the boxes
/// and walls, and the ground between two frames, which decides how much a view looking down
/// the path shares, holds none; with the true depth below the horizon the ranking found 354
/// of the 376 calibration true pairs against 337 (docs/MEASUREMENTS.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    pub height: f64,
    pub radius_px: f64,
}

/// The overlap a relative pose (`x_b = R·x_a + t`) predicts for views `a` and `b`: of a grid of
/// each view's pixels, the share that holds content (`content`, a's and b's [`ContentGrid`])
/// and lands inside the other view, the smaller of the two ways. Each grid ray meets the scene
/// at the depth of the pose's triangulated samples (`samples`, in a's frame, in the unit of
/// `t`) nearest to its pixel, in a's image one way and b's the other; with no translation or
/// no samples the scene is at infinity and only the rotation counts. Why per pixel rather than
/// one plane at the median depth: a street's or room's near side and far side move apart as
/// the camera moves, and which of them a view's edge holds decides whether a combination
/// shares 20% or 35%; on the nine 7-s calibration scenes the prefilter's recall rose from
/// 0.862 to 0.878 at the same calls. A coarse figure, made to rank combinations, not to
/// measure them: occlusion is not modelled.
///
/// With a [`floor`](Floor), a ray below the horizon with no sample near its pixel meets the
/// floor, or the nearer sample, instead (the prefilter's second round).
pub fn predicted_overlap(
    a: &ViewSpec,
    b: &ViewSpec,
    rotation_b_from_a: &Rotation3<f64>,
    translation: Option<&Vector3<f64>>,
    samples: &[DepthSample],
    content: (&ContentGrid, &ContentGrid),
    floor: Option<Floor>,
) -> f64 {
    let (ka, kb) = (a.intrinsics(), b.intrinsics());
    let r = rotation_b_from_a;
    let Some(t) = translation.filter(|_| !samples.is_empty()) else {
        return share_seen((a, &ka, content.0), (b, &kb), |ray, _| r * ray).min(share_seen(
            (b, &kb, content.1),
            (a, &ka),
            |ray, _| r.inverse() * ray,
        ));
    };
    let (la, lb) = (a.pano_from_camera(), b.pano_from_camera());
    let points: Vec<Vector3<f64>> = samples.iter().map(|s| ka.ray(s.u, s.v) * s.depth).collect();
    let in_a: Vec<((f64, f64), f64)> = samples.iter().zip(&points).map(|(s, p)| ((s.u, s.v), p.z)).collect();
    let in_b: Vec<((f64, f64), f64)> = points
        .iter()
        .filter_map(|p| {
            let q = r * p + t;
            kb.project(&q).map(|pixel| (pixel, q.z))
        })
        .collect();
    let depth_at = |list: &[((f64, f64), f64)], level: &Rotation3<f64>, ray: &Vector3<f64>, (x, y): (f64, f64)| {
        // The nearest sample alone rather than a median of a few: depth changes at the edge
        // of an object, which a median blurs (the median of the 3 nearest found 226 of 263 true
        // pairs on six calibration scenes, the nearest 230).
        let nearest = list
            .iter()
            .map(|&((u, v), depth)| ((u - x).powi(2) + (v - y).powi(2), depth))
            .min_by(|p, q| p.0.total_cmp(&q.0));
        let Some(floor) = floor else {
            return nearest.map(|(_, depth)| depth);
        };
        if let Some((d2, depth)) = nearest
            && d2 <= floor.radius_px * floor.radius_px
        {
            return Some(depth);
        }
        // `ray` has z = 1, so the floor's distance along it is its z-depth too.
        let down = (level * ray).y;
        if down > 1e-3 {
            let plane = floor.height / down;
            return Some(nearest.map_or(plane, |(_, near)| plane.min(near)));
        }
        nearest.map(|(_, depth)| depth)
    };
    let a_to_b = |ray: Vector3<f64>, pixel| match depth_at(&in_a, &la, &ray, pixel) {
        Some(depth) => r * (ray * depth) + t,
        None => r * ray,
    };
    let b_to_a = |ray: Vector3<f64>, pixel| match depth_at(&in_b, &lb, &ray, pixel) {
        Some(depth) => r.inverse() * (ray * depth - t),
        None => r.inverse() * ray,
    };
    share_seen((a, &ka, content.0), (b, &kb), a_to_b).min(share_seen((b, &kb, content.1), (a, &ka), b_to_a))
}

/// The coarse samples of a combination triangulated again with another pose of its views:
/// each sample's match in b is where the coarse pose (`coarse_rotation`, `coarse_translation`)
/// carries it, and its new depth is the midpoint of the closest approach of a's ray and b's
/// ray under `rotation`, `translation` (`x_b = R·x_a + t`, in the new pose's unit). Samples
/// whose rays are parallel or meet behind either camera are dropped. Why: the coarse pass's
/// matches are sound where its pose is not; a full call's pose carried into the combination
/// gives them depths that agree with it (and a floor that fits them).
pub fn retriangulated(
    samples: &[DepthSample],
    (a, b): (&ViewSpec, &ViewSpec),
    (coarse_rotation, coarse_translation): (&Rotation3<f64>, &Vector3<f64>),
    (rotation, translation): (&Rotation3<f64>, &Vector3<f64>),
) -> Vec<DepthSample> {
    let (ka, kb) = (a.intrinsics(), b.intrinsics());
    // b's centre in a's frame.
    let centre_b = -(rotation.inverse() * translation);
    samples
        .iter()
        .filter_map(|s| {
            let ray_a = ka.ray(s.u, s.v);
            let (x, y) = kb.project(&(coarse_rotation * (ray_a * s.depth) + coarse_translation))?;
            let ray_b = rotation.inverse() * kb.ray(x, y);
            // Closest approach of centre_a + λa·ray_a and centre_b + λb·ray_b (centre_a = 0).
            let w = -centre_b;
            let (aa, ab, bb) = (ray_a.dot(&ray_a), ray_a.dot(&ray_b), ray_b.dot(&ray_b));
            let (aw, bw) = (ray_a.dot(&w), ray_b.dot(&w));
            let denom = aa * bb - ab * ab;
            if denom.abs() < 1e-9 {
                return None;
            }
            let depth_a = (ab * bw - bb * aw) / denom;
            let depth_b = (aa * bw - ab * aw) / denom;
            (depth_a > 0.0 && depth_b > 0.0).then_some(DepthSample { depth: depth_a, ..*s })
        })
        .collect()
}

/// A panorama-to-panorama pose for re-ranking: rotation `x_u = R·x_t + direction·baseline`,
/// the unit baseline direction, and the floor's height below the cameras in units of the
/// baseline, where known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanoramaPose {
    pub rotation: Rotation3<f64>,
    pub direction: Vector3<f64>,
    pub floor_height: Option<f64>,
}

/// The pose of panoramas `t < u` composed from the neighbouring frame pairs' poses in
/// `steps`: `steps[&v]` is the pose of (v − 1, v), its translation in camera heights. `None`
/// when a step is missing or the composed baseline vanishes. Why: a far frame pair's own fits
/// are the weak ones (the floor was found on 2 of street:3's ten frame pairs three or more
/// frames apart), while its neighbours' are good to within a few percent; composed, they give
/// the far pair a pose and a floor height (one camera height in units of the composed baseline).
pub fn chained_pose(
    steps: &BTreeMap<usize, (Rotation3<f64>, Vector3<f64>)>,
    t: usize,
    u: usize,
) -> Option<PanoramaPose> {
    if u <= t {
        return None;
    }
    let (mut rotation, mut translation) = (Rotation3::identity(), Vector3::zeros());
    for v in t + 1..=u {
        let (step_rotation, step_translation) = steps.get(&v)?;
        translation = step_rotation * translation + step_translation;
        rotation = step_rotation * rotation;
    }
    let length = translation.norm();
    (length > 1e-9).then(|| PanoramaPose {
        rotation,
        direction: translation / length,
        floor_height: Some(1.0 / length),
    })
}

/// Ranks a frame pair's candidates again once `first`, the candidate already called, has
/// given a better pose: `first` stays first (its call is made), the others go to the first
/// tier where `overlap_of` (their predicted overlap under the new pose) reaches `min_overlap`,
/// then by matches, ties to the lower combination index.
pub fn rank_again(
    candidates: &mut [Candidate],
    first: (usize, usize),
    overlap_of: impl Fn((usize, usize)) -> f64,
    min_overlap: f64,
) {
    for c in candidates.iter_mut() {
        if c.combination == first {
            c.predicted_to_overlap = true;
            c.matches = f64::INFINITY;
        } else {
            c.predicted_to_overlap = overlap_of(c.combination) >= min_overlap;
        }
    }
    candidates.sort_by(|x, y| {
        (y.combination == first)
            .cmp(&(x.combination == first))
            .then(y.predicted_to_overlap.cmp(&x.predicted_to_overlap))
            .then(y.matches.total_cmp(&x.matches))
            .then(x.combination.cmp(&y.combination))
    });
}

/// Of a grid of `from`'s pixels, the share that holds content and whose rays, carried by
/// `carry(ray, pixel)` into `to`'s camera, land inside `to`.
fn share_seen(
    (from, k_from, content): (&ViewSpec, &Intrinsics, &ContentGrid),
    (to, k_to): (&ViewSpec, &Intrinsics),
    carry: impl Fn(Vector3<f64>, (f64, f64)) -> Vector3<f64>,
) -> f64 {
    let n = OVERLAP_GRID;
    let mut inside = 0usize;
    for gy in 0..n {
        for gx in 0..n {
            if !content.holds(gx, gy) {
                continue;
            }
            let x = (gx as f64 + 0.5) * from.width as f64 / n as f64;
            let y = (gy as f64 + 0.5) * from.height as f64 / n as f64;
            if let Some((u, v)) = k_to.project(&carry(k_from.ray(x, y), (x, y)))
                && (0.0..to.width as f64).contains(&u)
                && (0.0..to.height as f64).contains(&v)
            {
                inside += 1;
            }
        }
    }
    inside as f64 / (n * n) as f64
}

/// The prefilter's budget of full model calls: every frame pair the search visits adds
/// `per_frame_pair` calls, and calls a frame pair does not need carry over (up to `carry`) to
/// the next, so a stretch where few combinations overlap pays for one where many do. Over
/// any run, calls spent ≤ `per_frame_pair` × frame pairs visited.
#[derive(Debug, Clone, PartialEq)]
pub struct CallBank {
    per_frame_pair: usize,
    most_per_frame_pair: usize,
    carry: usize,
    balance: usize,
}

impl CallBank {
    pub fn new(per_frame_pair: usize, most_per_frame_pair: usize, carry: usize) -> Self {
        Self {
            per_frame_pair,
            most_per_frame_pair: most_per_frame_pair.max(per_frame_pair),
            carry,
            balance: 0,
        }
    }

    /// Opens a batch of `frame_pairs` frame pairs that share their calls ([`share_calls`]):
    /// how many the batch may spend together (each frame pair still at most
    /// [`CallBank::most_per_frame_pair`]).
    pub fn open_batch(&mut self, frame_pairs: usize) -> usize {
        self.balance += self.per_frame_pair * frame_pairs;
        self.balance
    }

    /// The most one frame pair may spend.
    pub fn most_per_frame_pair(&self) -> usize {
        self.most_per_frame_pair
    }

    /// Closes the batch that spent `calls` (at most what `open_batch` allowed).
    pub fn spend(&mut self, calls: usize) {
        assert!(calls <= self.balance, "spent {calls} of {} calls", self.balance);
        self.balance = (self.balance - calls).min(self.carry);
    }
}

/// A panorama's column signature: for each of `bins` longitude bins, the mean horizontal
/// gradient magnitude of the grey image in the band within `band_deg` of the horizon. Gradients
/// rather than brightness, so exposure changes between frames matter little. `pixels` is RGB,
/// row-major, `width × height`, equirectangular.
pub fn column_signature(pixels: &[u8], width: usize, height: usize, bins: usize, band_deg: f64) -> Vec<f32> {
    let band_rows = ((band_deg / 180.0) * height as f64).round() as usize;
    let (top, bottom) = (
        height / 2 - band_rows.min(height / 2),
        (height / 2 + band_rows).min(height),
    );
    let grey = |x: usize, y: usize| {
        let p = &pixels[(y * width + x) * 3..(y * width + x) * 3 + 3];
        0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
    };
    let mut sums = vec![0.0f32; bins];
    let mut counts = vec![0u32; bins];
    // Every other row is plenty for a signature and halves the work on 4K frames.
    for y in (top..bottom).step_by(2) {
        for x in 0..width {
            let g = (grey((x + 1) % width, y) - grey((x + width - 1) % width, y)).abs();
            let bin = x * bins / width;
            sums[bin] += g;
            counts[bin] += 1;
        }
    }
    let mut signature: Vec<f32> = sums.iter().zip(&counts).map(|(s, c)| s / (*c).max(1) as f32).collect();
    let mean = signature.iter().sum::<f32>() / bins as f32;
    let norm = signature
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum::<f32>()
        .sqrt()
        .max(1e-6);
    for v in &mut signature {
        *v = (*v - mean) / norm;
    }
    signature
}

/// The heading of panorama b relative to panorama a from their column signatures (circular
/// cross-correlation; the best shift, refined to sub-bin precision by a parabola), in
/// degrees, and the correlation at the peak (−1..1).
pub fn relative_heading(a: &[f32], b: &[f32]) -> (f64, f64) {
    let n = a.len();
    assert_eq!(n, b.len(), "signatures of different lengths");
    let correlation = |shift: usize| -> f64 { (0..n).map(|k| a[(k + shift) % n] as f64 * b[k] as f64).sum() };
    let scores: Vec<f64> = (0..n).map(correlation).collect();
    let (best, peak) = scores.iter().enumerate().fold(
        (0, f64::NEG_INFINITY),
        |(bi, bv), (i, v)| if *v > bv { (i, *v) } else { (bi, bv) },
    );
    let (left, right) = (scores[(best + n - 1) % n], scores[(best + 1) % n]);
    let curvature = left - 2.0 * peak + right;
    let offset = if curvature < 0.0 {
        0.5 * (left - right) / curvature
    } else {
        0.0
    };
    // b's column k matches a's column k + shift: b's yaw 0 looks where a's yaw (shift) looks.
    (wrap_deg((best as f64 + offset) * 360.0 / n as f64), peak)
}

/// Where to point view b so that it faces what view a's camera looks at, given b's current
/// spec and the estimated `R_b_from_a`: a's optical axis, carried into b's panorama, as an
/// absolute (yaw, pitch) in degrees for b (+yaw right, +pitch up; roll unchanged).
pub fn turn_towards(b: &ViewSpec, rotation_b_from_a: &Rotation3<f64>) -> (f64, f64) {
    yaw_pitch_of(&(b.pano_from_camera() * (rotation_b_from_a * Vector3::z())))
}

/// Yaw and pitch (degrees) of a panorama-frame direction, as [`ViewSpec`] measures them.
fn yaw_pitch_of(direction: &Vector3<f64>) -> (f64, f64) {
    let yaw = direction.x.atan2(direction.z).to_degrees();
    // The panorama's y points down, so looking up means negative y.
    let pitch = (-direction.y).atan2(direction.x.hypot(direction.z)).to_degrees();
    (wrap_deg(yaw), pitch)
}

/// Fewest samples inside both views for [`turn_towards_shared`] to trust their direction.
pub const MIN_SHARED_SAMPLES: usize = 8;

/// Where views a and b should face to look at the content they share: the estimate's depth
/// samples (in a's camera, in the pose's unit) whose points, carried into b by the pose
/// (`x_b = R·x_a + t`), land inside b's image, and each camera turned towards their
/// confidence-weighted mean direction seen from its own centre. Returns `((yaw_a, pitch_a),
/// (yaw_b, pitch_b))`, or `None` with fewer than [`MIN_SHARED_SAMPLES`] such samples.
///
/// Why not turn b parallel to a ([`turn_towards`])? That is right only when the baseline is
/// small next to the depth: frames metres apart, with walls metres off, see their shared
/// content at different bearings, and two parallel views then share less than before.
pub fn turn_towards_shared(
    a: &ViewSpec,
    b: &ViewSpec,
    rotation_b_from_a: &Rotation3<f64>,
    translation: &Vector3<f64>,
    samples: &[DepthSample],
) -> Option<((f64, f64), (f64, f64))> {
    let (ka, kb) = (a.intrinsics(), b.intrinsics());
    let inside_b = |(x, y): (f64, f64)| x >= 0.0 && y >= 0.0 && x <= b.width as f64 - 1.0 && y <= b.height as f64 - 1.0;
    let (mut towards_a, mut towards_b, mut count) = (Vector3::zeros(), Vector3::zeros(), 0);
    for s in samples.iter().filter(|s| s.is_usable()) {
        let in_a = ka.ray(s.u, s.v) * s.depth;
        let in_b = rotation_b_from_a * in_a + translation;
        if !kb.project(&in_b).is_some_and(inside_b) {
            continue;
        }
        towards_a += in_a.normalize() * s.confidence;
        towards_b += in_b.normalize() * s.confidence;
        count += 1;
    }
    if count < MIN_SHARED_SAMPLES || towards_a.norm() < 1e-12 || towards_b.norm() < 1e-12 {
        return None;
    }
    Some((
        yaw_pitch_of(&(a.pano_from_camera() * towards_a)),
        yaw_pitch_of(&(b.pano_from_camera() * towards_b)),
    ))
}

/// Frame pairs outside the window that propagation should try, most promising first: pairs
/// `(t, u)` with `u − t ≥ window` that are not yet edges but share at least one neighbour in
/// the frame graph, ordered by how many neighbours they share (then by `t`, `u`).
pub fn propagation_candidates(
    edges: &BTreeSet<(usize, usize)>,
    tried: &BTreeSet<(usize, usize)>,
    window: usize,
) -> Vec<(usize, usize)> {
    let mut neighbours: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
    for &(a, b) in edges {
        neighbours.entry(a).or_default().insert(b);
        neighbours.entry(b).or_default().insert(a);
    }
    let mut scored: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for (hub, around) in &neighbours {
        let _ = hub;
        let list: Vec<usize> = around.iter().copied().collect();
        for (k, &t) in list.iter().enumerate() {
            for &u in &list[k + 1..] {
                let pair = (t.min(u), t.max(u));
                if pair.1 - pair.0 >= window && !edges.contains(&pair) && !tried.contains(&pair) {
                    *scored.entry(pair).or_default() += 1;
                }
            }
        }
    }
    let mut out: Vec<((usize, usize), usize)> = scored.into_iter().collect();
    out.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    out.into_iter().map(|(pair, _)| pair).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{relative_rotation, rotation_from_yaw_pitch_roll};
    use proptest::prelude::*;

    static EVERYWHERE: ContentGrid = ContentGrid::everywhere();
    const ALL: (&ContentGrid, &ContentGrid) = (&EVERYWHERE, &EVERYWHERE);

    #[test]
    fn window_pairs_cover_the_window_once() {
        let pairs = window_pairs(6, 3);
        assert_eq!(
            pairs,
            vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4), (3, 5), (4, 5)]
        );
        assert_eq!(window_pairs(1, 20), vec![]);
        assert_eq!(pairs_ending_at(4, 3).collect::<Vec<_>>(), vec![(2, 4), (3, 4)]);
        // s·r·L pairs for a long video, as PIPELINE.md counts.
        assert_eq!(window_pairs(100, 20).len(), 19 * 100 - 19 * 20 / 2);
    }

    #[test]
    fn aligned_combinations_pick_views_looking_the_same_way() {
        let yaws = [0.0, 90.0, 180.0, 270.0];
        assert_eq!(
            aligned_combinations(&yaws, 0.0, 4),
            vec![(0, 0), (1, 1), (2, 2), (3, 3)]
        );
        // u turned right by 90°: its yaw 0 looks where t's yaw 90 looks.
        assert_eq!(
            aligned_combinations(&yaws, 90.0, 4),
            vec![(0, 3), (1, 0), (2, 1), (3, 2)]
        );
        assert_eq!(aligned_combinations(&yaws, 0.0, 16).len(), 16);
    }

    #[test]
    fn ranked_candidates_put_predicted_overlap_first_then_matches() {
        let yaws = [0.0, 90.0, 180.0, 270.0];
        let score = |matches, predicted_overlap| CoarseScore {
            matches,
            predicted_overlap,
        };
        let mut coarse = vec![CoarseScore::default(); 16];
        coarse[0] = score(30.0, 0.8); // (0, 0)
        coarse[1] = score(12.0, 0.5); // (0, 1)
        coarse[5] = score(12.0, 0.5); // (1, 1)
        coarse[15] = score(3.0, 0.9); // (3, 3), under the threshold
        coarse[10] = score(50.0, 0.1); // (2, 2): many matches, little predicted overlap
        let top = |gate: (f64, f64), take: usize| -> Vec<(usize, usize)> {
            ranked_candidates(&yaws, 0.0, &coarse, gate)
                .into_iter()
                .take(take)
                .map(|c| c.combination)
                .collect()
        };
        // (1, 1) and (0, 1) tie; at heading 0, (1, 1) looks the same way and wins.
        assert_eq!(top((5.0, 0.3), 8), vec![(0, 0), (1, 1), (0, 1), (2, 2)]);
        assert_eq!(top((5.0, 0.3), 2), vec![(0, 0), (1, 1)]);
        // Without the overlap gate, matches alone decide.
        assert_eq!(top((5.0, 0.0), 2), vec![(2, 2), (0, 0)]);
        assert!(top((60.0, 0.3), 8).is_empty());
    }

    #[test]
    fn predicted_overlap_follows_the_views_geometry() {
        let a = ViewSpec::square(0.0, 0.0, 90.0, 64);
        let overlap = |b: &ViewSpec| predicted_overlap(&a, b, &relative_rotation(&a, b), None, &[], ALL, None);
        // Views of one place: the same view overlaps wholly, a quarter turn (90° field) not
        // at all, half of it about half.
        assert!(overlap(&a) > 0.99);
        assert!(overlap(&ViewSpec::square(90.0, 0.0, 90.0, 64)) < 0.05);
        let half = overlap(&ViewSpec::square(45.0, 0.0, 90.0, 64));
        assert!((0.35..0.65).contains(&half), "{half}");
        // Walking towards a wall 2 units ahead by 1 unit: b sees all of its own view in a,
        // but only the middle of a's view.
        let samples: Vec<DepthSample> = [(16.0, 16.0), (48.0, 48.0), (32.0, 32.0)]
            .into_iter()
            .map(|(u, v)| DepthSample {
                u,
                v,
                depth: 2.0,
                confidence: 1.0,
            })
            .collect();
        let forward = Vector3::new(0.0, 0.0, -1.0);
        let towards = predicted_overlap(&a, &a, &Rotation3::identity(), Some(&forward), &samples, ALL, None);
        assert!((0.2..0.3).contains(&towards), "{towards}");
        // The same step without samples counts the rotation only.
        assert!(predicted_overlap(&a, &a, &Rotation3::identity(), Some(&forward), &[], ALL, None) > 0.99);
    }

    /// A 64×64 view whose top half is a smooth sky-like gradient and bottom half a
    /// checkerboard of 2-px squares.
    fn sky_over_ground() -> image::RgbImage {
        image::RgbImage::from_fn(64, 64, |x, y| {
            if y < 32 {
                let v = 180 + (y / 8) as u8;
                image::Rgb([v - 40, v - 20, v])
            } else if (x / 2 + y / 2) % 2 == 0 {
                image::Rgb([40, 40, 40])
            } else {
                image::Rgb([200, 200, 200])
            }
        })
    }

    #[test]
    fn content_grids_count_textured_cells_and_not_a_smooth_sky() {
        let image = sky_over_ground();
        assert_eq!(ContentGrid::of_image(&image, 0.02).share(), 0.5);
        // No minimum: every cell, as without a grid.
        assert_eq!(ContentGrid::of_image(&image, 0.0), ContentGrid::everywhere());
        assert_eq!(ContentGrid::everywhere().share(), 1.0);
        // A plain image has none; a minimum above the checkerboard's contrast leaves none.
        let plain = image::RgbImage::from_pixel(64, 64, image::Rgb([90, 120, 30]));
        assert_eq!(ContentGrid::of_image(&plain, 0.001).share(), 0.0);
        assert_eq!(ContentGrid::of_image(&image, 0.5).share(), 0.0);
        // A steep but smooth ramp (a sky towards the horizon) is no content either: each 4-px
        // cell's luma spreads by 0.018 around its mean but not at all around its plane.
        let ramp = image::RgbImage::from_fn(64, 64, |x, _| image::Rgb([(x * 4) as u8; 3]));
        assert_eq!(ContentGrid::of_image(&ramp, 0.01).share(), 0.0);
        // Images smaller than the grid still give one answer per cell.
        let tiny = image::RgbImage::from_fn(8, 8, |x, _| image::Rgb([(x * 30) as u8, 0, 0]));
        assert_eq!(ContentGrid::of_image(&tiny, 0.5).share(), 0.0);
        assert_eq!(
            ContentGrid::of_image(&tiny, 0.0001).share(),
            0.0,
            "one pixel a cell has no spread"
        );
    }

    #[test]
    fn predicted_overlap_counts_only_the_cells_that_hold_content() {
        let a = ViewSpec::square(0.0, 0.0, 90.0, 64);
        let sky = ContentGrid::of_image(&sky_over_ground(), 0.02);
        let same = |content| predicted_overlap(&a, &a, &Rotation3::identity(), None, &[], content, None);
        assert!(same(ALL) > 0.99);
        // The same two views share only their ground: half of each view.
        assert!((same((&sky, &sky)) - 0.5).abs() < 1e-9);
        // The smaller of the two ways: b all content, a half sky.
        assert!((same((&sky, &EVERYWHERE)) - 0.5).abs() < 1e-9);
        // Looking 45° up, b sees a's sky half; a's ground lands below b's frame.
        let up = ViewSpec::square(0.0, 45.0, 90.0, 64);
        let looking_up = predicted_overlap(
            &a,
            &up,
            &relative_rotation(&a, &up),
            None,
            &[],
            (&sky, &EVERYWHERE),
            None,
        );
        let whole = predicted_overlap(&a, &up, &relative_rotation(&a, &up), None, &[], ALL, None);
        assert!(whole > 0.35 && looking_up < 0.05, "{whole} {looking_up}");
    }

    #[test]
    fn predicted_overlap_takes_each_pixel_s_depth_from_the_samples_near_it() {
        // A near wall (1 unit) fills the left half of a's view, far ones (100 units) the right,
        // and b stands 0.5 units to the right: the near half shifts a quarter of the view's
        // width (focal 32 px × 0.5 / 1), the far half hardly at all. One plane at the median
        // depth (the far side holds more samples) would predict the views wholly shared.
        let a = ViewSpec::square(0.0, 0.0, 90.0, 64);
        let sample = |u: f64, v: f64, depth: f64| DepthSample {
            u,
            v,
            depth,
            confidence: 1.0,
        };
        let mut samples: Vec<DepthSample> = [8.0, 24.0].into_iter().map(|u| sample(u, 32.0, 1.0)).collect();
        samples.extend([36.0, 44.0, 52.0, 60.0].into_iter().map(|u| sample(u, 32.0, 100.0)));
        let right = Vector3::new(-0.5, 0.0, 0.0);
        let shared = predicted_overlap(&a, &a, &Rotation3::identity(), Some(&right), &samples, ALL, None);
        // The near half's left half leaves b's view: three quarters of a's view stay in it.
        assert!((0.7..0.8).contains(&shared), "{shared}");
    }

    #[test]
    fn a_floor_brings_the_ground_near_where_no_sample_lies() {
        // A view looking 30° down, its only samples far off near the top, and b one unit
        // ahead of a. Without a floor every ray meets the far samples' depth and the step
        // hardly matters; with the floor one unit below, the ground at the bottom of a's view
        // is under b or behind it, and leaves b's view.
        let a = ViewSpec::square(0.0, -30.0, 90.0, 64);
        let far: Vec<DepthSample> = [8.0, 32.0, 56.0]
            .into_iter()
            .map(|u| DepthSample {
                u,
                v: 2.0,
                depth: 50.0,
                confidence: 1.0,
            })
            .collect();
        let ahead = -(a.camera_from_pano() * Vector3::z());
        let overlap = |floor| predicted_overlap(&a, &a, &Rotation3::identity(), Some(&ahead), &far, ALL, floor);
        let without = overlap(None);
        let floor = |height| Some(Floor { height, radius_px: 6.0 });
        let with_floor = overlap(floor(1.0));
        assert!(without > 0.85 && with_floor < without - 0.2, "{without} {with_floor}");
        // A floor far below is no nearer than the samples: the nearer of the two counts.
        assert!((overlap(floor(1e6)) - without).abs() < 1e-9);
        // A radius that reaches every ray leaves the samples' depth everywhere.
        let wide = Some(Floor {
            height: 1.0,
            radius_px: 100.0,
        });
        assert!((overlap(wide) - without).abs() < 1e-9);
    }

    #[test]
    fn retriangulated_samples_take_the_depth_the_new_pose_gives() {
        // b turned 10° and stepped aside. The coarse pose has the right rotation and direction
        // at twice the baseline, its depths twice the truth (the same matches); with the
        // baseline of 1 the samples come back at the true depths.
        let (a, b) = (
            ViewSpec::square(0.0, 0.0, 90.0, 64),
            ViewSpec::square(0.0, 0.0, 90.0, 64),
        );
        let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), 10f64.to_radians());
        let translation = Vector3::new(-0.6, 0.0, -0.8);
        let truth = [
            Vector3::new(-1.0, 0.5, 4.0),
            Vector3::new(0.8, -0.3, 6.0),
            Vector3::new(0.0, 0.2, 3.0),
        ];
        let samples = samples_of(&a, &truth, 1.0)
            .into_iter()
            .map(|s| DepthSample {
                depth: 2.0 * s.depth,
                ..s
            })
            .collect::<Vec<_>>();
        let again = retriangulated(
            &samples,
            (&a, &b),
            (&rotation, &(2.0 * translation)),
            (&rotation, &translation),
        );
        assert_eq!(again.len(), truth.len());
        for (s, p) in again.iter().zip(&truth) {
            assert!((s.depth - p.z).abs() < 1e-6, "{} against {}", s.depth, p.z);
        }
        // With the baseline reversed, a's and b's rays meet behind the cameras: dropped.
        let reversed = retriangulated(
            &samples,
            (&a, &b),
            (&rotation, &(2.0 * translation)),
            (&rotation, &-translation),
        );
        assert!(reversed.is_empty(), "{reversed:?}");
        // A pure rotation has no baseline to triangulate with.
        let none = retriangulated(
            &samples,
            (&a, &b),
            (&rotation, &(2.0 * translation)),
            (&rotation, &Vector3::zeros()),
        );
        assert!(none.is_empty(), "{none:?}");
    }

    #[test]
    fn chained_poses_compose_the_neighbours() {
        // Two steps, each turning 5° and moving 0.5 camera heights: the composed pose carries
        // a point as the two steps do, and the floor is one camera height in the composed
        // baseline's unit.
        let step = |deg: f64, t: Vector3<f64>| (Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians()), t);
        let steps = BTreeMap::from([
            (4, step(5.0, Vector3::new(0.0, 0.0, -0.5))),
            (5, step(5.0, Vector3::new(0.1, 0.0, -0.49))),
        ]);
        let pose = chained_pose(&steps, 3, 5).expect("both steps are known");
        let x = Vector3::new(1.0, -0.4, 3.0);
        let ((r4, t4), (r5, t5)) = (steps[&4], steps[&5]);
        let stepped = r5 * (r4 * x + t4) + t5;
        let length = (r5 * t4 + t5).norm();
        let composed = pose.rotation * x + pose.direction * length;
        assert!((stepped - composed).norm() < 1e-12);
        assert!((pose.direction.norm() - 1.0).abs() < 1e-12);
        assert!((pose.floor_height.unwrap() - 1.0 / length).abs() < 1e-12);
        assert!((pose.rotation.angle().to_degrees() - 10.0).abs() < 1e-9);
        // One step alone is that step; a missing step or an empty span gives nothing.
        assert!((chained_pose(&steps, 4, 5).unwrap().floor_height.unwrap() - 1.0 / t5.norm()).abs() < 1e-12);
        assert_eq!(chained_pose(&steps, 2, 5), None);
        assert_eq!(chained_pose(&steps, 5, 5), None);
        // Steps that return to the start have no baseline.
        let there_and_back = BTreeMap::from([
            (1, step(0.0, Vector3::new(0.0, 0.0, 1.0))),
            (2, step(0.0, Vector3::new(0.0, 0.0, -1.0))),
        ]);
        assert_eq!(chained_pose(&there_and_back, 0, 2), None);
    }

    #[test]
    fn ranking_again_keeps_the_called_first_and_tiers_by_the_new_overlap() {
        let c = |combination, predicted_to_overlap, matches| Candidate {
            combination,
            predicted_to_overlap,
            matches,
        };
        let mut candidates = vec![
            c((0, 0), true, 50.0),
            c((1, 1), true, 40.0),
            c((2, 2), false, 30.0),
            c((3, 3), false, 20.0),
            c((0, 1), false, 20.0),
        ];
        // The new pose says (1, 1) does not overlap and (2, 2), (3, 3), (0, 1) do; (3, 3) and
        // (0, 1) tie on matches, so the lower index goes first.
        let overlap = |combination| if combination == (1, 1) { 0.1 } else { 0.5 };
        rank_again(&mut candidates, (0, 0), overlap, 0.3);
        let order: Vec<_> = candidates.iter().map(|c| c.combination).collect();
        assert_eq!(order, vec![(0, 0), (2, 2), (0, 1), (3, 3), (1, 1)]);
        assert!(candidates[0].predicted_to_overlap && candidates[0].matches.is_infinite());
        assert!(!candidates[4].predicted_to_overlap);
        // The called candidate stays first even where the new pose says it does not overlap,
        // and the budget goes to it before any other frame pair's candidates.
        rank_again(&mut candidates, (1, 1), overlap, 0.3);
        assert_eq!(candidates[0].combination, (1, 1));
        let other = vec![c((0, 0), true, 1000.0)];
        assert_eq!(share_calls(&[other, candidates], 1, 8), vec![0, 1]);
    }

    fn candidate(predicted_to_overlap: bool, matches: f64) -> Candidate {
        Candidate {
            combination: (0, 0),
            predicted_to_overlap,
            matches,
        }
    }

    #[test]
    fn a_batch_spends_its_calls_on_the_sure_overlaps_first() {
        // A near frame pair with five predicted overlaps, a far one with one, and one with
        // only long shots: 3 frame pairs × 4 calls go to all six overlaps first, then to the
        // long shots with the most matches.
        let near: Vec<Candidate> = [40.0, 30.0, 25.0, 20.0, 12.0]
            .into_iter()
            .map(|m| candidate(true, m))
            .chain([candidate(false, 50.0)])
            .collect();
        let far = vec![candidate(true, 8.0), candidate(false, 9.0), candidate(false, 7.0)];
        let long_shots = vec![candidate(false, 30.0), candidate(false, 6.0)];
        let batch = [near, far, long_shots];
        assert_eq!(share_calls(&batch, 12, 8), vec![6, 3, 2]);
        assert_eq!(share_calls(&batch, 8, 8), vec![6, 1, 1]);
        assert_eq!(share_calls(&batch, 6, 8), vec![5, 1, 0]);
        // The cap per frame pair holds, and an empty budget calls nothing.
        assert_eq!(share_calls(&batch, 6, 3), vec![3, 2, 1]);
        assert_eq!(share_calls(&batch, 0, 8), vec![0, 0, 0]);
        // One frame pair alone takes the head of its own list.
        assert_eq!(share_calls(&batch[..1], 4, 8), vec![4]);
    }

    proptest! {
        #[test]
        fn wrap_stays_in_range(d in -2000.0f64..2000.0) {
            let w = wrap_deg(d);
            prop_assert!(w > -180.0 && w <= 180.0);
            prop_assert!(((d - w) / 360.0 - ((d - w) / 360.0).round()).abs() < 1e-9);
        }

        /// The bank never lets a run spend more than its share, and a frame pair never more
        /// than its cap, when batches of frame pairs share their calls.
        #[test]
        fn call_bank_spends_at_most_its_share(
            per in 1usize..8,
            most in 1usize..20,
            carry in 0usize..40,
            batches in proptest::collection::vec(proptest::collection::vec(0usize..20, 0..20), 0..60),
        ) {
            let mut bank = CallBank::new(per, most, carry);
            let (mut spent, mut frame_pairs) = (0, 0);
            for wants in &batches {
                let allowed = bank.open_batch(wants.len());
                let batch: Vec<Vec<Candidate>> = wants.iter().map(|&n| vec![candidate(true, 1.0); n]).collect();
                let taken = share_calls(&batch, allowed, bank.most_per_frame_pair());
                prop_assert!(taken.iter().all(|&calls| calls <= most.max(per)));
                let calls: usize = taken.iter().sum();
                bank.spend(calls);
                spent += calls;
                frame_pairs += wants.len();
                prop_assert!(spent <= per * frame_pairs);
            }
        }

        /// Sharing a batch's calls never spends more than the budget or a frame pair's cap,
        /// and never passes over a candidate for a worse one while its frame pair had room.
        #[test]
        fn shared_calls_go_best_first_within_the_budget(
            lists in proptest::collection::vec(
                proptest::collection::vec((any::<bool>(), 0u32..50), 0..17), 0..20),
            budget in 0usize..120,
            most in 1usize..17,
        ) {
            let batch: Vec<Vec<Candidate>> = lists
                .iter()
                .map(|l| {
                    let mut c: Vec<Candidate> = l.iter().map(|&(p, m)| candidate(p, m as f64)).collect();
                    c.sort_by(|a, b| (b.predicted_to_overlap, b.matches).partial_cmp(&(a.predicted_to_overlap, a.matches)).unwrap());
                    c
                })
                .collect();
            let taken = share_calls(&batch, budget, most);
            prop_assert!(taken.iter().sum::<usize>() <= budget);
            for (k, list) in batch.iter().enumerate() {
                prop_assert!(taken[k] <= most.min(list.len()));
            }
            let spent: usize = taken.iter().sum();
            let open: usize = batch.iter().map(|l| l.len().min(most)).sum();
            prop_assert_eq!(spent, budget.min(open), "a call left unspent while candidates waited");
            // A candidate left out while its frame pair had room beats no candidate taken.
            for (k, list) in batch.iter().enumerate() {
                let Some(left_out) = list.get(taken[k]) else { continue };
                if taken[k] >= most { continue; }
                for (m, other) in batch.iter().enumerate() {
                    if taken[m] > 0 {
                        prop_assert!(!left_out.before(&other[taken[m] - 1]));
                    }
                }
            }
        }

        /// Shifting a panorama's columns by k is a heading change of k columns' worth.
        #[test]
        fn relative_heading_finds_a_column_shift(shift in 0usize..360, seed in 0u64..1000) {
            let (w, h) = (360, 60);
            let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut next = || { state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); (state >> 56) as u8 };
            let column: Vec<u8> = (0..w).map(|_| next()).collect();
            let pano_a: Vec<u8> = (0..h).flat_map(|_| (0..w).flat_map(|x| [column[x]; 3])).collect();
            let pano_b: Vec<u8> = (0..h).flat_map(|_| (0..w).flat_map(|x| [column[(x + shift) % w]; 3])).collect();
            let (sa, sb) = (column_signature(&pano_a, w, h, 360, 30.0), column_signature(&pano_b, w, h, 360, 30.0));
            let (heading, peak) = relative_heading(&sa, &sb);
            prop_assert!(wrap_deg(heading - shift as f64).abs() < 0.6, "heading {} for shift {}", heading, shift);
            prop_assert!(peak > 0.99);
        }
    }

    #[test]
    fn turning_towards_the_first_view_undoes_the_relative_rotation() {
        let a = ViewSpec::square(0.0, 0.0, 90.0, 64);
        for (yaw, pitch) in [(30.0, 0.0), (-50.0, 10.0), (20.0, -15.0)] {
            let b = ViewSpec::square(yaw, pitch, 90.0, 64);
            let (new_yaw, new_pitch) = turn_towards(&b, &relative_rotation(&a, &b));
            let turned = rotation_from_yaw_pitch_roll(new_yaw, new_pitch, 0.0);
            // b turned this way looks along a's optical axis.
            let axis = turned * Vector3::z();
            let a_axis = a.pano_from_camera() * Vector3::z();
            assert!((axis - a_axis).norm() < 1e-9, "{yaw} {pitch}: {new_yaw} {new_pitch}");
        }
    }

    /// Depth samples in view a (camera at the origin) of panorama-frame points.
    fn samples_of(a: &ViewSpec, points: &[Vector3<f64>], confidence: f64) -> Vec<DepthSample> {
        points
            .iter()
            .map(|p| {
                let in_a = a.camera_from_pano() * p;
                let (u, v) = a.intrinsics().project(&in_a).expect("in front of a");
                DepthSample {
                    u,
                    v,
                    depth: in_a.z,
                    confidence,
                }
            })
            .collect()
    }

    #[test]
    fn turning_towards_shared_content_faces_it_from_each_camera() {
        // Level panoramas, aligned; b's camera 2 m right of a's. The content both see sits
        // around (1, 0, 4): 14° right of a, 14° left of b. Points a sees at 63° right, which
        // b (facing −10°, 90° wide) cannot see, must not pull either view.
        let (a, b) = (
            ViewSpec::square(20.0, 0.0, 90.0, 256),
            ViewSpec::square(-10.0, 0.0, 90.0, 256),
        );
        let b_centre = Vector3::new(2.0, 0.0, 0.0);
        let rotation = b.camera_from_pano() * a.pano_from_camera();
        let translation = -(b.camera_from_pano() * b_centre);
        let shared: Vec<Vector3<f64>> = (0..9)
            .map(|k| Vector3::new(1.0 + 0.05 * (k % 3) as f64 - 0.05, 0.05 * (k / 3) as f64 - 0.05, 4.0))
            .collect();
        let a_only: Vec<Vector3<f64>> = (0..9).map(|k| Vector3::new(4.0, 0.1 * k as f64, 2.0)).collect();
        let mut samples = samples_of(&a, &shared, 1.0);
        samples.extend(samples_of(&a, &a_only, 5.0));
        let ((yaw_a, pitch_a), (yaw_b, pitch_b)) =
            turn_towards_shared(&a, &b, &rotation, &translation, &samples).expect("nine shared samples");
        let bearing = 1.0f64.atan2(4.0).to_degrees();
        assert!((yaw_a - bearing).abs() < 0.5, "a's yaw {yaw_a}");
        assert!((yaw_b + bearing).abs() < 0.5, "b's yaw {yaw_b}");
        assert!(
            pitch_a.abs() < 0.5 && pitch_b.abs() < 0.5,
            "pitches {pitch_a} {pitch_b}"
        );
        // Too few shared samples: no direction to trust.
        let few = samples_of(&a, &shared[..MIN_SHARED_SAMPLES - 1], 1.0);
        assert_eq!(turn_towards_shared(&a, &b, &rotation, &translation, &few), None);
    }

    #[test]
    fn propagation_prefers_pairs_with_shared_neighbours() {
        // 0–5, 5–10 and 0–6, 6–10: (0, 10) shares two neighbours; (5, 6) is inside the window.
        let edges: BTreeSet<(usize, usize)> = [(0, 5), (5, 10), (0, 6), (6, 10), (10, 30), (5, 30)]
            .into_iter()
            .collect();
        let candidates = propagation_candidates(&edges, &BTreeSet::new(), 8);
        assert_eq!(candidates[0], (0, 10));
        assert!(candidates.contains(&(0, 30)) && candidates.contains(&(6, 30)));
        assert!(!candidates.contains(&(5, 6)), "inside the window");
        let tried: BTreeSet<(usize, usize)> = [(0, 10)].into_iter().collect();
        assert_ne!(propagation_candidates(&edges, &tried, 8)[0], (0, 10));
    }
}
