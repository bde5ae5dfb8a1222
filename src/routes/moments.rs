//! `AᵀWA` from the moments of the sample measure, by exact quadrature.
//!
//! A product `Y_a Y_b` of two harmonics of degree ≤ lmax is a harmonic series of degree
//! ≤ 2·lmax, so with the weighted moments `s_J = Σ_i w_i Y_J(u_i)` up to degree 2·lmax and
//! the band-limited measure `μ = Σ_J s_J Y_J`,
//!
//! `(AᵀWA)_ab = Σ_i w_i Y_a(u_i) Y_b(u_i) = ∫ Y_a Y_b μ dΩ`
//!
//! exactly. The integrand has degree ≤ 4·lmax, so the φ integral is done in closed form
//! from the Fourier coefficients of μ on each ring (only orders `m₁ ± m₂` survive), and the
//! θ integral by Gauss–Legendre with `2·lmax + 1` rings, which is exact for it. For each
//! pair of orders `(m₁, m₂)` the θ sums are one small GEMM
//! `P^{m₁} · diag(ring weight × Fourier coefficient) · P^{m₂}ᵀ`.
//!
//! Cost: `O(n · lmax²)` for the moments and about `2·lmax⁵` flops for the assembly, against
//! `n · k²` for the rows-of-A route; the result is the same matrix to rounding.

use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, Par};
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::fast_sh::quadrature::gauss_legendre;
use crate::fit::{Interrupt, NormalEquations, Samples};
use crate::memory;
use crate::parallel;
use crate::sh::{self, Legendre};
use std::f64::consts::{PI, SQRT_2};

/// The highest degree this route takes: it runs the Legendre recurrence to `2·lmax`, and
/// beyond this the `lmax⁵` assembly would cost far more than any other route anyway.
pub const MAX_LMAX: usize = 1000;

/// Bytes the moment route needs for degree `lmax` and `ncomp` components.
pub fn bytes(lmax: usize, ncomp: usize) -> u64 {
    let k = sh::num_coefficients(lmax) as u128;
    let k2 = sh::num_coefficients(2 * lmax) as u128;
    let rings = (2 * lmax + 1) as u128;
    let threads = parallel::num_threads() as u128;
    // Gram, its copy and factor in the solve, the ring tables, per-thread accumulators
    // and GEMM blocks.
    memory::f64_bytes(3 * k * k + rings * (k / 2 + 4 * lmax as u128 + 4) + threads * (k2 + k * ncomp as u128 + 4 * k))
}

/// Assemble the normal equations of `samples` up to `lmax` from moments.
pub fn assemble(samples: &Samples<'_>, lmax: usize, interrupt: Interrupt<'_>) -> Result<NormalEquations> {
    let effective_points = samples.validate()?;
    if lmax > MAX_LMAX {
        return Err(ShrsError::param(
            "lmax",
            format!("{lmax} is above {MAX_LMAX}, the highest degree of the \"gram-moments\" solver; use \"normal-equations\""),
        ));
    }
    let ncomp = samples.ncomp;
    memory::check("the moment assembly of the normal equations", bytes(lmax, ncomp))?;
    let (moments, rhs) = super::moments_and_rhs(samples, lmax, interrupt)?;
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let gram = gram_from_moments(&moments, lmax, interrupt)?;
    let k = sh::num_coefficients(lmax);
    let rhs = Mat::from_fn(k, ncomp, |j, c| rhs[j * ncomp + c]);
    Ok(NormalEquations::from_parts(lmax, ncomp, gram, rhs, effective_points))
}

/// One Gauss–Legendre ring: the Fourier coefficients of μ and the basis columns.
pub(super) struct Ring {
    /// `μ(θ_r, φ) = Σ_M alpha[M] cos Mφ + beta[M] sin Mφ`, M = 0..=2·lmax.
    pub alpha: Vec<f64>,
    pub beta: Vec<f64>,
    /// `P̄_lm(cos θ_r)` for m ≤ l ≤ lmax, order-major (order m's run starts at
    /// `Σ_{m' < m} (lmax + 1 − m')`); empty where the caller did not ask for them.
    pub columns: Vec<f64>,
}

