//! Dense linear algebra the least-squares routes share: the blocked Cholesky factor and
//! solves (faer), column-parallel matrix fills that poll for interrupts, and the norms and
//! Hager–Higham condition estimates of a factored SPD matrix.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::reborrow::ReborrowMut;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use crate::error::{Result, ShrsError};
use crate::parallel::{self, Interrupt};

/// Factor the SPD matrix whose lower triangle `matrix` holds, in place (its lower
/// triangle becomes `L`); the error names the first pivot that is not positive.
pub(crate) fn cholesky_in_place(matrix: MatMut<'_, f64>, par: Par) -> std::result::Result<(), usize> {
    use faer::linalg::cholesky::llt::factor;
    let n = matrix.nrows();
    let mut buffer = MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(n, par, Default::default()));
    let stack = MemStack::new(&mut buffer);
    factor::cholesky_in_place(matrix, Default::default(), par, stack, Default::default()).map(|_| ()).map_err(|e| match e {
        faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => index,
    })
}

/// Kernel terms evaluated between two interrupt polls while a matrix is filled: under a
/// second even for the ν search's scalar recurrence on a loaded machine (measured 3 s at
/// four times this), so Ctrl-C is heard promptly at any size.
const FILL_TERMS_PER_POLL: usize = 1 << 25;

/// Fill `matrix` column by column in parallel, `fill(j, column)` writing column `j` (any of
/// its rows), polling `interrupt` between groups of columns. `terms_per_entry` is roughly
/// the work of one entry (the series length), which sizes the groups. Each column is
/// computed on its own, so the grouping never changes the result.
pub(crate) fn fill_columns(
    mut matrix: MatMut<'_, f64>,
    terms_per_entry: usize,
    interrupt: Interrupt<'_>,
    fill: impl Fn(usize, &mut [f64]) + Sync,
) -> Result<()> {
    use rayon::prelude::*;
    let (rows, columns) = (matrix.nrows(), matrix.ncols());
    let step = (FILL_TERMS_PER_POLL / (rows.max(1) * terms_per_entry.max(1))).clamp(1, columns.max(1));
    let mut start = 0;
    while start < columns {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        let width = step.min(columns - start);
        parallel::install(|| {
            matrix.rb_mut().subcols_mut(start, width).par_col_iter_mut().enumerate().for_each(|(offset, column)| {
                fill(start + offset, column.try_as_col_major_mut().expect("a faer Mat's columns are contiguous").as_slice_mut())
            })
        });
        start += width;
    }
    Ok(())
}

/// Solve `L Lᵀ X = B` in place for a factor from [`cholesky_in_place`].
pub(crate) fn cholesky_solve_in_place(factor: MatRef<'_, f64>, rhs: MatMut<'_, f64>, par: Par) {
    use faer::linalg::triangular_solve;
    let mut rhs = rhs;
    triangular_solve::solve_lower_triangular_in_place(factor, rhs.rb_mut(), par);
    triangular_solve::solve_upper_triangular_in_place(factor.transpose(), rhs.rb_mut(), par);
}

/// The 1-norm of the symmetric matrix whose lower triangle `matrix` holds (its strict
/// upper triangle is not read).
pub(crate) fn symmetric_norm1(matrix: MatRef<'_, f64>) -> f64 {
    let n = matrix.nrows();
    let mut sums = vec![0.0f64; n];
    for j in 0..n {
        let column = matrix.col(j);
        // A contiguous column (faer's own matrices) runs as slices the compiler vectorises;
        // the order of every addition is the indexed loop's, so the bits are the same.
        if let Some(column) = column.try_as_col_major() {
            let column = column.as_slice();
            let (head, below) = sums.split_at_mut(j + 1);
            let mut own = head[j] + column[j].abs();
            for (sum, &a) in below.iter_mut().zip(&column[j + 1..]) {
                let a = a.abs();
                own += a;
                *sum += a;
            }
            head[j] = own;
        } else {
            sums[j] += matrix[(j, j)].abs();
            for i in j + 1..n {
                let a = matrix[(i, j)].abs();
                sums[j] += a;
                sums[i] += a;
            }
        }
    }
    sums.into_iter().fold(0.0, f64::max)
}

