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
//!
//! The matrix is computed a block of columns at a time and each block scanned while it is
//! still in the cache, eight rows at a time with SIMD (`wide`, portable: SSE or AVX on x86,
//! NEON on ARM), keeping every row's and column's nearest two without branches. Why: once the
//! product was fast, reading the nearest two off it, one entry and two branches at a time, took
//! as long again; on the bench's views the scan's rewrite took a pair from 11.6 to 7.5 ms.

use nalgebra::{DMatrix, DMatrixView};
use wide::f32x8;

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
    /// The nearest, when it passes Lowe's ratio test on the distances (not their squares, so
    /// that the comparison is the matcher's own).
    fn passing(&self, ratio: f32) -> Option<usize> {
        (self.second.is_finite() && self.best.sqrt() < ratio * self.second.sqrt()).then_some(self.index)
    }
}

/// Columns of the distance matrix computed and scanned at a time. Why: the whole matrix of two
/// 2,000-keypoint views is 16 MiB, which the product wrote out to memory and the scan read
/// back; a block (2,000 rows by 256 columns, 2 MiB) stays in a cache between the two. Why 256
/// and not fewer: each block repacks `a` for the product, so wider blocks pay that less often;
/// on a 1-MiB-L2 EPYC the bench's pairs took a median 2.52 ms at 256 against 2.70 at 64, 2.62
/// at 128 and 2.61 at 512 (docs/MEASUREMENTS.md).
const COLUMNS_A_BLOCK: usize = 256;

/// Rows of a column scanned side by side, one SIMD vector. The nearest two of a column are
/// kept per lane (lane `l` sees rows `l`, `l + LANES`, …, in order) and merged at the
/// column's end, so that the scan has no dependency from one row to the next.
const LANES: usize = 8;

/// [`NearestTwo`] for many descriptors, one array per field, so that a block's scan updates
/// [`LANES`] of them at once. Indices are carried as `f32` (exact below 2²⁴), the distances'
/// own width, so that one mask selects both.
struct NearestTwoOfEach {
    best: Vec<f32>,
    second: Vec<f32>,
    index: Vec<f32>,
}

impl NearestTwoOfEach {
    fn new(len: usize) -> Self {
        Self {
            best: vec![f32::INFINITY; len],
            second: vec![f32::INFINITY; len],
            index: vec![f32::INFINITY; len],
        }
    }

    fn get(&self, k: usize) -> NearestTwo {
        NearestTwo {
            best: self.best[k],
            second: self.second[k],
            index: self.index[k] as usize,
        }
    }
}

