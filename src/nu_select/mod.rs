//! Automatic choice of the regularisation weight ν: generalised cross-validation (GCV)
//! and the L-curve corner, both from one symmetric eigendecomposition.
//!
//! A fit minimises `‖W^½(Ax − b)‖² + ν‖Γx‖²` with `ΓᵀΓ = R` diagonal. Scoring a ν needs
//! the residual norm, the penalty norm `‖Γx‖` and the trace of the influence matrix
//! `H = W^½A(AᵀWA + νR)⁻¹AᵀW^½`. Solving afresh for every ν would cost one Cholesky each;
//! instead one eigendecomposition turns every score into an `O(k)` sum.
//!
//! The Laplace–Beltrami `R` is singular: `R₀₀ = 0`, the constant is never penalised, so
//! the usual standard-form transform `y = R^½x` is not invertible. The unpenalised
//! columns `U` are therefore eliminated first, exactly, by the Schur complement of their
//! block in `G = AᵀWA`:
//!
//! ```text
//! S = G_pp − G_pu G_uu⁻¹ G_up,    ĥ = h_p − G_pu G_uu⁻¹ h_u,
//! ```
//!
//! which is the normal matrix of the penalised columns after projecting the constant out
//! of the data (in the W inner product). For the penalised block `R_p` is positive, so
//! `y = R_p^½ x_p` gives the standard form `(R_p^-½ S R_p^-½ + νI) y = R_p^-½ ĥ`. With the
//! eigendecomposition `R_p^-½ S R_p^-½ = V diag(σ) Vᵀ` and `c = Vᵀ R_p^-½ ĥ`:
//!
//! ```text
//! trace H = |U| + Σ σ_i/(σ_i+ν)
//! ‖Γx‖²   = Σ c_i²/(σ_i+ν)²
//! RSS(ν)  = RSS(0) + Σ (ν/(σ_i+ν))² c_i²/σ_i
//! ```
//!
//! This works whether or not `G` itself is invertible (n < k, or samples with gaps):
//! only `G_uu` (a scalar, the total weight) must be, and zero σ_i drop out.
//!
//! With fewer points than coefficients the same nonzero σ_i, and the same scores, come
//! cheaper from the `n × n` kernel form (see [`Spectrum::from_kernel`]).

use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{self, ComputeEigenvectors};
use faer::{Accum, Mat, MatRef};
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::fit::{self, FitOptions, NormalEquations, Regulariser, Samples};
use crate::memory;
use crate::parallel;
use crate::sh;

/// How ν is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Criterion {
    /// Minimise the generalised cross-validation score `n·RSS/(n − trace H)²`.
    Gcv,
    /// Maximise the curvature of `(log ‖residual‖, log ‖Γx‖)` over log ν.
    LCurve,
    /// Minimise the exact leave-one-out mean absolute residual `mean_i |r_i|/(1 − H_ii)`:
    /// the held-out msd predicted point by point (see [`Spectrum::loo_scores`]).
    Loo,
}

impl Criterion {
    /// Parse the names the Python API and the CLI use.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "gcv" => Ok(Criterion::Gcv),
            "lcurve" => Ok(Criterion::LCurve),
            "loo" => Ok(Criterion::Loo),
            other => Err(ShrsError::param("nu", format!("{other:?} is not a number or a known rule; use \"loo\", \"gcv\" or \"lcurve\""))),
        }
    }

    /// The name [`Criterion::from_name`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Criterion::Gcv => "gcv",
            Criterion::LCurve => "lcurve",
            Criterion::Loo => "loo",
        }
    }
}

mod spectrum;
#[cfg(test)]
mod tests;

pub use spectrum::Spectrum;