/// An estimate of `κ₁(A) = ‖A‖₁ ‖A⁻¹‖₁` for the SPD matrix `A = L Lᵀ` with Cholesky
/// factor `factor` (lower triangle) and 1-norm `norm1` (see [`Solution::condition_estimate`]).
///
/// `‖A⁻¹‖₁` is estimated by Hager's method with Higham's refinements (as LAPACK's
/// `dlacon`): at most five pairs of solves with the factor, stopped when the estimate no
/// longer grows, and Higham's alternating vector as a second lower bound. The result
/// never exceeds `κ₁(A)` and is almost always within a factor 3 of it; it costs a few
/// `O(k²)` solves next to the `O(k³)` factorisation. The pivot ratio `(max L_jj /
/// min L_jj)²` it replaces said 66 where the truth was 1e11 (issue 17).
pub(crate) fn condition_estimate(factor: MatRef<'_, f64>, norm1: f64) -> f64 {
    if factor.nrows() == 0 {
        return 1.0;
    }
    norm1 * inverse_norm1(factor)
}

/// Hager–Higham's estimate of `‖A⁻¹‖₁` for `A = L Lᵀ` (see [`condition_estimate`]).
pub(crate) fn inverse_norm1(factor: MatRef<'_, f64>) -> f64 {
    let n = factor.nrows();
    if n == 0 {
        return 0.0;
    }
    // One column at a time, sequentially: the same bits on any pool.
    let solve = |v: &mut Vec<f64>| cholesky_solve_in_place(factor, MatMut::from_column_major_slice_mut(v, n, 1), Par::Seq);
    let abs_sum = |v: &[f64]| v.iter().map(|x| x.abs()).sum::<f64>();
    let mut x = vec![1.0 / n as f64; n];
    let (mut inverse_norm, mut last) = (0.0f64, usize::MAX);
    for _ in 0..5 {
        let mut y = x.clone();
        solve(&mut y);
        let norm = abs_sum(&y);
        if !(norm > inverse_norm) {
            inverse_norm = inverse_norm.max(norm);
            break;
        }
        inverse_norm = norm;
        // A is symmetric, so A⁻ᵀ sign(y) is one more solve.
        let mut z: Vec<f64> = y.iter().map(|&v| if v >= 0.0 { 1.0 } else { -1.0 }).collect();
        solve(&mut z);
        let (j, largest) = z.iter().enumerate().fold((0, 0.0f64), |(bj, bz), (i, &v)| if v.abs() > bz { (i, v.abs()) } else { (bj, bz) });
        let along: f64 = z.iter().zip(&x).map(|(a, b)| a * b).sum();
        if largest <= along || j == last {
            break;
        }
        x = vec![0.0; n];
        x[j] = 1.0;
        last = j;
    }
    let mut alternating: Vec<f64> =
        (0..n).map(|i| if i % 2 == 0 { 1.0 } else { -1.0 } * (1.0 + i as f64 / (n.max(2) - 1) as f64)).collect();
    solve(&mut alternating);
    let alternative = 2.0 * abs_sum(&alternating) / (3.0 * n as f64);
    inverse_norm.max(alternative)
}

/// Columns per panel of the blocked Cholesky factorisation.
const CHOLESKY_PANEL: usize = 256;
/// Flops of the trailing update done between two interrupt polls: well under a second
/// even on a shared machine that gives a fit a few GFLOP/s (at k = 22,801, lmax 150, a
/// chunk is about 170 columns).
const CHOLESKY_CHUNK_FLOPS: usize = 2_000_000_000;

/// Columns of the trailing update between two polls, for a panel of `width` columns with
/// `below` rows beneath it: [`CHOLESKY_CHUNK_FLOPS`] of work, and at least 128 columns so
/// each product stays a full-speed GEMM.
fn cholesky_chunk(width: usize, below: usize) -> usize {
    (CHOLESKY_CHUNK_FLOPS / (2 * width * below).max(1)).clamp(128, 2048)
}

