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

/// The spectral form of one regularised least-squares problem: every ν scored in `O(k)`.
#[derive(Debug, Clone)]
pub struct Spectrum {
    /// Eigenvalues σ_i ≥ 0 of the standard-form normal matrix (ascending).
    sigma: Vec<f64>,
    /// `Σ_comp c_i²` with `c = Vᵀ R_p^-½ ĥ` per component (the scores need only this sum).
    projected: Vec<f64>,
    /// The weighted residual sum of squares at ν → 0 (least squares, or its minimum-norm
    /// limit when the points do not determine every coefficient).
    rss_floor: f64,
    /// Number of unpenalised coefficients eliminated (1 for Laplace–Beltrami, else 0).
    unpenalised: usize,
    /// Points with weight > 0.
    points: usize,
    /// `trace(AᵀWA) / trace(R)` over the coefficients: ν divided by this is scale-free.
    nu_scale: f64,
    /// What the leave-one-out criterion needs per point; only built when asked for.
    rows: Option<PointRows>,
}

/// Per-point data for leverages `H_ii` and residuals, for the points with weight > 0.
///
/// With `ΠÃ = U Σ^½ Vᵀ` (Π removes the weighted constant, `Ã = W^½A_pR_p^-½`):
/// `H_ii = t_i²/τ + Σ_j U_ij² σ_j/(σ_j+ν)` and the weighted residual is
/// `ρ = Πb̃ − U (σ/(σ+ν) ⊙ d)` with `d = Uᵀ Πb̃`.
#[derive(Debug, Clone)]
struct PointRows {
    /// Indices of the points with weight > 0.
    keep: Vec<usize>,
    /// `√w_i` of those points.
    root_weights: Vec<f64>,
    /// `(Πb̃)_i`, row-major `points × components`.
    projected_data: Vec<f64>,
    /// Components per point.
    ncomp: usize,
    /// `t_i²/τ`, the constant's share of the leverage.
    base_leverage: Vec<f64>,
    /// `d_j = c_j/√σ_j`, row-major `rank × components`.
    d: Vec<f64>,
    source: RowSource,
}

#[derive(Debug, Clone)]
enum RowSource {
    /// `U` itself (`points × kept`): the kernel form's eigenvectors.
    Kernel(Mat<f64>),
    /// `U_i = √w_i (a_p,i − Y₀₀ g_up/G_uu)ᵀ R_p^-½ V Σ^-½`, built from basis rows on the fly:
    /// `map = R_p^-½ V Σ^-½` (`penalised × kept`), `shift = g_up/G_uu` (zero without a constant).
    Primal { map: Mat<f64>, shift: Vec<f64>, first: usize, lmax: usize },
}

/// Weighted `‖b‖²` of the samples, over every component.
fn weighted_norm_squared(samples: &Samples<'_>) -> f64 {
    let nc = samples.ncomp.max(1);
    match samples.weights {
        Some(w) => samples.values.iter().enumerate().map(|(i, b)| w[i / nc] * b * b).sum(),
        None => samples.values.iter().map(|b| b * b).sum(),
    }
}

impl Spectrum {
    /// Build the spectrum of the degree-`lmax` leading block of an assembled system.
    ///
    /// `samples` must be the ones `system` was assembled from (for `‖b‖²_W`).
    pub fn new(system: &NormalEquations, samples: &Samples<'_>, lmax: usize, regulariser: Regulariser) -> Result<Self> {
        Self::primal(system, samples, lmax, regulariser, false, &fit::never)
    }

