//! The Legendre recurrence for several directions at once.
//!
//! One direction's recurrence in `l` is a chain of dependent multiply-adds, so it runs at
//! the latency of the FPU, not its throughput. Running [`LANES`] independent directions
//! side by side in fixed-size arrays lets the compiler keep every lane in one SIMD
//! register and fills the pipeline. The arithmetic per lane is the scalar recurrence of
//! [`Legendre::for_each_column`]: same seeds, same `u = 1 − cos θ` form, same parity for
//! the south; lanes whose sectoral seed leaves the double range fall back to the scalar
//! extended-range code for that order.
//!
//! On top of it: [`synthesize`] (series at directions) and [`adjoint`] (`Aᵀv`), neither
//! of which forms the `n × k` matrix.

use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::memory;
use crate::parallel;
use crate::parallel::Interrupt;
use crate::sh::{self, Legendre, SCALE_DOWN, SCALE_EXP, SCALE_UP};
use std::f64::consts::{PI, SQRT_2};

/// Directions per batch.
pub const LANES: usize = 8;

/// Batches of [`LANES`] points per parallel run of the adjoint: its accumulators are
/// zeroed and summed once per run, about 3% of the run's multiply-adds at 16.
const BATCHES_PER_RUN: usize = 16;
/// One value per lane.
pub type Lanes = [f64; LANES];

/// Per-lane state of the sectoral recurrence and the azimuthal rotation.
struct BatchState {
    u: Lanes,
    s: Lanes,
    seed: Lanes,
    seed_exp: [i32; LANES],
    south: [bool; LANES],
    any_south: bool,
    parity: Lanes,
}

impl BatchState {
    #[inline(always)]
    fn new(theta: &Lanes) -> Self {
        let mut state = BatchState {
            u: [0.0; LANES],
            s: [0.0; LANES],
            seed: [1.0 / (4.0 * PI).sqrt(); LANES],
            seed_exp: [0; LANES],
            south: [false; LANES],
            any_south: false,
            parity: [1.0; LANES],
        };
        for t in 0..LANES {
            let south = theta[t] > std::f64::consts::FRAC_PI_2;
            let north_theta = if south { PI - theta[t] } else { theta[t] };
            let (sh, ch) = (0.5 * north_theta).sin_cos();
            state.u[t] = 2.0 * sh * sh;
            state.s[t] = (2.0 * sh * ch).abs();
            state.south[t] = south;
            state.parity[t] = if south { -1.0 } else { 1.0 };
            state.any_south |= south;
        }
        state
    }
}

/// Walk the orders `m = 0..=lmax` for [`LANES`] polar angles at once, handing
/// `visit(m, column)` the column `column[i][t] = P̄_{m+i,m}(cos θ_t)`.
///
/// `scratch` must hold `lmax + 1` lanes, `spare` `lmax + 1` values.
#[inline(always)]
pub fn for_each_column(
    legendre: &Legendre,
    theta: &Lanes,
    scratch: &mut [Lanes],
    spare: &mut [f64],
    mut visit: impl FnMut(usize, &[Lanes]),
) {
    let mut state = BatchState::new(theta);
    for m in 0..=legendre.lmax() {
        visit(m, state.column(legendre, m, scratch, spare));
    }
}

impl BatchState {
    /// Step the sectoral seeds from order `m − 1` to `m ≥ 1`; true when every lane's seed
    /// is in the double range (no extended-range lane).
    #[inline(always)]
    fn advance_seed(&mut self, legendre: &Legendre, m: usize) -> bool {
        let step = legendre.sectoral[m];
        let mut in_range = true;
        for t in 0..LANES {
            self.seed[t] *= step * self.s[t];
            if self.seed[t] != 0.0 && self.seed[t].abs() < SCALE_DOWN {
                self.seed[t] *= SCALE_UP;
                self.seed_exp[t] -= SCALE_EXP;
            }
            in_range &= self.seed_exp[t] == 0;
        }
        in_range
    }

