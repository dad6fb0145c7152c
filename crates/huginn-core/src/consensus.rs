//! Which of a frame pair's view pairs agree on its panorama-to-panorama rotation.
//!
//! Every view pair of two panoramas estimates the same rotation between them once its views'
//! own turns are taken out. Most agree within a degree; a view pair whose views share content
//! but whose pose is wrong (a repeated texture, a far wall matched to a near one) can be tens
//! of degrees off, and a mean over all of them is then pulled several degrees away from every
//! correct one. The frame pair's pose is taken over the largest agreeing group instead.

use nalgebra::{Rotation3, UnitQuaternion};
use std::collections::BTreeMap;

/// The angle of `a⁻¹·b` in radians, by `atan2` of its quaternion (an arccosine of the trace,
/// as `Rotation3::angle_to` takes, can be pushed past 1 by rounding for equal rotations).
pub fn angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    let q = UnitQuaternion::from_rotation_matrix(&(a.inverse() * b));
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// The members of the largest agreeing group of `rotations` (each with a positive weight):
/// the rotation with the most neighbours within `max_deg` (itself included; ties: the larger
/// weight of those neighbours, then the heavier rotation, then the earlier), with those
/// neighbours. Independent view pairs that agree are the evidence, so a count decides before
/// a weight: one wrong pose with many matches does not outvote three right ones. One `bool`
/// per rotation, in order; empty input gives an empty output. With two rotations that
/// disagree, the heavier one stands alone.
pub fn agreeing_rotations(rotations: &[(Rotation3<f64>, f64)], max_deg: f64) -> Vec<bool> {
    agreeing_rotations_with_prior(rotations, max_deg, None)
}

/// [`agreeing_rotations`] where groups as large as each other go first to the one whose
/// rotation lies within `max_deg` of `prior`, before any weight: a rotation from elsewhere
/// (the neighbouring frame pairs' rotations, chained: [`chained_rotation`]) settles what the
/// count cannot. Why: on the loop at seed 3 a frame pair three frames apart kept two view pairs
/// that disagree, the wrong one with 419 matches against 346, and by weight its pose was 15°
/// off (21° in direction); with its neighbours' chained rotation as the prior, 1° (3°).
pub fn agreeing_rotations_with_prior(
    rotations: &[(Rotation3<f64>, f64)],
    max_deg: f64,
    prior: Option<&Rotation3<f64>>,
) -> Vec<bool> {
    let max = max_deg.to_radians();
    let near = |i: usize, j: usize| angle_between(&rotations[i].0, &rotations[j].0) <= max;
    let by_prior = |i: usize| prior.is_some_and(|p| angle_between(&rotations[i].0, p) <= max);
    let support = |i: usize| {
        let members = (0..rotations.len()).filter(|&j| near(i, j));
        (
            members.clone().count(),
            by_prior(i),
            members.map(|j| rotations[j].1).sum::<f64>(),
        )
    };
    let mut best: Option<(usize, (usize, bool, f64))> = None;
    for i in 0..rotations.len() {
        let s = support(i);
        let better = match best {
            None => true,
            Some((b, bs)) => {
                s.0 > bs.0
                    || (s.0 == bs.0
                        && (s.1 & !bs.1
                            || (s.1 == bs.1 && (s.2 > bs.2 || (s.2 == bs.2 && rotations[i].1 > rotations[b].1)))))
            }
        };
        if better {
            best = Some((i, s));
        }
    }
    match best {
        Some((centre, _)) => (0..rotations.len()).map(|j| near(centre, j)).collect(),
        None => Vec::new(),
    }
}

