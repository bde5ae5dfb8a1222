//! Fast SH synthesis and its adjoint at scattered directions, without the `n × k` matrix:
//! `O(lmax³ + lmax² log lmax + n·w²)` instead of the recurrence's `O(n·lmax²)`.
//!
//! The route ducc0 takes (Reinecke et al.), built on our own basis:
//! 1. [`torus`]: the series' exact 2-D Fourier coefficients on the torus `θ, φ ∈ [0, 2π)`
//!    from the Legendre recurrence on `2·lmax + 2` rings and an FFT;
//! 2. [`nufft`]: a type-2 non-uniform FFT from those modes to the directions, with the
//!    "exponential of semicircle" kernel ([`kernel`]) on a grid oversampled twice.
//!
//! The adjoint `Aᵀv` runs the exact adjoints backwards: type-1 NUFFT, FFT, Legendre. With
//! many more points than grid cells it spreads onto a grid oversampled four times
//! instead, where a kernel three cells narrower meets its bound: 12 × 12 multiply-adds
//! per point instead of 15 × 16, for FFTs four times the size ([`adjoint_layout`]).
//!
//! # Accuracy
//! The only approximation is the NUFFT's kernel. For a `tolerance` `ε ≥`
//! [`MIN_TOLERANCE`], the kernel is `w = ⌈log10(10/ε)⌉ + 1` cells wide (the adjoint's on
//! the wider grid: [`kernel::Kernel::wide_adjoint_width_for`]), and the documented, tested
//! guarantee (`tests/test_fast_sh.py`, and this module's tests) is
//!
//! * synthesis: `max_i |f̃_i − f_i| ≤ ε · ‖x‖₂ · √(k / 4π)` per component, where
//!   `‖x‖₂ √(k/4π)` bounds `max |f|` over the sphere (Cauchy–Schwarz and the addition
//!   theorem `Σ_j Y_j² = k/4π`);
//! * adjoint: `max_j |c̃_j − c_j| ≤ ε · ‖v‖₁ · √(k / 4π)`, where `‖v‖₁ √(k/4π)` bounds
//!   every `|Σ_i Y_j(θ_i, φ_i) v_i|` the same way.
//!
//! Both are worst cases over the inputs, so they are tested on the error matrix `Ã − A`
//! itself: its largest row norm (the worst unit `x`) and its largest entry (the worst
//! unit-`‖v‖₁` values), each at least 2.5× under `ε·√(k/4π)`. Errors on random inputs
//! are one to three digits lower still.

pub mod kernel;
pub mod lanes;
pub mod nufft;
pub mod quadrature;
pub mod torus;

use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rustfft::FftPlanner;

use crate::error::{Result, ShrsError};
use crate::parallel::Interrupt;
use crate::{memory, parallel, sh};

pub use kernel::{Oversampling, MAX_WIDTH};

/// The tightest tolerance the bounds hold for. Below it the error no longer falls with
/// the kernel's width: rounding in the Legendre rings and FFTs sets a floor, measured on
/// the error matrix's rows at 3–4e-14 at degrees 40–120 and 7e-14 at degree 250.
pub const MIN_TOLERANCE: f64 = 1e-13;

/// The tolerance [`auto_synthesize`] and [`auto_adjoint`] use: tight enough that a fit's
/// coefficients and residuals stay exact to 1e-9 relative (kernel width 15 on the
/// twice-oversampled grid).
pub const DEFAULT_TOLERANCE: f64 = 1e-13;

/// The cost model that decides between the routes: seconds per point × coefficient of the
/// exact batched recurrence, per point of the NUFFT's gather or scatter (kernel width
/// 15), and per `(lmax + 8)³` of the fixed work (Legendre rings, FFTs). Measured on the
/// 2-core development machine (`docs/performance.md`); only their ratios matter.
mod cost {
    pub const EXACT_PER_TERM: f64 = 0.6e-9;
    pub const FAST_PER_POINT: f64 = 250e-9;
    pub const FAST_PER_CUBE: f64 = 4e-9;
    /// The spreading pass per multiply-add of a point's kernel
    /// ([`super::kernel::Kernel::taps_per_point`]) and per cell of its grid (zeroing,
    /// summing the threads' grids, FFTs), per component: their ratio decides the
    /// adjoint's oversampling ([`super::adjoint_layout`]). Measured at degree 120 and
    /// 200, 10,000 to 537,000 points.
    pub const SPREAD_PER_TAP: f64 = 0.35e-9;
    pub const SPREAD_PER_CELL: f64 = 16e-9;
}

