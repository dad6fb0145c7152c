//! Metric baselines averaged over the whole frame graph.
//!
//! Each frame pair's camera-height scale is fitted on its own, and the fits' errors are
//! independent: most are within a few per cent, but a floor seen from far apart can be fitted
//! tens of per cent long (on the synthetic street, frames 0–3 68%, 2–4 83%). The frame graph
//! holds the same baselines many times over: frames 0–3 are also 0–1, 1–2 and 2–3 end to end.
//! [`averaged_scales`] places every frame in one frame by all the fitted poses at once, and
//! reads each frame pair's baseline back from the positions:
//!
//! 1. **Rotations.** Each frame's panorama orientation `W` (`x_world = W·x_pano`), from a
//!    maximum spanning forest of the poses (by weight), then refined by robust chordal
//!    averaging: a pose `x_b = R·x_a + t` says `W_a = W_b·R`, and a pose far from the others'
//!    consensus weighs less. A pose whose rotation stays more than `max_rotation_deg` from the
//!    averaged ones is inconsistent: it places nothing and is given nothing.
//! 2. **Positions.** `c_a − c_b = W_b·t` for every fitted pose: linear least squares over the
//!    frames' centres, each fitted translation weighted by its expected error (a share of its
//!    length along it, by where its scale came from, and `direction_error_deg` across it),
//!    with Huber reweighting so that a fit far from the others' consensus counts less. First,
//!    a fit whose length is more than `max_length_residual` expected errors from what the
//!    other fits alone say of it (its leave-one-out residual on plain least squares) is left
//!    out, and the rest solved again (never the last fit that links a frame): in a short
//!    cycle, Huber's rule alone lets one fit far off drag the others with it. Each round
//!    leaves out every such fit that is the worst of those touching its frames, so that the
//!    rounds do not grow with the video. A fit left out is given the solved baseline, as any
//!    unfitted pose is. The normal equations are sparse (frames link only to the frames of
//!    their window) and solved by a sparse Cholesky factorisation, so memory grows with the
//!    poses, not with the square of the frames; the residuals' covariances are the inverse's
//!    entries on the factor's pattern (Takahashi's recurrence), so each round costs about
//!    one more factorisation.
//! 3. **Frames outside the component.** A frame that no fitted pose links to a larger
//!    component (on the synthetic loops a floor fit is rare: frames 3 and 4 of loop:5 had
//!    none, and those of loop:7 were fitted only to each other) is placed from the directions
//!    alone: the consistent poses between it and the component's placed frames are rays from
//!    those frames' centres, and their nearest point (weighted least squares on the rays'
//!    perpendicular distances) is its centre. Components are taken largest first, and a pose
//!    is given the baseline of the first that places both its frames (a fit among the placed
//!    frames is then checked against the larger component, not kept). It needs
//!    `min_placing_rays` rays that agree within `max_direction_deg` (the worst is dropped
//!    until they do) and spread over at least `min_ray_spread_deg`, so that rays nearly
//!    parallel along a straight walk place nothing.
//!    The component's centres are fixed by then, so directions cannot shrink it (a first
//!    prototype that put direction-only poses into the solve of step 2 collapsed the loop:
//!    there, nothing stops all centres drawing together).
//! 4. **Baselines.** Every consistent pose whose two frames the fitted poses connect (a
//!    *metric component*, with the frames it placed) takes the length of `c_a − c_b` along its
//!    own direction, where that direction is within `max_direction_deg` of `c_a − c_b`. Poses
//!    between components, or in none, get nothing: no metric path fixes their length.

use crate::consensus::angle_between;
use crate::scale::{FramePose, ScaleSource};
use nalgebra::{DMatrix, Matrix3, Rotation3, Vector3};
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// The error model of the fitted poses and the agreement a pose needs to be given a baseline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AveragingSettings {
    /// A baseline fitted by the camera-height prior: its expected relative error along its
    /// direction.
    pub camera_height_length_error: f64,
    /// A baseline fitted to a depth model's metric depth: its expected relative error (a good
    /// depth model is far tighter than a floor fit; with the synthetic depth oracle, 8% here
    /// doubled the median error that 1% brought down).
    pub depth_model_length_error: f64,
    /// A fitted translation's expected direction error, degrees.
    pub direction_error_deg: f64,
    /// Between a pose's rotation and the averaged rotations, degrees.
    pub max_rotation_deg: f64,
    /// Between a pose's translation direction and the averaged positions, degrees.
    pub max_direction_deg: f64,
    /// A fitted baseline further than this many expected errors (along it) from what the
    /// other fits alone say of it is left out of the positions (in each round, every one that
    /// is the worst of those touching its frames), and the rest solved again; 0 keeps every
    /// fit (Huber reweighting alone).
    pub max_length_residual: f64,
    /// Fewest agreeing rays that place a frame no fitted pose links to a larger component;
    /// 0 places none.
    pub min_placing_rays: usize,
    /// Least spread of those rays, degrees: two rays this far apart, or more rays spread at
    /// least as widely.
    pub min_ray_spread_deg: f64,
}

impl Default for AveragingSettings {
    fn default() -> Self {
        Self {
            camera_height_length_error: 0.08,
            depth_model_length_error: 0.01,
            direction_error_deg: 1.0,
            max_rotation_deg: 3.0,
            max_direction_deg: 10.0,
            max_length_residual: 3.0,
            min_placing_rays: 3,
            min_ray_spread_deg: 10.0,
        }
    }
}

/// A frame pair's baseline from the averaged positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AveragedScale {
    /// Multiplies the pose's own translation to give metres (near 1 for a fit the graph bears
    /// out).
    pub sigma: f64,
    /// The camera-height prior if any fitted pose of the component used it, else the depth model.
    pub source: ScaleSource,
}

