//! Preconditioned conjugate gradients on `(AᵀWA + νR) x = AᵀWb` without forming `AᵀWA`.
//!
//! The weighted moments `s_J = Σ_i w_i Y_J(u_i)` up to degree `2·lmax` define the
//! band-limited sample measure `μ = Σ_J s_J Y_J`, and because `Y_a Y_b` has degree
//! `≤ 2·lmax`, `(AᵀWA)_ab = ∫ Y_a Y_b μ dΩ` exactly (see [`super::moments`]). So
//! `y = AᵀWA x` is: synthesise `f = Σ_b x_b Y_b` on a Gauss–Legendre (`2·lmax + 2` rings) ×
//! uniform-φ (`≥ 4·lmax + 1` points) grid, multiply by μ there, and analyse back with the
//! same quadrature, which is exact for the degree-`4·lmax` integrand. That costs
//! `O(lmax³)` per product whatever the number of points; the `n`-dependent work is the
//! moments and `AᵀWb`, once, by [`super::adjoint`].
//!
//! Rings come in mirror pairs `±x`, and `P̄_lm(−x) = (−1)^(l−m) P̄_lm(x)`, so only the
//! northern tables are stored and each order's synthesis and analysis split into even and
//! odd `l − m`: half the flops and memory. The φ transforms pack a ring pair into one
//! complex FFT (rustfft).
//!
//! The default preconditioner keeps the exact dense `AᵀWA + νR` of the low degrees
//! (l ≤ 24, from the leading moments) and its exact diagonal above; the diagonal needs only
//! the φ-mean of μ and its `2m` harmonic on each ring. The exact block of each order m
//! (cos and sin functions of every degree, same quadrature, `O(lmax⁴)`) and the plain
//! diagonal are kept for comparison; docs/performance.md has their iteration counts.
//!
//! CG stops when the preconditioned residual, multiplied by a condition estimate of the
//! preconditioned operator (the extreme Ritz values of the Lanczos matrix that CG builds
//! on the way), bounds the solution's relative error below [`ERROR_TARGET`]; the residual
//! is then recomputed from scratch, so recursive-residual drift cannot fake convergence.
//! When that cannot be reached (iteration cap, stagnation, or a condition estimate too
//! large to certify in double precision) the route either falls back to the dense
//! solve from the same moments, recording why, or fails with
//! [`ShrsError::NotConverged`] when the caller forced it.

use std::f64::consts::{PI, SQRT_2};
use std::sync::Arc;

use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

use crate::error::{Result, ShrsError};
use crate::fast_sh::quadrature::gauss_legendre;
use crate::fit::{FitOptions, Interrupt, IterativeInfo, NormalEquations, Samples, Solution};
use crate::memory;
use crate::parallel;
use crate::sh;

/// The relative error (in the preconditioner's norm) that convergence certifies: ten times
/// below the 1e-9 every exact route promises, as a margin for the condition estimate.
pub const ERROR_TARGET: f64 = 1e-10;

/// The default iteration cap. Preconditioned, the systems shrs meets converge in tens to a
/// few hundred iterations; a system that needs more is better solved directly.
pub const DEFAULT_MAX_ITERATIONS: usize = 1000;

/// Above this estimated condition number the certified residual would have to be below
/// about 1e-16 relative, which double precision cannot deliver: stop early.
const MAX_CERTIFIABLE_CONDITION: f64 = 1e6;

/// Settings of the conjugate-gradient route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Stop after this many iterations.
    pub max_iterations: usize,
    /// When CG cannot certify the answer: solve directly from the same moments (and record
    /// why) if `true`, fail with [`ShrsError::NotConverged`] if `false`.
    pub fallback: bool,
    /// The preconditioner.
    pub preconditioner: Preconditioner,
}

impl Default for Settings {
    fn default() -> Self {
        Settings { max_iterations: DEFAULT_MAX_ITERATIONS, fallback: true, preconditioner: Preconditioner::Auto }
    }
}

