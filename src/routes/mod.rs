//! Exact solution routes for the regularised least-squares fit, and the dispatcher that
//! picks the cheapest for a problem.
//!
//! Every route solves the same system `(AᵀWA + νR) x = AᵀWb` exactly (up to rounding);
//! they differ only in what they form on the way:
//!
//! * [`Route::NormalEquations`]: the reference, [`fit::NormalEquations`]: `AᵀWA` assembled
//!   block by block from rows of `A`, `O(n k²)`.
//! * [`Route::GramFromMoments`]: `AᵀWA` from the weighted moments of the sample directions
//!   by exact quadrature ([`moments`]), `O(n lmax² + lmax⁵)`: for `n ≫ k`.
//! * [`Route::KernelForm`]: the `n × n` dual system ([`kernel`]), `O(n² lmax + n³)`:
//!   for `n < k` with a penalty on every non-constant coefficient (ν > 0).
//! * [`Route::ConjugateGradient`]: preconditioned CG with `AᵀWA` applied matrix-free from
//!   the same moments ([`pcg`]), `O(n lmax² + iterations · lmax³)`; certified to 1e-9,
//!   and falling back to the moment route's dense solve when it cannot certify.
//!
//! [`choose`] estimates each route's time with a flop model and takes the cheapest one
//! that applies; [`fit()`] runs it and reports which it took.

pub(crate) mod certify;
pub mod kernel;
pub mod moments;
pub mod pcg;
mod sweep;

use crate::error::{Result, ShrsError};
use crate::fast_sh;
use crate::fit::{self, FitOptions, Interrupt, NormalEquations, Regulariser, Samples, Solution};
use crate::parallel;
use crate::sh;

pub(crate) use crate::dense::{cholesky_solve_in_place, condition_estimate, fill_columns, inverse_norm1, symmetric_norm1};
/// `Aᵀ V` (moments, right-hand sides): the fast route past its crossover, the exact
/// batched recurrence below it ([`crate::fast_sh::auto_adjoint`]).
pub use crate::fast_sh::auto_adjoint as adjoint;
pub use certify::certify;
pub use sweep::sweep;

/// The weights' moments `Σ_i w_i Y_j` up to degree `2·lmax` (they determine `AᵀWA`) and
/// the right-hand sides `AᵀWb` at `lmax`. When the fast route serves both degrees they
/// come from one spreading pass ([`fast_sh::auto_adjoint_blocks`]): the per-point work,
/// which dominates large fits, is then paid once instead of twice.
pub fn moments_and_rhs(samples: &Samples<'_>, lmax: usize, interrupt: Interrupt<'_>) -> Result<(Vec<f64>, Vec<f64>)> {
    use rayon::prelude::*;
    let (n, ncomp) = (samples.len(), samples.ncomp);
    let weights: Vec<f64> = samples.weights.map_or_else(|| vec![1.0; n], |w| w.to_vec());
    let weighted: Vec<f64> = parallel::install(|| {
        let mut out = samples.values.to_vec();
        out.par_chunks_mut(ncomp).zip(&weights).for_each(|(v, &w)| v.iter_mut().for_each(|x| *x *= w));
        out
    });
    let blocks = [(&weights[..], 1, 2 * lmax), (&weighted[..], ncomp, lmax)];
    let mut both = fast_sh::auto_adjoint_blocks(samples.theta, samples.phi, &blocks, interrupt)?;
    let rhs = both.pop().expect("two blocks");
    Ok((both.pop().expect("two blocks"), rhs))
}

/// Bytes of the per-point vectors every route keeps beside its own work: weights, the
/// weighted values, the sorted points of a fast transform, the fitted values and residuals.
fn point_bytes(n: usize, ncomp: usize) -> u64 {
    crate::memory::f64_bytes(n as u128 * (6 + 3 * ncomp as u128))
}

/// One way of solving the fit's linear system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Route {
    /// `AᵀWA` from rows of `A`, then Cholesky.
    NormalEquations,
    /// `AᵀWA` from sample moments by exact quadrature, then Cholesky.
    GramFromMoments,
    /// The dual `n × n` system `K + W⁻¹` (a truncated spherical smoothing spline).
    KernelForm,
    /// Preconditioned conjugate gradients, `AᵀWA` applied from sample moments.
    ConjugateGradient,
}