/// The outcome of a ν search.
#[derive(Debug, Clone)]
pub struct NuSearch {
    /// The rule used.
    pub criterion: Criterion,
    /// The chosen ν.
    pub nu: f64,
    /// The grid of ν the curve was recorded on (log-spaced, ascending).
    pub nus: Vec<f64>,
    /// The criterion on that grid: the GCV score, or the L-curve's curvature.
    pub scores: Vec<f64>,
    /// Weighted residual norm `‖W^½(Ax − b)‖` on the grid.
    pub residual_norms: Vec<f64>,
    /// Penalty norm `‖Γx‖` on the grid.
    pub penalty_norms: Vec<f64>,
    /// Effective degrees of freedom `trace H` on the grid.
    pub dofs: Vec<f64>,
    /// Effective degrees of freedom at the chosen ν.
    pub dof: f64,
    /// See [`Spectrum::nu_scale`].
    pub nu_scale: f64,
}

/// Multiply-adds of the leave-one-out rows' products between two interrupt polls.
const LOO_PRODUCT_PER_POLL: usize = 2_000_000_000;

/// Grid density of the leave-one-out search: a step of 10^0.1 ≈ 1.26 in ν, far finer than
/// the held-out optimum's own uncertainty (its valley is about a decade wide on meshes).
const LOO_PER_DECADE: f64 = 10.0;

fn log_grid(lo: f64, hi: f64, count: usize) -> Vec<f64> {
    let (a, b) = (lo.ln(), hi.ln());
    (0..count).map(|i| (a + (b - a) * i as f64 / (count.max(2) - 1) as f64).exp()).collect()
}

/// Curvature of `(½ ln RSS, ½ ln ‖Γx‖²)` as a function of `t = ln ν`, by central
/// differences on a log grid; positive at the L's corner.
fn curvatures(spectrum: &Spectrum, nus: &[f64]) -> Vec<f64> {
    let x: Vec<f64> = nus.iter().map(|&v| 0.5 * spectrum.rss(v).max(f64::MIN_POSITIVE).ln()).collect();
    let y: Vec<f64> = nus.iter().map(|&v| 0.5 * spectrum.penalty_squared(v).max(f64::MIN_POSITIVE).ln()).collect();
    let mut out = vec![f64::NEG_INFINITY; nus.len()];
    for i in 1..nus.len().saturating_sub(1) {
        let h1 = nus[i].ln() - nus[i - 1].ln();
        let h2 = nus[i + 1].ln() - nus[i].ln();
        let d1 = |f: &[f64]| (f[i + 1] - f[i - 1]) / (h1 + h2);
        let d2 = |f: &[f64]| 2.0 * ((f[i + 1] - f[i]) / h2 - (f[i] - f[i - 1]) / h1) / (h1 + h2);
        let (xp, yp, xpp, ypp) = (d1(&x), d1(&y), d2(&x), d2(&y));
        let speed = (xp * xp + yp * yp).powf(1.5);
        out[i] = if speed > 0.0 { (xp * ypp - yp * xpp) / speed } else { f64::NEG_INFINITY };
    }
    out
}

fn argmax(values: &[f64]) -> usize {
    values.iter().enumerate().fold(0, |best, (i, v)| if *v > values[best] { i } else { best })
}

/// Golden-section minimisation of `f` over `ln ν ∈ [ln lo, ln hi]`.
fn golden_minimum(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (lo.ln(), hi.ln());
    let mut c = b - ratio * (b - a);
    let mut d = a + ratio * (b - a);
    let (mut fc, mut fd) = (f(c.exp()), f(d.exp()));
    for _ in 0..60 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - ratio * (b - a);
            fc = f(c.exp());
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + ratio * (b - a);
            fd = f(d.exp());
        }
    }
    (0.5 * (a + b)).exp()
}