    fn primal(
        system: &NormalEquations,
        samples: &Samples<'_>,
        lmax: usize,
        regulariser: Regulariser,
        keep_rows: bool,
        interrupt: fit::Interrupt<'_>,
    ) -> Result<Self> {
        let nc = samples.ncomp;
        if nc != system.rhs().ncols() {
            return Err(ShrsError::Internal("the samples' components do not match the assembled system".into()));
        }
        if regulariser == Regulariser::None {
            return Err(ShrsError::param(
                "regulariser",
                "\"none\" has no penalty, so there is no nu to choose; use \"laplace-beltrami\" or \"identity\"",
            ));
        }
        if lmax > system.lmax() {
            return Err(ShrsError::param("lmax", format!("{lmax} exceeds the assembled degree {}", system.lmax())));
        }
        let k = sh::num_coefficients(lmax);
        let gram = system.gram();
        let rhs = system.rhs();
        // The gram matrix holds its lower triangle only.
        let g = |i: usize, j: usize| if i >= j { gram[(i, j)] } else { gram[(j, i)] };
        let penalty: Vec<f64> = (0..k).map(|j| regulariser.penalty(sh::degree(j))).collect();
        let unpenalised: Vec<usize> = (0..k).filter(|&j| penalty[j] == 0.0).collect();
        let penalised: Vec<usize> = (0..k).filter(|&j| penalty[j] > 0.0).collect();
        if unpenalised.len() > 1 {
            return Err(ShrsError::Internal(format!("{} unpenalised coefficients; expected at most one", unpenalised.len())));
        }
        let mut base = weighted_norm_squared(samples);
        // Eliminate the unpenalised coefficient u: S = G_pp − g gᵀ / G_uu.
        let (guu, gup, hu) = match unpenalised.first() {
            Some(&u) => {
                let guu = g(u, u);
                if !(guu > 0.0) {
                    return Err(ShrsError::EmptyInput { what: "point set with positive weight" });
                }
                (guu, penalised.iter().map(|&p| g(p, u)).collect::<Vec<_>>(), (0..nc).map(|c| rhs[(u, c)]).collect())
            }
            None => (1.0, vec![0.0; penalised.len()], vec![0.0; nc]),
        };
        base -= hu.iter().map(|h| h * h).sum::<f64>() / guu;
        let m = penalised.len();
        // The standard-form matrix, its eigenvectors and the solver's workspace.
        memory::check("the nu search's eigendecomposition", memory::f64_bytes(3 * (m as u128) * (m as u128)))?;
        let scale: Vec<f64> = penalised.iter().map(|&p| 1.0 / penalty[p].sqrt()).collect();
        let mut standard = Mat::<f64>::zeros(m, m);
        for b in 0..m {
            // Seconds of serial work at lmax 70 on a loaded machine: poll between columns.
            if b % 256 == 255 && interrupt() {
                return Err(ShrsError::Interrupted);
            }
            for a in b..m {
                let v = (g(penalised[a], penalised[b]) - gup[a] * gup[b] / guu) * scale[a] * scale[b];
                standard[(a, b)] = v;
                standard[(b, a)] = v;
            }
        }
        let reduced_rhs = Mat::<f64>::from_fn(m, nc, |a, c| (rhs[(penalised[a], c)] - gup[a] * hu[c] / guu) * scale[a]);
        // `eigen` takes `standard` and frees it once solved, before the leave-one-out map is
        // built beside the eigenvectors: [`bytes`] counts on it.
        let (sigma, vectors) = eigen(standard, interrupt)?;
        // Row-major `m × nc`: c = Vᵀ R_p^-½ ĥ per component.
        let mut projected = vec![0.0; m * nc];
        parallel::install(|| {
            let mut out = Mat::<f64>::zeros(m, nc);
            faer::linalg::matmul::matmul(
                out.as_mut(),
                Accum::Replace,
                vectors.transpose(),
                reduced_rhs.as_ref(),
                1.0,
                parallel::faer_par(),
            );
            for i in 0..m {
                for c in 0..nc {
                    projected[i * nc + c] = out[(i, c)];
                }
            }
        });
        // Eigenvalues at round-off level belong to directions the points do not see; their
        // c_i are round-off too, so they are dropped rather than divided by.
        let top = sigma.iter().cloned().fold(0.0f64, f64::max);
        let floor = top * f64::EPSILON * m.max(1) as f64;
        let mut sigma_kept = Vec::with_capacity(m);
        let mut projected_kept = Vec::with_capacity(m);
        let mut kept = Vec::with_capacity(m);
        let mut d = Vec::with_capacity(m * nc);
        let mut explained = 0.0;
        for (i, (s, c)) in sigma.iter().zip(projected.chunks(nc)).enumerate() {
            if *s > floor {
                let squared: f64 = c.iter().map(|v| v * v).sum();
                explained += squared / s;
                sigma_kept.push(*s);
                projected_kept.push(squared);
                kept.push(i);
                d.extend(c.iter().map(|v| v / s.sqrt()));
            }
        }
        let rows = if keep_rows {
            let map = Mat::<f64>::from_fn(m, kept.len(), |a, j| scale[a] * vectors[(a, kept[j])] / sigma_kept[j].sqrt());
            let keep: Vec<usize> = (0..samples.len()).filter(|&i| samples.weights.map_or(true, |w| w[i] > 0.0)).collect();
            let root_weights: Vec<f64> = keep.iter().map(|&i| samples.weights.map_or(1.0, |w| w[i]).sqrt()).collect();
            let y00 = 0.5 / std::f64::consts::PI.sqrt();
            let has_constant = !unpenalised.is_empty();
            let share = if has_constant { y00 * y00 / guu } else { 0.0 };
            let centre: Vec<f64> = hu.iter().map(|h| if has_constant { y00 * h / guu } else { 0.0 }).collect();
            Some(PointRows {
                projected_data: keep
                    .iter()
                    .zip(&root_weights)
                    .flat_map(|(&i, s)| (0..nc).map(move |c| (i, c, s)))
                    .map(|(i, c, s)| s * (samples.values[i * nc + c] - centre[c]))
                    .collect(),
                base_leverage: root_weights.iter().map(|s| s * s * share).collect(),
                d,
                ncomp: nc,
                keep,
                root_weights,
                source: RowSource::Primal {
                    map,
                    shift: if has_constant { gup.iter().map(|v| v / guu).collect() } else { vec![0.0; m] },
                    first: unpenalised.len(),
                    lmax,
                },
            })
        } else {
            None
        };
        let trace_gram: f64 = (0..k).map(|j| g(j, j)).sum();
        let trace_penalty: f64 = penalty.iter().sum();
        Ok(Spectrum {
            sigma: sigma_kept,
            projected: projected_kept,
            rss_floor: (base - explained).max(0.0),
            unpenalised: unpenalised.len(),
            points: system.effective_points(),
            nu_scale: if trace_penalty > 0.0 { trace_gram / trace_penalty } else { 1.0 },
            rows,
        })
    }

