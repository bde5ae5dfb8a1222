//! Least-squares fits of real SH series by the regularised normal equations.
//!
//! For points with directions `(θ_i, φ_i)`, values `b_i` (one or more components) and
//! weights `w_i`, a fit solves `(AᵀWA + νR) x = AᵀWb` where `A_ij = Y_j(θ_i, φ_i)` and
//! `R` is the regulariser's diagonal. `AᵀWA` is assembled block by block, so the `n × k`
//! matrix `A` never exists in full, and factorised by a blocked parallel Cholesky (faer).

mod synthesis;
#[cfg(test)]
mod tests;

pub use synthesis::*;

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef};
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::memory;
use crate::parallel;
use crate::sh::{self, Legendre};

/// The Tikhonov penalty `R = ΓᵀΓ`, a diagonal over the coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Regulariser {
    /// No penalty: ordinary least squares whatever ν is.
    None,
    /// `Γ = I`: every coefficient penalised equally (ridge regression).
    Identity,
    /// `R = diag(l²(l+1)²)`, the squared Laplace–Beltrami eigenvalues: penalises roughness,
    /// never the constant term.
    LaplaceBeltrami,
}

impl Regulariser {
    /// The diagonal entry of `R` for degree `l`.
    #[inline]
    pub fn penalty(self, l: usize) -> f64 {
        match self {
            Regulariser::None => 0.0,
            Regulariser::Identity => 1.0,
            Regulariser::LaplaceBeltrami => {
                let l = l as f64;
                l * l * (l + 1.0) * (l + 1.0)
            }
        }
    }

    /// Parse the names the Python API and the CLI use.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "none" => Ok(Regulariser::None),
            "identity" => Ok(Regulariser::Identity),
            "laplace-beltrami" => Ok(Regulariser::LaplaceBeltrami),
            other => {
                Err(ShrsError::param("regulariser", format!("{other:?} is unknown; use \"laplace-beltrami\", \"identity\" or \"none\"")))
            }
        }
    }

    /// The name [`Regulariser::from_name`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Regulariser::None => "none",
            Regulariser::Identity => "identity",
            Regulariser::LaplaceBeltrami => "laplace-beltrami",
        }
    }
}

/// Sample data for a fit: directions, values and optional weights.
#[derive(Debug, Clone, Copy)]
pub struct Samples<'a> {
    /// Polar angles, one per point.
    pub theta: &'a [f64],
    /// Azimuths, one per point.
    pub phi: &'a [f64],
    /// Values, row-major `n × ncomp` (radii: `ncomp = 1`; Cartesian fits: 3).
    pub values: &'a [f64],
    /// Components per point.
    pub ncomp: usize,
    /// Per-point weights `w_i ≥ 0`, or `None` for all ones.
    pub weights: Option<&'a [f64]>,
}

impl<'a> Samples<'a> {
    /// Unweighted single-component samples.
    pub fn radial(theta: &'a [f64], phi: &'a [f64], radii: &'a [f64]) -> Self {
        Samples { theta, phi, values: radii, ncomp: 1, weights: None }
    }

    /// The number of points.
    pub fn len(&self) -> usize {
        self.theta.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.theta.is_empty()
    }

    /// Check lengths, finiteness and weights; return the number of points with weight > 0.
    pub fn validate(&self) -> Result<usize> {
        let n = self.len();
        if n == 0 {
            return Err(ShrsError::EmptyInput { what: "point set" });
        }
        if self.ncomp == 0 {
            return Err(ShrsError::param("ncomp", "must be at least 1"));
        }
        if self.phi.len() != n {
            return Err(ShrsError::LengthMismatch { what: "phi", got: self.phi.len(), expected: n });
        }
        if self.values.len() != n * self.ncomp {
            return Err(ShrsError::LengthMismatch { what: "values", got: self.values.len() / self.ncomp, expected: n });
        }
        for (what, data) in [("theta", self.theta), ("phi", self.phi), ("values", self.values)] {
            if let Some(index) = crate::parallel::first_index(data, |v| !v.is_finite()) {
                return Err(ShrsError::NonFiniteInput { what, index: index / if what == "values" { self.ncomp } else { 1 } });
            }
        }
        match self.weights {
            None => Ok(n),
            Some(w) => {
                if w.len() != n {
                    return Err(ShrsError::LengthMismatch { what: "weights", got: w.len(), expected: n });
                }
                if let Some(index) = crate::parallel::first_index(w, |v| !v.is_finite()) {
                    return Err(ShrsError::NonFiniteInput { what: "weights", index });
                }
                if let Some(index) = crate::parallel::first_index(w, |&v| v < 0.0) {
                    return Err(ShrsError::NegativeWeight { index, value: w[index] });
                }
                Ok(w.iter().filter(|&&v| v > 0.0).count())
            }
        }
    }
}