/// Bytes [`fit_auto`] needs at its peak for `n` points of `ncomp` components at degree
/// `lmax`: the largest of its phases, each counted by what is alive in it (the assembled
/// `AᵀWA` or the `n × n` kernel, the standard-form matrix, its eigenvectors and the
/// eigensolver's workspace, the leave-one-out rows, the final solve).
pub fn bytes(n: usize, lmax: usize, ncomp: usize, regulariser: Regulariser, criterion: Criterion, grid_points: usize) -> u64 {
    if lmax > fit::MAX_LMAX {
        return u64::MAX;
    }
    let k = sh::num_coefficients(lmax);
    let loo = criterion == Criterion::Loo;
    let m = if n < k { n } else { k - usize::from(regulariser.penalty(0) == 0.0) };
    let m2 = (m as u128) * (m as u128);
    let evd = evd::self_adjoint_evd_scratch::<f64>(m, ComputeEigenvectors::Yes, parallel::faer_par(), Default::default());
    let evd = u64::try_from(evd.size_bytes()).unwrap_or(u64::MAX);
    let points = memory::f64_bytes(n as u128 * (8 + 3 * ncomp as u128));
    // The ν grids of the leave-one-out pass: the recorded one and up to 16 decades of the dense one.
    let grid = (grid_points + (LOO_PER_DECADE * 16.0) as usize + 1) as u128;
    let (nc, k128) = (ncomp as u128, k as u128);
    let phases = if n < k {
        // The kernel while its columns are copied in, then beside its eigenvectors and the
        // solver's workspace, then (for leave-one-out) beside the kept eigenvectors' copy;
        // the final fit is the kernel form's.
        let spectrum = memory::f64_bytes(2 * m2).saturating_add(evd.max(if loo { memory::f64_bytes(m2) } else { 0 }));
        [spectrum, crate::routes::kernel::bytes(n, lmax, ncomp)]
    } else {
        let assembly = if n >= 2 * k && lmax <= crate::routes::moments::MAX_LMAX {
            crate::routes::Route::GramFromMoments.bytes(n, lmax, ncomp).max(crate::routes::Route::NormalEquations.bytes(n, lmax, ncomp))
        } else {
            crate::routes::Route::NormalEquations.bytes(n, lmax, ncomp)
        };
        let gram = memory::f64_bytes(k128 * k128);
        // AᵀWA, the standard form and its eigenvectors, with the workspace or (leave-one-out)
        // the map to the points' rows, built once the standard form is dropped.
        let spectrum = gram.saturating_add(memory::f64_bytes(2 * m2)).saturating_add(evd);
        let rows = if loo {
            let block = loo_block(k, n, m) as u128;
            gram.saturating_add(memory::f64_bytes(m2 + block * (k128 + 2 * m as u128 + (nc + 1) * grid)))
        } else {
            0
        };
        [assembly.max(spectrum).max(rows), crate::routes::Route::NormalEquations.bytes(n, lmax, ncomp)]
    };
    phases[0].max(phases[1]).saturating_add(points)
}

/// Points per block of the leave-one-out rows of rank `rank`: about 64 MiB of basis rows, no
/// more than there are points, and few enough that one block's products take a fraction of
/// a second between interrupt polls. [`bytes`] counts the same block.
fn loo_block(k: usize, n: usize, rank: usize) -> usize {
    ((64usize << 20) / (8 * k.max(1))).clamp(256, 8192).min(n.max(1)).min((LOO_PRODUCT_PER_POLL / (k * rank).max(1)).max(64))
}

