//! Exact 2-D Fourier coefficients of a real SH series on the torus, and the adjoint.
//!
//! For one order `m`, `F_m(θ) = Σ_l x_lm P̄_lm(cos θ)` is `sin^m θ` times a polynomial in
//! `cos θ`: a cosine series of degree ≤ lmax for even `m`, a sine series for odd `m`, once
//! `sin θ` keeps its sign past `θ = π`. That continuation is consistent with the sphere,
//! `f(2π − θ, φ + π) = f(θ, φ)`, so the series is a trigonometric polynomial on the torus
//! `[0, 2π) × [0, 2π)`,
//!
//! `f(θ, φ) = Σ_{|p|, |q| ≤ lmax} g_pq e^{i(pθ + qφ)}`,
//!
//! and `N ≥ 2·lmax + 1` equispaced samples in `θ` give its coefficients exactly by FFT.
//! Only the `N/2 + 1` rings in `[0, π]` need the Legendre recurrence; the others follow
//! from the parity `F_m(2π − θ) = (−1)^m F_m(θ)`. Cost `O(lmax³)`.
//!
//! Modes are stored per component as `(2·lmax + 1)²` complex numbers, row `q + lmax`,
//! column `p + lmax`.

use std::f64::consts::{PI, SQRT_2};
use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

use super::lanes::{self as batch, Lanes, LANES};
use crate::sh::{self, Legendre};

/// Ring batches per run of the adjoint's ordered sum: two halve the zeroing and adding of
/// the `k × ncomp` sums against one, and still give lmax 60 four runs.
const BATCHES_PER_RUN: usize = 2;