/// Options of a fit; build them with [`FitOptions::new`] (fields may be added).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct FitOptions {
    /// The highest degree of the series.
    pub lmax: usize,
    /// The regularisation weight ν ≥ 0.
    pub nu: f64,
    /// The penalty ν multiplies.
    pub regulariser: Regulariser,
}

impl FitOptions {
    /// A fit of degree `lmax` with penalty weight `nu` on `regulariser` (checked when the
    /// fit runs, by [`FitOptions::validate`]).
    pub fn new(lmax: usize, nu: f64, regulariser: Regulariser) -> Self {
        FitOptions { lmax, nu, regulariser }
    }

    /// Check ν and `lmax`.
    pub fn validate(&self) -> Result<()> {
        if !self.nu.is_finite() || self.nu < 0.0 {
            return Err(ShrsError::param("nu", format!("{} is not allowed; nu must be finite and >= 0", self.nu)));
        }
        if self.lmax > MAX_LMAX {
            return Err(ShrsError::param("lmax", format!("{} is above the supported maximum {MAX_LMAX}", self.lmax)));
        }
        Ok(())
    }

    /// Whether a penalty applies: `ν > 0` and a regulariser other than none.
    pub fn is_regularised(&self) -> bool {
        self.nu > 0.0 && self.regulariser != Regulariser::None
    }

    /// Refuse an unregularised fit that `effective_points` points (with positive weight)
    /// cannot determine: fewer points than coefficients.
    pub fn check_determined(&self, effective_points: usize) -> Result<()> {
        let k = sh::num_coefficients(self.lmax);
        if !self.is_regularised() && effective_points < k {
            let max_lmax = ((effective_points as f64).sqrt().floor() as usize).saturating_sub(1);
            return Err(ShrsError::Underdetermined { n: effective_points, k, lmax: self.lmax, max_lmax });
        }
        Ok(())
    }
}

/// The highest degree shrs accepts anywhere (the basis is tested to 2000; beyond about
/// 2700 the scaled recurrence would need a second scaling step).
pub const MAX_LMAX: usize = 2700;

pub use crate::parallel::{never, Interrupt};

/// The assembled normal equations `AᵀWA`, `AᵀWb` of one sample set up to some `lmax`.
///
/// Because coefficients are ordered by degree, the system of any lower degree is the
/// leading block, so one assembly serves a whole sweep over `lmax` and ν.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    lmax: usize,
    ncomp: usize,
    /// `AᵀWA`, lower triangle filled.
    gram: Mat<f64>,
    /// `AᵀWb`, `k × ncomp`.
    rhs: Mat<f64>,
    /// Points with weight > 0.
    effective_points: usize,
}

/// Bytes the normal-equations route needs for `n` points up to `lmax`.
pub fn normal_equations_bytes(n: usize, lmax: usize, ncomp: usize) -> u64 {
    if lmax > MAX_LMAX {
        // Unsupported anyway, and (lmax + 1)² could overflow.
        return u64::MAX;
    }
    let k = sh::num_coefficients(lmax) as u128;
    let rows = block_rows(n, lmax) as u128;
    let threads = parallel::num_threads() as u128;
    // The Gram matrix beside one basis block while it is assembled, then beside its factor
    // (the block is freed by then); per-thread scratch, outputs.
    let peak = (k * k + rows * k).max(2 * k * k);
    memory::f64_bytes(peak + threads * (lmax as u128 + 8) + (n as u128) * (ncomp as u128) * 2 + k * ncomp as u128)
}

/// Columns per Gram panel: about `PANEL_FLOPS` of work, so even a slow shared machine
/// (a few GFLOP/s) polls for interrupts several times a second, while each panel stays a
/// GEMM big enough to run at full speed.
fn panel_width(k: usize, rows: usize) -> usize {
    const PANEL_FLOPS: usize = 2_000_000_000;
    (PANEL_FLOPS / (2 * k.max(1) * rows.max(1))).max(256).min(k.max(1))
}

/// Rows per assembly block: big enough for efficient GEMM, small enough for ~64 MiB.
fn block_rows(n: usize, lmax: usize) -> usize {
    let k = sh::num_coefficients(lmax);
    ((64 << 20) / (8 * k)).clamp(256, 8192).min(n.max(1))
}