    /// Order `m`'s column lane by lane with the scalar extended-range recurrence (before
    /// the southern parity).
    #[cold]
    fn scaled_column(&self, legendre: &Legendre, m: usize, column: &mut [Lanes], spare: &mut [f64]) {
        let len = column.len();
        for t in 0..LANES {
            legendre.fill_column(m, self.u[t], self.seed[t], self.seed_exp[t], &mut spare[..len]);
            for (row, &v) in column.iter_mut().zip(spare.iter()) {
                row[t] = v;
            }
        }
    }

    /// The column of order `m`; call for `m = 0, 1, …, lmax` in turn.
    #[inline(always)]
    fn column<'s>(&mut self, legendre: &Legendre, m: usize, scratch: &'s mut [Lanes], spare: &mut [f64]) -> &'s [Lanes] {
        let len = legendre.lmax() + 1 - m;
        let column = &mut scratch[..len];
        if m == 0 {
            zonal(legendre, &self.u, column);
        } else if self.advance_seed(legendre, m) {
            tesseral(legendre, m, &self.u, &self.seed, column);
        } else {
            self.scaled_column(legendre, m, column, spare);
        }
        if self.any_south {
            for row in column.iter_mut().skip(1).step_by(2) {
                for t in 0..LANES {
                    row[t] *= self.parity[t];
                }
            }
        }
        column
    }
}

#[inline(always)]
fn zonal(legendre: &Legendre, u: &Lanes, out: &mut [Lanes]) {
    let mut p = [1.0; LANES];
    let mut d = [0.0; LANES];
    out[0] = [legendre.zonal_norm[0]; LANES];
    for l in 1..out.len() {
        let lf = l as f64;
        let (a, b, norm) = ((lf - 1.0) / lf, (2.0 * lf - 1.0) / lf, legendre.zonal_norm[l]);
        let row = &mut out[l];
        for t in 0..LANES {
            d[t] = a * d[t] - b * u[t] * p[t];
            p[t] += d[t];
            row[t] = norm * p[t];
        }
    }
}

#[inline(always)]
fn tesseral(legendre: &Legendre, m: usize, u: &Lanes, seed: &Lanes, out: &mut [Lanes]) {
    let n = out.len();
    let ab = &legendre.ab[legendre.offsets[m]..legendre.offsets[m] + n];
    let mut p2 = *seed;
    out[0] = p2;
    if n == 1 {
        return;
    }
    let first = legendre.first[m];
    let mut p1 = [0.0; LANES];
    for t in 0..LANES {
        p1[t] = first * (p2[t] - u[t] * p2[t]);
    }
    out[1] = p1;
    for (row, &(a, b)) in out[2..].iter_mut().zip(&ab[2..]) {
        let mut p = [0.0; LANES];
        for t in 0..LANES {
            p[t] = a * ((p1[t] - b * p2[t]) - u[t] * p1[t]);
        }
        p2 = p1;
        p1 = p;
        *row = p;
    }
}

/// `cos(mφ)`, `sin(mφ)` per lane for successive `m`, by rotation, re-seeded exactly every
/// 32 orders so the drift stays below a few tens of ulps at any order.
struct Rotation {
    phi: Lanes,
    step: (Lanes, Lanes),
    cos: Lanes,
    sin: Lanes,
}

impl Rotation {
    #[inline(always)]
    fn new(phi: &Lanes) -> Self {
        let mut step = ([0.0; LANES], [0.0; LANES]);
        for t in 0..LANES {
            let (s, c) = phi[t].sin_cos();
            step.0[t] = c;
            step.1[t] = s;
        }
        Rotation { phi: *phi, step, cos: [1.0; LANES], sin: [0.0; LANES] }
    }

    /// Advance from order `m − 1` to `m`.
    #[inline(always)]
    fn advance(&mut self, m: usize) {
        if m % 32 == 0 {
            for t in 0..LANES {
                let (s, c) = (m as f64 * self.phi[t]).sin_cos();
                self.cos[t] = c;
                self.sin[t] = s;
            }
        } else {
            for t in 0..LANES {
                let c = self.cos[t] * self.step.0[t] - self.sin[t] * self.step.1[t];
                self.sin[t] = self.sin[t] * self.step.0[t] + self.cos[t] * self.step.1[t];
                self.cos[t] = c;
            }
        }
    }
}

