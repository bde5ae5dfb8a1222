//! The series at scattered directions, eight lanes at a time.

use super::*;

/// Evaluate `ncomp` series (row-major `k × ncomp` coefficients) at every direction, in
/// parallel; returns row-major `n × ncomp`. The same numbers as
/// [`crate::sh::synthesize_point`] per direction, to rounding.
pub fn synthesize(theta: &[f64], phi: &[f64], coefficients: &[f64], ncomp: usize, lmax: usize) -> Vec<f64> {
    let n = theta.len();
    let legendre = Legendre::new(lmax);
    let mut out = vec![0.0; n * ncomp];
    if ncomp == 1 {
        let mut north = vec![(0.0, 0.0); sh::num_coefficients(lmax)];
        let mut south = north.clone();
        for m in 0..=lmax {
            for l in m..=lmax {
                let centre = l * l + l;
                let pair = (coefficients[centre + m], if m > 0 { coefficients[centre - m] } else { 0.0 });
                let sign = if (l - m) % 2 == 0 { 1.0 } else { -1.0 };
                north[legendre.offsets[m] + l - m] = pair;
                south[legendre.offsets[m] + l - m] = (sign * pair.0, sign * pair.1);
            }
        }
        // Batches never mix hemispheres, so each has one parity.
        let (order, batches) = hemisphere_batches(theta);
        let results: Vec<Lanes> = parallel::install(|| {
            batches
                .par_iter()
                .with_min_len(8)
                .map_init(
                    || (vec![[0.0; LANES]; lmax + 1], vec![0.0; lmax + 1]),
                    |(scratch, spare), &(start, len, southern)| {
                        let pad = if southern { 0.75 * PI } else { 0.25 * PI };
                        let (mut th, mut ph) = ([pad; LANES], [0.0; LANES]);
                        for t in 0..len {
                            th[t] = theta[order[start + t]];
                            ph[t] = phi[order[start + t]];
                        }
                        let pairs = if southern { &south } else { &north };
                        synthesize_single(&legendre, &th, &ph, pairs, scratch, spare)
                    },
                )
                .collect()
        });
        for (&(start, len, _), values) in batches.iter().zip(&results) {
            for t in 0..len {
                out[order[start + t]] = values[t];
            }
        }
        return out;
    }
    parallel::install(|| {
        out.par_chunks_mut(LANES * ncomp).enumerate().with_min_len(8).for_each_init(
            || (vec![[0.0; LANES]; lmax + 1], vec![0.0; lmax + 1], vec![[0.0; LANES]; 3 * ncomp]),
            |(scratch, spare, acc), (batch, values)| {
                let start = batch * LANES;
                let th = load(theta, start, std::f64::consts::FRAC_PI_2);
                let ph = load(phi, start, 0.0);
                synthesize_batch(&legendre, &th, &ph, coefficients, ncomp, scratch, spare, acc);
                let total = &acc[2 * ncomp..];
                for (t, value) in values.chunks_mut(ncomp).enumerate() {
                    for c in 0..ncomp {
                        value[c] = total[c][t];
                    }
                }
            },
        )
    });
    out
}

/// One batch of [`synthesize`]: leaves the values in `acc[2·ncomp..3·ncomp]`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn synthesize_batch_generic(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    coefficients: &[f64],
    ncomp: usize,
    scratch: &mut [Lanes],
    spare: &mut [f64],
    acc: &mut [Lanes],
) {
    let mut rotation = Rotation::new(ph);
    let (cos_acc, rest) = acc.split_at_mut(ncomp);
    let (sin_acc, total) = rest.split_at_mut(ncomp);
    total.iter_mut().for_each(|v| *v = [0.0; LANES]);
    let mut state = BatchState::new(th);
    for m in 0..=legendre.lmax() {
        let column = state.column(legendre, m, scratch, spare);
        if m > 0 {
            rotation.advance(m);
        }
        cos_acc.iter_mut().chain(sin_acc.iter_mut()).for_each(|v| *v = [0.0; LANES]);
        for (i, p) in column.iter().enumerate() {
            let l = m + i;
            let centre = l * l + l;
            for c in 0..ncomp {
                let a = coefficients[(centre + m) * ncomp + c];
                for t in 0..LANES {
                    cos_acc[c][t] += p[t] * a;
                }
                if m > 0 {
                    let b = coefficients[(centre - m) * ncomp + c];
                    for t in 0..LANES {
                        sin_acc[c][t] += p[t] * b;
                    }
                }
            }
        }
        for c in 0..ncomp {
            if m == 0 {
                for t in 0..LANES {
                    total[c][t] += cos_acc[c][t];
                }
            } else {
                for t in 0..LANES {
                    total[c][t] += SQRT_2 * (rotation.cos[t] * cos_acc[c][t] + rotation.sin[t] * sin_acc[c][t]);
                }
            }
        }
    }
}

