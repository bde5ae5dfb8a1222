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

/// Points per ring: enough to integrate `f·μ·cos(mφ)` (frequency ≤ 4·lmax) exactly, rounded
/// up to a 2·3·5-smooth length for the FFT.
fn phi_points(lmax: usize) -> usize {
    let mut n = (4 * lmax + 1).max(2);
    loop {
        let mut r = n;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return n;
        }
        n += 1;
    }
}

/// `AᵀWA` as an operator, from the moments of the sample measure.
pub struct GramOperator {
    lmax: usize,
    /// Northern rings (half of the `2·lmax + 2`).
    half: usize,
    nphi: usize,
    /// Per order m: `P̄_lm(x_r)` for `l − m` even (rows) × northern rings (columns), and odd.
    even: Vec<Mat<f64>>,
    odd: Vec<Mat<f64>>,
    /// Per ring pair p: μ on the northern ring then on its mirror, `nphi` each, scaled by
    /// the ring's Gauss–Legendre weight and `2π/nphi` so the analysis is a plain sum.
    mu: Vec<f64>,
    /// Per ring (all `2·half`, Gauss–Legendre order): the weight times the Fourier
    /// coefficients of μ, `alpha[M]` (cos) and `beta[M]` (sin), M ≤ 2·lmax.
    ring_alpha: Vec<Vec<f64>>,
    ring_beta: Vec<Vec<f64>>,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl GramOperator {
    /// Build the operator for moments `s` (j-ordered, degree `2·lmax`).
    pub fn new(moments: &[f64], lmax: usize) -> Self {
        let top = 2 * lmax;
        debug_assert_eq!(moments.len(), sh::num_coefficients(top));
        let rings = 2 * lmax + 2;
        let half = rings / 2;
        let nphi = phi_points(lmax);
        let (nodes, weights) = gauss_legendre(rings);
        let mut planner = FftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(nphi);
        let inverse = planner.plan_fft_inverse(nphi);

        // Basis columns are needed on the northern rings only (the southern follow by parity).
        let mut per_ring = super::moments::mu_rings(moments, lmax, &nodes, |r| r < half);
        for (ring, &weight) in per_ring.iter_mut().zip(&weights) {
            ring.alpha.iter_mut().chain(ring.beta.iter_mut()).for_each(|v| *v *= weight);
        }
        let mut offsets = Vec::with_capacity(lmax + 1);
        let mut next = 0;
        for m in 0..=lmax {
            offsets.push(next);
            next += lmax + 1 - m;
        }
        let mut even = Vec::with_capacity(lmax + 1);
        let mut odd = Vec::with_capacity(lmax + 1);
        for m in 0..=lmax {
            let len = lmax + 1 - m;
            let at = |i: usize, p: usize| per_ring[p].columns[offsets[m] + i];
            even.push(Mat::from_fn(len.div_ceil(2), half, |i, p| at(2 * i, p)));
            odd.push(Mat::from_fn(len / 2, half, |i, p| at(2 * i + 1, p)));
        }
        // μ on each ring by one inverse FFT of its (weighted) Fourier coefficients.
        let scale = 2.0 * PI / nphi as f64;
        let mut mu = vec![0.0; rings * nphi];
        parallel::install(|| {
            mu.par_chunks_mut(2 * nphi).enumerate().for_each_init(
                || (vec![Complex64::default(); nphi], vec![Complex64::default(); inverse.get_inplace_scratch_len()]),
                |(buffer, scratch), (p, out)| {
                    let (north, south) = (&per_ring[p], &per_ring[rings - 1 - p]);
                    buffer.fill(Complex64::default());
                    // Two real signals in one transform: north + i·south.
                    for mm in 0..=top {
                        let zn = Complex64::new(north.alpha[mm], -north.beta[mm]) * if mm == 0 { 1.0 } else { 0.5 };
                        let zs = Complex64::new(south.alpha[mm], -south.beta[mm]) * if mm == 0 { 1.0 } else { 0.5 };
                        buffer[mm] += zn + Complex64::i() * zs;
                        if mm > 0 {
                            buffer[nphi - mm] += zn.conj() + Complex64::i() * zs.conj();
                        }
                    }
                    inverse.process_with_scratch(buffer, scratch);
                    for (j, z) in buffer.iter().enumerate() {
                        out[j] = scale * z.re;
                        out[nphi + j] = scale * z.im;
                    }
                },
            )
        });
        let (ring_alpha, ring_beta) = per_ring.into_iter().map(|r| (r.alpha, r.beta)).unzip();
        GramOperator { lmax, half, nphi, even, odd, mu, ring_alpha, ring_beta, forward, inverse }
    }

    /// The degree of the series the operator acts on.
    pub fn lmax(&self) -> usize {
        self.lmax
    }

    /// `y = AᵀWA x` for row-major `k × ncomp` blocks.
    pub fn apply(&self, x: &[f64], ncomp: usize) -> Vec<f64> {
        let lmax = self.lmax;
        let k = sh::num_coefficients(lmax);
        debug_assert_eq!(x.len(), k * ncomp);
        let (half, nphi, width) = (self.half, self.nphi, 2 * ncomp);
        let lm1 = lmax + 1;
        parallel::install(|| {
            // 1. Per order: the Fourier coefficients of f on every ring, north and south.
            //    spectra[((p·2 + h)·2ncomp + col)·(lmax+1) + m], col < ncomp cos, else sin.
            let per_order: Vec<(Mat<f64>, Mat<f64>)> = (0..=lmax)
                .into_par_iter()
                .map(|m| {
                    let norm = if m == 0 { 1.0 } else { SQRT_2 };
                    let gather = |parity: usize, rows: usize| {
                        Mat::from_fn(rows, width, |i, col| {
                            let l = m + 2 * i + parity;
                            let signed = if col < ncomp { m as i64 } else { -(m as i64) };
                            if m == 0 && col >= ncomp {
                                0.0
                            } else {
                                norm * x[sh::index(l, signed) * ncomp + col % ncomp]
                            }
                        })
                    };
                    let (pe, po) = (self.even[m].as_ref(), self.odd[m].as_ref());
                    let mut fe = Mat::<f64>::zeros(half, width);
                    let mut fo = Mat::<f64>::zeros(half, width);
                    product(fe.as_mut(), pe.transpose(), gather(0, pe.nrows()).as_ref());
                    if po.nrows() > 0 {
                        product(fo.as_mut(), po.transpose(), gather(1, po.nrows()).as_ref());
                    }
                    (fe, fo)
                })
                .collect();
            let mut spectra = vec![0.0; half * 2 * width * lm1];
            for (m, (fe, fo)) in per_order.iter().enumerate() {
                for p in 0..half {
                    for col in 0..width {
                        let (e, o) = (fe[(p, col)], fo[(p, col)]);
                        spectra[((p * 2) * width + col) * lm1 + m] = e + o;
                        spectra[((p * 2 + 1) * width + col) * lm1 + m] = e - o;
                    }
                }
            }
            // 2. Per ring pair and component: to the grid, times μ, and back.
            let mut coefficients = vec![0.0; half * 2 * width * lm1];
            coefficients.par_chunks_mut(2 * width * lm1).enumerate().for_each_init(
                || {
                    let scratch = self.forward.get_inplace_scratch_len().max(self.inverse.get_inplace_scratch_len());
                    (vec![Complex64::default(); nphi], vec![Complex64::default(); scratch])
                },
                |(buffer, scratch), (p, out)| {
                    let mu_north = &self.mu[2 * p * nphi..(2 * p + 1) * nphi];
                    let mu_south = &self.mu[(2 * p + 1) * nphi..(2 * p + 2) * nphi];
                    for c in 0..ncomp {
                        let spectrum = |h: usize, col: usize| {
                            let at = ((p * 2 + h) * width + col) * lm1;
                            &spectra[at..at + lm1]
                        };
                        let (an, bn, as_, bs) = (spectrum(0, c), spectrum(0, ncomp + c), spectrum(1, c), spectrum(1, ncomp + c));
                        buffer.fill(Complex64::default());
                        for m in 0..=lmax {
                            let f = if m == 0 { 1.0 } else { 0.5 };
                            let zn = Complex64::new(an[m], -bn[m]) * f;
                            let zs = Complex64::new(as_[m], -bs[m]) * f;
                            buffer[m] += zn + Complex64::i() * zs;
                            if m > 0 {
                                buffer[nphi - m] += zn.conj() + Complex64::i() * zs.conj();
                            }
                        }
                        self.inverse.process_with_scratch(buffer, scratch);
                        for (j, z) in buffer.iter_mut().enumerate() {
                            *z = Complex64::new(z.re * mu_north[j], z.im * mu_south[j]);
                        }
                        self.forward.process_with_scratch(buffer, scratch);
                        for m in 0..=lmax {
                            let w = buffer[m];
                            let v = buffer[(nphi - m) % nphi].conj();
                            let (gn, gs) = (0.5 * (w + v), 0.5 * (w - v) * Complex64::new(0.0, -1.0));
                            // ∫ g cos mφ = Re G[m] and ∫ g sin mφ = −Im G[m] (scales are in μ).
                            out[(0 * width + c) * lm1 + m] = gn.re;
                            out[(0 * width + ncomp + c) * lm1 + m] = -gn.im;
                            out[(width + c) * lm1 + m] = gs.re;
                            out[(width + ncomp + c) * lm1 + m] = -gs.im;
                        }
                    }
                },
            );
            // 3. Per order: analyse back onto the coefficients.
            let per_order: Vec<(Mat<f64>, Mat<f64>)> = (0..=lmax)
                .into_par_iter()
                .map(|m| {
                    let (pe, po) = (self.even[m].as_ref(), self.odd[m].as_ref());
                    let sums = |sign: f64| {
                        Mat::from_fn(half, width, |p, col| {
                            coefficients[((p * 2) * width + col) * lm1 + m] + sign * coefficients[((p * 2 + 1) * width + col) * lm1 + m]
                        })
                    };
                    let mut ye = Mat::<f64>::zeros(pe.nrows(), width);
                    let mut yo = Mat::<f64>::zeros(po.nrows(), width);
                    product(ye.as_mut(), pe, sums(1.0).as_ref());
                    if po.nrows() > 0 {
                        product(yo.as_mut(), po, sums(-1.0).as_ref());
                    }
                    (ye, yo)
                })
                .collect();
            let mut y = vec![0.0; k * ncomp];
            for (m, (ye, yo)) in per_order.iter().enumerate() {
                let norm = if m == 0 { 1.0 } else { SQRT_2 };
                for i in 0..lm1 - m {
                    let l = m + i;
                    let (block, row) = if i % 2 == 0 { (ye, i / 2) } else { (yo, i / 2) };
                    for c in 0..ncomp {
                        y[sh::index(l, m as i64) * ncomp + c] = norm * block[(row, c)];
                        if m > 0 {
                            y[sh::index(l, -(m as i64)) * ncomp + c] = norm * block[(row, ncomp + c)];
                        }
                    }
                }
            }
            y
        })
    }

    /// `P̄_lm(x_r)` for l = m..=lmax (rows) over all rings in Gauss–Legendre order.
    fn full_table(&self, m: usize, lmin: usize) -> Mat<f64> {
        let rings = 2 * self.half;
        Mat::from_fn(self.lmax + 1 - lmin, rings, |i, r| {
            let i = i + lmin - m;
            let (p, sign) = if r < self.half { (r, 1.0) } else { (rings - 1 - r, if i % 2 == 0 { 1.0 } else { -1.0 }) };
            sign * if i % 2 == 0 { self.even[m][(i / 2, p)] } else { self.odd[m][(i / 2, p)] }
        })
    }

    /// The exact block of `AᵀWA` for order `m`: rows and columns are the cos functions of
    /// degrees lmin..=lmax (`lmin ≥ m`), then (for m > 0) the sin functions.
    pub fn order_block(&self, m: usize, lmin: usize) -> Mat<f64> {
        let table = self.full_table(m, lmin);
        let (len, rings) = (table.nrows(), table.ncols());
        // ∫ cos² (or sin², cos·sin) against μ on a ring: the φ-mean of μ and its 2m harmonic.
        let weighting = |pick: fn(f64, f64, f64) -> f64| {
            let mut scaled = table.clone();
            for r in 0..rings {
                let (a0, a2, b2) = if m == 0 {
                    (self.ring_alpha[r][0], 0.0, 0.0)
                } else {
                    (self.ring_alpha[r][0], self.ring_alpha[r][2 * m], self.ring_beta[r][2 * m])
                };
                let d = pick(a0, a2, b2);
                for i in 0..len {
                    scaled[(i, r)] *= d;
                }
            }
            let mut out = Mat::<f64>::zeros(len, len);
            product(out.as_mut(), scaled.as_ref(), table.transpose());
            out
        };
        if m == 0 {
            return weighting(|a0, _, _| 2.0 * PI * a0);
        }
        let cc = weighting(|a0, a2, _| 2.0 * PI * a0 + PI * a2);
        let ss = weighting(|a0, a2, _| 2.0 * PI * a0 - PI * a2);
        let cs = weighting(|_, _, b2| PI * b2);
        Mat::from_fn(2 * len, 2 * len, |i, j| match (i < len, j < len) {
            (true, true) => cc[(i, j)],
            (false, false) => ss[(i - len, j - len)],
            (true, false) => cs[(i, j - len)],
            (false, true) => cs[(j, i - len)],
        })
    }
}

impl GramOperator {
    /// The diagonal of [`GramOperator::order_block`] without the rest of the block.
    pub fn order_diagonal(&self, m: usize, lmin: usize) -> Vec<f64> {
        let table = self.full_table(m, lmin);
        let weight = |r: usize, sign: f64| {
            if m == 0 {
                2.0 * PI * self.ring_alpha[r][0]
            } else {
                2.0 * PI * self.ring_alpha[r][0] + sign * PI * self.ring_alpha[r][2 * m]
            }
        };
        let signs: &[f64] = if m == 0 { &[1.0] } else { &[1.0, -1.0] };
        signs
            .iter()
            .flat_map(|&sign| {
                let table = &table;
                (0..table.nrows()).map(move |i| (0..table.ncols()).map(|r| table[(i, r)] * table[(i, r)] * weight(r, sign)).sum())
            })
            .collect()
    }
}

/// `out = a · b`, sequential (callers parallelise over orders or rings).
fn product(out: faer::MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    faer::linalg::matmul::matmul(out, Accum::Replace, a, b, 1.0, Par::Seq);
}

/// The coefficient indices of order `m`'s block, in [`GramOperator::order_block`]'s order.
fn block_indices(m: usize, lmin: usize, lmax: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (lmin..=lmax).map(|l| sh::index(l, m as i64)).collect();
    if m > 0 {
        out.extend((lmin..=lmax).map(|l| sh::index(l, -(m as i64))));
    }
    out
}

/// The degree up to which [`Preconditioner::LowDegreeDense`] keeps the whole matrix.
/// Measured on the mannequin (lmax 60) and bunny (lmax 100) at ν = 5e-5: 12 → 260, 24 →
/// 156, 32 → 108, 40 → 76 iterations on the bunny, but the block's `k₀³/3` factorisation
/// and `2k₀²` per-iteration solve grow faster than the iterations shrink past about 24.
fn dense_degree(lmax: usize) -> usize {
    lmax.min(24)
}

/// `ν R_jj`, or 0 without a penalty.
fn penalty(options: &FitOptions, j: usize) -> f64 {
    if options.nu > 0.0 {
        options.nu * options.regulariser.penalty(sh::degree(j))
    } else {
        0.0
    }
}

/// The preconditioner `M ≈ AᵀWA + νR`, block diagonal: dense blocks (their coefficient
/// indices and Cholesky factors) and the exact diagonal everywhere else.
struct Inverse {
    blocks: Vec<(Vec<usize>, Mat<f64>)>,
    /// `1 / (AᵀWA + νR)_jj` for coefficients in no block (0 for those in a block).
    diagonal: Vec<f64>,
    /// An estimate of `M`'s smallest eigenvalue: the diagonal's least entry, or a block's
    /// `1 / ‖B⁻¹‖₁` (Hager–Higham).
    lambda_min: f64,
    /// An upper bound on `M`'s largest eigenvalue: the diagonal's largest entry, or a
    /// block's `‖L‖₁ ‖L‖∞`.
    lambda_max: f64,
}

impl Inverse {
    /// The dense block over degrees `≤ low`, Cholesky-factored: from the moments alone, so
    /// it can be built while the operator is ([`Inverse::build`] takes it).
    fn low_block(moments: &[f64], low: usize, options: &FitOptions) -> Result<(Vec<usize>, Mat<f64>)> {
        let indices: Vec<usize> = (0..sh::num_coefficients(low)).collect();
        let mut block = super::moments::gram_from_moments(&moments[..sh::num_coefficients(2 * low)], low, &crate::fit::never)?;
        for &j in &indices {
            block[(j, j)] += penalty(options, j);
        }
        // The largest block by far: it gets every thread the pool can spare.
        super::cholesky_in_place(block.as_mut(), parallel::faer_par()).map_err(|i| ShrsError::NotPositiveDefinite {
            pivot: i,
            degree: sh::degree(i),
            k: sh::num_coefficients(options.lmax),
        })?;
        Ok((indices, block))
    }

