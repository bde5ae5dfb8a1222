//! Fast SH synthesis and its adjoint at scattered directions, without the `n × k` matrix:
//! `O(lmax³ + lmax² log lmax + n·w²)` instead of the recurrence's `O(n·lmax²)`.
//!
//! The route ducc0 takes (Reinecke et al.), built on our own basis:
//! 1. [`torus`]: the series' exact 2-D Fourier coefficients on the torus `θ, φ ∈ [0, 2π)`
//!    from the Legendre recurrence on `2·lmax + 2` rings and an FFT;
//! 2. [`nufft`]: a type-2 non-uniform FFT from those modes to the directions, with the
//!    "exponential of semicircle" kernel ([`kernel`]) on a grid oversampled twice.
//!
//! The adjoint `Aᵀv` runs the exact adjoints backwards: type-1 NUFFT, FFT, Legendre.
//!
//! # Accuracy
//! The only approximation is the NUFFT's kernel. For a `tolerance` `ε`, the kernel is
//! `w = ⌈log10(10/ε)⌉ + 1` cells wide (at most 16, so `ε ≥` [`MIN_TOLERANCE`]), and the
//! documented, tested guarantee (`tests/test_fast_sh.py`, and this module's tests) is
//!
//! * synthesis: `max_i |f̃_i − f_i| ≤ ε · ‖x‖₂ · √(k / 4π)` per component, where
//!   `‖x‖₂ √(k/4π)` bounds `max |f|` over the sphere (Cauchy–Schwarz and the addition
//!   theorem `Σ_j Y_j² = k/4π`);
//! * adjoint: `max_j |c̃_j − c_j| ≤ ε · ‖v‖₁ · √(k / 4π)`, where `‖v‖₁ √(k/4π)` bounds
//!   every `|Σ_i Y_j(θ_i, φ_i) v_i|` the same way.
//!
//! Measured errors are one to three digits below these bounds.

pub mod kernel;
pub mod nufft;
pub mod torus;

use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rustfft::FftPlanner;

use crate::error::{Result, ShrsError};
use crate::fit::Interrupt;
use crate::{memory, parallel, sh};

pub use kernel::MAX_WIDTH;

/// The tightest tolerance the widest kernel reaches.
pub const MIN_TOLERANCE: f64 = 1e-14;

/// The tolerance [`auto_synthesize`] and [`auto_adjoint`] use: tight enough that a fit's
/// coefficients and residuals stay exact to 1e-9 relative (kernel width 15).
pub const DEFAULT_TOLERANCE: f64 = 1e-13;

/// The cost model that decides between the routes: seconds per point × coefficient of the
/// exact batched recurrence, per point of the NUFFT's gather or scatter (kernel width
/// 15), and per `(lmax + 8)³` of the fixed work (Legendre rings, FFTs). Measured on the
/// 2-core development machine (`docs/performance.md`); only their ratios matter.
mod cost {
    pub const EXACT_PER_TERM: f64 = 0.6e-9;
    pub const FAST_PER_POINT: f64 = 250e-9;
    pub const FAST_PER_CUBE: f64 = 4e-9;
}

/// The environment variable that forces the exact recurrence everywhere when set to `1`.
pub const EXACT_ENV: &str = "SHRS_EXACT_SH";

/// A torus transform and NUFFT plan for one degree and kernel width.
pub struct Plan {
    lmax: usize,
    width: usize,
    torus: torus::Torus,
    nufft: nufft::Nufft,
}

impl Plan {
    /// The plan for degree `lmax` and kernel `width`, reused across calls.
    pub fn get(lmax: usize, width: usize) -> Arc<Plan> {
        static CACHE: OnceLock<Mutex<Vec<Arc<Plan>>>> = OnceLock::new();
        let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
        let mut plans = cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(index) = plans.iter().position(|p| p.lmax == lmax && p.width == width) {
            let plan = plans.remove(index);
            plans.push(plan.clone());
            return plan;
        }
        let mut planner = FftPlanner::new();
        let plan = Arc::new(Plan {
            lmax,
            width,
            torus: torus::Torus::new(lmax, &mut planner),
            nufft: nufft::Nufft::new(lmax, width, &mut planner),
        });
        // A few degrees at once: a fit's own degree and twice it (the moments).
        if plans.len() >= 4 {
            plans.remove(0);
        }
        plans.push(plan.clone());
        plan
    }
}

/// Check `tolerance` and return the kernel width for it.
pub fn width_for(tolerance: f64) -> Result<usize> {
    if !(tolerance.is_finite() && tolerance >= MIN_TOLERANCE && tolerance < 1.0) {
        return Err(ShrsError::param(
            "tolerance",
            format!(
                "{tolerance} is outside [{MIN_TOLERANCE:e}, 1): the kernel reaches no tighter than \
                 {MIN_TOLERANCE:e}; pass 0 for the exact recurrence"
            ),
        ));
    }
    Ok(kernel::Kernel::width_for(tolerance))
}