/// The lesser of two distances; no NaN reaches the scan.
#[inline(always)]
fn lesser(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// Offers one squared distance a lane to [`LANES`] nearest twos, without branches: where
/// `squared` is strictly nearer than the nearest, the nearest becomes the second and `squared`
/// the nearest (so a tie keeps the first index); otherwise the second becomes the nearer of
/// itself and `squared`. Both at once: the second becomes the lesser of itself and the greater
/// of the nearest and `squared`.
#[inline(always)]
fn offer_lanes(best: &mut f32x8, second: &mut f32x8, index: &mut f32x8, squared: f32x8, at: f32x8) {
    let nearer = squared.simd_lt(*best);
    *second = second.fast_min(best.fast_max(squared));
    *index = nearer.select(at, *index);
    *best = best.fast_min(squared);
}

/// Offers every distance of column `j` (`dots` holds its dot products, row by row, padded to
/// whole vectors by rows whose norm is infinite) to its row's nearest two in `of_rows`, and
/// returns the column's own nearest two: what offering its entries one by one, in row order,
/// would keep.
fn scan_column(dots: &[f32], norms_a: &[f32], norm_b: f32, j: f32, of_rows: &mut NearestTwoOfEach) -> NearestTwo {
    let load = |values: &[f32], first: usize| f32x8::new(values[first..first + LANES].try_into().expect("one vector"));
    let store = |values: &mut [f32], first: usize, lanes: f32x8| {
        values[first..first + LANES].copy_from_slice(&lanes.to_array());
    };
    let (norm_b_lanes, two, j_lanes) = (f32x8::splat(norm_b), f32x8::splat(2.0), f32x8::splat(j));
    let mut best = f32x8::splat(f32::INFINITY);
    let mut second = f32x8::splat(f32::INFINITY);
    let mut index = f32x8::splat(f32::INFINITY);
    let mut rows = f32x8::new([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
    for first in (0..dots.len()).step_by(LANES) {
        // Exact for SIFT's whole-number entries; the clamp guards other descriptors, whose
        // expansion may round a little below zero. A padding row's distance is infinite, so it
        // is never nearer and never second.
        let s = (load(norms_a, first) + norm_b_lanes - two * load(dots, first)).fast_max(f32x8::ZERO);
        let mut row_best = load(&of_rows.best, first);
        let mut row_second = load(&of_rows.second, first);
        let mut row_index = load(&of_rows.index, first);
        offer_lanes(&mut row_best, &mut row_second, &mut row_index, s, j_lanes);
        store(&mut of_rows.best, first, row_best);
        store(&mut of_rows.second, first, row_second);
        store(&mut of_rows.index, first, row_index);
        offer_lanes(&mut best, &mut second, &mut index, s, rows);
        rows += f32x8::splat(LANES as f32);
    }
    let (best, second, index) = (best.to_array(), second.to_array(), index.to_array());
    // The column's nearest is the least of the lanes' (the first row on a tie, as in row
    // order); its second is the least of everything else: the chosen lane's second and the
    // other lanes' nearest.
    let nearest = best.iter().copied().fold(f32::INFINITY, lesser);
    let chosen = (0..LANES)
        .filter(|&l| best[l] == nearest)
        .map(|l| index[l])
        .fold(f32::INFINITY, lesser);
    let second_nearest = (0..LANES).fold(f32::INFINITY, |s, l| {
        let s = lesser(s, second[l]);
        if index[l] == chosen { s } else { lesser(s, best[l]) }
    });
    NearestTwo {
        best: nearest,
        second: second_nearest,
        index: chosen as usize,
    }
}

/// The pairs `(i, j)` where descriptor `i` of `a` and descriptor `j` of `b` are each other's
/// nearest and both pass the ratio test (`nearest < ratio × second nearest`). A descriptor
/// whose nearest two are equally near passes in neither direction. Every distance comes from
/// the expansion above, a block of `b`'s descriptors at a time ([`COLUMNS_A_BLOCK`]).
pub fn mutual_matches(a: &[f32], b: &[f32], ratio: f32) -> Vec<(usize, usize)> {
    assert!(
        a.len().is_multiple_of(DESCRIPTOR_LEN) && b.len().is_multiple_of(DESCRIPTOR_LEN),
        "descriptors come in rows of {DESCRIPTOR_LEN}"
    );
    let (n, m) = (a.len() / DESCRIPTOR_LEN, b.len() / DESCRIPTOR_LEN);
    if n < 2 || m < 2 {
        return Vec::new();
    }
    // Column-major views with one descriptor a column, so no descriptor of b is copied to
    // read it; a's are transposed once into rows for the product, padded with zero rows of
    // infinite norm to whole vectors, so that every column's scan is whole vectors.
    let a = DMatrixView::from_slice(a, DESCRIPTOR_LEN, n);
    let norms = |d: &DMatrixView<f32>| -> Vec<f32> { d.column_iter().map(|c| c.norm_squared()).collect() };
    let padded = n.div_ceil(LANES) * LANES;
    let mut norms_a = norms(&a);
    norms_a.resize(padded, f32::INFINITY);
    let mut rows_of_a = DMatrix::<f32>::zeros(padded, DESCRIPTOR_LEN);
    a.transpose_to(&mut rows_of_a.rows_mut(0, n));
    let mut of_a = NearestTwoOfEach::new(padded);
    let mut of_b = Vec::with_capacity(m);
    let mut dots = DMatrix::<f32>::zeros(padded, COLUMNS_A_BLOCK);
    for first in (0..m).step_by(COLUMNS_A_BLOCK) {
        let width = COLUMNS_A_BLOCK.min(m - first);
        let block = DMatrixView::from_slice(
            &b[first * DESCRIPTOR_LEN..(first + width) * DESCRIPTOR_LEN],
            DESCRIPTOR_LEN,
            width,
        );
        let norms_b = norms(&block);
        let mut products = dots.columns_mut(0, width);
        products.gemm(1.0, &rows_of_a, &block, 0.0);
        for (k, column) in products.column_iter().enumerate() {
            let column = column.as_slice();
            of_b.push(scan_column(column, &norms_a, norms_b[k], (first + k) as f32, &mut of_a));
        }
    }
    let backward: Vec<Option<usize>> = of_b.iter().map(|nearest| nearest.passing(ratio)).collect();
    (0..n)
        .filter_map(|i| {
            let j = of_a.get(i).passing(ratio)?;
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
        /// Up to 200 descriptors of `a` (several vectors of rows and a tail) and 800 of `b` (up
        /// to four blocks of columns); repeated prototypes with no noise give exact ties.
        #[test]
        fn the_matches_are_opencvs_brute_force_ones(
            prototypes in prop::collection::vec(prop::collection::vec(any::<u8>(), DESCRIPTOR_LEN), 1..6),
            picks in prop::collection::vec((0usize..6, 0u8..40, any::<u8>()), 1..12),
            (n, m) in (0usize..200, 0usize..800),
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