    /// The preconditioner of `kind`; `low_block` is [`Inverse::low_block`] at
    /// [`dense_degree`] for [`Preconditioner::LowDegreeDense`], `None` otherwise.
    fn build(
        op: &GramOperator,
        low_block: Option<Result<(Vec<usize>, Mat<f64>)>>,
        options: &FitOptions,
        kind: Preconditioner,
    ) -> Result<(Self, f64)> {
        let lmax = op.lmax;
        let k = sh::num_coefficients(lmax);
        let low = low_block.is_some().then(|| dense_degree(lmax));
        let not_positive = |j: usize| ShrsError::NotPositiveDefinite { pivot: j, degree: sh::degree(j), k };
        // Task m: order m's degrees above the dense block. Each part: its indices, and a
        // Cholesky factor (`true`) or the diagonal as one column.
        let mut parts: Vec<Result<(Vec<usize>, Mat<f64>, bool)>> = parallel::install(|| {
            (0..=lmax)
                .into_par_iter()
                .filter(|&m| low.map_or(true, |low| m.max(low + 1) <= lmax))
                .map(|task| {
                    let dense = kind == Preconditioner::OrderBlocks;
                    let lmin = low.map_or(task, |low| task.max(low + 1));
                    let indices = block_indices(task, lmin, lmax);
                    let mut block = if dense {
                        op.order_block(task, lmin)
                    } else {
                        let d = op.order_diagonal(task, lmin);
                        Mat::from_fn(d.len(), 1, |i, _| d[i])
                    };
                    for (i, &j) in indices.iter().enumerate() {
                        block[(i, if dense { i } else { 0 })] += penalty(options, j);
                    }
                    if dense {
                        super::cholesky_in_place(block.as_mut(), Par::Seq).map_err(|i| not_positive(indices[i]))?;
                    }
                    Ok((indices, block, dense))
                })
                .collect()
        });
        if let Some(block) = low_block {
            parts.push(block.map(|(indices, factor)| (indices, factor, true)));
        }
        let parts = parts.into_iter().collect::<Result<Vec<_>>>()?;
        let mut diagonal = vec![0.0; k];
        let mut blocks = Vec::new();
        // M's spectrum is the union of its blocks' and its diagonal's: the end-to-end bound
        // needs its smallest eigenvalue, and κ(M) scales CG's κ(M⁻¹G) to an estimate of κ(G).
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for (indices, factor, is_factor) in parts {
            if !is_factor {
                for (i, &j) in indices.iter().enumerate() {
                    let d = factor[(i, 0)];
                    if !(d > 0.0) {
                        return Err(not_positive(j));
                    }
                    lo = lo.min(d);
                    hi = hi.max(d);
                    diagonal[j] = 1.0 / d;
                }
            } else {
                lo = lo.min(1.0 / super::inverse_norm1(factor.as_ref()));
                let n = factor.nrows();
                let column = (0..n).map(|j| (j..n).map(|i| factor[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
                let row = (0..n).map(|i| (0..=i).map(|j| factor[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
                // ‖B‖₂ = ‖L‖₂² ≤ ‖L‖₁ ‖L‖∞.
                hi = hi.max(column * row);
                blocks.push((indices, factor));
            }
        }
        Ok((Inverse { blocks, diagonal, lambda_min: lo, lambda_max: hi }, hi / lo))
    }

    /// `xᵀ M x` of each column of row-major `x`.
    fn norm_squared(&self, x: &[f64], ncomp: usize) -> Vec<f64> {
        let mut out = vec![0.0; ncomp];
        for (i, &v) in x.iter().enumerate() {
            let d = self.diagonal[i / ncomp];
            if d > 0.0 {
                out[i % ncomp] += v * v / d;
            }
        }
        for (indices, factor) in &self.blocks {
            let n = indices.len();
            for (c, out) in out.iter_mut().enumerate() {
                for i in 0..n {
                    let t: f64 = (i..n).map(|j| factor[(j, i)] * x[indices[j] * ncomp + c]).sum();
                    *out += t * t;
                }
            }
        }
        out
    }

    fn apply(&self, r: &[f64], ncomp: usize) -> Vec<f64> {
        let mut z: Vec<f64> = r.iter().enumerate().map(|(i, v)| v * self.diagonal[i / ncomp]).collect();
        if self.blocks.is_empty() {
            return z;
        }
        let solved: Vec<Mat<f64>> = parallel::install(|| {
            self.blocks
                .par_iter()
                .map(|(indices, factor)| {
                    let mut rhs = Mat::from_fn(indices.len(), ncomp, |i, c| r[indices[i] * ncomp + c]);
                    super::cholesky_solve_in_place(factor.as_ref(), rhs.as_mut(), Par::Seq);
                    rhs
                })
                .collect()
        });
        for ((indices, _), block) in self.blocks.iter().zip(&solved) {
            for (i, &j) in indices.iter().enumerate() {
                for c in 0..ncomp {
                    z[j * ncomp + c] = block[(i, c)];
                }
            }
        }
        z
    }
}

/// The extreme eigenvalues' ratio of the symmetric tridiagonal Lanczos matrix of a CG run,
/// from its step lengths `alpha` and residual ratios `beta`.
fn lanczos_condition(alpha: &[f64], beta: &[f64]) -> f64 {
    match lanczos_extremes(alpha, beta) {
        None => 1.0,
        Some((smallest, largest)) if smallest > 0.0 => largest / smallest,
        Some(_) => f64::INFINITY,
    }
}

/// The smallest and largest eigenvalues (Ritz values) of the Lanczos matrix of a CG run;
/// `None` before its first step.
fn lanczos_extremes(alpha: &[f64], beta: &[f64]) -> Option<(f64, f64)> {
    let n = alpha.len();
    if n == 0 {
        return None;
    }
    let mut diagonal = vec![0.0; n];
    let mut off = vec![0.0; n.saturating_sub(1)];
    for j in 0..n {
        diagonal[j] = 1.0 / alpha[j] + if j > 0 { beta[j - 1] / alpha[j - 1] } else { 0.0 };
        if j + 1 < n {
            off[j] = beta[j].sqrt() / alpha[j];
        }
    }
    // Sturm counts: the number of eigenvalues below `x`.
    let below = |x: f64| {
        let mut count = 0;
        let mut q = 1.0;
        for j in 0..n {
            let e2 = if j > 0 { off[j - 1] * off[j - 1] } else { 0.0 };
            q = diagonal[j] - x - if j > 0 { e2 / q } else { 0.0 };
            if q == 0.0 {
                q = f64::MIN_POSITIVE;
            }
            if q < 0.0 {
                count += 1;
            }
        }
        count
    };
    let radius = (0..n)
        .map(|j| diagonal[j].abs() + if j > 0 { off[j - 1].abs() } else { 0.0 } + if j + 1 < n { off[j].abs() } else { 0.0 })
        .fold(0.0f64, f64::max);
    let bisect = |index: usize| {
        let (mut lo, mut hi) = (0.0, radius);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if below(mid) > index {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo <= 1e-15 * hi {
                break;
            }
        }
        0.5 * (lo + hi)
    };
    Some((bisect(0), bisect(n - 1)))
}

/// Why a column cannot be certified within the cap, judged by how fast its residual fell
/// over the latter half of its iterations: `None` while it may still make it.
/// `checks` are its `(iteration, relative residual)` at earlier periodic checks.
///
/// Not the average rate since the start: CG falls fastest at first, and an
/// ill-conditioned system then crawls (the unregularised mannequin at lmax 60 sat near
/// 1e-4 for hundreds of iterations before reaching its cap). Nor the last few
/// iterations: the residual is not monotone, and well-posed systems that take a few
/// hundred iterations have stretches where it rises. The projection must also overshoot
/// twice the cap before it counts, because CG often speeds up as it resolves the
/// extreme eigenvalues.
fn hopeless(checks: &[(usize, f64)], iterations: usize, relative: f64, condition: f64, cap: usize, target: f64) -> Option<String> {
    let &(then, before) = checks.iter().rev().find(|&&(at, _)| 2 * at <= iterations)?;
    if iterations < 40 || iterations <= then || !(before > 0.0) {
        return None;
    }
    let goal = target / condition.max(1.0);
    if relative <= goal {
        return None;
    }
    let rate = (relative / before).powf(1.0 / (iterations - then) as f64);
    let needed = if rate < 1.0 { (goal / relative).ln() / rate.ln() } else { f64::INFINITY };
    (iterations as f64 + needed > 2.0 * cap as f64).then(|| {
        format!(
            "at its rate since iteration {then} (residual ×{rate:.4} per iteration, now {relative:.1e}) CG would need \
             about {} more iterations to certify 1e-9, past the cap {cap}",
            if needed.is_finite() { format!("{needed:.0}") } else { "unboundedly many".into() }
        )
    })
}

/// What a CG run ended with.
struct Outcome {
    x: Vec<f64>,
    iterations: usize,
    /// Worst column's recomputed preconditioned relative residual.
    relative_residual: f64,
    condition: f64,
    /// The extreme Ritz values of `M⁻¹G` seen by any column (its spectrum is the same for
    /// all): estimates of its smallest and largest eigenvalues, from inside the spectrum.
    ritz: (f64, f64),
    /// The worst column's product of the two: what convergence certifies. The product of
    /// the two maxima above can exceed it when different columns hold them.
    error_bound: f64,
    /// `None` when certified; else why not.
    failure: Option<String>,
    /// The probe judged Jacobi too slow: `x` is where CG got to.
    handover: bool,
}

/// Preconditioned CG for each column of `rhs` (row-major `k × ncomp`), sharing the
/// operator products across columns.
///
/// `start` is the first iterate (zero if `None`); residuals stay relative to the
/// zero start's, so a warm start is certified to the same target. With `probe`, CG stops
/// after that many iterations with `handover` set if it projects more than
/// [`JACOBI_ENOUGH`] in all.
#[allow(clippy::too_many_arguments)]
fn conjugate_gradients(
    op: &GramOperator,
    options: &FitOptions,
    inverse: &Inverse,
    rhs: &[f64],
    ncomp: usize,
    settings: &Settings,
    start: Option<&[f64]>,
    probe: Option<usize>,
    target: f64,
    interrupt: Interrupt<'_>,
) -> Result<Outcome> {
    let k = sh::num_coefficients(op.lmax);
    let penalty: Vec<f64> = (0..k).map(|j| penalty(options, j)).collect();
    let system = |v: &[f64]| {
        let mut y = op.apply(v, ncomp);
        for (i, out) in y.iter_mut().enumerate() {
            *out += penalty[i / ncomp] * v[i];
        }
        y
    };
    let column_dot = |a: &[f64], b: &[f64]| {
        let mut out = vec![0.0; ncomp];
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            out[i % ncomp] += x * y;
        }
        out
    };
    let reference = column_dot(rhs, &inverse.apply(rhs, ncomp));
    let (mut x, mut r) = match start {
        Some(x) => {
            let ax = system(x);
            (x.to_vec(), rhs.iter().zip(&ax).map(|(b, a)| b - a).collect::<Vec<_>>())
        }
        None => (vec![0.0; k * ncomp], rhs.to_vec()),
    };
    let mut z = inverse.apply(&r, ncomp);
    let mut rz = column_dot(&r, &z);
    let mut p = z.clone();
    let mut active: Vec<bool> = reference.iter().map(|&v| v > 0.0).collect();
    let mut history: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); ncomp];
    let mut condition = vec![1.0f64; ncomp];
    let mut ritz = (f64::INFINITY, 0.0f64);
    let mut relative = vec![0.0f64; ncomp];
    let mut iterations = 0;
    let relative_of = |rz: f64, c: usize| (rz.max(0.0) / reference[c]).sqrt();
    // (iteration, relative residual) of each column at the periodic checks since its
    // last restart, to see how fast it is falling.
    let mut checks: Vec<Vec<(usize, f64)>> = vec![Vec::new(); ncomp];
    let mut failure = None;
    while active.iter().any(|&a| a) {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        if iterations >= settings.max_iterations {
            failure = Some(format!("the iteration cap {} was reached", settings.max_iterations));
            break;
        }
        iterations += 1;
        let q = system(&p);
        let pq = column_dot(&p, &q);
        let mut alpha = vec![0.0; ncomp];
        if (0..ncomp).any(|c| active[c] && !(pq[c] > 0.0)) {
            failure = Some("the system lost positive definiteness in rounding (pᵀAp ≤ 0)".into());
            break;
        }
        for c in 0..ncomp {
            if active[c] {
                alpha[c] = rz[c] / pq[c];
            }
        }
        for i in 0..k * ncomp {
            let a = alpha[i % ncomp];
            x[i] += a * p[i];
            r[i] -= a * q[i];
        }
        z = inverse.apply(&r, ncomp);
        let rz_new = column_dot(&r, &z);
        let mut beta = vec![0.0; ncomp];
        let mut check = false;
        for c in 0..ncomp {
            if !active[c] {
                continue;
            }
            beta[c] = rz_new[c] / rz[c];
            history[c].0.push(alpha[c]);
            history[c].1.push(beta[c]);
            relative[c] = relative_of(rz_new[c], c);
            check |= relative[c] <= target || iterations % 20 == 0;
        }
        if check {
            for c in 0..ncomp {
                if active[c] {
                    condition[c] = condition[c].max(lanczos_condition(&history[c].0, &history[c].1));
                    if let Some((smallest, largest)) = lanczos_extremes(&history[c].0, &history[c].1) {
                        ritz = (ritz.0.min(smallest), ritz.1.max(largest));
                    }
                }
            }
            if let Some(c) = (0..ncomp).find(|&c| active[c] && condition[c] > MAX_CERTIFIABLE_CONDITION) {
                failure = Some(format!(
                    "the preconditioned system's condition estimate {:.2e} is too large to certify 1e-9 in double precision",
                    condition[c]
                ));
                break;
            }
            if iterations % 20 == 0 {
                if let Some(reason) = (0..ncomp)
                    .filter(|&c| active[c])
                    .find_map(|c| hopeless(&checks[c], iterations, relative[c], condition[c], settings.max_iterations, target))
                {
                    failure = Some(reason);
                    break;
                }
                for c in 0..ncomp {
                    checks[c].push((iterations, relative[c]));
                }
            }
        }
        if probe == Some(iterations) {
            let projected = (0..ncomp)
                .filter(|&c| active[c])
                .map(|c| {
                    let goal = target / condition[c].max(lanczos_condition(&history[c].0, &history[c].1));
                    if relative[c] <= goal {
                        0.0
                    } else if relative[c] >= 1.0 {
                        f64::INFINITY
                    } else {
                        iterations as f64 * goal.ln() / relative[c].ln()
                    }
                })
                .fold(0.0, f64::max);
            if projected > JACOBI_ENOUGH {
                return Ok(Outcome {
                    x,
                    iterations,
                    relative_residual: relative.iter().cloned().fold(0.0, f64::max),
                    condition: condition.iter().cloned().fold(1.0, f64::max),
                    ritz,
                    error_bound: worst_bound(&relative, &condition),
                    failure: None,
                    handover: true,
                });
            }
        }
        let claimed: Vec<usize> = (0..ncomp).filter(|&c| active[c] && relative[c] * condition[c] <= target).collect();
        if !claimed.is_empty() {
            // Recompute the residual from scratch: the recursive one can drift below it.
            let true_r: Vec<f64> = {
                let ax = system(&x);
                rhs.iter().zip(&ax).map(|(b, a)| b - a).collect()
            };
            let true_z = inverse.apply(&true_r, ncomp);
            let true_rz = column_dot(&true_r, &true_z);
            for c in 0..ncomp {
                if !active[c] {
                    continue;
                }
                relative[c] = relative_of(true_rz[c], c);
                if relative[c] * condition[c] <= target {
                    active[c] = false;
                } else if claimed.contains(&c) {
                    // Restart this column from the true residual.
                    for i in (c..k * ncomp).step_by(ncomp) {
                        r[i] = true_r[i];
                        z[i] = true_z[i];
                        p[i] = true_z[i];
                    }
                    rz[c] = true_rz[c];
                    history[c] = (Vec::new(), Vec::new());
                    checks[c].clear();
                    continue;
                }
            }
            for c in 0..ncomp {
                if active[c] && !claimed.contains(&c) {
                    // Keep its recursive residual; only the claimed columns were restarted.
                    for i in (c..k * ncomp).step_by(ncomp) {
                        p[i] = z[i] + beta[c] * p[i];
                    }
                    rz[c] = rz_new[c];
                }
            }
            continue;
        }
        for i in 0..k * ncomp {
            let c = i % ncomp;
            if active[c] {
                p[i] = z[i] + beta[c] * p[i];
            }
        }
        for c in 0..ncomp {
            if active[c] {
                rz[c] = rz_new[c];
            }
        }
    }
    Ok(Outcome {
        x,
        iterations,
        relative_residual: relative.iter().cloned().fold(0.0, f64::max),
        condition: condition.iter().cloned().fold(1.0, f64::max),
        ritz,
        error_bound: worst_bound(&relative, &condition),
        failure,
        handover: false,
    })
}

/// The largest `relative · condition` over the columns.
fn worst_bound(relative: &[f64], condition: &[f64]) -> f64 {
    relative.iter().zip(condition).map(|(r, c)| r * c).fold(0.0, f64::max)
}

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

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;
    use crate::fit::{self, Regulariser};

    fn moments_of(theta: &[f64], phi: &[f64], weights: &[f64], lmax: usize) -> Vec<f64> {
        crate::routes::adjoint(theta, phi, weights, 1, 2 * lmax, &fit::never).unwrap()
    }

    fn test_vector(k: usize, ncomp: usize) -> Vec<f64> {
        (0..k * ncomp).map(|i| (((i * 7919) % 1013) as f64 / 1013.0 - 0.5) / (1.0 + sh::degree(i / ncomp) as f64)).collect()
    }

    #[test]
    fn operator_equals_the_dense_gram_product() {
        let (theta, phi) = directions(700, 21);
        let weights: Vec<f64> = (0..700).map(|i| 0.3 + ((i * 11) % 7) as f64 / 3.0).collect();
        for lmax in [0usize, 1, 2, 7, 30] {
            let moments = moments_of(&theta, &phi, &weights, lmax);
            let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
            let op = GramOperator::new(&moments, lmax);
            let k = sh::num_coefficients(lmax);
            for ncomp in [1usize, 3] {
                let x = test_vector(k, ncomp);
                let got = op.apply(&x, ncomp);
                let mut want = vec![0.0; k * ncomp];
                for a in 0..k {
                    for b in 0..k {
                        for c in 0..ncomp {
                            want[a * ncomp + c] += gram[(a, b)] * x[b * ncomp + c];
                        }
                    }
                }
                let diff = relative_difference(&got, &want);
                assert!(diff < 1e-12, "lmax {lmax} ncomp {ncomp}: {diff}");
            }
        }
    }

    #[test]
    fn operator_is_exact_at_degree_100() {
        let (theta, phi) = directions(300, 8);
        let weights = vec![1.0; 300];
        let lmax = 100;
        let moments = moments_of(&theta, &phi, &weights, lmax);
        let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
        let op = GramOperator::new(&moments, lmax);
        let k = sh::num_coefficients(lmax);
        let x = test_vector(k, 1);
        let got = op.apply(&x, 1);
        let want: Vec<f64> = (0..k).map(|a| (0..k).map(|b| gram[(a, b)] * x[b]).sum()).collect();
        let diff = relative_difference(&got, &want);
        assert!(diff < 1e-12, "{diff}");
    }

    #[test]
    fn order_blocks_are_the_gram_matrix_entries() {
        let (theta, phi) = directions(500, 4);
        let weights: Vec<f64> = (0..500).map(|i| 1.0 + (i % 3) as f64).collect();
        let lmax = 9;
        let moments = moments_of(&theta, &phi, &weights, lmax);
        let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
        let op = GramOperator::new(&moments, lmax);
        let scale = (0..gram.nrows()).map(|j| gram[(j, j)]).fold(0.0, f64::max);
        for m in 0..=lmax {
            let block = op.order_block(m, m);
            let indices = block_indices(m, m, lmax);
            for (i, &a) in indices.iter().enumerate() {
                for (j, &b) in indices.iter().enumerate() {
                    assert!((block[(i, j)] - gram[(a, b)]).abs() < 1e-13 * scale, "m {m} ({a}, {b})");
                }
            }
        }
    }

    #[test]
    fn lanczos_condition_of_a_known_spectrum() {
        // CG on diag(1, 2, …, 50) from b = ones: the Ritz values after 50 steps are exact.
        let n = 50;
        let a: Vec<f64> = (1..=n).map(|v| v as f64).collect();
        let (mut x, mut r) = (vec![0.0; n], vec![1.0; n]);
        let mut p = r.clone();
        let mut rr: f64 = r.iter().map(|v| v * v).sum();
        let (mut alphas, mut betas) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let q: Vec<f64> = p.iter().zip(&a).map(|(p, a)| p * a).collect();
            let alpha = rr / p.iter().zip(&q).map(|(p, q)| p * q).sum::<f64>();
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * q[i];
            }
            let rr_new: f64 = r.iter().map(|v| v * v).sum();
            alphas.push(alpha);
            betas.push(rr_new / rr);
            for i in 0..n {
                p[i] = r[i] + rr_new / rr * p[i];
            }
            rr = rr_new;
        }
        let kappa = lanczos_condition(&alphas, &betas);
        assert!((kappa - 50.0).abs() < 1e-6, "{kappa}");
    }

