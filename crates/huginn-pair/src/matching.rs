//! Mutual ratio-test matching of SIFT descriptors, from one matrix of squared distances.
//!
//! Why not OpenCV's brute-force matcher: matching both ways means two k-nearest searches, each
//! computing every distance on its own (`cv::hal::normL2Sqr_`), and they were half of the time
//! `huginn mine` spent. Expanding `|a − b|² = |a|² + |b|² − 2·a·b` turns all the distances of
//! a view pair into one matrix product, which `matrixmultiply` (through nalgebra) computes many
//! times faster, and both directions are read off the same matrix.
//!
//! The matches are the brute-force matcher's, exactly, for OpenCV's SIFT descriptors: their
//! entries are whole numbers from 0 to 255, so every product, partial sum and squared norm is a
//! whole number under 2²⁴ and exact in `f32`, whatever the order of the sums. The distances,
//! their square roots and the ratio test are then bit for bit those of the matcher.
//! `cargo bench -p huginn-pair --bench matching` times both on real views and checks that they
//! agree.

use nalgebra::{DMatrix, DMatrixView};

/// Entries of one descriptor.
pub const DESCRIPTOR_LEN: usize = 128;

/// The nearest and second-nearest squared distances seen so far, and the nearest's index.
#[derive(Clone, Copy)]
struct NearestTwo {
    best: f32,
    second: f32,
    index: usize,
}

impl NearestTwo {
    const NONE: Self = Self {
        best: f32::INFINITY,
        second: f32::INFINITY,
        index: usize::MAX,
    };

    fn offer(&mut self, squared: f32, index: usize) {
        if squared < self.best {
            self.second = self.best;
            self.best = squared;
            self.index = index;
        } else if squared < self.second {
            self.second = squared;
        }
    }

    /// The nearest, when it passes Lowe's ratio test on the distances (not their squares, so
    /// that the comparison is the matcher's own).
    fn passing(&self, ratio: f32) -> Option<usize> {
        (self.second.is_finite() && self.best.sqrt() < ratio * self.second.sqrt()).then_some(self.index)
    }
}

/// Every dot product between the descriptors of `a` (rows) and of `b` (columns), each
/// `DESCRIPTOR_LEN` floats one after the other, and every descriptor's squared norm.
fn products(a: &[f32], b: &[f32]) -> (DMatrix<f32>, Vec<f32>, Vec<f32>) {
    let (n, m) = (a.len() / DESCRIPTOR_LEN, b.len() / DESCRIPTOR_LEN);
    // Column-major views with one descriptor a column, so no descriptor is copied to read it.
    let a = DMatrixView::from_slice(a, DESCRIPTOR_LEN, n);
    let b = DMatrixView::from_slice(b, DESCRIPTOR_LEN, m);
    let norms = |d: &DMatrixView<f32>| -> Vec<f32> { d.column_iter().map(|c| c.norm_squared()).collect() };
    (a.transpose() * b, norms(&a), norms(&b))
}

/// The pairs `(i, j)` where descriptor `i` of `a` and descriptor `j` of `b` are each other's
/// nearest and both pass the ratio test (`nearest < ratio × second nearest`). A descriptor
/// whose nearest two are equally near passes in neither direction.
pub fn mutual_matches(a: &[f32], b: &[f32], ratio: f32) -> Vec<(usize, usize)> {
    assert!(
        a.len().is_multiple_of(DESCRIPTOR_LEN) && b.len().is_multiple_of(DESCRIPTOR_LEN),
        "descriptors come in rows of {DESCRIPTOR_LEN}"
    );
    let (n, m) = (a.len() / DESCRIPTOR_LEN, b.len() / DESCRIPTOR_LEN);
    if n < 2 || m < 2 {
        return Vec::new();
    }
    let (dots, norms_a, norms_b) = products(a, b);
    let mut of_a = vec![NearestTwo::NONE; n];
    let mut of_b = vec![NearestTwo::NONE; m];
    for ((j, column), nearest_of_j) in dots.column_iter().enumerate().zip(of_b.iter_mut()) {
        for (i, ((&dot, norm_a), nearest_of_i)) in column.iter().zip(&norms_a).zip(of_a.iter_mut()).enumerate() {
            // Exact for SIFT's whole-number entries; the clamp guards other descriptors, whose
            // expansion may round a little below zero.
            let squared = (norm_a + norms_b[j] - 2.0 * dot).max(0.0);
            nearest_of_i.offer(squared, j);
            nearest_of_j.offer(squared, i);
        }
    }
    let backward: Vec<Option<usize>> = of_b.iter().map(|nearest| nearest.passing(ratio)).collect();
    of_a.iter()
        .enumerate()
        .filter_map(|(i, nearest)| {
            let j = nearest.passing(ratio)?;
            (backward[j] == Some(i)).then_some((i, j))
        })
        .collect()
}