/// Which approximation of `AᵀWA + νR` preconditions CG.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preconditioner {
    /// The exact diagonal.
    Jacobi,
    /// The exact block of each order m (cos and sin functions of every degree).
    OrderBlocks,
    /// The exact dense matrix of the low degrees (l ≤ 24), and the exact diagonal above.
    LowDegreeDense,
    /// [`Preconditioner::LowDegreeDense`] up to degree 24, where its block is the whole
    /// matrix; above, Jacobi while it converges fast, else the dense block: after
    /// [`PROBE_ITERATIONS`] Jacobi steps the residual's fall so far is projected to the
    /// target, and beyond [`JACOBI_ENOUGH`] iterations CG goes on from where it is with
    /// the dense block.
    Auto,
}

/// Jacobi steps [`Preconditioner::Auto`] takes before it judges them.
pub const PROBE_ITERATIONS: usize = 12;

/// The projected Jacobi iterations up to which [`Preconditioner::Auto`] keeps Jacobi. The
/// dense block costs about as much to build as 30 operator products at lmax 60, and
/// saves iterations only where the sampling is far from uniform. Measured at lmax 60 and
/// 100 (`docs/performance.md`): Jacobi needed 10, 17 and 41 iterations on the
/// benchmark's 163k and 41k irregular directions and on igea, against 9, 17 and 36 with
/// the dense block, and the whole solve took 15–30% less; on the bunny it needs hundreds.
pub const JACOBI_ENOUGH: f64 = 45.0;

impl Preconditioner {
    /// The name recorded in the fit.
    pub fn name(self) -> &'static str {
        match self {
            Preconditioner::Jacobi => "jacobi",
            Preconditioner::OrderBlocks => "order-blocks",
            Preconditioner::LowDegreeDense => "low-degree-dense",
            Preconditioner::Auto => "auto",
        }
    }
}

/// Bytes the route needs at degree `lmax` with `ncomp` right-hand sides.
pub fn bytes(lmax: usize, ncomp: usize) -> u64 {
    let l = lmax as u128 + 1;
    let k = l * l;
    let k2 = sh::num_coefficients(2 * lmax) as u128;
    let nphi = phi_points(lmax) as u128;
    let threads = parallel::num_threads() as u128;
    // Moments, northern tables, μ grid, ring coefficients, order blocks, CG vectors,
    // per-thread adjoint accumulators.
    memory::f64_bytes(
        k2 + l * k / 2
            + 2 * l * nphi
            + 2 * l * (4 * l + 2)
            + 4 * l * k / 3
            + 8 * k * ncomp as u128
            + threads * 4 * (k2 + k * ncomp as u128),
    )
}

mod cg;
mod operator;
mod preconditioner;
#[cfg(test)]
mod tests;

use cg::*;
pub use operator::GramOperator;
use operator::*;
use preconditioner::*;

