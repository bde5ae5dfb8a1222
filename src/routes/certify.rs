//! The end-to-end error bound of a fit ([`fit::Fit::error_bound`], issue 17 item 6): against
//! the exact solution of the least-squares problem, not of the system a route assembled.

use faer::Mat;

use super::{adjoint, cholesky_solve_in_place, inverse_norm1};
use crate::error::Result;
use crate::fit::{self, FitOptions, Interrupt, Samples, Solution};
use crate::{fast_sh, parallel, sh};

/// Refinement stops once the bound is this small: far inside the promised 1e-9, and a
/// step below it costs a synthesis and an adjoint for nothing the user can see.
const REFINED_ENOUGH: f64 = 1e-12;

/// At most this many refinement steps: each gains a factor `ρ` (see [`certify`]), so
/// more only help a system too ill-conditioned to bound anyway.
const MAX_REFINEMENTS: usize = 3;

/// Normwise relative rounding of the exact recurrence's synthesis `A x` (Legendre
/// recurrence, rotated cos/sin, sums over `k` terms): a few `eps`, taken generously.
const EXACT_TRANSFORM_ROUNDING: f64 = 8.0 * f64::EPSILON;

/// Points at which [`synthesis_rounding`] checks the fast synthesis against the exact one.
const ROUNDING_SAMPLE: usize = 512;

/// The fast route's measured error is taken this many times over: the sample sees only
/// some of the points.
const ROUNDING_MARGIN: f64 = 4.0;

/// The normwise relative rounding `u` of the synthesis `fitted = A x` (row-major
/// `n × ncomp`) that evaluated a fit's residuals: [`EXACT_TRANSFORM_ROUNDING`] for the
/// exact recurrence; for the fast route ([`fast_sh::auto_synthesize`]) its error measured
/// against the exact recurrence on every `n / 512`-th point, `‖δf‖ / ‖f‖` there, times
/// [`ROUNDING_MARGIN`]. Its documented worst case, `DEFAULT_TOLERANCE · √k` normwise, is
/// two to four digits above what it does, and would put the promise out of reach of
/// any fit with `κ(A)` above 1e3.
pub(crate) fn synthesis_rounding(samples: &Samples<'_>, x: &[f64], fitted: &[f64], lmax: usize) -> Result<f64> {
    let (n, ncomp) = (samples.theta.len(), samples.ncomp);
    if !fast_sh::prefer_fast(n, lmax) {
        return Ok(EXACT_TRANSFORM_ROUNDING);
    }
    let stride = n.div_ceil(ROUNDING_SAMPLE).max(1);
    let theta: Vec<f64> = samples.theta.iter().step_by(stride).copied().collect();
    let phi: Vec<f64> = samples.phi.iter().step_by(stride).copied().collect();
    let exact = fit::synthesize_with(&theta, &phi, x, ncomp, lmax, Some(0.0))?;
    let (mut error, mut norm) = (0.0, 0.0);
    for (i, e) in exact.chunks(ncomp).enumerate() {
        for (c, &e) in e.iter().enumerate() {
            let f = fitted[i * stride * ncomp + c];
            error += (f - e) * (f - e);
            norm += e * e;
        }
    }
    let measured = if norm > 0.0 { (error / norm).sqrt() } else { 0.0 };
    Ok(EXACT_TRANSFORM_ROUNDING.max(ROUNDING_MARGIN * measured))
}