/// The density `μ = Σ_J s_J Y_J` of moments `s` (degree `2·lmax`, j-ordered) on rings at
/// `cos θ = nodes[r]`: its Fourier coefficients on each ring and, where `keep_columns(r)`,
/// the basis columns up to `lmax`, from one Legendre sweep at degree `2·lmax` per ring.
/// Both quadrature routes (the dense Gram matrix here, the CG operator) start from it.
pub(super) fn mu_rings(moments: &[f64], lmax: usize, nodes: &[f64], keep_columns: impl Fn(usize) -> bool + Sync) -> Vec<Ring> {
    let top = 2 * lmax;
    debug_assert_eq!(moments.len(), sh::num_coefficients(top));
    let legendre = Legendre::new(top);
    let table_len = (0..=lmax).map(|m| lmax + 1 - m).sum();
    parallel::install(|| {
        nodes
            .par_iter()
            .enumerate()
            .map_init(
                || vec![0.0; top + 1],
                |scratch, (r, &x)| {
                    let keep = keep_columns(r);
                    let mut ring = Ring {
                        alpha: vec![0.0; top + 1],
                        beta: vec![0.0; top + 1],
                        columns: Vec::with_capacity(if keep { table_len } else { 0 }),
                    };
                    legendre.for_each_column(x.clamp(-1.0, 1.0).acos(), scratch, |m, column| {
                        let norm = if m == 0 { 1.0 } else { SQRT_2 };
                        let (mut a, mut b) = (0.0, 0.0);
                        for (i, &p) in column.iter().enumerate() {
                            let centre = (m + i) * (m + i) + m + i;
                            a += moments[centre + m] * p;
                            if m > 0 {
                                b += moments[centre - m] * p;
                            }
                        }
                        ring.alpha[m] = norm * a;
                        ring.beta[m] = norm * b;
                        if keep && m <= lmax {
                            ring.columns.extend_from_slice(&column[..lmax + 1 - m]);
                        }
                    });
                    ring
                },
            )
            .collect()
    })
}

/// A raw pointer to the Gram matrix for disjoint parallel writes.
#[derive(Clone, Copy)]
struct GramPtr {
    data: *mut f64,
    col_stride: isize,
}
// SAFETY: each task writes only the entries whose orders are (±m₁, ±m₂) with its own m₁
// as the larger, and their mirrors, so no two tasks touch the same entry.
unsafe impl Send for GramPtr {}
unsafe impl Sync for GramPtr {}

impl GramPtr {
    /// # Safety
    /// `(a, b)` must be in bounds and written by no other thread.
    unsafe fn write(self, a: usize, b: usize, value: f64) {
        unsafe { *self.data.offset(a as isize + b as isize * self.col_stride) = value };
    }
}

/// The full symmetric `k × k` matrix `∫ Y_a Y_b μ dΩ` for moments `s` of degree `2·lmax`
/// (j-ordered, `(2·lmax + 1)²` of them).
pub fn gram_from_moments(moments: &[f64], lmax: usize, interrupt: Interrupt<'_>) -> Result<Mat<f64>> {
    gram_polling_every(moments, lmax, interrupt, GRAM_FLOPS_PER_POLL)
}

