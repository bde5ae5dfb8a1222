//! The map's sparse Cholesky factor, kept across reweighting steps: the symbolic analysis
//! and every buffer are made once per pass, so a step costs only the numeric
//! factorisation and the solves.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};

use crate::error::{Result, ShrsError};

fn solver_error(what: impl std::fmt::Debug) -> ShrsError {
    ShrsError::Internal(format!("sparse solve of the spherical map failed: {what:?}"))
}

/// Systems at least this large get a supernodal factor (see [`Cholesky::new`]).
pub(crate) const SUPERNODAL_UNKNOWNS: usize = 20_000;

pub(crate) struct Cholesky {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    memory: MemBuffer,
    par: Par,
}

impl Cholesky {
    /// Analyse the lower-triangular pattern `pattern` for solves with `rhs_columns` columns.
    pub(crate) fn new(pattern: SymbolicSparseColMatRef<'_, usize>, rhs_columns: usize) -> Result<Self> {
        // faer's own choice is simplicial for these planar Laplacians (about 23 non-zeros
        // per column). On the armadillo (43k unknowns) supernodal made the map ~20% faster
        // (8.2–10.0 s against 11.4–12.3 s, alternating runs); on cheburashka (6.7k) it was
        // slower (3.3 s against 2.7 s).
        let threshold =
            if pattern.nrows() >= SUPERNODAL_UNKNOWNS { SupernodalThreshold::FORCE_SUPERNODAL } else { SupernodalThreshold::AUTO };
        let params = CholeskySymbolicParams { supernodal_flop_ratio_threshold: threshold, ..Default::default() };
        let symbolic = factorize_symbolic_cholesky(pattern, Side::Lower, SymmetricOrdering::Amd, params).map_err(solver_error)?;
        let par = crate::parallel::faer_par();
        let scratch = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(rhs_columns, par),
        ]);
        let memory = MemBuffer::try_new(scratch).map_err(solver_error)?;
        let values = vec![0.0; symbolic.len_val()];
        Ok(Cholesky { symbolic, values, memory, par })
    }

    /// Factorise `matrix` (lower triangle, the analysed pattern).
    pub(crate) fn factor(&mut self, matrix: SparseColMatRef<'_, usize, f64>) -> Result<()> {
        self.symbolic
            .factorize_numeric_llt(
                &mut self.values,
                matrix,
                Side::Lower,
                Default::default(),
                self.par,
                MemStack::new(&mut self.memory),
                Default::default(),
            )
            .map_err(solver_error)?;
        Ok(())
    }

    /// Solve with the last factor, in place.
    pub(crate) fn solve(&mut self, rhs: MatMut<'_, f64>) {
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(Conj::No, rhs, self.par, MemStack::new(&mut self.memory));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};
    use faer::Mat;

    /// A grid Laplacian plus a small shift (lower triangle), on both sides of
    /// [`SUPERNODAL_UNKNOWNS`], solved for a known solution twice with one factor.
    #[test]
    fn simplicial_and_supernodal_factors_recover_a_known_solution() {
        for side in [100usize, 150] {
            let n = side * side;
            let id = |i: usize, j: usize| i * side + j;
            let (mut pairs, mut values) = (Vec::new(), Vec::new());
            for i in 0..side {
                for j in 0..side {
                    let (w_right, w_down) = (1.0 + ((i * 7 + j) % 5) as f64, 0.5 + ((i + 3 * j) % 4) as f64);
                    let mut diagonal = 1e-3;
                    for (di, dj, w) in [(0i64, 1i64, w_right), (1, 0, w_down), (0, -1, 0.0), (-1, 0, 0.0)] {
                        let (a, b) = (i as i64 + di, j as i64 + dj);
                        if a < 0 || b < 0 || a >= side as i64 || b >= side as i64 {
                            continue;
                        }
                        let other = id(a as usize, b as usize);
                        // Each edge's weight is defined by its left or upper end.
                        let w = if w > 0.0 {
                            w
                        } else if di == 0 {
                            1.0 + ((i * 7 + b as usize) % 5) as f64
                        } else {
                            0.5 + ((a as usize + 3 * j) % 4) as f64
                        };
                        diagonal += w;
                        if other > id(i, j) {
                            pairs.push(Pair { row: other, col: id(i, j) });
                            values.push(-w);
                        }
                    }
                    pairs.push(Pair { row: id(i, j), col: id(i, j) });
                    values.push(diagonal);
                }
            }
            let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &pairs).unwrap();
            let matrix = SparseColMat::new_from_argsort(symbolic.clone(), &argsort, &values).unwrap();
            let truth = Mat::<f64>::from_fn(n, 2, |r, c| ((r * (c + 2)) as f64 * 0.37).sin());
            // b = A x, from the lower triangle and its mirror.
            let mut rhs = Mat::<f64>::zeros(n, 2);
            for (p, &v) in pairs.iter().zip(&values) {
                for c in 0..2 {
                    rhs[(p.row, c)] += v * truth[(p.col, c)];
                    if p.row != p.col {
                        rhs[(p.col, c)] += v * truth[(p.row, c)];
                    }
                }
            }
            let mut factor = Cholesky::new(symbolic.as_ref(), 2).unwrap();
            assert_eq!(
                matches!(factor.symbolic.raw(), faer::sparse::linalg::cholesky::SymbolicCholeskyRaw::Supernodal(_)),
                n >= SUPERNODAL_UNKNOWNS
            );
            for _ in 0..2 {
                factor.factor(matrix.as_ref()).unwrap();
                let mut x = rhs.clone();
                factor.solve(x.as_mut());
                let error =
                    (0..n).flat_map(|r| (0..2).map(move |c| (r, c))).map(|(r, c)| (x[(r, c)] - truth[(r, c)]).abs()).fold(0.0, f64::max);
                assert!(error < 1e-6, "{side}: {error}");
            }
        }
    }
}
