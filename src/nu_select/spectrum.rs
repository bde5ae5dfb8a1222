//! The spectrum of the penalised problem in standard form, from `AᵀWA` or from the kernel,
//! and the criteria evaluated on it for any ν (see the parent module).

use super::*;

/// The spectral form of one regularised least-squares problem: every ν scored in `O(k)`.
#[derive(Debug, Clone)]
pub struct Spectrum {
    /// Eigenvalues σ_i ≥ 0 of the standard-form normal matrix (ascending).
    pub(super) sigma: Vec<f64>,
    /// `Σ_comp c_i²` with `c = Vᵀ R_p^-½ ĥ` per component (the scores need only this sum).
    pub(super) projected: Vec<f64>,
    /// The weighted residual sum of squares at ν → 0 (least squares, or its minimum-norm
    /// limit when the points do not determine every coefficient).
    pub(super) rss_floor: f64,
    /// Number of unpenalised coefficients eliminated (1 for Laplace–Beltrami, else 0).
    pub(super) unpenalised: usize,
    /// Points with weight > 0.
    pub(super) points: usize,
    /// `trace(AᵀWA) / trace(R)` over the coefficients: ν divided by this is scale-free.
    pub(super) nu_scale: f64,
    /// What the leave-one-out criterion needs per point; only built when asked for.
    pub(super) rows: Option<PointRows>,
}

/// Per-point data for leverages `H_ii` and residuals, for the points with weight > 0.
///
/// With `ΠÃ = U Σ^½ Vᵀ` (Π removes the weighted constant, `Ã = W^½A_pR_p^-½`):
/// `H_ii = t_i²/τ + Σ_j U_ij² σ_j/(σ_j+ν)` and the weighted residual is
/// `ρ = Πb̃ − U (σ/(σ+ν) ⊙ d)` with `d = Uᵀ Πb̃`.
#[derive(Debug, Clone)]
pub(super) struct PointRows {
    /// Indices of the points with weight > 0.
    pub(super) keep: Vec<usize>,
    /// `√w_i` of those points.
    pub(super) root_weights: Vec<f64>,
    /// `(Πb̃)_i`, row-major `points × components`.
    pub(super) projected_data: Vec<f64>,
    /// Components per point.
    pub(super) ncomp: usize,
    /// `t_i²/τ`, the constant's share of the leverage.
    pub(super) base_leverage: Vec<f64>,
    /// `d_j = c_j/√σ_j`, row-major `rank × components`.
    pub(super) d: Vec<f64>,
    pub(super) source: RowSource,
}

#[derive(Debug, Clone)]
pub(super) enum RowSource {
    /// `U` itself (`points × kept`): the kernel form's eigenvectors.
    Kernel(Mat<f64>),
    /// `U_i = √w_i (a_p,i − Y₀₀ g_up/G_uu)ᵀ R_p^-½ V Σ^-½`, built from basis rows on the fly:
    /// `map = R_p^-½ V Σ^-½` (`penalised × kept`), `shift = g_up/G_uu` (zero without a constant).
    Primal { map: Mat<f64>, shift: Vec<f64>, first: usize, lmax: usize },
}

/// Weighted `‖b‖²` of the samples, over every component.
pub(super) fn weighted_norm_squared(samples: &Samples<'_>) -> f64 {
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

    pub(super) fn primal(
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

    pub(super) fn kernel(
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
pub(super) const EIGEN_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// The eigendecomposition of the symmetric `matrix` (lower triangle read), eigenvalues
/// ascending and clamped at zero, with `interrupt` heard within [`EIGEN_POLL`].
///
/// faer's solver is one uninterruptible call (half a minute at lmax 70), so it runs on a
/// helper thread that owns the matrix while this thread polls. On an interrupt the wait
/// is abandoned: the helper finishes in the background, drops its result and frees the
/// memory. Stopping at once would need a tridiagonalisation and tridiagonal solver of our
/// own with polls inside; a process that exits on the interrupt (the CLI) loses nothing.
pub(super) fn eigen(matrix: Mat<f64>, interrupt: fit::Interrupt<'_>) -> Result<(Vec<f64>, Mat<f64>)> {
    use std::sync::mpsc;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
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

pub(super) fn eigen_now(matrix: MatRef<'_, f64>) -> Result<(Vec<f64>, Mat<f64>)> {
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
