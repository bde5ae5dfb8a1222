//! `Aᵀv`, eight lanes at a time, with per-run accumulators summed in a fixed order.

use super::*;

/// Bytes [`adjoint`] needs at degree `lmax` for `ncomp` components: each run in flight
/// (one per thread) holds its lane accumulators, and the fixed-order sum (`ordered_sum`)
/// holds at most 16 partial sums beside the total and the j-ordered output.
pub fn adjoint_bytes(lmax: usize, ncomp: usize) -> u64 {
    let k = sh::num_coefficients(lmax) as u128;
    let threads = parallel::num_threads() as u128;
    memory::f64_bytes((threads * LANES as u128 + 18) * k * ncomp as u128)
}

/// `Aᵀ V`: for row-major `n × ncomp` values `V`, the row-major `k × ncomp` sums
/// `Σ_i Y_j(θ_i, φ_i) V_ic`, in parallel, without forming `A`; polls `interrupt` between
/// blocks of points.
pub fn adjoint(theta: &[f64], phi: &[f64], values: &[f64], ncomp: usize, lmax: usize, interrupt: Interrupt<'_>) -> Result<Vec<f64>> {
    let n = theta.len();
    if phi.len() != n || values.len() != n * ncomp || ncomp == 0 {
        return Err(ShrsError::Internal(format!(
            "adjoint called with {n} thetas, {} phis, {} values for {ncomp} components",
            phi.len(),
            values.len()
        )));
    }
    let k = sh::num_coefficients(lmax);
    memory::check("the adjoint accumulators", adjoint_bytes(lmax, ncomp))?;
    let legendre = Legendre::new(lmax);
    let offsets = order_offsets(lmax);
    let (order, batches) = hemisphere_batches(theta);
    // Order-major, lane-wise accumulators: each order's degrees are contiguous, and every
    // update is a vertical multiply-add across lanes; lanes and orders are folded into
    // j-order at the end.
    let mut total = vec![0.0; k * ncomp];
    const OUTER: usize = 4096;
    for first in (0..batches.len()).step_by(OUTER) {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        let last = (first + OUTER).min(batches.len());
        // Fixed runs of batches, each summed into its own accumulators and added in run
        // order: the bits do not depend on the threads (a rayon fold's splits do).
        let runs = (last - first).div_ceil(BATCHES_PER_RUN);
        let partial = parallel::install(|| {
            parallel::ordered_sum(runs, k * ncomp, |run| {
                let (mut acc, mut scratch, mut spare, mut weighted) =
                    (vec![[0.0; LANES]; k * ncomp], vec![[0.0; LANES]; lmax + 1], vec![0.0; lmax + 1], vec![[0.0; LANES]; 2 * ncomp]);
                let (from, to) = (first + run * BATCHES_PER_RUN, (first + (run + 1) * BATCHES_PER_RUN).min(last));
                for &(start, len, southern) in &batches[from..to] {
                    let pad = if southern { 0.75 * PI } else { 0.25 * PI };
                    let (mut th, mut ph) = ([pad; LANES], [0.0; LANES]);
                    let mut value = vec![[0.0; LANES]; ncomp];
                    for t in 0..len {
                        let p = order[start + t];
                        th[t] = theta[p];
                        ph[t] = phi[p];
                        for c in 0..ncomp {
                            value[c][t] = values[p * ncomp + c];
                        }
                    }
                    if ncomp == 1 {
                        accumulate_single(&legendre, &offsets, &th, &ph, &value[0], southern, &mut acc, &mut scratch, &mut spare);
                    } else {
                        accumulate_batch(&legendre, &offsets, &th, &ph, &value, &mut acc, &mut scratch, &mut spare, &mut weighted);
                    }
                }
                acc.iter().map(pairwise_sum).collect()
            })
        });
        total.iter_mut().zip(&partial).for_each(|(x, y)| *x += y);
    }
    let mut out = vec![0.0; k * ncomp];
    for m in 0..=lmax {
        let len = lmax + 1 - m;
        let base = offsets[m] * ncomp;
        for i in 0..len {
            let l = m + i;
            let centre = l * l + l;
            for c in 0..ncomp {
                out[(centre + m) * ncomp + c] = total[base + i * ncomp + c];
                if m > 0 {
                    out[(centre - m) * ncomp + c] = total[base + (len + i) * ncomp + c];
                }
            }
        }
    }
    Ok(out)
}