/// Finish `solution` and bound its error end to end ([`fit::Fit::error_bound`]).
///
/// A route solves `Ĝ x = b̂`, where `Ĝ` is the matrix it formed (from the moments by
/// quadrature, or from rows of `A`) and carries rounding, which the condition number
/// amplifies: on the unregularised mannequin at lmax 25 the moment route was 3e-8 off the
/// exact solution. The exact solution `x` of the least-squares problem satisfies
/// `G x = AᵀWb` with `G = AᵀWA + νR`, so the error of `x̃` is `e = −G⁻¹ s` with
/// `s = AᵀW(b − A x̃) − νR x̃`: the residual of the points themselves, which
/// [`fit::finish`] has already evaluated and one adjoint sums. The correction
/// `d = Ĝ⁻¹ (s + δs)` by the route's factor, `δs` the rounding of `s`, satisfies
/// `‖e + d‖ ≤ ρ ‖e‖ + ‖Ĝ⁻¹ δs‖` with `ρ = ‖Ĝ⁻¹(G − Ĝ)‖ ≤ κ · k · eps` (a normwise backward
/// error of `k · eps` for the assembly and the factorisation, `κ` the Hager–Higham
/// estimate), so `‖e‖ ≤ (‖d‖ + ‖Ĝ⁻¹ δs‖) / (1 − ρ)`.
///
/// `‖Ĝ⁻¹ δs‖` is the floor no refinement in double precision gets below (`noise`):
/// without it the bound was `‖d‖` alone, which at the floor is rounding, not error, and
/// under-stated the truth 2.4-fold on the mannequin (6.5e-13 against 1.6e-12) and 3.5-fold
/// on a polar cap. While the bound is above `REFINED_ENOUGH` and `d` above the floor,
/// `x̃ + d` is taken (iterative refinement; each step shrinks the error by `ρ`) and the
/// residual re-evaluated, up to `MAX_REFINEMENTS` steps, keeping the best. With
/// `ρ ≥ 1/2` nothing is claimed: the bound is infinite.
///
/// CG forms no matrix: its own end-to-end bound ([`fit::IterativeInfo::end_to_end_bound`])
/// is used. The kernel form solves the dual system and keeps no factor of `G`: its bound is
/// from the penalty alone (`penalty_bound`).
pub fn certify(samples: &Samples<'_>, options: &FitOptions, solution: Solution, interrupt: Interrupt<'_>) -> Result<fit::Fit> {
    let factor = solution.factor.clone();
    let condition = solution.condition_estimate;
    let mut fit = fit::finish(samples, options, solution, interrupt)?;
    let Some(factor) = factor else {
        fit.error_bound = match fit.iterative.as_ref() {
            Some(info) => {
                fit.refinements = info.refinements;
                info.end_to_end_bound
            }
            None => penalty_bound(samples, options, &fit, interrupt)?,
        };
        return Ok(fit);
    };
    let k = factor.nrows();
    let rho = condition * k as f64 * f64::EPSILON;
    let inverse = inverse_norm1(factor.as_ref().as_ref());
    let norm = if inverse > 0.0 { condition / inverse } else { 0.0 };
    let mut best: Option<fit::Fit> = None;
    loop {
        let d = correction(samples, options, &fit, &factor, interrupt)?;
        let floor = noise(samples, options.lmax, &fit.coefficients, &fit.residuals, inverse, norm, rho)?;
        let (bound, above_floor) =
            if rho < 0.5 { bound_with(&d, &floor, &fit.coefficients, fit.ncomp, rho) } else { (f64::INFINITY, false) };
        fit.error_bound = bound;
        if let Some(previous) = best.take() {
            if !(fit.error_bound < previous.error_bound) {
                return Ok(previous);
            }
        }
        if !(fit.error_bound > REFINED_ENOUGH) || !above_floor || fit.refinements == MAX_REFINEMENTS {
            return Ok(fit);
        }
        let refined: Vec<f64> = fit.coefficients.iter().zip(&d).map(|(x, d)| x + d).collect();
        let step = Solution { coefficients: refined, condition_estimate: condition, iterative: fit.iterative.clone(), factor: None };
        let mut next = fit::finish(samples, options, step, interrupt)?;
        next.refinements = fit.refinements + 1;
        best = Some(std::mem::replace(&mut fit, next));
    }
}

/// The worst column's `(‖d_c‖ + floor_c) / ((1 − ρ) ‖x_c‖)`, and whether any column's
/// correction is above its floor (so that a refinement step can still gain).
fn bound_with(d: &[f64], floor: &[f64], x: &[f64], ncomp: usize, rho: f64) -> (f64, bool) {
    let mut worst = 0.0f64;
    let mut above = false;
    for (c, &floor) in floor.iter().enumerate().take(ncomp) {
        let norm = |v: &[f64]| v.iter().skip(c).step_by(ncomp).map(|a| a * a).sum::<f64>().sqrt();
        let (dn, xn) = (norm(d), norm(x));
        above |= dn > floor;
        let relative = if dn + floor == 0.0 { 0.0 } else { (dn + floor) / xn };
        worst = worst.max(relative / (1.0 - rho));
    }
    (worst, above)
}