    /// The same spectrum from the kernel form, without `AᵀWA`: an `n × n` eigenproblem,
    /// cheaper than the `k × k` one when there are fewer points `n` than coefficients `k`.
    ///
    /// With `Ã = W^½A_pR_p^-½` and `Π` the projection removing the (weighted) constant
    /// column `t = W^½Y₀₀`, the nonzero eigenvalues of `ÃᵀΠÃ` are those of `ΠÃÃᵀΠ = ΠKΠ`,
    /// and for eigenvectors `u_i` of the latter `c_i² = σ_i (u_iᵀΠW^½b)²`. By the addition
    /// theorem `K_ij = √(w_i w_j) Σ_l (2l+1)/(4π R_l) P_l(u_i·u_j)`, so `A` is never formed.
    pub fn from_kernel(samples: &Samples<'_>, lmax: usize, regulariser: Regulariser) -> Result<Self> {
        Self::kernel(samples, lmax, regulariser, false, &fit::never)
    }

    fn kernel(
        samples: &Samples<'_>,
        lmax: usize,
        regulariser: Regulariser,
        keep_rows: bool,
        interrupt: fit::Interrupt<'_>,
    ) -> Result<Self> {
        samples.validate()?;
        let nc = samples.ncomp;
        if regulariser == Regulariser::None {
            return Err(ShrsError::param("regulariser", "\"none\" has no penalty, so there is no nu to choose"));
        }
        let keep: Vec<usize> = (0..samples.len()).filter(|&i| samples.weights.map_or(true, |w| w[i] > 0.0)).collect();
        let n = keep.len();
        if n == 0 {
            return Err(ShrsError::EmptyInput { what: "point set with positive weight" });
        }
        memory::check("the nu search's kernel matrix", memory::f64_bytes(3 * (n as u128) * (n as u128)))?;
        let sw: Vec<f64> = keep.iter().map(|&i| samples.weights.map_or(1.0, |w| w[i]).sqrt()).collect();
        let dirs: Vec<glam::DVec3> = keep.iter().map(|&i| sh::direction(samples.theta[i], samples.phi[i])).collect();
        // Row-major `n × nc`.
        let b: Vec<f64> = keep.iter().zip(&sw).flat_map(|(&i, s)| (0..nc).map(move |c| s * samples.values[i * nc + c])).collect();
        let four_pi = 4.0 * std::f64::consts::PI;
        let weight: Vec<f64> = (0..=lmax)
            .map(|l| {
                let r = regulariser.penalty(l);
                if r > 0.0 {
                    (2 * l + 1) as f64 / (four_pi * r)
                } else {
                    0.0
                }
            })
            .collect();
        let unpenalised = usize::from(regulariser.penalty(0) == 0.0);
        let mut kernel = Mat::<f64>::zeros(n, n);
        crate::routes::fill_columns(kernel.as_mut(), lmax + 1, interrupt, |j, column| {
            for (i, out) in column.iter_mut().enumerate() {
                let x = dirs[i].dot(dirs[j]).clamp(-1.0, 1.0);
                let (mut p0, mut p1) = (1.0, x);
                let mut sum = weight[0] + if lmax >= 1 { weight[1] * x } else { 0.0 };
                for l in 1..lmax {
                    let p2 = ((2 * l + 1) as f64 * x * p1 - l as f64 * p0) / (l + 1) as f64;
                    sum += weight[l + 1] * p2;
                    p0 = p1;
                    p1 = p2;
                }
                *out = sw[i] * sw[j] * sum;
            }
        })?;
        // Π = I − t tᵀ/τ removes the unpenalised constant (Laplace–Beltrami only).
        let t: Vec<f64> = sw.iter().map(|s| if unpenalised == 1 { s / four_pi.sqrt() } else { 0.0 }).collect();
        let tau: f64 = t.iter().map(|v| v * v).sum();
        let mut projected_b = b.clone();
        if unpenalised == 1 {
            let kt: Vec<f64> = (0..n).map(|i| (0..n).map(|j| kernel[(i, j)] * t[j]).sum()).collect();
            let tkt: f64 = kt.iter().zip(&t).map(|(a, b)| a * b).sum();
            for j in 0..n {
                for i in 0..n {
                    kernel[(i, j)] += -kt[i] * t[j] / tau - t[i] * kt[j] / tau + t[i] * t[j] * tkt / (tau * tau);
                }
            }
            for c in 0..nc {
                let tb: f64 = (0..n).map(|i| t[i] * b[i * nc + c]).sum();
                (0..n).for_each(|i| projected_b[i * nc + c] -= t[i] * tb / tau);
            }
        }
        let base: f64 = projected_b.iter().map(|v| v * v).sum();
        let (sigma, vectors) = eigen(kernel, interrupt)?;
        let top = sigma.iter().cloned().fold(0.0f64, f64::max);
        let floor = top * f64::EPSILON * n as f64;
        let (mut sigma_kept, mut projected_kept, mut explained) = (Vec::new(), Vec::new(), 0.0);
        let (mut kept, mut d_kept) = (Vec::new(), Vec::new());
        for (i, &s) in sigma.iter().enumerate() {
            if s > floor {
                let mut squared = 0.0;
                for c in 0..nc {
                    let d: f64 = (0..n).map(|a| vectors[(a, i)] * projected_b[a * nc + c]).sum();
                    squared += d * d;
                    d_kept.push(d);
                }
                explained += squared;
                sigma_kept.push(s);
                projected_kept.push(s * squared);
                kept.push(i);
            }
        }
        let rows = keep_rows.then(|| PointRows {
            base_leverage: t.iter().map(|v| v * v / tau.max(f64::MIN_POSITIVE)).collect(),
            projected_data: projected_b.clone(),
            d: d_kept,
            ncomp: nc,
            source: RowSource::Kernel(Mat::<f64>::from_fn(n, kept.len(), |a, j| vectors[(a, kept[j])])),
            keep: keep.clone(),
            root_weights: sw.clone(),
        });
        let k = sh::num_coefficients(lmax);
        let trace_penalty: f64 = (0..k).map(|j| regulariser.penalty(sh::degree(j))).sum();
        // trace(AᵀWA) = Σ_i w_i Σ_j Y_j(u_i)² = Σ_i w_i k/(4π) by the addition theorem.
        let trace_gram = sw.iter().map(|s| s * s).sum::<f64>() * k as f64 / four_pi;
        Ok(Spectrum {
            sigma: sigma_kept,
            projected: projected_kept,
            rss_floor: (base - explained).max(0.0),
            unpenalised,
            points: n,
            nu_scale: if trace_penalty > 0.0 { trace_gram / trace_penalty } else { 1.0 },
            rows,
        })
    }