fn check_memory(plan: &Plan, n: usize, ncomp: usize, spread: bool) -> Result<()> {
    let grids = if spread { parallel::num_threads() as u64 + 1 } else { 1 };
    let side = (2 * plan.lmax + 1) as u64;
    let bytes = grids * ncomp as u64 * plan.nufft.grid_bytes()
        + 16 * side * side * ncomp as u64 * 3
        + memory::f64_bytes(n as u128 * (2 * ncomp as u128 + 3));
    memory::check("the fast synthesis grids", bytes)
}

fn check_shapes(what: &str, theta: &[f64], phi: &[f64], values: usize, per: usize, ncomp: usize) -> Result<()> {
    if phi.len() != theta.len() || values != per * ncomp || ncomp == 0 {
        return Err(ShrsError::Internal(format!(
            "fast {what} called with {} thetas, {} phis, {values} values for {ncomp} components",
            theta.len(),
            phi.len()
        )));
    }
    Ok(())
}

/// Evaluate `ncomp` series (row-major `k × ncomp` coefficients) at every direction to
/// `tolerance` (see the module docs); returns row-major `n × ncomp`. `tolerance = 0`
/// runs the exact recurrence ([`crate::routes::batch::synthesize`]).
pub fn synthesize(theta: &[f64], phi: &[f64], coefficients: &[f64], ncomp: usize, lmax: usize, tolerance: f64) -> Result<Vec<f64>> {
    check_shapes("synthesis", theta, phi, coefficients.len(), sh::num_coefficients(lmax), ncomp)?;
    if tolerance == 0.0 {
        return Ok(crate::routes::batch::synthesize(theta, phi, coefficients, ncomp, lmax));
    }
    let plan = Plan::get(lmax, width_for(tolerance)?);
    check_memory(&plan, theta.len(), ncomp, false)?;
    Ok(parallel::install(|| {
        // The points' sort and the grids are independent, and neither keeps every thread
        // busy throughout (short serial steps, small FFT batches): side by side.
        let (points, grids) = rayon::join(
            || plan.nufft.points(theta, phi),
            || {
                let modes = plan.torus.modes(coefficients, ncomp);
                modes.par_iter().map(|m| plan.nufft.grid(m)).collect::<Vec<Vec<f64>>>()
            },
        );
        plan.nufft.gather(&grids, &points)
    }))
}

/// `Aᵀ V` for row-major `n × ncomp` values `V` to `tolerance` (see the module docs);
/// returns row-major `k × ncomp`. `tolerance = 0` runs the exact recurrence
/// ([`crate::routes::batch::adjoint`]).
pub fn adjoint(
    theta: &[f64],
    phi: &[f64],
    values: &[f64],
    ncomp: usize,
    lmax: usize,
    tolerance: f64,
    interrupt: Interrupt<'_>,
) -> Result<Vec<f64>> {
    check_shapes("adjoint", theta, phi, values.len(), theta.len(), ncomp)?;
    if tolerance == 0.0 {
        return crate::routes::batch::adjoint(theta, phi, values, ncomp, lmax, interrupt);
    }
    let plan = Plan::get(lmax, width_for(tolerance)?);
    check_memory(&plan, theta.len(), ncomp, true)?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let grids = parallel::install(|| {
        let points = plan.nufft.points(theta, phi);
        plan.nufft.spread(values, ncomp, &points)
    });
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    Ok(parallel::install(|| {
        let modes: Vec<_> = grids.iter().map(|g| plan.nufft.modes(g)).collect();
        plan.torus.adjoint(&modes)
    }))
}

/// `Aᵀ V` for several blocks of values, each at its own degree, from one spreading pass
/// at the highest of them: `blocks[b] = (values, ncomp, lmax)`, returns one row-major
/// `k_b × ncomp_b` result per block, each within the same bound as [`adjoint`].
///
/// A fit needs the weights' moments at degree `2·lmax` and `AᵀWb` at `lmax` at the same
/// points. Spreading both at once computes each point's kernel weights and the sort once;
/// a lower-degree block then keeps only its own torus modes, which are the same exact
/// sums the degree-`lmax_b` plan would approximate, to the same tolerance.
pub fn adjoint_blocks(
    theta: &[f64],
    phi: &[f64],
    blocks: &[(&[f64], usize, usize)],
    tolerance: f64,
    interrupt: Interrupt<'_>,
) -> Result<Vec<Vec<f64>>> {
    let n = theta.len();
    for &(values, ncomp, _) in blocks {
        check_shapes("adjoint", theta, phi, values.len(), n, ncomp)?;
    }
    let (Some(top), true) = (blocks.iter().map(|b| b.2).max(), tolerance > 0.0) else {
        return blocks.iter().map(|&(values, ncomp, lmax)| adjoint(theta, phi, values, ncomp, lmax, tolerance, interrupt)).collect();
    };
    let width = width_for(tolerance)?;
    let plan = Plan::get(top, width);
    let total: usize = blocks.iter().map(|b| b.1).sum();
    check_memory(&plan, n, total, true)?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let grids = parallel::install(|| {
        let (combined, points) = rayon::join(
            || {
                let mut combined = vec![0.0; n * total];
                combined.par_chunks_mut(total).enumerate().for_each(|(i, row)| {
                    let mut at = 0;
                    for &(values, ncomp, _) in blocks {
                        row[at..at + ncomp].copy_from_slice(&values[i * ncomp..(i + 1) * ncomp]);
                        at += ncomp;
                    }
                });
                combined
            },
            || plan.nufft.points(theta, phi),
        );
        plan.nufft.spread(&combined, total, &points)
    });
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    Ok(parallel::install(|| {
        let modes: Vec<_> = grids.par_iter().map(|g| plan.nufft.modes(g)).collect();
        let mut at = 0;
        blocks
            .iter()
            .map(|&(_, ncomp, lmax)| {
                let own: Vec<_> = modes[at..at + ncomp].iter().map(|m| crop_modes(m, top, lmax)).collect();
                at += ncomp;
                Plan::get(lmax, width).torus.adjoint(&own)
            })
            .collect()
    }))
}