/// Solve by CG from the samples' moments (see the module docs).
pub fn solve(samples: &Samples<'_>, options: &FitOptions, settings: &Settings, interrupt: Interrupt<'_>) -> Result<Solution> {
    options.validate()?;
    let effective = samples.validate()?;
    let lmax = options.lmax;
    if lmax > super::moments::MAX_LMAX {
        return Err(ShrsError::param(
            "lmax",
            format!("{lmax} is above {}, the highest degree of the \"pcg\" solver; use \"normal-equations\"", super::moments::MAX_LMAX),
        ));
    }
    let regularised = options.is_regularised();
    options.check_determined(effective)?;
    let ncomp = samples.ncomp;
    memory::check("the conjugate-gradient fit", bytes(lmax, ncomp))?;
    let (moments, rhs) = super::moments_and_rhs(samples, lmax, interrupt)?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let unregularised = FitOptions { nu: if regularised { options.nu } else { 0.0 }, ..*options };
    // Up to degree 24 the dense block is the whole matrix: one step solves the system.
    let (first, probe) = match settings.preconditioner {
        Preconditioner::Auto if lmax <= dense_degree(lmax) => (Preconditioner::LowDegreeDense, None),
        Preconditioner::Auto => (Preconditioner::Jacobi, Some(PROBE_ITERATIONS)),
        kind => (kind, None),
    };
    // The dense low-degree block needs only the moments, and one thread factors most of
    // it: built beside the operator, the other thread is not left idle.
    let low = (first == Preconditioner::LowDegreeDense).then(|| dense_degree(lmax));
    let (op, low_block) = parallel::install(|| {
        rayon::join(|| GramOperator::new(&moments, lmax), || low.map(|low| Inverse::low_block(&moments, low, &unregularised)))
    });
    let run = |inverse: &Inverse, start: Option<&[f64]>, probe: Option<usize>| {
        conjugate_gradients(&op, &unregularised, inverse, &rhs, ncomp, settings, start, probe, ERROR_TARGET, interrupt)
    };
    let mut used = first.name();
    let outcome = Inverse::build(&op, low_block, &unregularised, first)
        .and_then(|(inverse, condition)| run(&inverse, None, probe).map(|o| (o, condition, inverse)));
    let outcome = match outcome {
        Ok((probed, _, _)) if probed.handover => {
            used = "low-degree-dense after jacobi";
            let block = Inverse::low_block(&moments, dense_degree(lmax), &unregularised);
            Inverse::build(&op, Some(block), &unregularised, Preconditioner::LowDegreeDense).and_then(|(inverse, condition)| {
                run(&inverse, Some(&probed.x), None)
                    .map(|o| (Outcome { iterations: probed.iterations + o.iterations, ..o }, condition, inverse))
            })
        }
        other => other,
    };
    let (mut outcome, preconditioner_condition, inverse) = match outcome {
        Ok(triple) => triple,
        Err(ShrsError::NotPositiveDefinite { .. }) if settings.fallback => {
            let info = IterativeInfo {
                iterations: 0,
                relative_residual: f64::NAN,
                condition: f64::NAN,
                error_bound: f64::NAN,
                end_to_end_bound: f64::NAN,
                refinements: 0,
                preconditioner: used,
                fallback: Some("a preconditioner block was not positive definite".into()),
            };
            return direct(&moments, &rhs, lmax, ncomp, effective, options, info, interrupt);
        }
        Err(e) => return Err(e),
    };
    let mut end_to_end_bound = f64::NAN;
    let mut refinements = 0;
    if outcome.failure.is_none() {
        if let Some(index) = outcome.x.iter().position(|v| !v.is_finite()) {
            return Err(ShrsError::NonFiniteResult { what: "coefficient vector", index: index / ncomp });
        }
        let (mut bound, mut residual) = end_to_end(samples, &unregularised, &inverse, &rhs, &outcome, interrupt)?;
        // CG certified the system from the moments; the points' own residual `s` also holds
        // the moments' rounding. `Ĝ d = s` (the same operator and preconditioner) corrects
        // for it as the dense routes' refinement does ([`super::certify`]): on a 27,329-point
        // holed sphere at lmax 60 the bound went 2.7e-9 -> 1e-10 in one step.
        while !(bound <= PROMISE) && bound.is_finite() && refinements < MAX_REFINEMENTS {
            let correction =
                conjugate_gradients(&op, &unregularised, &inverse, &residual, ncomp, settings, None, None, CORRECTION_TARGET, interrupt)?;
            if correction.failure.is_some() {
                break;
            }
            let refined = Outcome {
                x: outcome.x.iter().zip(&correction.x).map(|(x, d)| x + d).collect(),
                iterations: outcome.iterations + correction.iterations,
                // The same M⁻¹G: both runs' Ritz values bracket its spectrum from inside.
                ritz: (outcome.ritz.0.min(correction.ritz.0), outcome.ritz.1.max(correction.ritz.1)),
                failure: None,
                handover: false,
                ..outcome
            };
            let (next_bound, next_residual) = end_to_end(samples, &unregularised, &inverse, &rhs, &refined, interrupt)?;
            outcome.iterations = refined.iterations;
            if !(next_bound < bound) {
                break;
            }
            refinements += 1;
            (outcome, bound, residual) = (refined, next_bound, next_residual);
        }
        end_to_end_bound = bound;
        if !(end_to_end_bound <= PROMISE) {
            outcome.failure = Some(format!(
                "the end-to-end bound {end_to_end_bound:.1e} on the coefficients' error (from the points' own residual) \
                 is not within the promised 1e-9"
            ));
        }
    }
    let info = IterativeInfo {
        iterations: outcome.iterations,
        relative_residual: outcome.relative_residual,
        condition: outcome.condition,
        error_bound: outcome.error_bound,
        end_to_end_bound,
        refinements,
        preconditioner: used,
        fallback: None,
    };
    // κ(G) ≤ κ(M) · κ(M⁻¹G): an upper estimate (the dense routes' is a lower one).
    let condition_estimate = preconditioner_condition * outcome.condition;
    if let Some(reason) = outcome.failure {
        if settings.fallback {
            let info = IterativeInfo { fallback: Some(reason), ..info };
            return direct(&moments, &rhs, lmax, ncomp, effective, options, info, interrupt);
        }
        return Err(ShrsError::NotConverged { iterations: outcome.iterations, relative_residual: outcome.relative_residual, reason });
    }
    Ok(Solution { coefficients: outcome.x, condition_estimate, iterative: Some(info), factor: None })
}