/// Choose ν for the degree-`lmax` fit by `criterion`, recording the criterion on
/// `grid_points` log-spaced values of ν. The spectrum comes from the kernel form when there
/// are fewer points than coefficients or no assembled `system` is given, else from `AᵀWA`.
pub fn choose_nu(
    system: Option<&NormalEquations>,
    samples: &Samples<'_>,
    lmax: usize,
    regulariser: Regulariser,
    criterion: Criterion,
    grid_points: usize,
    interrupt: fit::Interrupt<'_>,
) -> Result<NuSearch> {
    if grid_points < 5 {
        return Err(ShrsError::param("grid_points", format!("{grid_points}: the nu search needs at least 5 points")));
    }
    let keep_rows = criterion == Criterion::Loo;
    let spectrum = match system {
        Some(system) if system.effective_points() >= sh::num_coefficients(lmax) => {
            Spectrum::primal(system, samples, lmax, regulariser, keep_rows, interrupt)?
        }
        _ => Spectrum::kernel(samples, lmax, regulariser, keep_rows, interrupt)?,
    };
    let (lo, hi) = spectrum.nu_range();
    let nus = log_grid(lo, hi, grid_points);
    let (nu, scores) = match criterion {
        Criterion::Gcv => {
            let scores: Vec<f64> = nus.iter().map(|&v| spectrum.gcv(v)).collect();
            let best = scores.iter().enumerate().fold(0, |b, (i, s)| if *s < scores[b] { i } else { b });
            let (a, b) = (nus[best.saturating_sub(1)], nus[(best + 1).min(nus.len() - 1)]);
            (golden_minimum(|v| spectrum.gcv(v), a, b), scores)
        }
        Criterion::LCurve => {
            // The corner is picked on a dense grid; the recorded curve is the coarse one.
            let dense = log_grid(lo, hi, 40 * grid_points);
            let kappa = curvatures(&spectrum, &dense);
            (dense[argmax(&kappa)], curvatures_on(&spectrum, &nus))
        }
        Criterion::Loo => {
            // No cheap refinement exists (each ν needs every point's leverage), so the
            // recorded grid and a dense one, LOO_PER_DECADE points a decade, share one pass.
            let decades = (hi / lo).log10().max(1.0);
            let dense = log_grid(lo, hi, (LOO_PER_DECADE * decades).ceil() as usize + 1);
            let all: Vec<f64> = nus.iter().chain(&dense).copied().collect();
            let scores = spectrum.loo_scores(samples, &all, interrupt)?;
            let best = scores.iter().enumerate().fold(0, |b, (i, s)| if *s < scores[b] { i } else { b });
            (all[best], scores[..nus.len()].to_vec())
        }
    };
    Ok(NuSearch {
        criterion,
        nu,
        residual_norms: nus.iter().map(|&v| spectrum.rss(v).sqrt()).collect(),
        penalty_norms: nus.iter().map(|&v| spectrum.penalty_squared(v).sqrt()).collect(),
        dofs: nus.iter().map(|&v| spectrum.dof(v)).collect(),
        dof: spectrum.dof(nu),
        nu_scale: spectrum.nu_scale(),
        scores,
        nus,
    })
}

/// Curvature at each grid ν, each from its own close neighbours (so the ends are defined).
fn curvatures_on(spectrum: &Spectrum, nus: &[f64]) -> Vec<f64> {
    nus.iter().map(|&v| curvatures(spectrum, &[v / 1.01, v, v * 1.01])[1]).collect()
}

/// Fit with ν chosen by `criterion`: one assembly, one eigendecomposition, one solve.
/// Also returns the route that assembled (or, with fewer points than coefficients,
/// solved) the system.
pub fn fit_auto(
    samples: &Samples<'_>,
    lmax: usize,
    regulariser: Regulariser,
    criterion: Criterion,
    grid_points: usize,
    interrupt: fit::Interrupt<'_>,
) -> Result<(fit::Fit, NuSearch, crate::routes::Route)> {
    if lmax > fit::MAX_LMAX {
        return Err(ShrsError::param("lmax", format!("{lmax} is above the supported maximum {}", fit::MAX_LMAX)));
    }
    let effective = samples.validate()?;
    memory::check("the nu search of this fit", bytes(effective, lmax, samples.ncomp, regulariser, criterion, grid_points))?;
    if effective < sh::num_coefficients(lmax) {
        // Fewer points than coefficients: the spectrum comes from the n×n kernel, and so can
        // the final fit (the route dispatcher's kernel form), so AᵀWA is never assembled.
        let search = choose_nu(None, samples, lmax, regulariser, criterion, grid_points, interrupt)?;
        let options = FitOptions { lmax, nu: search.nu, regulariser };
        let (fit, route) = crate::routes::fit(samples, &options, None, interrupt)?;
        return Ok((fit, search, route));
    }
    // The eigendecomposition, not the assembly, dominates, and it is normwise accurate
    // anyway, so the cheaper of the two assemblies serves.
    let (system, route) = crate::routes::assemble_normal_equations(samples, lmax, interrupt)?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let search = choose_nu(Some(&system), samples, lmax, regulariser, criterion, grid_points, interrupt)?;
    let options = FitOptions { lmax, nu: search.nu, regulariser };
    let solution = system.solve_interruptible(&options, interrupt)?;
    Ok((crate::routes::certify(samples, &options, solution, interrupt)?, search, route))
}