/// The environment variable that forces the exact recurrence everywhere when set to `1`.
pub const EXACT_ENV: &str = "SHRS_EXACT_SH";

/// A torus transform and NUFFT plan for one degree and kernel width.
pub struct Plan {
    lmax: usize,
    width: usize,
    oversampling: Oversampling,
    torus: torus::Torus,
    nufft: nufft::Nufft,
}

impl Plan {
    /// The plan for degree `lmax`, kernel `width` and grid `oversampling`, reused across
    /// calls.
    pub fn get(lmax: usize, width: usize, oversampling: Oversampling) -> Arc<Plan> {
        static CACHE: OnceLock<Mutex<Vec<Arc<Plan>>>> = OnceLock::new();
        let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
        let mut plans = cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(index) = plans.iter().position(|p| p.lmax == lmax && p.width == width && p.oversampling == oversampling) {
            let plan = plans.remove(index);
            plans.push(plan.clone());
            return plan;
        }
        let mut planner = FftPlanner::new();
        let plan = Arc::new(Plan {
            lmax,
            width,
            oversampling,
            torus: torus::Torus::new(lmax, &mut planner),
            nufft: nufft::Nufft::new(lmax, width, oversampling, &mut planner),
        });
        // A few at once: a fit's synthesis at its degree, its moments' spread at twice it,
        // and the torus of its right-hand sides.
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
                "{tolerance} is outside [{MIN_TOLERANCE:e}, 1): below {MIN_TOLERANCE:e} rounding, \
                 not the kernel, sets the error; pass 0 for the exact recurrence"
            ),
        ));
    }
    Ok(kernel::Kernel::width_for(tolerance))
}

/// Bytes of one transform at degree `lmax` on grids of `cells` cells.
fn transform_bytes(lmax: usize, cells: usize, n: usize, ncomp: usize, spread: bool) -> u64 {
    // The spread's strips of rows add up to about one more grid (`nufft::Nufft::spread`),
    // whatever the thread count, so the layout chosen from this does not depend on it.
    let grids = if spread { 2 } else { 1 };
    let side = (2 * lmax + 1) as u64;
    grids * ncomp as u64 * 8 * cells as u64 + 16 * side * side * ncomp as u64 * 3 + memory::f64_bytes(n as u128 * (2 * ncomp as u128 + 3))
}

fn check_memory(plan: &Plan, n: usize, ncomp: usize, spread: bool) -> Result<()> {
    memory::check("the fast synthesis grids", transform_bytes(plan.lmax, plan.nufft.cells(), n, ncomp, spread))
}

/// The kernel width and oversampling of the adjoint at `n` points and degree `lmax` to
/// `tolerance`: the four-times grid's narrower kernel ([`kernel::Kernel::wide_adjoint_width_for`])
/// when the multiply-adds it saves at the points outweigh its larger grid by the cost
/// model, and its grids fit the memory budget; else the twice-oversampled grid of the
/// synthesis. Both meet the same bound.
pub fn adjoint_layout(n: usize, lmax: usize, ncomp: usize, tolerance: f64) -> Result<(usize, Oversampling)> {
    let narrow = (width_for(tolerance)?, Oversampling::Two);
    let wide = (kernel::Kernel::wide_adjoint_width_for(tolerance), Oversampling::Four);
    let cells = |(width, oversampling): (usize, Oversampling)| nufft::Layout::new(lmax, width, oversampling).cells();
    let (narrow_cells, wide_cells) = (cells(narrow), cells(wide));
    let seconds = |width: usize, cells: usize| {
        n as f64 * kernel::Kernel::taps_per_point(width) as f64 * cost::SPREAD_PER_TAP + cells as f64 * cost::SPREAD_PER_CELL
    };
    let cheaper = seconds(wide.0, wide_cells) < seconds(narrow.0, narrow_cells);
    let fits = || transform_bytes(lmax, wide_cells, n, ncomp, true) <= memory::budget().map_or(0, |(bytes, _)| bytes);
    Ok(if cheaper && fits() { wide } else { narrow })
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
/// runs the exact recurrence ([`lanes::synthesize`]).
pub fn synthesize(theta: &[f64], phi: &[f64], coefficients: &[f64], ncomp: usize, lmax: usize, tolerance: f64) -> Result<Vec<f64>> {
    check_shapes("synthesis", theta, phi, coefficients.len(), sh::num_coefficients(lmax), ncomp)?;
    if tolerance == 0.0 {
        return Ok(lanes::synthesize(theta, phi, coefficients, ncomp, lmax));
    }
    let plan = Plan::get(lmax, width_for(tolerance)?, Oversampling::Two);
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
/// ([`lanes::adjoint`]).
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
        return lanes::adjoint(theta, phi, values, ncomp, lmax, interrupt);
    }
    // The twice-oversampled grid keeps this the exact transpose of [`synthesize`], which
    // an iterative solver built on the pair relies on.
    adjoint_on(&Plan::get(lmax, width_for(tolerance)?, Oversampling::Two), theta, phi, values, ncomp, interrupt)
}