/// Per column, a bound on `‖Ĝ⁻¹ δs‖₂`, the rounding of the residual `s` carried into the
/// correction (see [`certify`]).
///
/// The synthesis `A x̃` rounds normwise by `u ‖W^½A‖ ‖x̃‖` ([`synthesis_rounding`]) and
/// the subtraction from `b` by `eps ‖W^½ b‖`; the adjoint carries both into `s` through
/// `Ĝ⁻¹AᵀW^½`, whose norm is at most `√‖Ĝ⁻¹‖` (as `AᵀWA ⪯ G`), and `‖W^½A‖ ≤ √‖Ĝ‖`.
/// So the floor is `√‖Ĝ⁻¹‖ (u √‖Ĝ‖ ‖x̃‖ + eps ‖W^½ b‖)`, about `κ(A) · u` relative: the
/// limit of refinement with residuals in double precision. The adjoint's own rounding
/// acts on the residual, which is small next to `b`, and is left out: in the tests
/// (`tests/test_error_bound.py`) the bound with this floor holds with room on every route.
/// `inverse` and `norm` are the 1-norm estimates of `Ĝ⁻¹` and `Ĝ` (which bound the 2-norms
/// of a symmetric matrix), the former scaled by `1/(1 − ρ)` to stand for `G⁻¹`.
fn noise(samples: &Samples<'_>, lmax: usize, x: &[f64], residuals: &[f64], inverse: f64, norm: f64, rho: f64) -> Result<Vec<f64>> {
    let ncomp = samples.ncomp;
    let fitted: Vec<f64> = samples.values.iter().zip(residuals).map(|(b, r)| b - r).collect();
    let u = synthesis_rounding(samples, x, &fitted, lmax)?;
    let root_inverse = (inverse / (1.0 - rho).max(f64::MIN_POSITIVE)).sqrt();
    Ok((0..ncomp)
        .map(|c| {
            let xn = x.iter().skip(c).step_by(ncomp).map(|a| a * a).sum::<f64>().sqrt();
            let bn = samples
                .values
                .iter()
                .skip(c)
                .step_by(ncomp)
                .enumerate()
                .map(|(i, b)| b * b * samples.weights.map_or(1.0, |w| w[i]))
                .sum::<f64>()
                .sqrt();
            root_inverse * (u * norm.sqrt() * xn + f64::EPSILON * bn)
        })
        .collect())
}