    #[test]
    fn cg_matches_the_primal_solution_for_every_regulariser_weights_and_components() {
        let lmax = 14;
        let n = 1500;
        let (theta, phi) = directions(n, 9);
        let radii = radii(&theta, &phi);
        let three: Vec<f64> = theta
            .iter()
            .zip(&phi)
            .flat_map(|(t, p)| [t.sin() * p.cos(), t.sin() * p.sin() * 1.3, t.cos() + 0.1 * (5.0 * p).sin()])
            .collect();
        let weights: Vec<f64> = (0..n).map(|i| if i % 40 == 0 { 0.0 } else { 0.2 + ((i * 7) % 5) as f64 }).collect();
        for (values, ncomp) in [(&radii, 1usize), (&three, 3)] {
            for weighted in [false, true] {
                let samples = Samples { theta: &theta, phi: &phi, values, ncomp, weights: weighted.then_some(&weights[..]) };
                for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::Identity, 1e-2), (Regulariser::LaplaceBeltrami, 1e-5)] {
                    let options = FitOptions { lmax, nu, regulariser };
                    for preconditioner in [Preconditioner::Jacobi, Preconditioner::OrderBlocks, Preconditioner::LowDegreeDense] {
                        let settings = Settings { fallback: false, preconditioner, ..Settings::default() };
                        let got = solve(&samples, &options, &settings, &fit::never).unwrap();
                        let info = got.iterative.clone().unwrap();
                        let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
                        assert!(diff < 1e-9, "{regulariser:?} weighted={weighted} ncomp={ncomp} {preconditioner:?}: {diff} ({info:?})");
                        // Below degree 24 the low-degree block is the whole matrix: one step.
                        let steps = if preconditioner == Preconditioner::LowDegreeDense { 1 } else { 2 };
                        assert!(info.iterations >= steps && info.error_bound <= ERROR_TARGET, "{info:?}");
                        assert!(info.error_bound <= info.relative_residual * info.condition, "{info:?}");
                        assert!(info.fallback.is_none());
                    }
                }
            }
        }
    }

    #[test]
    fn cg_is_exact_when_points_barely_outnumber_coefficients_with_a_penalty() {
        let lmax = 32;
        let k = sh::num_coefficients(lmax);
        let (theta, phi) = directions(k + 20, 13);
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax, nu: 5e-5, regulariser: Regulariser::LaplaceBeltrami };
        let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
        let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
        assert!(diff < 1e-9, "{diff} {:?}", got.iterative);
        assert!(got.iterative.unwrap().iterations > 1);
    }

    #[test]
    fn cg_with_the_default_preconditioner_above_its_dense_degree() {
        let lmax = 34;
        let (theta, phi) = directions(3000, 17);
        let values: Vec<f64> = radii(&theta, &phi).iter().flat_map(|r| [*r, 2.0 - r, 0.5 * r * r]).collect();
        let weights: Vec<f64> = (0..3000).map(|i| 0.5 + (i % 9) as f64 / 4.0).collect();
        let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 3, weights: Some(&weights) };
        for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::LaplaceBeltrami, 5e-5)] {
            let options = FitOptions { lmax, nu, regulariser };
            let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
            let info = got.iterative.clone().unwrap();
            let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
            assert!(diff < 1e-9, "{regulariser:?}: {diff} {info:?}");
            assert!(info.iterations > 1 && info.preconditioner == "low-degree-dense after jacobi", "{info:?}");
            // The same system with the dense block from the start: the same answer, in
            // fewer iterations than the probe and the rest together.
            let dense = Settings { fallback: false, preconditioner: Preconditioner::LowDegreeDense, ..Settings::default() };
            let direct = solve(&samples, &options, &dense, &fit::never).unwrap();
            assert!(relative_difference(&direct.coefficients, &got.coefficients) < 1e-9);
            let direct_iterations = direct.iterative.unwrap().iterations;
            assert!(direct_iterations < info.iterations && info.iterations <= direct_iterations + PROBE_ITERATIONS + 10, "{info:?}");
        }
    }

    #[test]
    fn the_default_keeps_jacobi_on_near_uniform_directions_and_is_exact() {
        // Fibonacci directions: the Jacobi-preconditioned system is well conditioned, so
        // the probe keeps it and no dense block is built.
        let lmax = 30;
        let (theta, phi) = fibonacci(4000);
        let values = radii(&theta, &phi);
        let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 1, weights: None };
        for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::LaplaceBeltrami, 5e-5), (Regulariser::Identity, 1e-3)] {
            let options = FitOptions { lmax, nu, regulariser };
            let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
            let info = got.iterative.clone().unwrap();
            assert_eq!(info.preconditioner, "jacobi", "{regulariser:?}: {info:?}");
            assert!(info.iterations as f64 <= JACOBI_ENOUGH, "{info:?}");
            let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
            assert!(diff < 1e-9, "{regulariser:?}: {diff} {info:?}");
        }
    }

    #[test]
    fn a_cap_too_small_fails_when_forced_and_falls_back_otherwise() {
        let lmax = 12;
        let (theta, phi) = directions(800, 2);
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax, nu: 1e-5, regulariser: Regulariser::LaplaceBeltrami };
        let forced = Settings { max_iterations: 2, fallback: false, preconditioner: Preconditioner::Jacobi };
        match solve(&samples, &options, &forced, &fit::never) {
            Err(ShrsError::NotConverged { iterations: 2, relative_residual, .. }) => assert!(relative_residual > 0.0),
            other => panic!("expected NotConverged, got {other:?}"),
        }
        let lenient = Settings { fallback: true, ..forced };
        let got = solve(&samples, &options, &lenient, &fit::never).unwrap();
        let info = got.iterative.clone().unwrap();
        assert_eq!(info.iterations, 2);
        assert!(info.fallback.unwrap().contains("cap"));
        assert!(relative_difference(&got.coefficients, &primal(&samples, &options)) < 1e-9);
    }

    #[test]
    fn a_crawling_system_is_abandoned_long_before_the_cap() {
        // Directions packed towards one pole: unregularised, the high degrees are barely
        // determined, and CG crawls the way it did on the unregularised mannequin.
        let (theta, phi) = directions(6000, 8);
        let theta: Vec<f64> = theta.iter().map(|t| t * t / PI * 0.98).collect();
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax: 40, nu: 0.0, regulariser: Regulariser::None };
        let got = solve(&samples, &options, &Settings::default(), &fit::never).unwrap();
        let info = got.iterative.clone().unwrap();
        let reason = info.fallback.clone().expect("CG cannot certify this system");
        assert!(info.iterations < DEFAULT_MAX_ITERATIONS / 4, "{info:?}");
        assert!(reason.contains("rate since iteration") || reason.contains("condition estimate"), "{reason}");
        let direct = primal(&samples, &options);
        assert!(relative_difference(&got.coefficients, &direct) < 1e-6, "{}", relative_difference(&got.coefficients, &direct));
    }

    #[test]
    fn the_projection_uses_the_latter_half_and_spares_a_fast_column() {
        // Falling ×0.5 per iteration since iteration 30: certified in a few more.
        assert_eq!(hopeless(&[(20, 1.0), (30, 1e-3)], 60, 1e-12, 10.0, 100, ERROR_TARGET), None);
        // Without a check in the first half, or before 40 iterations, no judgement.
        assert_eq!(hopeless(&[], 60, 1e-3, 10.0, 100, ERROR_TARGET), None);
        assert_eq!(hopeless(&[(40, 1.0)], 60, 1e-3, 10.0, 100, ERROR_TARGET), None);
        assert_eq!(hopeless(&[(10, 1.0)], 20, 0.99, 10.0, 100, ERROR_TARGET), None);
        // ×0.99 per iteration from 1e-3 to 1e-11 takes about 1,833 more: past twice 300.
        // The rate is read from the check at or before half the iterations (40 of 80).
        let checks = [(20, 1.0), (40, 1.0e-3 / 0.99f64.powi(40)), (60, 0.5)];
        let reason = hopeless(&checks, 80, 1e-3, 10.0, 300, ERROR_TARGET).unwrap();
        assert!(reason.contains("1833") && reason.contains("since iteration 40"), "{reason}");
        // A stalled residual can never get there.
        assert!(hopeless(&[(30, 1e-3)], 60, 1e-3, 10.0, 300, ERROR_TARGET).unwrap().contains("unboundedly"));
    }

    #[test]
    fn an_interrupt_stops_the_iterations() {
        let (theta, phi) = directions(500, 3);
        let radii = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions { lmax: 10, nu: 0.0, regulariser: Regulariser::None };
        let polls = std::sync::atomic::AtomicUsize::new(0);
        // The two adjoints poll once each; fire on the first poll inside CG.
        let interrupt = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= 3;
        let err = solve(&samples, &options, &Settings::default(), &interrupt).unwrap_err();
        assert_eq!(err, ShrsError::Interrupted);
    }

    #[test]
    fn the_grid_is_fft_friendly_and_large_enough() {
        for lmax in [0usize, 1, 5, 60, 100, 200] {
            let n = phi_points(lmax);
            assert!(n > 4 * lmax);
            assert!(n <= 4 * lmax + 1 + 4 * lmax / 10 + 3, "{lmax}: {n}");
        }
    }
}
