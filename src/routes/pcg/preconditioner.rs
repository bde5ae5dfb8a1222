//! The block-diagonal preconditioners: the dense low-degree block, order blocks, the exact diagonal.

use super::*;

/// The degree up to which [`Preconditioner::LowDegreeDense`] keeps the whole matrix.
/// Measured on the mannequin (lmax 60) and bunny (lmax 100) at ν = 5e-5: 12 → 260, 24 →
/// 156, 32 → 108, 40 → 76 iterations on the bunny, but the block's `k₀³/3` factorisation
/// and `2k₀²` per-iteration solve grow faster than the iterations shrink past about 24.
pub(super) fn dense_degree(lmax: usize) -> usize {
    lmax.min(24)
}

/// `ν R_jj`, or 0 without a penalty.
pub(super) fn penalty(options: &FitOptions, j: usize) -> f64 {
    if options.nu > 0.0 {
        options.nu * options.regulariser.penalty(sh::degree(j))
    } else {
        0.0
    }
}

/// The preconditioner `M ≈ AᵀWA + νR`, block diagonal: dense blocks (their coefficient
/// indices and Cholesky factors) and the exact diagonal everywhere else.
pub(super) struct Inverse {
    pub(super) blocks: Vec<(Vec<usize>, Mat<f64>)>,
    /// `1 / (AᵀWA + νR)_jj` for coefficients in no block (0 for those in a block).
    pub(super) diagonal: Vec<f64>,
    /// An estimate of `M`'s smallest eigenvalue: the diagonal's least entry, or a block's
    /// `1 / ‖B⁻¹‖₁` (Hager–Higham).
    pub(super) lambda_min: f64,
    /// An upper bound on `M`'s largest eigenvalue: the diagonal's largest entry, or a
    /// block's `‖L‖₁ ‖L‖∞`.
    pub(super) lambda_max: f64,
}

impl Inverse {
    /// The dense block over degrees `≤ low`, Cholesky-factored: from the moments alone, so
    /// it can be built while the operator is ([`Inverse::build`] takes it).
    pub(super) fn low_block(moments: &[f64], low: usize, options: &FitOptions) -> Result<(Vec<usize>, Mat<f64>)> {
        let indices: Vec<usize> = (0..sh::num_coefficients(low)).collect();
        let mut block = crate::routes::moments::gram_from_moments(&moments[..sh::num_coefficients(2 * low)], low, &crate::fit::never)?;
        for &j in &indices {
            block[(j, j)] += penalty(options, j);
        }
        // The largest block by far: it gets every thread the pool can spare.
        crate::dense::cholesky_in_place(block.as_mut(), parallel::faer_par()).map_err(|i| ShrsError::NotPositiveDefinite {
            pivot: i,
            degree: sh::degree(i),
            k: sh::num_coefficients(options.lmax),
        })?;
        Ok((indices, block))
    }