impl Route {
    /// Every route, in the order the dispatcher prefers on a tie.
    pub const ALL: [Route; 4] = [Route::NormalEquations, Route::GramFromMoments, Route::KernelForm, Route::ConjugateGradient];

    /// The name recorded in a fit (`SHFit.solver`) and accepted by [`Route::from_name`].
    pub fn name(self) -> &'static str {
        match self {
            Route::NormalEquations => "normal-equations",
            Route::GramFromMoments => "gram-moments",
            Route::KernelForm => "kernel-form",
            Route::ConjugateGradient => "pcg",
        }
    }

    /// Parse a route name; `"auto"` gives `None` (let the dispatcher choose).
    pub fn from_name(name: &str) -> Result<Option<Self>> {
        if name == "auto" {
            return Ok(None);
        }
        Route::ALL.into_iter().find(|r| r.name() == name).map(Some).ok_or_else(|| {
            ShrsError::param(
                "solver",
                format!("{name:?} is unknown; use \"auto\", \"normal-equations\", \"gram-moments\", \"kernel-form\" or \"pcg\""),
            )
        })
    }

    /// Bytes the route needs for `n` points at degree `lmax` with `ncomp` components.
    pub fn bytes(self, n: usize, lmax: usize, ncomp: usize) -> u64 {
        match self {
            Route::NormalEquations => fit::normal_equations_bytes(n, lmax, ncomp),
            // The moments' transform runs before the tables are built and is freed with its
            // grids; the point vectors (angles, values, residuals) outlive both.
            Route::GramFromMoments => {
                moments::bytes(lmax, ncomp).max(fast_sh::moments_bytes(n, lmax, ncomp)).saturating_add(point_bytes(n, ncomp))
            }
            Route::KernelForm => kernel::bytes(n, lmax, ncomp),
            // A fallback to the dense solve checks its own memory when it happens.
            Route::ConjugateGradient => {
                pcg::bytes(lmax, ncomp).max(fast_sh::moments_bytes(n, lmax, ncomp)).saturating_add(point_bytes(n, ncomp))
            }
        }
    }

    /// [`Route::applies`], as the error that names the problem when it does not.
    pub fn check_applies(self, options: &FitOptions) -> Result<()> {
        if self.applies(options) {
            return Ok(());
        }
        Err(ShrsError::param("solver", format!("{:?} needs nu > 0 and a regulariser other than \"none\"; use \"auto\"", self.name())))
    }

    /// Whether the route can solve this problem at all (not whether it is fast).
    pub fn applies(self, options: &FitOptions) -> bool {
        match self {
            Route::NormalEquations | Route::GramFromMoments | Route::ConjugateGradient => true,
            Route::KernelForm => kernel::applies(options),
        }
    }
}