/// [`adjoint_blocks`] by whichever route is faster: one fast pass at
/// [`DEFAULT_TOLERANCE`] when the fast route serves every block's degree, else each block
/// by [`auto_adjoint`].
pub fn auto_adjoint_blocks(
    theta: &[f64],
    phi: &[f64],
    blocks: &[(&[f64], usize, usize)],
    interrupt: Interrupt<'_>,
) -> Result<Vec<Vec<f64>>> {
    if blocks.iter().all(|&(_, _, lmax)| prefer_fast(theta.len(), lmax)) {
        return adjoint_blocks(theta, phi, blocks, DEFAULT_TOLERANCE, interrupt);
    }
    blocks.iter().map(|&(values, ncomp, lmax)| auto_adjoint(theta, phi, values, ncomp, lmax, interrupt)).collect()
}

/// The torus modes `|p|, |q| ≤ lmax` out of the array for `|p|, |q| ≤ top` (row `q`).
fn crop_modes(modes: &[rustfft::num_complex::Complex64], top: usize, lmax: usize) -> Vec<rustfft::num_complex::Complex64> {
    let (big, side, offset) = (2 * top + 1, 2 * lmax + 1, top - lmax);
    (0..side).flat_map(|row| modes[(row + offset) * big + offset..(row + offset) * big + offset + side].iter().copied()).collect()
}

/// Estimated single-thread seconds of one synthesis or adjoint at `n` directions and
/// degree `lmax`, by the exact and the fast route.
fn estimates(n: usize, lmax: usize) -> (f64, f64) {
    let (n, k, l) = (n as f64, sh::num_coefficients(lmax) as f64, lmax as f64 + 8.0);
    (n * k * cost::EXACT_PER_TERM, n * cost::FAST_PER_POINT + l * l * l * cost::FAST_PER_CUBE)
}

/// Whether the fast route should serve `n` directions at degree `lmax`: it is not forced
/// off by [`EXACT_ENV`] and the cost model puts it at least 20% ahead. Below about
/// lmax 17 it never is: the recurrence's whole per-point cost is below the kernel's.
pub fn prefer_fast(n: usize, lmax: usize) -> bool {
    let forced_exact = std::env::var(EXACT_ENV).map(|v| v.trim() == "1").unwrap_or(false);
    let (exact, fast) = estimates(n, lmax);
    !forced_exact && exact > 1.2 * fast
}

/// Estimated single-thread seconds of [`auto_synthesize`] or [`auto_adjoint`] for one
/// component, for the fit dispatcher's cost model.
pub fn auto_seconds(n: usize, lmax: usize) -> f64 {
    let (exact, fast) = estimates(n, lmax);
    if prefer_fast(n, lmax) {
        fast
    } else {
        exact
    }
}

/// Synthesis by whichever route is faster for the size, at [`DEFAULT_TOLERANCE`].
pub fn auto_synthesize(theta: &[f64], phi: &[f64], coefficients: &[f64], ncomp: usize, lmax: usize) -> Result<Vec<f64>> {
    let tolerance = if prefer_fast(theta.len(), lmax) { DEFAULT_TOLERANCE } else { 0.0 };
    synthesize(theta, phi, coefficients, ncomp, lmax, tolerance)
}

/// The adjoint by whichever route is faster for the size, at [`DEFAULT_TOLERANCE`].
pub fn auto_adjoint(theta: &[f64], phi: &[f64], values: &[f64], ncomp: usize, lmax: usize, interrupt: Interrupt<'_>) -> Result<Vec<f64>> {
    let tolerance = if prefer_fast(theta.len(), lmax) { DEFAULT_TOLERANCE } else { 0.0 };
    adjoint(theta, phi, values, ncomp, lmax, tolerance, interrupt)
}

#[cfg(test)]
mod tests;