/// Robust chordal averaging: iterations, and the residual at which a pose's weight halves.
const ROTATION_ITERATIONS: usize = 30;
const ROTATION_ROBUST_DEG: f64 = 2.0;
/// Huber reweighting of the positions: iterations, and the normalised residual beyond which a
/// fitted pose's weight falls.
const POSITION_ITERATIONS: usize = 10;
const HUBER: f64 = 1.0;
/// Each placed frame's centre.
type Centres = BTreeMap<usize, Vector3<f64>>;
/// A fitted pose in a component's solve: its two frames (local indices), its world vector
/// `c_a − c_b` and its information matrix.
type Fit = (usize, usize, Vector3<f64>, Matrix3<f64>);
/// A ray towards a frame to be placed: a placed frame's centre and a unit direction.
type Ray = (Vector3<f64>, Vector3<f64>);
/// Placing a frame from rays: rounds of reweighting by the distance along each ray.
const RAY_ITERATIONS: usize = 4;

/// For every pose, its baseline from the whole graph of fitted poses ([module docs](self));
/// `None` where no metric component holds both its frames, where its rotation or direction
/// disagrees with the averaged ones, or where its translation has no length. `weights` (one
/// per pose, positive: its view pairs' total μ, say) rank the poses for the rotations' first
/// spanning forest and weigh them in their averaging.
pub fn averaged_scales(
    poses: &[FramePose],
    weights: &[f64],
    settings: &AveragingSettings,
) -> Vec<Option<AveragedScale>> {
    averaged_graph(poses, weights, settings).scales
}

/// What [`averaged_graph`] found: each pose's baseline, and what it did to find them.
#[derive(Debug, Clone, PartialEq)]
pub struct AveragedGraph {
    /// One per pose, as [`averaged_scales`] returns them.
    pub scales: Vec<Option<AveragedScale>>,
    /// The fitted poses (indices) left out of the positions for a length far off the others'.
    pub fits_left_out: Vec<usize>,
    /// Frames that no fit linked to their metric component, placed by their directions.
    pub frames_placed: usize,
}

/// [`averaged_scales`], with what the averaging left out and placed, for a run's summary.
pub fn averaged_graph(poses: &[FramePose], weights: &[f64], settings: &AveragingSettings) -> AveragedGraph {
    assert_eq!(poses.len(), weights.len(), "one weight per pose");
    let frames: Vec<usize> = {
        let mut f: Vec<usize> = poses.iter().flat_map(|p| [p.frames.0, p.frames.1]).collect();
        f.sort_unstable();
        f.dedup();
        f
    };
    let index: BTreeMap<usize, usize> = frames.iter().enumerate().map(|(i, &f)| (f, i)).collect();
    let edges: Vec<(usize, usize)> = poses.iter().map(|p| (index[&p.frames.0], index[&p.frames.1])).collect();
    let max_rotation = settings.max_rotation_deg.to_radians();
    let world = averaged_rotations(frames.len(), &edges, poses, weights, max_rotation);
    let consistent: Vec<bool> = poses
        .iter()
        .zip(&edges)
        .map(|(p, &edge)| rotation_residual(&world, edge, p) <= max_rotation)
        .collect();
    let fitted = |k: usize| consistent[k] && poses[k].metric.is_some() && poses[k].translation_length().is_some();
    // Metric components: frames the consistent fitted poses connect.
    let mut components = UnionFind::new(frames.len());
    for (k, &(a, b)) in edges.iter().enumerate() {
        if fitted(k) {
            components.union(a, b);
        }
    }
    let component: Vec<usize> = (0..frames.len()).map(|f| components.find(f)).collect();
    let mut component_frames: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (f, &root) in component.iter().enumerate() {
        component_frames.entry(root).or_default().push(f);
    }
    // Each component's poses: both frames in it and the rotation consistent.
    let mut component_poses: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (k, &(a, b)) in edges.iter().enumerate() {
        if consistent[k] && component[a] == component[b] {
            component_poses.entry(component[a]).or_default().push(k);
        }
    }
    let min_cos = settings.max_direction_deg.to_radians().cos();
    let component_size: Vec<usize> = component.iter().map(|root| component_frames[root].len()).collect();
    let mut out = vec![None; poses.len()];
    let (mut fits_left_out, mut placed_frames) = (Vec::new(), BTreeSet::<usize>::new());
    // The largest components first: a frame they place is theirs (see step 3).
    let mut order: Vec<(&usize, &Vec<usize>)> = component_poses.iter().collect();
    order.sort_by_key(|&(root, _)| (std::cmp::Reverse(component_frames[root].len()), *root));
    for (root, members) in order {
        let fitted_poses: Vec<usize> = members.iter().copied().filter(|&k| fitted(k)).collect();
        if fitted_poses.is_empty() {
            continue;
        }
        let nodes = &component_frames[root];
        let Some((mut centres, left_out)) = averaged_positions(nodes, &edges, poses, &world, &fitted_poses, settings)
        else {
            continue;
        };
        fits_left_out.extend(left_out);
        let placed = place_unfitted_frames(
            &mut centres,
            &component_size,
            &edges,
            poses,
            &world,
            &consistent,
            settings,
        );
        placed_frames.extend(centres.keys().filter(|f| component[**f] != *root));
        let camera_height = fitted_poses
            .iter()
            .any(|&k| poses[k].metric == Some(ScaleSource::CameraHeight));
        let source = if camera_height {
            ScaleSource::CameraHeight
        } else {
            ScaleSource::DepthModel
        };
        for &k in members.iter().chain(&placed) {
            if out[k].is_some() {
                continue;
            }
            let p = &poses[k];
            let (a, b) = edges[k];
            let Some(own_length) = p.translation_length() else {
                continue;
            };
            let direction = world[b] * (p.translation / own_length);
            let between = centres[&a] - centres[&b];
            let along = between.dot(&direction);
            if along > 0.0 && along >= min_cos * between.norm() {
                out[k] = Some(AveragedScale {
                    sigma: along / own_length,
                    source,
                });
            }
        }
    }
    AveragedGraph {
        scales: out,
        fits_left_out,
        frames_placed: placed_frames.len(),
    }
}

