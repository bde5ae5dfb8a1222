//! The kernel (dual) form of the penalised fit, for fewer points than coefficients.
//!
//! Split `A = [T, A₁]` into the unpenalised columns `T` (the constant `Y₀₀` under the
//! Laplace–Beltrami penalty; none under the identity penalty) and the rest, with
//! `D₁ = ν R₁ > 0`. With `c = W (b − A x)` the weighted residual, the normal equations
//! `(AᵀWA + D) x = AᵀWb` say `D₁ x₁ = A₁ᵀ c` and `Tᵀ c = 0`, so
//!
//! `(K + W⁻¹) c + T x₀ = b`, `Tᵀ c = 0`, with `K = A₁ D₁⁻¹ A₁ᵀ` (n × n),
//!
//! and by the addition theorem `K_ij = Σ_l (2l+1) / (4π ν R_l) · P_l(u_i · u_j)`: no basis
//! matrix is ever formed. One Cholesky of `K + W⁻¹` and a block elimination for `x₀` give
//! `c`; then `x₁ = D₁⁻¹ A₁ᵀ c`. This is a spherical smoothing spline (Wahba 1981)
//! truncated at lmax. Points with zero weight do not enter the system at all.

use faer::Mat;

use crate::error::{Result, ShrsError};
use crate::fit::{FitOptions, Interrupt, Regulariser, Samples, Solution};
use crate::memory;
use crate::parallel;
use crate::sh;
use std::f64::consts::PI;

/// Whether the kernel form solves this problem: it needs every penalised coefficient to
/// carry a positive penalty.
pub fn applies(options: &FitOptions) -> bool {
    options.is_regularised()
}

/// Bytes the kernel form needs for `n` weighted points: the larger of its two phases, the
/// `n × n` kernel (factored in place) and, once that is freed, the adjoint that maps the
/// dual variables to coefficients, which at high degree needs more than a small kernel.
pub fn bytes(n: usize, lmax: usize, ncomp: usize) -> u64 {
    let k = sh::num_coefficients(lmax) as u128;
    let vectors = memory::f64_bytes(n as u128 * (6 + 2 * ncomp as u128) + k * ncomp as u128);
    let kernel = memory::f64_bytes(n as u128 * n as u128);
    kernel.max(crate::fast_sh::auto_adjoint_bytes(n, lmax, ncomp)).saturating_add(vectors)
}