fn load(values: &[f64], start: usize, pad: f64) -> Lanes {
    let mut out = [pad; LANES];
    for (t, slot) in out.iter_mut().enumerate() {
        if let Some(&v) = values.get(start + t) {
            *slot = v;
        }
    }
    out
}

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
fn synthesize_batch_generic(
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
fn synthesize_single_generic(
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

fn synthesize_single(legendre: &Legendre, th: &Lanes, ph: &Lanes, pairs: &[(f64, f64)], scratch: &mut [Lanes], spare: &mut [f64]) -> Lanes {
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
fn synthesize_batch(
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

fn pairwise_sum(lanes: &Lanes) -> f64 {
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
fn accumulate_batch(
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
fn hemisphere_batches(theta: &[f64]) -> (Vec<usize>, Vec<(usize, usize, bool)>) {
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
fn accumulate_single_generic<const SOUTH: bool>(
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
fn accumulate_single(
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
fn order_offsets(lmax: usize) -> Vec<usize> {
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
fn accumulate_batch_generic(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn awkward_directions() -> (Vec<f64>, Vec<f64>) {
        // Poles, near-poles (scaled seeds at high order), the equator, both hemispheres,
        // and a count that leaves a partial batch.
        let theta = vec![0.0, 1e-9, 1e-3, 0.02, 0.3, 1.0, PI / 2.0, 2.0, 3.0, PI - 1e-4, PI - 1e-8, PI, 0.7, 2.9, 1.3, 0.05, 3.1];
        let phi: Vec<f64> = (0..theta.len()).map(|i| -3.1 + 0.37 * i as f64).collect();
        (theta, phi)
    }

    #[test]
    fn batched_synthesis_equals_the_scalar_one() {
        let (theta, phi) = awkward_directions();
        for lmax in [0usize, 1, 7, 150, 700] {
            let k = sh::num_coefficients(lmax);
            let ncomp = if lmax == 7 { 3 } else { 1 };
            let coefficients: Vec<f64> =
                (0..k * ncomp).map(|j| (((j * 7919) % 1013) as f64 / 506.0 - 1.0) / (1.0 + (j / ncomp) as f64).sqrt()).collect();
            let got = synthesize(&theta, &phi, &coefficients, ncomp, lmax);
            let legendre = Legendre::new(lmax);
            let (mut scratch, mut acc, mut value) = (vec![0.0; lmax + 1], vec![0.0; 2 * ncomp], vec![0.0; ncomp]);
            let scale: f64 = coefficients.iter().map(|c| c.abs()).sum();
            for (i, (&t, &p)) in theta.iter().zip(&phi).enumerate() {
                sh::synthesize_point(&legendre, t, p, &coefficients, ncomp, &mut value, &mut scratch, &mut acc);
                for c in 0..ncomp {
                    let diff = (got[i * ncomp + c] - value[c]).abs();
                    assert!(diff < 1e-13 * scale, "lmax {lmax} point {i}: {} vs {}", got[i * ncomp + c], value[c]);
                }
            }
        }
    }

    #[test]
    fn batched_adjoint_equals_the_transposed_basis_matrix() {
        let (theta, phi) = awkward_directions();
        let n = theta.len();
        for (lmax, ncomp) in [(0usize, 1usize), (9, 2), (400, 1)] {
            let k = sh::num_coefficients(lmax);
            let values: Vec<f64> = (0..n * ncomp).map(|i| ((i * 31) % 17) as f64 / 9.0 - 0.8).collect();
            let legendre = Legendre::new(lmax);
            let mut a = vec![0.0; n * k];
            for (i, row) in a.chunks_mut(k).enumerate() {
                sh::fill_row(&legendre, theta[i], phi[i], row, &mut vec![0.0; lmax + 1]);
            }
            let got = adjoint(&theta, &phi, &values, ncomp, lmax, &parallel::never).unwrap();
            for j in (0..k).step_by(7) {
                for c in 0..ncomp {
                    let want: f64 = (0..n).map(|i| a[i * k + j] * values[i * ncomp + c]).sum();
                    assert!((got[j * ncomp + c] - want).abs() < 1e-12, "lmax {lmax} j {j}: {} vs {want}", got[j * ncomp + c]);
                }
            }
        }
    }
}