/// A bound on the relative error of a penalised fit's coefficients from the penalty alone,
/// for a route that keeps no factor of `G = AᵀWA + D` (`D = νR`): the kernel form.
///
/// `‖e_c‖ ≤ ‖s_c‖ / λ + (u ‖W^½ A x̃_c‖ + eps ‖W^½ b_c‖) / √λ` with `s` the points'
/// residual of the normal equations ([`normal_residual`]), `λ ≤ λmin(G)` and the second
/// term the rounding floor of `s` carried through `‖G⁻¹AᵀW^½‖ ≤ 1/√λmin(G)` (as in
/// [`noise`]). Where every coefficient is penalised (the identity), `λ = min D`. Under the
/// Laplace–Beltrami penalty the constant `t = Y₀₀ 1` is free: with `τ = ‖W^½ t‖²`,
/// `g = A₁ᵀWt` (one adjoint of the weights) and `d = min D₁`, Cauchy–Schwarz gives
/// `xᵀGx ≥ (√τ x₀ + gᵀx₁/√τ)² + d ‖x₁‖²`. On the unit sphere that is at least the
/// least eigenvalue `τd / λmax` of `[[τ, −‖g‖], [−‖g‖, ‖g‖²/τ + d]]` where the square's
/// terms cannot cancel, and `dτ² / (τ² + ‖g‖²)` where they can; `λ` is the smaller. NaN
/// for an unpenalised fit, which this route never solves.
fn penalty_bound(samples: &Samples<'_>, options: &FitOptions, fit: &fit::Fit, interrupt: Interrupt<'_>) -> Result<f64> {
    if !options.is_regularised() {
        return Ok(f64::NAN);
    }
    let (ncomp, lmax) = (samples.ncomp, options.lmax);
    let penalty = |l: usize| options.nu * options.regulariser.penalty(l);
    let free = (0..=lmax).take_while(|&l| penalty(l) == 0.0).count();
    let d = (free..=lmax).map(penalty).fold(f64::INFINITY, f64::min);
    let lambda = match free {
        0 => d,
        1 => {
            let weight = |i: usize| samples.weights.map_or(1.0, |w| w[i]);
            let y00 = 1.0 / (4.0 * std::f64::consts::PI).sqrt();
            let tau: f64 = (0..samples.len()).map(|i| weight(i) * y00 * y00).sum();
            let weighted: Vec<f64> = (0..samples.len()).map(|i| weight(i) * y00).collect();
            let g = adjoint(samples.theta, samples.phi, &weighted, 1, lmax, interrupt)?;
            let g2: f64 = g[1..].iter().map(|v| v * v).sum();
            let (a, c) = (tau, g2 / tau + d);
            let largest = 0.5 * (a + c + ((a - c) * (a - c) + 4.0 * g2).sqrt());
            // Where gᵀx₁ can cancel √τ x₀ entirely the square is 0 and d ‖x₁‖² is left,
            // with ‖x₁‖² ≥ τ² / (τ² + ‖g‖²) there.
            (tau * d / largest).min(d * tau * tau / (tau * tau + g2))
        }
        _ => return Ok(f64::NAN),
    };
    if !(lambda > 0.0) {
        return Ok(f64::INFINITY);
    }
    let s = normal_residual(samples, options, fit, lmax, interrupt)?;
    let fitted: Vec<f64> = samples.values.iter().zip(&fit.residuals).map(|(b, r)| b - r).collect();
    let u = synthesis_rounding(samples, &fit.coefficients, &fitted, lmax)?;
    let column = |v: &[f64], c: usize, weighted: bool| {
        v.iter()
            .skip(c)
            .step_by(ncomp)
            .enumerate()
            .map(|(i, a)| a * a * if weighted { samples.weights.map_or(1.0, |w| w[i]) } else { 1.0 })
            .sum::<f64>()
            .sqrt()
    };
    Ok((0..ncomp)
        .map(|c| {
            let floor = (u * column(&fitted, c, true) + f64::EPSILON * column(samples.values, c, true)) / lambda.sqrt();
            let error = column(&s, c, false) / lambda + floor;
            let norm = column(&fit.coefficients, c, false);
            if error == 0.0 {
                0.0
            } else {
                error / norm
            }
        })
        .fold(0.0, f64::max))
}

/// `s = AᵀW(b − A x) − νR x` from `fit`'s residuals (row-major `k × ncomp`): the normal
/// equations' residual at the fit's coefficients, `−G e` for their error `e`.
fn normal_residual(samples: &Samples<'_>, options: &FitOptions, fit: &fit::Fit, lmax: usize, interrupt: Interrupt<'_>) -> Result<Vec<f64>> {
    let ncomp = samples.ncomp;
    let weighted: Vec<f64> = match samples.weights {
        Some(w) => fit.residuals.chunks(ncomp).zip(w).flat_map(|(r, &w)| r.iter().map(move |v| v * w)).collect(),
        None => fit.residuals.clone(),
    };
    let mut s = adjoint(samples.theta, samples.phi, &weighted, ncomp, lmax, interrupt)?;
    if options.is_regularised() {
        for (i, v) in s.iter_mut().enumerate() {
            *v -= options.nu * options.regulariser.penalty(sh::degree(i / ncomp)) * fit.coefficients[i];
        }
    }
    Ok(s)
}

/// `Ĝ⁻¹ s`, `s` the normal equations' residual at `fit` ([`normal_residual`]).
fn correction(
    samples: &Samples<'_>,
    options: &FitOptions,
    fit: &fit::Fit,
    factor: &Mat<f64>,
    interrupt: Interrupt<'_>,
) -> Result<Vec<f64>> {
    let (ncomp, k) = (samples.ncomp, factor.nrows());
    let s = normal_residual(samples, options, fit, sh::degree(k - 1), interrupt)?;
    let mut d = Mat::from_fn(k, ncomp, |j, c| s[j * ncomp + c]);
    parallel::install(|| cholesky_solve_in_place(factor.as_ref(), d.as_mut(), parallel::faer_par()));
    Ok((0..k * ncomp).map(|i| d[(i / ncomp, i % ncomp)]).collect())
}