    /// The effective degrees of freedom `trace H` at ν.
    pub fn dof(&self, nu: f64) -> f64 {
        self.unpenalised as f64 + self.sigma.iter().map(|s| s / (s + nu)).sum::<f64>()
    }

    /// The weighted residual sum of squares `‖W^½(Ax − b)‖²` at ν.
    pub fn rss(&self, nu: f64) -> f64 {
        self.rss_floor + self.sigma.iter().zip(&self.projected).map(|(s, c2)| (nu / (s + nu)).powi(2) * c2 / s).sum::<f64>()
    }

    /// The squared penalty norm `‖Γx‖² = xᵀRx` at ν.
    pub fn penalty_squared(&self, nu: f64) -> f64 {
        self.sigma.iter().zip(&self.projected).map(|(s, c2)| c2 / (s + nu).powi(2)).sum()
    }

    /// The GCV score `n·RSS/(n − trace H)²`; infinite where the fit interpolates.
    pub fn gcv(&self, nu: f64) -> f64 {
        let n = self.points as f64;
        let free = n - self.dof(nu);
        if free < 0.5 {
            f64::INFINITY
        } else {
            n * self.rss(nu) / (free * free)
        }
    }

    /// The exact leave-one-out mean absolute residual at each ν: the mean over points with
    /// weight > 0 of `|b_i − f_i^(−i)| = |r_i|/(1 − H_ii)`, where `f^(−i)` is the fit without
    /// point `i` and `r_i` its residual in the fit with it (Euclidean norms over the
    /// components when there are several: they share `H`). Infinite where some `H_ii`
    /// reaches 1 (the fit interpolates that point, so leaving it out is not predicted).
    ///
    /// The spectrum must have been built with its point rows (by [`choose_nu`] for
    /// [`Criterion::Loo`]). Costs one `n × k × rank` product in the primal form, to form the
    /// left singular vectors block by block, plus `O(n · rank)` per ν.
    pub fn loo_scores(&self, samples: &Samples<'_>, nus: &[f64], interrupt: fit::Interrupt<'_>) -> Result<Vec<f64>> {
        let rows = self.rows.as_ref().ok_or_else(|| ShrsError::Internal("leave-one-out scores need the spectrum's point rows".into()))?;
        let rank = self.sigma.len();
        let grid = nus.len();
        // Shrinkage factors f_j(ν) = σ_j/(σ_j+ν), alone (for H_ii) and times d_j (for the fit).
        let nc = rows.ncomp;
        let factors = Mat::<f64>::from_fn(rank, grid, |j, c| self.sigma[j] / (self.sigma[j] + nus[c]));
        // Column `c·nc + comp`: component `comp` at ν_c.
        let shrunk = Mat::<f64>::from_fn(rank, grid * nc, |j, col| factors[(j, col / nc)] * rows.d[j * nc + col % nc]);
        let mut totals = vec![0.0; grid];
        let mut interpolated = vec![false; grid];
        // Adds the points `start..start + len` (rows of U in `u`) to the totals.
        let mut accumulate = |u: MatRef<'_, f64>, start: usize| {
            let len = u.nrows();
            let mut fitted = Mat::<f64>::zeros(len, grid * nc);
            let mut leverage = Mat::<f64>::zeros(len, grid);
            let squared = Mat::<f64>::from_fn(len, rank, |i, j| u[(i, j)] * u[(i, j)]);
            parallel::install(|| {
                let par = parallel::faer_par();
                faer::linalg::matmul::matmul(fitted.as_mut(), Accum::Replace, u, shrunk.as_ref(), 1.0, par);
                faer::linalg::matmul::matmul(leverage.as_mut(), Accum::Replace, squared.as_ref(), factors.as_ref(), 1.0, par);
            });
            for i in 0..len {
                let p = start + i;
                for c in 0..grid {
                    let free = 1.0 - rows.base_leverage[p] - leverage[(i, c)];
                    if free <= 1e-10 {
                        interpolated[c] = true;
                    } else {
                        let residual = (0..nc)
                            .map(|comp| (rows.projected_data[p * nc + comp] - fitted[(i, c * nc + comp)]).powi(2))
                            .sum::<f64>()
                            .sqrt();
                        totals[c] += residual / rows.root_weights[p] / free;
                    }
                }
            }
        };
        match &rows.source {
            RowSource::Kernel(u) => accumulate(u.as_ref(), 0),
            RowSource::Primal { map, shift, first, lmax } => {
                let (lmax, first) = (*lmax, *first);
                let k = sh::num_coefficients(lmax);
                let penalised = k - first;
                let legendre = sh::Legendre::new(lmax);
                let block = loo_block(k, rows.keep.len(), rank);
                memory::check("the leave-one-out rows", memory::f64_bytes(block as u128 * (k + 2 * rank + (nc + 1) * grid) as u128))?;
                let mut basis = vec![0.0; block * k];
                let mut u = Mat::<f64>::zeros(block, rank);
                for start in (0..rows.keep.len()).step_by(block) {
                    if interrupt() {
                        return Err(ShrsError::Interrupted);
                    }
                    let len = block.min(rows.keep.len() - start);
                    let basis = &mut basis[..len * k];
                    parallel::install(|| {
                        basis.par_chunks_mut(k).enumerate().for_each_init(
                            || vec![0.0; lmax + 1],
                            |scratch, (i, row)| {
                                let p = rows.keep[start + i];
                                sh::fill_row(&legendre, samples.theta[p], samples.phi[p], row, scratch);
                                let (y00, s) = (row[0], rows.root_weights[start + i]);
                                for (a, v) in row[first..].iter_mut().enumerate() {
                                    *v = s * (*v - y00 * shift[a]);
                                }
                            },
                        );
                        // Row-major `len × k` read as column-major is its transpose.
                        let at = MatRef::from_column_major_slice(&*basis, k, len);
                        let ap = at.subrows(first, penalised).transpose();
                        faer::linalg::matmul::matmul(
                            u.as_mut().subrows_mut(0, len),
                            Accum::Replace,
                            ap,
                            map.as_ref(),
                            1.0,
                            parallel::faer_par(),
                        );
                    });
                    accumulate(u.as_ref().subrows(0, len), start);
                }
            }
        }
        let count = rows.keep.len().max(1) as f64;
        Ok(totals.iter().zip(&interpolated).map(|(t, bad)| if *bad { f64::INFINITY } else { t / count }).collect())
    }

    /// `trace(AᵀWA)/trace(R)`: ν over this number is independent of mesh units, vertex
    /// count and basis scaling.
    pub fn nu_scale(&self) -> f64 {
        self.nu_scale
    }

    /// The ν range where the scores change: from the smallest to the largest eigenvalue
    /// (below it every ν fits like least squares, above it like the constant alone).
    pub fn nu_range(&self) -> (f64, f64) {
        let top = self.sigma.last().copied().unwrap_or(1.0).max(f64::MIN_POSITIVE);
        let bottom = self.sigma.first().copied().unwrap_or(top).max(top * 1e-14);
        (bottom * 1e-2, top * 1e2)
    }
}