impl NormalEquations {
    /// Assemble `AᵀWA` and `AᵀWb` up to degree `lmax`, polling `interrupt` between blocks.
    pub fn assemble(samples: &Samples<'_>, lmax: usize, interrupt: Interrupt<'_>) -> Result<Self> {
        let effective_points = samples.validate()?;
        if lmax > MAX_LMAX {
            return Err(ShrsError::param("lmax", format!("{lmax} is above the supported maximum {MAX_LMAX}")));
        }
        let n = samples.len();
        let ncomp = samples.ncomp;
        memory::check("the normal equations", normal_equations_bytes(n, lmax, ncomp))?;
        let k = sh::num_coefficients(lmax);
        let legendre = Legendre::new(lmax);
        let rows = block_rows(n, lmax);
        let mut gram = Mat::<f64>::zeros(k, k);
        let mut rhs = Mat::<f64>::zeros(k, ncomp);
        // Row-major block of A scaled by √w: read as column-major it is (√W A)ᵀ.
        let mut block = vec![0.0; rows * k];
        let mut weighted_values = Mat::<f64>::zeros(rows, ncomp);
        // The loop runs on the caller's thread, so `interrupt` can see its signals; each
        // block's work runs in the pool.
        for start in (0..n).step_by(rows) {
            if interrupt() {
                return Err(ShrsError::Interrupted);
            }
            let len = rows.min(n - start);
            for i in 0..len {
                let p = start + i;
                let s = samples.weights.map_or(1.0, |w| w[p].sqrt());
                for c in 0..ncomp {
                    weighted_values[(i, c)] = s * samples.values[p * ncomp + c];
                }
            }
            let block = &mut block[..len * k];
            parallel::install(|| {
                block.par_chunks_mut(k).enumerate().for_each_init(
                    || vec![0.0; lmax + 1],
                    |scratch, (i, row)| {
                        let p = start + i;
                        sh::fill_row(&legendre, samples.theta[p], samples.phi[p], row, scratch);
                        if let Some(w) = samples.weights {
                            let s = w[p].sqrt();
                            row.iter_mut().for_each(|v| *v *= s);
                        }
                    },
                );
                let at = MatRef::from_column_major_slice(&*block, k, len);
                faer::linalg::matmul::matmul(
                    rhs.as_mut(),
                    Accum::Add,
                    at,
                    weighted_values.as_ref().subrows(0, len),
                    1.0,
                    parallel::faer_par(),
                );
            });
            // One block's Gram update costs k²·len flops, seconds at high lmax, so it runs
            // as column panels with `interrupt` polled between them to keep Ctrl-C prompt.
            let at = MatRef::from_column_major_slice(&*block, k, len);
            let width = panel_width(k, len);
            for first in (0..k).step_by(width) {
                if first > 0 && interrupt() {
                    return Err(ShrsError::Interrupted);
                }
                let w = width.min(k - first);
                let below = k - first - w;
                parallel::install(|| {
                    let par = parallel::faer_par();
                    let top = at.subrows(first, w);
                    triangular::matmul(
                        gram.as_mut().submatrix_mut(first, first, w, w),
                        BlockStructure::TriangularLower,
                        Accum::Add,
                        top,
                        BlockStructure::Rectangular,
                        top.transpose(),
                        BlockStructure::Rectangular,
                        1.0,
                        par,
                    );
                    if below > 0 {
                        faer::linalg::matmul::matmul(
                            gram.as_mut().submatrix_mut(first + w, first, below, w),
                            Accum::Add,
                            at.subrows(first + w, below),
                            top.transpose(),
                            1.0,
                            par,
                        );
                    }
                });
            }
        }
        Ok(NormalEquations { lmax, ncomp, gram, rhs, effective_points })
    }

    /// Wrap an `AᵀWA` (at least its lower triangle) and `AᵀWb` assembled by another route.
    pub fn from_parts(lmax: usize, ncomp: usize, gram: Mat<f64>, rhs: Mat<f64>, effective_points: usize) -> Self {
        NormalEquations { lmax, ncomp, gram, rhs, effective_points }
    }

    /// The degree the system was assembled to.
    pub fn lmax(&self) -> usize {
        self.lmax
    }