/// The blocked Cholesky factor ([`crate::fit::cholesky`]) of any SPD matrix: `failed` turns the index of a failing pivot into the
/// error the caller's users can act on.
pub fn cholesky_with(mut matrix: Mat<f64>, interrupt: Interrupt<'_>, failed: impl Fn(usize) -> ShrsError + Sync) -> Result<Mat<f64>> {
    use faer::reborrow::IntoConst;
    let n = matrix.nrows();
    let mut start = 0;
    while start < n {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        let width = CHOLESKY_PANEL.min(n - start);
        let below = n - start - width;
        parallel::install(|| {
            let par = parallel::faer_par();
            crate::dense::cholesky_in_place(matrix.as_mut().submatrix_mut(start, start, width, width), par)
                .map_err(|index| failed(start + index))?;
            if below > 0 {
                let (top, bottom) = matrix.as_mut().split_at_row_mut(start + width);
                let diagonal = top.into_const().submatrix(start, start, width, width);
                faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                    diagonal,
                    bottom.submatrix_mut(0, start, below, width).transpose_mut(),
                    par,
                );
            }
            Ok(())
        })?;
        let step = cholesky_chunk(width, below);
        for offset in (0..below).step_by(step) {
            if interrupt() {
                return Err(ShrsError::Interrupted);
            }
            let chunk = step.min(below - offset);
            parallel::install(|| {
                let par = parallel::faer_par();
                let (left, right) = matrix.as_mut().split_at_col_mut(start + width);
                let panel = left.into_const().submatrix(start + width, start, below, width);
                let target = right.submatrix_mut(start + width + offset, offset, below - offset, chunk);
                let (diagonal, under) = target.split_at_row_mut(chunk);
                let columns = panel.subrows(offset, chunk);
                triangular::matmul(
                    diagonal,
                    BlockStructure::TriangularLower,
                    Accum::Add,
                    columns,
                    BlockStructure::Rectangular,
                    columns.transpose(),
                    BlockStructure::Rectangular,
                    -1.0,
                    par,
                );
                faer::linalg::matmul::matmul(
                    under,
                    Accum::Add,
                    panel.subrows(offset + chunk, below - offset - chunk),
                    columns.transpose(),
                    -1.0,
                    par,
                );
            });
        }
        start += width;
    }
    Ok(matrix)
}

#[cfg(test)]
mod cholesky_tests {
    use faer::Mat;

    use super::*;
    use crate::parallel::never;

    /// The error `fit::cholesky` makes of a failing pivot, with a plain index for a degree.
    fn cholesky(matrix: Mat<f64>, k: usize, interrupt: Interrupt<'_>) -> Result<Mat<f64>> {
        cholesky_with(matrix, interrupt, |pivot| ShrsError::NotPositiveDefinite { pivot, degree: pivot, k })
    }

    fn spd(n: usize, shift: f64) -> Mat<f64> {
        let a = Mat::<f64>::from_fn(n + 5, n, |i, j| (((i * 7919 + j * 104729) % 1009) as f64 / 1009.0) - 0.5);
        let mut g = a.transpose() * &a;
        for j in 0..n {
            g[(j, j)] += shift;
        }
        g
    }

    #[test]
    fn blocked_factor_matches_faer_across_panels_and_chunks() {
        let n = CHOLESKY_PANEL + 2048 + 77;
        // The first panel's trailing update takes more than one chunk.
        assert!(cholesky_chunk(CHOLESKY_PANEL, n - CHOLESKY_PANEL) < n - CHOLESKY_PANEL);
        let g = spd(n, 1.0);
        let ours = cholesky(g.clone(), n, &never).unwrap();
        let mut reference = g.clone();
        crate::dense::cholesky_in_place(reference.as_mut(), faer::Par::Seq).unwrap();
        let mut worst = 0.0f64;
        for j in 0..n {
            for i in j..n {
                worst = worst.max((ours[(i, j)] - reference[(i, j)]).abs());
            }
        }
        assert!(worst < 1e-9, "largest difference {worst}");
    }

    #[test]
    fn the_symmetric_norm_is_the_largest_column_sum_on_contiguous_and_strided_views() {
        let n = 37;
        let g = spd(n, 0.5);
        let want = (0..n).map(|j| (0..n).map(|i| g[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
        let contiguous = symmetric_norm1(g.as_ref());
        // The transpose's columns are strided: the indexed path, reading the upper triangle.
        let strided = symmetric_norm1(g.as_ref().transpose());
        assert_eq!(contiguous.to_bits(), strided.to_bits());
        assert!((contiguous - want).abs() <= 1e-12 * want, "{contiguous} vs {want}");
    }

    #[test]
    fn a_bad_pivot_in_a_later_panel_is_named() {
        let n = 3 * CHOLESKY_PANEL;
        let mut g = Mat::<f64>::identity(n, n);
        let bad = CHOLESKY_PANEL + 40;
        g[(bad, bad)] = -1.0;
        let err = cholesky(g, n, &never).unwrap_err();
        assert_eq!(err, ShrsError::NotPositiveDefinite { pivot: bad, degree: bad, k: n });
    }

    #[test]
    fn the_factorisation_stops_when_interrupted() {
        let n = 4 * CHOLESKY_PANEL;
        let polls = std::sync::atomic::AtomicUsize::new(0);
        let interrupt = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= 3;
        assert_eq!(cholesky(spd(n, 1.0), n, &interrupt).unwrap_err(), ShrsError::Interrupted);
        assert_eq!(polls.load(std::sync::atomic::Ordering::Relaxed), 4);
    }
}