/// The torus transform for one degree.
pub struct Torus {
    lmax: usize,
    legendre: Legendre,
    /// Samples per circle in θ (even, ≥ 2·lmax + 2).
    rings: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl Torus {
    /// Tables and FFT plans for degree `lmax`.
    pub fn new(lmax: usize, planner: &mut FftPlanner<f64>) -> Self {
        let rings = 2 * lmax + 2;
        Torus {
            lmax,
            legendre: Legendre::new(lmax),
            rings,
            forward: planner.plan_fft_forward(rings),
            inverse: planner.plan_fft_inverse(rings),
        }
    }

    /// Modes per side, `2·lmax + 1`.
    pub fn side(&self) -> usize {
        2 * self.lmax + 1
    }

    fn ring_theta(&self, s: usize) -> f64 {
        2.0 * PI * s as f64 / self.rings as f64
    }

    /// The modes of `ncomp` series (row-major `k × ncomp` coefficients): one
    /// `side × side` array per component.
    pub fn modes(&self, coefficients: &[f64], ncomp: usize) -> Vec<Vec<Complex64>> {
        let lmax = self.lmax;
        let half = self.rings / 2;
        // (A_m, B_m) per ring, order and component: the cos(mφ) and sin(mφ) amplitudes.
        // Rings go through the recurrence LANES at a time (fast_sh::lanes), which keeps the
        // FPU pipeline full.
        let stride = (lmax + 1) * 2 * ncomp;
        let mut amplitudes = vec![0.0; (half + 1) * stride];
        amplitudes.par_chunks_mut(stride * LANES).enumerate().for_each_init(
            || (vec![[0.0; LANES]; lmax + 1], vec![0.0; lmax + 1]),
            |(scratch, spare), (batch, out)| {
                let count = out.len() / stride;
                let theta = self.lane_thetas(batch, count);
                batch::for_each_column(&self.legendre, &theta, scratch, spare, |m, column| {
                    let norm = if m == 0 { 1.0 } else { SQRT_2 };
                    for c in 0..ncomp {
                        let (mut a, mut b) = ([0.0; LANES], [0.0; LANES]);
                        for (i, row) in column.iter().enumerate() {
                            let centre = (m + i) * (m + i + 1);
                            let x = coefficients[(centre + m) * ncomp + c];
                            let y = if m > 0 { coefficients[(centre - m) * ncomp + c] } else { 0.0 };
                            for t in 0..LANES {
                                a[t] += row[t] * x;
                                b[t] += row[t] * y;
                            }
                        }
                        for t in 0..count {
                            out[t * stride + (m * 2) * ncomp + c] = norm * a[t];
                            out[t * stride + (m * 2 + 1) * ncomp + c] = norm * b[t];
                        }
                    }
                });
            },
        );
        let side = self.side();
        let n = self.rings;
        (0..ncomp)
            .map(|c| {
                let mut modes = vec![Complex64::new(0.0, 0.0); side * side];
                modes.par_chunks_mut(side).enumerate().for_each_init(
                    // A plan's scratch is not its length: Rader and Bluestein plans (prime and
                    // awkward ring counts, e.g. 2·82 + 2 = 166) need more.
                    || (vec![Complex64::new(0.0, 0.0); n], vec![Complex64::new(0.0, 0.0); self.forward.get_inplace_scratch_len()]),
                    |(buffer, scratch), (row, out)| {
                        let q = row as i64 - lmax as i64;
                        let m = q.unsigned_abs() as usize;
                        let parity = if m % 2 == 0 { 1.0 } else { -1.0 };
                        for (s, slot) in buffer.iter_mut().enumerate() {
                            let (ring, sign) = if s <= half { (s, 1.0) } else { (n - s, parity) };
                            let a = sign * amplitudes[ring * stride + (m * 2) * ncomp + c];
                            let b = sign * amplitudes[ring * stride + (m * 2 + 1) * ncomp + c];
                            *slot = match q {
                                0 => Complex64::new(a, 0.0),
                                q if q > 0 => Complex64::new(0.5 * a, -0.5 * b),
                                _ => Complex64::new(0.5 * a, 0.5 * b),
                            };
                        }
                        self.forward.process_with_scratch(buffer, scratch);
                        let scale = 1.0 / n as f64;
                        for (col, slot) in out.iter_mut().enumerate() {
                            let p = col as i64 - lmax as i64;
                            *slot = buffer[p.rem_euclid(n as i64) as usize] * scale;
                        }
                    },
                );
                modes
            })
            .collect()
    }

    /// The exact adjoint of [`Torus::modes`] for the real inner product
    /// `Re Σ g · conj(h)`: row-major `k × ncomp` coefficients from one mode array per
    /// component.
    pub fn adjoint(&self, modes: &[Vec<Complex64>]) -> Vec<f64> {
        let lmax = self.lmax;
        let ncomp = modes.len();
        let half = self.rings / 2;
        let n = self.rings;
        let side = self.side();
        let stride = (lmax + 1) * 2 * ncomp;
        let mut amplitudes = vec![0.0; (half + 1) * stride];
        for (c, component) in modes.iter().enumerate() {
            // H_q(θ_s) = (1/N) Σ_p h_pq e^{ipθ_s}, the adjoint of the scaled forward FFT.
            let mut samples = vec![Complex64::new(0.0, 0.0); side * n];
            samples.par_chunks_mut(n).zip(component.par_chunks(side)).for_each_init(
                || vec![Complex64::new(0.0, 0.0); self.inverse.get_inplace_scratch_len()],
                |scratch, (buffer, row)| {
                    for (col, &h) in row.iter().enumerate() {
                        let p = col as i64 - lmax as i64;
                        buffer[p.rem_euclid(n as i64) as usize] = h;
                    }
                    self.inverse.process_with_scratch(buffer, scratch);
                    let scale = 1.0 / n as f64;
                    buffer.iter_mut().for_each(|v| *v *= scale);
                },
            );
            // The adjoint of the complexification and of the parity extension.
            for m in 0..=lmax {
                let parity = if m % 2 == 0 { 1.0 } else { -1.0 };
                let plus = &samples[(lmax + m) * n..(lmax + m + 1) * n];
                let minus = &samples[(lmax - m) * n..(lmax - m + 1) * n];
                for s in 0..n {
                    let (ring, sign) = if s <= half { (s, 1.0) } else { (n - s, parity) };
                    let (a, b) =
                        if m == 0 { (plus[s].re, 0.0) } else { (0.5 * (plus[s].re + minus[s].re), 0.5 * (minus[s].im - plus[s].im)) };
                    amplitudes[ring * stride + (m * 2) * ncomp + c] += sign * a;
                    amplitudes[ring * stride + (m * 2 + 1) * ncomp + c] += sign * b;
                }
            }
        }
        let k = sh::num_coefficients(lmax);
        // Runs of ring batches summed in run order, not a rayon fold's splits: the same
        // bits on any thread count.
        let batches = amplitudes.len().div_ceil(stride * LANES);
        crate::parallel::ordered_sum(batches.div_ceil(BATCHES_PER_RUN), k * ncomp, |run| {
            let (mut acc, mut scratch, mut spare) = (vec![0.0; k * ncomp], vec![[0.0; LANES]; lmax + 1], vec![0.0; lmax + 1]);
            for batch in run * BATCHES_PER_RUN..((run + 1) * BATCHES_PER_RUN).min(batches) {
                let amp = &amplitudes[batch * stride * LANES..((batch + 1) * stride * LANES).min(amplitudes.len())];
                let count = amp.len() / stride;
                let theta = self.lane_thetas(batch, count);
                batch::for_each_column(&self.legendre, &theta, &mut scratch, &mut spare, |m, column| {
                    let norm = if m == 0 { 1.0 } else { SQRT_2 };
                    for c in 0..ncomp {
                        let (mut a, mut b) = ([0.0; LANES], [0.0; LANES]);
                        for t in 0..count {
                            a[t] = norm * amp[t * stride + (m * 2) * ncomp + c];
                            b[t] = norm * amp[t * stride + (m * 2 + 1) * ncomp + c];
                        }
                        for (i, row) in column.iter().enumerate() {
                            let centre = (m + i) * (m + i + 1);
                            let (mut sa, mut sb) = (0.0, 0.0);
                            for t in 0..LANES {
                                sa += row[t] * a[t];
                                sb += row[t] * b[t];
                            }
                            acc[(centre + m) * ncomp + c] += sa;
                            if m > 0 {
                                acc[(centre - m) * ncomp + c] += sb;
                            }
                        }
                    }
                });
            }
            acc
        })
    }

    /// The polar angles of rings `batch·LANES ..` (`count` of them); spare lanes get a
    /// harmless mid-latitude angle whose results are dropped.
    fn lane_thetas(&self, batch: usize, count: usize) -> Lanes {
        let mut theta = [0.25 * PI; LANES];
        for (t, slot) in theta.iter_mut().enumerate().take(count) {
            *slot = self.ring_theta(batch * LANES + t);
        }
        theta
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::random;

    /// Σ g_pq e^{i(pθ + qφ)} summed directly.
    fn evaluate(modes: &[Complex64], lmax: usize, theta: f64, phi: f64) -> Complex64 {
        let side = 2 * lmax + 1;
        let mut total = Complex64::new(0.0, 0.0);
        for row in 0..side {
            for col in 0..side {
                let (q, p) = (row as f64 - lmax as f64, col as f64 - lmax as f64);
                total += modes[row * side + col] * Complex64::from_polar(1.0, p * theta + q * phi);
            }
        }
        total
    }

    #[test]
    fn modes_reproduce_the_series_on_the_sphere_and_its_continuation() {
        let mut planner = FftPlanner::new();
        for lmax in [0, 1, 4, 13] {
            let torus = Torus::new(lmax, &mut planner);
            let k = sh::num_coefficients(lmax);
            let coefficients = random(2 * k, lmax as u64);
            let modes = torus.modes(&coefficients, 2);
            let legendre = Legendre::new(lmax);
            let mut scratch = vec![0.0; lmax + 1];
            let mut acc = vec![0.0; 4];
            for (theta, phi) in [(0.0, 0.3), (PI, 1.0), (0.7, 5.9), (2.9, 2.0), (1.3, 0.0)] {
                let mut exact = [0.0; 2];
                sh::synthesize_point(&legendre, theta, phi, &coefficients, 2, &mut exact, &mut scratch, &mut acc);
                for c in 0..2 {
                    let got = evaluate(&modes[c], lmax, theta, phi);
                    assert!((got.re - exact[c]).abs() < 1e-12 && got.im.abs() < 1e-12, "lmax {lmax}: {got} vs {}", exact[c]);
                    // The continuation past the pole is the same point of the sphere.
                    let twin = evaluate(&modes[c], lmax, 2.0 * PI - theta, phi + PI);
                    assert!((twin.re - exact[c]).abs() < 1e-12, "lmax {lmax}: {twin} vs {}", exact[c]);
                }
            }
        }
    }

    #[test]
    fn adjoint_satisfies_the_dot_product_identity() {
        let mut planner = FftPlanner::new();
        for lmax in [0, 3, 10] {
            let torus = Torus::new(lmax, &mut planner);
            let k = sh::num_coefficients(lmax);
            let side = torus.side();
            let x = random(k * 3, 7 + lmax as u64);
            let raw = random(side * side * 2 * 3, 99);
            let h: Vec<Vec<Complex64>> = (0..3)
                .map(|c| {
                    (0..side * side).map(|i| Complex64::new(raw[2 * (c * side * side + i)], raw[2 * (c * side * side + i) + 1])).collect()
                })
                .collect();
            let tx = torus.modes(&x, 3);
            let lhs: f64 = tx.iter().zip(&h).map(|(a, b)| a.iter().zip(b).map(|(u, v)| (u * v.conj()).re).sum::<f64>()).sum();
            let th = torus.adjoint(&h);
            let rhs: f64 = x.iter().zip(&th).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-12 * lhs.abs().max(1.0), "lmax {lmax}: {lhs} vs {rhs}");
        }
    }
}