pub(super) fn pairwise_sum(lanes: &Lanes) -> f64 {
    let mut v = *lanes;
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for t in 0..width {
            v[t] += v[t + width];
        }
    }
    v[0]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn accumulate_batch_avx2(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &[Lanes],
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
    weighted: &mut [Lanes],
) {
    accumulate_batch_generic(legendre, offsets, theta, phi, value, acc, scratch, spare, weighted)
}

#[allow(clippy::too_many_arguments)]
pub(super) fn accumulate_batch(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &[Lanes],
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
    weighted: &mut [Lanes],
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function was compiled for.
        return unsafe { accumulate_batch_avx2(legendre, offsets, theta, phi, value, acc, scratch, spare, weighted) };
    }
    accumulate_batch_generic(legendre, offsets, theta, phi, value, acc, scratch, spare, weighted)
}

/// Point indices sorted into northern then southern directions, and batches
/// `(start in order, lanes used, southern)` that never mix the two.
pub(super) fn hemisphere_batches(theta: &[f64]) -> (Vec<usize>, Vec<(usize, usize, bool)>) {
    let n = theta.len();
    let (mut order, mut batches) = (Vec::with_capacity(n), Vec::with_capacity(n / LANES + 2));
    for southern in [false, true] {
        let first = order.len();
        order.extend((0..n).filter(|&i| (theta[i] > std::f64::consts::FRAC_PI_2) == southern));
        batches.extend((first..order.len()).step_by(LANES).map(|s| (s, (order.len() - s).min(LANES), southern)));
    }
    (order, batches)
}