/// Step 3 of the [module docs](self): places each frame of a smaller component (one that no
/// fitted pose touches is a component of its own; `component_size` is per frame) from its
/// consistent poses to `centres`' frames, and adds it to `centres`. Returns the poses this
/// adds to the component: those between a placed frame and a frame of `centres` (placed too,
/// or there before).
fn place_unfitted_frames(
    centres: &mut Centres,
    component_size: &[usize],
    edges: &[(usize, usize)],
    poses: &[FramePose],
    world: &[Rotation3<f64>],
    consistent: &[bool],
    settings: &AveragingSettings,
) -> Vec<usize> {
    if settings.min_placing_rays == 0 {
        return Vec::new();
    }
    // A frame of a smaller component (fitted to none, or only among a few frames of its own).
    let size = centres.len();
    let unfitted = |f: usize| !centres.contains_key(&f) && component_size[f] < size;
    // Per unfitted frame, its rays.
    let mut rays: BTreeMap<usize, Vec<Ray>> = BTreeMap::new();
    for (k, &(a, b)) in edges.iter().enumerate() {
        let Some(length) = poses[k].translation_length().filter(|_| consistent[k]) else {
            continue;
        };
        // c_a − c_b runs along W_b·t.
        let along = world[b] * (poses[k].translation / length);
        if let Some(&origin) = centres.get(&b)
            && unfitted(a)
        {
            rays.entry(a).or_default().push((origin, along));
        } else if let Some(&origin) = centres.get(&a)
            && unfitted(b)
        {
            rays.entry(b).or_default().push((origin, -along));
        }
    }
    let mut placed_frames = Vec::new();
    for (frame, frame_rays) in rays {
        if let Some(centre) = nearest_point_of_rays(&frame_rays, settings) {
            placed_frames.push((frame, centre));
        }
    }
    for &(frame, centre) in &placed_frames {
        centres.insert(frame, centre);
    }
    let placed: BTreeSet<usize> = placed_frames.iter().map(|&(f, _)| f).collect();
    edges
        .iter()
        .enumerate()
        .filter(|&(k, &(a, b))| {
            consistent[k]
                && (placed.contains(&a) || placed.contains(&b))
                && centres.contains_key(&a)
                && centres.contains_key(&b)
        })
        .map(|(k, _)| k)
        .collect()
}

/// The point nearest the rays `(origin, unit direction)`, by least squares on its
/// perpendicular distances, each weighted by the inverse square of its distance along the
/// ray (a direction's error moves a far point further); the ray furthest off is dropped while
/// any is more than `max_direction_deg` off. `None` with fewer than `min_placing_rays` left or
/// rays spread too little (the normal matrix's smallest eigenvalue, per unit weight, is
/// `(1 − cos θ) / 2` for two rays θ apart).
fn nearest_point_of_rays(rays: &[Ray], settings: &AveragingSettings) -> Option<Vector3<f64>> {
    let min_cos = settings.max_direction_deg.to_radians().cos();
    let least_spread = (1.0 - settings.min_ray_spread_deg.to_radians().cos()) / 2.0;
    let mut active: Vec<Ray> = rays.to_vec();
    while active.len() >= settings.min_placing_rays.max(2) {
        let mut point: Option<Vector3<f64>> = None;
        for _ in 0..RAY_ITERATIONS {
            let (mut normal, mut rhs, mut total) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros(), 0.0);
            for (origin, direction) in &active {
                let w = point.map_or(1.0, |x| 1.0 / (x - origin).norm_squared().max(1e-6));
                let across = Matrix3::identity() - direction * direction.transpose();
                normal += across * w;
                rhs += across * origin * w;
                total += w;
            }
            let smallest = normal.symmetric_eigenvalues().min();
            if smallest < least_spread * total {
                return None;
            }
            point = Some(normal.cholesky()?.solve(&rhs));
        }
        let x = point?;
        let cosines: Vec<f64> = active
            .iter()
            .map(|(origin, direction)| {
                let to = x - origin;
                let length = to.norm();
                if length > 0.0 { to.dot(direction) / length } else { -1.0 }
            })
            .collect();
        let (worst, &cos) = cosines.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
        if cos >= min_cos {
            return Some(x);
        }
        active.remove(worst);
    }
    None
}

/// Each frame's `W` (`x_world = W·x_pano`): a maximum spanning forest by weight (each tree's
/// first frame at the identity), then robust chordal averaging, every frame at once; in the
/// second half of the iterations, a pose more than `max_rotation` (radians) off weighs nothing.
fn averaged_rotations(
    frame_count: usize,
    edges: &[(usize, usize)],
    poses: &[FramePose],
    weights: &[f64],
    max_rotation: f64,
) -> Vec<Rotation3<f64>> {
    let mut order: Vec<usize> = (0..poses.len()).collect();
    order.sort_by(|&x, &y| weights[y].total_cmp(&weights[x]).then(edges[x].cmp(&edges[y])));
    let mut forest = UnionFind::new(frame_count);
    let mut tree: Vec<Vec<(usize, usize)>> = vec![Vec::new(); frame_count];
    for k in order {
        let (a, b) = edges[k];
        if forest.union(a, b) {
            tree[a].push((k, b));
            tree[b].push((k, a));
        }
    }
    let mut world: Vec<Option<Rotation3<f64>>> = vec![None; frame_count];
    for root in 0..frame_count {
        if world[root].is_some() {
            continue;
        }
        world[root] = Some(Rotation3::identity());
        let mut stack = vec![root];
        while let Some(f) = stack.pop() {
            let here = world[f].expect("visited frames are placed");
            for &(k, other) in &tree[f] {
                if world[other].is_none() {
                    world[other] = Some(neighbour_estimate(&here, f, &poses[k], edges[k].0));
                    stack.push(other);
                }
            }
        }
    }
    let mut world: Vec<Rotation3<f64>> = world
        .into_iter()
        .map(|w| w.expect("every frame is in a tree"))
        .collect();
    let robust = ROTATION_ROBUST_DEG.to_radians();
    for iteration in 0..ROTATION_ITERATIONS {
        let mut sums = vec![Matrix3::<f64>::zeros(); frame_count];
        for (k, p) in poses.iter().enumerate() {
            let (a, b) = edges[k];
            let residual = rotation_residual(&world, (a, b), p);
            if iteration >= ROTATION_ITERATIONS / 2 && residual > max_rotation {
                continue;
            }
            let w = weights[k] / (1.0 + (residual / robust).powi(2));
            sums[a] += neighbour_estimate(&world[b], b, p, a).matrix() * w;
            sums[b] += neighbour_estimate(&world[a], a, p, a).matrix() * w;
        }
        world = sums
            .iter()
            .zip(&world)
            .map(|(sum, old)| nearest_rotation(sum).unwrap_or(*old))
            .collect();
    }
    world
}