    /// `AᵀWA`, `k × k` with only its lower triangle filled, for analyses that reuse one
    /// assembly (the ν search).
    pub fn gram(&self) -> MatRef<'_, f64> {
        self.gram.as_ref()
    }

    /// `AᵀWb`, `k × ncomp`.
    pub fn rhs(&self) -> MatRef<'_, f64> {
        self.rhs.as_ref()
    }

    /// Points with weight > 0.
    pub fn effective_points(&self) -> usize {
        self.effective_points
    }

    /// Solve for degree `options.lmax ≤ self.lmax()`; returns row-major `k × ncomp`
    /// coefficients.
    pub fn solve(&self, options: &FitOptions) -> Result<Solution> {
        self.solve_interruptible(options, &never)
    }

    /// [`NormalEquations::solve`], polling `interrupt` between the Cholesky factorisation's
    /// panels (so Ctrl-C is heard within about a second even at high degree).
    pub fn solve_interruptible(&self, options: &FitOptions, interrupt: Interrupt<'_>) -> Result<Solution> {
        options.validate()?;
        let lmax = options.lmax;
        if lmax > self.lmax {
            return Err(ShrsError::param("lmax", format!("{lmax} exceeds the assembled degree {}", self.lmax)));
        }
        let k = sh::num_coefficients(lmax);
        options.check_determined(self.effective_points)?;
        let mut system = self.gram.as_ref().submatrix(0, 0, k, k).to_owned();
        if options.is_regularised() {
            for j in 0..k {
                system[(j, j)] += options.nu * options.regulariser.penalty(sh::degree(j));
            }
        }
        let norm1 = crate::dense::symmetric_norm1(system.as_ref());
        let l = cholesky(system, k, interrupt)?;
        parallel::install(|| {
            let mut x = self.rhs.as_ref().subrows(0, k).to_owned();
            crate::dense::cholesky_solve_in_place(l.as_ref(), x.as_mut(), parallel::faer_par());
            let mut coefficients = vec![0.0; k * self.ncomp];
            for j in 0..k {
                for c in 0..self.ncomp {
                    coefficients[j * self.ncomp + c] = x[(j, c)];
                }
            }
            if let Some(index) = coefficients.iter().position(|v| !v.is_finite()) {
                return Err(ShrsError::NonFiniteResult { what: "coefficient vector", index: index / self.ncomp });
            }
            let condition_estimate = crate::dense::condition_estimate(l.as_ref(), norm1);
            Ok(Solution { coefficients, condition_estimate, iterative: None, factor: Some(std::sync::Arc::new(l)) })
        })
    }
}

/// The lower Cholesky factor of an SPD matrix (lower triangle read; the strict upper
/// triangle is left as it was), with the pool's parallelism.
///
/// Right-looking and blocked: each panel's diagonal block is factorised by faer, the panel
/// below it by a triangular solve, and the trailing matrix updated by faer's matrix products
/// in column chunks. The loop runs on the caller's thread and polls `interrupt` between
/// steps. A failing pivot is reported with its coefficient index and degree.
pub fn cholesky(matrix: Mat<f64>, k: usize, interrupt: Interrupt<'_>) -> Result<Mat<f64>> {
    cholesky_with(matrix, interrupt, |pivot| ShrsError::NotPositiveDefinite { pivot, degree: sh::degree(pivot), k })
}

pub use crate::dense::cholesky_with;

/// Coefficients from one solve.
#[derive(Debug, Clone)]
pub struct Solution {
    /// Row-major `k × ncomp`.
    pub coefficients: Vec<f64>,
    /// The direct routes: an estimate of the 1-norm condition number `κ₁` of the matrix
    /// they factor (the regularised normal matrix; `K + W⁻¹` for the kernel form), by
    /// Hager–Higham from its Cholesky factor (`dense::condition_estimate`): a
    /// lower bound, almost always within a factor 3. CG: its Lanczos estimate of the
    /// preconditioned system's 2-norm condition number.
    pub condition_estimate: f64,
    /// How an iterative route got there; `None` for the direct routes.
    pub iterative: Option<IterativeInfo>,
    /// The Cholesky factor (lower triangle) of the `k × k` matrix the route solved, where
    /// it formed one: [`crate::routes::fit_with`] refines the answer with it against the
    /// points' own residuals and bounds its error end to end.
    pub factor: Option<std::sync::Arc<Mat<f64>>>,
}

/// The record of an iterative solve ([`crate::routes::pcg`]).
#[derive(Debug, Clone, PartialEq)]
pub struct IterativeInfo {
    /// Conjugate-gradient iterations run.
    pub iterations: usize,
    /// Worst column's final preconditioned relative residual `‖r‖_M⁻¹ / ‖b‖_M⁻¹`,
    /// recomputed from scratch.
    pub relative_residual: f64,
    /// Largest estimated condition number of the preconditioned system over the columns
    /// (Lanczos/Ritz values).
    pub condition: f64,
    /// The bound on the relative error (in the preconditioner's norm, against the system
    /// assembled from the moments) that convergence certified: the worst column's
    /// relative residual times its own condition estimate. At most
    /// `relative_residual · condition`, and smaller when different columns hold the two.
    pub error_bound: f64,
    /// The end-to-end bound on the coefficients' relative error (2-norm, worst column)
    /// against the exact solution of the least-squares problem: from the residual of the
    /// points themselves, so it includes the moment quadrature's rounding
    /// ([`crate::routes::pcg`]); NaN where CG did not give the answer.
    pub end_to_end_bound: f64,
    /// Correction solves against the points' own residual taken to get that bound.
    pub refinements: usize,
    /// The preconditioner's name.
    pub preconditioner: &'static str,
    /// Why the answer came from the dense solve instead, if it did.
    pub fallback: Option<String>,
}