/// The rotation of frame pair (t, u), `x_u = R·x_t`, composed from its neighbouring frame
/// pairs' rotations in `steps` (`steps[&v]` the rotation of (v − 1, v)); `None` where a step is
/// missing or u ≤ t.
pub fn chained_rotation(steps: &BTreeMap<usize, Rotation3<f64>>, t: usize, u: usize) -> Option<Rotation3<f64>> {
    if u <= t {
        return None;
    }
    (t + 1..=u).try_fold(Rotation3::identity(), |r, v| steps.get(&v).map(|step| step * r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn turn(yaw_deg: f64, pitch_deg: f64) -> Rotation3<f64> {
        Rotation3::from_euler_angles(pitch_deg.to_radians(), yaw_deg.to_radians(), 0.0)
    }

    #[test]
    fn chained_rotations_compose_in_order() {
        let steps = BTreeMap::from([(1, turn(10.0, 0.0)), (2, turn(0.0, 20.0)), (3, turn(-5.0, 1.0))]);
        let composed = chained_rotation(&steps, 0, 3).unwrap();
        let expected = steps[&3] * steps[&2] * steps[&1];
        assert!(angle_between(&composed, &expected) < 1e-12);
        // Order matters: these steps do not commute.
        assert!(angle_between(&composed, &(steps[&1] * steps[&2] * steps[&3])) > 1e-3);
        assert!(angle_between(&chained_rotation(&steps, 1, 2).unwrap(), &steps[&2]) < 1e-12);
        assert_eq!(chained_rotation(&steps, 0, 4), None);
        assert_eq!(chained_rotation(&steps, 2, 2), None);
    }

    #[test]
    fn a_prior_settles_a_tie_in_count_before_the_weight() {
        let (right, wrong) = (turn(30.0, 2.0), turn(45.0, 2.0));
        let two = [(wrong, 419.0), (right, 346.0)];
        assert_eq!(agreeing_rotations(&two, 5.0), vec![true, false]);
        let near_right = turn(30.8, 2.3);
        assert_eq!(
            agreeing_rotations_with_prior(&two, 5.0, Some(&near_right)),
            vec![false, true]
        );
        // A prior near neither leaves the weight to decide; a prior never outvotes a count.
        assert_eq!(
            agreeing_rotations_with_prior(&two, 5.0, Some(&turn(90.0, 0.0))),
            vec![true, false]
        );
        let three = [(wrong, 419.0), (right, 100.0), (turn(30.5, 2.0), 100.0)];
        assert_eq!(
            agreeing_rotations_with_prior(&three, 5.0, Some(&wrong)),
            vec![false, true, true]
        );
    }

    #[test]
    fn the_outlier_is_left_out_and_ties_go_to_the_heavier() {
        let r = turn(30.0, 2.0);
        let rotations = [
            (r, 1.0),
            (turn(30.5, 2.0), 1.0),
            (turn(84.0, 2.0), 3.0),
            (turn(29.8, 1.5), 0.5),
        ];
        assert_eq!(agreeing_rotations(&rotations, 5.0), [true, true, false, true]);
        // Two that disagree: the heavier stands alone, whichever comes first.
        assert_eq!(
            agreeing_rotations(&[(r, 1.0), (turn(60.0, 0.0), 2.0)], 5.0),
            [false, true]
        );
        assert_eq!(
            agreeing_rotations(&[(turn(60.0, 0.0), 2.0), (r, 1.0)], 5.0),
            [true, false]
        );
        assert_eq!(agreeing_rotations(&[(r, 1.0)], 5.0), [true]);
        assert!(agreeing_rotations(&[], 5.0).is_empty());
    }

    proptest! {
        /// Rotations within a degree of one truth, outnumbered outliers far from it (however
        /// heavy): the group is exactly the rotations near the truth, whatever their order.
        #[test]
        fn the_majority_near_the_truth_is_the_group(
            truth in (-180.0f64..180.0, -20.0f64..20.0),
            near in prop::collection::vec((-0.7f64..0.7, -0.7f64..0.7, 0.1f64..1.0), 2..8),
            far in prop::collection::vec((20.0f64..160.0, 0.1f64..10.0), 0..2),
            order in any::<u64>(),
        ) {
            let mut all: Vec<(Rotation3<f64>, f64, bool)> = near
                .iter()
                .map(|&(dy, dp, w)| (turn(truth.0 + dy, truth.1 + dp), w, true))
                .chain(far.iter().map(|&(d, w)| (turn(truth.0 + d, truth.1), w, false)))
                .collect();
            let n = all.len();
            all.rotate_left((order % n as u64) as usize);
            let rotations: Vec<(Rotation3<f64>, f64)> = all.iter().map(|&(r, w, _)| (r, w)).collect();
            let group = agreeing_rotations(&rotations, 5.0);
            let expected: Vec<bool> = all.iter().map(|a| a.2).collect();
            prop_assert_eq!(group, expected);
        }
    }
}