/// How far a pose's rotation is from what the frames' `W` say of it (`W_bᵀ·W_a`), radians.
fn rotation_residual(world: &[Rotation3<f64>], (a, b): (usize, usize), pose: &FramePose) -> f64 {
    angle_between(&(world[b].inverse() * world[a]), &pose.rotation)
}

/// What pose `x_b = R·x_a + t` between frames a and b says of the other frame's `W`, given
/// frame `from`'s (a or b): `W_a = W_b·R`, `W_b = W_a·Rᵀ`.
fn neighbour_estimate(from_world: &Rotation3<f64>, from: usize, pose: &FramePose, a: usize) -> Rotation3<f64> {
    if from == a {
        from_world * pose.rotation.inverse()
    } else {
        from_world * pose.rotation
    }
}

/// The rotation nearest a sum of rotations (the chordal mean), by SVD; `None` for a zero sum.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    if m.norm() < 1e-12 {
        return None;
    }
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u = u;
        u.column_mut(2).neg_mut();
        r = u * v_t;
    }
    Some(Rotation3::from_matrix_unchecked(r))
}

/// The centres of one metric component's frames (`nodes`, indices), by Huber-reweighted
/// least squares over its fitted poses, those far off left out (step 2 of the
/// [module docs](self)); the first frame's centre is held near the origin (only differences
/// are read). `None` if a factorisation fails.
fn averaged_positions(
    nodes: &[usize],
    edges: &[(usize, usize)],
    poses: &[FramePose],
    world: &[Rotation3<f64>],
    fitted_poses: &[usize],
    settings: &AveragingSettings,
) -> Option<(Centres, Vec<usize>)> {
    let local: BTreeMap<usize, usize> = nodes.iter().enumerate().map(|(i, &f)| (f, i)).collect();
    let size = 3 * nodes.len();
    // Each fitted pose: its world vector c_a − c_b and its information matrix (without the
    // Huber weight).
    let measurements: Vec<Fit> = fitted_poses
        .iter()
        .map(|&k| {
            let (a, b) = edges[k];
            let v = world[b] * poses[k].translation;
            let s = v.norm();
            let u = v / s;
            let along = u * u.transpose();
            let info = along / (length_error(&poses[k], settings) * s).powi(2)
                + (Matrix3::identity() - along) / (settings.direction_error_deg.to_radians() * s).powi(2);
            (local[&a], local[&b], v, info)
        })
        .collect();
    // Fits left out: a fit whose length stays far from the others' consensus is dropped (of
    // those touching a frame, the worst first), and the rest solved again (Huber alone still
    // lets one bad fit in a short cycle drag its neighbours: on loop:11, a floor fitted 71%
    // short pulled a good fit 57%).
    let mut left_out = vec![false; measurements.len()];
    // Per node, its fits: (fit, the other node).
    let mut links: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nodes.len()];
    for (m, &(a, b, _, _)) in measurements.iter().enumerate() {
        links[a].push((m, b));
        links[b].push((m, a));
    }
    loop {
        // With nothing to leave out, no fit needs its leave-one-out residual.
        if settings.max_length_residual <= 0.0 {
            break;
        }
        // Plain least squares decides (Huber's weights would let the fit far off discount the
        // good ones that contradict it); Huber's reweighting solves the fits left in.
        let (centres, factor, weights) = huber_solve(size, &measurements, &left_out, 1)?;
        // Each fit against what the others alone say of its baseline (its leave-one-out
        // residual, from the solve's covariance): the residual to the solve itself would let a
        // fit too short, and so claiming to be precise, outweigh the longer ones it contradicts.
        // The covariances come from the inverse's entries on the factor's pattern, all at once
        // (one solve per fit made the check quadratic in the frames).
        let inverse = SelectedInverse::of(factor.l());
        let length_residual = |m: usize| {
            let (a, b, v, info) = measurements[m];
            let covariance = inverse
                .as_ref()
                .and_then(|z| z.difference_covariance(a, b))
                .unwrap_or_else(|| solved_difference_covariance(&factor, size, a, b));
            let (Some(solved_information), Some(own_covariance)) = (covariance.try_inverse(), info.try_inverse())
            else {
                return 0.0;
            };
            // What the other fits know of c_a − c_b; none (a bridge): nothing checks this fit.
            let others = solved_information - info * weights[m];
            let Some(others_covariance) = others.cholesky().map(|c| c.inverse()) else {
                return 0.0;
            };
            let solved = centre_of(&centres, a) - centre_of(&centres, b);
            let others_say = others_covariance * (solved_information * solved - info * weights[m] * v);
            let u = v / v.norm();
            let spread = u.dot(&((others_covariance + own_covariance) * u)).max(1e-300).sqrt();
            u.dot(&(others_say - v)).abs() / spread
        };
        let mut worst: Vec<(f64, usize)> = (0..measurements.len())
            .filter(|&m| !left_out[m])
            .map(|m| (length_residual(m), m))
            .filter(|&(r, _)| r > settings.max_length_residual)
            .collect();
        worst.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        // Every fit that is the worst of those far off touching its frames goes in this round:
        // a fit far off drags the frames it links and their neighbours' residuals with them,
        // not fits elsewhere, so one round for each fit left out (quadratic in the frames)
        // judged no better. A fit sharing a frame with a worse one waits for the next round,
        // since the worse one may be what drags it. Never the last link between its frames:
        // it would leave the component's centres unfixed (and such a fit claims nothing).
        let mut claimed = vec![false; nodes.len()];
        let mut dropped_any = false;
        for (_, m) in worst {
            let (a, b, _, _) = measurements[m];
            if !claimed[a] && !claimed[b] {
                if !linked_without(&links, &left_out, m, a, b) {
                    continue;
                }
                left_out[m] = true;
                dropped_any = true;
            }
            claimed[a] = true;
            claimed[b] = true;
        }
        if !dropped_any {
            break;
        }
    }
    let (centres, _, _) = huber_solve(size, &measurements, &left_out, POSITION_ITERATIONS)?;
    let solved = nodes
        .iter()
        .enumerate()
        .map(|(i, &f)| (f, centre_of(&centres, i)))
        .collect();
    let dropped = (0..fitted_poses.len())
        .filter(|&m| left_out[m])
        .map(|m| fitted_poses[m]);
    Some((solved, dropped.collect()))
}

