//! Series at directions and `Aᵀv` with their argument checks, in units of the largest value (no overflow near 1e308), by the exact or the fast route.

use super::*;

/// Evaluate `ncomp` series (row-major `k × ncomp` coefficients) at every direction, in
/// parallel. Returns row-major `n × ncomp`. Large problems take the fast route
/// ([`crate::fast_sh`]) at its default tolerance; small ones, and every call when
/// `SHRS_EXACT_SH=1`, the exact recurrence.
pub fn synthesize(theta: &[f64], phi: &[f64], coefficients: &[f64], ncomp: usize, lmax: usize) -> Result<Vec<f64>> {
    synthesize_with(theta, phi, coefficients, ncomp, lmax, None)
}

/// [`synthesize`] with an explicit `tolerance`: `Some(0.0)` for the exact recurrence,
/// `Some(ε)` for the fast route to `ε` ([`crate::fast_sh`]), `None` to let the size
/// decide.
pub fn synthesize_with(
    theta: &[f64],
    phi: &[f64],
    coefficients: &[f64],
    ncomp: usize,
    lmax: usize,
    tolerance: Option<f64>,
) -> Result<Vec<f64>> {
    check_directions(theta, phi, lmax)?;
    let k = sh::num_coefficients(lmax);
    if ncomp == 0 || coefficients.len() != k * ncomp {
        return Err(ShrsError::param(
            "coefficients",
            format!("{} values do not make a ({k}, {ncomp}) array for lmax {lmax}", coefficients.len()),
        ));
    }
    memory::check("the evaluated values", memory::f64_bytes(theta.len() as u128 * ncomp as u128))?;
    // Summed in units of the largest coefficient: a series of a mesh near 1e308 would
    // otherwise overflow in its partial sums (the exact power of two keeps the bits).
    let scale = unit_scale(coefficients.iter().copied());
    let scaled: Vec<f64>;
    let coefficients = if scale == 1.0 {
        coefficients
    } else {
        scaled = coefficients.iter().map(|c| c / scale).collect();
        &scaled
    };
    let mut values = match tolerance {
        None => crate::fast_sh::auto_synthesize(theta, phi, coefficients, ncomp, lmax),
        Some(tolerance) => crate::fast_sh::synthesize(theta, phi, coefficients, ncomp, lmax, tolerance),
    }?;
    if scale != 1.0 {
        values.iter_mut().for_each(|v| *v *= scale);
    }
    Ok(values)
}

/// `Aᵀ V` for row-major `n × ncomp` values: the row-major `k × ncomp` sums
/// `Σ_i Y_j(θ_i, φ_i) V_ic`, checked like [`synthesize_with`], with the same meaning of
/// `tolerance`.
pub fn adjoint_with(
    theta: &[f64],
    phi: &[f64],
    values: &[f64],
    ncomp: usize,
    lmax: usize,
    tolerance: Option<f64>,
    interrupt: Interrupt<'_>,
) -> Result<Vec<f64>> {
    check_directions(theta, phi, lmax)?;
    if ncomp == 0 || values.len() != theta.len() * ncomp {
        return Err(ShrsError::param("values", format!("{} values do not make a ({}, {ncomp}) array", values.len(), theta.len())));
    }
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(ShrsError::NonFiniteInput { what: "values", index });
    }
    match tolerance {
        None => crate::fast_sh::auto_adjoint(theta, phi, values, ncomp, lmax, interrupt),
        Some(tolerance) => crate::fast_sh::adjoint(theta, phi, values, ncomp, lmax, tolerance, interrupt),
    }
}

/// Matching, finite directions and a supported degree (checked first, since (lmax + 1)²
/// overflows for absurd degrees).
pub(super) fn check_directions(theta: &[f64], phi: &[f64], lmax: usize) -> Result<()> {
    if theta.len() != phi.len() {
        return Err(ShrsError::LengthMismatch { what: "phi", got: phi.len(), expected: theta.len() });
    }
    if lmax > MAX_LMAX {
        return Err(ShrsError::param("lmax", format!("{lmax} is above the supported maximum {MAX_LMAX}")));
    }
    for (what, data) in [("theta", theta), ("phi", phi)] {
        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
            return Err(ShrsError::NonFiniteInput { what, index });
        }
    }
    Ok(())
}

/// The dense basis matrix `A_ij = Y_j(θ_i, φ_i)`, row-major `n × k`, built in parallel.
pub fn basis_matrix(theta: &[f64], phi: &[f64], lmax: usize) -> Result<Vec<f64>> {
    check_directions(theta, phi, lmax)?;
    let k = sh::num_coefficients(lmax);
    memory::check("the basis matrix", memory::f64_bytes(theta.len() as u128 * k as u128))?;
    let legendre = Legendre::new(lmax);
    let mut out = vec![0.0; theta.len() * k];
    parallel::install(|| {
        out.par_chunks_mut(k)
            .enumerate()
            .for_each_init(|| vec![0.0; lmax + 1], |scratch, (i, row)| sh::fill_row(&legendre, theta[i], phi[i], row, scratch))
    });
    Ok(out)
}
