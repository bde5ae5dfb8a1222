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

pub(super) struct Cholesky {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    memory: MemBuffer,
    par: Par,
}

impl Cholesky {
    /// Analyse the lower-triangular pattern `pattern` for solves with `rhs_columns` columns.
    pub(super) fn new(pattern: SymbolicSparseColMatRef<'_, usize>, rhs_columns: usize) -> Result<Self> {
        // faer picks simplicial here (about 23 non-zeros per column); forcing supernodal
        // made the factorisation ~25% faster but the solves 3× slower, a wash overall.
        let params = CholeskySymbolicParams { supernodal_flop_ratio_threshold: SupernodalThreshold::AUTO, ..Default::default() };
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
    pub(super) fn factor(&mut self, matrix: SparseColMatRef<'_, usize, f64>) -> Result<()> {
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
    pub(super) fn solve(&mut self, rhs: MatMut<'_, f64>) {
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(Conj::No, rhs, self.par, MemStack::new(&mut self.memory));
    }
}