/// The relative error every route promises; the end-to-end bound must be within it.
pub const PROMISE: f64 = 1e-9;

/// At most this many correction solves against the points' residual: each gains the factor
/// by which the moments' rounding perturbs the system, so a third would not reach a
/// bound the first two did not.
const MAX_REFINEMENTS: usize = 2;

/// The error bound a correction solve is run to: the correction is a small part of the
/// answer, so a few digits of it shrink the points' residual as far as the moments'
/// rounding lets the next step see.
const CORRECTION_TARGET: f64 = 1e-4;

/// An end-to-end bound on the 2-norm relative error of CG's `x̃` (worst column) against
/// the exact least-squares solution `x`, `G x = AᵀWb`, `G = AᵀWA + νR`.
///
/// CG's own certificate is for the system from the moments, whose rounding (amplified by
/// κ) it cannot see, and in the preconditioner's norm. Here the residual is the points'
/// own, `s = AᵀW(b − A x̃) − νR x̃` (one synthesis, one adjoint), so `e = x̃ − x = −G⁻¹ s`
/// and, as for CG's stop, `‖e‖_M / ‖x‖_M ≤ κ(M⁻¹G) ‖s‖_M⁻¹ / ‖b‖_M⁻¹`. The 2-norm
/// follows from `‖e‖₂ ≤ ‖e‖_M / √λ_min(M)`, with `‖x‖_M` and `‖x‖₂` measured on `x̃`.
///
/// The residual's own rounding `δs = AᵀW δr` is added as the dense routes add it
/// ([`super::certify`]), in the same norms: with `‖W^½ δr‖ ≤ u ‖W^½ A x̃‖ + eps ‖W^½ b‖`
/// (`u` the synthesis' rounding), `‖M^-½AᵀW^½‖ ≤ √λ_max(M⁻¹G)` and
/// `‖W^½ A x̃‖ ≤ √λ_max(M⁻¹G) ‖x̃‖_M`, its share of `‖e‖_M / ‖x‖_M` is at most
/// `(u + eps) · κ(M⁻¹G) · max(1, ‖W^½ b‖ / ‖W^½ A x̃‖)`: the floor below which `s` is
/// rounding, not error. (Through `√(κ(M) · κ(M⁻¹G))` in the 2-norm it was 100 times larger.)
///
/// The conversion from `‖·‖_M` costs up to `√κ(M)`, so the bound is also taken in the
/// 2-norm directly and the smaller kept: `‖e‖₂ ≤ ‖s‖₂ / λmin(G) + ‖G⁻¹AᵀW^½‖ ‖W^½ δr‖`
/// with `λmin(G) ≥ λmin(M) μmin`, `‖G⁻¹AᵀW^½‖ ≤ 1 / √λmin(G)` (as `AᵀWA ⪯ G`) and
/// `‖W^½ A x̃‖ ≤ √λmax(G) ‖x̃‖`, `μ` the extreme Ritz values of `M⁻¹G` from CG's Lanczos
/// matrix (the same estimates that give CG's `κ(M⁻¹G)`). On a 118,365-point holed sphere at
/// lmax 60, ν 5e-5 the conversion alone put the bound at 9.3e-9 for a converged solve.
fn end_to_end(
    samples: &Samples<'_>,
    options: &FitOptions,
    inverse: &Inverse,
    rhs: &[f64],
    outcome: &Outcome,
    interrupt: Interrupt<'_>,
) -> Result<(f64, Vec<f64>)> {
    let (x, condition) = (&outcome.x[..], outcome.condition);
    let (ncomp, lmax) = (samples.ncomp, options.lmax);
    let fitted = crate::fit::synthesize(samples.theta, samples.phi, x, ncomp, lmax)?;
    let u = super::certify::synthesis_rounding(samples, x, &fitted, lmax)? + f64::EPSILON;
    let weighted: Vec<f64> =
        samples.values.iter().zip(&fitted).enumerate().map(|(i, (b, f))| (b - f) * samples.weights.map_or(1.0, |w| w[i / ncomp])).collect();
    // ‖W^½ b‖² and ‖W^½ A x̃‖² per component, for the rounding floor.
    let (mut bw, mut fw) = (vec![0.0; ncomp], vec![0.0; ncomp]);
    for (i, (b, f)) in samples.values.iter().zip(&fitted).enumerate() {
        let w = samples.weights.map_or(1.0, |w| w[i / ncomp]);
        bw[i % ncomp] += w * b * b;
        fw[i % ncomp] += w * f * f;
    }
    let mut s = super::adjoint(samples.theta, samples.phi, &weighted, ncomp, lmax, interrupt)?;
    for (i, v) in s.iter_mut().enumerate() {
        *v -= penalty(options, i / ncomp) * x[i];
    }
    let column_dot = |a: &[f64], b: &[f64]| {
        let mut out = vec![0.0; ncomp];
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            out[i % ncomp] += x * y;
        }
        out
    };
    let (ss, bb) = (column_dot(&s, &inverse.apply(&s, ncomp)), column_dot(rhs, &inverse.apply(rhs, ncomp)));
    let (xmx, xx, s2) = (inverse.norm_squared(x, ncomp), column_dot(x, x), column_dot(&s, &s));
    // λ(G) lies in [λmin(M) μmin, λmax(M) μmax], μ the spectrum of M⁻¹G.
    let (smallest, largest) = (inverse.lambda_min * outcome.ritz.0, inverse.lambda_max * outcome.ritz.1);
    let bound = (0..ncomp)
        .map(|c| {
            let floor = u * condition * if fw[c] > 0.0 { (bw[c] / fw[c]).sqrt().max(1.0) } else { 1.0 };
            let relative_m = if ss[c] > 0.0 { condition * (ss[c] / bb[c]).sqrt() } else { 0.0 };
            let through_m = (relative_m + floor) * (xmx[c] / inverse.lambda_min / xx[c]).sqrt();
            let direct = if smallest > 0.0 && largest.is_finite() {
                (s2[c].sqrt() / smallest + (u * (largest * xx[c]).sqrt() + f64::EPSILON * bw[c].sqrt()) / smallest.sqrt()) / xx[c].sqrt()
            } else {
                f64::INFINITY
            };
            through_m.min(direct)
        })
        .fold(0.0, f64::max);
    Ok((bound, s))
}

/// The dense solve from the same moments, for when CG cannot certify its answer.
#[allow(clippy::too_many_arguments)]
fn direct(
    moments: &[f64],
    rhs: &[f64],
    lmax: usize,
    ncomp: usize,
    effective: usize,
    options: &FitOptions,
    info: IterativeInfo,
    interrupt: Interrupt<'_>,
) -> Result<Solution> {
    let k = sh::num_coefficients(lmax);
    let gram = super::moments::gram_from_moments(moments, lmax, interrupt)?;
    let rhs = Mat::from_fn(k, ncomp, |j, c| rhs[j * ncomp + c]);
    let system = NormalEquations::from_parts(lmax, ncomp, gram, rhs, effective);
    let solution = system.solve_interruptible(options, interrupt)?;
    Ok(Solution { iterative: Some(info), ..solution })
}