/// The stacked centres of one component by Huber-reweighted least squares over its fitted
/// poses `(a, b, c_a − c_b, information)`, those `left_out` aside, in `iterations` rounds
/// (1: plain least squares), with the last round's factorised normal matrix and weights; the
/// first centre is held near the origin.
/// `None` if a factorisation fails.
fn huber_solve(
    size: usize,
    measurements: &[Fit],
    left_out: &[bool],
    iterations: usize,
) -> Option<(DMatrix<f64>, CscCholesky<f64>, Vec<f64>)> {
    let mut huber: Vec<f64> = left_out.iter().map(|&out| if out { 0.0 } else { 1.0 }).collect();
    let mut solved = None;
    let active = left_out.iter().filter(|&&out| !out).count();
    for _ in 0..iterations {
        let mut normal = CooMatrix::new(size, size);
        let mut rhs = DMatrix::<f64>::zeros(size, 1);
        let mut anchor = 0.0;
        for (&(a, b, v, info), &w) in measurements.iter().zip(&huber) {
            if w == 0.0 {
                continue;
            }
            let m = info * w;
            for (i, si) in [(a, 1.0), (b, -1.0)] {
                for (j, sj) in [(a, 1.0), (b, -1.0)] {
                    normal.push_matrix(3 * i, 3 * j, &(m * (si * sj)));
                }
                let g = m * v * si;
                for r in 0..3 {
                    rhs[(3 * i + r, 0)] += g[r];
                }
            }
            anchor += m.trace();
        }
        // The gauge: the first centre near the origin, as stiff as an average pose.
        let anchor = anchor / (3.0 * active.max(1) as f64);
        normal.push_matrix(0, 0, &(Matrix3::<f64>::identity() * anchor.max(1e-9)));
        let factor = CscCholesky::factor(&CscMatrix::from(&normal)).ok()?;
        let centres = factor.solve(&rhs);
        let used = huber.clone();
        for ((&(a, b, v, info), w), &out) in measurements.iter().zip(huber.iter_mut()).zip(left_out) {
            if out {
                continue;
            }
            let r = centre_of(&centres, a) - centre_of(&centres, b) - v;
            let normalised = r.dot(&(info * r)).max(0.0).sqrt();
            *w = if normalised <= HUBER { 1.0 } else { HUBER / normalised };
        }
        solved = Some((centres, factor, used));
    }
    solved
}

/// Whether nodes `a` and `b` stay linked by the fits not `left_out` without fit `skip`: a
/// search from `a` that stops on reaching `b` (within a window's few hops, nearly always).
fn linked_without(links: &[Vec<(usize, usize)>], left_out: &[bool], skip: usize, a: usize, b: usize) -> bool {
    let mut seen = BTreeSet::from([a]);
    let mut frontier = vec![a];
    while let Some(node) = frontier.pop() {
        for &(m, other) in &links[node] {
            if m == skip || left_out[m] || !seen.insert(other) {
                continue;
            }
            if other == b {
                return true;
            }
            frontier.push(other);
        }
    }
    false
}

/// The covariance of `c_a − c_b` (nodes `a`, `b`) by solving for it: the slow way, should
/// the inverse's entries be missing from the factor's pattern.
fn solved_difference_covariance(factor: &CscCholesky<f64>, size: usize, a: usize, b: usize) -> Matrix3<f64> {
    let mut selector = DMatrix::<f64>::zeros(size, 3);
    for r in 0..3 {
        selector[(3 * a + r, r)] = 1.0;
        selector[(3 * b + r, r)] = -1.0;
    }
    let x = factor.solve(&selector);
    Matrix3::from_fn(|r, c| x[(3 * a + r, c)] - x[(3 * b + r, c)])
}

/// The entries of `P⁻¹` on the pattern of `P`'s Cholesky factor `L` (`P = L·Lᵀ`), by
/// Takahashi's recurrence: `Z_ij = δ_ij / L_jj² − Σ_k (L_kj / L_jj)·Z_ki` over the rows
/// `k > j` of column `j`, from the last column back. The pattern is closed under it (the rows
/// of a column are a clique of the factor's graph), so no entry outside it is needed, and the
/// work is the factorisation's, not one solve per entry.
struct SelectedInverse<'a> {
    /// The factor, whose pattern the values follow.
    factor: &'a CscMatrix<f64>,
    /// The lower triangle of `P⁻¹`, on the factor's pattern.
    values: Vec<f64>,
}

impl<'a> SelectedInverse<'a> {
    /// `None` if the factor is not lower triangular with its diagonal first in each column.
    fn of(factor: &'a CscMatrix<f64>) -> Option<Self> {
        let (offsets, rows, l) = (factor.col_offsets(), factor.row_indices(), factor.values());
        let mut inverse = Self {
            factor,
            values: vec![0.0; l.len()],
        };
        for j in (0..factor.ncols()).rev() {
            let (start, end) = (offsets[j], offsets[j + 1]);
            if start == end || rows[start] != j || l[start] <= 0.0 {
                return None;
            }
            let diagonal = l[start];
            for p in start + 1..end {
                let i = rows[p];
                let mut sum = 0.0;
                for (&k, &l_kj) in rows[start + 1..end].iter().zip(&l[start + 1..end]) {
                    sum += l_kj * inverse.get(k, i)?;
                }
                inverse.values[p] = -sum / diagonal;
            }
            let below: f64 = (start + 1..end).map(|q| l[q] * inverse.values[q]).sum();
            inverse.values[start] = 1.0 / (diagonal * diagonal) - below / diagonal;
        }
        Some(inverse)
    }