/// [`adjoint`] on a given plan.
fn adjoint_on(plan: &Plan, theta: &[f64], phi: &[f64], values: &[f64], ncomp: usize, interrupt: Interrupt<'_>) -> Result<Vec<f64>> {
    check_memory(plan, theta.len(), ncomp, true)?;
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
///
/// The spread may run on the four-times grid ([`adjoint_layout`]), so unlike [`adjoint`]
/// this is not the exact transpose of [`synthesize`]; it meets the same bound.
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
    let total: usize = blocks.iter().map(|b| b.1).sum();
    let (width, oversampling) = adjoint_layout(n, top, total, tolerance)?;
    let plan = Plan::get(top, width, oversampling);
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
    // A lower block needs only its degree's torus: the synthesis's plan at that degree
    // has it.
    let own_width = width_for(tolerance)?;
    Ok(parallel::install(|| {
        let modes: Vec<_> = grids.par_iter().map(|g| plan.nufft.modes(g)).collect();
        let mut at = 0;
        blocks
            .iter()
            .map(|&(_, ncomp, lmax)| {
                let own: Vec<_> = modes[at..at + ncomp].iter().map(|m| crop_modes(m, top, lmax)).collect();
                at += ncomp;
                if lmax == top {
                    plan.torus.adjoint(&own)
                } else {
                    Plan::get(lmax, own_width, Oversampling::Two).torus.adjoint(&own)
                }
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

/// Bytes [`auto_adjoint`] needs for `n` points of `ncomp` components at degree `lmax`:
/// what its route checks against the budget, so a caller can weigh the whole job first.
pub fn auto_adjoint_bytes(n: usize, lmax: usize, ncomp: usize) -> u64 {
    if prefer_fast(n, lmax) {
        let width = kernel::Kernel::width_for(DEFAULT_TOLERANCE);
        transform_bytes(lmax, nufft::Layout::new(lmax, width, Oversampling::Two).cells(), n, ncomp, true)
    } else {
        lanes::adjoint_bytes(lmax, ncomp)
    }
}

/// Bytes [`auto_adjoint_blocks`] needs for a fit's moments (degree `2·lmax`, one
/// component) and right-hand sides (`lmax`, `ncomp` components) at `n` points.
pub fn moments_bytes(n: usize, lmax: usize, ncomp: usize) -> u64 {
    if prefer_fast(n, 2 * lmax) && prefer_fast(n, lmax) {
        let (width, oversampling) = adjoint_layout(n, 2 * lmax, 1 + ncomp, DEFAULT_TOLERANCE).unwrap_or((MAX_WIDTH, Oversampling::Four));
        transform_bytes(2 * lmax, nufft::Layout::new(2 * lmax, width, oversampling).cells(), n, 1 + ncomp, true)
    } else {
        auto_adjoint_bytes(n, 2 * lmax, 1).max(auto_adjoint_bytes(n, lmax, ncomp))
    }
}

#[cfg(test)]
mod tests;