/// Solve the penalised fit of `samples` in kernel form.
pub fn solve(samples: &Samples<'_>, options: &FitOptions, interrupt: Interrupt<'_>) -> Result<Solution> {
    options.validate()?;
    if !applies(options) {
        return Err(ShrsError::param("solver", "\"kernel-form\" needs nu > 0 and a regulariser other than \"none\""));
    }
    samples.validate()?;
    let lmax = options.lmax;
    let ncomp = samples.ncomp;
    let kept: Vec<usize> = match samples.weights {
        Some(w) => (0..samples.len()).filter(|&i| w[i] > 0.0).collect(),
        None => (0..samples.len()).collect(),
    };
    let n = kept.len();
    let k = sh::num_coefficients(lmax);
    if n == 0 {
        return Err(ShrsError::EmptyInput { what: "set of points with positive weight" });
    }
    memory::check("the kernel matrix of this fit", bytes(n, lmax, ncomp))?;
    let theta: Vec<f64> = kept.iter().map(|&i| samples.theta[i]).collect();
    let phi: Vec<f64> = kept.iter().map(|&i| samples.phi[i]).collect();
    let directions: Vec<[f64; 3]> = theta
        .iter()
        .zip(&phi)
        .map(|(&t, &p)| {
            let (st, ct) = t.sin_cos();
            let (sp, cp) = p.sin_cos();
            [st * cp, st * sp, ct]
        })
        .collect();
    let constant_free = options.regulariser == Regulariser::LaplaceBeltrami;
    let first = usize::from(constant_free);
    // Σ_l coefficient[l] P_l(x): the degree-l weight of the kernel.
    let coefficient: Vec<f64> = (0..=lmax)
        .map(|l| if l < first { 0.0 } else { (2 * l + 1) as f64 / (4.0 * PI * options.nu * options.regulariser.penalty(l)) })
        .collect();
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }

    // The lower triangle only: the blocked factorisation reads nothing else and leaves the
    // strict upper triangle as it was, zero, so its result is the factor itself.
    let mut system = Mat::<f64>::zeros(n, n);
    super::fill_columns(system.as_mut(), lmax + 1, interrupt, |j, column| {
        let uj = directions[j];
        let rows = &mut column[j..];
        for (tile, out) in rows.chunks_mut(TILE).enumerate() {
            let start = j + tile * TILE;
            let mut x = [0.0; TILE];
            for (t, xv) in x.iter_mut().enumerate().take(out.len()) {
                let ui = directions[start + t];
                *xv = (ui[0] * uj[0] + ui[1] * uj[1] + ui[2] * uj[2]).clamp(-1.0, 1.0);
            }
            kernel_tile(&coefficient, &x, out);
        }
    })?;
    for (i, &p) in kept.iter().enumerate() {
        system[(i, i)] += samples.weights.map_or(1.0, |w| 1.0 / w[p]);
    }
    // The 1-norm of the matrix, for the condition estimate, before the factor overwrites it.
    let norm1 = super::symmetric_norm1(system.as_ref());
    let factor = crate::fit::cholesky_with(system, interrupt, |pivot| ShrsError::NotPositiveDefinite { pivot, degree: 0, k: n })?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let (condition, residual_weights, ratios) = parallel::install(|| -> Result<(f64, Mat<f64>, Vec<f64>)> {
        let par = parallel::faer_par();
        let factor = factor.as_ref();
        let mut y = Mat::from_fn(n, ncomp, |i, c| samples.values[kept[i] * ncomp + c]);
        super::cholesky_solve_in_place(factor, y.as_mut(), par);
        let mut ratios = vec![0.0; ncomp];
        if constant_free {
            // Block elimination with T = Y₀₀·1 and z = M⁻¹1: c = y − (Y₀₀x₀) z, and Tᵀc = 0
            // fixes Y₀₀x₀ = 1ᵀy / 1ᵀz.
            let mut z = Mat::from_fn(n, 1, |_, _| 1.0);
            super::cholesky_solve_in_place(factor, z.as_mut(), par);
            let tz: f64 = (0..n).map(|i| z[(i, 0)]).sum();
            for c in 0..ncomp {
                let ty: f64 = (0..n).map(|i| y[(i, c)]).sum();
                let ratio = ty / tz;
                ratios[c] = ratio;
                for i in 0..n {
                    y[(i, c)] -= ratio * z[(i, 0)];
                }
            }
        }
        Ok((super::condition_estimate(factor, norm1), y, ratios))
    })?;
    // Freed before the adjoint: the route's memory estimate counts on it.
    drop(factor);
    let c: Vec<f64> = (0..n).flat_map(|i| (0..ncomp).map(move |cc| (i, cc))).map(|(i, cc)| residual_weights[(i, cc)]).collect();
    let mut coefficients = super::adjoint(&theta, &phi, &c, ncomp, lmax, interrupt)?;
    for j in 0..k {
        let l = sh::degree(j);
        if l < first {
            continue;
        }
        let d = options.nu * options.regulariser.penalty(l);
        coefficients[j * ncomp..(j + 1) * ncomp].iter_mut().for_each(|v| *v /= d);
    }
    if constant_free {
        let y00 = 1.0 / (4.0 * PI).sqrt();
        for (cc, ratio) in ratios.iter().enumerate() {
            coefficients[cc] = ratio / y00;
        }
    }
    if let Some(index) = coefficients.iter().position(|v| !v.is_finite()) {
        return Err(ShrsError::NonFiniteResult { what: "coefficient vector", index: index / ncomp });
    }
    Ok(Solution { coefficients, condition_estimate: condition, iterative: None, factor: None })
}

const TILE: usize = 64;