    /// `P⁻¹[(r, c)]` (symmetric), where the factor's pattern holds it.
    fn get(&self, r: usize, c: usize) -> Option<f64> {
        let (row, column) = (r.max(c), r.min(c));
        let start = self.factor.col_offsets()[column];
        let rows = &self.factor.row_indices()[start..self.factor.col_offsets()[column + 1]];
        rows.binary_search(&row).ok().map(|p| self.values[start + p])
    }

    /// The covariance of `c_a − c_b` (nodes `a`, `b`, three unknowns each).
    fn difference_covariance(&self, a: usize, b: usize) -> Option<Matrix3<f64>> {
        let mut covariance = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                covariance[(r, c)] = self.get(3 * a + r, 3 * a + c)? + self.get(3 * b + r, 3 * b + c)?
                    - self.get(3 * a + r, 3 * b + c)?
                    - self.get(3 * b + r, 3 * a + c)?;
            }
        }
        Some(covariance)
    }
}

/// A fitted pose's expected relative error along its baseline, by where its scale came from.
fn length_error(pose: &FramePose, settings: &AveragingSettings) -> f64 {
    match pose.metric {
        Some(ScaleSource::DepthModel) => settings.depth_model_length_error,
        _ => settings.camera_height_length_error,
    }
}

/// Node `i`'s centre in the stacked solution vector.
fn centre_of(centres: &DMatrix<f64>, i: usize) -> Vector3<f64> {
    Vector3::new(centres[(3 * i, 0)], centres[(3 * i + 1, 0)], centres[(3 * i + 2, 0)])
}

