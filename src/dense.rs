//! Dense linear algebra the least-squares routes share: the blocked Cholesky factor and
//! solves (faer), column-parallel matrix fills that poll for interrupts, and the norms and
//! Hager–Higham condition estimates of a factored SPD matrix.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::reborrow::ReborrowMut;
use faer::{MatMut, MatRef, Par};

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
        sums[j] += matrix[(j, j)].abs();
        for i in j + 1..n {
            let a = matrix[(i, j)].abs();
            sums[j] += a;
            sums[i] += a;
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