fn gram_polling_every(moments: &[f64], lmax: usize, interrupt: Interrupt<'_>, flops_per_poll: usize) -> Result<Mat<f64>> {
    let k = sh::num_coefficients(lmax);
    let top = 2 * lmax;
    debug_assert_eq!(moments.len(), sh::num_coefficients(top));
    let count = 2 * lmax + 1;
    let (nodes, ring_weights) = gauss_legendre(count);
    let mut column_offsets = Vec::with_capacity(lmax + 2);
    let mut next = 0;
    for m in 0..=lmax {
        column_offsets.push(next);
        next += lmax + 1 - m;
    }
    let rings = mu_rings(moments, lmax, &nodes, |_| true);
    // P^m: (lmax + 1 − m) × rings.
    let tables: Vec<Mat<f64>> =
        (0..=lmax).map(|m| Mat::from_fn(lmax + 1 - m, count, |i, r| rings[r].columns[column_offsets[m] + i])).collect();
    // ∫₀^{2π} cos(Kφ) μ_r dφ and ∫₀^{2π} sin(Kφ) μ_r dφ for signed K.
    let cos_integral = |r: usize, kk: i64| -> f64 {
        if kk == 0 {
            2.0 * PI * rings[r].alpha[0]
        } else {
            PI * rings[r].alpha[kk.unsigned_abs() as usize]
        }
    };
    let sin_integral = |r: usize, kk: i64| -> f64 { kk.signum() as f64 * PI * rings[r].beta[kk.unsigned_abs() as usize] };

    let mut gram = Mat::<f64>::zeros(k, k);
    let target = GramPtr { data: gram.as_ptr_mut(), col_stride: gram.col_stride() };
    // Orders in groups of about GRAM_FLOPS_PER_POLL, polled between groups on the caller's
    // thread (at lmax 200 the whole assembly is minutes on a loaded machine). Each order's
    // blocks are computed on their own, so the grouping never changes the result.
    let order_flops = |m1: usize| 8 * (lmax + 1 - m1) * count * (0..=m1).map(|m2| lmax + 1 - m2).sum::<usize>();
    let mut first = 0;
    while first <= lmax {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        let (mut end, mut flops) = (first, 0);
        while end <= lmax && (end == first || flops + order_flops(end) <= flops_per_poll) {
            flops += order_flops(end);
            end += 1;
        }
        assemble_orders(first..end, &tables, &ring_weights, &cos_integral, &sin_integral, lmax, count, &target);
        first = end;
    }
    Ok(gram)
}

/// Work of the moment Gram assembly between two interrupt polls.
const GRAM_FLOPS_PER_POLL: usize = 2_000_000_000;