/// Rough per-operation costs on one core, measured (CPU time, one thread) on the 2-core
/// AMD EPYC development machine. Only their ratios matter: they decide between routes,
/// they promise no time.
mod cost {
    /// Seconds per flop of a large dense Cholesky (faer).
    pub const CHOLESKY: f64 = 1.0 / 15e9;
    /// Seconds per `n·k²` of the reference assembly (the triangular product of blocks of A).
    pub const GRAM_PRODUCT: f64 = 1.0 / 9e9;
    /// Seconds per flop of the many small GEMMs of the moment assembly.
    pub const SMALL_GEMM: f64 = 1.0 / 5e9;
    /// Seconds per basis entry built by the scalar recurrence (one point × one coefficient).
    pub const BASIS: f64 = 1.5e-9;
    /// Seconds per Legendre step of the kernel matrix (vectorised across columns).
    pub const KERNEL_STEP: f64 = 0.3e-9;
    /// Seconds per `(lmax + 1)³` of one CG iteration per component (the operator's two
    /// half-table GEMMs and ring FFTs, and the preconditioner), one thread's worth:
    /// 0.55 ms at lmax 60 (163,842 points) and 2.4 ms at lmax 100 (the bunny, 155
    /// iterations in 0.38 s) on 2 threads, measured quiet. The earlier 1e-8, measured
    /// under load, sent the bunny at lmax 100 to the kernel form, which took 0.80 s.
    pub const CG_ITERATION: f64 = 5.0e-9;
    /// Iterations assumed where the measured model below does not apply (no penalty, or
    /// Γ = I): 10–30 on jittered icospheres, 150–170 on the mannequin and bunny meshes
    /// (Laplace–Beltrami, ν = 5e-5).
    pub const CG_ITERATIONS: f64 = 150.0;
    /// With the Laplace–Beltrami penalty, iterations ≈ `CG_ITERATIONS_AT_1E3 · (1e-3/ν)^CG_ITERATIONS_EXPONENT`,
    /// at least `CG_MIN_ITERATIONS`: the geometric mean of the counts measured on spot,
    /// the bunny and the armadillo, radially and over their spherical maps, at lmax 40
    /// and 60 (`docs/performance.md`, *Which route*): 29 at ν = 1e-2, 44 at 1e-3, 94 at
    /// 1e-4 and 237 at 1e-5, each within about 3× on every mesh.
    pub const CG_ITERATIONS_AT_1E3: f64 = 44.0;
    pub const CG_ITERATIONS_EXPONENT: f64 = 0.37;
    pub const CG_MIN_ITERATIONS: f64 = 25.0;
    /// Each component after the first adds this share of an iteration's cost: the
    /// operator's Legendre rings and point weights are shared, only the per-component
    /// transforms repeat. Measured 1.5–2.3× for 3 components against 1.
    pub const CG_EXTRA_COMPONENT: f64 = 0.5;
    /// One-thread seconds of an iteration that do not grow with `(lmax + 1)³`: at lmax 40
    /// an iteration measured 0.5 ms on 2 threads where the cubic term alone predicts 0.17
    /// (not broken down further).
    pub const CG_ITERATION_FLOOR: f64 = 0.7e-3;
}

/// The CG iterations the dispatcher expects for `options` and one iteration's one-thread
/// seconds for `ncomp` components. The measured model (iterations falling with ν, an
/// iteration's floor, shared work across components) holds for the Laplace–Beltrami
/// penalty it was measured with; other problems keep the earlier, cubic-only model.
fn cg_model(options: &FitOptions, ncomp: usize) -> (f64, f64) {
    let cube = (options.lmax as f64 + 1.0).powi(3) * cost::CG_ITERATION;
    if options.regulariser == Regulariser::LaplaceBeltrami && options.nu > 0.0 {
        let iterations = (cost::CG_ITERATIONS_AT_1E3 * (1e-3 / options.nu).powf(cost::CG_ITERATIONS_EXPONENT))
            .clamp(cost::CG_MIN_ITERATIONS, pcg::DEFAULT_MAX_ITERATIONS as f64);
        let components = 1.0 + cost::CG_EXTRA_COMPONENT * (ncomp.max(1) - 1) as f64;
        (iterations, components * (cost::CG_ITERATION_FLOOR + cube))
    } else {
        (cost::CG_ITERATIONS, ncomp as f64 * cube)
    }
}

/// Estimated seconds of `route` for `n` weighted points, degree `lmax`, `ncomp`
/// components, on `threads` threads; `None` where the route does not apply.
pub fn estimated_seconds(route: Route, n: usize, options: &FitOptions, ncomp: usize, threads: usize) -> Option<f64> {
    if !route.applies(options) {
        return None;
    }
    let (n, l, c) = (n as f64, options.lmax as f64, ncomp as f64);
    let k = (l + 1.0) * (l + 1.0);
    let t = threads.max(1) as f64;
    let cholesky = k * k * k / 3.0 * cost::CHOLESKY / t;
    // Moments at degree 2·lmax and the right-hand sides, by whichever route
    // routes::adjoint takes for the size (one thread's seconds).
    let moments = || fast_sh::auto_seconds(n as usize, 2 * options.lmax) + c * fast_sh::auto_seconds(n as usize, options.lmax);
    let seconds = match route {
        Route::NormalEquations => n * k * cost::BASIS / t + (n * k * k + 2.0 * n * k * c) * cost::GRAM_PRODUCT / t + cholesky,
        Route::GramFromMoments => (moments() + 2.0 * l.powi(5) * cost::SMALL_GEMM) / t + cholesky,
        Route::ConjugateGradient => {
            let k2 = (2.0 * l + 1.0) * (2.0 * l + 1.0);
            // Moments and AᵀWb, the μ rings (degree-2·lmax tables on 2·lmax rings), the
            // preconditioner's dense low-degree block and its factor, then the iterations.
            (moments()
                + 2.0 * l * k2 * cost::BASIS
                + 2.0 * l.min(24.0).powi(5) * cost::SMALL_GEMM
                + ((l.min(24.0) + 1.0).powi(6) / 3.0) * cost::CHOLESKY
                + {
                    let (iterations, per_iteration) = cg_model(options, ncomp);
                    iterations * per_iteration
                })
                / t
        }
        Route::KernelForm => {
            0.5 * n * n * l * cost::KERNEL_STEP / t
                + n * n * n / 3.0 * cost::CHOLESKY / t
                + c * fast_sh::auto_seconds(n as usize, options.lmax) / t
        }
    };
    Some(seconds)
}