/// How often the wait for the eigensolver checks for an interrupt.
const EIGEN_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// The eigendecomposition of the symmetric `matrix` (lower triangle read), eigenvalues
/// ascending and clamped at zero, with `interrupt` heard within [`EIGEN_POLL`].
///
/// faer's solver is one uninterruptible call (half a minute at lmax 70), so it runs on a
/// helper thread that owns the matrix while this thread polls. On an interrupt the wait
/// is abandoned: the helper finishes in the background, drops its result and frees the
/// memory. Stopping at once would need a tridiagonalisation and tridiagonal solver of our
/// own with polls inside; a process that exits on the interrupt (the CLI) loses nothing.
fn eigen(matrix: Mat<f64>, interrupt: fit::Interrupt<'_>) -> Result<(Vec<f64>, Mat<f64>)> {
    use std::sync::mpsc;
    let (sender, receiver) = mpsc::channel();
    let shared = std::sync::Arc::new(std::sync::Mutex::new(Some(matrix)));
    let handed = shared.clone();
    let spawned = std::thread::Builder::new().name("shrs-eigen".into()).spawn(move || {
        let matrix = handed.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(matrix) = matrix {
            let _ = sender.send(parallel::install(|| eigen_now(matrix.as_ref())));
        }
    });
    if spawned.is_err() {
        // No thread to spare (a process limit): solve here, uninterruptibly, rather than fail.
        let matrix = shared.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(matrix) = matrix {
            return parallel::install(|| eigen_now(matrix.as_ref()));
        }
    }
    loop {
        match receiver.recv_timeout(EIGEN_POLL) {
            Ok(result) => return result,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if interrupt() {
                    return Err(ShrsError::Interrupted);
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(ShrsError::Internal("the symmetric eigensolver stopped without a result".into()))
            }
        }
    }
}