/// One batch of a single-component adjoint, the recurrence fused with the accumulation.
/// All lanes share one hemisphere; a southern batch runs the recurrence on
/// `q_i = (−1)^i p_i`, `q_i = a((−q_{i−1} − b q_{i−2}) + u q_{i−1})`, so the parity costs
/// nothing.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn accumulate_single_generic<const SOUTH: bool>(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &Lanes,
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) {
    let lmax = legendre.lmax();
    let mut rotation = Rotation::new(phi);
    let mut state = BatchState::new(theta);
    let flip = |x: f64| if SOUTH { -x } else { x };
    for m in 0..=lmax {
        let n = lmax + 1 - m;
        let base = offsets[m];
        let (mut vc, mut vs) = (*value, [0.0; LANES]);
        if m > 0 {
            rotation.advance(m);
            for t in 0..LANES {
                vc[t] = SQRT_2 * rotation.cos[t] * value[t];
                vs[t] = SQRT_2 * rotation.sin[t] * value[t];
            }
        }
        if m > 0 && state.advance_seed(legendre, m) {
            let ab = &legendre.ab[legendre.offsets[m]..legendre.offsets[m] + n];
            let (cos_block, sin_block) = acc[base..base + 2 * n].split_at_mut(n);
            let mut su = state.u;
            for v in su.iter_mut() {
                *v = flip(*v);
            }
            let mut q2 = state.seed;
            for t in 0..LANES {
                cos_block[0][t] += q2[t] * vc[t];
                sin_block[0][t] += q2[t] * vs[t];
            }
            if n > 1 {
                let first = legendre.first[m];
                let mut q1 = [0.0; LANES];
                for t in 0..LANES {
                    q1[t] = first * (flip(q2[t]) - su[t] * q2[t]);
                    cos_block[1][t] += q1[t] * vc[t];
                    sin_block[1][t] += q1[t] * vs[t];
                }
                for ((&(a, b), c), s) in ab[2..].iter().zip(&mut cos_block[2..]).zip(&mut sin_block[2..]) {
                    for t in 0..LANES {
                        let q = a * ((flip(q1[t]) - b * q2[t]) - su[t] * q1[t]);
                        c[t] += q * vc[t];
                        s[t] += q * vs[t];
                        q2[t] = q1[t];
                        q1[t] = q;
                    }
                }
            }
        } else {
            let column = &mut scratch[..n];
            if m == 0 {
                zonal(legendre, &state.u, column);
            } else {
                state.scaled_column(legendre, m, column, spare);
            }
            for (i, row) in column.iter().enumerate() {
                let sign = if SOUTH && i % 2 == 1 { -1.0 } else { 1.0 };
                for t in 0..LANES {
                    acc[base + i][t] += sign * row[t] * vc[t];
                    if m > 0 {
                        acc[base + n + i][t] += sign * row[t] * vs[t];
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn accumulate_single_avx2<const SOUTH: bool>(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &Lanes,
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) {
    accumulate_single_generic::<SOUTH>(legendre, offsets, theta, phi, value, acc, scratch, spare)
}

#[allow(clippy::too_many_arguments)]
pub(super) fn accumulate_single(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &Lanes,
    southern: bool,
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the functions were compiled for.
        return unsafe {
            if southern {
                accumulate_single_avx2::<true>(legendre, offsets, theta, phi, value, acc, scratch, spare)
            } else {
                accumulate_single_avx2::<false>(legendre, offsets, theta, phi, value, acc, scratch, spare)
            }
        };
    }
    if southern {
        accumulate_single_generic::<true>(legendre, offsets, theta, phi, value, acc, scratch, spare)
    } else {
        accumulate_single_generic::<false>(legendre, offsets, theta, phi, value, acc, scratch, spare)
    }
}

/// Start of order `m`'s rows (of `ncomp` values each) in the order-major layout of
/// [`adjoint`]: order 0 holds `lmax + 1` cosine rows, every other order its cosine then
/// its sine rows.
pub(super) fn order_offsets(lmax: usize) -> Vec<usize> {
    let mut offsets = Vec::with_capacity(lmax + 1);
    let mut next = 0;
    for m in 0..=lmax {
        offsets.push(next);
        next += if m == 0 { lmax + 1 } else { 2 * (lmax + 1 - m) };
    }
    offsets
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn accumulate_batch_generic(
    legendre: &Legendre,
    offsets: &[usize],
    theta: &Lanes,
    phi: &Lanes,
    value: &[Lanes],
    acc: &mut [Lanes],
    scratch: &mut [Lanes],
    spare: &mut [f64],
    weighted: &mut [Lanes],
) {
    let ncomp = value.len();
    let lmax = legendre.lmax();
    let mut rotation = Rotation::new(phi);
    let mut state = BatchState::new(theta);
    for m in 0..=lmax {
        let column = state.column(legendre, m, scratch, spare);
        let base = offsets[m] * ncomp;
        let len = lmax + 1 - m;
        if m == 0 {
            let block = &mut acc[base..base + len * ncomp];
            for (rows, p) in block.chunks_exact_mut(ncomp).zip(column) {
                for (row, v) in rows.iter_mut().zip(value) {
                    for t in 0..LANES {
                        row[t] += p[t] * v[t];
                    }
                }
            }
            continue;
        }
        rotation.advance(m);
        let (cos_w, sin_w) = weighted.split_at_mut(ncomp);
        for c in 0..ncomp {
            for t in 0..LANES {
                cos_w[c][t] = SQRT_2 * rotation.cos[t] * value[c][t];
                sin_w[c][t] = SQRT_2 * rotation.sin[t] * value[c][t];
            }
        }
        let (cos_block, sin_block) = acc[base..base + 2 * len * ncomp].split_at_mut(len * ncomp);
        for ((a, b), p) in cos_block.chunks_exact_mut(ncomp).zip(sin_block.chunks_exact_mut(ncomp)).zip(column) {
            for c in 0..ncomp {
                for t in 0..LANES {
                    a[c][t] += p[t] * cos_w[c][t];
                    b[c][t] += p[t] * sin_w[c][t];
                }
            }
        }
    }
}