/// The route [`fit()`] takes for `n` points with positive weight.
///
/// Among the routes that apply, the one with the smallest [`estimated_seconds`], except
/// that the moment route is kept for problems with at least twice as many points as
/// coefficients or a penalty: when `AᵀWA` is nearly singular its cheaper rounding
/// (relative to `‖AᵀWA‖`, not entry by entry) could show in the coefficients.
pub fn choose(n: usize, options: &FitOptions, ncomp: usize) -> Route {
    // Every estimate divides by the threads, so the choice does not need them; one thread
    // keeps it (and so the result's bits) exactly independent of the pool's size.
    let threads = 1;
    let k = sh::num_coefficients(options.lmax);
    let regularised = options.is_regularised();
    Route::ALL
        .into_iter()
        .filter(|&r| !matches!(r, Route::GramFromMoments | Route::ConjugateGradient) || regularised || n >= 2 * k)
        .filter_map(|r| estimated_seconds(r, n, options, ncomp, threads).map(|s| (r, s)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(Route::NormalEquations, |(r, _)| r)
}

/// Fit by the route `route`, or by the dispatcher's choice when `None`; returns the fit
/// and the route taken.
pub fn fit(samples: &Samples<'_>, options: &FitOptions, route: Option<Route>, interrupt: Interrupt<'_>) -> Result<(fit::Fit, Route)> {
    // CG may fall back to a dense solve only when the caller left the choice to us.
    let settings = pcg::Settings { fallback: route.is_none(), ..Default::default() };
    fit_with(samples, options, route, &settings, interrupt)
}

/// [`fit()`] with explicit conjugate-gradient settings (iteration cap, fallback,
/// preconditioner). The route returned is the one whose answer was used: a CG run that
/// fell back reports [`Route::GramFromMoments`], and says why in `Fit::iterative`.
pub fn fit_with(
    samples: &Samples<'_>,
    options: &FitOptions,
    route: Option<Route>,
    settings: &pcg::Settings,
    interrupt: Interrupt<'_>,
) -> Result<(fit::Fit, Route)> {
    options.validate()?;
    let effective = samples.validate()?;
    let route = match route {
        Some(r) => {
            r.check_applies(options)?;
            r
        }
        None => choose(effective, options, samples.ncomp),
    };
    let solution = match route {
        Route::ConjugateGradient => {
            let mut settings = *settings;
            if settings.fallback {
                settings.max_iterations = settings.max_iterations.min(cg_budget(effective, options, samples.ncomp));
            }
            pcg::solve(samples, options, &settings, interrupt)?
        }
        _ => solve(route, samples, options, interrupt)?,
    };
    let fell_back = solution.iterative.as_ref().is_some_and(|i| i.fallback.is_some());
    let route = if fell_back { Route::GramFromMoments } else { route };
    Ok((certify(samples, options, solution, interrupt)?, route))
}

/// Iterations after which CG, if it has not certified its answer, would have cost more
/// than the dense moment solve it falls back to (at least twice the assumed count).
fn cg_budget(n: usize, options: &FitOptions, ncomp: usize) -> usize {
    // A ratio of costs that all divide by the threads: one thread, as in `choose`.
    let threads = 1;
    let direct = estimated_seconds(Route::GramFromMoments, n, options, ncomp, threads).unwrap_or(0.0);
    let cg = estimated_seconds(Route::ConjugateGradient, n, options, ncomp, threads).unwrap_or(0.0);
    let (expected, per_iteration) = cg_model(options, ncomp);
    let per_iteration = per_iteration / threads.max(1) as f64;
    let fixed = cg - expected * per_iteration;
    ((direct - fixed) / per_iteration).max(2.0 * expected).min(usize::MAX as f64) as usize
}

/// The coefficients by `route` (which must apply).
pub fn solve(route: Route, samples: &Samples<'_>, options: &FitOptions, interrupt: Interrupt<'_>) -> Result<Solution> {
    match route {
        Route::NormalEquations => NormalEquations::assemble(samples, options.lmax, interrupt)?.solve_interruptible(options, interrupt),
        Route::GramFromMoments => moments::assemble(samples, options.lmax, interrupt)?.solve_interruptible(options, interrupt),
        Route::KernelForm => kernel::solve(samples, options, interrupt),
        Route::ConjugateGradient => pcg::solve(samples, options, &pcg::Settings::default(), interrupt),
    }
}

/// The normal equations up to `lmax` by whichever assembly is cheaper; one assembly serves
/// a whole sweep, so only the assembly cost is compared.
pub fn assemble_normal_equations(samples: &Samples<'_>, lmax: usize, interrupt: Interrupt<'_>) -> Result<(NormalEquations, Route)> {
    let effective = samples.validate()?;
    let probe = FitOptions { lmax, nu: 0.0, regulariser: Regulariser::None };
    if assembles_by_moments(effective, &probe, samples.ncomp) {
        Ok((moments::assemble(samples, lmax, interrupt)?, Route::GramFromMoments))
    } else {
        Ok((NormalEquations::assemble(samples, lmax, interrupt)?, Route::NormalEquations))
    }
}

/// Whether the moment assembly of `AᵀWA` is cheaper than the row assembly: only the two
/// routes that form the matrix compete (CG never forms it), with [`choose`]'s `2k` rule.
fn assembles_by_moments(n: usize, probe: &FitOptions, ncomp: usize) -> bool {
    let threads = 1; // as in `choose`
    let cost = |r| estimated_seconds(r, n, probe, ncomp, threads).unwrap_or(f64::INFINITY);
    n >= 2 * sh::num_coefficients(probe.lmax) && cost(Route::GramFromMoments) < cost(Route::NormalEquations)
}

#[cfg(test)]
pub(crate) mod test_support {
    pub use crate::test_support::*;

    /// The primal normal-equations solution, the reference every route is checked against.
    pub fn primal(samples: &crate::fit::Samples<'_>, options: &crate::fit::FitOptions) -> Vec<f64> {
        crate::fit::NormalEquations::assemble(samples, options.lmax, &crate::fit::never).unwrap().solve(options).unwrap().coefficients
    }
}

#[cfg(test)]
mod tests {
    use faer::{Mat, Par};

    use crate::dense::cholesky_in_place;

    use super::test_support::*;
    use super::*;

    /// `κ₁` of an SPD matrix from its explicit inverse (solves with the identity's columns).
    fn explicit_condition(a: &Mat<f64>) -> f64 {
        let n = a.nrows();
        let mut factor = a.clone();
        cholesky_in_place(factor.as_mut(), Par::Seq).unwrap();
        let mut inverse = Mat::<f64>::identity(n, n);
        cholesky_solve_in_place(factor.as_ref(), inverse.as_mut(), Par::Seq);
        let norm1 = |m: &Mat<f64>| (0..n).map(|j| (0..n).map(|i| m[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
        norm1(a) * norm1(&inverse)
    }

    #[test]
    fn the_condition_estimate_is_within_a_factor_3_of_the_explicit_inverse() {
        // B Bᵀ + δI with B random: κ from about 10 to 1e12 as δ shrinks; a graded
        // diagonal (1 to 1e8) with a small symmetric perturbation; and the 8 × 8 Hilbert matrix.
        let n = 60;
        let b = random(n * n, 3);
        let mut cases = Vec::new();
        for delta in [1e1, 1e-2, 1e-6, 1e-10] {
            cases.push(Mat::from_fn(n, n, |i, j| {
                (0..n / 2).map(|t| b[i * n + t] * b[j * n + t]).sum::<f64>() + if i == j { delta } else { 0.0 }
            }));
        }
        cases.push(Mat::from_fn(8, 8, |i, j| 1.0 / (i + j + 1) as f64));
        cases.push(Mat::from_fn(
            n,
            n,
            |i, j| if i == j { 10f64.powf(8.0 * i as f64 / n as f64) } else { 0.0 } + 1e-3 * b[i * n + j] * b[j * n + i],
        ));
        for a in cases {
            let truth = explicit_condition(&a);
            let mut factor = a.clone();
            cholesky_in_place(factor.as_mut(), Par::Seq).unwrap();
            let estimate = condition_estimate(factor.as_ref(), symmetric_norm1(a.as_ref()));
            assert!(estimate <= truth * (1.0 + 1e-3) && estimate >= truth / 3.0, "estimate {estimate:e}, truth {truth:e}");
        }
    }

    #[test]
    fn adjoint_equals_transposed_basis_matrix() {
        let lmax = 17;
        let (theta, phi) = directions(300, 1);
        let k = sh::num_coefficients(lmax);
        let values: Vec<f64> = (0..600).map(|i| ((i * 31) % 17) as f64 / 9.0 - 0.8).collect();
        let a = fit::basis_matrix(&theta, &phi, lmax).unwrap();
        let got = adjoint(&theta, &phi, &values, 2, lmax, &fit::never).unwrap();
        let mut want = vec![0.0; k * 2];
        for i in 0..300 {
            for j in 0..k {
                for c in 0..2 {
                    want[j * 2 + c] += a[i * k + j] * values[i * 2 + c];
                }
            }
        }
        assert!(relative_difference(&got, &want) < 1e-13, "{}", relative_difference(&got, &want));
    }

    #[test]
    fn adjoint_keeps_high_orders_accurate() {
        // The rotated cos/sin(mφ) must not drift at high order.
        let lmax = 300;
        let (theta, phi) = (vec![1.1, 2.0], vec![2.9, -3.1]);
        let values = vec![1.0, -0.5];
        let k = sh::num_coefficients(lmax);
        let a = fit::basis_matrix(&theta, &phi, lmax).unwrap();
        let got = adjoint(&theta, &phi, &values, 1, lmax, &fit::never).unwrap();
        let want: Vec<f64> = (0..k).map(|j| a[j] - 0.5 * a[k + j]).collect();
        let err = got.iter().zip(&want).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn route_names_round_trip_and_unknown_names_are_refused() {
        for r in Route::ALL {
            assert_eq!(Route::from_name(r.name()).unwrap(), Some(r));
        }
        assert_eq!(Route::from_name("auto").unwrap(), None);
        assert!(Route::from_name("lsqr").is_err());
    }

    #[test]
    fn dispatcher_prefers_the_kernel_for_few_points_and_moments_for_many() {
        let options = FitOptions { lmax: 60, nu: 5e-5, regulariser: Regulariser::LaplaceBeltrami };
        assert_eq!(choose(1000, &options, 1), Route::KernelForm);
        assert_eq!(choose(160_000, &options, 1), Route::ConjugateGradient);
        // The paper's size at lmax 100 (the bunny): CG measured 0.38 s, the kernel 0.80 s.
        assert_eq!(choose(3485, &FitOptions { lmax: 100, ..options }, 1), Route::ConjugateGradient);
        let unregularised = FitOptions { nu: 0.0, ..options };
        assert_ne!(choose(1000, &unregularised, 1), Route::KernelForm);
        assert_eq!(choose(160_000, &unregularised, 1), Route::ConjugateGradient);
        // Nearly square and unregularised: the reference route.
        assert_eq!(choose(4000, &unregularised, 1), Route::NormalEquations);
        // At low degree the dense moment solve is cheaper than iterating.
        let low = FitOptions { lmax: 12, ..unregularised };
        assert_eq!(choose(160_000, &low, 1), Route::GramFromMoments);
        // n ≈ k with a penalty at lmax 100: CG, not the n³ kernel form.
        let square = FitOptions { lmax: 100, ..options };
        assert_eq!(choose(10_242, &square, 1), Route::ConjugateGradient);
    }

    #[test]
    fn the_dispatcher_follows_the_measured_penalty_and_component_costs() {
        // Measured on this machine (docs/performance.md, "Which route"), 2 threads.
        let lb = |lmax, nu| FitOptions { lmax, nu, regulariser: Regulariser::LaplaceBeltrami };
        // The armadillo's Cartesian fit (43,243 points, 3 components) at lmax 40, ν = 1e-3:
        // CG 41 iterations, 40.9 ms; the moment solve 61.3 ms.
        assert_eq!(choose(43_243, &lb(40, 1e-3), 3), Route::ConjugateGradient);
        // The bunny's (3,485 points) at ν = 1e-2: CG 13.0 ms against 56.4 ms.
        assert_eq!(choose(3485, &lb(40, 1e-2), 3), Route::ConjugateGradient);
        // Spot's radial fit (3,225 points) at ν = 1e-5: CG needs 375 iterations (191 ms),
        // the moment solve takes 56.5 ms.
        assert_eq!(choose(3225, &lb(40, 1e-5), 1), Route::GramFromMoments);
        // At lmax 60 the moment assembly's lmax⁵ loses to CG at ν = 1e-3 (83 ms against 370 ms).
        assert_eq!(choose(43_243, &lb(60, 1e-3), 3), Route::ConjugateGradient);
    }

    #[test]
    fn a_sweep_assembles_by_moments_where_the_dispatcher_would_iterate() {
        // CG forms no matrix, so a sweep (which needs one) must still pick the moment assembly.
        let options = FitOptions { lmax: 40, nu: 0.0, regulariser: Regulariser::None };
        assert_eq!(choose(8000, &options, 1), Route::ConjugateGradient);
        assert!(assembles_by_moments(8000, &options, 1));
        assert!(assembles_by_moments(160_000, &FitOptions { lmax: 60, ..options }, 1));
        assert!(!assembles_by_moments(3000, &options, 1)); // n < 2k
    }

    #[test]
    fn recovers_a_known_series() {
        let lmax = 8;
        let k = sh::num_coefficients(lmax);
        let truth: Vec<f64> = (0..k).map(|j| if j == 0 { 5.0 } else { ((j * 37) % 11) as f64 / 40.0 - 0.1 }).collect();
        let (theta, phi) = fibonacci(600);
        let radii = crate::fit::synthesize(&theta, &phi, &truth, 1, lmax).unwrap();
        let samples = Samples::radial(&theta, &phi, &radii);
        let fit =
            fit(&samples, &FitOptions { lmax, nu: 0.0, regulariser: Regulariser::None }, None, &crate::fit::never).map(|(f, _)| f).unwrap();
        for (a, b) in fit.coefficients.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-10);
        }
        assert!(fit.msd < 1e-11);
    }

    #[test]
    fn too_few_points_without_regularisation_is_an_error_that_names_the_fix() {
        let (theta, phi) = fibonacci(20);
        let radii = vec![1.0; 20];
        let samples = Samples::radial(&theta, &phi, &radii);
        let err = fit(&samples, &FitOptions { lmax: 6, nu: 0.0, regulariser: Regulariser::LaplaceBeltrami }, None, &crate::fit::never)
            .map(|(f, _)| f)
            .unwrap_err();
        assert_eq!(err, ShrsError::Underdetermined { n: 20, k: 49, lmax: 6, max_lmax: 3 });
        let ok = fit(&samples, &FitOptions { lmax: 6, nu: 1e-3, regulariser: Regulariser::LaplaceBeltrami }, None, &crate::fit::never)
            .map(|(f, _)| f);
        assert!(ok.is_ok());
    }

    #[test]
    fn interrupt_stops_assembly() {
        let (theta, phi) = fibonacci(100);
        let radii = vec![1.0; 100];
        let samples = Samples::radial(&theta, &phi, &radii);
        let err =
            fit(&samples, &FitOptions { lmax: 3, nu: 0.0, regulariser: Regulariser::None }, None, &|| true).map(|(f, _)| f).unwrap_err();
        assert_eq!(err, ShrsError::Interrupted);
    }
}