/// One batch of a single series, the recurrence fused with the sums. Every lane of a
/// batch is in one hemisphere, so the southern parity `(−1)^(l+m)` is already folded
/// into `pairs`: the (cos, sin) coefficients, order-major in the layout of `Legendre`'s
/// tables, with odd `l − m` negated for a southern batch.
#[inline(always)]
pub(super) fn synthesize_single_generic(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    pairs: &[(f64, f64)],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) -> Lanes {
    let lmax = legendre.lmax();
    let mut rotation = Rotation::new(ph);
    let mut state = BatchState::new(th);
    let mut total = [0.0; LANES];
    for m in 0..=lmax {
        let n = lmax + 1 - m;
        let coefficients = &pairs[legendre.offsets[m]..legendre.offsets[m] + n];
        let (mut cos_sum, mut sin_sum) = ([0.0; LANES], [0.0; LANES]);
        if m > 0 {
            rotation.advance(m);
        }
        if m > 0 && state.advance_seed(legendre, m) {
            let ab = &legendre.ab[legendre.offsets[m]..legendre.offsets[m] + n];
            let u = state.u;
            let mut p2 = state.seed;
            let (c0, s0) = coefficients[0];
            for t in 0..LANES {
                cos_sum[t] += p2[t] * c0;
                sin_sum[t] += p2[t] * s0;
            }
            if n > 1 {
                let first = legendre.first[m];
                let mut p1 = [0.0; LANES];
                let (c1, s1) = coefficients[1];
                for t in 0..LANES {
                    p1[t] = first * (p2[t] - u[t] * p2[t]);
                    cos_sum[t] += p1[t] * c1;
                    sin_sum[t] += p1[t] * s1;
                }
                for (&(a, b), &(c, s)) in ab[2..].iter().zip(&coefficients[2..]) {
                    for t in 0..LANES {
                        let p = a * ((p1[t] - b * p2[t]) - u[t] * p1[t]);
                        cos_sum[t] += p * c;
                        sin_sum[t] += p * s;
                        p2[t] = p1[t];
                        p1[t] = p;
                    }
                }
            }
        } else {
            // The zonal column, or lanes in extended range: through the column buffer.
            let column = &mut scratch[..n];
            if m == 0 {
                zonal(legendre, &state.u, column);
            } else {
                state.scaled_column(legendre, m, column, spare);
            }
            for (row, &(c, s)) in column.iter().zip(coefficients) {
                for t in 0..LANES {
                    cos_sum[t] += row[t] * c;
                    sin_sum[t] += row[t] * s;
                }
            }
        }
        for t in 0..LANES {
            total[t] += if m == 0 { cos_sum[t] } else { SQRT_2 * (rotation.cos[t] * cos_sum[t] + rotation.sin[t] * sin_sum[t]) };
        }
    }
    total
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn synthesize_single_avx2(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    pairs: &[(f64, f64)],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) -> Lanes {
    synthesize_single_generic(legendre, th, ph, pairs, scratch, spare)
}

pub(super) fn synthesize_single(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    pairs: &[(f64, f64)],
    scratch: &mut [Lanes],
    spare: &mut [f64],
) -> Lanes {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function was compiled for.
        return unsafe { synthesize_single_avx2(legendre, th, ph, pairs, scratch, spare) };
    }
    synthesize_single_generic(legendre, th, ph, pairs, scratch, spare)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn synthesize_batch_avx2(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    coefficients: &[f64],
    ncomp: usize,
    scratch: &mut [Lanes],
    spare: &mut [f64],
    acc: &mut [Lanes],
) {
    synthesize_batch_generic(legendre, th, ph, coefficients, ncomp, scratch, spare, acc)
}

/// The widest SIMD this CPU has, chosen at run time so one build runs everywhere.
#[allow(clippy::too_many_arguments)]
pub(super) fn synthesize_batch(
    legendre: &Legendre,
    th: &Lanes,
    ph: &Lanes,
    coefficients: &[f64],
    ncomp: usize,
    scratch: &mut [Lanes],
    spare: &mut [f64],
    acc: &mut [Lanes],
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function was compiled for.
        return unsafe { synthesize_batch_avx2(legendre, th, ph, coefficients, ncomp, scratch, spare, acc) };
    }
    synthesize_batch_generic(legendre, th, ph, coefficients, ncomp, scratch, spare, acc)
}