/// A finished fit.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The options it was made with.
    pub options: FitOptions,
    /// Components per point.
    pub ncomp: usize,
    /// Row-major `k × ncomp`.
    pub coefficients: Vec<f64>,
    /// Signed residuals `b − fitted`, row-major `n × ncomp`.
    pub residuals: Vec<f64>,
    /// Per-point residual size (absolute value, or Euclidean norm over components).
    pub residual_norms: Vec<f64>,
    /// Mean of `residual_norms` (the paper's msd).
    pub msd: f64,
    /// Max of `residual_norms` (the paper's xsd).
    pub xsd: f64,
    /// See [`Solution::condition_estimate`].
    pub condition_estimate: f64,
    /// See [`Solution::iterative`].
    pub iterative: Option<IterativeInfo>,
    /// A bound on the coefficients' relative error (2-norm, worst component) against the
    /// exact solution of the weighted, regularised least-squares problem on these samples,
    /// set by [`crate::routes::fit_with`] (see [`crate::routes::certify`]); NaN where no
    /// bound was made (the kernel form, and fits finished elsewhere).
    pub error_bound: f64,
    /// Steps of iterative refinement taken against the points' own residuals.
    pub refinements: usize,
}

/// Residuals and summary figures of a solution on its own samples.
pub fn finish(samples: &Samples<'_>, options: &FitOptions, solution: Solution, interrupt: Interrupt<'_>) -> Result<Fit> {
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let ncomp = samples.ncomp;
    let fitted = synthesize(samples.theta, samples.phi, &solution.coefficients, ncomp, options.lmax)?;
    let (residuals, residual_norms): (Vec<f64>, Vec<f64>) = crate::parallel::install(|| {
        let residuals: Vec<f64> =
            samples.values.par_iter().zip(&fitted).with_min_len(crate::parallel::PER_TASK).map(|(b, f)| b - f).collect();
        let norms = residuals
            .par_chunks(ncomp)
            .with_min_len(crate::parallel::PER_TASK)
            .map(|r| r.iter().map(|v| v * v).sum::<f64>().sqrt())
            .collect();
        (residuals, norms)
    });
    if let Some(index) = crate::parallel::first_index(&residual_norms, |v| !v.is_finite()) {
        return Err(ShrsError::NonFiniteResult { what: "residual vector", index });
    }
    let (msd, xsd) = summary(&residual_norms);
    Ok(Fit {
        options: *options,
        ncomp,
        coefficients: solution.coefficients,
        residuals,
        residual_norms,
        msd,
        xsd,
        condition_estimate: solution.condition_estimate,
        iterative: solution.iterative,
        error_bound: f64::NAN,
        refinements: 0,
    })
}

/// A power of two within a factor of two of the largest `|value|` (1 when there is none,
/// or it is 0 or not finite).
///
/// Geometry divided by it has coordinates of order 1, where no square, cross product or
/// determinant of coordinates can overflow or underflow, whatever the mesh's units
/// (1e-300 or 1e307). Dividing by a power of two is exact (bar values that become
/// subnormal, far below the mesh's size), so a result computed in these units and
/// multiplied back has the bits of the same computation in the mesh's own units whenever
/// that one neither overflows nor underflows.
pub fn unit_scale(values: impl IntoIterator<Item = f64>) -> f64 {
    let largest = values.into_iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(largest.is_finite() && largest > 0.0) {
        return 1.0;
    }
    // floor(log2) may be one off near a power of two; any nearby power of two will do.
    let exponent = (largest.log2().floor() as i32).clamp(-1074, 1023);
    if exponent >= -1022 {
        f64::from_bits(((exponent + 1023) as u64) << 52)
    } else {
        f64::from_bits(1u64 << (exponent + 1074))
    }
}

/// Mean and maximum.
pub fn summary(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    (values.iter().sum::<f64>() / n, values.iter().cloned().fold(0.0, f64::max))
}