    /// The preconditioner of `kind`; `low_block` is [`Inverse::low_block`] at
    /// [`dense_degree`] for [`Preconditioner::LowDegreeDense`], `None` otherwise.
    pub(super) fn build(
        op: &GramOperator,
        low_block: Option<Result<(Vec<usize>, Mat<f64>)>>,
        options: &FitOptions,
        kind: Preconditioner,
    ) -> Result<(Self, f64)> {
        let lmax = op.lmax;
        let k = sh::num_coefficients(lmax);
        let low = low_block.is_some().then(|| dense_degree(lmax));
        let not_positive = |j: usize| ShrsError::NotPositiveDefinite { pivot: j, degree: sh::degree(j), k };
        // Task m: order m's degrees above the dense block. Each part: its indices, and a
        // Cholesky factor (`true`) or the diagonal as one column.
        let mut parts: Vec<Result<(Vec<usize>, Mat<f64>, bool)>> = parallel::install(|| {
            (0..=lmax)
                .into_par_iter()
                .filter(|&m| low.map_or(true, |low| m.max(low + 1) <= lmax))
                .map(|task| {
                    let dense = kind == Preconditioner::OrderBlocks;
                    let lmin = low.map_or(task, |low| task.max(low + 1));
                    let indices = block_indices(task, lmin, lmax);
                    let mut block = if dense {
                        op.order_block(task, lmin)
                    } else {
                        let d = op.order_diagonal(task, lmin);
                        Mat::from_fn(d.len(), 1, |i, _| d[i])
                    };
                    for (i, &j) in indices.iter().enumerate() {
                        block[(i, if dense { i } else { 0 })] += penalty(options, j);
                    }
                    if dense {
                        crate::dense::cholesky_in_place(block.as_mut(), Par::Seq).map_err(|i| not_positive(indices[i]))?;
                    }
                    Ok((indices, block, dense))
                })
                .collect()
        });
        if let Some(block) = low_block {
            parts.push(block.map(|(indices, factor)| (indices, factor, true)));
        }
        let parts = parts.into_iter().collect::<Result<Vec<_>>>()?;
        let mut diagonal = vec![0.0; k];
        let mut blocks = Vec::new();
        // M's spectrum is the union of its blocks' and its diagonal's: the end-to-end bound
        // needs its smallest eigenvalue, and κ(M) scales CG's κ(M⁻¹G) to an estimate of κ(G).
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for (indices, factor, is_factor) in parts {
            if !is_factor {
                for (i, &j) in indices.iter().enumerate() {
                    let d = factor[(i, 0)];
                    if !(d > 0.0) {
                        return Err(not_positive(j));
                    }
                    lo = lo.min(d);
                    hi = hi.max(d);
                    diagonal[j] = 1.0 / d;
                }
            } else {
                lo = lo.min(1.0 / crate::dense::inverse_norm1(factor.as_ref()));
                let n = factor.nrows();
                let column = (0..n).map(|j| (j..n).map(|i| factor[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
                let row = (0..n).map(|i| (0..=i).map(|j| factor[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
                // ‖B‖₂ = ‖L‖₂² ≤ ‖L‖₁ ‖L‖∞.
                hi = hi.max(column * row);
                blocks.push((indices, factor));
            }
        }
        Ok((Inverse { blocks, diagonal, lambda_min: lo, lambda_max: hi }, hi / lo))
    }

    /// `xᵀ M x` of each column of row-major `x`.
    pub(super) fn norm_squared(&self, x: &[f64], ncomp: usize) -> Vec<f64> {
        let mut out = vec![0.0; ncomp];
        for (i, &v) in x.iter().enumerate() {
            let d = self.diagonal[i / ncomp];
            if d > 0.0 {
                out[i % ncomp] += v * v / d;
            }
        }
        for (indices, factor) in &self.blocks {
            let n = indices.len();
            for (c, out) in out.iter_mut().enumerate() {
                for i in 0..n {
                    let t: f64 = (i..n).map(|j| factor[(j, i)] * x[indices[j] * ncomp + c]).sum();
                    *out += t * t;
                }
            }
        }
        out
    }

    pub(super) fn apply(&self, r: &[f64], ncomp: usize) -> Vec<f64> {
        let mut z: Vec<f64> = r.iter().enumerate().map(|(i, v)| v * self.diagonal[i / ncomp]).collect();
        if self.blocks.is_empty() {
            return z;
        }
        let solved: Vec<Mat<f64>> = parallel::install(|| {
            self.blocks
                .par_iter()
                .map(|(indices, factor)| {
                    let mut rhs = Mat::from_fn(indices.len(), ncomp, |i, c| r[indices[i] * ncomp + c]);
                    crate::dense::cholesky_solve_in_place(factor.as_ref(), rhs.as_mut(), Par::Seq);
                    rhs
                })
                .collect()
        });
        for ((indices, _), block) in self.blocks.iter().zip(&solved) {
            for (i, &j) in indices.iter().enumerate() {
                for c in 0..ncomp {
                    z[j * ncomp + c] = block[(i, c)];
                }
            }
        }
        z
    }
}