/// Disjoint sets over `0..n`, with path halving.
struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Joins the sets of `a` and `b`; false if they were one already. The smaller root stays
    /// the root, so the result does not depend on the order of equal work.
    fn union(&mut self, a: usize, b: usize) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        let (keep, join) = (ra.min(rb), ra.max(rb));
        self.parent[join] = keep;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scale::tests::frame_pose as pose;
    use proptest::prelude::*;

    /// Every frame pair within `window` frames of a walk of `n` frames.
    fn walk(n: usize, window: usize) -> (Vec<Vector3<f64>>, Vec<f64>, Vec<FramePose>) {
        let centres: Vec<Vector3<f64>> = (0..n)
            .map(|i| Vector3::new(1.3 * i as f64, 0.05 * (i % 2) as f64, 0.4 * (i as f64 * 0.7).sin()))
            .collect();
        let yaws: Vec<f64> = (0..n).map(|i| 0.4 * i as f64 - 1.0).collect();
        let poses = (0..n)
            .flat_map(|a| (a + 1..n.min(a + window + 1)).map(move |b| (a, b)))
            .map(|pair| pose(&centres, &yaws, pair))
            .collect();
        (centres, yaws, poses)
    }

    fn baseline_error(p: &FramePose, s: &Option<AveragedScale>, truth: f64) -> f64 {
        let s = s.expect("a baseline");
        (s.sigma * p.translation.norm() - truth).abs() / truth
    }

    proptest! {
        /// Takahashi's recurrence gives the dense inverse's entries on the factor's whole
        /// pattern, fill included, for any sparse positive definite matrix.
        #[test]
        fn the_selected_inverse_is_the_inverse_on_the_factors_pattern(
            n in 1usize..14,
            links in prop::collection::vec((0usize..14, 0usize..14, 0.05f64..4.0), 0..40),
            diagonal in prop::collection::vec(0.01f64..2.0, 14),
        ) {
            let mut sparse = CooMatrix::new(n, n);
            let mut dense = DMatrix::<f64>::zeros(n, n);
            let mut add = |r: usize, c: usize, x: f64| {
                sparse.push(r, c, x);
                dense[(r, c)] += x;
            };
            for (i, d) in diagonal.iter().take(n).enumerate() {
                add(i, i, *d);
            }
            for &(i, j, w) in &links {
                let (i, j) = (i % n, j % n);
                if i != j {
                    add(i, i, w);
                    add(j, j, w);
                    add(i, j, -w);
                    add(j, i, -w);
                }
            }
            let factor = CscCholesky::factor(&CscMatrix::from(&sparse)).unwrap();
            let selected = SelectedInverse::of(factor.l()).unwrap();
            let inverse = dense.try_inverse().unwrap();
            let l = factor.l();
            for c in 0..n {
                for &r in &l.row_indices()[l.col_offsets()[c]..l.col_offsets()[c + 1]] {
                    let (got, want) = (selected.get(r, c).unwrap(), inverse[(r, c)]);
                    prop_assert!((got - want).abs() <= 1e-9 * (1.0 + want.abs()), "({r}, {c}): {got} against {want}");
                }
            }
        }
    }

    proptest! {
        /// A consistent graph of exact fitted poses and direction-only ones (of any length):
        /// every pose gets its true baseline, whatever the frames' turns and the unknown units.
        #[test]
        fn a_consistent_graph_gives_every_pose_its_baseline(
            centres in prop::collection::vec((-20.0f64..20.0, -0.3f64..0.3, -20.0f64..20.0), 3..9),
            yaws in prop::collection::vec(-3.1f64..3.1, 9),
            units in prop::collection::vec(0.05f64..20.0, 36),
            unscaled in prop::collection::vec(any::<bool>(), 36),
        ) {
            let centres: Vec<Vector3<f64>> = centres.iter().map(|&(x, y, z)| Vector3::new(x, y, z)).collect();
            let n = centres.len();
            for a in 0..n {
                for b in a + 1..n {
                    prop_assume!((centres[a] - centres[b]).norm() > 0.5);
                }
            }
            let mut poses: Vec<FramePose> = (0..n)
                .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
                .map(|pair| pose(&centres, &yaws, pair))
                .collect();
            // Consecutive frames stay fitted, so that every frame is in one metric component.
            for (k, p) in poses.iter_mut().enumerate() {
                if unscaled[k] && p.frames.1 != p.frames.0 + 1 {
                    p.translation /= units[k];
                    p.metric = None;
                }
            }
            let weights = vec![1.0; poses.len()];
            let averaged = averaged_scales(&poses, &weights, &AveragingSettings::default());
            for (p, s) in poses.iter().zip(&averaged) {
                let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
                let error = baseline_error(p, s, truth);
                prop_assert!(error < 1e-6, "{:?}: {:?}, {} off", p.frames, s, error);
                prop_assert_eq!(s.unwrap().source, ScaleSource::CameraHeight);
            }
        }
    }

    /// Frames on a circle, every pair posed exactly: `fitted[i]` false makes every pose
    /// touching frame i direction-only, in an arbitrary unit.
    fn circle(radius: f64, yaws: &[f64], units: &[f64], fitted: &[bool]) -> (Vec<Vector3<f64>>, Vec<FramePose>) {
        let n = fitted.len();
        let centres: Vec<Vector3<f64>> = (0..n)
            .map(|i| {
                let angle = std::f64::consts::TAU * i as f64 / n as f64;
                Vector3::new(radius * angle.cos(), 0.02 * (i % 3) as f64, radius * angle.sin())
            })
            .collect();
        let mut poses: Vec<FramePose> = (0..n)
            .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
            .map(|pair| pose(&centres, yaws, pair))
            .collect();
        for (k, p) in poses.iter_mut().enumerate() {
            if !(fitted[p.frames.0] && fitted[p.frames.1]) {
                p.translation /= units[k];
                p.metric = None;
            }
        }
        (centres, poses)
    }

    proptest! {
        /// Frames no fitted pose touches are placed from their directions to the fitted
        /// ones, and every pose gets its true baseline: a loop with few floor fits.
        #[test]
        fn frames_without_a_fit_are_placed_by_their_directions(
            radius in 1.0f64..10.0,
            yaws in prop::collection::vec(-3.1f64..3.1, 8),
            units in prop::collection::vec(0.05f64..20.0, 28),
            fitted in prop::collection::vec(any::<bool>(), 8),
        ) {
            prop_assume!(fitted.iter().filter(|&&f| f).count() >= 3);
            let (centres, poses) = circle(radius, &yaws, &units, &fitted);
            let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &AveragingSettings::default());
            for (p, s) in poses.iter().zip(&averaged) {
                let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
                let error = baseline_error(p, s, truth);
                prop_assert!(error < 1e-6, "{:?}: {:?}, {} off", p.frames, s, error);
            }
        }
    }

    /// Two frames fitted only to each other (a component of two, 30% long) are placed by the
    /// larger component's directions, and their own pose is given the larger component's
    /// baseline, not its fit.
    #[test]
    fn a_smaller_component_is_placed_by_the_larger() {
        let yaws: Vec<f64> = (0..8).map(|i| -0.2 * i as f64).collect();
        let mut fitted = vec![true; 8];
        fitted[3] = false;
        fitted[4] = false;
        let (centres, mut poses) = circle(3.0, &yaws, &[2.0; 28], &fitted);
        let pair = poses.iter().position(|p| p.frames == (3, 4)).unwrap();
        poses[pair] = pose(&centres, &yaws, (3, 4));
        poses[pair].translation *= 1.3;
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &AveragingSettings::default());
        for (p, s) in poses.iter().zip(&averaged) {
            let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
            assert!(baseline_error(p, s, truth) < 1e-6, "{:?}: {s:?}", p.frames);
        }
    }

    /// A frame is placed only by enough rays that agree and spread: a wrong direction is
    /// outvoted and gets nothing, two rays are too few, and rays along a straight walk are
    /// too parallel to place anything; with placing off, unfitted frames stay unscaled.
    #[test]
    fn placing_needs_rays_that_agree_and_spread() {
        let yaws: Vec<f64> = (0..8).map(|i| 0.3 * i as f64).collect();
        let units = vec![3.0; 28];
        let mut fitted = vec![true; 8];
        fitted[3] = false;
        let (centres, mut poses) = circle(4.0, &yaws, &units, &fitted);
        let wrong = poses.iter().position(|p| p.frames == (0, 3)).unwrap();
        poses[wrong].translation = Rotation3::from_euler_angles(0.0, 0.5, 0.0) * poses[wrong].translation;
        let settings = AveragingSettings::default();
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &settings);
        for (k, (p, s)) in poses.iter().zip(&averaged).enumerate() {
            if k == wrong {
                assert_eq!(*s, None);
            } else {
                let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
                assert!(baseline_error(p, s, truth) < 1e-6, "{:?}: {s:?}", p.frames);
            }
        }
        let touches_3 = |p: &FramePose| p.frames.0 == 3 || p.frames.1 == 3;
        // Only two fitted frames see frame 3.
        let few: Vec<FramePose> = poses
            .iter()
            .filter(|p| !touches_3(p) || p.frames == (1, 3) || p.frames == (2, 3))
            .cloned()
            .collect();
        let averaged = averaged_scales(&few, &vec![1.0; few.len()], &settings);
        for (p, s) in few.iter().zip(&averaged) {
            assert_eq!(s.is_some(), !touches_3(p), "{:?}", p.frames);
        }
        let off = AveragingSettings {
            min_placing_rays: 0,
            ..settings
        };
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &off);
        for (p, s) in poses.iter().zip(&averaged) {
            assert_eq!(s.is_some(), !touches_3(p), "{:?}", p.frames);
        }
        // A straight walk: frame 3's rays from frames 0, 1, 2, 4, 5 all lie along the walk.
        let line: Vec<Vector3<f64>> = (0..6).map(|i| Vector3::new(1.5 * i as f64, 0.0, 0.0)).collect();
        let poses: Vec<FramePose> = (0..6)
            .flat_map(|a| (a + 1..6).map(move |b| (a, b)))
            .map(|pair| {
                let mut p = pose(&line, &yaws, pair);
                if pair.0 == 3 || pair.1 == 3 {
                    p.metric = None;
                }
                p
            })
            .collect();
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &settings);
        for (p, s) in poses.iter().zip(&averaged) {
            assert_eq!(s.is_some(), !touches_3(p), "{:?}", p.frames);
        }
    }

    /// One fit 70% long among exact ones is brought back to the baseline the others agree on,
    /// and the others stay where they were.
    #[test]
    fn a_fit_far_from_the_others_is_brought_back() {
        let (centres, _, mut poses) = walk(8, 3);
        let wrong = poses.iter().position(|p| p.frames == (2, 5)).unwrap();
        poses[wrong].translation *= 1.7;
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &AveragingSettings::default());
        for (k, (p, s)) in poses.iter().zip(&averaged).enumerate() {
            let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
            let error = baseline_error(p, s, truth);
            let allowed = if k == wrong { 0.05 } else { 0.02 };
            assert!(error < allowed, "{:?}: {error:.4} off", p.frames);
        }
        assert!((averaged[wrong].unwrap().sigma - 1.0 / 1.7).abs() < 0.05);
    }

    /// A fit far off in a short cycle is left out, so it drags none of its neighbours: with
    /// Huber reweighting alone (`max_length_residual` 0) the cycle's other fits give way.
    #[test]
    fn a_fit_far_off_in_a_short_cycle_is_left_out() {
        let (centres, _, mut poses) = walk(6, 2);
        let wrong = poses.iter().position(|p| p.frames == (2, 3)).unwrap();
        poses[wrong].translation *= 0.4;
        let errors = |settings: &AveragingSettings| {
            let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], settings);
            let truth = |p: &FramePose| (centres[p.frames.0] - centres[p.frames.1]).norm();
            let others = poses
                .iter()
                .zip(&averaged)
                .enumerate()
                .filter(|&(k, _)| k != wrong)
                .map(|(_, (p, s))| baseline_error(p, s, truth(p)))
                .fold(0.0, f64::max);
            (
                baseline_error(&poses[wrong], &averaged[wrong], truth(&poses[wrong])),
                others,
            )
        };
        let (wrong_error, others) = errors(&AveragingSettings::default());
        assert!(wrong_error < 1e-6 && others < 1e-6, "{wrong_error} {others}");
        let huber_only = AveragingSettings {
            max_length_residual: 0.0,
            ..AveragingSettings::default()
        };
        let (_, others) = errors(&huber_only);
        assert!(others > 0.03, "{others}");
    }

    /// Fits far off all over a longer walk, two of them sharing a frame, are all left out
    /// (those apart in one round, the pair over two), and no good fit with them.
    #[test]
    fn fits_far_off_all_over_a_walk_are_all_left_out() {
        let (centres, _, mut poses) = walk(30, 3);
        let wrong: Vec<(usize, f64)> = [((3, 4), 0.4), ((12, 14), 1.7), ((20, 21), 0.5), ((21, 23), 1.8)]
            .iter()
            .map(|&(frames, factor)| (poses.iter().position(|p| p.frames == frames).unwrap(), factor))
            .collect();
        for &(k, factor) in &wrong {
            poses[k].translation *= factor;
        }
        let graph = averaged_graph(&poses, &vec![1.0; poses.len()], &AveragingSettings::default());
        let mut left_out = graph.fits_left_out.clone();
        left_out.sort_unstable();
        let mut expected: Vec<usize> = wrong.iter().map(|&(k, _)| k).collect();
        expected.sort_unstable();
        assert_eq!(left_out, expected);
        for (p, s) in poses.iter().zip(&graph.scales) {
            let error = baseline_error(p, s, (centres[p.frames.0] - centres[p.frames.1]).norm());
            assert!(error < 1e-6, "{:?}: {error}", p.frames);
        }
    }

    /// A pose whose rotation is far from what the others agree on gets nothing and moves
    /// nothing; nor does a pose between frames that no fitted pose connects.
    #[test]
    fn wrong_rotations_and_unconnected_frames_get_nothing() {
        let (centres, yaws, mut poses) = walk(8, 2);
        let turned = poses.iter().position(|p| p.frames == (3, 4)).unwrap();
        poses[turned].rotation = Rotation3::from_euler_angles(0.0, 0.8, 0.0) * poses[turned].rotation;
        // Frames 8 and 9: fitted to each other, linked to the walk only by a direction.
        let far = |i: usize| Vector3::new(30.0 + i as f64, 0.0, 5.0);
        let mut centres = centres;
        let mut yaws = yaws;
        centres.extend([far(0), far(1)]);
        yaws.extend([0.3, 0.5]);
        poses.push(pose(&centres, &yaws, (8, 9)));
        let mut link = pose(&centres, &yaws, (7, 8));
        link.metric = None;
        poses.push(link);
        let averaged = averaged_scales(&poses, &vec![1.0; poses.len()], &AveragingSettings::default());
        for (k, (p, s)) in poses.iter().zip(&averaged).enumerate() {
            let truth = (centres[p.frames.0] - centres[p.frames.1]).norm();
            if k == turned || p.frames == (7, 8) {
                assert_eq!(*s, None, "{:?}", p.frames);
            } else {
                assert!(baseline_error(p, s, truth) < 1e-4, "{:?}: {s:?}", p.frames);
            }
        }
    }

    /// A fit with no other fitted pose to check it against is returned as it was: nothing
    /// averages it.
    #[test]
    fn a_lone_fit_is_kept_and_no_poses_give_nothing() {
        let (_, _, poses) = walk(2, 1);
        let averaged = averaged_scales(&poses, &[1.0], &AveragingSettings::default());
        assert!((averaged[0].unwrap().sigma - 1.0).abs() < 1e-9);
        assert!(averaged_scales(&[], &[], &AveragingSettings::default()).is_empty());
    }
}