/// The Gram blocks of orders `orders` (as the first order of each pair), in parallel.
#[allow(clippy::too_many_arguments)]
fn assemble_orders(
    orders: std::ops::Range<usize>,
    tables: &[Mat<f64>],
    ring_weights: &[f64],
    cos_integral: &(dyn Fn(usize, i64) -> f64 + Sync),
    sin_integral: &(dyn Fn(usize, i64) -> f64 + Sync),
    lmax: usize,
    count: usize,
    target: &GramPtr,
) {
    parallel::install(|| {
        // Low orders carry the most work; rayon's stealing balances the rest.
        orders.into_par_iter().for_each_init(
            || (vec![0.0; count], Mat::<f64>::zeros(lmax + 1, count), Mat::<f64>::zeros(lmax + 1, lmax + 1)),
            |(f, scaled, block), m1| {
                let p1 = tables[m1].as_ref();
                let n1 = lmax + 1 - m1;
                for m2 in 0..=m1 {
                    let p2 = tables[m2].as_ref();
                    let n2 = lmax + 1 - m2;
                    let norm = if m1 > 0 { SQRT_2 } else { 1.0 } * if m2 > 0 { SQRT_2 } else { 1.0 };
                    let (sum, diff) = ((m1 + m2) as i64, m1 as i64 - m2 as i64);
                    // Signs: +1 is the cos(mφ) function (order +m), −1 the sin(mφ) one (order −m).
                    for s1 in if m1 == 0 { &[1i64][..] } else { &[1, -1][..] } {
                        for s2 in if m2 == 0 { &[1i64][..] } else { &[1, -1][..] } {
                            for r in 0..count {
                                let integral = match (s1, s2) {
                                    (1, 1) => 0.5 * (cos_integral(r, diff) + cos_integral(r, sum)),
                                    (-1, -1) => 0.5 * (cos_integral(r, diff) - cos_integral(r, sum)),
                                    (-1, 1) => 0.5 * (sin_integral(r, sum) + sin_integral(r, diff)),
                                    _ => 0.5 * (sin_integral(r, sum) - sin_integral(r, diff)),
                                };
                                f[r] = ring_weights[r] * norm * integral;
                            }
                            let mut scaled = scaled.as_mut().subrows_mut(0, n2);
                            for r in 0..count {
                                for i in 0..n2 {
                                    scaled[(i, r)] = p2[(i, r)] * f[r];
                                }
                            }
                            let mut block = block.as_mut().submatrix_mut(0, 0, n1, n2);
                            faer::linalg::matmul::matmul(block.rb_mut(), Accum::Replace, p1, scaled.rb().transpose(), 1.0, Par::Seq);
                            for i2 in 0..n2 {
                                let l2 = m2 + i2;
                                let b = (l2 * l2 + l2) as i64 + s2 * m2 as i64;
                                for i1 in 0..n1 {
                                    let l1 = m1 + i1;
                                    let a = (l1 * l1 + l1) as i64 + s1 * m1 as i64;
                                    let value = block[(i1, i2)];
                                    // SAFETY: see `GramPtr`; a, b < k by construction.
                                    unsafe {
                                        target.write(a as usize, b as usize, value);
                                        target.write(b as usize, a as usize, value);
                                    }
                                }
                            }
                        }
                    }
                }
            },
        )
    });
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;
    use crate::fit::{self, FitOptions, Regulariser};

    fn direct_gram(theta: &[f64], phi: &[f64], weights: &[f64], lmax: usize) -> Vec<f64> {
        let k = sh::num_coefficients(lmax);
        let a = fit::basis_matrix(theta, phi, lmax).unwrap();
        let mut g = vec![0.0; k * k];
        for (i, &w) in weights.iter().enumerate() {
            let row = &a[i * k..(i + 1) * k];
            for p in 0..k {
                let wp = w * row[p];
                for q in 0..k {
                    g[p * k + q] += wp * row[q];
                }
            }
        }
        g
    }

    #[test]
    fn the_gram_assembly_polls_between_groups_of_orders_and_stops_when_interrupted() {
        let lmax = 12;
        let (theta, phi) = directions(500, 5);
        let weights = vec![1.0; theta.len()];
        let moments = crate::routes::adjoint(&theta, &phi, &weights, 1, 2 * lmax, &fit::never).unwrap();
        let whole = gram_from_moments(&moments, lmax, &fit::never).unwrap();
        let polls = std::sync::atomic::AtomicUsize::new(0);
        let counting = || {
            polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            false
        };
        // A budget below one order's work: one group, and a poll, per order.
        let grouped = gram_polling_every(&moments, lmax, &counting, 1).unwrap();
        assert_eq!(polls.load(std::sync::atomic::Ordering::Relaxed), lmax + 1);
        assert_eq!(grouped, whole);
        for stop_at in [0, 5, lmax] {
            let polls = std::sync::atomic::AtomicUsize::new(0);
            let interrupt = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= stop_at;
            assert_eq!(gram_polling_every(&moments, lmax, &interrupt, 1).unwrap_err(), ShrsError::Interrupted);
        }
    }

    fn gram_difference(theta: &[f64], phi: &[f64], weights: &[f64], lmax: usize) -> f64 {
        let k = sh::num_coefficients(lmax);
        let moments = crate::routes::adjoint(theta, phi, weights, 1, 2 * lmax, &fit::never).unwrap();
        let got = gram_from_moments(&moments, lmax, &fit::never).unwrap();
        let want = direct_gram(theta, phi, weights, lmax);
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut worst = 0.0f64;
        for a in 0..k {
            for b in 0..k {
                worst = worst.max((got[(a, b)] - want[a * k + b]).abs());
            }
        }
        worst / scale
    }

    #[test]
    fn moment_gram_equals_the_direct_product_at_low_degree() {
        let (theta, phi) = directions(400, 3);
        let weights: Vec<f64> = (0..400).map(|i| 0.5 + ((i * 13) % 7) as f64 / 7.0).collect();
        for lmax in [0, 1, 2, 6, 11] {
            let diff = gram_difference(&theta, &phi, &weights, lmax);
            assert!(diff < 1e-13, "lmax {lmax}: {diff}");
        }
    }

    #[test]
    fn moment_gram_is_stable_at_degree_100() {
        // Few points keep the direct product cheap; the quadrature cost does not depend on n.
        let (theta, phi) = directions(120, 5);
        let weights = vec![1.0; 120];
        let diff = gram_difference(&theta, &phi, &weights, 100);
        assert!(diff < 1e-11, "{diff}");
    }

    /// The moment route against the normal equations, unweighted and weighted, for every
    /// regulariser, to 1e-9 relative.
    fn assert_moments_match_the_reference(theta: &[f64], phi: &[f64], weights: &[f64], lmax: usize) {
        let radii = radii(theta, phi);
        for weighted in [false, true] {
            let samples = Samples { theta, phi, values: &radii, ncomp: 1, weights: weighted.then_some(weights) };
            let reference = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
            let moments = assemble(&samples, lmax, &fit::never).unwrap();
            for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::Identity, 1e-2), (Regulariser::LaplaceBeltrami, 1e-5)] {
                let options = FitOptions { lmax, nu, regulariser };
                let want = reference.solve(&options).unwrap().coefficients;
                let got = moments.solve(&options).unwrap().coefficients;
                let diff = relative_difference(&got, &want);
                assert!(diff < 1e-9, "lmax {lmax} {regulariser:?} weighted={weighted}: {diff}");
            }
        }
    }

    #[test]
    fn moment_route_matches_the_reference_for_every_regulariser_and_weights() {
        let lmax = 12;
        let (theta, phi) = directions(900, 7);
        let weights: Vec<f64> = (0..900).map(|i| if i % 50 == 0 { 0.0 } else { 0.2 + ((i * 7) % 5) as f64 }).collect();
        assert_moments_match_the_reference(&theta, &phi, &weights, lmax);
    }

    #[test]
    fn moment_route_fits_several_components() {
        let lmax = 8;
        let (theta, phi) = directions(500, 11);
        let values: Vec<f64> = theta.iter().zip(&phi).flat_map(|(t, p)| [t.cos() * p.sin(), (3.0 * t).sin(), 1.0 + p.cos()]).collect();
        let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 3, weights: None };
        let options = FitOptions { lmax, nu: 1e-4, regulariser: Regulariser::LaplaceBeltrami };
        let want = primal(&samples, &options);
        let got = assemble(&samples, lmax, &fit::never).unwrap().solve(&options).unwrap().coefficients;
        assert!(relative_difference(&got, &want) < 1e-10);
    }

    #[test]
    fn moments_spread_onto_the_wider_grid_give_the_reference_fit() {
        use crate::fast_sh::{adjoint_layout, prefer_fast, Oversampling, DEFAULT_TOLERANCE};
        // Both blocks take the fast route, and the spread the wider grid.
        let (lmax, n) = (24, 40_000);
        assert!(prefer_fast(n, lmax) && prefer_fast(n, 2 * lmax));
        assert_eq!(adjoint_layout(n, 2 * lmax, 2, DEFAULT_TOLERANCE).unwrap().1, Oversampling::Four);
        let (theta, phi) = directions(n, 19);
        let weights: Vec<f64> = (0..n).map(|i| 0.3 + ((i * 11) % 7) as f64).collect();
        assert_moments_match_the_reference(&theta, &phi, &weights, lmax);
    }
}