fn eigen_now(matrix: MatRef<'_, f64>) -> Result<(Vec<f64>, Mat<f64>)> {
    let n = matrix.nrows();
    let par = parallel::faer_par();
    let mut values = Diag::<f64>::zeros(n);
    let mut vectors = Mat::<f64>::zeros(n, n);
    let scratch = evd::self_adjoint_evd_scratch::<f64>(n, ComputeEigenvectors::Yes, par, Default::default());
    evd::self_adjoint_evd(
        matrix,
        values.as_mut(),
        Some(vectors.as_mut()),
        par,
        MemStack::new(&mut MemBuffer::new(scratch)),
        Default::default(),
    )
    .map_err(|_| ShrsError::Internal("the symmetric eigensolver did not converge".into()))?;
    let values: Vec<f64> = (0..n).map(|i| values[i].max(0.0)).collect();
    if values.iter().any(|v| !v.is_finite()) {
        return Err(ShrsError::NonFiniteResult { what: "eigenvalue", index: 0 });
    }
    Ok((values, vectors))
}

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

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::fibonacci as directions;

    /// The spectral scores must equal those of direct solves at the same ν.
    #[test]
    fn the_eigendecomposition_is_abandoned_at_once_when_interrupted() {
        let n = 700;
        let matrix = Mat::<f64>::from_fn(n, n, |i, j| 1.0 / (1.0 + i.abs_diff(j) as f64) + if i == j { n as f64 } else { 0.0 });
        let (values, vectors) = eigen(matrix.clone(), &fit::never).unwrap();
        let (want_values, want_vectors) = parallel::install(|| eigen_now(matrix.as_ref())).unwrap();
        assert_eq!(values, want_values);
        assert_eq!(vectors, want_vectors);
        // The first poll comes after one EIGEN_POLL, long before a 700² solve ends on a
        // loaded machine; how long it takes is measured in docs/reliability.md, not here.
        assert_eq!(eigen(matrix, &|| true).unwrap_err(), ShrsError::Interrupted);
    }

    #[test]
    fn spectral_scores_match_direct_solves() {
        let lmax = 6;
        let (theta, phi) = directions(300);
        let radii: Vec<f64> = theta
            .iter()
            .zip(&phi)
            .enumerate()
            .map(|(i, (t, p))| 2.0 + 0.3 * t.cos() * p.sin() + 0.05 * ((i * 7919) % 13) as f64 / 13.0)
            .collect();
        let weights: Vec<f64> = (0..300).map(|i| if i % 10 == 0 { 0.0 } else { 0.5 + (i % 3) as f64 }).collect();
        for weights in [None, Some(&weights[..])] {
            for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
                let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: 1, weights };
                let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
                let spectrum = Spectrum::new(&system, &samples, lmax, regulariser).unwrap();
                for nu in [1e-6, 1e-3, 0.1] {
                    let options = FitOptions { lmax, nu, regulariser };
                    let x = system.solve(&options).unwrap().coefficients;
                    let fitted = fit::synthesize(&theta, &phi, &x, 1, lmax).unwrap();
                    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
                    let rss: f64 = (0..300).map(|i| w(i) * (radii[i] - fitted[i]).powi(2)).sum();
                    let pen: f64 = x.iter().enumerate().map(|(j, v)| regulariser.penalty(sh::degree(j)) * v * v).sum();
                    assert!((spectrum.rss(nu) - rss).abs() <= 1e-9 * rss.max(1e-12), "rss {} vs {rss}", spectrum.rss(nu));
                    assert!((spectrum.penalty_squared(nu) - pen).abs() <= 1e-8 * pen.max(1e-12));
                    // trace H by probing with unit right-hand sides is too slow here; check its limits instead.
                    let dof = spectrum.dof(nu);
                    assert!(dof > 1.0 - 1e-12 && dof < 49.0 + 1e-12);
                }
                assert!((spectrum.dof(1e-14) - 49.0).abs() < 1e-3);
                let floor = if regulariser == Regulariser::LaplaceBeltrami { 1.0 } else { 0.0 };
                assert!((spectrum.dof(1e14) - floor).abs() < 1e-3);
            }
        }
    }

    /// The kernel form must give the primal form's scores, with fewer and with more points
    /// than coefficients.
    #[test]
    fn kernel_form_matches_the_primal_form() {
        for (n, lmax) in [(70usize, 10usize), (400, 8)] {
            let (theta, phi) = directions(n);
            let radii: Vec<f64> =
                theta.iter().zip(&phi).map(|(t, p)| 1.5 + 0.2 * (2.0 * t).cos() + 0.1 * (3.0 * p).sin() * t.sin()).collect();
            let weights: Vec<f64> = (0..n).map(|i| if i % 7 == 0 { 0.0 } else { 1.0 + (i % 4) as f64 * 0.25 }).collect();
            for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
                let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: 1, weights: Some(&weights) };
                let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
                let primal = Spectrum::new(&system, &samples, lmax, regulariser).unwrap();
                let kernel = Spectrum::from_kernel(&samples, lmax, regulariser).unwrap();
                assert!((primal.nu_scale() - kernel.nu_scale()).abs() < 1e-10 * primal.nu_scale());
                for nu in [1e-5, 1e-3, 0.1, 10.0] {
                    // Absolute slack for round-off in RSS(0) = ‖b‖² − Σ…, relative to ‖b‖².
                    let slack = 1e-11 * weighted_norm_squared(&samples);
                    let close =
                        |a: f64, b: f64, what: &str| assert!((a - b).abs() <= 1e-7 * a.abs() + slack, "{what} {a} vs {b} (n {n}, nu {nu})");
                    close(primal.rss(nu), kernel.rss(nu), "rss");
                    close(primal.penalty_squared(nu), kernel.penalty_squared(nu), "penalty");
                    close(primal.dof(nu), kernel.dof(nu), "dof");
                }
            }
        }
    }

    #[test]
    fn gcv_recovers_the_noise_level_roughly() {
        // A smooth series plus deterministic pseudo-noise: the GCV fit must beat both
        // extremes on the noise-free truth.
        let lmax = 12;
        let (theta, phi) = directions(1200);
        let k = sh::num_coefficients(lmax);
        let truth: Vec<f64> = (0..k)
            .map(|j| {
                if j == 0 {
                    6.0
                } else if sh::degree(j) <= 4 {
                    0.2 / (1 + j) as f64
                } else {
                    0.0
                }
            })
            .collect();
        let clean = fit::synthesize(&theta, &phi, &truth, 1, lmax).unwrap();
        let mut state = 12345u64;
        let noisy: Vec<f64> = clean
            .iter()
            .map(|c| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                c + 0.02 * (((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5)
            })
            .collect();
        let samples = Samples::radial(&theta, &phi, &noisy);
        let (fit_gcv, search, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::Gcv, 30, &fit::never).unwrap();
        let error = |x: &[f64]| {
            let f = fit::synthesize(&theta, &phi, x, 1, lmax).unwrap();
            f.iter().zip(&clean).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
        };
        let (ls, _) =
            crate::routes::fit(&samples, &FitOptions { lmax, nu: 0.0, regulariser: Regulariser::None }, None, &fit::never).unwrap();
        assert!(error(&fit_gcv.coefficients) < 0.5 * error(&ls.coefficients));
        assert!(search.dof > 1.0 && search.dof < k as f64);
        assert_eq!(search.nus.len(), 30);
        // With i.i.d. noise on near-uniform directions, leave-one-out and GCV agree.
        let (fit_loo, loo, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::Loo, 30, &fit::never).unwrap();
        assert!(error(&fit_loo.coefficients) < 0.5 * error(&ls.coefficients));
        assert!(loo.nu > search.nu / 4.0 && loo.nu < search.nu * 4.0, "loo {} gcv {}", loo.nu, search.nu);
        let (_, lcurve, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::LCurve, 30, &fit::never).unwrap();
        assert!(lcurve.nu > search.nus[0] && lcurve.nu < search.nus[29]);
    }

    /// Leave-one-out scores from the spectrum must equal brute force: refit without each
    /// point in turn and predict it. Primal (n > k) and kernel (n < k) forms, both penalties.
    #[test]
    fn leave_one_out_scores_equal_refits_without_each_point() {
        for (n, lmax, nc) in [(120usize, 5usize, 1usize), (30, 6, 1), (100, 4, 3), (24, 5, 3)] {
            let (theta, phi) = directions(n);
            let radii: Vec<f64> = theta
                .iter()
                .zip(&phi)
                .enumerate()
                .flat_map(|(i, (t, p))| (0..nc).map(move |c| (i, c, t, p)))
                .map(|(i, c, t, p)| {
                    2.0 + 0.3 * (2.0 * t + c as f64).cos()
                        + 0.2 * (p + c as f64).sin() * t.sin()
                        + 0.03 * ((i * 7919 + c) % 17) as f64 / 17.0
                })
                .collect();
            let weights: Vec<f64> = (0..n).map(|i| if i % 11 == 3 { 0.0 } else { 0.5 + (i % 4) as f64 * 0.5 }).collect();
            for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
                let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: nc, weights: Some(&weights) };
                let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
                let spectrum = if n < sh::num_coefficients(lmax) {
                    Spectrum::kernel(&samples, lmax, regulariser, true, &fit::never).unwrap()
                } else {
                    Spectrum::primal(&system, &samples, lmax, regulariser, true, &fit::never).unwrap()
                };
                let nus = [1e-4, 1e-2, 1.0];
                let scores = spectrum.loo_scores(&samples, &nus, &fit::never).unwrap();
                for (nu, score) in nus.iter().zip(&scores) {
                    let options = FitOptions { lmax, nu: *nu, regulariser };
                    let (mut total, mut count) = (0.0, 0);
                    for i in (0..n).filter(|&i| weights[i] > 0.0) {
                        let mut without = weights.clone();
                        without[i] = 0.0;
                        let s = Samples { weights: Some(&without), ..samples };
                        let x = NormalEquations::assemble(&s, lmax, &fit::never).unwrap().solve(&options).unwrap().coefficients;
                        let predicted = fit::synthesize(&theta[i..=i], &phi[i..=i], &x, nc, lmax).unwrap();
                        total += (0..nc).map(|c| (radii[i * nc + c] - predicted[c]).powi(2)).sum::<f64>().sqrt();
                        count += 1;
                    }
                    let brute = total / count as f64;
                    assert!((score - brute).abs() <= 1e-8 * brute, "n {n} nc {nc} nu {nu} {regulariser:?}: {score} vs {brute}");
                    // And the GCV score sums the components' residuals over one trace.
                    let dof = spectrum.dof(*nu);
                    let fitted = system.solve(&options).unwrap().coefficients;
                    let values = fit::synthesize(&theta, &phi, &fitted, nc, lmax).unwrap();
                    let rss: f64 = (0..n * nc).map(|j| weights[j / nc] * (radii[j] - values[j]).powi(2)).sum();
                    let m = weights.iter().filter(|w| **w > 0.0).count() as f64;
                    if m - dof >= 0.5 {
                        let gcv = m * rss / (m - dof).powi(2);
                        assert!((spectrum.gcv(*nu) - gcv).abs() <= 1e-7 * gcv, "gcv {} vs {gcv}", spectrum.gcv(*nu));
                    } else {
                        // Interpolating (n < k, tiny ν): scored infinite by design.
                        assert!(spectrum.gcv(*nu).is_infinite());
                    }
                }
            }
        }
    }

    #[test]
    fn no_penalty_means_no_nu_to_choose() {
        let (theta, phi) = directions(50);
        let r = vec![1.0; 50];
        let samples = Samples::radial(&theta, &phi, &r);
        let err = fit_auto(&samples, 3, Regulariser::None, Criterion::Gcv, 30, &fit::never).unwrap_err();
        assert!(matches!(err, ShrsError::InvalidParameter { name: "regulariser", .. }));
    }
}