/// The same matches by OpenCV's brute-force matcher, two k-nearest searches: the reference
/// [`mutual_matches`] is tested and benchmarked against.
pub fn mutual_matches_by_opencv(a: &[f32], b: &[f32], ratio: f32) -> opencv::Result<Vec<(usize, usize)>> {
    use opencv::core::{DMatch, Mat, Vector, no_array};
    use opencv::features2d::{BFMatcher, DescriptorMatcherTraitConst};
    let (n, m) = (a.len() / DESCRIPTOR_LEN, b.len() / DESCRIPTOR_LEN);
    if n < 2 || m < 2 {
        return Ok(Vec::new());
    }
    let one_way = |query: &[f32], train: &[f32]| -> opencv::Result<Vec<Option<usize>>> {
        let q = Mat::new_rows_cols_with_data((query.len() / DESCRIPTOR_LEN) as i32, DESCRIPTOR_LEN as i32, query)?;
        let t = Mat::new_rows_cols_with_data((train.len() / DESCRIPTOR_LEN) as i32, DESCRIPTOR_LEN as i32, train)?;
        let matcher = BFMatcher::create(opencv::core::NORM_L2, false)?;
        let mut knn = Vector::<Vector<DMatch>>::new();
        matcher.knn_train_match(&q, &t, &mut knn, 2, &no_array(), false)?;
        Ok(knn
            .iter()
            .map(|pair| {
                let (best, second) = (pair.get(0).ok()?, pair.get(1).ok()?);
                (best.distance < ratio * second.distance).then_some(best.train_idx as usize)
            })
            .collect())
    };
    let (forward, backward) = (one_way(a, b)?, one_way(b, a)?);
    Ok(forward
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.filter(|j| backward[*j] == Some(i)).map(|j| (i, j)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// SIFT-like descriptors: whole numbers from 0 to 255, each row a noisy copy of one of a
    /// few prototypes so that near ties and repeated textures occur.
    fn descriptors(rows: usize, prototypes: &[Vec<u8>], picks: &[(usize, u8, u8)]) -> Vec<f32> {
        (0..rows)
            .flat_map(|r| {
                let (p, noise, shift) = picks[r % picks.len()];
                let prototype = &prototypes[p % prototypes.len()];
                (0..DESCRIPTOR_LEN).map(move |k| {
                    let jitter = ((k * 31 + r * 17 + shift as usize) % (noise as usize + 1)) as i32;
                    (prototype[k] as i32 + jitter - noise as i32 / 2).clamp(0, 255) as f32
                })
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn the_matches_are_opencvs_brute_force_ones(
            prototypes in prop::collection::vec(prop::collection::vec(any::<u8>(), DESCRIPTOR_LEN), 1..6),
            picks in prop::collection::vec((0usize..6, 0u8..40, any::<u8>()), 1..12),
            (n, m) in (0usize..90, 0usize..90),
            ratio in prop::sample::select(vec![0.6f32, 0.8, 0.85, 0.95, 1.0]),
        ) {
            let a = descriptors(n, &prototypes, &picks);
            let b = descriptors(m, &prototypes, &picks.iter().rev().copied().collect::<Vec<_>>());
            prop_assert_eq!(mutual_matches(&a, &b, ratio), mutual_matches_by_opencv(&a, &b, ratio).unwrap());
        }
    }

    #[test]
    fn a_nearest_pair_tied_with_another_matches_neither() {
        let row = |v: f32| vec![v; DESCRIPTOR_LEN];
        // b's first two rows are equally near a's first: a's first passes no ratio test.
        let a = [row(10.0), row(200.0)].concat();
        let b = [row(12.0), row(8.0), row(201.0)].concat();
        assert_eq!(mutual_matches(&a, &b, 0.85), vec![(1, 2)]);
        assert_eq!(mutual_matches_by_opencv(&a, &b, 0.85).unwrap(), vec![(1, 2)]);
    }
}