/// `out[t] = Σ_l coefficient[l] P_l(x[t])` by Bonnet's recurrence, vectorised across the
/// tile.
#[inline]
fn kernel_tile(coefficient: &[f64], x: &[f64; TILE], out: &mut [f64]) {
    let lmax = coefficient.len() - 1;
    let mut previous = [1.0; TILE];
    let mut current = *x;
    let mut sum = [0.0; TILE];
    for t in 0..TILE {
        sum[t] = coefficient[0] + if lmax >= 1 { coefficient[1] * x[t] } else { 0.0 };
    }
    for (l, &weight) in coefficient.iter().enumerate().skip(2) {
        let lf = l as f64;
        let (a, b) = ((2.0 * lf - 1.0) / lf, (lf - 1.0) / lf);
        for t in 0..TILE {
            let next = a * x[t] * current[t] - b * previous[t];
            previous[t] = current[t];
            current[t] = next;
            sum[t] += weight * next;
        }
    }
    let len = out.len();
    out.copy_from_slice(&sum[..len]);
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;
    use crate::fit::{self, NormalEquations};

    #[test]
    fn kernel_form_matches_the_reference_for_both_penalties_with_and_without_weights() {
        let lmax = 20; // k = 441 > n = 300
        let (theta, phi) = directions(300, 2);
        let radii = radii(&theta, &phi);
        let weights: Vec<f64> = (0..300).map(|i| if i % 37 == 0 { 0.0 } else { 0.1 + ((i * 11) % 9) as f64 / 3.0 }).collect();
        for weighted in [false, true] {
            let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: 1, weights: weighted.then_some(&weights[..]) };
            let reference = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
            for (regulariser, nu) in
                [(Regulariser::LaplaceBeltrami, 5e-5), (Regulariser::LaplaceBeltrami, 1e-2), (Regulariser::Identity, 1e-3)]
            {
                let options = FitOptions { lmax, nu, regulariser };
                let want = reference.solve(&options).unwrap().coefficients;
                let got = solve(&samples, &options, &fit::never).unwrap().coefficients;
                let diff = relative_difference(&got, &want);
                assert!(diff < 1e-9, "{regulariser:?} nu={nu} weighted={weighted}: {diff}");
            }
        }
    }

    #[test]
    fn kernel_form_residuals_are_the_scaled_dual_variables() {
        // With unit weights the residuals b − Ax equal c, and Tᵀc = 0: they sum to zero.
        let lmax = 15;
        let (theta, phi) = directions(150, 4);
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax, nu: 1e-4, regulariser: Regulariser::LaplaceBeltrami };
        let solution = solve(&samples, &options, &fit::never).unwrap();
        let result = fit::finish(&samples, &options, solution, &fit::never).unwrap();
        let total: f64 = result.residuals.iter().sum();
        assert!(total.abs() < 1e-10 * radii.len() as f64, "{total}");
    }

    #[test]
    fn kernel_form_fits_several_components() {
        let lmax = 10;
        let (theta, phi) = directions(80, 9);
        let values: Vec<f64> = theta.iter().zip(&phi).flat_map(|(t, p)| [t.cos(), p.sin() * t.sin()]).collect();
        let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 2, weights: None };
        let options = FitOptions { lmax, nu: 1e-3, regulariser: Regulariser::LaplaceBeltrami };
        let want = primal(&samples, &options);
        let got = solve(&samples, &options, &fit::never).unwrap().coefficients;
        assert!(relative_difference(&got, &want) < 1e-9);
    }

    #[test]
    fn kernel_form_stops_when_interrupted_while_filling_or_factorising() {
        // 600 points at lmax 40: poll 0 is before the fill, 1 inside it, and 2 to 5 are in
        // the blocked factorisation's three panels.
        let (theta, phi) = directions(600, 3);
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax: 40, nu: 1e-4, regulariser: Regulariser::LaplaceBeltrami };
        let uninterrupted = solve(&samples, &options, &fit::never).unwrap();
        for stop_at in 0..6 {
            let polls = std::sync::atomic::AtomicUsize::new(0);
            let interrupt = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= stop_at;
            assert_eq!(solve(&samples, &options, &interrupt).unwrap_err(), ShrsError::Interrupted, "poll {stop_at}");
        }
        assert!(uninterrupted.coefficients.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn kernel_form_refuses_an_unpenalised_fit() {
        let (theta, phi) = directions(10, 1);
        let radii = vec![1.0; 10];
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax: 4, nu: 0.0, regulariser: Regulariser::LaplaceBeltrami };
        assert!(matches!(solve(&samples, &options, &fit::never), Err(ShrsError::InvalidParameter { name: "solver", .. })));
    }
}
